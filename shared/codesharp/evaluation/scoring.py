"""Scoring of benchmark episodes: in-order milestone progress, rates and the score.

Progress (jittable): an episode's progress is the number of milestones reached so far, in
order. At each step, milestone ``progress`` is reached if its predicate holds, then the
next one is tested on the same step, and so on: milestone i is reached at the first step
no earlier than milestone i-1's at which its predicate holds. Steps are 1-based (the
first action is step 1); an unreached milestone has step -1.

Score (paper §3.2): the geometric mean of the per-milestone success rates, in percent.
The paper does not say how a zero rate enters it, and one zero would make any geometric
mean zero, hiding every other milestone. We report both: ``score`` floors each rate at
``1 / (2E)`` for E episodes (half an episode: below anything observable, and it shrinks
with more episodes), and ``score_unfloored`` is the plain geometric mean (zero as soon as
one milestone is never reached).
"""

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np


def advance(progress, reached_at, flags, step):
    """One step of in-order tracking for a batch of episodes.

    progress: int[E] milestones reached so far; reached_at: int[E, M] (-1 unreached);
    flags: bool[E, M] this step's predicates; step: the step number (int scalar).
    """
    import jax.numpy as jnp

    num = flags.shape[-1]
    lanes = jnp.arange(flags.shape[0])
    for _ in range(num):  # at most M milestones can be reached in one step
        current = jnp.minimum(progress, num - 1)
        hit = (progress < num) & flags[lanes, current]
        reached_at = reached_at.at[lanes, current].set(jnp.where(hit, step, reached_at[lanes, current]))
        progress = progress + hit.astype(progress.dtype)
    return progress, reached_at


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
    name: str
    successes: int
    episodes: int
    rate: float
    low: float
    high: float
    mean_step: float | None
    """Mean step at which the episodes that reached it did (None: none did)."""

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class BenchmarkResult:
    benchmark: str
    episodes: int
    max_steps: int
    score: float
    score_unfloored: float
    milestones: tuple[MilestoneResult, ...]
    reached_at: tuple[tuple[int, ...], ...]
    """Per episode, the step each milestone was reached at (-1: not reached)."""

    @property
    def furthest(self) -> tuple[int, ...]:
        """Per episode: how many milestones it reached, in order."""
        return tuple(sum(step >= 0 for step in episode) for episode in self.reached_at)

    def as_dict(self) -> dict:
        return {"score": self.score, "score_unfloored": self.score_unfloored, "episodes": self.episodes,
                "max_steps": self.max_steps, "milestones": [m.as_dict() for m in self.milestones],
                "furthest": list(self.furthest)}


def geometric_mean_percent(rates: Sequence[float], floor: float = 0.0) -> float:
    """100 × the geometric mean of ``rates``, each first raised to at least ``floor``."""
    if not rates:
        return 0.0
    clipped = [max(r, floor) for r in rates]
    if min(clipped) <= 0:
        return 0.0
    return 100.0 * math.exp(sum(math.log(r) for r in clipped) / len(clipped))


def score_episodes(benchmark: str, names: Sequence[str], reached_at: np.ndarray, max_steps: int) -> BenchmarkResult:
    """Rates, intervals and scores from ``reached_at`` [E, M] (-1: not reached)."""
    reached_at = np.asarray(reached_at)
    episodes = reached_at.shape[0]
    milestones = []
    for j, name in enumerate(names):
        hit = reached_at[:, j] >= 0
        count = int(hit.sum())
        low, high = wilson_interval(count, episodes)
        milestones.append(MilestoneResult(name, count, episodes, count / episodes if episodes else 0.0, low, high,
                                          float(reached_at[hit, j].mean()) if count else None))
    rates = [m.rate for m in milestones]
    return BenchmarkResult(
        benchmark=benchmark, episodes=episodes, max_steps=max_steps,
        score=geometric_mean_percent(rates, floor=1.0 / (2 * max(episodes, 1))),
        score_unfloored=geometric_mean_percent(rates),
        milestones=tuple(milestones), reached_at=tuple(tuple(int(x) for x in row) for row in reached_at),
    )
