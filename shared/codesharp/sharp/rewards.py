"""Where the learner's reward comes from (``env.reward``): the one switch between the
CODE-SHARP agent and the paper's PPO baselines (§3.2), which otherwise share the network,
PPO, environments and budget.

- ``archive``: the archive's rewards, α(active)·r_active (Eq. 4): CODE-SHARP itself;
- ``craftax``: Craftax's own reward of the transition (each achievement unlocked, weighted
  as Craftax weighs it, plus a tenth of the health change): the paper's "pretrained agent";
- ``milestones:<benchmark>``: 1 each time the next milestone of the benchmark is reached in
  order (the tracking of :mod:`codesharp.evaluation.scoring`): the paper's task experts.

A baseline trains on an archive of one goal that never completes
(:data:`BASELINE_GOAL_CODE`), so its policy's goal input is one constant embedding and the
targets, traversal and resets of :class:`~codesharp.sharp.wrapper.SharpEnv` run unchanged.
The baselines' reward state (episode returns, milestone progress) resets with the episode.
"""

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from craftax.craftax.constants import ACHIEVEMENT_REWARD_MAP

from codesharp.evaluation.benchmarks import BENCHMARKS, Benchmark, milestone_flags
from codesharp.evaluation.scoring import Progress, advance, start_progress

ARCHIVE = "archive"
CRAFTAX = "craftax"
MILESTONES = "milestones:"

#: The one skill of a baseline's archive: no conditions, never completes, pays nothing.
BASELINE_GOAL_NAME = "BaselineGoal"
BASELINE_GOAL_CODE = '''class Skill:
    """A baseline's only goal: it never completes and pays nothing (the reward is the baseline's)."""

    def __init__(self):
        self.parent_skill_index = 0
        self.assigned_reward = 1.0
        self.cond_fns = ()
        self.prereq_fns = ()

    def _finalize(self, prev, cur):
        success = cur.inventory.wood < 0
        return self.parent_skill_index, jnp.where(success, self.assigned_reward, 0.0), success
'''


class RewardState(NamedTuple):
    """What a baseline's reward carries from step to step, per environment."""

    episode_return: jax.Array
    """[N] reward since the episode began."""
    progress: Progress | None
    """Milestones reached in order (None unless the source is a benchmark's)."""


def craftax_reward(prev, cur) -> jax.Array:
    """Craftax's reward of one transition (its ``craftax_step``'s formula): the weights of
    the achievements unlocked in it, plus 0.1 × the change of health."""
    unlocked = cur.achievements.astype(jnp.int32) - prev.achievements.astype(jnp.int32)
    return (unlocked * ACHIEVEMENT_REWARD_MAP).sum() + 0.1 * (cur.player_health - prev.player_health)


class RewardSource(NamedTuple):
    """``init(n) -> state`` (None for the archive's), ``pay(state, prev, cur, archive_reward)
    -> (state, reward [N])`` and ``restart(state, done [N]) -> (state, ended_returns [N])``
    (the return of each episode that ended, 0 elsewhere)."""

    name: str
    init: Callable
    pay: Callable
    restart: Callable


def reward_source(source: str) -> RewardSource:
    """The pure functions of ``source`` (see the module docstring; ``SharpEnvConfig``
    validates the name)."""
    if source == ARCHIVE:
        return RewardSource(
            source,
            lambda n: None,
            lambda state, prev, cur, archive: (state, archive),
            lambda state, done: (state, jnp.zeros(done.shape, jnp.float32)),
        )
    if source == CRAFTAX:
        return _tracked(source, None)
    if source.startswith(MILESTONES) and source[len(MILESTONES) :] in BENCHMARKS:
        return _tracked(source, BENCHMARKS[source[len(MILESTONES) :]])
    raise ValueError(f"unknown reward source {source!r}")


def _tracked(name: str, benchmark: Benchmark | None) -> RewardSource:
    flags_of = jax.vmap(milestone_flags(benchmark)) if benchmark else None

    def init(n: int) -> RewardState:
        return RewardState(
            jnp.zeros((n,), jnp.float32), start_progress(n, len(benchmark.milestones)) if benchmark else None
        )

    def pay(state: RewardState, prev, cur, archive_reward):
        if benchmark:  # the step number is not needed: the reward is the count of milestones newly reached
            progress = advance(state.progress, flags_of(prev, cur), benchmark.latches, jnp.int32(0))
            reward = (progress.reached - state.progress.reached).astype(jnp.float32)
        else:
            progress, reward = state.progress, jax.vmap(craftax_reward)(prev, cur).astype(jnp.float32)
        return RewardState(state.episode_return + reward, progress), reward

    def restart(state: RewardState, done):
        ended = jnp.where(done, state.episode_return, 0.0)
        fresh = init(done.shape[0])
        kept = jax.tree.map(
            lambda new, old: jnp.where(done.reshape((-1,) + (1,) * (old.ndim - 1)), new, old), fresh, state
        )
        return kept, ended

    return RewardSource(name, init, pay, restart)
