"""The orchestrator: paper Algorithm 1 over the run's actors, with the archive service as
the single source of truth. Each phase is a module of
:mod:`codesharp_orchestrator.phases`; this module runs the iterations over them.

Each iteration t: **discovery** (``loop.proposals`` proposals, one category each ->
implementation -> judge keeps at most ``loop.judge_keep`` -> sandbox with at most
``loop.repairs`` repairs -> learnability on the evaluator pool -> archive or failed list),
**refinement** from ``loop.mutation_start`` (a skill drawn with P ∝ 1 - ρ ->
``loop.mutations`` mutations, each with a heuristic -> implementation -> sandbox ->
zero-shot of the elite and of every mutation on the same worlds -> the elite is replaced
only by a strictly better mutation), then the **training epoch** (``loop.training_episodes``
episodes per environment on the updated archive, ρ written to the archive, a checkpoint).

Overlap without changing what the paper computes: the training epoch of iteration t runs
on the learner while the FM work of iteration t+1 goes on (proposal, implementation,
judge, sandbox, and the mutations of the skill refinement drew from the same archive
view), and while an evaluator compiles iteration t+1's one archive program: its *layout*
holds the archive, the sandboxed candidates and the mutation variants in slots, and serves
learnability (on the evaluator), the zero-shot comparison (on the learner, idle until its
next epoch, at the same time) and then epoch t+1 itself (accepting candidates and promoting
a mutation select slots; the learner loads the program from the executable store or the
persistent compilation cache). The layout's own program is only the archive's evaluation of
a step (:data:`~codesharp_orchestrator.phases.state.ARCHIVE_PROGRAM`): the rest of a
rollout compiles once per run. Compilation needs only the agent's shapes. Running those evaluations and every
archive insertion waits until epoch t has ended, so candidates and mutations are evaluated
on the agent after epoch t exactly as in Algorithm 1; the only difference is that the
prompts of iteration t+1 show the success rates from before epoch t's last updates.

Every outcome is written to the archive with a key derived from (iteration, slot), and FM
answers are deterministic per slot (offline) or cached per slot (real servers), so
re-running an interrupted iteration after a crash rebuilds the same records without
duplicates; the learner comes back at its latest checkpoint.
"""

import asyncio
import time

from codesharp.learner_reports import TrainingSummary
from codesharp.schemas import archive as s
from codesharp_orchestrator.phases import archive_view, discovery, refinement, training
from codesharp_orchestrator.phases.benchmarking import evaluate_benchmarks
from codesharp_orchestrator.phases.state import LoopState


