"""The FM roles of CODE-SHARP (paper §2.3, §2.4, §3.2) over any backend.

- proposer: one call per proposal, each conditioned on its own category;
- implementor: a proposal -> a skill class, with a repair loop that feeds the sandbox's
  error back (at most ``repairs`` retries, the paper's three by default);
- judge: keeps at most two implemented candidates, or none;
- mutator: one call per mutation, each with its heuristic; the mutation implementor must
  keep the parent's success condition (checked mechanically on the proposal and the code);
- planner: a ``BenchmarkSolver`` policy-in-code over the archive for one benchmark.

Every role builds chat messages from the prompt templates (for real models) and a
structured payload of the same information (for the offline backend). A bad answer
becomes a failure with its reason; only :class:`~codesharp.fm.client.BudgetExhausted`
propagates, so a run can stop cleanly.
"""

import asyncio
import json
import random
import string
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import cache
from importlib import resources
from typing import Any, Protocol

from codesharp.fm import parsers
from codesharp.fm.client import BudgetExhausted, ChatClient, Completion, FMError
from codesharp.fm.context import ArchiveContext, ArchiveSkill
from codesharp.fm.parsers import ParseError
from codesharp.schemas.fm import CATEGORIES, HEURISTICS, ImplementationParsed, MutationParsed, ProposalParsed
from codesharp.sharp.check_result import CheckResult

Check = Callable[[str], Awaitable[CheckResult]]
SYSTEM = "You are an expert on the game Craftax and on JAX, helping an agent learn skills."


@cache
def template(name: str) -> string.Template:
    """The prompt template ``name`` of the package's prompts folder (read once)."""
    return string.Template(resources.files("codesharp.fm").joinpath("prompts", name).read_text(encoding="utf-8"))


@cache
def heuristics() -> dict[str, str]:
    """The mutation heuristics' texts by name (prompts/heuristics.json)."""
    return json.loads(
        resources.files("codesharp.fm").joinpath("prompts", "heuristics.json").read_text(encoding="utf-8")
    )


def render(prompt: str, **values: Any) -> str:
    """Prompt ``prompt`` filled with ``values`` and the shared SHARP and code-rule texts."""
    shared = {
        "sharp": template("sharp.txt").template.strip(),
        "code_rules": template("code_rules.txt").template.strip(),
    }
    return template(prompt).substitute({**shared, **values})


def sample_categories(n: int, rng: random.Random) -> list[str]:
    """``n`` categories drawn uniformly with replacement (paper §2.3)."""
    return [rng.choice(CATEGORIES) for _ in range(n)]


def sample_heuristics(m: int, rng: random.Random) -> list[str]:
    """``m`` mutation heuristics drawn with replacement from :data:`HEURISTICS` (Algorithm
    1's sampling)."""
    return [rng.choice(HEURISTICS) for _ in range(m)]


@dataclass(frozen=True)
class RoleRequest:
    """One request of an FM role: its chat messages, the structured payload the offline
    backend reads instead, and the slot that names where in the run it is asked (the
    cache and record key)."""

    role: str
    messages: list[dict[str, str]]
    payload: dict[str, Any]
    slot: str
    iteration: int | None = None


class Backend(Protocol):
    """What answers a role's request: a server (:class:`OpenAIBackend`) or the offline FM."""

    async def answer(self, request: RoleRequest) -> Completion: ...


class OpenAIBackend:
    """Any OpenAI-compatible server, through :class:`~codesharp.fm.client.ChatClient`."""

    def __init__(self, client: ChatClient):
        self.client = client

    async def answer(self, request: RoleRequest) -> Completion:
        return await self.client.complete(
            request.role, request.messages, slot=request.slot, iteration=request.iteration
        )


@dataclass
class ProposalOutcome:
    """The proposer's answer for one category: the parsed proposal, or None with the
    reason it was unusable, and the raw answer."""

    category: str
    proposal: ProposalParsed | None
    error: str | None = None
    answer: str = ""


@dataclass
class Implementation:
    """An implemented proposal or mutation; ``check`` is the last sandbox result."""

    name: str
    index: int
    code: str | None = None
    check: CheckResult | None = None
    error: str | None = None
    attempts: int = 0
    parsed: ImplementationParsed | None = None
    request: RoleRequest | None = field(default=None, repr=False)
    transcript: list[dict[str, str]] = field(default_factory=list, repr=False)

    @property
    def accepted(self) -> bool:
        """Whether the sandbox's last check accepted the code."""
        return self.check is not None and self.check.ok


@dataclass
class JudgeOutcome:
    """The judge's pick: the indices of the candidates kept with the judge's reasons, the
    reasons it gave for those it rejected, or an error (nothing kept)."""

    selected: list[int]
    reasons: dict[int, str]
    error: str | None = None
    rejected: dict[int, str] = field(default_factory=dict)  # the judge's reason, where it gave one


