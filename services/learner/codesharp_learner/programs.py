"""Compiled programs of an archive *layout*, shared by the learner and the evaluators.

A :class:`Layout` puts skill versions in the slots of one archive program: the archive as
the learner trains on it, plus an iteration's candidates and mutation variants. Which slots
make up the archive is data (:meth:`Layout.tables`), so learnability (candidate slots as
fixed targets), zero-shot (elite and variant slots) and the next training epoch (accepted
candidates and a promoted variant selected) all run the one ``collect`` of the layout.

``collect`` is a host loop over programs (:class:`HostCollect`): the layout's own program
is only the archive's evaluation of a step (:meth:`~codesharp.sharp.wrapper.SharpEnv.evaluate_step`,
about a second to compile); the policy, the Craftax step, resets, sampling and traversal
(:class:`~codesharp_learner.ppo.RolloutPieces`) hold no archive and are compiled once per
run for a slot capacity and condition width (:class:`SharedRollout`), as ``learn`` is. The
learner and an evaluator need the same computations: whichever comes second loads the
executables the first stored (:mod:`codesharp.executables`), without tracing them, or else
finds them in the persistent compilation cache.
"""

import hashlib
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from codesharp.config import RunConfig
from codesharp.executables import active_store
from codesharp.jax_cache import CompileLog
from codesharp.sharp.certified import CertifiedSkill, compile_certified
from codesharp.sharp.compiler import ArchiveProgram, Tables, slot_capacity
from codesharp.sharp.wrapper import SharpEnv
from codesharp_learner.ppo import make_train, policy_inputs


@jax.jit
def copied(tree):
    """``tree`` with every leaf in a buffer of its own, as the programs that donate their
    arguments need (one program: leaf by leaf, a new process compiled a copy per shape)."""
    return jax.tree.map(jnp.copy, tree)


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
    def of(
        cls,
        skills: Sequence[CertifiedSkill],
        goals: np.ndarray,
        extra: Sequence[tuple[CertifiedSkill, np.ndarray]] = (),
    ) -> "Layout":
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


def _leaf_signature(leaf) -> tuple:
    """(shape, dtype, weak type) of an array or of its description."""
    aval = getattr(leaf, "aval", None)  # a jax.Array's, at no cost
    if aval is not None:
        return aval.shape, aval.dtype, aval.weak_type
    return tuple(np.shape(leaf)), getattr(leaf, "dtype", type(leaf)), bool(getattr(leaf, "weak_type", False))


def output_shapes(executable):
    """``jax.ShapeDtypeStruct`` of each output of a ``jax.stages.Compiled`` (compiled or
    deserialized), with the weak types its results carry (``out_info`` leaves them out)."""
    info = executable.out_info
    avals = getattr(getattr(executable, "_executable", None), "out_avals", None)
    leaves, tree = jax.tree.flatten(info)
    if avals is not None and len(avals) == len(leaves):
        leaves = [jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=a.weak_type) for a in avals]
    else:
        leaves = [jax.ShapeDtypeStruct(x.shape, x.dtype) for x in leaves]
    return jax.tree.unflatten(tree, leaves)