class Orchestrator:
    """Algorithm 1's iterations over ``state``; the training epoch of an iteration runs
    while the next iteration's FM, sandbox and compile work goes on."""

    def __init__(self, state: LoopState):
        self.state = state
        self.training: tuple[int, asyncio.Task] | None = None  # (iteration, task) of the running epoch
        self.evaluations: list[asyncio.Task] = []  # benchmark evaluations still running
        self.learner_free_since = time.monotonic()  # when the learner last stopped training

    async def run(self, first: int, last: int) -> None:
        """Iterations ``first`` .. ``last`` (inclusive); waits for the final training epoch.
        The learner first trains on the archive as it is (the seeds, or after a restart its
        restored checkpoint hot-swapped onto what the archive holds now)."""
        state = self.state
        await state.actors.learner.set_archive.remote(*await archive_view.certified_archive(state))
        state.last_agent = state.actors.learner.snapshot.remote()  # shapes for the first prepared evaluations
        for t in range(first, last + 1):
            await self.iteration(t)
        summary = await self.finish_training()
        await asyncio.gather(*self.evaluations)
        if summary is not None:  # the run's totals, the in-run evaluations included
            state.log(summary.env_steps, {f"time_total/{part}": s for part, s in state.times.totals().items()})

    async def iteration(self, t: int) -> None:
        """While epoch t-1 trains: discovery's FM and sandbox work, refinement's (the
        mutations of the skill drawn from the same archive view), and the compilation of
        the evaluations they need. Then, on the agent after epoch t-1: learnability,
        insertions, the zero-shot comparison; then epoch t starts."""
        state, times = self.state, self.state.times
        await state.mark_phase(t, s.IterationPhase.discovery)
        state.measured = {}
        with times.timed(t, "fm_and_sandbox"):
            context = await archive_view.context(state, t)
            candidates = await discovery.discover(state, t, context)
            certified, goals = discovery.certified_candidates(state, candidates)
            refining = t >= state.config.loop.mutation_start and state.config.loop.mutations
            plan = await refinement.plan_refinement(state, t, context) if refining else None
        layout, compiling = await training.prepare_evaluations(state, certified, goals, plan)
        with times.timed(t, "waiting_for_epoch"):
            await self.finish_training()  # the agent after epoch t-1 evaluates this iteration's candidates
        agent = state.last_agent = state.actors.learner.snapshot.remote()  # the evaluator fetches it once
        with times.timed(t, "compile_wait"):
            await training.wait_compiled(state, t, compiling)  # so the learner loads the program, not compiles it
        measuring = refinement.measure_mutations(state, t, plan, layout)  # on the idle learner, meanwhile
        accepted = await discovery.evaluate_candidates(state, t, candidates, certified, agent, layout)
        if plan is not None:
            await state.mark_phase(t, s.IterationPhase.refinement)
            await refinement.compare_mutations(state, t, plan, measuring)
        await state.mark_phase(t, s.IterationPhase.training)
        evaluators = [(f"evaluator{k}", e) for k, e in enumerate(state.actors.evaluators)]
        await training.report_compiles(state, t, evaluators)
        skills, goals = await archive_view.certified_archive(state)
        times.add(t, "sandbox_checks", await state.actors.implementor.sandbox_seconds.remote())
        calls = state.archive.times.drain()
        times.add(t, "archive_calls", calls.read_s + calls.write_s)
        epoch = training.train_epoch(state, t, skills, goals, layout, state.measured)
        self.training = (t, asyncio.create_task(self._timed_epoch(t, epoch)))
        state.report({"event": "iteration", "iteration": t, "accepted": accepted, "archive": len(skills)})

    async def _timed_epoch(self, t: int, epoch) -> TrainingSummary:
        times, started = self.state.times, time.monotonic()
        times.add(t, "learner_idle", started - self.learner_free_since)
        try:
            return await epoch
        finally:
            self.learner_free_since = time.monotonic()
            times.add(t, "training", self.learner_free_since - started)

    async def finish_training(self) -> TrainingSummary | None:
        """Wait for the running training epoch; its iteration is complete only then. The
        agent after it goes to the benchmarks when the evaluation schedule says so."""
        if self.training is None:
            return None
        state, ((t, task), self.training) = self.state, (self.training, None)
        summary = await task
        await training.report_compiles(state, t, [("learner", state.actors.learner)], summary.env_steps)
        await training.quarantine_broken_skills(state, summary)
        await state.mark_phase(t, s.IterationPhase.done, s.IterationStatus.completed)
        state.report({"event": "trained", "iteration": t, **summary.event()})
        report_times(state, t, summary.env_steps)
        if state.config.evaluation.evaluates(t):  # the agent after epoch t, asked for before epoch t+1 starts
            agent, view = state.actors.learner.snapshot.remote(), state.actors.learner.evaluation_view.remote()
            self.evaluations.append(asyncio.create_task(_timed_evaluation(state, t, agent, view)))
        return summary


def report_times(state: LoopState, t: int, env_steps: int) -> None:
    """Iteration t's parts (:data:`~codesharp_orchestrator.phases.state.PARTS`) once its
    epoch has ended, as a ``times`` event and as TensorBoard scalars ``time/<part>``."""
    if t in state.compiles:
        state.times.add(t, "compiles", state.compiles[t].seconds)
    parts = state.times.of(t)
    state.report({"event": "times", "iteration": t, **parts})
    state.log(env_steps, {f"time/{part}": seconds for part, seconds in parts.items()})


async def _timed_evaluation(state: LoopState, t: int, agent, view) -> None:
    with state.times.timed(t, "evaluation"):
        await evaluate_benchmarks(state, t, agent, view)
