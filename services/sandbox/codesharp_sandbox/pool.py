"""A Ray actor pool of sandbox workers.

Each :class:`SandboxWorker` actor owns a :class:`~codesharp_sandbox.runner.SandboxRunner`
with one warm child. Checks are pure functions of (code, archive), so the actors restart
after a crash and Ray retries the interrupted check. Work is bounded: at most one check
in flight per worker.
"""

import asyncio
import os
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

import ray
from ray.util import ActorPool

from codesharp.sharp.check_result import CheckResult
from codesharp.sharp.cost import CostBudget
from codesharp_sandbox import budget, states
from codesharp_sandbox.runner import SandboxLimits, SandboxRunner


def _rss_mb(pid: int) -> float:
    import psutil

    try:
        return psutil.Process(pid).memory_info().rss / 2**20
    except psutil.Error:
        return 0.0


@ray.remote(num_cpus=1, max_restarts=-1, max_task_retries=2)
class SandboxWorker:
    """One sandbox runner in its own Ray worker process."""

    def __init__(
        self,
        limits: dict[str, Any],
        key: str | None,
        states_path: str | None,
        hidden: Sequence[str] = (),
        budget: dict | None = None,
    ):
        self.runner = SandboxRunner(
            SandboxLimits(**limits),
            states_path=states_path,
            key=key,
            hidden=hidden,
            budget=CostBudget.from_dict(budget) if budget else None,
        )

    def ready(self) -> bool:
        """Block until the warm child is ready to take code."""
        return self.runner.wait_standby()

    def check(self, code: str, archive: dict[int, list[int]] | None = None) -> CheckResult:
        """The sandbox's verdict on ``code`` (a CheckResult), its prerequisites checked
        against ``archive`` (skill index -> prerequisite indices)."""
        return self.runner.check(code, archive)

    def memory_mb(self) -> dict[str, float]:
        """Resident memory of this worker process and of its waiting child."""
        child = self.runner.standby_pid
        return {"worker": _rss_mb(os.getpid()), "child": _rss_mb(child) if child else 0.0}


class SandboxPool:
    """``size`` sandbox workers on the connected Ray cluster (``hidden``: directories their
    check processes must not see, e.g. the run directory)."""

    def __init__(
        self,
        size: int,
        limits: SandboxLimits | None = None,
        key: str | None = None,
        states_path: str | None = None,
        cpus_per_worker: float = 1.0,
        hidden: Sequence[str] = (),
    ):
        if size < 1:
            raise ValueError(f"a sandbox pool needs at least one worker, got {size}")

        limits = limits or SandboxLimits()
        path = states.ensure(states_path)  # once, here, not in every worker
        measured = budget.budget(limits.rows, limits.cost_factor).as_dict()  # likewise
        options = {"num_cpus": cpus_per_worker}
        self.workers = [
            SandboxWorker.options(**options).remote(asdict(limits), key, path, list(hidden), measured)
            for _ in range(size)
        ]
        self._idle: asyncio.Queue | None = None

    @classmethod
    def attach(cls, workers: Sequence[Any]) -> "SandboxPool":
        """A pool over sandbox worker actors that already exist (e.g. in another actor)."""
        pool = cls.__new__(cls)
        pool.workers, pool._idle = list(workers), None
        return pool

    def wait_ready(self, timeout_s: float = 300) -> None:
        ray.get([w.ready.remote() for w in self.workers], timeout=timeout_s)

    def check_many(self, requests: Sequence[tuple[str, dict[int, list[int]] | None]]) -> list[CheckResult]:
        """Results in the order of ``requests`` (code, archive); one check per worker at a time."""
        pool = ActorPool(self.workers)
        return list(pool.map(lambda worker, request: worker.check.remote(*request), list(requests)))

    async def check(self, code: str, archive: dict[int, list[int]] | None = None) -> CheckResult:
        """Check one skill from asyncio code, on the next idle worker."""
        if self._idle is None:
            self._idle = asyncio.Queue()
            for worker in self.workers:
                self._idle.put_nowait(worker)
        worker = await self._idle.get()
        try:
            return await worker.check.remote(code, archive)
        finally:
            self._idle.put_nowait(worker)

    def memory_mb(self) -> list[dict[str, float]]:
        return ray.get([w.memory_mb.remote() for w in self.workers], timeout=60)

    def shutdown(self) -> None:
        for worker in self.workers:
            ray.kill(worker, no_restart=True)
