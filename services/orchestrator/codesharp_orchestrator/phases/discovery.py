"""Discovery (paper Algorithm 1, first half): ``loop.proposals`` proposals, one category
each -> implementations -> the sandbox's check -> the judge keeps at most
``loop.judge_keep`` -> at most ``loop.repairs`` repairs of the chosen ones -> learnability
of each on the evaluators (a copy of the agent trained on it) -> the archive, or the failed
list. Every record is keyed by (iteration, slot), so a resumed iteration finds it decided."""

import asyncio
import random
from typing import Any

import numpy as np

from codesharp.fm.context import ArchiveContext
from codesharp.fm.roles import sample_categories
from codesharp.schemas import archive as s
from codesharp_learner.embed import MODEL_NAME
from codesharp_orchestrator.phases.archive_view import UNIMPLEMENTABLE, UNLEARNABLE
from codesharp_orchestrator.phases.state import LoopState, dealt, gathered, written_or_refused
from codesharp_orchestrator.version_records import certified_record

DECIDED = (*UNLEARNABLE, *UNIMPLEMENTABLE, s.ProposalStatus.judged_out, s.ProposalStatus.accepted)


async def _proposal(state: LoopState, t: int, slot: str, **fields) -> Any:
    return await state.archive.create_proposal(s.ProposalCreate(client_key=f"it{t}/{slot}", iteration=t, **fields))


async def _update(state: LoopState, record, **fields) -> None:
    await state.archive.update_proposal(record.id, s.ProposalUpdate(**fields))


def proposal_payload(proposal, context: ArchiveContext) -> dict[str, Any]:
    """What a proposal record keeps besides its fields: the proposal, its prerequisites'
    success rates now (a later retry is judged against them), and, when it repeats a failed
    proposal, why that may be tried again (:mod:`codesharp.fm.retry`)."""
    rates = context.rates()
    payload = {
        **proposal.model_dump(),
        "prerequisite_rates": {c.prerequisite: rates.get(c.prerequisite) for c in proposal.conditions},
    }
    note = context.retry_note(proposal.name, proposal.success_condition)
    return payload if note is None else {**payload, "retry": note}


async def discover(state: LoopState, t: int, context: ArchiveContext) -> list[tuple[Any, Any, Any]]:
    """Proposals -> implementations -> sandbox check -> judge (reading the sandbox's
    report) -> repairs of the chosen ones the sandbox rejected. Returns the
    (record, proposal, implementation) of every candidate that passed the sandbox."""

    loop, rng = state.config.loop, random.Random(f"{state.seed}:categories:{t}")
    outcomes = await state.actors.proposer.propose.remote(context, sample_categories(loop.proposals, rng), t)
    parsed, seen = [], set(context.names)
    for k, outcome in enumerate(outcomes):
        proposal = outcome.proposal
        if proposal is None:
            await _proposal(
                state,
                t,
                f"p{k}",
                name=f"(unusable proposal {k})",
                category=outcome.category,
                status=s.ProposalStatus.implement_failed,
                error=outcome.error[:4000],
                payload={"answer": outcome.answer[:20000]},
            )
            continue
        record = await _proposal(
            state,
            t,
            f"p{k}",
            name=proposal.name,
            category=proposal.category,
            description=proposal.description,
            payload=proposal_payload(proposal, context),
        )
        if record.status in DECIDED:  # decided before an interruption: keep that outcome
            seen.add(proposal.name)
            continue
        if proposal.name in seen:
            await _update(state, record, status=s.ProposalStatus.judged_out, reason="duplicate of a skill or proposal")
            continue
        seen.add(proposal.name)
        parsed.append((record, proposal))
    base = context.next_index()
    implementations = await asyncio.gather(
        *(
            state.actors.implementor.implement.remote(p, base + k, context, t, f"it{t}/impl{k}")
            for k, (_, p) in enumerate(parsed)
        )
    )
    implemented = []
    for (record, proposal), impl in zip(parsed, implementations, strict=True):
        if impl.code is None:
            await _update(state, record, status=s.ProposalStatus.implement_failed, error=(impl.error or "")[:4000])
        else:
            await _update(state, record, status=s.ProposalStatus.implemented, code=impl.code)
            implemented.append((record, proposal, impl))
    checked = await asyncio.gather(
        *(state.actors.implementor.precheck.remote(impl, context) for _, _, impl in implemented)
    )  # the judge reads the sandbox's report
    implemented = [(record, proposal, impl) for (record, proposal, _), impl in zip(implemented, checked, strict=True)]
    verdict = await state.actors.judge.judge.remote([(p, i) for _, p, i in implemented], context, t)
    chosen = set(verdict.selected)
    for k, (record, _, _) in enumerate(implemented):
        if k not in chosen:
            await _update(
                state,
                record,
                status=s.ProposalStatus.judged_out,
                reason=(verdict.rejected.get(k) or verdict.error or "not selected by the judge")[:4000],
            )
    repaired = await asyncio.gather(
        *(state.actors.implementor.repair.remote(implemented[k][2], context) for k in sorted(chosen))
    )
    passed = []
    for k, impl in zip(sorted(chosen), repaired, strict=True):
        record, proposal, _ = implemented[k]
        if impl.accepted:
            await _update(state, record, code=impl.check.source, reason=verdict.reasons.get(k))
            passed.append((record, proposal, impl))
        else:
            error = (impl.check.error if impl.check else "") or impl.error or "rejected by the sandbox"
            await _update(state, record, status=s.ProposalStatus.compile_failed, error=error[:4000], code=impl.code)
    return passed