@dataclass
class MutationOutcome:
    """The mutator's answer for one heuristic: the parsed mutation, or None with the reason
    it was unusable."""

    heuristic: str
    mutation_index: int
    mutation: MutationParsed | None
    error: str | None = None


def _messages(prompt: str) -> list[dict[str, str]]:
    return [{"role": "system", "content": SYSTEM}, {"role": "user", "content": prompt}]


def _proposal_text(proposal: ProposalParsed) -> str:
    return json.dumps(proposal.model_dump(), indent=2)


def _candidate_text(i: int, impl: Implementation, proposal: ProposalParsed) -> str:
    return (
        f"Candidate {i}: {impl.name} ({proposal.category})\n{proposal.description}\n"
        f"Success condition: {proposal.success_condition}\n"
        f"Conditions: {json.dumps([c.model_dump() for c in proposal.conditions])}\n"
        f"Sandbox: {_sandbox_report(impl.check)}\nCode:\n{impl.code}"
    )


def _feedback(check: CheckResult) -> dict[str, str]:
    """What a repair request tells the implementor of a rejected check."""
    return {"stage": check.stage, "error": check.error, "traceback": check.traceback}


def _sandbox_report(check: CheckResult | None) -> str:
    """What the sandbox found of a candidate's code, in one line for the judge."""
    if check is None:
        return "not checked yet"
    if not check.ok:
        return f"rejected at {check.stage} (it will be repaired if kept): {check.first_error_line()}"
    at_reset = check.success_at_reset
    return "passed" + (
        "" if at_reset is None else f"; its success condition holds in {at_reset:.0%} of sampled reset states"
    )


