"""The evaluations other parts of the system ask of the agent, on a snapshot of it.

Both take an :class:`AgentSnapshot` (parameters, optimiser state, the archive and goal
embeddings it was trained on), so a pool of evaluator processes can run them while the
learner keeps training.

- :func:`learnability` (paper §2.3): train one copy of the agent on the candidates (each
  the fixed target of its share of the environments) for ``learner.learnability_episodes``
  attempts per environment and return each candidate's success rate over its attempts
  (accepted above ``learner.tau_learn``). One program per iteration, not one per candidate.
- :func:`zero_shot` (§2.4): the agent as it is, with one version of an archive skill as
  fixed target, on the worlds of a seed (the same seed for an elite and its mutation).
"""

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import jax
import numpy as np

from codesharp.config import RunConfig
from codesharp.sharp.wrapper import SharpEnv
from codesharp_learner.evaluate import make_learnability, make_zero_shot, wilson_interval
from codesharp_learner.skills import CertifiedSkill, compile_certified, replace_version


@dataclass(frozen=True)
class AgentSnapshot:
    params: Any
    opt_state: Any
    skills: tuple[CertifiedSkill, ...]
    goals: np.ndarray


@dataclass(frozen=True)
class RateResult:
    """A success rate with its 95 % Wilson interval."""

    successes: int
    trials: int
    low: float
    high: float

    @classmethod
    def of(cls, successes: int, trials: int) -> "RateResult":
        return cls(int(successes), int(trials), *wilson_interval(int(successes), int(trials)))

    @property
    def rate(self) -> float:
        return self.successes / self.trials if self.trials else 0.0

    def as_dict(self) -> dict[str, float]:
        return {"rate": self.rate, **dataclasses.asdict(self)}


def accepts(config: RunConfig, result: RateResult) -> bool:
    """The learnability decision: success rate above ``learner.tau_learn``."""
    return result.rate > config.learner.tau_learn


def zero_shot(config: RunConfig, key: str, agent: AgentSnapshot, variant: CertifiedSkill, seed: int,
              episodes: int | None = None, max_steps: int | None = None) -> RateResult:
    """Success of ``agent`` with ``variant`` (a version of one of its skills) as target."""
    skills = replace_version(agent.skills, variant)
    if len(skills) != len(agent.skills):
        raise ValueError(f"{variant.name} (index {variant.index}) is not in the archive")
    program = compile_certified(skills, key)
    env = SharpEnv(program, config.env)
    episodes = episodes or config.learner.zero_shot_episodes
    evaluate = jax.jit(make_zero_shot(config.network, env, agent.goals, episodes,
                                      max_steps or config.learner.zero_shot_max_steps), static_argnums=2)
    succeeded = evaluate(agent.params, jax.random.PRNGKey(seed), program.position(variant.index))
    return RateResult.of(int(np.sum(succeeded)), episodes)


def learnability(config: RunConfig, key: str, agent: AgentSnapshot, candidates: Sequence[CertifiedSkill],
                 goals: np.ndarray, seed: int) -> list[RateResult]:
    """Success rate on each new skill of ``candidates`` (goal embeddings ``goals``) of one
    copy of ``agent`` trained on all of them at once (environments split between them),
    as the paper trains one copy "on the candidate SHARP skills"."""
    if not candidates:
        return []
    skills = agent.skills + tuple(candidates)
    all_goals = np.concatenate([agent.goals, np.asarray(goals, np.float32).reshape(len(candidates), -1)])
    program = compile_certified(skills, key)
    positions = tuple(range(len(agent.skills), len(skills)))
    env_config = dataclasses.replace(config.env, fixed_targets=positions, open_ended=False)
    env = SharpEnv(program, env_config)
    updates = math.ceil(config.learner.learnability_episodes * env_config.target_timeout / config.ppo.rollout)
    run = jax.jit(make_learnability(config.network, config.ppo, env, all_goals, updates))
    successes, attempts = run(agent.params, agent.opt_state, jax.random.PRNGKey(seed))
    return [RateResult.of(int(s_), int(a)) for s_, a in zip(successes, attempts, strict=True)]