def certified_candidates(state: LoopState, candidates) -> tuple[list, np.ndarray]:
    """The candidates as certified skills (their sandbox verdicts), with their goal embeddings."""
    # deferred: JAX and Craftax, needed once the driver vets the archive
    from codesharp.sharp.certified import CertifiedSkill

    certified = [CertifiedSkill.from_check(impl.index, proposal.name, impl.check) for _, proposal, impl in candidates]
    return certified, state.embedder.embed([c.name for c in certified]) if certified else np.zeros((0, 0))


async def learnability(state: LoopState, t: int, certified, agent, layout) -> list[s.Learnability]:
    """Each candidate's learnability result, the candidates shared out among the
    evaluators (each copy of the agent trains on its own, from the same seed)."""
    evaluators = state.actors.evaluators
    shares = dealt(certified, len(evaluators))
    with state.times.timed(t, "learnability"):
        answers = await asyncio.gather(
            *(
                e.learnability.remote(agent, layout, share, state.seed * 1000 + t)
                for e, share in zip(evaluators, shares, strict=True)
                if share
            )
        )
    return gathered(list(answers) + [[]] * (len(shares) - len(answers)))


async def evaluate_candidates(state: LoopState, t: int, candidates, certified, agent, layout) -> int:
    """Learnability of the sandboxed candidates (a copy of the agent trained on each);
    accepted ones join the archive."""

    if not certified:
        return 0
    results = await learnability(state, t, certified, agent, layout)
    accepted = 0
    goals = [layout.goals[layout.slot(c)] for c in certified]
    names = {slot.index: slot.name for slot in layout.slots}
    for (record, proposal, impl), skill, goal, result in zip(candidates, certified, goals, results, strict=True):
        rate = result.after.rate
        recorded = certified_record(
            skill.code, impl.check.prerequisites, names, proposal.success_condition, proposal.conditions
        )
        if not result.accepted:
            await _update(
                state,
                record,
                status=s.ProposalStatus.learnability_failed,
                learnability_rate=rate,
                learnability=result,
                reason=unlearnable_reason(result, state.config.learner.tau_learn),
                mismatch=recorded.mismatch or None,
            )
            continue
        await _update(state, record, learnability_rate=rate, learnability=result, mismatch=recorded.mismatch or None)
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
        if await accept_skill(state, t, record, created):
            state.measured[(skill.index, skill.certificate)] = (result.after.successes, result.after.trials)
            accepted += 1
    return accepted


def unlearnable_reason(result: s.Learnability, tau_learn: float) -> str:
    """Why a candidate failed its learnability test, in the words the proposer reads."""
    before, after = result.before, result.after
    return (
        f"after training, {after.successes}/{after.trials} = {after.rate:.3f} <= tau_learn {tau_learn} "
        f"and no significant progress over {before.successes}/{before.trials} before training "
        f"(attempts of up to {result.horizon} steps)"
    )


async def accept_skill(state: LoopState, t: int, record, created: s.SkillCreate) -> bool:
    """Write a learnable candidate into the archive. A write the archive refuses fails
    that proposal (``archive_refused``, with the archive's reason: a later resume finds it
    decided), and the iteration goes on; False then."""
    _, reason = await written_or_refused(state.archive.create_skill(created))
    if reason is None:
        return True
    await _update(state, record, status=s.ProposalStatus.archive_refused, error=reason, reason=reason)
    state.report({"event": "archive_refused", "iteration": t, "proposal": created.name, "error": reason})
    return False
