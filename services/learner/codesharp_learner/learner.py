"""The long-running learner: one goal-conditioned agent trained for the whole run.

I/O lives here, around the pure functions of :mod:`ppo`, :mod:`evaluate` and
:mod:`hotswap`: the archive's layout and its compiled programs (:mod:`programs`: the
archive is a selection of a layout's slots, so accepting candidates or promoting a
mutation that the layout already holds changes data, not programs), training in chunks of
updates between which the host reads the metrics, checkpoints, logs, and the evaluations
that other parts of the system ask for (learnability of candidates, zero-shot success of
skill versions, both in :mod:`evaluator`).
"""

import dataclasses
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from codesharp.config import RunConfig, config_dict
from codesharp.learner_reports import BrokenReward, Farming, TrainingSummary
from codesharp.schemas.archive import CheckpointCreate, Learnability, SuccessRateIn
from codesharp.sharp.certified import CertifiedSkill, with_stand_ins
from codesharp_learner.checkpoint import Checkpoints
from codesharp_learner.evaluator import AgentSnapshot, RateResult, covering, learnability, zero_shot
from codesharp_learner.hotswap import seed_counts, swap_archive
from codesharp_learner.ppo import learning_rate, measured_counts, success_rates
from codesharp_learner.programs import ArchivePrograms, Layout, ProgramCache, copied, slot_key
from codesharp_learner.training_log import TrainingLog


