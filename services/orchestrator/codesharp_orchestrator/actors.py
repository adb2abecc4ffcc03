"""The Ray actors of a run.

- :class:`FMActor`: one per FM role family (proposer, implementor, judge, mutator); async,
  so one actor keeps many FM calls in flight. The implementor holds the sandbox workers'
  handles (given at creation, so a restarted actor has them too) for its repair loop.
  Every call is recorded in the archive and cached in the run directory, keyed by its slot,
  so a restarted actor or a resumed run gets the same answers without asking again.
- :class:`EvaluatorActor`: learnability and benchmark evaluations on a snapshot of the
  agent (a pool of them runs beside the learner).
- :class:`LearnerActor`: the long-running learner; on (re)start it restores its latest
  checkpoint, so Ray's restart of a killed learner resumes where it was. Between epochs it
  also runs an iteration's zero-shot comparison, on the program it trains on next.

All restart on failure (``max_restarts=-1``). Methods are idempotent or pure given their
arguments, so Ray may retry them (``max_task_retries``).
"""

import time
from pathlib import Path
from typing import TYPE_CHECKING

import ray

from codesharp.clients.archive import ArchiveClient, AsyncArchiveClient
from codesharp.config import LoopConfig, RunConfig
from codesharp.evaluation.benchmarks import BENCHMARKS
from codesharp.fm.client import ChatClient, ResponseCache, RoleSettings, archive_recorder
from codesharp.fm.context import ArchiveContext, ArchiveSkill
from codesharp.fm.envdesc import environment_description
from codesharp.fm.offline import OfflineBackend
from codesharp.fm.roles import Implementation, JudgeOutcome, MutationOutcome, OpenAIBackend, ProposalOutcome, Roles
from codesharp.jax_cache import Compilation, CompileLog, enable_persistent_cache
from codesharp.learner_reports import EvaluationView, LearnerStatus, TrainingSummary
from codesharp.logs import configure
from codesharp.run_settings import FMSettings
from codesharp.schemas.archive import Learnability
from codesharp.schemas.fm import MutationParsed, ProposalParsed
from codesharp.sharp.check_result import CheckResult
from codesharp_orchestrator.benchmark_evaluation import plan_solver

if TYPE_CHECKING:  # the learner's modules load in the actors' processes, where they run
    from codesharp_learner.evaluator import RateResult


def fm_backend(fm: FMSettings, run_dir: str, recorder):
    """The FM backend a run's settings name: the offline one, or an OpenAI-compatible
    server behind the run's response cache; every call goes to ``recorder``."""

    if fm.backend == "offline":
        return OfflineBackend(seed=fm.seed, recorder=recorder, proposer=fm.proposer)

    settings = RoleSettings(base_url=fm.base_url, model=fm.model)
    client = ChatClient(
        {"default": settings}, cache=ResponseCache(str(Path(run_dir) / "fm-cache.sqlite")), recorder=recorder
    )
    return OpenAIBackend(client)


def prerequisite_graph(context: ArchiveContext) -> dict[int, list[int]]:
    """index -> prerequisite indices, as the sandbox's archive check reads it."""
    indices = context.indices()
    return {s.index: [indices[p] for p in s.prerequisites if p in indices] for s in context.skills}


