"""Benchmark evaluation as a part of the system (paper §3.2): plan, certify, run, record.

For each benchmark, the policy planner (an FM role) writes a ``BenchmarkSolver`` over the
archive the agent was trained on; it goes through the sandbox (and the repair loop) like
any skill and is certified at an index reserved outside the archive's range; it gets an
embedding; then the agent runs it as its fixed top-level target on seeded worlds
(:mod:`codesharp_learner.benchmark_episodes`), and the result is written to the archive.

Used by ``codesharp eval`` (in one process, with a local sandbox) and by ``codesharp run``
every ``evaluation.eval_every`` iterations (on an evaluator actor beside the learner).
"""

from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from codesharp.evaluation.benchmarks import SOLVER_NAME, Benchmark, Milestone
from codesharp.evaluation.matching import Coverage, cover
from codesharp.evaluation.scoring import BenchmarkResult
from codesharp.fm.context import ArchiveContext, ArchiveSkill
from codesharp.fm.parsers import same_expression
from codesharp.fm.roles import Roles
from codesharp.schemas import evaluations as ev
from codesharp.schemas.evaluations import CODESHARP
from codesharp.schemas.fm import ConditionParsed
from codesharp.sharp.code_facts import code_facts

Check = Callable[[str], Awaitable[dict[str, Any]]]


@dataclass
class PlannedSolver:
    """A benchmark's solver: certified code (or why there is none), the milestone coverage
    of the archive, and how it was planned (backend, slot, attempts, error)."""

    benchmark: Benchmark
    code: str | None = None
    certificate: str | None = None
    artifact: str | None = None
    error: str | None = None
    coverage: list[Coverage] = field(default_factory=list)
    planner: dict[str, Any] = field(default_factory=dict)
    targets: list[str | None] = field(default_factory=list)
    """Per milestone, the skill the solver hands it to (:func:`solver_targets`)."""

    @property
    def ok(self) -> bool:
        return self.code is not None and self.certificate is not None and self.artifact is not None

    def solver(self, index: int):
        """The solver as a certified skill at archive ``index``."""
        # deferred: JAX and Craftax, needed once a solver is loaded
        from codesharp.sharp.certified import CertifiedSkill

        return CertifiedSkill(index, SOLVER_NAME, self.code, self.certificate, self.artifact)


async def planner_context(archive, skills: Sequence, rho: dict[str, float]) -> ArchiveContext:
    """What the planner reads: the evaluated archive's skills (the versions the agent was
    trained on: each one's conditions as that version states them), with the agent's own
    success rates ρ at the checkpoint."""
    public = {p.name: p async for p in archive.iter_skills(limit=500)}
    found = []
    for skill in skills:
        record = public.get(skill.name)
        if record is None:
            raise LookupError(
                f"skill {skill.name} of the checkpoint is not in the archive; evaluate it against the "
                "archive of the run that trained it"
            )
        conditions = record.conditions
        if record.version != skill.version:
            versions = {v.number: v for v in await archive.list_versions(skill.name)}
            conditions = versions[skill.version].conditions if skill.version in versions else conditions
        found.append(
            ArchiveSkill(
                index=skill.index,
                name=skill.name,
                category=record.category,
                description=record.description,
                success_condition=record.success_condition,
                conditions=tuple(
                    ConditionParsed(condition=c.condition, prerequisite=c.prerequisite) for c in conditions
                ),
                code=skill.code,
                success_rate=rho.get(skill.name),
                iteration=record.iteration,
            )
        )
    return ArchiveContext(skills=tuple(sorted(found, key=lambda k: k.index)))


async def plan_solver(
    roles: Roles,
    benchmark: Benchmark,
    context: ArchiveContext,
    index: int,
    check: Check,
    slot: str,
    iteration: int | None = None,
    backend: str = "offline",
) -> PlannedSolver:
    """The planner's solver for ``benchmark``, sandboxed with repairs (any failure is a
    result with its error, never an exception, so one bad answer loses nothing else)."""
    coverage = cover(benchmark.milestones, context.summary())
    impl = await roles.plan(benchmark, context, index, slot, check=check, iteration=iteration)
    planner = {"backend": backend, "slot": slot, "attempts": impl.attempts, "error": impl.error}
    if not impl.accepted:
        return PlannedSolver(
            benchmark, error=impl.error or "the planner gave no usable solver", coverage=coverage, planner=planner
        )
    planner["prerequisites"] = list(impl.check.prerequisites)  # the skills (indices) the solver chains
    names = {s.index: s.name for s in context.skills}
    return PlannedSolver(
        benchmark,
        code=impl.code,
        certificate=impl.check.certificate,
        artifact=impl.check.artifact,
        coverage=coverage,
        planner=planner,
        targets=solver_targets(impl.check.source or impl.code, impl.check.prerequisites, names, benchmark.milestones),
    )