class _Compiled:
    """``fn`` compiled ahead of time per argument shapes (``donate``: argument positions
    whose buffers the call may reuse; ``keep_unused``: an argument the computation does not
    read is kept, so that a donated one lends its buffers to the outputs). With an ``identity`` (a string naming the
    computation: program, configuration, archive content) each shape's executable is
    loaded from the process's executable store when another process stored it, and
    stored after compiling otherwise."""

    def __init__(self, fn, donate: tuple[int, ...] = (), identity: str | None = None, keep_unused: bool = False):
        self.fn = fn
        self._jitted = jax.jit(fn, donate_argnums=donate, keep_unused=keep_unused)
        self._name = f"jit({getattr(fn, '__name__', 'fn')})"
        self._identity = None if identity is None else f"{self._name}|donate={donate}|{identity}"
        self._by_shape: dict = {}

    @staticmethod
    def _signature(args) -> tuple:
        leaves, tree = jax.tree.flatten(args)
        return tree, tuple(map(_leaf_signature, leaves))

    def executable(self, *args):
        """The executable for ``args``' shapes (compiled or loaded first when needed)."""
        self.compile(*args)
        return self._by_shape[self._signature(args)]

    def outputs(self, *args):
        """The shapes of the outputs for ``args``' shapes, from the executable (compiled or
        loaded first when needed): nothing is traced."""
        return output_shapes(self.executable(*args))

    def compile(self, *args) -> None:
        """Compile for ``args``' shapes (or load them from the store)."""
        signature = self._signature(args)
        if signature not in self._by_shape:
            store = active_store() if self._identity is not None else None
            if store is None:
                self._by_shape[signature] = self._lower(args).compile()
                return
            start = time.perf_counter()
            compiled, loaded = store.load_or_compile(
                store.key(self._identity, repr(signature)), lambda: self._lower(args)
            )
            if loaded:
                CompileLog.record_stored(self._name, time.perf_counter() - start)
            self._by_shape[signature] = compiled

    def _lower(self, args):
        """Lowered from abstract values placed on the default device: the same computation
        whether the arguments are fresh or outputs of earlier programs, so every process
        finds what another compiled in the persistent cache."""
        device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
        abstract = jax.tree.map(
            lambda x: jax.ShapeDtypeStruct(
                np.shape(x), x.dtype, sharding=device, weak_type=bool(getattr(x, "weak_type", False))
            ),
            args,
        )
        return self._jitted.lower(*abstract)

    def __call__(self, *args):
        return self.executable(*args)(*args)


class SharedRollout:
    """The archive-free programs of a rollout (:class:`~codesharp_learner.ppo.RolloutPieces`)
    for one configuration, slot capacity and condition width: every layout of that shape
    runs them, each with its own evaluation program.

    The host loop allocates no inputs or worlds per step: ``begin`` adds one buffer of the rollout's
    policy inputs (``act`` writes row ``t`` of it in place) and a spare set of worlds;
    ``act`` writes the step's new worlds over the spare, and ``settle`` hands back the
    worlds the step left (dead once it has settled) as the next step's spare. (Fresh
    arrays per step cost a page fault per 4 KiB: docs/benchmarks.md, "The host loop's fresh
    memory".) ``finish`` stacks the steps' small arrays beside the inputs buffer."""

    def __init__(self, pieces, identity: str):
        def begin(state):
            state, walk, keys, rho = pieces.begin(state)
            first = policy_inputs(walk.obs, walk.active, state.goals)
            inputs = jnp.zeros((len(keys), *first.shape), first.dtype)
            spare = jax.tree.map(jnp.zeros_like, walk.env_state.env_state)
            return state, walk, keys, rho, spare, inputs, jnp.int32(0)

        def act(params, goals, walk, key, spare, inputs, t):
            del spare  # donated: the new worlds take its buffers
            walk, acted = pieces.act(params, goals, walk, key)
            return walk, acted.replace(inputs=None), inputs.at[t].set(acted.inputs), t + 1

        def settle(walk, acted, key, ev, pool, rho):
            # First among the outputs, so that the donated worlds of this step's start are
            # handed back as they are (the new worlds go into the donated next ones).
            spare = walk.env_state.env_state
            walk, transition = pieces.settle(walk, acted, key, ev, pool, rho)
            return spare, walk, transition

        def finish(state, walk, inputs, transitions):
            stacked = jax.tree.map(lambda *steps: jnp.stack(steps), *transitions)
            return pieces.finish(state, walk, stacked.replace(inputs=inputs))

        self.rebound = _Compiled(pieces.rebound, identity=identity)
        self.begin = _Compiled(begin, identity=identity)
        self.act = _Compiled(act, donate=(2, 4, 5), identity=identity, keep_unused=True)
        self.settle = _Compiled(settle, donate=(0, 1), identity=identity)
        self.finish = _Compiled(finish, donate=(2,), identity=identity)  # the batch keeps the inputs' buffer


