"""The long-running learner: one goal-conditioned agent trained for the whole run.

I/O lives here, around the pure functions of :mod:`ppo`, :mod:`evaluate` and
:mod:`hotswap`: compiling the archive from certified code, ahead-of-time compiling the
training step (a fixed chunk of updates in one ``lax.scan``, so the loop never
recompiles and the host only sees the state between chunks), checkpoints, logs, and the
evaluations that other parts of the system ask for (learnability of a candidate,
zero-shot success of a skill version, both in :mod:`evaluator`).
"""

import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from codesharp.config import RunConfig, config_dict
from codesharp.sharp.wrapper import SharpEnv
from codesharp_learner.checkpoint import Checkpoints
from codesharp_learner.evaluator import AgentSnapshot, RateResult, learnability, zero_shot
from codesharp_learner.hotswap import swap_archive
from codesharp_learner.logs import TrainingLog
from codesharp_learner.ppo import make_train, repeated, success_rates
from codesharp_learner.skills import CertifiedSkill, compile_certified, with_stand_ins


class Learner:
    """Holds the ``TrainState`` and the compiled training step for the current archive."""

    def __init__(self, config: RunConfig, run_dir: str | Path, key: str, seed: int = 0):
        self.config = config
        self.run_dir = Path(run_dir)
        self.key = key
        self.seed = seed
        self.checkpoints = Checkpoints(self.run_dir / "checkpoints", config.learner.keep_checkpoints)
        self.log = TrainingLog(self.run_dir / "tensorboard", config.learner.tensorboard, config.learner.wandb_project,
                               self.run_dir.name)
        self.skills: tuple[CertifiedSkill, ...] = ()
        self.goals = np.zeros((0, 0), np.float32)
        self.program = None
        self.env: SharpEnv | None = None
        self.state = None
        self._train_chunk = None
        self.compile_s = 0.0
        self.restore_problems: list[str] = []

    # -- archive

    @property
    def chunk(self) -> int:
        """Updates per compiled call: the checkpoint interval's divisor nearest 10."""
        every = self.config.learner.checkpoint_every
        return max(d for d in range(1, min(every, 10) + 1) if every % d == 0)

    def _build(self, skills: tuple[CertifiedSkill, ...], goals: np.ndarray):
        return build_training(self.config, self.key, skills, goals)

    def set_archive(self, skills: Sequence[CertifiedSkill], goals: np.ndarray) -> bool:
        """Train on this archive from now on (hot swap: parameters, optimiser state, memory
        and episodes carry over). Returns False when it is the archive already in use."""
        skills, goals = tuple(skills), np.asarray(goals, np.float32)
        if skills == self.skills and np.array_equal(goals, self.goals):
            return False
        if len(goals) != len(skills):
            raise ValueError(f"{len(skills)} skills but {len(goals)} goal embeddings")
        program, env, init, update = self._build(skills, goals)
        if self.state is None:
            state = jax.jit(init)(jax.random.PRNGKey(self.seed))
        else:
            rng, swap_key = jax.random.split(self.state.rng)
            state = swap_archive(self.state.replace(rng=rng), self.program, env, swap_key)
        self._install(skills, goals, program, env, update, state)
        return True

    def _install(self, skills, goals, program, env, update, state) -> None:
        state = jax.tree.map(jnp.copy, state)  # one buffer per leaf: the training step donates them
        start = time.perf_counter()
        self._train_chunk = jax.jit(repeated(update, self.chunk), donate_argnums=0).lower(state).compile()
        self.compile_s = time.perf_counter() - start
        self.skills, self.goals, self.program, self.env, self.state = skills, goals, program, env, state

    # -- training

    @property
    def updates(self) -> int:
        return int(self.state.step) if self.state is not None else 0

    @property
    def env_steps(self) -> int:
        return self.updates * self.config.ppo.rollout * self.config.env.num_envs

    def updates_for_episodes(self, episodes: int) -> int:
        """PPO updates covering ``episodes`` full episodes in every environment."""
        return math.ceil(episodes * self.config.env.episode_length / self.config.ppo.rollout)

    def train(self, updates: int, progress=None) -> dict[str, Any]:
        """At least ``updates`` updates (whole chunks), logging each chunk and
        checkpointing every ``learner.checkpoint_every`` updates."""
        if self.state is None:
            raise RuntimeError("set_archive before training")
        chunks = math.ceil(updates / self.chunk)
        steps_per_chunk = self.chunk * self.config.ppo.rollout * self.config.env.num_envs
        summary: dict[str, Any] = {"updates": self.updates, "env_steps": self.env_steps, "invalid_rewards": {}}
        invalid = np.zeros(len(self.skills), np.int64)
        for _ in range(chunks):
            start = time.perf_counter()
            self.state, metrics = self._train_chunk(self.state)
            jax.block_until_ready(self.state.step)
            sps = steps_per_chunk / (time.perf_counter() - start)
            invalid += np.asarray(metrics.invalid_rewards).sum(axis=0)
            summary = {**self._log(metrics, sps), "invalid_rewards": self._invalid(invalid)}
            if self.updates % self.config.learner.checkpoint_every == 0:
                self.save()
            if progress is not None:
                progress(summary)
        return summary

    def _log(self, metrics, sps: float) -> dict[str, Any]:
        last = jax.tree.map(lambda x: np.asarray(x[-1]), metrics)
        values = {"loss/total": last.loss, "loss/policy": last.policy_loss, "loss/value": last.value_loss,
                  "entropy": last.entropy, "reward/mean": last.reward, "sps": sps,
                  "reward/invalid": int(np.asarray(metrics.invalid_rewards).sum())}
        rates = self.success_rates()
        values.update({f"rho/{name}": rho for name, rho in rates.items()})
        self.log.scalars(self.env_steps, values)
        return {"updates": self.updates, "env_steps": self.env_steps, "sps": sps, "loss": float(last.loss),
                "entropy": float(last.entropy), "mean_rho": float(np.mean(list(rates.values()))), "rho": rates}

    def _invalid(self, counts: np.ndarray) -> dict[str, dict[str, int]]:
        """Skills (by name) whose reward was not finite in some transitions, with counts."""
        return {s.name: {"version": s.version, "count": int(c)} for s, c in zip(self.skills, counts, strict=True) if c}

    def success_rates(self) -> dict[str, float]:
        """ρ per skill name (the estimator of :mod:`ppo`)."""
        rho = np.asarray(success_rates(self.state, self.config.ppo))
        return {skill.name: float(r) for skill, r in zip(self.skills, rho, strict=True)}

    def report_success_rates(self, client) -> None:
        """Write ρ of every skill's trained version to the archive."""
        from codesharp.schemas.archive import SuccessRateIn

        rates = self.success_rates()
        attempts = np.asarray(self.state.rho_attempts)
        client.record_success_rates([
            SuccessRateIn(skill=s.name, version=s.version, value=min(1.0, max(0.0, rates[s.name])),
                          episodes=int(a), env_step=self.env_steps)
            for s, a in zip(self.skills, attempts, strict=True)
        ])

    def train_epoch(self, until: int, iteration: int, client, progress=None) -> dict[str, Any]:
        """Train up to update ``until``, then write ρ to the archive, checkpoint, and record
        the checkpoint with the ``iteration`` it closes. Called again after a restart from
        any point of it (e.g. killed after the checkpoint, before its record), it trains only
        what is left and writes nothing twice: the same ρ observations and checkpoint
        record are recognised by the archive."""
        from codesharp.schemas.archive import CheckpointCreate

        summary = self.train(max(0, until - self.updates), progress=progress)
        self.report_success_rates(client)
        path = self.save()
        client.create_checkpoint(CheckpointCreate(step=self.env_steps, location=str(path), metadata={
            "iteration": iteration, "updates": self.updates, "skills": [s.name for s in self.skills]}))
        return summary

    # -- checkpoints

    def save(self) -> Path:
        meta = {"skills": [s.as_dict() for s in self.skills], "goals": self.goals.tolist(), "seed": self.seed,
                "updates": self.updates, "env_steps": self.env_steps, "config": config_dict(self.config)}
        return self.checkpoints.save(self.updates, self.state, meta)

    def restore(self, step: int | None = None) -> int | None:
        """Load checkpoint ``step`` (default: the latest that can be restored); the step
        restored, or None when there is none. A checkpoint that cannot be read is passed
        over for the one before it, and a skill of its archive that no longer loads is
        replaced by an inert stand-in (:func:`~codesharp_learner.skills.with_stand_ins`);
        both are listed in :attr:`restore_problems`."""
        steps = [step] if step is not None else sorted(self.checkpoints.steps(), reverse=True)
        for candidate in steps:
            try:
                skills, goals, state, meta = restore_checkpoint(self.config, self.checkpoints, self.key, candidate)
            except Exception as error:  # noqa: BLE001 - any unreadable checkpoint: try the one before
                self.restore_problems.append(f"checkpoint {candidate} could not be restored: {error!r}"[:2000])
                continue
            self.restore_problems += [f"checkpoint {candidate}: {q['skill']} v{q['version']} replaced by a stand-in: "
                                      f"{q['reason']}" for q in meta["stand_ins"]]
            program, env, _init, update = self._build(skills, goals)
            self._install(skills, goals, program, env, update, state)
            return candidate
        return None

    # -- evaluations

    def snapshot(self) -> "AgentSnapshot":
        """The agent as evaluators need it, on the host (picklable, e.g. for Ray)."""
        return AgentSnapshot(jax.device_get(self.state.params), jax.device_get(self.state.opt_state), self.skills,
                             self.goals)

    def zero_shot(self, variant: CertifiedSkill, seed: int, episodes: int | None = None,
                  max_steps: int | None = None) -> RateResult:
        return zero_shot(self.config, self.key, self.snapshot(), variant, seed, episodes, max_steps)

    def learnability(self, candidates: Sequence[CertifiedSkill], goals: np.ndarray, seed: int) -> list[RateResult]:
        return learnability(self.config, self.key, self.snapshot(), candidates, goals, seed)

    def close(self) -> None:
        self.log.close()
        self.checkpoints.close()



