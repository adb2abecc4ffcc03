"""Acceptance certificates: the learner runs only skill code the sandbox accepted.

When a sandbox check accepts code, the sandbox worker (never the checked process, which
holds no key) signs the content hash of its normalised source with HMAC-SHA256 under a
key shared by the run's sandbox workers and learner. :func:`load_accepted_skill` is the
learner's only way to turn code into a program: it normalises the code, recomputes the
hash, verifies the certificate, re-runs the static checks and only then executes it. Code
edited after the check, code written straight into the archive, or code checked under
another key fails with :class:`NotAccepted` and never runs.
"""

import hashlib
import hmac
import os
import secrets

from codesharp.sharp.skill import SkillProgram, load_trusted_skill
from codesharp.sharp.static_check import StaticRejection, normalise_source, source_hash, validate_source

KEY_ENV = "CODESHARP_SANDBOX_KEY"
_PURPOSE = b"codesharp accepted skill v1:"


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


def certify(content_hash: str, key: str) -> str:
    """The certificate for source whose normalised text hashes to ``content_hash``."""
    return hmac.new(key.encode(), _PURPOSE + content_hash.encode(), hashlib.sha256).hexdigest()


def is_certified(code: str, certificate: str, key: str) -> bool:
    expected = certify(source_hash(normalise_source(code)), key)
    return isinstance(certificate, str) and hmac.compare_digest(expected, certificate)


def load_accepted_skill(code: str, certificate: str, key: str) -> SkillProgram:
    """Load skill ``code`` only if ``certificate`` proves the sandbox accepted exactly it."""
    if not is_certified(code, certificate, key):
        raise NotAccepted("this skill code has no valid acceptance certificate; run it through the sandbox first")
    try:
        validated = validate_source(code)
    except StaticRejection as error:
        raise NotAccepted(f"certified code fails today's static checks: {error}") from None
    return load_trusted_skill(validated.source)