class Learner:
    """Holds the ``TrainState`` and the compiled training step for the current archive."""

    def __init__(self, config: RunConfig, run_dir: str | Path, key: str, seed: int = 0):
        self.config = config
        self.run_dir = Path(run_dir)
        self.key = key
        self.seed = seed
        self.checkpoints = Checkpoints(self.run_dir / "checkpoints", config.learner.keep_checkpoints)
        self.log = TrainingLog(
            self.run_dir / "tensorboard", config.learner.tensorboard, config.learner.wandb_project, self.run_dir.name
        )
        self.skills: tuple[CertifiedSkill, ...] = ()
        self.goals = np.zeros((0, 0), np.float32)
        self.cache = ProgramCache(config, key)
        self.programs: ArchivePrograms | None = None
        self.selected: tuple[int, ...] = ()  # the slots of self.skills in the layout
        self.state = None
        self.restore_problems: list[str] = []
        self.first_steps: dict[tuple[int, str], np.ndarray] = {}  # version -> (unmet attempts, first-step successes)

    # -- archive

    @property
    def chunk(self) -> int:
        """Updates between two reads of the metrics: the checkpoint interval's divisor nearest 10."""
        every = self.config.learner.checkpoint_every
        return max(d for d in range(1, min(every, 10) + 1) if every % d == 0)

    @property
    def layout(self) -> Layout | None:
        return self.programs.layout if self.programs is not None else None

    def set_archive(
        self,
        skills: Sequence[CertifiedSkill],
        goals: np.ndarray,
        layout: Layout | None = None,
        measured: Mapping[tuple[int, str], tuple[int, int]] | None = None,
    ) -> bool:
        """Train on this archive from now on (hot swap: parameters, optimiser state, memory
        and episodes carry over), in ``layout`` (default: the current one when it holds
        every skill, else a layout of exactly these). ``measured``: (index, certificate) of
        a version -> (successes, trials) of its learnability test or zero-shot comparison;
        a version new to this learner starts training at that rate. Returns False when it
        is the archive already in use."""
        skills, goals = tuple(skills), np.asarray(goals, np.float32)
        if len(goals) != len(skills):
            raise ValueError(f"{len(skills)} skills but {len(goals)} goal embeddings")
        if layout is None or not layout.holds(skills):
            layout = self.layout if self.layout is not None and self.layout.holds(skills) else Layout.of(skills, goals)
        if skills == self.skills and np.array_equal(goals, self.goals) and layout.digest == self.layout.digest:
            return False
        programs = self.cache.get(layout)
        selected = layout.selection(skills)
        tables, goal_table = programs.tables(selected), layout.goal_array(selected, goals)
        seeded = self._seeded(skills, selected, measured or {})
        if self.state is None:
            state = seed_counts(
                programs.fns.init(jax.random.PRNGKey(self.seed), tables, programs.env.mode(), goal_table), seeded
            )
        else:
            state = swap_archive(
                self.state, self.programs.program, self.selected, programs.env, selected, tables, goal_table, seeded
            )
        self._install(skills, goals, programs, selected, state)
        return True

    def _seeded(self, skills, selected, measured) -> dict[int, tuple[float, float]]:
        """Slot -> counts for the versions in ``measured`` that this learner has not trained on."""
        known = {slot_key(s) for s in self.skills}
        seeded = {}
        for skill, slot in zip(skills, selected, strict=True):
            successes, trials = measured.get(slot_key(skill), (0, 0))
            if trials > 0 and slot_key(skill) not in known:
                seeded[slot] = measured_counts(successes / trials, trials, self.config.ppo)
        return seeded

    def _install(self, skills, goals, programs: ArchivePrograms, selected, state) -> None:
        state = copied(state)
        self.skills, self.goals, self.programs, self.selected, self.state = skills, goals, programs, selected, state

    # -- training

    @property
    def updates(self) -> int:
        return int(self.state.step) if self.state is not None else 0

    @property
    def env_steps(self) -> int:
        return self.updates * self.config.ppo.rollout * self.config.env.num_envs

    def train(self, updates: int, progress=None) -> TrainingSummary:
        """Exactly ``updates`` updates, in chunks that end on multiples of :attr:`chunk`
        (the host reads the metrics and logs after each), checkpointing every
        ``learner.checkpoint_every`` updates."""
        if self.state is None:
            raise RuntimeError("set_archive before training")
        end = self.updates + updates
        summary = TrainingSummary(self.updates, self.env_steps, farming=self._farming())
        invalid = np.zeros(self.programs.program.num_skills, np.int64)
        while self.updates < end:
            count = min(self.chunk - self.updates % self.chunk, end - self.updates)
            start = time.perf_counter()
            self.state, metrics = self._train_chunk(count)
            jax.block_until_ready(self.state.step)
            sps = count * self.config.ppo.rollout * self.config.env.num_envs / (time.perf_counter() - start)
            invalid += np.asarray(metrics.invalid_rewards).sum(axis=0)
            self._count_first_steps(metrics)
            summary = dataclasses.replace(
                self._log(metrics, sps), invalid_rewards=self._invalid(invalid), farming=self._farming()
            )
            if self.updates % self.config.learner.checkpoint_every == 0:
                self.save()
            if progress is not None:
                progress(summary)
        return summary

    def _train_chunk(self, count: int):
        """``count`` updates (each dispatched without waiting); metrics stacked over them."""
        state, steps = self.state, []
        for _ in range(count):
            state, metrics = self.programs.update(state)
            steps.append(metrics)
        return state, jax.tree.map(lambda *xs: jnp.stack(xs), *steps)

    def _log(self, metrics, sps: float) -> TrainingSummary:
        last = jax.tree.map(lambda x: np.asarray(x[-1]), metrics)
        values = {
            "loss/total": last.loss,
            "loss/policy": last.policy_loss,
            "loss/value": last.value_loss,
            "entropy": last.entropy,
            "reward/mean": last.reward,
            "sps": sps,
            "learning_rate": float(learning_rate(self.config.ppo, self.config.schedule_updates(), self.updates)),
            "reward/invalid": int(np.asarray(metrics.invalid_rewards).sum()),
        }
        rates = self.success_rates()
        values.update({f"rho/{name}": rho for name, rho in rates.items()})
        episode_return = self._episode_return(metrics)
        if episode_return is not None:
            values["return/mean"] = episode_return
        self.log.scalars(self.env_steps, values)
        return TrainingSummary(
            updates=self.updates,
            env_steps=self.env_steps,
            sps=sps,
            loss=float(last.loss),
            entropy=float(last.entropy),
            mean_rho=float(np.mean(list(rates.values()))),
            rho=rates,
            episode_return=episode_return,
        )

    def _episode_return(self, metrics) -> float | None:
        """The mean return of the episodes that ended in the chunk, for a reward source that
        tracks returns (a baseline's; None otherwise, or when no episode ended)."""
        if self.config.env.reward == "archive":
            return None
        episodes = np.asarray(metrics.episodes, np.float64)
        if episodes.sum() == 0:
            return None
        return float((np.nan_to_num(np.asarray(metrics.episode_return, np.float64)) * episodes).sum() / episodes.sum())

    def _invalid(self, counts: np.ndarray) -> dict[str, BrokenReward]:
        """Skills (by name) whose reward broke its promise in some transitions (not finite,
        outside [0, assigned_reward], or paid without success), with counts."""
        counts = counts[list(self.selected)]
        return {s.name: BrokenReward(s.version, int(c)) for s, c in zip(self.skills, counts, strict=True) if c}

    def _count_first_steps(self, metrics) -> None:
        """Add a chunk's attempts begun with the success not holding, and those of them
        that succeeded on their first step, to each version's counts (kept across archive
        swaps and in checkpoints)."""
        slots = list(self.selected)
        unmet = np.asarray(metrics.unmet_attempts, np.int64).sum(axis=0)[slots]
        first = np.asarray(metrics.first_step_successes, np.int64).sum(axis=0)[slots]
        for skill, tried, won in zip(self.skills, unmet, first, strict=True):
            counts = self.first_steps.setdefault(slot_key(skill), np.zeros(2, np.int64))
            counts += (tried, won)

    def _farming(self) -> dict[str, Farming]:
        """Skills (by name) in training that succeeded on the first step of at least
        ``learner.farming_share`` of their attempts begun with the success not holding,
        once there are ``learner.farming_attempts`` of those. A skill whose success already
        holds where an attempt begins (near a tree at spawn, for FindTree) is not farming."""
        learner = self.config.learner
        found = {}
        for skill in self.skills:
            attempts, first = self.first_steps.get(slot_key(skill), (0, 0))
            if attempts >= learner.farming_attempts and first >= learner.farming_share * attempts:
                found[skill.name] = Farming(skill.version, int(attempts), int(first))
        return found

    def success_rates(self) -> dict[str, float]:
        """ρ per skill name (the estimator of :mod:`ppo`)."""
        rho = np.asarray(success_rates(self.state, self.config.ppo))[list(self.selected)]
        return {skill.name: float(r) for skill, r in zip(self.skills, rho, strict=True)}

    def report_success_rates(self, client) -> None:
        """Write ρ of every skill's trained version to the archive."""

        rates = self.success_rates()
        attempts = np.asarray(self.state.rho_attempts)[list(self.selected)]
        client.record_success_rates(
            [
                SuccessRateIn(
                    skill=s.name,
                    version=s.version,
                    value=min(1.0, max(0.0, rates[s.name])),
                    episodes=int(a),
                    env_step=self.env_steps,
                )
                for s, a in zip(self.skills, attempts, strict=True)
            ]
        )

    def train_epoch(self, until: int, iteration: int, client, progress=None) -> TrainingSummary:
        """Train up to update ``until``, then write ρ to the archive, checkpoint, and record
        the checkpoint with the ``iteration`` it closes. Called again after a restart from
        any point of it (e.g. killed after the checkpoint, before its record), it trains only
        what is left and writes nothing twice: the same ρ observations and checkpoint
        record are recognised by the archive."""

        summary = self.train(max(0, until - self.updates), progress=progress)
        self.report_success_rates(client)
        path = self.save(keep=self.config.evaluation.evaluates(iteration))
        client.create_checkpoint(
            CheckpointCreate(
                step=self.env_steps,
                location=str(path),
                metadata={"iteration": iteration, "updates": self.updates, "skills": [s.name for s in self.skills]},
            )
        )
        return summary

    # -- checkpoints

    def save(self, keep: bool = False) -> Path:
        """Checkpoint the learner at its update count; ``keep``: beyond the last
        ``learner.keep_checkpoints`` too (an evaluation iteration's)."""
        layout = self.layout
        meta = {
            "skills": [s.as_dict() for s in self.skills],
            "goals": self.goals.tolist(),
            "seed": self.seed,
            "layout": {
                "slots": [s.as_dict() for s in layout.slots],
                "goals": layout.goals.tolist(),
                "selected": list(self.selected),
            },
            "updates": self.updates,
            "env_steps": self.env_steps,
            "config": config_dict(self.config),
            "first_steps": [[*version, *map(int, counts)] for version, counts in self.first_steps.items()],
        }
        return self.checkpoints.save(self.updates, self.state, meta, keep=keep)

    def restore(self, step: int | None = None) -> int | None:
        """Load checkpoint ``step`` (default: the latest that can be restored); the step
        restored, or None when there is none. A checkpoint that cannot be read is passed
        over for the one before it, and a skill of its archive that no longer loads is
        replaced by an inert stand-in (:func:`~codesharp.sharp.certified.with_stand_ins`);
        both are listed in :attr:`restore_problems`."""
        steps = [step] if step is not None else sorted(self.checkpoints.steps(), reverse=True)
        for candidate in steps:
            try:
                programs, selected, state, meta = restore_checkpoint(
                    self.config, self.checkpoints, self.key, candidate, self.cache
                )
            except Exception as error:  # noqa: BLE001 - any unreadable checkpoint: try the one before
                self.restore_problems.append(f"checkpoint {candidate} could not be restored: {error!r}"[:2000])
                continue
            self.restore_problems += [
                f"checkpoint {candidate}: {q['skill']} v{q['version']} replaced by a stand-in: {q['reason']}"
                for q in meta["stand_ins"]
            ]
            skills = tuple(programs.layout.slots[p] for p in selected)
            self._install(skills, programs.layout.goals[list(selected)], programs, selected, state)
            self.first_steps = {  # absent from checkpoints written before it was counted
                (index, certificate): np.array(counts, np.int64)
                for index, certificate, *counts in meta.get("first_steps", [])
            }
            return candidate
        return None

    # -- evaluations

    def snapshot(self) -> "AgentSnapshot":
        """The agent as evaluators need it, on the host (picklable, e.g. for Ray)."""
        return AgentSnapshot(
            jax.device_get(self.state.params), jax.device_get(self.state.opt_state), self.skills, self.goals
        )

    def zero_shot(
        self,
        variants: Sequence[CertifiedSkill],
        seed: int,
        layout: Layout | None = None,
        episodes: int | None = None,
        max_steps: int | None = None,
    ) -> list[RateResult]:
        """The current agent's zero-shot success on each of ``variants`` as its fixed target
        (:func:`~codesharp_learner.evaluator.zero_shot`: ``episodes`` seeded worlds, at most
        ``max_steps`` steps; defaults from ``learner``), in ``layout`` or the current one."""
        agent = self.snapshot()
        programs = self.cache.get(covering(layout or self.layout, agent, variants))
        return zero_shot(self.config, programs, agent, variants, seed, episodes, max_steps)

    def learnability(self, candidates: Sequence[CertifiedSkill], goals: np.ndarray, seed: int) -> list[Learnability]:
        """Each candidate's learnability test on a copy of the current agent
        (:func:`~codesharp_learner.evaluator.learnability`), ``goals`` their embeddings."""
        layout = Layout.of(self.skills, self.goals, list(zip(candidates, goals, strict=True)))
        return learnability(self.config, self.cache.get(layout), self.snapshot(), candidates, seed)

    def close(self) -> None:
        self.log.close()
        self.checkpoints.close()


