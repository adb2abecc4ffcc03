"""What the loop reads of the archive: the FMs' context (the runnable skills, the failed
proposals), the elite versions that programs can run with their goal embeddings, and the
seed skills the archive starts from (paper §3)."""

import asyncio
from collections import Counter

import numpy as np

from codesharp.fm.context import ArchiveContext, ArchiveSkill, FailedProposal
from codesharp.schemas import archive as s
from codesharp.sharp.library import SEEDS, library_sources
from codesharp_learner.embed import MODEL_NAME
from codesharp_orchestrator.phases.state import LoopState

# What the proposer is told of proposals that did not join the archive: Algorithm 1's failed
# set (the learnability failures), and apart from it the ideas whose code never passed the
# sandbox. Candidates the judge merely did not pick are not failures, and are not shown.
UNLEARNABLE = (s.ProposalStatus.learnability_failed,)
UNIMPLEMENTABLE = (s.ProposalStatus.implement_failed, s.ProposalStatus.compile_failed, s.ProposalStatus.archive_refused)
CONTEXT_FAILED, CONTEXT_UNIMPLEMENTABLE = 30, 15


async def context(state: LoopState, iteration: int) -> ArchiveContext:
    """What the FMs are told at ``iteration``: the archive's skills that programs can run
    (quarantined ones left out), in index order, with the recent failures of learnability
    and implementation."""
    skills = [
        ArchiveSkill.from_public(p) async for p in state.archive.iter_skills(limit=500) if p.quarantine_reason is None
    ]  # the FMs build only on what programs can run
    failed, counts = await failures(state, UNLEARNABLE, CONTEXT_FAILED)
    unimplementable, more = await failures(state, UNIMPLEMENTABLE, CONTEXT_UNIMPLEMENTABLE)
    return ArchiveContext(
        skills=tuple(sorted(skills, key=lambda k: k.index)),
        iteration=iteration,
        failed=failed,
        unimplementable=unimplementable,
        failure_counts=dict(Counter(counts) + Counter(more)),
    )


def failed_proposal(p: s.ProposalPublic, status: s.ProposalStatus) -> FailedProposal:
    """A failed proposal record as the FMs read it (its prerequisites' rates from its payload)."""
    return FailedProposal(
        p.name,
        p.category,
        p.description,
        p.payload.get("success_condition", ""),
        p.reason or p.error or status.value,
        p.learnability_rate,
        p.iteration,
        dict(p.payload.get("prerequisite_rates") or {}),
    )


async def failures(
    state: LoopState, statuses: tuple[s.ProposalStatus, ...], count: int
) -> tuple[tuple[FailedProposal, ...], Counter]:
    """The newest ``count`` proposals with one of ``statuses`` (newest first), and how many
    of the run's proposals with them failed, by :func:`~codesharp.fm.retry.failure_key`."""
    found, counts = [], Counter()
    for status in statuses:
        async for p in state.archive.iter_proposals(status=status.value, order=s.Order.desc.value, limit=500):
            failed = failed_proposal(p, status)
            counts[failed.key] += 1
            found.append((p.id, failed))
    return tuple(f for _, f in sorted(found, key=lambda pair: -pair[0])[:count]), counts


async def certified_archive(state: LoopState):
    """The archive's elite versions that programs can run (and their goal embeddings).
    A version that fails to load, or depends on one, is quarantined in the archive with
    the reason and left out; the run goes on with the rest."""
    # deferred: JAX and Craftax, needed once the driver vets the archive
    from codesharp.sharp.certified import CertifiedSkill, vet_archive

    listed = sorted(
        [CertifiedSkill.from_public(p) async for p in state.archive.iter_skills(limit=500, artifacts=True)],
        key=lambda k: k.index,
    )
    skills, quarantined = vet_archive(listed, state.key, state.config.largest_rows())
    for q in quarantined:
        await state.archive.quarantine_version(q.skill.name, q.skill.version, q.reason)
        state.report({"event": "quarantined", "skill": q.skill.name, "version": q.skill.version, "reason": q.reason})
    return skills, await goals(state, [k.name for k in skills])


async def goals(state: LoopState, names: list[str]) -> np.ndarray:
    """The text embeddings of ``names``, in order: the archive's stored ones, the missing
    ones embedded and stored first."""
    stored = {e.skill: e.vector for e in await state.archive.list_embeddings() if e.model == MODEL_NAME}
    missing = [n for n in names if n not in stored]
    if missing:
        for name, vector in zip(missing, state.embedder.embed(missing), strict=True):
            await state.archive.put_embedding(name, s.EmbeddingIn(model=MODEL_NAME, vector=vector.tolist()))
            stored[name] = vector.tolist()
    return np.asarray([stored[n] for n in names], np.float32)


async def seed_archive(state: LoopState) -> int:
    """The three seed skills of paper §3 (checked and certified by the sandbox, all at
    once on the sandbox workers), added in their order."""

    missing = [
        (index, spec, code)
        for index, spec, code in library_sources(SEEDS)
        if await state.archive.find_skill(spec.name) is None
    ]
    checks = await asyncio.gather(*(state.actors.sandbox.check(code, {}) for _, _, code in missing))
    vectors = state.embedder.embed([spec.name for _, spec, _ in missing]) if missing else []
    for (index, spec, _), check, vector in zip(missing, checks, vectors, strict=True):
        if not check.ok:
            raise RuntimeError(f"seed skill {spec.name} failed the sandbox: {check.error}")
        await state.archive.create_skill(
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
