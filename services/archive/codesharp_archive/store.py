"""The service's database handle: transactions for reads and writes, and the read cache.

Rendered read answers are cached per process, keyed by request and labelled with the
archive revision that every committed write advances. Before a cached answer is served,
:class:`RevisionProbe` asks the database for the current revision (so a write by any
server process is seen) on a connection of its own, without an ORM session or a
transaction: on SQLite ``PRAGMA data_version`` says whether anything was committed since
the last look, and only then is the revision read; on PostgreSQL one autocommit query
answers every request that arrived while the previous query ran.
"""

import asyncio
import threading
import weakref
from collections.abc import Callable, Hashable, Iterator
from contextlib import contextmanager
from typing import Any

import anyio
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from codesharp.lru import LRUCache
from codesharp_archive.crud import common
from codesharp_archive.db import WRITE_OPTION, make_sessionmaker
from codesharp_archive.security import PENDING_NONCE, NonceLedger

# How long the SQLite probe, which runs on the event loop, waits for a lock before the
# revision is read the slow way (in a worker thread, with the full busy timeout).
PROBE_BUSY_TIMEOUT_MS = 50
REVISION_QUERY = str(common.REVISION.compile(compile_kwargs={"literal_binds": True}))  # for a plain DBAPI cursor
CacheEntry = tuple[int, bytes]
CACHE_BYTES = 64 * 1024 * 1024
"""The most the cache of rendered reads holds, in bytes of answers (besides 512 entries)."""