def restore_checkpoint(config: RunConfig, checkpoints: Checkpoints, key: str, step: int, cache: ProgramCache):
    """(programs, selected slots, state, meta) of checkpoint ``step``: the layout it was
    trained on comes from its own record, the state's shapes from tracing (not running)
    ``init``."""
    meta = checkpoints.meta(step)
    record = meta["layout"]
    slots, stand_ins = with_stand_ins(tuple(CertifiedSkill(**s) for s in record["slots"]), key, config.env.step_rows)
    layout = Layout.of(slots, np.asarray(record["goals"], np.float32))
    programs, selected = cache.get(layout), tuple(record["selected"])
    tables, goals = programs.tables(selected), layout.goal_array()
    like = jax.eval_shape(lambda: programs.fns.init(jax.random.PRNGKey(0), tables, programs.env.mode(), goals))
    state = checkpoints.restore(step, like)
    replaced = [{"skill": q.skill.name, "version": q.skill.version, "reason": q.reason} for q in stand_ins]
    return programs, selected, state, {**meta, "stand_ins": replaced}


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
        programs, selected, state, meta = restore_checkpoint(config, checkpoints, key, step, ProgramCache(config, key))
    finally:
        checkpoints.close()
    rho = np.asarray(success_rates(state, config.ppo))[list(selected)]
    skills = tuple(programs.layout.slots[p] for p in selected)
    goals = programs.layout.goals[list(selected)]
    snapshot = AgentSnapshot(jax.device_get(state.params), jax.device_get(state.opt_state), skills, goals)
    return snapshot, {s.name: float(r) for s, r in zip(skills, rho, strict=True)}, {**meta, "step": step}
