"""Compiled programs of an archive *layout*, shared by the learner and the evaluators.

A :class:`Layout` puts skill versions in the slots of one archive program: the archive as
the learner trains on it, plus an iteration's candidates and mutation variants. Which slots
make up the archive is data (:meth:`Layout.tables`), so learnability (candidate slots as
fixed targets), zero-shot (elite and variant slots) and the next training epoch (accepted
candidates and a promoted variant selected) all run the one ``collect`` program compiled
for the layout; ``learn`` holds no archive and is compiled once per run. The learner and
an evaluator need the same computation: whichever comes second loads the executable the
first stored (:mod:`codesharp.executables`), without tracing it, or else finds it in the
persistent compilation cache.
"""

import hashlib
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import jax
import numpy as np

from codesharp.config import RunConfig
from codesharp.executables import active_store
from codesharp.jax_cache import CompileLog
from codesharp.sharp.compiler import ArchiveProgram, Tables, slot_capacity
from codesharp.sharp.wrapper import SharpEnv
from codesharp_learner.ppo import make_train
from codesharp_learner.skills import CertifiedSkill, compile_certified


def slot_key(skill: CertifiedSkill) -> tuple[int, str]:
    """What identifies a skill version in a layout (its certificate covers code and artifact)."""
    return skill.index, skill.certificate


@dataclass(frozen=True)
class Layout:
    """Skill versions in slots (several versions of a skill may share its index) and the
    goal embedding of each; arrays are ``capacity`` slots wide."""

    slots: tuple[CertifiedSkill, ...]
    goals: np.ndarray  # [len(slots), E]
    capacity: int

    @classmethod
    def of(cls, skills: Sequence[CertifiedSkill], goals: np.ndarray,
           extra: Sequence[tuple[CertifiedSkill, np.ndarray]] = ()) -> "Layout":
        """``skills`` (goals ``goals``) then each ``extra`` version not among them."""
        slots, rows, seen = list(skills), [np.asarray(g, np.float32) for g in goals], {slot_key(s) for s in skills}
        for skill, goal in extra:
            if slot_key(skill) not in seen:
                seen.add(slot_key(skill))
                slots.append(skill)
                rows.append(np.asarray(goal, np.float32).reshape(-1))
        if len(rows) != len(slots):
            raise ValueError(f"{len(slots)} skills but {len(rows)} goal embeddings")
        return cls(tuple(slots), np.stack(rows) if rows else np.zeros((0, 0), np.float32), slot_capacity(len(slots)))

    @property
    def digest(self) -> str:
        digest = hashlib.sha256(f"{self.capacity}".encode())
        for skill in self.slots:
            digest.update(f"{skill.index}:{skill.name}:{skill.certificate}:".encode())
        return digest.hexdigest()

    @property
    def content_digest(self) -> str:
        """What the layout's program is built from (capacity, and each slot's index, name,
        code and artifact): equal across runs, whose sandbox keys certify differently."""
        digest = hashlib.sha256(f"{self.capacity}".encode())
        for skill in self.slots:
            code, artifact = (hashlib.sha256(text.encode()).hexdigest() for text in (skill.code, skill.artifact))
            digest.update(f"{skill.index}:{skill.name}:{code}:{artifact}:".encode())
        return digest.hexdigest()

    def holds(self, skills: Iterable[CertifiedSkill]) -> bool:
        keys = {slot_key(s) for s in self.slots}
        return all(slot_key(s) in keys for s in skills)

    def slot(self, skill: CertifiedSkill) -> int:
        keys = [slot_key(s) for s in self.slots]
        if slot_key(skill) not in keys:
            raise ValueError(f"{skill.name} (index {skill.index}, version {skill.version}) is not in this layout")
        return keys.index(slot_key(skill))

    def selection(self, skills: Iterable[CertifiedSkill]) -> tuple[int, ...]:
        return tuple(self.slot(s) for s in skills)

    def goal_array(self, selected: Sequence[int] = (), goals: np.ndarray | None = None) -> np.ndarray:
        """[capacity, E] goals per slot; ``goals`` (rows for the ``selected`` slots) override."""
        table = np.zeros((self.capacity, self.goals.shape[1]), np.float32)
        table[: len(self.slots)] = self.goals
        if goals is not None and len(selected):
            table[list(selected)] = np.asarray(goals, np.float32)
        return table


