"""What the learner reports across the Ray boundary, to the loop and to the commands'
progress displays: frozen records, read by attribute."""

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from codesharp.sharp.certified import CertifiedSkill


@dataclass(frozen=True)
class BrokenReward:
    """A skill version whose reward broke its promise in ``count`` training transitions (not
    finite, outside [0, assigned_reward], or paid without success; counted as 0 there)."""

    version: int
    count: int


@dataclass(frozen=True)
class Farming:
    """A skill version that succeeded on the first step of ``first_step_successes`` of its
    ``attempts`` begun with its success not holding (see ``learner.farming_share``)."""

    version: int
    attempts: int
    first_step_successes: int


@dataclass(frozen=True)
class TrainingSummary:
    """The learner after a call to train it: its counts, the last update's losses and the
    success rates (None where no update ran in the call), the mean return of the episodes
    that ended (a baseline's reward source; None otherwise), and the skills training found
    broken, by name."""

    updates: int
    env_steps: int
    sps: float | None = None
    loss: float | None = None
    entropy: float | None = None
    mean_rho: float | None = None
    rho: Mapping[str, float] = field(default_factory=dict)
    episode_return: float | None = None
    invalid_rewards: Mapping[str, BrokenReward] = field(default_factory=dict)
    farming: Mapping[str, Farming] = field(default_factory=dict)

    def event(self) -> dict[str, Any]:
        """The summary as a JSON progress event's fields, without the per-skill rates."""
        return {k: v for k, v in dataclasses.asdict(self).items() if k != "rho"}


@dataclass(frozen=True)
class LearnerStatus:
    """Where the learner actor stands: the checkpoint step it restored when it started
    (None: a fresh agent) and what kept others from restoring, its counts, the names of its
    archive's skills, and the last training call's summary (None before the first)."""

    restored_from: int | None
    restore_problems: tuple[str, ...]
    updates: int
    env_steps: int
    skills: tuple[str, ...]
    last_training: TrainingSummary | None = None


@dataclass(frozen=True)
class EvaluationView:
    """What a benchmark evaluation of the learner's current agent needs besides its
    snapshot: the skills it trains on, their success rates by name and its counts."""

    skills: "tuple[CertifiedSkill, ...]"
    rho: Mapping[str, float]
    updates: int
    env_steps: int