class Roles:
    """The roles of one run over ``backend``; ``environment`` is the description text."""

    def __init__(self, backend: Backend, environment: str, *, repairs: int = 3, judge_keep: int = 2):
        self.backend = backend
        self.environment = environment
        self.repairs = repairs
        self.judge_keep = judge_keep

    async def _ask(self, request: RoleRequest) -> Completion:
        return await self.backend.answer(request)

    # -- proposals -----------------------------------------------------------------------
    async def propose(
        self, context: ArchiveContext, categories: Sequence[str], iteration: int
    ) -> list[ProposalOutcome]:
        """One proposal per category, all asked concurrently."""
        return list(
            await asyncio.gather(
                *(
                    self._propose_one(context, category, iteration, f"it{iteration}/proposal{i}")
                    for i, category in enumerate(categories)
                )
            )
        )

    async def _propose_one(self, context: ArchiveContext, category: str, iteration: int, slot: str) -> ProposalOutcome:
        prompt = render(
            "proposer.txt",
            environment=self.environment,
            category=category,
            repertoire=context.repertoire(),
            success_rates=context.success_rates(),
            failed=context.failed_text(),
            unimplementable=context.unimplementable_text(),
        )
        retries = context.retries()
        payload = {
            "category": category,
            "archive": context.summary(),
            "blocked": sorted(key for key, v in retries.items() if not v.allowed),
            "retries": {key: v.reason for key, v in retries.items() if v.allowed},
        }
        try:
            completion = await self._ask(RoleRequest("proposer", _messages(prompt), payload, slot, iteration))
        except BudgetExhausted:
            raise
        except FMError as error:
            return ProposalOutcome(category, None, f"FM call failed: {error}")
        try:
            proposal = parsers.parse_proposals(completion.content, context.names).proposals[-1]
        except ParseError as error:
            return ProposalOutcome(category, None, f"unusable proposal: {error}", completion.content)
        if proposal.name in context.names:
            return ProposalOutcome(category, None, f"{proposal.name} is already in the archive", completion.content)
        return ProposalOutcome(category, proposal, None, completion.content)

    # -- implementation with repair ------------------------------------------------------
    async def implement(
        self,
        proposal: ProposalParsed,
        index: int,
        context: ArchiveContext,
        iteration: int,
        slot: str,
        check: Check | None = None,
    ) -> Implementation:
        """Implement ``proposal`` as skill ``index``; with ``check``, repair until accepted."""
        prompt = render(
            "implementor.txt",
            environment=self.environment,
            template=render("skill_template.txt", index=index),
            repertoire=context.repertoire(),
            proposal=_proposal_text(proposal),
            index=index,
            name=proposal.name,
        )
        payload = {"proposal": proposal.model_dump(), "index": index, "archive_indices": context.indices()}
        request = RoleRequest("implementor", _messages(prompt), payload, slot, iteration)
        impl = Implementation(name=proposal.name, index=index, request=request, transcript=list(request.messages))
        return await self._attempts(impl, check, lambda parsed: None, 1 + (self.repairs if check else 0))

    async def precheck(self, impl: Implementation, check: Check) -> Implementation:
        """The sandbox's verdict on an implementation as written (no repair), for the judge."""
        if impl.code is not None:
            impl.check = await self._check(impl, check, impl.code)
        return impl

    async def repair(self, impl: Implementation, check: Check) -> Implementation:
        """Check an implementation (unless :meth:`precheck` did) and repair it (at most
        ``repairs`` more answers)."""
        if impl.code is None:
            return impl
        if impl.check is None:
            impl.check = await self._check(impl, check, impl.code)
        if impl.accepted:
            impl.code = impl.check.source or impl.code
            return impl
        impl.error = f"rejected at {impl.check.stage}: {impl.check.error}"
        return await self._attempts(impl, check, self._validator(impl), self.repairs, feedback=_feedback(impl.check))

    def _validator(self, impl: Implementation) -> Callable[[ImplementationParsed], None]:
        parent_success = impl.request.payload.get("parent_success") if impl.request else None
        if parent_success is None:
            return lambda parsed: None
        return lambda parsed: parsers.check_success_kept(parsed.code, parent_success)

    async def _attempts(
        self, impl: Implementation, check: Check | None, validate, budget: int, feedback: dict | None = None
    ) -> Implementation:
        for _ in range(budget):
            messages = list(impl.transcript)
            if feedback is not None:
                messages.append(
                    {
                        "role": "user",
                        "content": render(
                            "repair.txt",
                            stage=feedback["stage"],
                            error=feedback["error"],
                            traceback=feedback["traceback"],
                        ),
                    }
                )
            attempt = impl.attempts
            request = replace(
                impl.request,
                messages=messages,
                slot=f"{impl.request.slot}/try{attempt}",
                payload={**impl.request.payload, "attempt": attempt, "feedback": feedback},
            )
            impl.attempts += 1
            try:
                completion = await self._ask(request)
            except BudgetExhausted:
                raise
            except FMError as error:
                impl.error = f"FM call failed: {error}"
                return impl
            impl.transcript = messages + [{"role": "assistant", "content": completion.content}]
            try:
                parsed = parsers.parse_implementation(completion.content)
                validate(parsed)
            except ParseError as error:
                feedback = {"stage": "parse", "error": str(error), "traceback": ""}
                impl.error = f"unusable implementation: {error}"
                continue
            impl.parsed, impl.code, impl.error = parsed, parsed.code, None
            if check is None:
                return impl
            result = await self._check(impl, check, parsed.code)
            impl.check = result
            if result.ok:
                impl.code = result.source or parsed.code
                return impl
            feedback = _feedback(result)
            impl.error = f"rejected at {result.stage}: {result.error}"
        return impl

    async def _check(self, impl: Implementation, check: Check, code: str) -> CheckResult:
        result = await check(code)
        if result.ok and result.skill_index not in (None, impl.index):
            result = result.model_copy(
                update={
                    "ok": False,
                    "stage": "types",
                    "certificate": None,
                    "error": (f"parent_skill_index is {result.skill_index}; this skill must use index {impl.index}"),
                }
            )
        return result

    # -- judge ---------------------------------------------------------------------------
    async def judge(
        self, candidates: Sequence[tuple[ProposalParsed, Implementation]], context: ArchiveContext, iteration: int
    ) -> JudgeOutcome:
        """Indices of at most ``judge_keep`` candidates to keep (possibly none)."""
        if not candidates:
            return JudgeOutcome([], {})
        text = "\n\n".join(_candidate_text(i, impl, proposal) for i, (proposal, impl) in enumerate(candidates))
        prompt = render(
            "judge.txt",
            environment=self.environment,
            template=render("skill_template.txt", index="N"),
            repertoire=context.repertoire(),
            success_rates=context.success_rates(),
            failed=context.failed_text(),
            candidates=text,
        )
        payload = {
            "candidates": [
                {
                    **p.model_dump(),
                    "code": impl.code,
                    "success_at_reset": impl.check.success_at_reset if impl.check else None,
                }
                for p, impl in candidates
            ],
            "archive": context.summary(),
            "keep": self.judge_keep,
        }
        names = [impl.name for _, impl in candidates]
        try:
            completion = await self._ask(
                RoleRequest("judge", _messages(prompt), payload, f"it{iteration}/judge", iteration)
            )
            answer = parsers.parse_judge(completion.content, names)
        except BudgetExhausted:
            raise
        except (ParseError, FMError) as error:
            return JudgeOutcome([], {}, f"unusable judgement: {error}")
        selected: list[int] = []
        for pick in answer.selected:
            if pick.proposal_index not in selected and len(selected) < self.judge_keep:
                selected.append(pick.proposal_index)
        return JudgeOutcome(
            selected,
            {p.proposal_index: p.reason for p in answer.selected},
            rejected={k: v for k, v in answer.rejected.items() if k not in selected},
        )

    # -- mutations -----------------------------------------------------------------------
    async def mutate(
        self,
        parent: ArchiveSkill,
        chosen: Sequence[str],
        context: ArchiveContext,
        failed_mutations: Sequence[str],
        iteration: int,
    ) -> list[MutationOutcome]:
        """One mutation per heuristic in ``chosen``, asked concurrently."""
        return list(
            await asyncio.gather(
                *(
                    self._mutate_one(parent, heuristic, i, context, failed_mutations, iteration)
                    for i, heuristic in enumerate(chosen)
                )
            )
        )

    async def _mutate_one(
        self,
        parent: ArchiveSkill,
        heuristic: str,
        mutation_index: int,
        context: ArchiveContext,
        failed: Sequence[str],
        iteration: int,
    ) -> MutationOutcome:
        prompt = render(
            "mutator.txt",
            environment=self.environment,
            repertoire=context.repertoire(),
            parent=parent.pseudocode(),
            parent_code=parent.code,
            failed="\n".join(failed) or "(none yet)",
            heuristic_name=heuristic,
            heuristic=heuristics()[heuristic],
            mutation_index=mutation_index,
            parent_name=parent.name,
            parent_index=parent.index,
        )
        payload = {
            "parent": parent.summary(),
            "heuristic": heuristic,
            "mutation_index": mutation_index,
            "archive": context.summary(),
            "failed": list(failed),
        }
        slot = f"it{iteration}/mutate-{parent.name}/{mutation_index}"
        try:
            completion = await self._ask(RoleRequest("mutator", _messages(prompt), payload, slot, iteration))
            mutation = parsers.parse_mutation(completion.content, context.names, parent.success_condition)
        except BudgetExhausted:
            raise
        except (ParseError, FMError) as error:
            return MutationOutcome(heuristic, mutation_index, None, f"unusable mutation: {error}")
        return MutationOutcome(heuristic, mutation_index, mutation)

    async def implement_mutation(
        self,
        mutation: MutationParsed,
        parent: ArchiveSkill,
        context: ArchiveContext,
        iteration: int,
        slot: str,
        check: Check | None = None,
    ) -> Implementation:
        """The code of ``mutation`` of ``parent`` (the parent's index and success condition
        kept); with ``check``, repaired until the sandbox accepts it. ``slot``: where the
        FM call is recorded (the iteration's slot of this mutation)."""
        prompt = render(
            "mutation_implementor.txt",
            environment=self.environment,
            template=render("skill_template.txt", index=parent.index),
            repertoire=context.repertoire(),
            parent_code=parent.code,
            proposal=json.dumps(mutation.model_dump(), indent=2),
            index=parent.index,
            name=parent.name,
            parent_success=parent.success_condition,
        )
        payload = {
            "mutation": mutation.model_dump(),
            "index": parent.index,
            "archive_indices": context.indices(),
            "parent_success": parent.success_condition,
        }
        request = RoleRequest("mutation_implementor", _messages(prompt), payload, slot, iteration)
        impl = Implementation(name=parent.name, index=parent.index, request=request, transcript=list(request.messages))
        return await self._attempts(impl, check, self._validator(impl), 1 + (self.repairs if check else 0))

    # -- planner -------------------------------------------------------------------------
    async def plan(
        self,
        benchmark,
        context: ArchiveContext,
        index: int,
        slot: str,
        check: Check | None = None,
        iteration: int | None = None,
    ) -> Implementation:
        """A ``BenchmarkSolver`` policy-in-code for ``benchmark`` (a
        :class:`~codesharp.evaluation.benchmarks.Benchmark`: description and ordered
        milestones) over the archive, at ``index`` (reserved outside the archive's range);
        with ``check``, repaired until the sandbox accepts it, like any implementation."""
        prompt = render(
            "planner.txt",
            environment=self.environment,
            template=render("skill_template.txt", index=index),
            benchmark=benchmark.planner_text(),
            index=index,
            repertoire=context.repertoire(),
            success_rates=context.success_rates(),
        )
        milestones = [{"name": m.name, "predicate": m.predicate, "state": m.state} for m in benchmark.milestones]
        payload = {
            "benchmark": benchmark.name,
            "milestones": milestones,
            "archive": context.summary(),
            "index": index,
            "archive_indices": context.indices(),
        }
        request = RoleRequest("planner", _messages(prompt), payload, slot, iteration)
        impl = Implementation(name="BenchmarkSolver", index=index, request=request, transcript=list(request.messages))
        return await self._attempts(impl, check, lambda parsed: None, 1 + (self.repairs if check else 0))