@ray.remote(max_restarts=-1, max_task_retries=2, num_cpus=0)
class FMActor:
    """One FM role's process: each method is the :class:`~codesharp.fm.roles.Roles` method of
    its name (the implementor's checks bound to the context's prerequisite graph, in its
    sandbox pool), its FM calls recorded in the archive and cached in the run directory."""

    def __init__(
        self,
        role: str,
        fm: FMSettings,
        archive_url: str,
        token: str,
        run_dir: str,
        loop: LoopConfig,
        sandbox_workers: list | None = None,
    ):
        _logging(f"fm.{role}")
        self.role = role
        self.backend_name = fm.backend
        self.archive = AsyncArchiveClient(archive_url, token, **loop.archive_client())
        backend = fm_backend(fm, run_dir, archive_recorder(self.archive))
        self.roles = Roles(backend, environment_description(), repairs=loop.repairs, judge_keep=loop.judge_keep)
        self.sandbox, self.checking_s = None, 0.0
        if sandbox_workers:
            # deferred: JAX and Craftax, only for an implementor with sandbox workers
            from codesharp_sandbox.pool import SandboxPool

            self.sandbox = SandboxPool.attach(sandbox_workers)

    def _check(self, context: ArchiveContext):
        graph = prerequisite_graph(context)

        async def check(code: str) -> CheckResult:
            started = time.monotonic()
            try:
                return await self.sandbox.check(code, graph)
            finally:
                self.checking_s += time.monotonic() - started

        return check

    def sandbox_seconds(self) -> float:
        """Wall seconds this actor's sandbox checks took since the last call (concurrent
        checks each count whole)."""
        taken, self.checking_s = self.checking_s, 0.0
        return round(taken, 3)

    async def propose(self, context: ArchiveContext, categories: list[str], iteration: int) -> list[ProposalOutcome]:
        """One proposal per category (:meth:`Roles.propose`)."""
        return await self.roles.propose(context, categories, iteration)

    async def implement(
        self, proposal: ProposalParsed, index: int, context: ArchiveContext, iteration: int, slot: str
    ) -> Implementation:
        """The code of ``proposal`` as skill ``index``, unchecked (:meth:`Roles.implement`)."""
        return await self.roles.implement(proposal, index, context, iteration, slot)

    async def precheck(self, implementation: Implementation, context: ArchiveContext) -> Implementation:
        """``implementation`` with the sandbox's verdict on it as written, for the judge."""
        return await self.roles.precheck(implementation, self._check(context))

    async def repair(self, implementation: Implementation, context: ArchiveContext) -> Implementation:
        """``implementation`` checked and repaired until the sandbox accepts it or the
        repair budget is spent (:meth:`Roles.repair`)."""
        return await self.roles.repair(implementation, self._check(context))

    async def judge(self, candidates: list, context: ArchiveContext, iteration: int) -> JudgeOutcome:
        """The candidates ((proposal, implementation) pairs) to keep (:meth:`Roles.judge`)."""
        return await self.roles.judge(candidates, context, iteration)

    async def mutate(
        self, parent: ArchiveSkill, heuristics: list[str], context: ArchiveContext, failed: list[str], iteration: int
    ) -> list[MutationOutcome]:
        """One mutation of ``parent`` per heuristic, told the mutations that failed before
        (:meth:`Roles.mutate`)."""
        return await self.roles.mutate(parent, heuristics, context, failed, iteration)

    async def implement_mutation(
        self, mutation: MutationParsed, parent: ArchiveSkill, context: ArchiveContext, iteration: int, slot: str
    ) -> Implementation:
        """The code of ``mutation``, repaired until the sandbox accepts it
        (:meth:`Roles.implement_mutation`)."""
        return await self.roles.implement_mutation(
            mutation, parent, context, iteration, slot, check=self._check(context)
        )

    async def plan(self, benchmark: str, context, index, slot, iteration):
        """A sandboxed, certified ``BenchmarkSolver`` for ``benchmark`` (a PlannedSolver)."""

        return await plan_solver(
            self.roles, BENCHMARKS[benchmark], context, index, self._check(context), slot, iteration, self.backend_name
        )


def _enable_cache() -> None:
    enable_persistent_cache()


def _logging(component: str) -> None:
    """An actor's records go to its worker's stderr, which Ray keeps (the dashboard's log view)."""

    configure(component)


