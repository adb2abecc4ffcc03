"""The archive compiler: K skill artifacts -> one vectorised program (paper §2.2, §2.5).

Skills enter as :class:`~codesharp.sharp.artifact.SkillArtifact` (exported StableHLO the
sandbox checked and signed); no skill Python runs here. Every skill is evaluated densely
at each step on a batch of transitions (all condition functions and success conditions,
stacked into arrays) and the kernels gather from those arrays: no per-skill
``lax.switch``, whose trace time grows super-linearly with K. Skills are addressed by their
stable archive index; the program maps them to dense positions 0..K-1 in the order given.

What can be checked before jitting is, from the artifacts alone: each artifact belongs to
its skill, prerequisite indices exist, and the static prerequisite graph is acyclic.
Violations raise :class:`ArchiveCompileError` naming the skill. Rewards are bounded: a
reward that is not finite becomes 0 (and is flagged in ``SkillEval.invalid``), any other
is clipped to ``±policy.MAX_REWARD``.
"""

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from codesharp.sharp import kernels
from codesharp.sharp.policy import MAX_REWARD
from codesharp.sharp.artifact import SkillArtifact, export_trusted, input_paths, load_artifact, state_template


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
    reward: jax.Array  # [B, K] float: each skill's reward, finite and bounded
    invalid: jax.Array  # [B, K] bool: the skill's reward was not finite (it counts as 0, success as False)


@dataclass(frozen=True)
class ArchiveProgram:
    """A compiled archive. Array fields are static tables; :meth:`evaluate` is pure."""

    indices: tuple[int, ...]  # dense position -> stable skill index
    names: tuple[str, ...]
    artifacts: tuple[SkillArtifact, ...]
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
        reward = jnp.stack(rewards, axis=1)
        finite = jnp.isfinite(reward)
        return SkillEval(
            conds=jnp.stack(rows, axis=1),
            success=jnp.stack(successes, axis=1) & finite,
            reward=jnp.where(finite, jnp.clip(reward, -MAX_REWARD, MAX_REWARD), 0.0),
            invalid=~finite,
        )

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


def compile_archive(skills: Sequence[LoadedSkill]) -> ArchiveProgram:
    """Check ``skills`` (from their artifacts alone) and build the program."""
    if not skills:
        raise ArchiveCompileError("the archive is empty; it needs at least one skill (the seeds)")
    indices = [s.index for s in skills]
    if len(set(indices)) != len(indices):
        raise ArchiveCompileError(f"two skills share an index: {sorted(i for i in indices if indices.count(i) > 1)}")
    position = {index: p for p, index in enumerate(indices)}
    table: list[list[int]] = []
    for skill in skills:
        if skill.artifact.skill_index != skill.index:
            raise ArchiveCompileError(
                f"skill {skill.name!r} (index {skill.index}): its artifact was exported for index {skill.artifact.skill_index}"
            )
        row = []
        for i, target in enumerate(skill.artifact.prerequisites, start=1):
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
        artifacts=tuple(s.artifact for s in skills),
        prereq=prereq,
        has_cond=has_cond,
        first_mention=first,
        same_prereq=same,
    )


def compile_trusted(sources: Sequence[tuple[int, str, str]]) -> ArchiveProgram:
    """The program of ``(index, name, code)`` skills the project itself wrote (library,
    benches, tests), exported here. FM-written code goes through the sandbox instead."""
    template = state_template()
    return compile_archive([LoadedSkill(index, name, load_artifact(export_trusted(code, template), template))
                            for index, name, code in sources])
