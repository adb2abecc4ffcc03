"""What the FM roles read about the archive: skills (as pseudo-code), success rates and
failed proposals, as plain data that both prompt rendering and the offline backend use."""

import json
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field

from codesharp.fm.retry import RetryVerdict, failure_key, verdict
from codesharp.pseudocode import render_pseudocode
from codesharp.schemas.fm import ConditionParsed
from codesharp.sharp.library import library_sources


@dataclass(frozen=True)
class ArchiveSkill:
    """An archive skill as the FM roles see it: its SHARP (success condition, conditions and
    prerequisites, reward), its code, its current success rate and the iteration it
    joined."""

    index: int
    name: str
    category: str
    description: str
    success_condition: str
    conditions: tuple[ConditionParsed, ...] = ()
    code: str = ""
    success_rate: float | None = None
    reward: float = 1.0
    iteration: int = 0

    @property
    def prerequisites(self) -> tuple[str, ...]:
        """The prerequisite skill names, in condition order."""
        return tuple(c.prerequisite for c in self.conditions)

    def pseudocode(self) -> str:
        """The SHARP as the prompts show it (paper Appendix E pseudo-code)."""
        return render_pseudocode(self.name, self.success_condition, self.conditions, self.reward)

    def summary(self) -> dict:
        """The JSON-ready form the offline backend and the prompts read."""
        data = asdict(self)
        data["conditions"] = [{"condition": c.condition, "prerequisite": c.prerequisite} for c in self.conditions]
        data.pop("code")
        return data

    @classmethod
    def from_public(cls, skill) -> "ArchiveSkill":
        """From an archive ``SkillPublic``."""
        return cls(
            index=skill.index,
            name=skill.name,
            category=skill.category,
            description=skill.description,
            success_condition=skill.success_condition,
            conditions=tuple(
                ConditionParsed(condition=c.condition, prerequisite=c.prerequisite) for c in skill.conditions
            ),
            code=skill.code,
            success_rate=skill.success_rate,
            iteration=skill.iteration,
        )

    @classmethod
    def from_spec(cls, index: int, spec, code: str = "", success_rate: float | None = None) -> "ArchiveSkill":
        """From a library ``SkillSpec``."""
        return cls(
            index=index,
            name=spec.name,
            category=spec.category,
            description=spec.description,
            success_condition=spec.success_condition,
            conditions=tuple(
                ConditionParsed(condition=c.condition, prerequisite=c.prerequisite) for c in spec.conditions
            ),
            code=code,
            success_rate=success_rate,
            reward=spec.assigned_reward,
        )


@dataclass(frozen=True)
class FailedProposal:
    """A proposal that did not join the archive: ``reason`` says why, ``rate`` is its
    learnability rate where the learnability test ran, ``prerequisite_rates`` the agent's
    success rates of its prerequisites when it was proposed (in ``iteration``)."""

    name: str
    category: str
    description: str
    success_condition: str
    reason: str
    rate: float | None = None
    iteration: int = 0
    prerequisite_rates: Mapping[str, float | None] = field(default_factory=dict)

    @property
    def key(self) -> str:
        return failure_key(self.name, self.success_condition)


