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
import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import jax
import numpy as np

from codesharp.config import RunConfig
from codesharp.sharp.wrapper import SharpEnv
from codesharp.evaluation.scoring import wilson_interval
from codesharp_learner.evaluate import make_learnability, make_zero_shot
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


def _digest(kind: str, skills: Sequence[CertifiedSkill], goals: np.ndarray, *extra) -> str:
    digest = hashlib.sha256(kind.encode())
    for skill in skills:
        digest.update(f"{skill.index}:{skill.name}:{len(skill.code)}:".encode() + skill.code.encode())
    digest.update(np.ascontiguousarray(goals, np.float32).tobytes())
    digest.update(repr(extra).encode())
    return digest.hexdigest()


class PreparedPrograms:
    """Evaluation programs compiled before the agent they will run on exists: only its
    parameters' shapes matter, so an evaluator compiles the next learnability and zero-shot
    programs while the learner is still training the agent they will evaluate."""

    LIMIT = 16

    def __init__(self):
        self._compiled: dict[str, Any] = {}

    def __len__(self) -> int:
        return len(self._compiled)

    def prepare(self, name: str, program, *like) -> None:
        self._compiled[name] = program.lower(*like).compile()
        while len(self._compiled) > self.LIMIT:
            self._compiled.pop(next(iter(self._compiled)))

    def run(self, name: str, build, *args):
        """The program prepared as ``name`` on ``args``, or ``build()``'s when there is none
        (or it was prepared for other shapes)."""
        compiled = self._compiled.pop(name, None)
        if compiled is not None:
            try:
                return compiled(*args)
            except TypeError:  # the agent's arguments differ from those it was compiled for
                pass
        return build()(*args)


def zero_shot_program(config: RunConfig, key: str, skills: tuple[CertifiedSkill, ...], goals: np.ndarray,
                      variant: CertifiedSkill, episodes: int, max_steps: int):
    """The jitted zero-shot program of ``variant`` for an agent trained on ``skills``:
    (params, rng) -> success per episode."""
    versions = replace_version(skills, variant)
    if len(versions) != len(skills):
        raise ValueError(f"{variant.name} (index {variant.index}) is not in the archive")
    program = compile_certified(versions, key)
    evaluate = make_zero_shot(config.network, SharpEnv(program, config.env), goals, episodes, max_steps)
    target = program.position(variant.index)
    return jax.jit(lambda params, rng: evaluate(params, rng, target))


def _zero_shot_args(config: RunConfig, episodes: int | None, max_steps: int | None) -> tuple[int, int]:
    return episodes or config.learner.zero_shot_episodes, max_steps or config.learner.zero_shot_max_steps


def prepare_zero_shot(config: RunConfig, key: str, prepared: PreparedPrograms, like: AgentSnapshot,
                      skills: tuple[CertifiedSkill, ...], goals: np.ndarray, variant: CertifiedSkill) -> None:
    """Compile :func:`zero_shot` of ``variant`` for a future agent trained on ``skills``
    (``like``: any agent of the same network, for the shapes)."""
    episodes, max_steps = _zero_shot_args(config, None, None)
    prepared.prepare(_digest("zero-shot", skills, goals, variant, episodes, max_steps),
                     zero_shot_program(config, key, skills, goals, variant, episodes, max_steps),
                     like.params, jax.random.PRNGKey(0))


def zero_shot(config: RunConfig, key: str, agent: AgentSnapshot, variant: CertifiedSkill, seed: int,
              episodes: int | None = None, max_steps: int | None = None,
              prepared: PreparedPrograms | None = None) -> RateResult:
    """Success of ``agent`` with ``variant`` (a version of one of its skills) as target."""
    episodes, max_steps = _zero_shot_args(config, episodes, max_steps)
    succeeded = (prepared or PreparedPrograms()).run(
        _digest("zero-shot", agent.skills, agent.goals, variant, episodes, max_steps),
        lambda: zero_shot_program(config, key, agent.skills, agent.goals, variant, episodes, max_steps),
        agent.params, jax.random.PRNGKey(seed))
    return RateResult.of(int(np.sum(succeeded)), episodes)


def learnability_program(config: RunConfig, key: str, skills: tuple[CertifiedSkill, ...], goals: np.ndarray,
                         candidates: Sequence[CertifiedSkill], candidate_goals: np.ndarray):
    """The jitted learnability program of ``candidates`` for an agent trained on ``skills``:
    (params, opt_state, rng) -> (successes, attempts) per candidate."""
    skills = skills + tuple(candidates)
    all_goals = np.concatenate([goals, np.asarray(candidate_goals, np.float32).reshape(len(candidates), -1)])
    program = compile_certified(skills, key)
    positions = tuple(range(len(skills) - len(candidates), len(skills)))
    env_config = dataclasses.replace(config.env, fixed_targets=positions, open_ended=False)
    updates = math.ceil(config.learner.learnability_episodes * env_config.target_timeout / config.ppo.rollout)
    return jax.jit(make_learnability(config.network, config.ppo, SharpEnv(program, env_config), all_goals, updates))


def prepare_learnability(config: RunConfig, key: str, prepared: PreparedPrograms, like: AgentSnapshot,
                         skills: tuple[CertifiedSkill, ...], goals: np.ndarray,
                         candidates: Sequence[CertifiedSkill], candidate_goals: np.ndarray) -> None:
    """Compile :func:`learnability` of ``candidates`` for a future agent trained on ``skills``."""
    prepared.prepare(_digest("learnability", tuple(skills) + tuple(candidates), goals, np.asarray(candidate_goals)),
                     learnability_program(config, key, skills, goals, candidates, candidate_goals),
                     like.params, like.opt_state, jax.random.PRNGKey(0))


def learnability(config: RunConfig, key: str, agent: AgentSnapshot, candidates: Sequence[CertifiedSkill],
                 goals: np.ndarray, seed: int, prepared: PreparedPrograms | None = None) -> list[RateResult]:
    """Success rate on each new skill of ``candidates`` (goal embeddings ``goals``) of one
    copy of ``agent`` trained on all of them at once (environments split between them),
    as the paper trains one copy "on the candidate SHARP skills"."""
    if not candidates:
        return []
    successes, attempts = (prepared or PreparedPrograms()).run(
        _digest("learnability", agent.skills + tuple(candidates), agent.goals, np.asarray(goals)),
        lambda: learnability_program(config, key, agent.skills, agent.goals, candidates, goals),
        agent.params, agent.opt_state, jax.random.PRNGKey(seed))
    return [RateResult.of(int(s_), int(a)) for s_, a in zip(successes, attempts, strict=True)]