def build_training(config: RunConfig, key: str, skills: tuple[CertifiedSkill, ...], goals: np.ndarray):
    """(program, env, init, update) of the training on ``skills`` (certified code only)."""
    program = compile_certified(skills, key)
    env = SharpEnv(program, config.env)
    init, update, *_ = make_train(config.network, config.ppo, env, goals)
    return program, env, init, update


def restore_checkpoint(config: RunConfig, checkpoints: Checkpoints, key: str, step: int):
    """(skills, goals, state, meta) of checkpoint ``step``: the archive it was trained on
    comes from its own record, the state's shapes from tracing (not compiling) ``init``."""
    meta = checkpoints.meta(step)
    skills, stand_ins = with_stand_ins(tuple(CertifiedSkill(**s) for s in meta["skills"]), key)
    goals = np.asarray(meta["goals"], np.float32)
    _program, _env, init, _update = build_training(config, key, skills, goals)
    state = checkpoints.restore(step, jax.eval_shape(init, jax.random.PRNGKey(0)))
    replaced = [{"skill": q.skill.name, "version": q.skill.version, "reason": q.reason} for q in stand_ins]
    return skills, goals, state, {**meta, "stand_ins": replaced}


def load_agent(config: RunConfig, directory: str | Path, key: str, step: int | None = None):
    """The agent of checkpoint ``step`` (default: the latest) in ``directory`` (a run's
    ``checkpoints/``) for evaluations: ``(snapshot, rho by skill name, meta)``, or None
    when there is no checkpoint."""
    if not Path(directory).is_dir():
        return None
    checkpoints = Checkpoints(directory, config.learner.keep_checkpoints)
    try:
        step = checkpoints.latest() if step is None else step
        if step is None or step not in checkpoints.steps():
            return None
        skills, goals, state, meta = restore_checkpoint(config, checkpoints, key, step)
    finally:
        checkpoints.close()
    rho = np.asarray(success_rates(state, config.ppo))
    snapshot = AgentSnapshot(jax.device_get(state.params), jax.device_get(state.opt_state), skills, goals)
    return snapshot, {s.name: float(r) for s, r in zip(skills, rho, strict=True)}, {**meta, "step": step}
