"""The orchestrator: paper Algorithm 1 over the run's actors, with the archive service as
the single source of truth.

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
a step (:data:`ARCHIVE_PROGRAM`): the rest of a rollout compiles once per run. Compilation
needs only the agent's shapes. Running those evaluations and every
archive insertion waits until epoch t has ended, so candidates and mutations are evaluated
on the agent after epoch t exactly as in Algorithm 1; the only difference is that the
prompts of iteration t+1 show the success rates from before epoch t's last updates.

Every outcome is written to the archive with a key derived from (iteration, slot), and FM
answers are deterministic per slot (offline) or cached per slot (real servers), so
re-running an interrupted iteration after a crash rebuilds the same records without
duplicates; the learner comes back at its latest checkpoint.
"""

import asyncio
import contextlib
import random
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import ray

from codesharp.clients.archive import ArchiveError, ArchiveUnavailable
from codesharp.config import RunConfig
from codesharp.evaluation.benchmarks import SOLVER_NAME
from codesharp.fm.context import ArchiveContext, ArchiveSkill, FailedProposal
from codesharp.fm.roles import sample_categories, sample_heuristics
from codesharp.schemas import archive as s
from codesharp.sharp.library import SEEDS, library_sources
from codesharp_learner.embed import MODEL_NAME
from codesharp_orchestrator.evaluation import evaluation_record, planner_context
from codesharp_orchestrator.records import certified_record

# The one program a new archive layout compiles (the learner's ``SharpEnv.evaluate_step``);
# the rest of a rollout is compiled once per run (codesharp_learner.programs).
ARCHIVE_PROGRAM = "jit(evaluate_step)"

# What the proposer is told of proposals that did not join the archive: Algorithm 1's failed
# set (the learnability failures), and apart from it the ideas whose code never passed the
# sandbox. Candidates the judge merely did not pick are not failures, and are not shown.
UNLEARNABLE = (s.ProposalStatus.learnability_failed,)
UNIMPLEMENTABLE = (s.ProposalStatus.implement_failed, s.ProposalStatus.compile_failed, s.ProposalStatus.archive_refused)
CONTEXT_FAILED, CONTEXT_UNIMPLEMENTABLE = 30, 15
DECIDED = (*UNLEARNABLE, *UNIMPLEMENTABLE, s.ProposalStatus.judged_out, s.ProposalStatus.accepted)
LEARNER_RESTARTS = 3  # learner deaths within one training epoch before the run gives up
LEARNER_RESTART_WAIT_S = 600.0  # how long a restarting learner may stay unavailable


@dataclass
class Actors:
    proposer: Any
    implementor: Any
    judge: Any
    mutator: Any
    learner: Any
    evaluators: list
    sandbox: Any  # codesharp_sandbox.pool.SandboxPool


@dataclass
class Refinement:
    """An iteration's mutations of one skill, implemented and sandboxed, to be compared."""

    parent: ArchiveSkill
    parent_version: int
    elite: Any  # CertifiedSkill of the elite version
    records: list  # (mutation record, parsed mutation) still to decide
    impls: list  # their implementations
    variants: list  # CertifiedSkill per record, None where the sandbox rejected it


def refusal(error: Exception) -> str | None:
    """The archive's reason when ``error`` is its refusal of a write (a 4xx: too large,
    invalid, a conflict), which fails that one proposal or mutation; None for anything else
    (an unavailable archive, a bug), which stops the run as before."""

    if isinstance(error, ArchiveError) and not isinstance(error, ArchiveUnavailable) and 400 <= error.status_code < 500:
        return f"the archive refused the write ({error.status_code}): {error.detail}"[:4000]
    return None


async def written_or_refused(write) -> tuple[Any, str | None]:
    """(what awaiting the archive ``write`` returns, None), or (None, the archive's reason)
    when it refuses the write (:func:`refusal`); anything else propagates."""
    try:
        return await write, None
    except Exception as error:
        if (reason := refusal(error)) is None:
            raise
        return None, reason


def dealt(items: list, hands: int) -> list[list]:
    """``items`` dealt round-robin into ``hands`` lists (item k to hand k % hands)."""
    return [list(items[k::hands]) for k in range(hands)]