class HostCollect:
    """``collect(state) -> (state, batch)`` of a layout: a host loop of ``steps`` steps,
    each the shared ``act``, the layout's ``evaluate`` and the shared ``settle``; the same
    arithmetic as :func:`~codesharp_learner.ppo.make_train`'s one-program ``collect``."""

    def __init__(self, shared: SharedRollout, evaluate: _Compiled):
        self.shared, self.evaluate = shared, evaluate

    def _rebound(self, state):
        sharp = state.env_state
        ev, _ = self.evaluate(sharp.env_state, sharp.env_state, sharp.pool.states)
        return self.shared.rebound(state, ev.conds)

    def compile(self, state):
        """Compile (or load) every program for states shaped like ``state``, running none
        and tracing only what is compiled; the shapes of ``collect(state)``'s outputs."""
        shared, sharp = self.shared, state.env_state
        ev = self.evaluate.outputs(sharp.env_state, sharp.env_state, sharp.pool.states)
        shared.rebound.compile(state, ev[0].conds)
        state, walk, keys, rho, spare, inputs, t = shared.begin.outputs(state)
        walk, acted, inputs, t = shared.act.outputs(state.params, state.goals, walk, keys[0], spare, inputs, t)
        spare, walk, transition = shared.settle.outputs(walk, acted, keys[0], *ev, rho)
        return shared.finish.outputs(state, walk, inputs, [transition] * len(keys))

    def executables(self) -> dict:
        """Every compiled executable of this collect, by (program, argument shapes)."""
        programs = {"evaluate": self.evaluate, **vars(self.shared)}
        return {(name, shape): exe for name, program in programs.items() for shape, exe in program._by_shape.items()}

    def __call__(self, state):
        shared = self.shared
        if bool(state.env_state.rebind):
            state = self._rebound(state)
        state, walk, keys, rho, spare, inputs, t = shared.begin(state)
        transitions = []
        for key in keys:
            if not transitions:  # the executables, resolved once: every step has the first one's shapes
                act = shared.act.executable(state.params, state.goals, walk, key, spare, inputs, t)
            walk, acted, inputs, t = act(state.params, state.goals, walk, key, spare, inputs, t)
            worlds = (walk.env_state.env_state, acted.next_env, walk.env_state.pool.states)
            if not transitions:
                evaluate = self.evaluate.executable(*worlds)
            ev, pool = evaluate(*worlds)
            if not transitions:
                settle = shared.settle.executable(walk, acted, key, ev, pool, rho)
            spare, walk, transition = settle(walk, acted, key, ev, pool, rho)
            transitions.append(transition)
        return shared.finish(state, walk, inputs, transitions)


class ArchivePrograms:
    """The env, pure training functions and compiled programs of one layout."""

    def __init__(self, config: RunConfig, key: str, layout: Layout):
        self.layout = layout
        loaded = compile_certified(layout.slots, key, config.env.step_rows, capacity=layout.capacity)
        self.program: ArchiveProgram = loaded
        self.env = SharpEnv(loaded, config.env)
        self.fns = make_train(config.network, config.ppo, self.env, layout.goals.shape[1], config.schedule_updates())
        evaluate = _Compiled(self.env.evaluate_step, identity=f"{layout.content_digest}|{config.env!r}")
        self.collect = HostCollect(_shared_rollout(config, self.fns, self.env, layout.goals.shape[1]), evaluate)
        self.learn = _learn_program(config, self.fns)

    def tables(self, selected: Sequence[int]) -> Tables:
        return self.program.tables(selected)

    def update(self, state):
        """One PPO update (the two programs): (state, metrics)."""
        state, batch = self.collect(state)
        params, opt_state, rng, losses = self.learn(state.params, state.opt_state, state.rng, batch)
        state = state.replace(params=params, opt_state=opt_state, rng=rng, step=state.step + 1)
        return state, self.fns.metrics(state, batch, losses)


_SHARED: dict = {}


def _shared_rollout(config: RunConfig, fns, env: SharpEnv, goal_dim: int) -> SharedRollout:
    """The run's :class:`SharedRollout` for ``env``'s slot capacity and condition width
    (built from the first layout of that shape: its pieces never call the archive)."""
    shape = (env.num_skills, env.program.max_conditions, goal_dim)
    key = (config.network, config.ppo, config.env, config.schedule_updates(), shape)
    if key not in _SHARED:
        _SHARED[key] = SharedRollout(
            fns.pieces, f"capacity,width,goals={shape}|{config.env!r}|{_training_identity(config)}"
        )
    return _SHARED[key]


_LEARN: dict = {}


def _learn_program(config: RunConfig, fns) -> _Compiled:
    """The run's one ``learn`` program (it holds no archive)."""
    key = (config.network, config.ppo, config.env.num_envs, config.schedule_updates())
    if key not in _LEARN:
        _LEARN[key] = _Compiled(
            fns.learn, donate=(0, 1), identity=f"num_envs={config.env.num_envs}|{_training_identity(config)}"
        )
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
