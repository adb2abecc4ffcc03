"""The evaluations other parts of the system ask of the agent, on a snapshot of it.

Both take an :class:`AgentSnapshot` (parameters, optimiser state, the archive and goal
embeddings it was trained on) and the :class:`~codesharp_learner.programs.ArchivePrograms`
of a layout holding the skills they need, and run its one ``collect`` program with the
mode as data, so a pool of evaluator processes can run them while the learner keeps
training, on the program the learner will train on next.

- :func:`learnability` (paper §2.3, "learning progress"): per candidate, the agent's success
  on fresh worlds with the candidate as fixed target (its zero-shot rate), then a copy of the
  agent trained on it (the candidate every environment's fixed target, an episode one
  attempt of at most ``learner.learnability_timeout`` steps, the other candidates not in
  its archive) for ``learner.learnability_episodes`` episodes, then the copy's success on
  the same fresh worlds. :func:`accepts` decides on those two rates. The copies run one
  after another on the same program, from the same worlds, so candidates neither interfere
  nor get different luck.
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
from codesharp.schemas.archive import Learnability, LearnabilityRule, MeasuredRate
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
        """The rate of ``successes`` in ``trials`` with its Wilson interval."""
        return cls(int(successes), int(trials), *wilson_interval(int(successes), int(trials)))

    @property
    def rate(self) -> float:
        """successes / trials (0 without trials)."""
        return self.successes / self.trials if self.trials else 0.0

    def as_dict(self) -> dict[str, float]:
        return {"rate": self.rate, **dataclasses.asdict(self)}


def accepts(config: RunConfig, before: RateResult, after: RateResult) -> LearnabilityRule | None:
    """The learnability decision on a copy's success before and after training on a
    candidate: ``rate`` when the rate after is above ``learner.tau_learn``, ``progress``
    when the Wilson interval after lies wholly above the one before, else None."""
    if after.rate > config.learner.tau_learn:
        return LearnabilityRule.rate
    if after.low > before.high:
        return LearnabilityRule.progress
    return None


def measurement_seed(seed: int) -> int:
    """The seed of a learnability test's measurement worlds: none of its training's."""
    return seed ^ (1 << 30)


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
) -> list[Learnability]:
    """The learnability test of each of ``candidates``: ``agent``'s success on it before,
    and that of its own copy of ``agent`` after training with it as every environment's
    target from the worlds of ``seed``; ``programs``' layout holds the agent's archive and
    the candidates."""
    return [_learn_copy(config, programs, agent, candidate, seed) for candidate in candidates]


def _measure(config: RunConfig, programs: ArchivePrograms, agent: AgentSnapshot, versions, seed: int):
    """(rates, environment steps) of ``agent`` on ``versions`` over the test's measurement
    worlds (one candidate at a time: its rates do not depend on the others')."""
    learner = config.learner
    return _first_attempts(
        config,
        programs,
        agent,
        versions,
        measurement_seed(seed),
        learner.learnability_measure_episodes,
        learner.learnability_timeout,
    )


def _learn_copy(
    config: RunConfig,
    programs: ArchivePrograms,
    agent: AgentSnapshot,
    candidate: CertifiedSkill,
    seed: int,
) -> Learnability:
    (before,), before_steps = _measure(config, programs, agent, [candidate], seed)
    layout = programs.layout
    (target,) = layout.selection([candidate])
    mode = programs.env.mode((target,), episodic=True, timeout=config.learner.learnability_timeout)
    state = _copy_of(programs, agent, jax.random.PRNGKey(seed), layout.selection(agent.skills) + (target,), mode)
    updates = config.updates_for_episodes(config.learner.learnability_episodes)
    successes = attempts = 0
    for _ in range(updates):
        state, metrics = programs.update(state)
        successes, attempts = successes + metrics.successes, attempts + metrics.attempts
    trained = dataclasses.replace(agent, params=state.params, opt_state=state.opt_state)
    (after,), after_steps = _measure(config, programs, trained, [candidate], seed)
    return Learnability(
        before=MeasuredRate(**before.as_dict()),
        after=MeasuredRate(**after.as_dict()),
        while_training=MeasuredRate(
            **RateResult.of(int(np.asarray(successes)[target]), int(np.asarray(attempts)[target])).as_dict()
        ),
        rule=accepts(config, before, after),
        horizon=config.learner.learnability_timeout,
        training_steps=updates * config.ppo.rollout * config.env.num_envs,
        measurement_steps=before_steps + after_steps,
    )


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
    return _first_attempts(config, programs, agent, versions, seed, episodes, max_steps)[0]


def _first_attempts(
    config: RunConfig,
    programs: ArchivePrograms,
    agent: AgentSnapshot,
    versions: Sequence[CertifiedSkill],
    seed: int,
    episodes: int,
    max_steps: int,
) -> tuple[list[RateResult], int]:
    """:func:`zero_shot`'s rates, and the environment steps it ran."""
    layout, env, n = programs.layout, programs.env, config.env.num_envs
    slots = np.asarray(layout.selection(versions))
    rng_reset, rng_run = jax.random.split(jax.random.PRNGKey(seed))
    world_keys = jax.random.split(rng_reset, episodes)
    pool_keys = jax.random.split(jax.random.fold_in(rng_reset, 1), config.env.reset_pool)
    calls = math.ceil(max_steps / config.ppo.rollout)
    wins, steps = np.zeros(len(versions), np.int64), 0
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
            steps += config.ppo.rollout * n
            ended.append(np.asarray(batch.rollout.ended))
            won.append(np.asarray(batch.rollout.won))
            if np.concatenate(ended).any(axis=0)[used].all():  # every first attempt is over
                break
        succeeded = first_attempt_won(np.concatenate(ended), np.concatenate(won))
        np.add.at(wins, version[used], succeeded[used])
    return [RateResult.of(int(w), episodes) for w in wins], steps
