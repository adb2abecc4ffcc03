"""What the phases of the loop share: the run's actors and clients, and what one phase
leaves for the next (the agent snapshot, the iteration's program layout, the rates
measured for new versions, the compile totals)."""

import contextlib
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from codesharp.clients.archive import ArchiveError, ArchiveUnavailable
from codesharp.config import RunConfig
from codesharp.schemas import archive as s

if TYPE_CHECKING:  # types only: Ray, torch and JAX load where the loop runs
    from ray import ObjectRef
    from ray.actor import ActorHandle

    from codesharp.clients.archive import AsyncArchiveClient
    from codesharp.jax_cache import Compilation
    from codesharp_learner.embed import SkillEmbedder
    from codesharp_learner.programs import Layout
    from codesharp_sandbox.pool import SandboxPool


@dataclass
class Actors:
    """The run's Ray actors (:mod:`codesharp_orchestrator.actors`) and its sandbox pool."""

    proposer: "ActorHandle"  # FMActor
    implementor: "ActorHandle"  # FMActor, holding the sandbox pool for its repair loop
    judge: "ActorHandle"  # FMActor
    mutator: "ActorHandle"  # FMActor
    learner: "ActorHandle"  # LearnerActor
    evaluators: "list[ActorHandle]"  # EvaluatorActor
    sandbox: "SandboxPool"


# The one program a new archive layout compiles (the learner's ``SharpEnv.evaluate_step``);
# the rest of a rollout is compiled once per run (codesharp_learner.programs).
ARCHIVE_PROGRAM = "jit(evaluate_step)"


@dataclass
class CompileTotals:
    """One iteration's compilations over the run's JAX processes: their seconds, and how
    many times the archive's program was compiled rather than loaded."""

    seconds: float = 0.0
    archive_programs: int = 0

    def add(self, compilation: "Compilation") -> None:
        self.seconds = round(self.seconds + compilation.seconds, 3)
        self.archive_programs += compilation.program == ARCHIVE_PROGRAM and not compilation.cache_hit

    def event(self) -> dict[str, float]:
        return {"seconds": self.seconds, "archive_programs": self.archive_programs}


PARTS = {
    "fm_and_sandbox": "proposals and mutations: FM calls, sandbox checks and repairs (beside the previous epoch)",
    "sandbox_checks": "the sandbox checks inside fm_and_sandbox, summed over concurrent checks",
    "waiting_for_epoch": "the loop waiting for the previous training epoch to end",
    "compile_wait": "the loop waiting for the evaluators to compile the iteration's program",
    "learnability": "the candidates' learnability tests on the evaluators",
    "zero_shot": "the zero-shot comparison of the elite and its mutations on the learner",
    "archive_calls": "the loop's archive calls, summed over concurrent calls",
    "compiles": "XLA compilations in the learner and evaluator processes",
    "training": "the training epoch on the learner",
    "learner_idle": "the learner not training, from the previous epoch's end to this one's start (zero-shot aside)",
    "evaluation": "the in-run benchmark evaluations (beside the loop)",
}
"""Where an iteration's wall time goes (:class:`PartTimes`); parts overlap, as the loop's
docstring says, so they do not add up to the run's wall time."""


@dataclass
class PartTimes:
    """Wall seconds of each iteration's :data:`PARTS`, as the loop measured them."""

    by_iteration: dict[int, dict[str, float]] = field(default_factory=dict)

    def add(self, t: int, part: str, seconds: float) -> None:
        """Count ``seconds`` more of ``part`` in iteration ``t``."""
        if part not in PARTS:
            raise KeyError(f"unknown part {part!r}: one of {', '.join(PARTS)}")
        parts = self.by_iteration.setdefault(t, {})
        parts[part] = round(parts.get(part, 0.0) + seconds, 3)

    @contextlib.contextmanager
    def timed(self, t: int, part: str) -> Iterator[None]:
        """Count the wall time of the ``with`` block as ``part`` of iteration ``t``."""
        started = time.monotonic()
        try:
            yield
        finally:
            self.add(t, part, time.monotonic() - started)

    def of(self, t: int) -> Mapping[str, float]:
        """Iteration ``t``'s parts so far, in :data:`PARTS` order."""
        parts = self.by_iteration.get(t, {})
        return {part: parts[part] for part in PARTS if part in parts}

    def totals(self) -> dict[str, float]:
        """Each part over every iteration, in :data:`PARTS` order."""
        sums = {part: sum(p.get(part, 0.0) for p in self.by_iteration.values()) for part in PARTS}
        return {
            part: round(total, 1) for part, total in sums.items() if any(part in p for p in self.by_iteration.values())
        }


def ignore(*_args: Any) -> None:
    """A report or log that keeps nothing."""


@dataclass
class LoopState:
    """The run's parts (``key``: the sandbox key, to vet the archive's versions before any
    program uses them) and the loop's carried state."""

    config: RunConfig
    actors: Actors | None
    archive: "AsyncArchiveClient"
    embedder: "SkillEmbedder | None"
    key: str
    seed: int = 0
    report: Callable[[dict[str, Any]], None] = ignore  # progress events
    log: Callable[[int, dict[str, float]], None] = ignore  # TensorBoard scalars at an env step
    run_id: int | None = None  # the archive's record of this run (for its evaluations)
    last_agent: "ObjectRef | None" = None  # the latest agent snapshot (an AgentSnapshot in Ray's store)
    layout: "Layout | None" = None  # the last iteration's layout
    measured: dict[tuple[int, str], tuple[int, int]] = field(default_factory=dict)  # new versions: (successes, trials)
    compiles: dict[int, CompileTotals] = field(default_factory=dict)  # per iteration
    times: PartTimes = field(default_factory=PartTimes)  # where each iteration's wall time goes

    async def mark_phase(self, t: int, phase: s.IterationPhase, status=s.IterationStatus.running) -> None:
        """Iteration ``t``'s phase, written to the archive and reported."""
        await self.archive.upsert_iteration(s.IterationUpsert(number=t, phase=phase, status=status))
        self.report({"event": "phase", "iteration": t, "phase": phase.value})


def refusal(error: Exception) -> str | None:
    """The archive's reason when ``error`` is its refusal of a write (a 4xx: too large,
    invalid, a conflict), which fails that one proposal or mutation; None for anything else
    (an unavailable archive, a bug), which stops the run as before."""

    if isinstance(error, ArchiveError) and not isinstance(error, ArchiveUnavailable) and 400 <= error.status_code < 500:
        return f"the archive refused the write ({error.status_code}): {error.detail}"[:4000]
    return None


async def written_or_refused(write) -> tuple[Any, str | None]:
    """(what awaiting the archive ``write`` returns, None), or (None, the archive's reason)
    when it refuses the write (:func:`refusal`); anything else propagates."""
    try:
        return await write, None
    except Exception as error:
        if (reason := refusal(error)) is None:
            raise
        return None, reason


def dealt(items: list, hands: int) -> list[list]:
    """``items`` dealt round-robin into ``hands`` lists (item k to hand k % hands)."""
    return [list(items[k::hands]) for k in range(hands)]


def gathered(hands: list[list]) -> list:
    """The items of :func:`dealt`'s ``hands`` (or of answers to them, one per item) in
    their original order."""
    count = len(hands)
    return [hands[k % count][k // count] for k in range(sum(map(len, hands)))]
