"""The archive's read cache and its revision probe, on both databases: a cached answer is
never older than the last write committed by any process, also when the probe's own
connection breaks; concurrent probes share queries without answering from before a call."""

import asyncio
import threading
import time

import orjson
from archive_data import skill

from codesharp_archive.crud import skills as skill_rows
from codesharp_archive.crud.skill_page import RenderedSkills, skill_page_json
from codesharp_archive.db import make_engine
from codesharp_archive.store import Store, _Batch


def _names(session) -> list[str]:
    return [item["name"] for item in orjson.loads(skill_page_json(session, RenderedSkills()))["items"]]


def _read(store: Store) -> tuple[int, list[str]]:
    revision, body = asyncio.run(store.read_cached("names", orjson.dumps, _names))
    return revision, orjson.loads(body)


def test_a_cached_read_sees_what_another_server_process_wrote(db_url):
    reader, writer = Store(make_engine(db_url)), Store(make_engine(db_url))  # two engines: two processes' pools
    try:
        writer.write(skill_rows.create_skill, skill("FindTree"))
        first = _read(reader)
        assert first[1] == ["FindTree"] and _read(reader) == first  # the second answer is the cached one
        writer.write(skill_rows.create_skill, skill("FindLake"))
        revision, names = _read(reader)
        assert names == ["FindTree", "FindLake"] and revision > first[0]
    finally:
        reader.close()
        writer.close()


def test_a_broken_probe_connection_reads_the_revision_another_way_and_reconnects(db_url):
    store = Store(make_engine(db_url))
    try:
        store.write(skill_rows.create_skill, skill("FindTree"))
        assert _read(store)[1] == ["FindTree"]
        store.revisions._connection.driver_connection.close()  # as a database restart would leave it
        store.write(skill_rows.create_skill, skill("FindLake"))
        assert _read(store)[1] == ["FindTree", "FindLake"]
        assert store.revisions._connection is None  # dropped; the next probe opens a new one
        store.write(skill_rows.create_skill, skill("FindCow"))
        assert _read(store)[1] == ["FindTree", "FindLake", "FindCow"]
        assert store.revisions._connection is not None
    finally:
        store.close()


def test_reads_while_a_write_request_is_in_flight_are_answered_fresh(db_url):
    store = Store(make_engine(db_url))
    try:
        store.write(skill_rows.create_skill, skill("FindTree"))
        with store.writing():
            assert _read(store)[1] == ["FindTree"]
            store.write(skill_rows.create_skill, skill("FindLake"))
            assert _read(store)[1] == ["FindTree", "FindLake"]
        assert _read(store)[1] == ["FindTree", "FindLake"]
    finally:
        store.close()


def test_concurrent_probes_share_queries_and_none_answers_from_before_its_call():
    started: list[float] = []
    lock = threading.Lock()

    def query() -> int:
        with lock:
            started.append(time.monotonic())
            number = len(started) - 1
        time.sleep(0.02)
        return number

    async def callers() -> list[tuple[float, int]]:
        batch = _Batch(query)

        async def call(delay: float) -> tuple[float, int]:
            await asyncio.sleep(delay)
            return time.monotonic(), await batch.join()

        return await asyncio.gather(*(call(0.003 * i) for i in range(40)))

    answers = asyncio.run(callers())
    assert len(started) < 20  # 40 calls over ~120 ms, one query per 20 ms
    for called_at, number in answers:
        assert started[number] >= called_at
