"""Certified skills: the contract between the sandbox, the orchestrator and the learner.

A :class:`CertifiedSkill` is one skill version with the artifact the sandbox exported and
its certificate over code and artifact. No program ever executes skill Python: every skill
goes through :func:`codesharp.sharp.acceptance.load_accepted_skill`, which verifies the
certificate and deserializes the artifact, before it is compiled into one program.
"""

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass

from codesharp.lru import LRUCache
from codesharp.sharp.acceptance import NotAccepted, certify, load_accepted_skill
from codesharp.sharp.artifact import artifact_hash, export_trusted, state_template
from codesharp.sharp.check_result import CheckResult
from codesharp.sharp.compiler import ArchiveProgram, LoadedSkill, compile_archive
from codesharp.sharp.library import library_sources
from codesharp.sharp.static_check import validate_source


@dataclass(frozen=True)
class CertifiedSkill:
    """One skill version: stable index, name, code, its exported artifact and the
    sandbox's certificate over both."""

    index: int
    name: str
    code: str
    certificate: str
    artifact: str
    version: int = 1
    quarantine_reason: str | None = None  # set in the archive: kept out of training

    @classmethod
    def from_public(cls, skill) -> "CertifiedSkill":
        """From an archive ``SkillPublic`` (its elite version, read with its artifact)."""
        return cls(
            skill.index,
            skill.name,
            skill.code,
            skill.certificate,
            skill.artifact or "",
            skill.version,
            skill.quarantine_reason,
        )

    @classmethod
    def from_check(cls, index: int, name: str, check: CheckResult, version: int = 1) -> "CertifiedSkill":
        """From an accepted and certified sandbox check."""
        if not (check.ok and check.certificate and check.artifact):
            raise ValueError(f"{name}: only an accepted, certified check makes a certified skill (stage {check.stage})")
        return cls(index, name, check.source, check.certificate, check.artifact, version)

    def as_dict(self) -> dict:
        return {
            "index": self.index,
            "name": self.name,
            "code": self.code,
            "certificate": self.certificate,
            "artifact": self.artifact,
            "version": self.version,
            "quarantine_reason": self.quarantine_reason,
        }


def certify_trusted(index: int, name: str, code: str, key: str) -> CertifiedSkill:
    """A skill the project itself wrote (benches, tests), exported and certified here.
    Never call this on FM-written code: that goes through the sandbox."""
    validated = validate_source(code)
    artifact = export_trusted(validated.source, state_template())
    return CertifiedSkill(
        index, name, validated.source, certify(validated.content_hash, artifact_hash(artifact), key), artifact
    )


def certified_library(specs: Sequence, key: str) -> tuple[CertifiedSkill, ...]:
    """Library skill ``specs`` (:mod:`codesharp.sharp.library`) at their archive indices,
    exported and certified here."""
    return tuple(certify_trusted(index, spec.name, code, key) for index, spec, code in library_sources(specs))


@dataclass(frozen=True)
class Quarantined:
    """A skill version kept out of the programs, and why."""

    skill: CertifiedSkill
    reason: str


VERDICTS_KEPT = 4096  # skill versions whose verdict a process remembers (a few dozen bytes each)
_VERDICTS = LRUCache(VERDICTS_KEPT)  # by a digest of the version: its artifact is not kept


def _verdict(skill: CertifiedSkill, key: str, rows: int) -> tuple[int, tuple[int, ...]] | str:
    """(the artifact's skill index, its prerequisites), or why the version does not load.

    Remembered per process by a digest of everything the verdict depends on, so that vetting
    the archive again (every iteration, in every process) loads only the versions it has
    not seen; the certificate is still verified whenever the version is new to the process."""
    digest = hashlib.sha256(
        "\0".join((skill.code, skill.artifact, skill.certificate, key, str(rows))).encode()
    ).digest()
    if (known := _VERDICTS.get(digest)) is not None:
        return known
    try:
        artifact = load_accepted_skill(skill.code, skill.artifact, skill.certificate, key, state_template(), rows)
        verdict: tuple[int, tuple[int, ...]] | str = (artifact.skill_index, tuple(artifact.prerequisites))
    except NotAccepted as error:
        verdict = str(error)
    _VERDICTS.put(digest, verdict)
    return verdict


def vet_archive(
    skills: Sequence[CertifiedSkill], key: str, rows: int
) -> tuple[tuple[CertifiedSkill, ...], list[Quarantined]]:
    """(the skills a program evaluating them on ``rows`` transitions at once can be
    compiled from, the ones that must be left out).

    Left out: versions already quarantined in the archive, versions whose certificate or
    artifact does not check out or whose cost was checked for fewer rows, and then, until
    none is left, every skill naming a prerequisite that is not kept. Only the newly found
    ones are returned as quarantined."""
    kept: dict[int, tuple[CertifiedSkill, tuple[int, ...]]] = {}
    found: list[Quarantined] = []
    for skill in skills:
        if skill.quarantine_reason:
            continue
        verdict = _verdict(skill, key, rows)
        if isinstance(verdict, str):
            found.append(Quarantined(skill, verdict))
            continue
        index, prerequisites = verdict
        if index != skill.index:
            found.append(Quarantined(skill, f"its artifact was exported for index {index}, not {skill.index}"))
            continue
        kept[skill.index] = (skill, prerequisites)
    changed = True
    while changed:
        changed = False
        for index, (skill, prerequisites) in list(kept.items()):
            missing = [p for p in prerequisites if p not in kept]
            if missing:
                del kept[index]
                found.append(Quarantined(skill, f"its prerequisite index {missing[0]} is not in the usable archive"))
                changed = True
    return tuple(skill for skill in skills if skill.index in kept), found


_STAND_IN = '''class Skill:
    """Stands in for a skill of a checkpoint that no longer loads: never succeeds."""

    def __init__(self):
        self.parent_skill_index = {index}
        self.assigned_reward = 1.0
        self.cond_fns = ()
        self.prereq_fns = ()

    def _finalize(self, prev, cur):
        success = cur.inventory.wood < 0
        reward = jnp.where(success, self.assigned_reward, 0.0)
        return self.parent_skill_index, reward, success
'''


def with_stand_ins(
    skills: Sequence[CertifiedSkill], key: str, rows: int
) -> tuple[tuple[CertifiedSkill, ...], list[Quarantined]]:
    """``skills`` (a checkpoint's archive) with each one that :func:`vet_archive` leaves out
    replaced by an inert project-written skill of the same index and name, so the
    checkpoint's shapes still fit; and the ones replaced. The next hot swap installs the
    archive's own versions."""
    kept, left_out = vet_archive(skills, key, rows)
    usable = {s.index for s in kept}
    left_out += [Quarantined(s, s.quarantine_reason) for s in skills if s.quarantine_reason]
    replaced = tuple(
        s if s.index in usable else certify_trusted(s.index, s.name, _STAND_IN.format(index=s.index), key)
        for s in skills
    )
    return replaced, left_out


def compile_certified(
    skills: Sequence[CertifiedSkill], key: str, rows: int, capacity: int | None = None
) -> ArchiveProgram:
    """Verify every certificate (for programs evaluating skills on ``rows`` transitions at
    once), load the artifacts and compile the archive (one slot per entry, ``capacity``
    slots wide)."""
    template = state_template()
    loaded = [
        LoadedSkill(s.index, s.name, load_accepted_skill(s.code, s.artifact, s.certificate, key, template, rows))
        for s in skills
    ]
    return compile_archive(loaded, capacity)
