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
on the learner while the FM phase of iteration t+1 (proposal, implementation, judge,
sandbox) goes on. Everything that uses the agent (learnability, zero-shot) and every
archive insertion waits until epoch t has ended, so candidates are evaluated on the agent
after epoch t exactly as in Algorithm 1; the only difference is that the prompts of
iteration t+1 show the success rates from before epoch t's last updates.

Every outcome is written to the archive with a key derived from (iteration, slot), and FM
answers are deterministic per slot (offline) or cached per slot (real servers), so
re-running an interrupted iteration after a crash rebuilds the same records without
duplicates; the learner comes back at its latest checkpoint.
"""

import asyncio
import random
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import ray

from codesharp.config import RunConfig
from codesharp.fm.context import ArchiveContext, ArchiveSkill, FailedProposal
from codesharp.schemas import archive as s

FAILED = (s.ProposalStatus.implement_failed, s.ProposalStatus.compile_failed, s.ProposalStatus.judged_out,
          s.ProposalStatus.learnability_failed)
DECIDED = (*FAILED, s.ProposalStatus.accepted)


@dataclass
class Actors:
    proposer: Any
    implementor: Any
    judge: Any
    mutator: Any
    learner: Any
    evaluators: list
    sandbox: Any  # codesharp_sandbox.pool.SandboxPool


class Orchestrator:
    def __init__(self, config: RunConfig, actors: Actors, archive, embedder, seed: int = 0,
                 report: Callable[[dict[str, Any]], None] | None = None):
        self.config, self.actors, self.archive, self.embedder = config, actors, archive, embedder
        self.seed = seed
        self.report = report or (lambda _event: None)
        self._evaluator = 0
        self.training = None  # (iteration, ObjectRef) of the running training epoch

    # -- archive reads

    async def context(self, iteration: int) -> ArchiveContext:
        skills = [ArchiveSkill.from_public(p) async for p in self.archive.iter_skills(limit=500)]
        failed = []
        for status in FAILED:
            page = await self.archive.list_proposals(status=status.value, limit=100)
            failed += [FailedProposal(p.name, p.category, p.description, p.payload.get("success_condition", ""),
                                      p.reason or p.error or status.value) for p in page.items]
        return ArchiveContext(skills=tuple(sorted(skills, key=lambda k: k.index)), failed=tuple(failed),
                              iteration=iteration)

    async def certified_archive(self):
        from codesharp_learner.skills import CertifiedSkill

        skills = sorted([CertifiedSkill.from_public(p) async for p in self.archive.iter_skills(limit=500)],
                        key=lambda k: k.index)
        return tuple(skills), await self.goals([k.name for k in skills])

    async def goals(self, names: list[str]) -> np.ndarray:
        from codesharp_learner.embed import MODEL_NAME

        stored = {e.skill: e.vector for e in await self.archive.list_embeddings() if e.model == MODEL_NAME}
        missing = [n for n in names if n not in stored]
        if missing:
            for name, vector in zip(missing, self.embedder.embed(missing), strict=True):
                await self.archive.put_embedding(name, s.EmbeddingIn(model=MODEL_NAME, vector=vector.tolist()))
                stored[name] = vector.tolist()
        return np.asarray([stored[n] for n in names], np.float32)

    # -- bootstrap

    async def seed_archive(self) -> int:
        """The three seed skills of paper §3 (checked and certified by the sandbox)."""
        from codesharp.sharp.library import SEEDS, library_sources
        from codesharp_learner.embed import MODEL_NAME

        added = 0
        for index, spec, code in library_sources(SEEDS):
            if await self.archive.find_skill(spec.name) is not None:
                continue
            check = await self.actors.sandbox.check(code, {})
            if not check["ok"]:
                raise RuntimeError(f"seed skill {spec.name} failed the sandbox: {check['error']}")
            vector = self.embedder.embed([spec.name])[0]
            await self.archive.create_skill(s.SkillCreate(
                name=spec.name, category=spec.category, description=spec.description, iteration=0, index=index,
                version=s.VersionCreate(code=check["source"], certificate=check["certificate"],
                                        success_condition=spec.success_condition, origin=s.SkillOrigin.seed),
                embedding=s.EmbeddingIn(model=MODEL_NAME, vector=vector.tolist())))
            added += 1
        return added

    # -- the loop

    async def run(self, first: int, last: int) -> None:
        """Iterations ``first`` .. ``last`` (inclusive); waits for the final training epoch.
        The learner first trains on the archive as it is (the seeds, or after a restart its
        restored checkpoint hot-swapped onto what the archive holds now)."""
        await self.actors.learner.set_archive.remote(*await self.certified_archive())
        for t in range(first, last + 1):
            await self.iteration(t)
        await self.finish_training()

    async def finish_training(self) -> dict[str, Any] | None:
        """Wait for the running training epoch; its iteration is complete only then."""
        if self.training is None:
            return None
        (t, ref), self.training = self.training, None
        summary = await ref
        await self._phase(t, s.IterationPhase.done, s.IterationStatus.completed)
        self.report({"event": "trained", "iteration": t, **{k: v for k, v in summary.items() if k != "rho"}})
        return summary

    async def iteration(self, t: int) -> None:
        await self._phase(t, s.IterationPhase.discovery)
        context = await self.context(t)
        candidates = await self.discover(t, context)
        await self.finish_training()  # the agent after epoch t-1 evaluates this iteration's candidates
        agent = self.actors.learner.snapshot.remote()  # a reference: each evaluator fetches it once
        accepted = await self.evaluate_candidates(t, candidates, agent)
        if t >= self.config.loop.mutation_start and self.config.loop.mutations:
            await self._phase(t, s.IterationPhase.refinement)
            await self.refine(t, context, agent)  # the skills the agent has trained on
        await self._phase(t, s.IterationPhase.training)
        skills, goals = await self.certified_archive()
        await self.actors.learner.set_archive.remote(skills, goals)
        self.training = (t, self.actors.learner.train_epoch.remote(self.config.loop.training_episodes, t))
        self.report({"event": "iteration", "iteration": t, "accepted": accepted, "archive": len(skills)})

    async def _phase(self, t: int, phase, status=s.IterationStatus.running) -> None:
        await self.archive.upsert_iteration(s.IterationUpsert(number=t, phase=phase, status=status))
        self.report({"event": "phase", "iteration": t, "phase": phase.value})

    # -- discovery

    async def _proposal(self, t: int, slot: str, **fields) -> Any:
        return await self.archive.create_proposal(s.ProposalCreate(client_key=f"it{t}/{slot}", iteration=t, **fields))

    async def _update(self, record, **fields) -> None:
        await self.archive.update_proposal(record.id, s.ProposalUpdate(**fields))

    async def discover(self, t: int, context: ArchiveContext) -> list[tuple[Any, Any, Any]]:
        """Proposals -> implementations -> judge -> sandbox with repairs. Returns the
        (record, proposal, implementation) of every candidate that passed the sandbox."""
        from codesharp.fm.roles import sample_categories

        loop, rng = self.config.loop, random.Random(f"{self.seed}:categories:{t}")
        outcomes = await self.actors.proposer.propose.remote(context, sample_categories(loop.proposals, rng), t)
        parsed, seen = [], set(context.names)
        for k, outcome in enumerate(outcomes):
            proposal = outcome.proposal
            if proposal is None:
                await self._proposal(t, f"p{k}", name=f"(unusable proposal {k})", category=outcome.category,
                                     status=s.ProposalStatus.implement_failed, error=outcome.error[:4000],
                                     payload={"answer": outcome.answer[:20000]})
                continue
            record = await self._proposal(t, f"p{k}", name=proposal.name, category=proposal.category,
                                          description=proposal.description, payload=proposal.model_dump())
            if record.status in DECIDED:  # decided before an interruption: keep that outcome
                seen.add(proposal.name)
                continue
            if proposal.name in seen:
                await self._update(record, status=s.ProposalStatus.judged_out, reason="duplicate of a skill or proposal")
                continue
            seen.add(proposal.name)
            parsed.append((record, proposal))
        base = context.next_index()
        implementations = await asyncio.gather(*(
            self.actors.implementor.implement.remote(p, base + k, context, t, f"it{t}/impl{k}")
            for k, (_, p) in enumerate(parsed)))
        implemented = []
        for (record, proposal), impl in zip(parsed, implementations, strict=True):
            if impl.code is None:
                await self._update(record, status=s.ProposalStatus.implement_failed, error=(impl.error or "")[:4000])
            else:
                await self._update(record, status=s.ProposalStatus.implemented, code=impl.code)
                implemented.append((record, proposal, impl))
        verdict = await self.actors.judge.judge.remote([(p, i) for _, p, i in implemented], context, t)
        chosen = set(verdict.selected)
        for k, (record, _, _) in enumerate(implemented):
            if k not in chosen:
                await self._update(record, status=s.ProposalStatus.judged_out,
                                   reason=(verdict.error or "not selected by the judge")[:4000])
        repaired = await asyncio.gather(*(self.actors.implementor.repair.remote(implemented[k][2], context)
                                          for k in sorted(chosen)))
        passed = []
        for k, impl in zip(sorted(chosen), repaired, strict=True):
            record, proposal, _ = implemented[k]
            if impl.accepted:
                await self._update(record, code=impl.check["source"], reason=verdict.reasons.get(k))
                passed.append((record, proposal, impl))
            else:
                error = (impl.check or {}).get("error") or impl.error or "rejected by the sandbox"
                await self._update(record, status=s.ProposalStatus.compile_failed, error=error[:4000], code=impl.code)
        return passed

    def _next_evaluator(self):
        evaluator = self.actors.evaluators[self._evaluator % len(self.actors.evaluators)]
        self._evaluator += 1
        return evaluator

    async def evaluate_candidates(self, t: int, candidates, agent) -> int:
        """Learnability of the sandboxed candidates (one copy of the agent trained on all of
        them); accepted ones join the archive."""
        from codesharp_learner.embed import MODEL_NAME
        from codesharp_learner.skills import CertifiedSkill

        certified = [CertifiedSkill(impl.index, proposal.name, impl.check["source"], impl.check["certificate"])
                     for _, proposal, impl in candidates]
        if not certified:
            return 0
        goals = self.embedder.embed([c.name for c in certified])
        results = await self._next_evaluator().learnability.remote(agent, certified, goals, self.seed * 1000 + t)
        accepted = 0
        for (record, proposal, impl), skill, goal, result in zip(candidates, certified, goals, results, strict=True):
            rate = min(1.0, result["rate"])
            if not result["accepted"]:
                await self._update(record, status=s.ProposalStatus.learnability_failed, learnability_rate=rate,
                                   reason=f"learnability {rate:.3f} <= tau_learn {self.config.learner.tau_learn}")
                continue
            await self.archive.create_skill(s.SkillCreate(
                name=proposal.name, category=proposal.category, description=proposal.description, iteration=t,
                index=skill.index, version=s.VersionCreate(
                    code=skill.code, certificate=skill.certificate, success_condition=proposal.success_condition,
                    assigned_reward=float(proposal.reward),
                    conditions=[s.ConditionCreate(condition=c.condition, prerequisite=c.prerequisite)
                                for c in proposal.conditions],
                    proposal_id=record.id),
                embedding=s.EmbeddingIn(model=MODEL_NAME, vector=np.asarray(goal).tolist())))
            await self._update(record, status=s.ProposalStatus.accepted, learnability_rate=rate, skill=proposal.name)
            accepted += 1
        return accepted

    # -- refinement

    async def refine(self, t: int, context: ArchiveContext, agent) -> bool:
        """One skill drawn ∝ 1 - ρ, its mutations, and the zero-shot comparison."""
        from codesharp.fm.roles import sample_heuristics
        from codesharp_learner.skills import CertifiedSkill

        rng = random.Random(f"{self.seed}:mutation:{t}")
        skills = list(context.skills)
        weights = [max(1e-6, 1.0 - (k.success_rate if k.success_rate is not None else 0.0)) for k in skills]
        parent = rng.choices(skills, weights)[0]
        public = await self.archive.get_skill(parent.name)
        history = await self.archive.list_mutations(skill=parent.name)
        failed = [f"{m.heuristic}: {m.error or 'not better'} ({m.payload.get('description', '')})"
                  for m in history.items if m.accepted is False]
        outcomes = await self.actors.mutator.mutate.remote(parent, sample_heuristics(self.config.loop.mutations, rng),
                                                           context, failed, t)
        records = []
        for k, outcome in enumerate(outcomes):
            record = await self.archive.create_mutation(s.MutationCreate(
                client_key=f"it{t}/{parent.name}/v{public.version}/m{k}", iteration=t, skill=parent.name,
                parent_version=public.version, heuristic=outcome.heuristic,
                payload=outcome.mutation.model_dump() if outcome.mutation else {}))
            if record.accepted is not None:  # decided before an interruption
                continue
            if outcome.mutation is None:
                await self.archive.update_mutation(record.id, s.MutationUpdate(accepted=False, error=outcome.error[:4000]))
                continue
            records.append((record, outcome.mutation))
        impls = await asyncio.gather(*(self.actors.implementor.implement_mutation.remote(m, parent, context, t, f"it{t}/mimpl{k}")
                                       for k, (_, m) in enumerate(records)))
        elite = CertifiedSkill.from_public(public)
        seed = self.seed * 1000 + t
        variants = [CertifiedSkill(parent.index, parent.name, i.check["source"], i.check["certificate"])
                    if i.accepted else None for i in impls]
        rates = await asyncio.gather(*(self._next_evaluator().zero_shot.remote(agent, v, seed)
                                       for v in [elite] + [v for v in variants if v is not None]))
        before, after = rates[0]["rate"], iter(rates[1:])
        best = None
        for (record, mutation), impl, variant in zip(records, impls, variants, strict=True):
            if variant is None:
                error = (impl.check or {}).get("error") or impl.error or "rejected by the sandbox"
                await self.archive.update_mutation(record.id, s.MutationUpdate(rate_before=before, accepted=False,
                                                                               error=error[:4000]))
                continue
            rate = next(after)["rate"]
            await self.archive.update_mutation(record.id, s.MutationUpdate(rate_before=before, rate_after=rate))
            if rate > before and (best is None or rate > best[0]):
                best = (rate, record, mutation, variant)
        for record, _ in records:
            if best is None or record.id != best[1].id:
                await self.archive.update_mutation(record.id, s.MutationUpdate(accepted=False))
        if best is None:
            return False
        rate, record, mutation, variant = best
        version = await self.archive.add_version(parent.name, s.VersionCreate(
            code=variant.code, certificate=variant.certificate, success_condition=parent.success_condition,
            conditions=[s.ConditionCreate(condition=c.condition, prerequisite=c.prerequisite) for c in mutation.conditions],
            origin=s.SkillOrigin.mutation, parent_version=public.version,
            mutation_heuristic=s.MutationHeuristic(record.heuristic), mutation_id=record.id, make_elite=True))
        await self.archive.update_mutation(record.id, s.MutationUpdate(version=version.number, accepted=True))
        await self.archive.record_success_rates([s.SuccessRateIn(skill=parent.name, version=version.number, value=rate)])
        self.report({"event": "mutation", "iteration": t, "skill": parent.name, "before": before, "after": rate})
        return True