class _Compiled:
    """``fn`` compiled ahead of time per argument shapes (``donate``: argument positions
    whose buffers the call may reuse). With an ``identity`` (a string naming the
    computation: program, configuration, archive content) each shape's executable is
    loaded from the process's executable store when another process stored it, and
    stored after compiling otherwise."""

    def __init__(self, fn, donate: tuple[int, ...] = (), identity: str | None = None):
        self._jitted = jax.jit(fn, donate_argnums=donate)
        self._name = f"jit({getattr(fn, '__name__', 'fn')})"
        self._identity = None if identity is None else f"{self._name}|donate={donate}|{identity}"
        self._by_shape: dict = {}

    @staticmethod
    def _signature(args) -> tuple:
        leaves, tree = jax.tree.flatten(args)
        return tree, tuple((tuple(getattr(x, "shape", np.shape(x))), str(getattr(x, "dtype", type(x))),
                            bool(getattr(x, "weak_type", False))) for x in leaves)

    def compile(self, *args) -> None:
        """Compile for ``args``' shapes (or load them from the store)."""
        signature = self._signature(args)
        if signature not in self._by_shape:
            store = active_store() if self._identity is not None else None
            if store is None:
                self._by_shape[signature] = self._lower(args).compile()
                return
            start = time.perf_counter()
            compiled, loaded = store.load_or_compile(store.key(self._identity, repr(signature)),
                                                     lambda: self._lower(args))
            if loaded:
                CompileLog.record_stored(self._name, time.perf_counter() - start)
            self._by_shape[signature] = compiled

    def _lower(self, args):
        """Lowered from abstract values placed on the default device: the same computation
        whether the arguments are fresh or outputs of earlier programs, so every process
        finds what another compiled in the persistent cache."""
        device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
        abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(
            np.shape(x), x.dtype, sharding=device, weak_type=bool(getattr(x, "weak_type", False))), args)
        return self._jitted.lower(*abstract)

    def __call__(self, *args):
        self.compile(*args)
        return self._by_shape[self._signature(args)](*args)


class ArchivePrograms:
    """The env, pure training functions and compiled programs of one layout."""

    def __init__(self, config: RunConfig, key: str, layout: Layout):
        self.layout = layout
        loaded = compile_certified(layout.slots, key, capacity=layout.capacity)
        self.program: ArchiveProgram = loaded
        self.env = SharpEnv(loaded, config.env)
        self.fns = make_train(config.network, config.ppo, self.env, layout.goals.shape[1], config.schedule_updates())
        self.collect = _Compiled(self.fns.collect, donate=(0,),
                                 identity=f"{layout.content_digest}|{config.env!r}|{_training_identity(config)}")
        self.learn = _learn_program(config, self.fns)

    def tables(self, selected: Sequence[int]) -> Tables:
        return self.program.tables(selected)

    def update(self, state):
        """One PPO update (the two programs): (state, metrics)."""
        state, batch = self.collect(state)
        params, opt_state, rng, losses = self.learn(state.params, state.opt_state, state.rng, batch)
        state = state.replace(params=params, opt_state=opt_state, rng=rng, step=state.step + 1)
        return state, self.fns.metrics(state, batch, losses)


_LEARN: dict = {}


def _learn_program(config: RunConfig, fns) -> _Compiled:
    """The run's one ``learn`` program (it holds no archive)."""
    key = (config.network, config.ppo, config.env.num_envs, config.schedule_updates())
    if key not in _LEARN:
        _LEARN[key] = _Compiled(fns.learn, donate=(0, 1),
                                identity=f"num_envs={config.env.num_envs}|{_training_identity(config)}")
    return _LEARN[key]


def _training_identity(config: RunConfig) -> str:
    """The configuration the training functions are built from."""
    return f"{config.network!r}|{config.ppo!r}|schedule={config.schedule_updates()!r}"


class ProgramCache:
    """The :class:`ArchivePrograms` of the last few layouts of a process."""

    LIMIT = 3

    def __init__(self, config: RunConfig, key: str):
        self.config, self.key = config, key
        self._programs: dict[str, ArchivePrograms] = {}

    def get(self, layout: Layout) -> ArchivePrograms:
        programs = self._programs.pop(layout.digest, None) or ArchivePrograms(self.config, self.key, layout)
        self._programs[layout.digest] = programs
        while len(self._programs) > self.LIMIT:
            self._programs.pop(next(iter(self._programs)))
        return programs
