"""The sandbox's verdict on one skill's code: what crosses from the sandbox to the FM roles,
the orchestrator and the learner (over Ray, and as ``codesharp sandbox check --json``)."""

from typing import Any

from pydantic import BaseModel, ConfigDict, Field


class CheckCost(BaseModel):
    """What evaluating the skill on a batch of ``rows`` transitions costs (:mod:`codesharp.sharp.cost`)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    rows: int
    flops: float
    bytes_accessed: float
    memory_bytes: float
    transcendentals: float = 0.0
    instructions: float = 0.0
    """HLO instructions of the optimised program."""
    seconds: float = 0.0
    """The fastest timed evaluation of the batch."""


class CheckResult(BaseModel):
    """One check of skill code: accepted (``ok``, with the exported artifact and, where the
    sandbox holds the key, its certificate) or rejected at ``stage`` with ``error``."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    ok: bool
    stage: str = Field(description="'accepted', or the stage that rejected the code")
    error: str = ""
    warnings: list[str] = []
    traceback: str = ""
    source: str = Field("", description="the code as checked (normalised)")
    content_hash: str = ""
    checker: str = ""
    class_name: str | None = None
    skill_index: int | None = None
    num_conditions: int | None = None
    prerequisites: list[int] = Field([], description="the skill indices its prerequisite functions return, in order")
    cost: CheckCost | None = None
    success_at_reset: float | None = Field(None, description="share of sampled worlds where success holds at reset")
    artifact: str | None = Field(None, description="the exported program (what the learner loads)")
    certificate: str | None = Field(None, description="the sandbox's signature over code and artifact")
    isolation: dict[str, Any] = {}
    timings: dict[str, float] = {}

    def first_error_line(self, limit: int = 300) -> str:
        """The error's first line, at most ``limit`` characters (for tables and one-line
        logs)."""
        return (self.error.splitlines() or [""])[0][:limit]
