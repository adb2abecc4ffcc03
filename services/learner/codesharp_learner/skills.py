"""The archive as the learner sees it: certified skill code, compiled into one program.

The learner never executes code the sandbox did not accept: every skill goes through
:func:`codesharp.sharp.acceptance.load_accepted_skill`, which verifies the certificate
stored with the skill's version in the archive.
"""

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from codesharp.sharp.acceptance import load_accepted_skill
from codesharp.sharp.compiler import ArchiveProgram, compile_archive
from codesharp.sharp.skill import LoadedSkill
from codesharp.sharp.wrapper import sample_state


@dataclass(frozen=True)
class CertifiedSkill:
    """One skill version: stable index, name, code and the sandbox's certificate."""

    index: int
    name: str
    code: str
    certificate: str
    version: int = 1

    @classmethod
    def from_public(cls, skill) -> "CertifiedSkill":
        """From an archive ``SkillPublic`` (its elite version)."""
        return cls(skill.index, skill.name, skill.code, skill.certificate, skill.version)

    def as_dict(self) -> dict:
        return {"index": self.index, "name": self.name, "code": self.code, "certificate": self.certificate,
                "version": self.version}


def replace_version(skills: Iterable[CertifiedSkill], variant: CertifiedSkill) -> tuple[CertifiedSkill, ...]:
    """The archive with ``variant`` in place of the skill with the same index, or appended."""
    skills = tuple(skills)
    if any(s.index == variant.index for s in skills):
        return tuple(variant if s.index == variant.index else s for s in skills)
    return skills + (variant,)


def compile_certified(skills: Sequence[CertifiedSkill], key: str) -> ArchiveProgram:
    """Verify every certificate, load the programs and compile the archive."""
    loaded = [LoadedSkill(s.index, s.name, load_accepted_skill(s.code, s.certificate, key)) for s in skills]
    return compile_archive(loaded, sample_state())