@dataclass(frozen=True)
class ArchiveContext:
    """What the FM roles are told of the archive. ``failed`` are the proposals the agent
    could not learn (Algorithm 1's failed set), newest first; ``unimplementable`` are
    proposals whose code never passed the sandbox, newest first: those ideas did not fail
    as skills, and the proposer sees them apart from the failed set. ``failure_counts``
    counts every failure of the run by :func:`~codesharp.fm.retry.failure_key` (both kinds;
    the lists hold only the newest); without it the lists are counted."""

    skills: tuple[ArchiveSkill, ...]
    failed: tuple[FailedProposal, ...] = ()
    iteration: int = 0
    extra: dict = field(default_factory=dict)
    unimplementable: tuple[FailedProposal, ...] = ()
    failure_counts: Mapping[str, int] = field(default_factory=dict)

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.skills]

    def by_name(self) -> dict[str, ArchiveSkill]:
        return {s.name: s for s in self.skills}

    def indices(self) -> dict[str, int]:
        return {s.name: s.index for s in self.skills}

    def next_index(self) -> int:
        return max((s.index for s in self.skills), default=-1) + 1

    def repertoire(self, skills: Iterable[ArchiveSkill] | None = None) -> str:
        """Each skill as index, name, category, description and pseudo-code."""
        return "\n\n".join(
            f"[{s.index}] {s.name} ({s.category}): {s.description}\n{s.pseudocode()}" for s in (skills or self.skills)
        )

    def success_rates(self) -> str:
        return json.dumps({s.name: None if s.success_rate is None else round(s.success_rate, 3) for s in self.skills})

    def rates(self) -> dict[str, float | None]:
        return {s.name: s.success_rate for s in self.skills}

    def retries(self) -> dict[str, RetryVerdict]:
        """For each failed group of proposals (by :func:`~codesharp.fm.retry.failure_key`),
        whether it may be proposed again now (:mod:`codesharp.fm.retry`)."""
        newest: dict[str, FailedProposal] = {}
        counted: dict[str, int] = {}
        for f in self.failed + self.unimplementable:
            if f.key not in newest or f.iteration > newest[f.key].iteration:
                newest[f.key] = f
            counted[f.key] = counted.get(f.key, 0) + 1
        rates, counts = self.rates(), {key: max(self.failure_counts.get(key, 0), n) for key, n in counted.items()}
        return {
            key: verdict(counts[key], f.iteration, f.prerequisite_rates, rates, self.iteration)
            for key, f in newest.items()
        }

    def retry_note(self, name: str, success_condition: str) -> str | None:
        """Why a proposal that repeats a failure may be tried again (None: it repeats none)."""
        key = failure_key(name, success_condition)
        found = self.retries().get(key)
        if found is None:
            return None
        return f"{'retry' if found.allowed else 'repeat not yet allowed'} of a failed proposal: {found.reason}"

    def failed_text(self, limit: int = 30) -> str:
        """The newest ``limit`` learnability failures, with their rates and whether each may
        be proposed again."""
        retries = self.retries()
        return _proposal_lines(
            self.failed[:limit],
            lambda f: _with_retry(
                f"learnability rate {f.rate:.2f}: {f.reason}" if f.rate is not None else f.reason, retries[f.key]
            ),
        )

    def unimplementable_text(self, limit: int = 15) -> str:
        """The newest ``limit`` proposals whose code never passed the sandbox, with the first
        line of the error."""
        retries = self.retries()
        return _proposal_lines(
            self.unimplementable[:limit],
            lambda f: _with_retry(
                f.reason.strip().splitlines()[0][:300] if f.reason.strip() else "no code", retries[f.key]
            ),
        )

    def summary(self) -> list[dict]:
        return [s.summary() for s in self.skills]


def _with_retry(outcome: str, retry: RetryVerdict) -> str:
    return f"{outcome} | {'MAY BE PROPOSED AGAIN' if retry.allowed else 'do not repeat yet'}: {retry.reason}"


def _proposal_lines(proposals: Sequence[FailedProposal], outcome: Callable[[FailedProposal], str]) -> str:
    if not proposals:
        return "(none yet)"
    return "\n".join(
        f"- {f.name} ({f.category}): {f.description} | success: {f.success_condition} | {outcome(f)}" for f in proposals
    )


def context_from_specs(
    specs: Sequence, rates: dict[str, float] | None = None, failed: Sequence[FailedProposal] = ()
) -> ArchiveContext:
    """An archive context from library specs in archive order (indices 0..K-1)."""

    rates = rates or {}
    skills = tuple(
        ArchiveSkill.from_spec(i, spec, code, rates.get(spec.name)) for i, spec, code in library_sources(specs)
    )
    return ArchiveContext(skills=skills, failed=tuple(failed))