class Store:
    """One transaction per read or write, and the revision-labelled cache of rendered reads."""

    def __init__(
        self,
        engine: Engine,
        cache_entries: int = 512,
        cache_bytes: int = CACHE_BYTES,
        nonces: NonceLedger | None = None,
    ):
        self.engine = engine
        self.nonces = nonces or NonceLedger()
        self.factory: sessionmaker[Session] = make_sessionmaker(engine)
        self.revisions = RevisionProbe(engine, lambda: self.read(common.revision))
        self._cache = LRUCache(cache_entries, cache_bytes, lambda entry: len(entry[1]))
        self._lock = threading.Lock()
        self._key_locks = [threading.Lock() for _ in range(64)]
        self._writes_in_flight = 0

    @property
    def cached(self) -> tuple[int, int]:
        """(entries, bytes) the cache of rendered reads holds now."""
        return len(self._cache), self._cache.bytes

    async def read_cached(
        self,
        key: Hashable,
        render: Callable[[Any], bytes],
        fn: Callable[..., Any],
        *args: Any,
        keep: bool = True,
        **kwargs: Any,
    ) -> CacheEntry:
        """(revision, rendered answer of ``fn``), from the cache while the revision holds
        (``keep=False``: rendered each time and never kept, for answers too large to keep).

        A miss renders in a worker thread; one thread per key renders a stale entry while
        the others wait for its result, so a write does not send every concurrent reader
        to the database at once. Where the probe runs on the event loop (SQLite), hits are
        served through a worker thread while a write request of this process is in flight:
        the loop then waits, and so lets the write's threads run, instead of holding the
        interpreter for reads until the write starves. (PostgreSQL's probe waits in a worker
        thread anyway.)
        """
        if not keep:
            return await anyio.to_thread.run_sync(self._render_once, render, fn, args, kwargs)
        if self._writes_in_flight and self.revisions.sqlite:  # SQLite's probe runs on the event loop
            return await anyio.to_thread.run_sync(self._read_cached_blocking, key, render, fn, args, kwargs)
        current = await self.revisions.current()
        if (hit := self._cached(key, current)) is not None:
            return hit
        return await anyio.to_thread.run_sync(self._render, key, current, render, fn, args, kwargs)

    def _read_cached_blocking(self, key: Hashable, render, fn, args, kwargs) -> CacheEntry:
        current = self.revisions.current_blocking()
        return self._cached(key, current) or self._render(key, current, render, fn, args, kwargs)

    def _render(self, key: Hashable, current: int, render, fn, args, kwargs) -> CacheEntry:
        with self._key_locks[hash(key) % len(self._key_locks)]:
            if (hit := self._cached(key, current)) is not None:
                return hit
            entry = self._render_once(render, fn, args, kwargs)
            self._cache.put(key, entry)
            return entry

    def _render_once(self, render, fn, args, kwargs) -> CacheEntry:
        with self.factory() as session:
            # The label is the revision of the snapshot the answer is read from, so two
            # processes never give different answers the same label (and ETag).
            session.connection(execution_options=_snapshot_option(self.engine))
            return common.revision(session), render(fn(session, *args, **kwargs))

    def _cached(self, key: Hashable, revision: int) -> CacheEntry | None:
        """The cached entry for ``key`` if it is at least as new as ``revision``."""
        hit = self._cache.get(key)
        return hit if hit is not None and hit[0] >= revision else None

    def read(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        with self.factory() as session:
            return fn(session, *args, **kwargs)

    def write(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """Run ``fn`` in one write transaction: committed whole or rolled back whole, with
        the nonce of the signed request it serves (:data:`PENDING_NONCE`, refused there
        as a replay when it is recorded already)."""
        pending = PENDING_NONCE.get()
        pending = pending if pending is not None and not pending.recorded else None
        with self.factory() as session:
            session.connection(execution_options={WRITE_OPTION: True})
            if pending is not None:
                self.nonces.record(session, pending)
            result = fn(session, *args, **kwargs)
            session.commit()
        if pending is not None:
            pending.recorded = True
        return result

    @contextmanager
    def writing(self) -> Iterator[None]:
        """Marks a write request in flight, from its arrival to its answer (see :meth:`read_cached`)."""
        with self._lock:
            self._writes_in_flight += 1
        try:
            yield
        finally:
            with self._lock:
                self._writes_in_flight -= 1

    def close(self) -> None:
        self.revisions.close()


def _snapshot_option(engine: Engine) -> dict[str, str]:
    """PostgreSQL reads committed data per statement; a rendered answer and its revision
    must come from one snapshot. (A SQLite read transaction is one snapshot already.)"""
    return {"isolation_level": "REPEATABLE READ"} if engine.dialect.name == "postgresql" else {}


class RevisionProbe:
    """The archive's current revision, as cheaply as the database allows.

    Each answer reflects every write committed before the request asked. A failure of the
    probe's own connection drops that connection and reads the revision through
    ``fallback`` (an ORM session in a worker thread), whose errors the app turns into 503.
    """

    def __init__(self, engine: Engine, fallback: Callable[[], int]):
        self.engine = engine
        self.fallback = fallback
        self.sqlite = engine.dialect.name == "sqlite"  # answered on the event loop, without a worker thread
        self._connection = None
        self._lock = threading.Lock()
        self._seen: tuple[Any, int] | None = None  # SQLite: (data_version, revision)
        self._batches: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, _Batch] = weakref.WeakKeyDictionary()

    async def current(self) -> int:
        if self.sqlite:
            try:
                return self._query()  # microseconds: no worker thread
            except Exception:  # noqa: BLE001 - a locked or broken probe: the slow way says why
                self._drop()
                return await anyio.to_thread.run_sync(self.fallback)
        loop = asyncio.get_running_loop()
        batch = self._batches.get(loop)
        if batch is None:
            batch = self._batches.setdefault(loop, _Batch(self.current_blocking))
        return await batch.join()

    def current_blocking(self) -> int:
        """:meth:`current`, for a worker thread."""
        try:
            return self._query()
        except Exception:  # noqa: BLE001 - as above
            self._drop()
            return self.fallback()

    def _query(self) -> int:
        with self._lock:
            if self._connection is None:
                self._connection = self._connect()
            cursor = self._connection.cursor()
            try:
                if self.sqlite:
                    version = cursor.execute("PRAGMA data_version").fetchone()[0]
                    if self._seen is not None and self._seen[0] == version:
                        return self._seen[1]
                    revision = _first(cursor.execute(REVISION_QUERY).fetchone())
                    self._seen = (version, revision)
                    return revision
                cursor.execute(REVISION_QUERY)
                return _first(cursor.fetchone())
            finally:
                cursor.close()

    def _connect(self):
        """A pooled connection held for the probe alone, in autocommit (never returned)."""
        connection = self.engine.raw_connection()
        if self.sqlite:
            connection.driver_connection.execute(f"PRAGMA busy_timeout={PROBE_BUSY_TIMEOUT_MS}")
        else:
            connection.driver_connection.autocommit = True
        return connection

    def _drop(self) -> None:
        with self._lock:
            connection, self._connection, self._seen = self._connection, None, None
        if connection is not None:
            connection.invalidate()

    def close(self) -> None:
        self._drop()


def _first(row) -> int:
    return int(row[0]) if row else 0


class _Batch:
    """Coalesces concurrent calls of a blocking ``query`` into one run in a worker thread.

    A caller joins the next run, which starts only after it joined, so its answer is never
    older than the call.
    """

    def __init__(self, query: Callable[[], int]):
        self.query = query
        self._next: asyncio.Future | None = None
        self._task: asyncio.Task | None = None

    async def join(self) -> int:
        loop = asyncio.get_running_loop()
        if self._next is None:
            self._next = loop.create_future()
            self._next.add_done_callback(_retrieved)
        waiting = self._next
        if self._task is None:
            self._task = loop.create_task(self._run())
        return await asyncio.shield(waiting)  # a cancelled caller leaves the run to the others

    async def _run(self) -> None:
        try:
            while self._next is not None:
                waiting, self._next = self._next, None
                try:
                    waiting.set_result(await anyio.to_thread.run_sync(self.query))
                except Exception as error:  # noqa: BLE001 - handed to every caller of this run
                    waiting.set_exception(error)
        finally:
            self._task = None


def _retrieved(future: asyncio.Future) -> None:
    """Marks a run's error as seen, also when every caller of that run was cancelled."""
    if not future.cancelled():
        future.exception()
