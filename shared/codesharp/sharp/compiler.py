"""The archive compiler: K skill artifacts -> one vectorised program (paper §2.2, §2.5).

Skills enter as :class:`~codesharp.sharp.artifact.SkillArtifact` (exported StableHLO the
sandbox checked and signed); no skill Python runs here. Every skill is evaluated densely
at each step on a batch of transitions (all condition functions and success conditions,
stacked into arrays) and the kernels gather from those arrays: no per-skill
``lax.switch``, whose trace time grows super-linearly with K. Skills are addressed by their
stable archive index; the program maps them to dense positions 0..K-1 in the order given.

What can be checked before jitting is, from the artifacts alone: each artifact belongs to
its skill, prerequisite indices exist, and the static prerequisite graph is acyclic.
Violations raise :class:`ArchiveCompileError` naming the skill. Rewards keep the promise
a skill declares, on every transition: within ``[0, assigned_reward]`` and 0 unless the
skill succeeds. A reward that breaks it (or is not finite) counts as 0, the success as
False, and is flagged in ``SkillEval.invalid`` (the learner quarantines such a skill).
"""

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from codesharp.sharp import kernels
from codesharp.sharp.artifact import SkillArtifact, export_trusted, input_paths, load_artifact, state_template


def keeps_promise(reward, success, assigned):
    """Where a reward keeps its skill's promise: finite, within ``[0, assigned]`` (a float32
    rounding above it allowed) and 0 unless the skill succeeds (every skill of the paper pays
    ``jnp.where(success, assigned_reward, 0.0)``). Broadcasts; NumPy or JAX arrays."""
    xp = jnp if isinstance(reward, jax.Array) else np
    return xp.isfinite(reward) & (reward >= 0) & (reward <= assigned * (1 + 1e-6)) & (success | (reward == 0))


class ArchiveCompileError(ValueError):
    """A skill that cannot be compiled into the archive program; names the skill."""


@dataclass(frozen=True)
class LoadedSkill:
    """A skill's artifact with the identity the archive gives it."""

    index: int
    name: str
    artifact: SkillArtifact


class SkillEval(NamedTuple):
    """All skills evaluated on a batch of transitions (prev, cur)."""

    conds: jax.Array  # [B, K, M] bool, padding True
    success: jax.Array  # [B, K] bool: φ_k(prev, cur)
    reward: jax.Array  # [B, K] float: each skill's reward, in [0, assigned_reward], 0 unless it succeeds
    invalid: jax.Array  # [B, K] bool: the reward broke that promise or was not finite (0, success False)


class Tables(NamedTuple):
    """The traversal and sampling tables of one *selection* of a program's slots, as data
    (so changing the selection never recompiles): which slot stands for each skill."""

    prereq: jax.Array  # [C, M] int32 slot of each condition's prerequisite (padding: the slot itself)
    has_cond: jax.Array  # [C, M] bool
    first_mention: jax.Array  # [C, M] bool
    same_prereq: jax.Array  # [C, M, M] bool
    enabled: jax.Array  # [C] bool: the selected slots, the only ones drawn as targets
    depth: jax.Array  # int32: longest prerequisite chain (edges), bounds the traversal