def gathered(hands: list[list]) -> list:
    """The items of :func:`dealt`'s ``hands`` (or of answers to them, one per item) in
    their original order."""
    count = len(hands)
    return [hands[k % count][k // count] for k in range(sum(map(len, hands)))]


class Orchestrator:
    def __init__(
        self,
        config: RunConfig,
        actors: Actors,
        archive,
        embedder,
        seed: int = 0,
        report: Callable[[dict[str, Any]], None] | None = None,
        *,
        key: str,
    ):
        self.config, self.actors, self.archive, self.embedder = config, actors, archive, embedder
        self.seed = seed
        self.key = key  # the sandbox key: to vet the archive's versions before any program uses them
        self.report = report or (lambda _event: None)
        self.training = None  # (iteration, task) of the running training epoch
        self.last_agent = None  # the latest agent snapshot (a reference)
        self.run_id: int | None = None  # the archive's record of this run (for its evaluations)
        self.log: Callable[[int, dict[str, float]], None] = lambda _step, _values: None  # TensorBoard
        self.evaluations: list[asyncio.Task] = []  # benchmark evaluations still running
        self.compiles: dict[int, dict[str, float]] = {}  # per iteration: compile seconds and archive programs
        self.layout = None  # the last iteration's layout (programs.Layout)
        self.measured: dict[tuple[int, str], tuple[int, int]] = {}  # this iteration's new versions: (successes, trials)

    # -- archive reads

    async def context(self, iteration: int) -> ArchiveContext:
        skills = [
            ArchiveSkill.from_public(p)
            async for p in self.archive.iter_skills(limit=500)
            if p.quarantine_reason is None
        ]  # the FMs build only on what programs can run
        return ArchiveContext(
            skills=tuple(sorted(skills, key=lambda k: k.index)),
            iteration=iteration,
            failed=await self._newest(UNLEARNABLE, CONTEXT_FAILED),
            unimplementable=await self._newest(UNIMPLEMENTABLE, CONTEXT_UNIMPLEMENTABLE),
        )

    async def _newest(self, statuses: tuple[s.ProposalStatus, ...], count: int) -> tuple[FailedProposal, ...]:
        """The newest ``count`` proposals with one of ``statuses`` (each listed newest first)."""
        found = []
        for status in statuses:
            taken = 0
            async for p in self.archive.iter_proposals(status=status.value, order=s.Order.desc.value, limit=count):
                found.append(
                    (
                        p.id,
                        FailedProposal(
                            p.name,
                            p.category,
                            p.description,
                            p.payload.get("success_condition", ""),
                            p.reason or p.error or status.value,
                            p.learnability_rate,
                        ),
                    )
                )
                taken += 1
                if taken == count:
                    break
        return tuple(f for _, f in sorted(found, key=lambda pair: -pair[0])[:count])

    async def certified_archive(self):
        """The archive's elite versions that programs can run (and their goal embeddings).
        A version that fails to load, or depends on one, is quarantined in the archive with
        the reason and left out; the run goes on with the rest."""
        # deferred: JAX and Craftax, needed once the driver vets the archive
        from codesharp.sharp.certified import CertifiedSkill, vet_archive

        listed = sorted(
            [CertifiedSkill.from_public(p) async for p in self.archive.iter_skills(limit=500, artifacts=True)],
            key=lambda k: k.index,
        )
        skills, quarantined = vet_archive(listed, self.key, self.config.largest_rows())
        for q in quarantined:
            await self.archive.quarantine_version(q.skill.name, q.skill.version, q.reason)
            self.report({"event": "quarantined", "skill": q.skill.name, "version": q.skill.version, "reason": q.reason})
        return skills, await self.goals([k.name for k in skills])

    async def goals(self, names: list[str]) -> np.ndarray:
        stored = {e.skill: e.vector for e in await self.archive.list_embeddings() if e.model == MODEL_NAME}
        missing = [n for n in names if n not in stored]
        if missing:
            for name, vector in zip(missing, self.embedder.embed(missing), strict=True):
                await self.archive.put_embedding(name, s.EmbeddingIn(model=MODEL_NAME, vector=vector.tolist()))
                stored[name] = vector.tolist()
        return np.asarray([stored[n] for n in names], np.float32)

    # -- bootstrap

    async def seed_archive(self) -> int:
        """The three seed skills of paper §3 (checked and certified by the sandbox, all at
        once on the sandbox workers), added in their order."""

        missing = [
            (index, spec, code)
            for index, spec, code in library_sources(SEEDS)
            if await self.archive.find_skill(spec.name) is None
        ]
        checks = await asyncio.gather(*(self.actors.sandbox.check(code, {}) for _, _, code in missing))
        vectors = self.embedder.embed([spec.name for _, spec, _ in missing]) if missing else []
        for (index, spec, _), check, vector in zip(missing, checks, vectors, strict=True):
            if not check.ok:
                raise RuntimeError(f"seed skill {spec.name} failed the sandbox: {check.error}")
            await self.archive.create_skill(
                s.SkillCreate(
                    name=spec.name,
                    category=spec.category,
                    description=spec.description,
                    iteration=0,
                    index=index,
                    version=s.VersionCreate(
                        code=check.source,
                        certificate=check.certificate,
                        artifact=check.artifact,
                        success_condition=spec.success_condition,
                        origin=s.SkillOrigin.seed,
                    ),
                    embedding=s.EmbeddingIn(model=MODEL_NAME, vector=vector.tolist()),
                )
            )
        return len(missing)

    # -- the loop

    async def run(self, first: int, last: int) -> None:
        """Iterations ``first`` .. ``last`` (inclusive); waits for the final training epoch.
        The learner first trains on the archive as it is (the seeds, or after a restart its
        restored checkpoint hot-swapped onto what the archive holds now)."""
        await self.actors.learner.set_archive.remote(*await self.certified_archive())
        self.last_agent = self.actors.learner.snapshot.remote()  # shapes for the first prepared evaluations
        for t in range(first, last + 1):
            await self.iteration(t)
        await self.finish_training()
        await asyncio.gather(*self.evaluations)

    async def finish_training(self) -> dict[str, Any] | None:
        """Wait for the running training epoch; its iteration is complete only then."""
        if self.training is None:
            return None
        (t, task), self.training = self.training, None
        summary = await task
        await self.report_compiles(t, [("learner", self.actors.learner)], summary.get("env_steps", 0))
        await self.quarantine_invalid_rewards(summary.get("invalid_rewards", {}))
        await self._phase(t, s.IterationPhase.done, s.IterationStatus.completed)
        self.report({"event": "trained", "iteration": t, **{k: v for k, v in summary.items() if k != "rho"}})
        if self.config.evaluation.evaluates(t):  # the agent after epoch t, asked for before epoch t+1 starts
            agent, view = self.actors.learner.snapshot.remote(), self.actors.learner.evaluation_view.remote()
            self.evaluations.append(asyncio.create_task(self.evaluate_benchmarks(t, agent, view)))
        return summary

    async def report_compiles(self, t: int, processes, env_steps: int | None = None) -> None:
        """Each XLA compilation the ``(name, actor)`` processes did since they were last
        asked, as ``compile`` events of iteration t (program, seconds, persistent-cache
        hit), added to the iteration's totals; with ``env_steps``, the totals so far go to
        TensorBoard (``compile/seconds``, ``compile/archive_programs``)."""
        totals = self.compiles.setdefault(t, {"seconds": 0.0, "archive_programs": 0})
        for name, actor in processes:
            for event in await actor.compile_events.remote():
                self.report({"event": "compile", "iteration": t, "process": name, **event})
                totals["seconds"] = round(totals["seconds"] + event["seconds"], 3)
                totals["archive_programs"] += event["program"] == ARCHIVE_PROGRAM and not event["cache_hit"]
        if env_steps is not None:
            self.report({"event": "compiles", "iteration": t, **totals})
            self.log(
                env_steps,
                {"compile/seconds": totals["seconds"], "compile/archive_programs": totals["archive_programs"]},
            )

    async def quarantine_invalid_rewards(self, invalid: dict[str, dict[str, int]]) -> None:
        """Skills whose rewards broke their promise in training (not finite, outside
        [0, assigned_reward], or paid without success; counted as 0 there) leave the
        training archive: quarantined in the archive, so the next hot swap drops them."""
        for name, seen in invalid.items():
            reason = (
                f"its reward was not finite, outside [0, assigned_reward] or paid without success in "
                f"{seen['count']} training transitions (counted as 0)"
            )
            await self.archive.quarantine_version(name, seen["version"], reason)
            self.report({"event": "quarantined", "skill": name, "version": seen["version"], "reason": reason})

    # -- benchmark evaluation (paper §3.2)

    async def evaluate_benchmarks(self, t: int, agent, view) -> None:
        """The agent after epoch t on every configured benchmark, beside the loop: the
        implementor's actor plans and sandboxes each ``BenchmarkSolver``, an evaluator runs
        it, and the result goes to the archive and TensorBoard (``eval/<benchmark>/...``).
        A failed evaluation is reported as an event; it never stops the run."""
        # deferred: JAX and Flax, needed once an evaluation is prepared
        from codesharp_learner.benchmark import solver_index

        try:
            view = await view
            context = await planner_context(self.archive, view["skills"], view["rho"])
        except Exception as error:  # noqa: BLE001 - reported, the loop goes on
            self.report({"event": "evaluation_failed", "iteration": t, "benchmark": "*", "error": repr(error)[:2000]})
            return
        index = solver_index((k.index for k in view["skills"]), self.config.evaluation.solver_index)
        goal = self.embedder.embed([SOLVER_NAME])[0]
        for name in self.config.evaluation.benchmarks:
            try:
                await self._evaluate_benchmark(t, name, agent, view, context, index, goal)
            except Exception as error:  # noqa: BLE001 - reported, the next benchmark and the loop go on
                self.report(
                    {"event": "evaluation_failed", "iteration": t, "benchmark": name, "error": repr(error)[:2000]}
                )

    async def _evaluate_benchmark(self, t: int, name: str, agent, view, context, index: int, goal) -> None:
        # deferred: JAX and Flax, needed once an evaluation is prepared
        from codesharp_learner.benchmark import min_health

        planned = await self.actors.implementor.plan.remote(name, context, index, f"it{t}/eval/{name}", t)
        if not planned.ok:
            self.report({"event": "evaluation_failed", "iteration": t, "benchmark": name, "error": planned.error})
            return
        solver = planned.solver(index)
        seed = self.seed * 1000 + t
        result = await self.actors.evaluators[-1].benchmark.remote(agent, solver, goal, name, seed)
        await self.archive.create_evaluation(
            evaluation_record(
                planned,
                result,
                checkpoint_step=view["updates"],
                env_step=view["env_steps"],
                seed=seed,
                health_floor=min_health(self.config),
                skills=len(view["skills"]),
                run_id=self.run_id,
                iteration=t,
                client_key=f"it{t}/eval/{name}",
            )
        )
        self.log(
            view["env_steps"],
            {f"eval/{name}/score": result.score, **{f"eval/{name}/{m.name}": m.rate for m in result.milestones}},
        )
        self.report({"event": "evaluated", "iteration": t, "benchmark": name, "score": round(result.score, 3)})

    async def iteration(self, t: int) -> None:
        """While epoch t-1 trains: discovery's FM and sandbox work, refinement's (the
        mutations of the skill drawn from the same archive view), and the compilation of
        the evaluations they need. Then, on the agent after epoch t-1: learnability,
        insertions, the zero-shot comparison; then epoch t starts."""
        await self._phase(t, s.IterationPhase.discovery)
        self.measured = {}
        context = await self.context(t)
        candidates = await self.discover(t, context)
        certified, goals = self._certified_candidates(candidates)
        refining = t >= self.config.loop.mutation_start and self.config.loop.mutations
        plan = await self.plan_refinement(t, context) if refining else None
        layout, compiling = await self.prepare_evaluations(certified, goals, plan)
        await self.finish_training()  # the agent after epoch t-1 evaluates this iteration's candidates
        agent = self.last_agent = self.actors.learner.snapshot.remote()  # the evaluator fetches it once
        await self._compiled(t, compiling)  # so the learner loads the program instead of compiling it too
        measuring = self.measure_mutations(t, plan, layout)  # on the idle learner, beside the learnability test
        accepted = await self.evaluate_candidates(t, candidates, certified, agent, layout)
        if plan is not None:
            await self._phase(t, s.IterationPhase.refinement)
            await self.compare_mutations(t, plan, measuring)
        await self._phase(t, s.IterationPhase.training)
        await self.report_compiles(t, [(f"evaluator{k}", e) for k, e in enumerate(self.actors.evaluators)])
        skills, goals = await self.certified_archive()
        self.training = (t, asyncio.create_task(self.train_epoch(t, skills, goals, layout, self.measured)))
        self.report({"event": "iteration", "iteration": t, "accepted": accepted, "archive": len(skills)})

    async def train_epoch(self, t: int, skills, goals, layout=None, measured=None) -> dict[str, Any]:
        """Epoch t on the learner (``measured``: the rates of the versions new this
        iteration, which they start training at). A learner process that dies is restarted
        by Ray from its latest checkpoint; the epoch then goes on from there to the same end."""
        learner, until, restarts, restarting, waited = self.actors.learner, None, 0, False, 0.0
        while True:
            try:
                await learner.set_archive.remote(
                    skills, goals, layout, measured
                )  # after a restart: the checkpoint's -> this epoch's
                restarting = False
                if until is None:
                    until = await learner.epoch_end.remote(self.config.loop.training_episodes)
                return await learner.train_epoch.remote(until, t)
            except ray.exceptions.RayActorError as error:
                if not (restarting and isinstance(error, ray.exceptions.ActorUnavailableError)):  # a new death
                    restarts += 1
                    if restarts > LEARNER_RESTARTS:
                        raise
                    self.report({"event": "learner_restarted", "iteration": t, "restarts": restarts})
                    restarting = True
                elif waited > LEARNER_RESTART_WAIT_S:  # still restoring its checkpoint, for too long
                    raise
                await asyncio.sleep(2.0)
                waited += 2.0

    async def _phase(self, t: int, phase, status=s.IterationStatus.running) -> None:
        await self.archive.upsert_iteration(s.IterationUpsert(number=t, phase=phase, status=status))
        self.report({"event": "phase", "iteration": t, "phase": phase.value})

    # -- discovery

    async def _proposal(self, t: int, slot: str, **fields) -> Any:
        return await self.archive.create_proposal(s.ProposalCreate(client_key=f"it{t}/{slot}", iteration=t, **fields))

    async def _update(self, record, **fields) -> None:
        await self.archive.update_proposal(record.id, s.ProposalUpdate(**fields))

    async def discover(self, t: int, context: ArchiveContext) -> list[tuple[Any, Any, Any]]:
        """Proposals -> implementations -> sandbox check -> judge (reading the sandbox's
        report) -> repairs of the chosen ones the sandbox rejected. Returns the
        (record, proposal, implementation) of every candidate that passed the sandbox."""

        loop, rng = self.config.loop, random.Random(f"{self.seed}:categories:{t}")
        outcomes = await self.actors.proposer.propose.remote(context, sample_categories(loop.proposals, rng), t)
        parsed, seen = [], set(context.names)
        for k, outcome in enumerate(outcomes):
            proposal = outcome.proposal
            if proposal is None:
                await self._proposal(
                    t,
                    f"p{k}",
                    name=f"(unusable proposal {k})",
                    category=outcome.category,
                    status=s.ProposalStatus.implement_failed,
                    error=outcome.error[:4000],
                    payload={"answer": outcome.answer[:20000]},
                )
                continue
            record = await self._proposal(
                t,
                f"p{k}",
                name=proposal.name,
                category=proposal.category,
                description=proposal.description,
                payload=proposal.model_dump(),
            )
            if record.status in DECIDED:  # decided before an interruption: keep that outcome
                seen.add(proposal.name)
                continue
            if proposal.name in seen:
                await self._update(
                    record, status=s.ProposalStatus.judged_out, reason="duplicate of a skill or proposal"
                )
                continue
            seen.add(proposal.name)
            parsed.append((record, proposal))
        base = context.next_index()
        implementations = await asyncio.gather(
            *(
                self.actors.implementor.implement.remote(p, base + k, context, t, f"it{t}/impl{k}")
                for k, (_, p) in enumerate(parsed)
            )
        )
        implemented = []
        for (record, proposal), impl in zip(parsed, implementations, strict=True):
            if impl.code is None:
                await self._update(record, status=s.ProposalStatus.implement_failed, error=(impl.error or "")[:4000])
            else:
                await self._update(record, status=s.ProposalStatus.implemented, code=impl.code)
                implemented.append((record, proposal, impl))
        checked = await asyncio.gather(
            *(self.actors.implementor.precheck.remote(impl, context) for _, _, impl in implemented)
        )  # the judge reads the sandbox's report
        implemented = [
            (record, proposal, impl) for (record, proposal, _), impl in zip(implemented, checked, strict=True)
        ]
        verdict = await self.actors.judge.judge.remote([(p, i) for _, p, i in implemented], context, t)
        chosen = set(verdict.selected)
        for k, (record, _, _) in enumerate(implemented):
            if k not in chosen:
                await self._update(
                    record,
                    status=s.ProposalStatus.judged_out,
                    reason=(verdict.rejected.get(k) or verdict.error or "not selected by the judge")[:4000],
                )
        repaired = await asyncio.gather(
            *(self.actors.implementor.repair.remote(implemented[k][2], context) for k in sorted(chosen))
        )
        passed = []
        for k, impl in zip(sorted(chosen), repaired, strict=True):
            record, proposal, _ = implemented[k]
            if impl.accepted:
                await self._update(record, code=impl.check.source, reason=verdict.reasons.get(k))
                passed.append((record, proposal, impl))
            else:
                error = (impl.check.error if impl.check else "") or impl.error or "rejected by the sandbox"
                await self._update(record, status=s.ProposalStatus.compile_failed, error=error[:4000], code=impl.code)
        return passed

    def _certified_candidates(self, candidates) -> tuple[list, np.ndarray]:
        # deferred: JAX and Craftax, needed once the driver vets the archive
        from codesharp.sharp.certified import CertifiedSkill

        certified = [
            CertifiedSkill.from_check(impl.index, proposal.name, impl.check) for _, proposal, impl in candidates
        ]
        return certified, self.embedder.embed([c.name for c in certified]) if certified else np.zeros((0, 0))

    async def prepare_evaluations(self, certified, goals, plan: Refinement | None):
        """(layout, compiling) of this iteration: the layout holds the archive as the next
        agent snapshot is trained on, then the sandboxed candidates and mutation variants, in
        the slots of one program (the last iteration's, when it holds them all); every
        evaluator is asked to compile it now (``compiling``: those calls), while that agent
        is still training (only its shapes matter: an earlier snapshot)."""
        # deferred: JAX and Flax, needed once a layout is built
        from codesharp_learner.programs import Layout

        skills, archive_goals = await self.certified_archive()
        extra = list(zip(certified, goals, strict=True))
        if plan is not None:
            goal_of = {k.index: g for k, g in zip(skills, archive_goals, strict=True)}
            extra += [(v, goal_of.get(v.index, archive_goals[0])) for v in plan.variants if v is not None]
        layout = Layout.of(skills, archive_goals, extra)
        if self.layout is not None and self.layout.holds(layout.slots):
            layout = self.layout  # nothing new to compile: the last program serves
        self.layout = layout
        # An actor runs calls in order: its evaluations start once it has compiled. The
        # others start after the first, so they load what it compiled instead of compiling it too.
        first, *others = self.actors.evaluators
        compiling = first.prepare.remote(self.last_agent, layout)
        return layout, [
            compiling,
            *(asyncio.create_task(self._prepare_after(compiling, e, self.last_agent, layout)) for e in others),
        ]

    @staticmethod
    async def _prepare_after(earlier, evaluator, agent, layout) -> None:
        with contextlib.suppress(Exception):  # reported by whoever awaits ``earlier``
            await earlier
        await evaluator.prepare.remote(agent, layout)

    async def _compiled(self, t: int, compiling) -> None:
        """Wait for the evaluators' compilation of the iteration's program. One that failed
        is reported; the evaluations then compile what they need themselves."""
        for call in compiling:
            try:
                await call
            except Exception as error:  # noqa: BLE001 - reported, the iteration goes on
                self.report({"event": "prepare_failed", "iteration": t, "error": repr(error)[:2000]})

    async def learnability(self, t: int, certified, agent, layout) -> list[dict[str, Any]]:
        """Each candidate's learnability result, the candidates shared out among the
        evaluators (each copy of the agent trains on its own, from the same seed)."""
        evaluators = self.actors.evaluators
        shares = dealt(certified, len(evaluators))
        answers = await asyncio.gather(
            *(
                e.learnability.remote(agent, layout, share, self.seed * 1000 + t)
                for e, share in zip(evaluators, shares, strict=True)
                if share
            )
        )
        return gathered(list(answers) + [[]] * (len(shares) - len(answers)))

    async def evaluate_candidates(self, t: int, candidates, certified, agent, layout) -> int:
        """Learnability of the sandboxed candidates (a copy of the agent trained on each);
        accepted ones join the archive."""

        if not certified:
            return 0
        results = await self.learnability(t, certified, agent, layout)
        accepted = 0
        goals = [layout.goals[layout.slot(c)] for c in certified]
        names = {slot.index: slot.name for slot in layout.slots}
        for (record, proposal, impl), skill, goal, result in zip(candidates, certified, goals, results, strict=True):
            rate = min(1.0, result["rate"])
            recorded = certified_record(
                skill.code, impl.check.prerequisites, names, proposal.success_condition, proposal.conditions
            )
            if not result["accepted"]:
                await self._update(
                    record,
                    status=s.ProposalStatus.learnability_failed,
                    learnability_rate=rate,
                    reason=f"learnability {rate:.3f} <= tau_learn {self.config.learner.tau_learn}",
                    mismatch=recorded.mismatch or None,
                )
                continue
            await self._update(record, learnability_rate=rate, mismatch=recorded.mismatch or None)
            created = s.SkillCreate(  # accepts the proposal in the same transaction
                name=proposal.name,
                category=proposal.category,
                description=proposal.description,
                iteration=t,
                index=skill.index,
                version=s.VersionCreate(
                    code=skill.code,
                    certificate=skill.certificate,
                    artifact=skill.artifact,
                    success_condition=recorded.success_condition,
                    assigned_reward=float(proposal.reward),
                    conditions=recorded.conditions,
                    proposal_id=record.id,
                    initial_rate=rate,
                ),
                embedding=s.EmbeddingIn(model=MODEL_NAME, vector=np.asarray(goal).tolist()),
            )
            if await self.accept_skill(t, record, created):
                self.measured[(skill.index, skill.certificate)] = (result["successes"], result["trials"])
                accepted += 1
        return accepted

    async def accept_skill(self, t: int, record, created: s.SkillCreate) -> bool:
        """Write a learnable candidate into the archive. A write the archive refuses fails
        that proposal (``archive_refused``, with the archive's reason: a later resume finds it
        decided), and the iteration goes on; False then."""
        _, reason = await written_or_refused(self.archive.create_skill(created))
        if reason is None:
            return True
        await self._update(record, status=s.ProposalStatus.archive_refused, error=reason, reason=reason)
        self.report({"event": "archive_refused", "iteration": t, "proposal": created.name, "error": reason})
        return False

    # -- refinement

    async def plan_refinement(self, t: int, context: ArchiveContext) -> Refinement | None:
        """One skill drawn ∝ 1 - ρ, its mutations, implemented and sandboxed (the FM half of
        refinement); None when an interrupted run already replaced its elite this iteration."""
        # deferred: JAX and Craftax, needed once the driver vets the archive
        from codesharp.sharp.certified import CertifiedSkill

        rng = random.Random(f"{self.seed}:mutation:{t}")
        parent, done = await self._refinement_parent(t, context, rng)
        if done:
            return None
        public = await self.archive.get_skill(parent.name, artifacts=True)
        outcomes = await self.actors.mutator.mutate.remote(
            parent,
            sample_heuristics(self.config.loop.mutations, rng),
            context,
            await self._failed_mutations(parent.name),
            t,
        )
        records = await self._mutation_records(t, parent.name, public.version, outcomes)
        impls = await asyncio.gather(
            *(
                self.actors.implementor.implement_mutation.remote(m, parent, context, t, f"it{t}/mimpl{k}")
                for k, (_, m) in enumerate(records)
            )
        )
        variants = [
            CertifiedSkill.from_check(parent.index, parent.name, i.check) if i.accepted else None for i in impls
        ]
        return Refinement(parent, public.version, CertifiedSkill.from_public(public), records, impls, variants)

    def measure_mutations(self, t: int, plan: Refinement | None, layout):
        """Start the zero-shot of the elite and every sandboxed mutation (one call on the
        learner, which waits for its next epoch meanwhile and will train on the same
        program); None when there is nothing to compare."""
        if plan is None or not any(plan.variants):
            return None
        versions = [plan.elite, *filter(None, plan.variants)]
        return self.actors.learner.zero_shot.remote(layout, versions, self.seed * 1000 + t)

    async def compare_mutations(self, t: int, plan: Refinement, measuring) -> bool:
        """The zero-shot rates of the elite and of every sandboxed mutation on the same
        worlds (``measuring``, from :meth:`measure_mutations`); the best mutation strictly
        better than the elite replaces it. True when one did."""
        rates, counts, before = [None] * len(plan.variants), [None] * len(plan.variants), None
        if measuring is not None:
            measured = iter(await measuring)
            before = next(measured)["rate"]
            results = [next(measured) if v is not None else None for v in plan.variants]
            rates = [r["rate"] if r is not None else None for r in results]
            counts = [(r["successes"], r["trials"]) if r is not None else None for r in results]
        best = await self._record_comparison(plan.records, plan.impls, rates, before)
        if best is None:
            return False
        if not await self._promote(
            t,
            plan.parent,
            plan.parent_version,
            (plan.records[best], plan.impls[best]),
            plan.variants[best],
            before,
            rates[best],
        ):
            return False
        self.measured[(plan.variants[best].index, plan.variants[best].certificate)] = counts[best]
        return True

    async def _refinement_parent(self, t: int, context: ArchiveContext, rng: random.Random):
        """(skill, done): the skill to refine in iteration t, drawn with P ∝ 1 - ρ, or the one
        an interrupted run was refining (done when it had already replaced its elite)."""
        skills = list(context.skills)
        weights = [max(1e-6, 1.0 - (k.success_rate if k.success_rate is not None else 0.0)) for k in skills]
        parent = rng.choices(skills, weights)[0]
        earlier = (await self.archive.list_mutations(iteration=t, limit=500)).items
        if not earlier:
            return parent, False
        return next(k for k in skills if k.name == earlier[0].skill), any(m.accepted for m in earlier)

    async def _failed_mutations(self, skill: str) -> list[str]:
        history = await self.archive.list_mutations(skill=skill, limit=500)
        return [
            f"{m.heuristic}: {m.error or 'not better'} ({m.payload.get('description', '')})"
            for m in history.items
            if m.accepted is False
        ]

    async def _mutation_records(self, t: int, skill: str, version: int, outcomes) -> list[tuple[Any, Any]]:
        """Each mutation's record (keyed by iteration, skill version and slot); returns the
        (record, mutation) pairs still to evaluate."""
        pending = []
        for k, outcome in enumerate(outcomes):
            record = await self.archive.create_mutation(
                s.MutationCreate(
                    client_key=f"it{t}/{skill}/v{version}/m{k}",
                    iteration=t,
                    skill=skill,
                    parent_version=version,
                    heuristic=outcome.heuristic,
                    payload=outcome.mutation.model_dump() if outcome.mutation else {},
                )
            )
            if record.accepted is not None:  # decided before an interruption
                continue
            if outcome.mutation is None:
                await self.archive.update_mutation(
                    record.id, s.MutationUpdate(accepted=False, error=outcome.error[:4000])
                )
                continue
            pending.append((record, outcome.mutation))
        return pending

    async def _record_comparison(self, records, impls, rates, before) -> int | None:
        """Write each mutation's outcome; the position of the best one strictly better than
        the elite (it stays undecided until :meth:`_promote`), else None."""
        better = [k for k, rate in enumerate(rates) if rate is not None and rate > before]
        best = max(better, key=lambda k: rates[k], default=None)
        for k, ((record, _), impl, rate) in enumerate(zip(records, impls, rates, strict=True)):
            if rate is None:
                error = (impl.check.error if impl.check else "") or impl.error or "rejected by the sandbox"
                update = s.MutationUpdate(rate_before=before, accepted=False, error=error[:4000])
            elif k == best:
                update = s.MutationUpdate(rate_before=before, rate_after=rate)
            else:
                update = s.MutationUpdate(rate_before=before, rate_after=rate, accepted=False)
            await self.archive.update_mutation(record.id, update)
        return best

    async def _promote(self, t: int, parent, parent_version: int, chosen, variant, before: float, rate: float) -> bool:
        """The better mutation becomes the skill's elite version, in one write that also
        accepts the mutation and records its zero-shot rate as the version's first ρ (an
        interrupted run finds the mutation accepted, and does not refine again). A write the
        archive refuses rejects the mutation with the archive's reason instead: False."""
        (record, mutation), impl = chosen
        names = {k.index: k.name for k in self.layout.slots} if self.layout is not None else {}
        recorded = certified_record(
            variant.code, impl.check.prerequisites, names, parent.success_condition, mutation.conditions
        )
        version, reason = await written_or_refused(
            self.archive.add_version(
                parent.name,
                s.VersionCreate(
                    code=variant.code,
                    certificate=variant.certificate,
                    artifact=variant.artifact,
                    success_condition=parent.success_condition,
                    conditions=recorded.conditions,
                    origin=s.SkillOrigin.mutation,
                    parent_version=parent_version,
                    mutation_heuristic=s.MutationHeuristic(record.heuristic),
                    mutation_id=record.id,
                    make_elite=True,
                    initial_rate=rate,
                ),
            )
        )
        if reason is not None:
            await self.archive.update_mutation(record.id, s.MutationUpdate(accepted=False, error=reason))
            self.report(
                {
                    "event": "archive_refused",
                    "iteration": t,
                    "skill": parent.name,
                    "mutation": record.id,
                    "error": reason,
                }
            )
            return False
        if not version.is_elite:  # the code was an earlier version: that one becomes the elite
            await self.archive.set_elite(parent.name, version.number)
            await self.archive.update_mutation(record.id, s.MutationUpdate(version=version.number, accepted=True))
            await self.archive.record_success_rates(
                [s.SuccessRateIn(skill=parent.name, version=version.number, value=rate)]
            )
        self.report({"event": "mutation", "iteration": t, "skill": parent.name, "before": before, "after": rate})
        return True
