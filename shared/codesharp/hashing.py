"""Content hashes shared by the sandbox, the archive and the learner.

A skill's code is identified by the SHA-256 of its exact source text, so the hash the
sandbox accepted, the hash the archive stores and the hash the learner checks agree.
"""

import hashlib
import json
from typing import Any


def content_hash(code: str) -> str:
    """Hex SHA-256 of ``code`` as UTF-8 (no normalisation: normalise before hashing)."""
    return hashlib.sha256(code.encode("utf-8")).hexdigest()


def json_hash(value: Any) -> str:
    """Hex SHA-256 of a JSON value in canonical form (sorted keys, no whitespace)."""
    canonical = json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()
