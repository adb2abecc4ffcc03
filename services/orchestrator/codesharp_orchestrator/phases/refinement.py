"""Refinement (paper Algorithm 1, from iteration ``loop.mutation_start``): a skill drawn
with P ∝ 1 - ρ, ``loop.mutations`` mutations of it (each with a heuristic) implemented and
sandboxed while the learner trains, then the zero-shot of the elite and of every mutation
on the same worlds; the elite is replaced only by a strictly better mutation."""

import asyncio
import random
from dataclasses import dataclass
from typing import Any

from codesharp.fm.context import ArchiveContext, ArchiveSkill
from codesharp.fm.roles import sample_heuristics
from codesharp.schemas import archive as s
from codesharp_orchestrator.phases.state import LoopState, written_or_refused
from codesharp_orchestrator.version_records import certified_record


@dataclass
class Refinement:
    """An iteration's mutations of one skill, implemented and sandboxed, to be compared."""

    parent: ArchiveSkill
    parent_version: int
    elite: Any  # CertifiedSkill of the elite version
    records: list  # (mutation record, parsed mutation) still to decide
    impls: list  # their implementations
    variants: list  # CertifiedSkill per record, None where the sandbox rejected it


async def plan_refinement(state: LoopState, t: int, context: ArchiveContext) -> Refinement | None:
    """One skill drawn ∝ 1 - ρ, its mutations, implemented and sandboxed (the FM half of
    refinement); None when an interrupted run already replaced its elite this iteration."""
    # deferred: JAX and Craftax, needed once the driver vets the archive
    from codesharp.sharp.certified import CertifiedSkill

    rng = random.Random(f"{state.seed}:mutation:{t}")
    parent, done = await _refinement_parent(state, t, context, rng)
    if done:
        return None
    public = await state.archive.get_skill(parent.name, artifacts=True)
    outcomes = await state.actors.mutator.mutate.remote(
        parent,
        sample_heuristics(state.config.loop.mutations, rng),
        context,
        await _failed_mutations(state, parent.name),
        t,
    )
    records = await _mutation_records(state, t, parent.name, public.version, outcomes)
    impls = await asyncio.gather(
        *(
            state.actors.implementor.implement_mutation.remote(m, parent, context, t, f"it{t}/mimpl{k}")
            for k, (_, m) in enumerate(records)
        )
    )
    variants = [CertifiedSkill.from_check(parent.index, parent.name, i.check) if i.accepted else None for i in impls]
    return Refinement(parent, public.version, CertifiedSkill.from_public(public), records, impls, variants)


def measure_mutations(state: LoopState, t: int, plan: Refinement | None, layout):
    """Start the zero-shot of the elite and every sandboxed mutation (one call on the
    learner, which waits for its next epoch meanwhile and will train on the same
    program); None when there is nothing to compare."""
    if plan is None or not any(plan.variants):
        return None
    versions = [plan.elite, *filter(None, plan.variants)]
    return asyncio.ensure_future(_timed_zero_shot(state, t, layout, versions))


async def _timed_zero_shot(state: LoopState, t: int, layout, versions):
    with state.times.timed(t, "zero_shot"):
        return await state.actors.learner.zero_shot.remote(layout, versions, state.seed * 1000 + t)


async def compare_mutations(state: LoopState, t: int, plan: Refinement, measuring) -> bool:
    """The zero-shot rates of the elite and of every sandboxed mutation on the same
    worlds (``measuring``, from :meth:`measure_mutations`); the best mutation strictly
    better than the elite replaces it. True when one did."""
    rates, counts, before = [None] * len(plan.variants), [None] * len(plan.variants), None
    if measuring is not None:
        measured = iter(await measuring)
        before = next(measured).rate
        results = [next(measured) if v is not None else None for v in plan.variants]
        rates = [r.rate if r is not None else None for r in results]
        counts = [(r.successes, r.trials) if r is not None else None for r in results]
    best = await _record_comparison(state, plan.records, plan.impls, rates, before)
    if best is None:
        return False
    if not await _promote(
        state,
        t,
        plan.parent,
        plan.parent_version,
        (plan.records[best], plan.impls[best]),
        plan.variants[best],
        before,
        rates[best],
    ):
        return False
    state.measured[(plan.variants[best].index, plan.variants[best].certificate)] = counts[best]
    return True


async def _refinement_parent(state: LoopState, t: int, context: ArchiveContext, rng: random.Random):
    """(skill, done): the skill to refine in iteration t, drawn with P ∝ 1 - ρ, or the one
    an interrupted run was refining (done when it had already replaced its elite)."""
    skills = list(context.skills)
    weights = [max(1e-6, 1.0 - (k.success_rate if k.success_rate is not None else 0.0)) for k in skills]
    parent = rng.choices(skills, weights)[0]
    earlier = [m async for m in state.archive.iter_mutations(iteration=t, limit=500)]
    if not earlier:
        return parent, False
    return next(k for k in skills if k.name == earlier[0].skill), any(m.accepted for m in earlier)


async def _failed_mutations(state: LoopState, skill: str) -> list[str]:
    return [
        f"{m.heuristic}: {m.error or 'not better'} ({m.payload.get('description', '')})"
        async for m in state.archive.iter_mutations(skill=skill, limit=500)
        if m.accepted is False
    ]


async def _mutation_records(state: LoopState, t: int, skill: str, version: int, outcomes) -> list[tuple[Any, Any]]:
    """Each mutation's record (keyed by iteration, skill version and slot); returns the
    (record, mutation) pairs still to evaluate."""
    pending = []
    for k, outcome in enumerate(outcomes):
        record = await state.archive.create_mutation(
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
            await state.archive.update_mutation(record.id, s.MutationUpdate(accepted=False, error=outcome.error[:4000]))
            continue
        pending.append((record, outcome.mutation))
    return pending


async def _record_comparison(state: LoopState, records, impls, rates, before) -> int | None:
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
        await state.archive.update_mutation(record.id, update)
    return best


async def _promote(
    state: LoopState, t: int, parent, parent_version: int, chosen, variant, before: float, rate: float
) -> bool:
    """The better mutation becomes the skill's elite version, in one write that also
    accepts the mutation and records its zero-shot rate as the version's first ρ (an
    interrupted run finds the mutation accepted, and does not refine again). A write the
    archive refuses rejects the mutation with the archive's reason instead: False."""
    (record, mutation), impl = chosen
    names = {k.index: k.name for k in state.layout.slots} if state.layout is not None else {}
    recorded = certified_record(
        variant.code, impl.check.prerequisites, names, parent.success_condition, mutation.conditions
    )
    version, reason = await written_or_refused(
        state.archive.add_version(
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
        await state.archive.update_mutation(record.id, s.MutationUpdate(accepted=False, error=reason))
        state.report(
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
        await state.archive.set_elite(parent.name, version.number)
        await state.archive.update_mutation(record.id, s.MutationUpdate(version=version.number, accepted=True))
        await state.archive.record_success_rates(
            [s.SuccessRateIn(skill=parent.name, version=version.number, value=rate)]
        )
    state.report({"event": "mutation", "iteration": t, "skill": parent.name, "before": before, "after": rate})
    return True
