"""The Ray actor pool of sandbox workers, on a real local Ray cluster."""

import asyncio

import pytest
from sandbox_cases import PAPER_SKILLS, skill

from codesharp_sandbox.pool import SandboxPool
from codesharp_sandbox.runner import SandboxLimits

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def pool(ray_cluster):
    pool = SandboxPool(2, SandboxLimits(timeout_s=12, cpu_s=8), key="pool-key-0123456789")
    pool.wait_ready()
    yield pool
    pool.shutdown()


def test_pool_checks_in_order(pool):
    requests = [
        (PAPER_SKILLS["MineWood"], None),
        ("import os\n" + skill(), None),
        (skill("cur.inventory.wood"), None),
        (PAPER_SKILLS["FindCow"], None),
    ]
    results = pool.check_many(requests)
    assert [r.stage for r in results] == ["accepted", "static", "types", "accepted"]
    assert results[0].certificate and results[1].certificate is None


def test_pool_serves_asyncio_callers(pool):
    async def many():
        return await asyncio.gather(*(pool.check(skill(success=f"cur.inventory.wood >= {i}")) for i in range(1, 4)))

    assert all(r.ok for r in asyncio.run(many()))


def test_a_killed_worker_restarts_and_the_pool_goes_on(pool, ray_cluster):
    ray_cluster.kill(pool.workers[0], no_restart=False)
    results = pool.check_many([(skill(), None), (PAPER_SKILLS["DrinkWater"], None)])
    assert all(r.ok for r in results)
    memory = pool.memory_mb()
    assert all(m["worker"] > 0 for m in memory)
