"""The evaluations other parts of the system ask of the agent, on a snapshot of it.

Both take an :class:`AgentSnapshot` (parameters, optimiser state, the archive and goal
embeddings it was trained on), so a pool of evaluator processes can run them while the
learner keeps training.

- :func:`learnability` (paper §2.3): train a copy of the agent with the candidate as the
  fixed target of every environment for ``learner.learnability_episodes`` attempts and
  return its success rate over those attempts (accepted above ``learner.tau_learn``).
- :func:`zero_shot` (§2.4): the agent as it is, with one version of an archive skill as
  fixed target, on the worlds of a seed (the same seed for an elite and its mutation).
"""

import dataclasses
import math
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


def learnability(config: RunConfig, key: str, agent: AgentSnapshot, candidate: CertifiedSkill, goal: np.ndarray,
                 seed: int) -> RateResult:
    """Success rate of a copy of ``agent`` while it trains on the new skill ``candidate``."""
    skills = agent.skills + (candidate,)
    goals = np.concatenate([agent.goals, np.asarray(goal, np.float32).reshape(1, -1)])
    program = compile_certified(skills, key)
    env_config = dataclasses.replace(config.env, fixed_target=len(skills) - 1, open_ended=False)
    env = SharpEnv(program, env_config)
    updates = math.ceil(config.learner.learnability_episodes * env_config.target_timeout / config.ppo.rollout)
    run = jax.jit(make_learnability(config.network, config.ppo, env, goals, updates))
    successes, attempts = run(agent.params, agent.opt_state, jax.random.PRNGKey(seed))
    return RateResult.of(int(successes), int(attempts))
