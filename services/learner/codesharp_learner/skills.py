"""The archive as the learner sees it: certified skill artifacts, compiled into one program.

The learner never executes skill Python: every skill goes through
:func:`codesharp.sharp.acceptance.load_accepted_skill`, which verifies the certificate
stored with the skill's version in the archive and deserializes the artifact the sandbox
exported.
"""

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from codesharp.sharp.acceptance import certify, load_accepted_skill
from codesharp.sharp.artifact import artifact_hash, export_trusted, state_template
from codesharp.sharp.compiler import ArchiveProgram, LoadedSkill, compile_archive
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

    @classmethod
    def from_public(cls, skill) -> "CertifiedSkill":
        """From an archive ``SkillPublic`` (its elite version, read with its artifact)."""
        return cls(skill.index, skill.name, skill.code, skill.certificate, skill.artifact or "", skill.version)

    @classmethod
    def from_check(cls, index: int, name: str, check: dict, version: int = 1) -> "CertifiedSkill":
        """From an accepted sandbox check result."""
        return cls(index, name, check["source"], check["certificate"], check["artifact"], version)

    def as_dict(self) -> dict:
        return {"index": self.index, "name": self.name, "code": self.code, "certificate": self.certificate,
                "artifact": self.artifact, "version": self.version}


def certify_trusted(index: int, name: str, code: str, key: str) -> CertifiedSkill:
    """A skill the project itself wrote (benches, tests), exported and certified here.
    Never call this on FM-written code: that goes through the sandbox."""
    validated = validate_source(code)
    artifact = export_trusted(validated.source, state_template())
    return CertifiedSkill(index, name, validated.source, certify(validated.content_hash, artifact_hash(artifact), key),
                          artifact)


def certified_library(specs: Sequence, key: str) -> tuple[CertifiedSkill, ...]:
    """Library skill ``specs`` (:mod:`codesharp.sharp.library`) at their archive indices,
    exported and certified here."""
    from codesharp.sharp.library import library_sources

    return tuple(certify_trusted(index, spec.name, code, key) for index, spec, code in library_sources(specs))


def replace_version(skills: Iterable[CertifiedSkill], variant: CertifiedSkill) -> tuple[CertifiedSkill, ...]:
    """The archive with ``variant`` in place of the skill with the same index, or appended."""
    skills = tuple(skills)
    if any(s.index == variant.index for s in skills):
        return tuple(variant if s.index == variant.index else s for s in skills)
    return skills + (variant,)


def compile_certified(skills: Sequence[CertifiedSkill], key: str) -> ArchiveProgram:
    """Verify every certificate, load the artifacts and compile the archive."""
    template = state_template()
    loaded = [LoadedSkill(s.index, s.name, load_accepted_skill(s.code, s.artifact, s.certificate, key, template))
              for s in skills]
    return compile_archive(loaded)