@dataclass(frozen=True)
class ArchiveProgram:
    """A compiled archive of skill *slots*: one per skill, or several versions of a skill
    (an elite and its mutations) at the same stable index. Arrays are ``capacity`` slots
    wide; slots past the artifacts hold no skill. :meth:`evaluate` is pure, and which
    slots make up the archive is data (:meth:`tables`)."""

    indices: tuple[int, ...]  # slot -> stable skill index
    names: tuple[str, ...]
    artifacts: tuple[SkillArtifact, ...]
    capacity: int
    width: int  # conditions per skill, M

    @property
    def num_skills(self) -> int:
        """Slots in every per-skill array (the capacity)."""
        return self.capacity

    @property
    def max_conditions(self) -> int:
        return self.width

    def position(self, index: int) -> int:
        """First slot of the skill with stable ``index``."""
        return self.indices.index(index)

    def default_selection(self) -> tuple[int, ...]:
        """The first slot of each distinct skill."""
        return tuple(self.indices.index(i) for i in dict.fromkeys(self.indices))

    def evaluate(self, prev, cur) -> SkillEval:
        """Every condition, success condition and reward on a batch of transitions
        (``prev`` and ``cur`` batched Craftax states with one leading axis)."""
        paths = input_paths(prev)
        leaves = dict(zip(paths, jax.tree_util.tree_leaves((prev, cur)), strict=True))
        batch = jax.tree_util.tree_leaves(cur)[0].shape[0]
        width = self.max_conditions
        rows, successes, rewards = [], [], []
        for artifact in self.artifacts:
            conds, reward, done = artifact.evaluate(leaves)
            rows.append(jnp.concatenate([conds, jnp.ones((batch, width - conds.shape[1]), bool)], axis=1))
            successes.append(done)
            rewards.append(reward)
        empty = self.capacity - len(self.artifacts)
        reward = jnp.concatenate([jnp.stack(rewards, axis=1), jnp.zeros((batch, empty))], axis=1)
        success = jnp.concatenate([jnp.stack(successes, axis=1), jnp.zeros((batch, empty), bool)], axis=1)
        kept = keeps_promise(reward, success, self.promised)
        return SkillEval(
            conds=jnp.concatenate([jnp.stack(rows, axis=1), jnp.ones((batch, empty, width), bool)], axis=1),
            success=success & kept,
            reward=jnp.where(kept, reward, 0.0),
            invalid=~kept,
        )

    @property
    def promised(self) -> jax.Array:
        """[capacity] each slot's ``assigned_reward`` (0 for the padding)."""
        rewards = [a.assigned_reward for a in self.artifacts] + [0.0] * (self.capacity - len(self.artifacts))
        return jnp.asarray(rewards, jnp.float32)

    def tables(self, selection: Sequence[int] | None = None) -> Tables:
        """The tables of ``selection`` (slots, one per skill; default
        :meth:`default_selection`): a prerequisite names the selected slot of its skill
        (an unselected skill's first slot). Raises :class:`ArchiveCompileError` when a
        selected skill names one that is not selected, or the selection has a cycle."""
        selection = self.default_selection() if selection is None else tuple(selection)
        chosen = {self.indices[p]: p for p in selection}
        if len(chosen) != len(selection) or any(not 0 <= p < len(self.artifacts) for p in selection):
            raise ArchiveCompileError(f"selection {list(selection)} must name distinct skills' slots of this program")
        slot_of = {index: chosen.get(index, self.indices.index(index)) for index in self.indices}
        table = [[slot_of[t] for t in artifact.prerequisites] for artifact in self.artifacts]
        for p in selection:
            missing = [t for t in self.artifacts[p].prerequisites if t not in chosen]
            if missing:
                raise ArchiveCompileError(
                    f"skill {self.names[p]!r} (index {self.indices[p]}) needs prerequisite "
                    f"index {missing[0]}, which the selection leaves out"
                )
        if (cycle := _find_cycle(table)) is not None and all(p in selection for p in cycle):
            raise ArchiveCompileError(
                f"prerequisite cycle: {' -> '.join(self.names[p] for p in cycle)}; a skill may not depend on itself"
            )
        depth = len(table) if cycle is not None else _longest_chain(table)
        c, m = self.capacity, self.width
        prereq = np.tile(np.arange(c, dtype=np.int32)[:, None], (1, m))
        has_cond = np.zeros((c, m), bool)
        for p, row in enumerate(table):
            prereq[p, : len(row)] = row
            has_cond[p, : len(row)] = True
        same = (prereq[:, :, None] == prereq[:, None, :]) & has_cond[:, :, None] & has_cond[:, None, :]
        earlier = np.tril(np.ones((m, m), bool), k=-1)
        enabled = np.zeros(c, bool)
        enabled[list(selection)] = True
        return Tables(
            prereq, has_cond, has_cond & ~np.any(same & earlier[None, :, :], axis=-1), same, enabled, np.int32(depth)
        )

    @staticmethod
    def step_table(conds: jax.Array, tables: Tables) -> jax.Array:
        """T(σ, s) for every slot (Eq. 2)."""
        return kernels.next_skill(conds, tables.prereq)

    def active(self, conds: jax.Array, target: jax.Array, tables: Tables) -> tuple[jax.Array, jax.Array]:
        """(active slot, on_cycle) reached from ``target`` (a slot)."""
        return kernels.traverse(self.step_table(conds, tables), target, tables.depth + 1)

    @staticmethod
    def log_base_weights(conds: jax.Array, rho: jax.Array, eps: float, tables: Tables) -> jax.Array:
        """Eq. 3's log B_j [K] of every skill as the next target, from the world's
        conditions [K, M] and the success rates ``rho`` [K] (``eps``: Eq. 3's ε in
        log(ρ + ε)), under the selection ``tables``."""
        return kernels.log_base_weights(
            conds, tables.has_cond, tables.prereq, tables.first_mention, tables.same_prereq, rho, eps
        )


