"""Scoring of benchmark episodes: in-order milestone progress, rates and the score.

Progress (jittable): an episode's progress is the number of milestones reached so far, in
order. Milestone i is reached at the first step, no earlier than milestone i-1's, at which
it *counts*; then milestone i+1 is tested on the same step, and so on. What counts depends
on the milestone's kind (:class:`~codesharp.evaluation.benchmarks.Milestone`):

- an *accomplishment* (an item crafted or collected) latches from the first step its
  predicate holds, as Craftax's own achievement flags do: done before its turn (a torch
  crafted while preparing), it counts as soon as its turn comes;
- an *event* (eat, drink, kill, place, find) or a *move* between levels counts only at a
  step at or after the previous milestone at which its predicate holds.

Steps are 1-based (the first action is step 1); an unreached milestone has step -1.

Score (Table 1): ``exp(mean ln(1 + 100 r)) - 1`` over the milestone rates r
(:mod:`codesharp.evaluation.score`); ``score_unfloored`` is the plain geometric mean.
"""

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import NamedTuple

import numpy as np

from codesharp.evaluation.score import benchmark_score, geometric_mean_score


class Progress(NamedTuple):
    """In-order milestone tracking of a batch of E episodes over M milestones."""

    reached: object
    """int[E]: milestones reached so far, in order."""
    reached_at: object
    """int[E, M]: the step each milestone was reached at (-1: not yet)."""
    happened: object
    """bool[E, M]: accomplishments that have happened, in any order (latched)."""


def start_progress(episodes: int, milestones: int) -> Progress:
    """Nothing reached, nothing happened."""
    import jax.numpy as jnp  # deferred: reading and scoring results needs no JAX

    return Progress(
        jnp.zeros((episodes,), jnp.int32),
        jnp.full((episodes, milestones), -1, jnp.int32),
        jnp.zeros((episodes, milestones), bool),
    )


def advance(progress: Progress, flags, latches: Sequence[bool], step) -> Progress:
    """One step of in-order tracking for a batch of episodes.

    flags: bool[E, M] this step's predicates; latches: per milestone, whether it is an
    accomplishment (latched) rather than an event or a move; step: the step number (int scalar).
    """
    import jax.numpy as jnp

    num = flags.shape[-1]
    lanes = jnp.arange(flags.shape[0])
    latched = jnp.asarray(np.asarray(latches, bool))
    happened = progress.happened | (flags & latched)
    counts = jnp.where(latched, happened, flags)
    reached, reached_at = progress.reached, progress.reached_at
    for _ in range(num):  # at most M milestones can be reached in one step
        current = jnp.minimum(reached, num - 1)
        hit = (reached < num) & counts[lanes, current]
        reached_at = reached_at.at[lanes, current].set(jnp.where(hit, step, reached_at[lanes, current]))
        reached = reached + hit.astype(reached.dtype)
    return Progress(reached, reached_at, happened)


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a success rate (95 % by default)."""
    if trials <= 0:
        return 0.0, 1.0
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class MilestoneResult:
    """How often a milestone was reached over ``episodes`` (in order, as the scorer counts),
    with the rate's 95 % Wilson interval."""

    name: str
    successes: int
    episodes: int
    rate: float
    low: float
    high: float
    mean_step: float | None
    """Mean step at which the episodes that reached it did (None: none did)."""

    def as_dict(self) -> dict:
        """The result as JSON fields."""
        return asdict(self)


@dataclass(frozen=True)
class BenchmarkResult:
    """One agent's evaluation on a benchmark: its score, each milestone's result and when
    each episode reached each milestone."""

    benchmark: str
    episodes: int
    max_steps: int
    score: float
    """Table 1's score: ``exp(mean ln(1 + 100 r)) - 1`` over the milestone rates."""
    score_unfloored: float
    """The plain geometric mean of the rates in percent (0 if one milestone is never reached)."""
    milestones: tuple[MilestoneResult, ...]
    reached_at: tuple[tuple[int, ...], ...]
    """Per episode, the step each milestone was reached at (-1: not reached)."""

    @property
    def furthest(self) -> tuple[int, ...]:
        """Per episode: how many milestones it reached, in order."""
        return tuple(sum(step >= 0 for step in episode) for episode in self.reached_at)

    def as_dict(self) -> dict:
        return {
            "score": self.score,
            "score_unfloored": self.score_unfloored,
            "episodes": self.episodes,
            "max_steps": self.max_steps,
            "milestones": [m.as_dict() for m in self.milestones],
            "furthest": list(self.furthest),
        }


def score_episodes(benchmark: str, names: Sequence[str], reached_at: np.ndarray, max_steps: int) -> BenchmarkResult:
    """Rates, intervals and scores from ``reached_at`` [E, M] (-1: not reached)."""
    reached_at = np.asarray(reached_at)
    episodes = reached_at.shape[0]
    milestones = []
    for j, name in enumerate(names):
        hit = reached_at[:, j] >= 0
        count = int(hit.sum())
        low, high = wilson_interval(count, episodes)
        milestones.append(
            MilestoneResult(
                name,
                count,
                episodes,
                count / episodes if episodes else 0.0,
                low,
                high,
                float(reached_at[hit, j].mean()) if count else None,
            )
        )
    rates = [m.rate for m in milestones]
    return BenchmarkResult(
        benchmark=benchmark,
        episodes=episodes,
        max_steps=max_steps,
        score=benchmark_score(rates),
        score_unfloored=geometric_mean_score(rates),
        milestones=tuple(milestones),
        reached_at=tuple(tuple(int(x) for x in row) for row in reached_at),
    )
