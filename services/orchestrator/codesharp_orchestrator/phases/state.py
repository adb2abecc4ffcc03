"""What the phases of the loop share: the run's actors and clients, and what one phase
leaves for the next (the agent snapshot, the iteration's program layout, the rates
measured for new versions, the compile totals)."""

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from codesharp.clients.archive import ArchiveError, ArchiveUnavailable
from codesharp.config import RunConfig
from codesharp.schemas import archive as s


@dataclass
class Actors:
    proposer: Any
    implementor: Any
    judge: Any
    mutator: Any
    learner: Any
    evaluators: list
    sandbox: Any  # codesharp_sandbox.pool.SandboxPool


def ignore(*_args: Any) -> None:
    """A report or log that keeps nothing."""


@dataclass
class LoopState:
    """The run's parts (``archive``: an AsyncArchiveClient; ``key``: the sandbox key, to vet
    the archive's versions before any program uses them) and the loop's carried state."""

    config: RunConfig
    actors: Actors | None
    archive: Any
    embedder: Any  # codesharp_learner.embed.SkillEmbedder
    key: str
    seed: int = 0
    report: Callable[[dict[str, Any]], None] = ignore  # progress events
    log: Callable[[int, dict[str, float]], None] = ignore  # TensorBoard scalars at an env step
    run_id: int | None = None  # the archive's record of this run (for its evaluations)
    last_agent: Any = None  # the latest agent snapshot (an object reference)
    layout: Any = None  # the last iteration's layout (codesharp_learner.programs.Layout)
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