def slot_capacity(slots: int) -> int:
    """Array width for ``slots`` skill slots: the next power of two (at least 16), so an
    archive that grows keeps its state's shapes, and the programs shaped by them, for a
    while (the demo's archive, candidates and variants stay within 16: measured, its
    growth past 8 slots cost a second compile of the shared rollout, 74 s)."""
    return max(16, 1 << max(0, slots - 1).bit_length())


def condition_width(conditions: int) -> int:
    """Condition columns for skills of at most ``conditions`` conditions: the next power of
    two (at least 4), so that the programs shaped by it serve a growing archive."""
    return max(4, 1 << max(0, conditions - 1).bit_length())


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
                return path[path.index(child) :] + [child]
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


def compile_archive(skills: Sequence[LoadedSkill], capacity: int | None = None) -> ArchiveProgram:
    """Check ``skills`` (from their artifacts alone) and build the program: one slot per
    entry, in order; entries sharing an index are versions of one skill (the first is the
    default). ``capacity`` (default: exactly the slots) pads the arrays."""
    if not skills:
        raise ArchiveCompileError("the archive is empty; it needs at least one skill (the seeds)")
    names: dict[int, str] = {}
    for skill in skills:
        if names.setdefault(skill.index, skill.name) != skill.name:
            raise ArchiveCompileError(
                f"two skills share an index ({skill.index}): {names[skill.index]!r} and {skill.name!r}"
            )
        if skill.artifact.skill_index != skill.index:
            raise ArchiveCompileError(
                f"skill {skill.name!r} (index {skill.index}): its artifact was exported for index "
                f"{skill.artifact.skill_index}"
            )
        for i, target in enumerate(skill.artifact.prerequisites, start=1):
            if target not in names and all(s.index != target for s in skills):
                raise ArchiveCompileError(
                    f"skill {skill.name!r} (index {skill.index}): condition {i} names prerequisite index {target}, "
                    "which is not in the archive"
                )
    capacity = len(skills) if capacity is None else capacity
    if capacity < len(skills):
        raise ArchiveCompileError(f"capacity {capacity} is below the {len(skills)} slots")
    program = ArchiveProgram(
        indices=tuple(s.index for s in skills),
        names=tuple(s.name for s in skills),
        artifacts=tuple(s.artifact for s in skills),
        capacity=capacity,
        width=condition_width(max(len(s.artifact.prerequisites) for s in skills)),
    )
    program.tables()  # the default selection must be a usable archive
    return program


def compile_trusted(sources: Sequence[tuple[int, str, str]]) -> ArchiveProgram:
    """The program of ``(index, name, code)`` skills the project itself wrote (library,
    benches, tests), exported here. FM-written code goes through the sandbox instead."""
    template = state_template()
    return compile_archive(
        [
            LoadedSkill(index, name, load_artifact(export_trusted(code, template), template))
            for index, name, code in sources
        ]
    )
