"""Acceptance certificates: programs run only the artifacts the sandbox checked.

When a sandbox check accepts code, the sandbox worker (never the checked process, which
holds no key) signs the content hash of the normalised source together with the hash of
the skill's exported artifact (:mod:`codesharp.sharp.artifact`) and the isolation the check
ran under, with HMAC-SHA256, under a key shared by the run's sandbox workers and learner.
:func:`load_accepted_skill` is the only way from an archive row to something a program
calls: it verifies the certificate and deserializes the artifact; it never executes the
skill's Python. Code or artifact edited after the check, rows written straight into the archive, or rows certified under
another key fail with :class:`NotAccepted`.
"""

import hashlib
import hmac
import os
import secrets

from codesharp.sharp.artifact import ArtifactError, SkillArtifact, artifact_hash, load_artifact
from codesharp.sharp.static_check import normalise_source, source_hash

KEY_ENV = "CODESHARP_SANDBOX_KEY"
_PURPOSE = b"codesharp accepted skill v3:"


class NotAccepted(PermissionError):
    """Skill code without a valid acceptance certificate."""


def new_key() -> str:
    """A fresh random key (hex), for a run that has none configured."""
    return secrets.token_hex(32)


def key_from_env() -> str:
    key = os.environ.get(KEY_ENV, "")
    if len(key) < 16:
        raise NotAccepted(f"set {KEY_ENV} to a secret of at least 16 characters shared by the sandbox and learner")
    return key


def key_id(key: str) -> str:
    """A public name of ``key`` (16 hex digits of a hash): certificates start with it, so
    an archive can refuse versions not certified under its run's key without holding it."""
    return hashlib.sha256(b"codesharp key id:" + key.encode()).hexdigest()[:16]


ISOLATION_LEVELS = ("strict", "weak")


def certify(content_hash: str, artifact_sha256: str, key: str, isolation: str = "strict") -> str:
    """The certificate (``KEYID:ISOLATION:HMAC``) for source hashing to ``content_hash``
    exported as the artifact hashing to ``artifact_sha256``, checked under ``isolation``
    (``strict``, or ``weak`` where the sandbox was allowed to run less isolated)."""
    if isolation not in ISOLATION_LEVELS:
        raise ValueError(f"isolation must be one of {ISOLATION_LEVELS}, got {isolation!r}")
    message = _PURPOSE + isolation.encode() + b":" + content_hash.encode() + b":" + artifact_sha256.encode()
    return f"{key_id(key)}:{isolation}:{hmac.new(key.encode(), message, hashlib.sha256).hexdigest()}"


def certificate_isolation(certificate: str) -> str | None:
    """The isolation level a certificate claims (verified only by :func:`is_certified`)."""
    parts = certificate.split(":") if isinstance(certificate, str) else []
    return parts[1] if len(parts) == 3 and parts[1] in ISOLATION_LEVELS else None


def is_certified(code: str, artifact: str, certificate: str, key: str) -> bool:
    if not all(isinstance(value, str) for value in (code, artifact, certificate)):
        return False
    isolation = certificate_isolation(certificate)
    if isolation is None:
        return False
    expected = certify(source_hash(normalise_source(code)), artifact_hash(artifact), key, isolation)
    return hmac.compare_digest(expected, certificate)


def load_accepted_skill(code: str, artifact: str, certificate: str, key: str, template) -> SkillArtifact:
    """The artifact of skill ``code``, only if ``certificate`` proves the sandbox checked
    exactly this code and artifact; ``template`` is a state template the artifact must fit."""
    if not is_certified(code, artifact, certificate, key):
        raise NotAccepted("this skill version has no valid acceptance certificate; run it through the sandbox first")
    try:
        return load_artifact(artifact, template)
    except ArtifactError as error:
        raise NotAccepted(f"the certified artifact does not load: {error}") from None
