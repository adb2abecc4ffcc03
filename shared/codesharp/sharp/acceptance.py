"""Acceptance certificates: programs run only the artifacts the sandbox checked.

When a sandbox check accepts code, the sandbox worker (never the checked process, which
holds no key) signs the content hash of the normalised source together with the hash of
the skill's exported artifact (:mod:`codesharp.sharp.artifact`), the isolation the check
ran under and the batch (rows of transitions) at which it bounded the artifact's cost
(:mod:`codesharp.sharp.cost`), with HMAC-SHA256, under a key shared by the run's sandbox
workers and learner. :func:`load_accepted_skill` is the only way from an archive row to
something a program calls: it verifies the certificate and deserializes the artifact; it
never executes the skill's Python. Code or artifact edited after the check, rows written
straight into the archive, rows certified under another key, and programs evaluating
skills on more rows than the check bounded fail with :class:`NotAccepted`.
"""

import hashlib
import hmac
import os
import secrets

from codesharp.sharp.artifact import ArtifactError, SkillArtifact, artifact_hash, load_artifact
from codesharp.sharp.static_check import normalise_source, source_hash

KEY_ENV = "CODESHARP_SANDBOX_KEY"
_PURPOSE = b"codesharp accepted skill v4:"
#: The batch a skill the project itself wrote is certified for: any (it is the yardstick
#: the sandbox's cost budget is measured against, :mod:`codesharp.sharp.cost`).
ANY_ROWS = 2**31 - 1


class NotAccepted(PermissionError):
    """Skill code without a valid acceptance certificate."""


def new_key() -> str:
    """A fresh random key (hex), for a run that has none configured."""
    return secrets.token_hex(32)


def key_from_env() -> str:
    """The acceptance key shared by the sandbox and the learner, from the environment;
    NotAccepted when it is unset or shorter than 16 characters."""
    key = os.environ.get(KEY_ENV, "")
    if len(key) < 16:
        raise NotAccepted(f"set {KEY_ENV} to a secret of at least 16 characters shared by the sandbox and learner")
    return key


def key_id(key: str) -> str:
    """A public name of ``key`` (16 hex digits of a hash): certificates start with it, so
    an archive can refuse versions not certified under its run's key without holding it."""
    return hashlib.sha256(b"codesharp key id:" + key.encode()).hexdigest()[:16]


ISOLATION_LEVELS = ("strict", "weak")


def certify(content_hash: str, artifact_sha256: str, key: str, isolation: str = "strict", rows: int = ANY_ROWS) -> str:
    """The certificate (``KEYID:ISOLATION:ROWS:HMAC``) for source hashing to ``content_hash``
    exported as the artifact hashing to ``artifact_sha256``, checked under ``isolation``
    (``strict``, or ``weak`` where the sandbox was allowed to run less isolated) and within
    the cost budget at a batch of ``rows`` transitions."""
    if isolation not in ISOLATION_LEVELS:
        raise ValueError(f"isolation must be one of {ISOLATION_LEVELS}, got {isolation!r}")
    if not 1 <= rows <= ANY_ROWS:
        raise ValueError(f"rows must be in [1, {ANY_ROWS}], got {rows}")
    message = b":".join(
        [_PURPOSE + isolation.encode(), str(rows).encode(), content_hash.encode(), artifact_sha256.encode()]
    )
    return f"{key_id(key)}:{isolation}:{rows}:{hmac.new(key.encode(), message, hashlib.sha256).hexdigest()}"


def _claims(certificate: str) -> tuple[str, int] | None:
    """(isolation, rows) a certificate claims (verified only by :func:`is_certified`)."""
    parts = certificate.split(":") if isinstance(certificate, str) else []
    if len(parts) != 4 or parts[1] not in ISOLATION_LEVELS or not parts[2].isdigit() or len(parts[2]) > 10:
        return None
    return parts[1], int(parts[2])


def certificate_isolation(certificate: str) -> str | None:
    """The isolation level a certificate claims (verified only by :func:`is_certified`)."""
    claims = _claims(certificate)
    return claims[0] if claims else None


def certificate_rows(certificate: str) -> int | None:
    """The batch (rows of transitions) a certificate claims its skill's cost was bounded at."""
    claims = _claims(certificate)
    return claims[1] if claims else None


def is_certified(code: str, artifact: str, certificate: str, key: str) -> bool:
    """Whether ``certificate`` is this ``key``'s signature over exactly this code and
    artifact (for the row counts it claims); never raises, whatever the inputs.
    """
    if not all(isinstance(value, str) for value in (code, artifact, certificate)):
        return False
    claims = _claims(certificate)
    if claims is None or not 1 <= claims[1] <= ANY_ROWS:
        return False
    expected = certify(source_hash(normalise_source(code)), artifact_hash(artifact), key, *claims)
    return hmac.compare_digest(expected, certificate)


def load_accepted_skill(code: str, artifact: str, certificate: str, key: str, template, rows: int) -> SkillArtifact:
    """The artifact of skill ``code``, only if ``certificate`` proves the sandbox checked
    exactly this code and artifact, for batches of at least ``rows`` transitions (the rows
    the calling program evaluates skills on at once); ``template`` is a state template the
    artifact must fit."""
    if not is_certified(code, artifact, certificate, key):
        raise NotAccepted("this skill version has no valid acceptance certificate; run it through the sandbox first")
    certified_rows = certificate_rows(certificate)
    if certified_rows < rows:
        raise NotAccepted(
            f"this skill version's cost was checked for batches of {certified_rows:,} transitions, and "
            f"this program evaluates skills on {rows:,} at once; check it again with the sandbox at "
            f"that batch (codesharp sandbox check --rows {rows})"
        )
    try:
        return load_artifact(artifact, template)
    except ArtifactError as error:
        raise NotAccepted(f"the certified artifact does not load: {error}") from None
