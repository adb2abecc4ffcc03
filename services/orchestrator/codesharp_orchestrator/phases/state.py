"""What the phases of the loop share: the run's actors and clients, and what one phase
leaves for the next (the agent snapshot, the iteration's program layout, the rates
measured for new versions, the compile totals)."""

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from codesharp.clients.archive import ArchiveError, ArchiveUnavailable
from codesharp.config import RunConfig
from codesharp.schemas import archive as s

if TYPE_CHECKING:  # types only: Ray, torch and JAX load where the loop runs
    from ray import ObjectRef
    from ray.actor import ActorHandle

    from codesharp.clients.archive import AsyncArchiveClient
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
    compiles: dict[int, dict[str, float]] = field(default_factory=dict)  # per iteration: seconds, archive programs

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
