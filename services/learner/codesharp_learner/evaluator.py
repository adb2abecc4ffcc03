"""The evaluations other parts of the system ask of the agent, on a snapshot of it.

Both take an :class:`AgentSnapshot` (parameters, optimiser state, the archive and goal
embeddings it was trained on) and the :class:`~codesharp_learner.programs.ArchivePrograms`
of a layout holding the skills they need, and run its one ``collect`` program with the
mode as data, so a pool of evaluator processes can run them while the learner keeps
training, on the program the learner will train on next.

- :func:`learnability` (paper §2.3): train a copy of the agent per candidate (the
  candidate the fixed target of every environment, an episode one attempt, the other
  candidates not in its archive) for ``learner.learnability_episodes`` attempts per
  environment and return each candidate's success rate over its attempts (accepted above
  ``learner.tau_learn``). The copies run one after another on the same program, from the
  same worlds, so candidates neither interfere nor get different luck.
- :func:`zero_shot` (§2.4): the agent as it is, with each of several versions of an archive
  skill as fixed target, every version on the same worlds of a seed (the elite and its
  mutations are compared on them); several versions share a rollout when the environments
  outnumber the episodes.
"""

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from codesharp.config import RunConfig
from codesharp.evaluation.scoring import wilson_interval
from codesharp.sharp.certified import CertifiedSkill
from codesharp_learner.programs import ArchivePrograms, Layout, copied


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


def _copy_of(programs: ArchivePrograms, agent: AgentSnapshot, rng, selected: Sequence[int], mode, world_keys=None):
    """A fresh-world training state for a copy of ``agent`` on the ``selected`` slots."""
    state = programs.fns.init(
        rng, programs.tables(selected), mode, programs.layout.goal_array(), agent.params, agent.opt_state, world_keys
    )
    return copied(state)


def covering(layout: Layout, agent: AgentSnapshot, versions: Sequence[CertifiedSkill]) -> Layout:
    """``layout`` when it holds the agent's archive and ``versions`` (taken from it), else
    a layout of exactly those (the archive changed since ``layout`` was built)."""
    if layout.holds(tuple(agent.skills) + tuple(versions)):
        return layout
    return Layout.of(agent.skills, agent.goals, [(v, layout.goals[layout.slot(v)]) for v in versions])


def prepare(config: RunConfig, programs: ArchivePrograms, like: AgentSnapshot) -> None:
    """Compile ``programs`` (both) for agents shaped like ``like`` before they exist."""
    state = _copy_of(programs, like, jax.random.PRNGKey(0), programs.program.default_selection(), programs.env.mode())
    _, batch = programs.collect.compile(state)
    programs.learn.compile(state.params, state.opt_state, state.rng, batch)


def learnability(
    config: RunConfig, programs: ArchivePrograms, agent: AgentSnapshot, candidates: Sequence[CertifiedSkill], seed: int
) -> list[RateResult]:
    """Success rate on each of ``candidates`` of its own copy of ``agent``, trained with it
    as every environment's target from the worlds of ``seed``; ``programs``' layout holds
    the agent's archive and the candidates."""
    return [_learn_copy(config, programs, agent, candidate, seed) for candidate in candidates]


def _learn_copy(
    config: RunConfig, programs: ArchivePrograms, agent: AgentSnapshot, candidate: CertifiedSkill, seed: int
) -> RateResult:
    layout = programs.layout
    (target,) = layout.selection([candidate])
    mode = programs.env.mode((target,), episodic=True)
    state = _copy_of(programs, agent, jax.random.PRNGKey(seed), layout.selection(agent.skills) + (target,), mode)
    updates = math.ceil(config.learner.learnability_episodes * config.env.target_timeout / config.ppo.rollout)
    successes = attempts = 0
    for _ in range(updates):
        state, metrics = programs.update(state)
        successes, attempts = successes + metrics.successes, attempts + metrics.attempts
    return RateResult.of(int(np.asarray(successes)[target]), int(np.asarray(attempts)[target]))


def zero_shot_lanes(versions: int, episodes: int, num_envs: int) -> list[np.ndarray]:
    """Per rollout round, each environment's (version, episode) pair as one flat index
    ``version * episodes + episode`` (-1: the environment idles in that round)."""
    pairs = np.arange(versions * episodes)
    rounds = math.ceil(len(pairs) / num_envs)
    padded = np.full(rounds * num_envs, -1)
    padded[: len(pairs)] = pairs
    return list(padded.reshape(rounds, num_envs))


def first_attempt_won(ended: np.ndarray, won: np.ndarray) -> np.ndarray:
    """[N] whether each environment's first attempt (ended [T, N], won [T, N]) succeeded."""
    first = np.argmax(ended, axis=0)
    return ended.any(axis=0) & won[first, np.arange(ended.shape[1])]


def zero_shot(
    config: RunConfig,
    programs: ArchivePrograms,
    agent: AgentSnapshot,
    versions: Sequence[CertifiedSkill],
    seed: int,
    episodes: int | None = None,
    max_steps: int | None = None,
) -> list[RateResult]:
    """Success of ``agent`` (unchanged) with each of ``versions`` (of its archive's skills,
    held by ``programs``' layout) as fixed target: ``episodes`` fresh worlds of ``seed``, the
    same for every version, each counted a success when the target's success condition
    held within ``max_steps``."""
    episodes = episodes or config.learner.zero_shot_episodes
    max_steps = max_steps or config.learner.zero_shot_max_steps
    layout, env, n = programs.layout, programs.env, config.env.num_envs
    slots = np.asarray(layout.selection(versions))
    rng_reset, rng_run = jax.random.split(jax.random.PRNGKey(seed))
    world_keys = jax.random.split(rng_reset, episodes)
    pool_keys = jax.random.split(jax.random.fold_in(rng_reset, 1), config.env.reset_pool)
    calls = math.ceil(max_steps / config.ppo.rollout)
    wins = np.zeros(len(versions), np.int64)
    selected = layout.selection(agent.skills)
    for number, lanes in enumerate(zero_shot_lanes(len(versions), episodes, n)):
        used = lanes >= 0
        version, episode = np.where(used, lanes // episodes, 0), np.where(used, lanes % episodes, 0)
        mode = env.mode(tuple(int(t) for t in slots[version]), episodic=True, timeout=max_steps)
        keys = jnp.concatenate([world_keys[episode], pool_keys])
        state = _copy_of(programs, agent, jax.random.fold_in(rng_run, number), selected, mode, keys)
        ended, won = [], []
        for _ in range(calls):
            state, batch = programs.collect(state)
            ended.append(np.asarray(batch.rollout.ended))
            won.append(np.asarray(batch.rollout.won))
            if np.concatenate(ended).any(axis=0)[used].all():  # every first attempt is over
                break
        succeeded = first_attempt_won(np.concatenate(ended), np.concatenate(won))
        np.add.at(wins, version[used], succeeded[used])
    return [RateResult.of(int(w), episodes) for w in wins]