def solver_targets(
    code: str, prerequisites: Sequence[int], names: dict[int, str], milestones: Sequence[Milestone]
) -> list[str | None]:
    """Per milestone, the skill of the solver's first condition that tests the milestone's
    state condition (its prerequisite as the sandbox traced it), None where none does."""
    pairs = list(zip(code_facts(code).conditions, prerequisites, strict=False))
    return [
        next((names.get(i) for e, i in pairs if e is not None and same_expression(e, m.state)), None)
        for m in milestones
    ]


def evaluation_record(
    planned: PlannedSolver | None,
    result: BenchmarkResult,
    *,
    checkpoint_step: int,
    env_step: int,
    seed: int,
    health_floor: float,
    skills: int,
    run_id: int | None = None,
    iteration: int | None = None,
    client_key: str | None = None,
    agent: str = CODESHARP,
) -> ev.EvaluationCreate:
    """The archive record of one benchmark evaluation (``planned`` None: a baseline, which
    acts with no solver)."""
    code, certificate, coverage, planner = (
        (planned.code or "", planned.certificate or "", planned.coverage, planned.planner)
        if planned
        else ("", "", [], {"backend": "none"})
    )
    return ev.EvaluationCreate(
        client_key=client_key,
        run_id=run_id,
        agent=agent,
        benchmark=result.benchmark,
        checkpoint_step=checkpoint_step,
        env_step=env_step,
        iteration=iteration,
        skills=skills,
        episodes=result.episodes,
        max_steps=result.max_steps,
        seed=seed,
        health_floor=health_floor,
        score=result.score,
        score_unfloored=result.score_unfloored,
        milestones=[
            ev.MilestoneRate(
                name=m.name, rate=m.rate, low=m.low, high=m.high, successes=m.successes, mean_step=m.mean_step
            )
            for m in result.milestones
        ],
        reached_at=[list(episode) for episode in result.reached_at],
        coverage=[
            ev.MilestoneCoverage(milestone=c.milestone, skill=c.skill, score=c.score, target=target)
            for c, target in zip(coverage, _padded(planned.targets if planned else [], len(coverage)), strict=True)
        ],
        solver_code=code,
        solver_certificate=certificate,
        planner=planner,
    )


def _padded(items: list, length: int) -> list:
    return (items + [None] * length)[:length]


def summary(results: dict[str, BenchmarkResult], checkpoint_step: int, agent: str = CODESHARP) -> dict[str, Any]:
    """The contract's JSON: ``{"checkpoint", "agent", "benchmarks": {name: {"score", ...}}}``."""
    return {
        "checkpoint": checkpoint_step,
        "agent": agent,
        "benchmarks": {
            name: {
                "score": round(r.score, 4),
                "score_unfloored": round(r.score_unfloored, 4),
                "episodes": r.episodes,
                "max_steps": r.max_steps,
                "milestones": [
                    {"name": m.name, "rate": m.rate, "low": round(m.low, 4), "high": round(m.high, 4)}
                    for m in r.milestones
                ],
            }
            for name, r in results.items()
        },
    }


def table(result: BenchmarkResult, coverage: Sequence[Coverage] = (), targets: Sequence[str | None] = ()) -> str:
    """A Table 2-5 style text table of one benchmark's milestones, each with the skill that
    covers it or, for an uncovered one, the skill the solver approached it through."""
    skills = {
        c.milestone: c.skill or (f"{target} (stand-in)" if target else None)
        for c, target in zip(coverage, _padded(list(targets), len(coverage)), strict=True)
    }
    rows = [
        f"{result.benchmark}: score {result.score:.2f} (geometric mean {result.score_unfloored:.2f}), "
        f"{result.episodes} episodes x {result.max_steps} steps"
    ]
    for m in result.milestones:
        step = f"{m.mean_step:7.0f}" if m.mean_step is not None else "      -"
        via = f"  via {skills.get(m.name) or '(uncovered)'}" if coverage else ""
        rows.append(f"  {m.name:32s} {100 * m.rate:6.1f}% ({100 * m.low:5.1f}-{100 * m.high:5.1f})  step {step}{via}")
    return "\n".join(rows)