@ray.remote(max_restarts=-1, max_task_retries=2, num_cpus=1)
class EvaluatorActor:
    """Learnability and benchmark evaluations on agent snapshots (pure given the inputs),
    learnability on the compiled programs of an iteration's layout. :meth:`prepare` compiles
    them ahead, while the agent they are for still trains (``like``: an earlier snapshot,
    for the shapes); the evaluations then run at once."""

    def __init__(self, config: RunConfig, key: str):
        _logging("evaluator")
        _enable_cache()
        # deferred: JAX and Flax, needed once a layout is built
        from codesharp_learner.programs import ProgramCache

        self.config, self.key = config, key
        self.compiles = CompileLog.watch()
        self.programs = ProgramCache(config, key)

    def prepare(self, like, layout) -> None:
        """Compile the training and measuring programs of ``layout`` for agents shaped like
        the snapshot ``like``, so the iteration's learnability tests start at once."""
        # deferred: JAX and Flax, only in the evaluator actor's process
        from codesharp_learner.evaluator import prepare

        prepare(self.config, self.programs.get(layout), like)

    def learnability(self, agent, layout, candidates, seed: int) -> list[Learnability]:
        """The learnability test of each of ``candidates`` (certified versions) against the
        snapshot ``agent``, on a layout that holds both (``layout`` when it does), from
        the worlds of ``seed`` (:func:`codesharp_learner.evaluator.learnability`)."""
        # deferred: JAX and Flax, only in the evaluator actor's process
        from codesharp_learner.evaluator import covering, learnability

        programs = self.programs.get(covering(layout, agent, candidates))
        return learnability(self.config, programs, agent, candidates, seed)

    def benchmark(self, agent, solver, solver_goal, benchmark: str, seed: int):
        """``agent`` on ``benchmark`` with ``solver`` as its fixed target (a BenchmarkResult)."""
        # deferred: JAX and Flax, needed once an evaluation is prepared
        from codesharp_learner.benchmark_episodes import run_benchmark

        return run_benchmark(self.config, self.key, agent, solver, solver_goal, BENCHMARKS[benchmark], seed)

    def compile_events(self) -> list[Compilation]:
        """The compilations of this process since the last call."""
        return self.compiles.drain()


@ray.remote(max_restarts=-1, max_task_retries=0, num_cpus=1)
class LearnerActor:
    """The learner in its own process; restores its latest checkpoint when (re)started."""

    def __init__(self, config: RunConfig, run_dir: str, key: str, archive_url: str, token: str, seed: int = 0):
        _logging("learner")
        _enable_cache()
        # deferred: JAX and Flax, only in the learner actor's process
        from codesharp_learner.learner import Learner

        self.compiles = CompileLog.watch()
        self.learner = Learner(config, run_dir, key, seed)
        self.archive = ArchiveClient(archive_url, token, **config.loop.archive_client())
        self.restored = self.learner.restore()
        self.last_training: TrainingSummary | None = None

    def status(self) -> LearnerStatus:
        """Where the learner stands; during an epoch, its last progress report."""
        return LearnerStatus(
            restored_from=self.restored,
            restore_problems=tuple(self.learner.restore_problems),
            updates=self.learner.updates,
            env_steps=self.learner.env_steps,
            skills=tuple(s.name for s in self.learner.skills),
            last_training=self.last_training,
        )

    def set_archive(self, skills, goals, layout=None, measured=None) -> bool:
        """Train on ``skills`` with text embeddings ``goals`` from now on
        (:meth:`Learner.set_archive`); whether anything changed."""
        return self.learner.set_archive(skills, goals, layout, measured)

    def compile_events(self) -> list[Compilation]:
        """The compilations of this process since the last call."""
        return self.compiles.drain()

    @ray.method(max_task_retries=2)  # pure given the agent, which a restarted learner restores
    def zero_shot(self, layout, versions, seed: int) -> "list[RateResult]":
        """Zero-shot rates of the current agent with each of ``versions`` as target, on the
        program of ``layout`` (the one its next epoch trains on)."""
        return self.learner.zero_shot(versions, seed, layout)

    def snapshot(self):
        """The current agent (parameters and archive) for evaluations, an AgentSnapshot."""
        return self.learner.snapshot()

    def evaluation_view(self) -> EvaluationView:
        """What a benchmark evaluation of the current agent needs besides its snapshot."""
        return EvaluationView(
            skills=self.learner.skills,
            rho=self.learner.success_rates(),
            updates=self.learner.updates,
            env_steps=self.learner.env_steps,
        )

    def epoch_end(self, episodes: int) -> int:
        """The update count at which an epoch of ``episodes`` episodes per environment,
        starting now, ends."""
        return self.learner.updates + self.learner.config.updates_for_episodes(episodes)

    def train_epoch(self, until: int, iteration: int) -> TrainingSummary:
        """Algorithm 2 up to update ``until`` (see :meth:`epoch_end`; after a restart from a
        checkpoint inside the epoch, only what is left of it), then ρ to the archive and a
        checkpoint (:meth:`~codesharp_learner.learner.Learner.train_epoch`)."""

        def note(summary: TrainingSummary) -> None:
            self.last_training = summary

        return self.learner.train_epoch(until, iteration, self.archive, progress=note)
