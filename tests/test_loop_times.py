"""Where a run's time goes: an iteration's parts add up per part, in a fixed order, and an
archive client counts its reads and writes apart (over real HTTP)."""

import asyncio
import time

import pytest
from archive_data import skill
from conftest import TOKEN

from codesharp.clients.archive import ArchiveClient, AsyncArchiveClient, CallTimes
from codesharp_orchestrator.phases.state import PARTS, PartTimes


def test_an_iterations_parts_add_up_per_part_in_a_fixed_order():
    times = PartTimes()
    times.add(2, "training", 3.25)
    times.add(1, "learnability", 1.5)
    times.add(1, "training", 2.0)
    times.add(1, "training", 0.5)
    with times.timed(1, "fm_and_sandbox"):
        time.sleep(0.01)
    assert list(times.of(1)) == ["fm_and_sandbox", "learnability", "training"]  # PARTS order
    assert times.of(1)["training"] == 2.5 and times.of(1)["fm_and_sandbox"] >= 0.01
    assert times.totals()["training"] == 5.8 and "zero_shot" not in times.totals()
    assert times.of(3) == {}
    with pytest.raises(KeyError, match="unknown part 'trainnig'"):
        times.add(1, "trainnig", 1.0)
    assert all(description for description in PARTS.values())


def test_a_timed_block_that_fails_is_counted():
    times = PartTimes()
    with pytest.raises(RuntimeError), times.timed(4, "zero_shot"):
        raise RuntimeError("the learner died")
    assert "zero_shot" in times.of(4)


def test_archive_clients_count_reads_and_writes_apart(archive):
    with ArchiveClient(archive.url, TOKEN, attempts=2) as client:
        client.create_skill(skill("FindTree"))
        client.get_skill("FindTree")
        client.get_skill("FindTree")
        taken = client.times.drain()
        assert (taken.reads, taken.writes) == (2, 1) and taken.read_s > 0 and taken.write_s > 0
        assert client.times.drain() == CallTimes()  # drained

    async def both():
        async with AsyncArchiveClient(archive.url, TOKEN, attempts=2) as client:
            await asyncio.gather(client.get_skill("FindTree"), client.create_skill(skill("FindLake")))
            return client.times.drain()

    taken = asyncio.run(both())
    assert (taken.reads, taken.writes) == (1, 1)
