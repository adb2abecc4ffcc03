"""The archive compiler: K skill programs -> one vectorised program (paper §2.2, §2.5).

Every skill is evaluated densely at each step (all condition functions and success
conditions, stacked into arrays) and the kernels gather from those arrays: no per-skill
``lax.switch``, whose trace time grows super-linearly with K. Skills are addressed by their
stable archive index; the program maps them to dense positions 0..K-1 in the order given.

Everything that can be checked before jitting is: prerequisite indices exist, the static
prerequisite graph is acyclic, and every function returns the right shapes and dtypes on
a real Craftax state. Violations raise :class:`ArchiveCompileError` naming the skill.
"""

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from codesharp.sharp import kernels
from codesharp.sharp.helpers import shared_helper_calls
from codesharp.sharp.skill import LoadedSkill


class ArchiveCompileError(ValueError):
    """A skill that cannot be compiled into the archive program; names the skill."""


class SkillEval(NamedTuple):
    """All skills evaluated on one transition (prev, cur)."""

    conds: jax.Array  # [K, M] bool, padding True
    success: jax.Array  # [K] bool: φ_k(prev, cur)
    reward: jax.Array  # [K] float: the reward each skill's _finalize returns


@dataclass(frozen=True)
class ArchiveProgram:
    """A compiled archive. Array fields are static tables; :meth:`evaluate` is pure."""

    indices: tuple[int, ...]  # dense position -> stable skill index
    names: tuple[str, ...]
    programs: tuple[Any, ...]
    prereq: np.ndarray  # [K, M] int32 dense positions (padding: the skill itself)
    has_cond: np.ndarray  # [K, M] bool
    first_mention: np.ndarray  # [K, M] bool
    same_prereq: np.ndarray  # [K, M, M] bool
    depth: int  # longest prerequisite chain (edges), bounds the traversal

    @property
    def num_skills(self) -> int:
        return len(self.indices)

    @property
    def max_conditions(self) -> int:
        return self.prereq.shape[1]

    def position(self, index: int) -> int:
        """Dense position of the skill with stable ``index``."""
        return self.indices.index(index)

    def evaluate(self, prev, cur) -> SkillEval:
        """Every condition, success condition and reward on one transition (unbatched)."""
        states = (prev, cur)
        width = self.max_conditions
        rows, successes, rewards = [], [], []
        with shared_helper_calls():
            for program in self.programs:
                values = [jnp.asarray(fn(states), bool).reshape(()) for fn in program.cond_fns]
                values += [jnp.asarray(True)] * (width - len(values))
                rows.append(jnp.stack(values))
                _, reward, done = program._finalize(prev, cur)
                successes.append(jnp.asarray(done, bool).reshape(()))
                rewards.append(jnp.asarray(reward, jnp.float32).reshape(()))
        return SkillEval(jnp.stack(rows), jnp.stack(successes), jnp.stack(rewards))

    def step_table(self, conds: jax.Array) -> jax.Array:
        """T(σ, s) for every skill (Eq. 2)."""
        return kernels.next_skill(conds, jnp.asarray(self.prereq))

    def active(self, conds: jax.Array, target: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(active skill, on_cycle) reached from ``target`` (dense positions)."""
        return kernels.traverse(self.step_table(conds), target, self.depth + 1)

    def log_base_weights(self, conds: jax.Array, rho: jax.Array, eps: float) -> jax.Array:
        return kernels.log_base_weights(
            conds, jnp.asarray(self.has_cond), jnp.asarray(self.prereq), jnp.asarray(self.first_mention),
            jnp.asarray(self.same_prereq), rho, eps,
        )


def _static_prerequisite(skill: LoadedSkill, position: int, fn, states) -> int:
    try:
        value = fn(states)
    except Exception as error:  # noqa: BLE001 - report any failure with the skill's name
        raise ArchiveCompileError(
            f"skill {skill.name!r} (index {skill.index}): prerequisite function {position} failed: {type(error).__name__}: {error}"
        ) from error
    first = value[0] if isinstance(value, tuple) else value
    try:
        return int(np.asarray(first).reshape(()))
    except (TypeError, ValueError, jax.errors.ConcretizationTypeError):
        raise ArchiveCompileError(
            f"skill {skill.name!r} (index {skill.index}): prerequisite function {position} must return a constant "
            f"skill index like `return 5, 0.0, False`, got {value!r}"
        ) from None


def _check_signature(skill: LoadedSkill, sample_state) -> None:
    program = skill.program
    if not isinstance(program.cond_fns, tuple) or not isinstance(program.prereq_fns, tuple):
        raise ArchiveCompileError(f"skill {skill.name!r} (index {skill.index}): cond_fns and prereq_fns must be tuples")
    if len(program.cond_fns) != len(program.prereq_fns):
        raise ArchiveCompileError(
            f"skill {skill.name!r} (index {skill.index}): {len(program.cond_fns)} condition functions but "
            f"{len(program.prereq_fns)} prerequisite functions; they must pair up"
        )
    states = (sample_state, sample_state)
    for position, fn in enumerate(program.cond_fns, start=1):
        _check_condition(skill, f"condition function {position}", lambda fn=fn: fn(states))
    _check_finalize(skill, lambda: program._finalize(*states))


def _traced_shape(skill: LoadedSkill, what: str, thunk):
    try:
        return jax.eval_shape(thunk)
    except Exception as error:  # noqa: BLE001
        raise ArchiveCompileError(
            f"skill {skill.name!r} (index {skill.index}): {what} does not trace under jit: {type(error).__name__}: {error}"
        ) from error


def _check_condition(skill: LoadedSkill, what: str, thunk) -> None:
    _scalar_of_kind(skill, what, _traced_shape(skill, what, thunk), "b")


def _check_finalize(skill: LoadedSkill, thunk) -> None:
    shape = _traced_shape(skill, "_finalize", thunk)
    if not (isinstance(shape, tuple) and len(shape) == 3):
        raise ArchiveCompileError(f"skill {skill.name!r}: _finalize must return (skill_index, reward, done)")
    for label, leaf, kinds in (("reward", shape[1], "fiub"), ("done", shape[2], "b")):
        _scalar_of_kind(skill, f"_finalize's {label}", leaf, kinds)


def _scalar_of_kind(skill: LoadedSkill, what: str, leaf, kinds: str) -> None:
    dtype = np.dtype(getattr(leaf, "dtype", type(leaf)))
    shape = getattr(leaf, "shape", ())
    if tuple(shape) != () or dtype.kind not in kinds:
        wanted = "a boolean scalar" if kinds == "b" else "a numeric scalar"
        raise ArchiveCompileError(
            f"skill {skill.name!r} (index {skill.index}): {what} must return {wanted}, got shape {tuple(shape)} dtype {dtype}"
        )


def _find_cycle(table: list[list[int]]) -> list[int] | None:
    state = [0] * len(table)  # 0 new, 1 on the stack, 2 done
    for root in range(len(table)):
        if state[root]:
            continue
        stack, path = [(root, iter(table[root]))], [root]
        state[root] = 1
        while stack:
            node, children = stack[-1]
            child = next(children, None)
            if child is None:
                stack.pop()
                path.pop()
                state[node] = 2
            elif state[child] == 1:
                return path[path.index(child):] + [child]
            elif state[child] == 0:
                state[child] = 1
                stack.append((child, iter(table[child])))
                path.append(child)
    return None


def _longest_chain(table: list[list[int]]) -> int:
    """Edges on the longest prerequisite path of an acyclic table."""
    longest: dict[int, int] = {}
    for root in range(len(table)):
        stack = [(root, False)]
        while stack:
            node, expanded = stack.pop()
            if node in longest:
                continue
            if expanded:
                longest[node] = 1 + max((longest[c] for c in table[node]), default=-1)
            else:
                stack.append((node, True))
                stack.extend((c, False) for c in table[node] if c not in longest)
    return max(longest.values(), default=0)


def compile_archive(skills: Sequence[LoadedSkill], sample_state) -> ArchiveProgram:
    """Check ``skills`` against a real (unbatched) Craftax state and build the program."""
    if not skills:
        raise ArchiveCompileError("the archive is empty; it needs at least one skill (the seeds)")
    indices = [s.index for s in skills]
    if len(set(indices)) != len(indices):
        raise ArchiveCompileError(f"two skills share an index: {sorted(i for i in indices if indices.count(i) > 1)}")
    position = {index: p for p, index in enumerate(indices)}
    states = (sample_state, sample_state)
    table: list[list[int]] = []
    for skill in skills:
        _check_signature(skill, sample_state)
        row = []
        for i, fn in enumerate(skill.program.prereq_fns, start=1):
            target = _static_prerequisite(skill, i, fn, states)
            if target not in position:
                raise ArchiveCompileError(
                    f"skill {skill.name!r} (index {skill.index}): condition {i} names prerequisite index {target}, "
                    "which is not in the archive"
                )
            row.append(position[target])
        table.append(row)
    if (cycle := _find_cycle(table)) is not None:
        names = " -> ".join(skills[p].name for p in cycle)
        raise ArchiveCompileError(f"prerequisite cycle: {names}; a skill may not depend on itself")
    width = max(1, max(len(row) for row in table))
    k = len(skills)
    prereq = np.tile(np.arange(k, dtype=np.int32)[:, None], (1, width))
    has_cond = np.zeros((k, width), bool)
    for p, row in enumerate(table):
        prereq[p, : len(row)] = row
        has_cond[p, : len(row)] = True
    same = (prereq[:, :, None] == prereq[:, None, :]) & has_cond[:, :, None] & has_cond[:, None, :]
    earlier = np.tril(np.ones((width, width), bool), k=-1)
    first = has_cond & ~np.any(same & earlier[None, :, :], axis=-1)
    return ArchiveProgram(
        depth=_longest_chain(table),
        indices=tuple(indices),
        names=tuple(s.name for s in skills),
        programs=tuple(s.program for s in skills),
        prereq=prereq,
        has_cond=has_cond,
        first_mention=first,
        same_prereq=same,
    )
