"""Shared fixtures: real databases (SQLite files and the local PostgreSQL server) and live
archive servers over loopback HTTP.

PostgreSQL is never skipped: if the server at ``CODESHARP_TEST_PG`` cannot be reached the
PostgreSQL tests fail, so a CI run cannot pass without them.
"""

import contextlib
import itertools
import os
import shutil
import uuid
import warnings
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from crash_backtraces import pytest_handlecrashitem  # noqa: F401 - a hook: crashed workers' native backtraces

from codesharp.localserver import ThreadedServer, free_port  # noqa: F401 - tests import free_port from here

warnings.filterwarnings("ignore", category=DeprecationWarning)

PG_ADMIN_URL = os.environ.get("CODESHARP_TEST_PG", "postgresql://postgres@127.0.0.1:5432/test")
TOKEN = "test-token"
BACKENDS = ["sqlite", "postgresql"]


def _pg_admin():
    import psycopg

    try:
        return psycopg.connect(PG_ADMIN_URL, autocommit=True, connect_timeout=5)
    except psycopg.OperationalError as error:
        pytest.fail(
            f"PostgreSQL at {PG_ADMIN_URL} is unreachable ({error}); start it with "
            "pg_ctlcluster --skip-systemctl-redirect $(ls /etc/postgresql) main start",
            pytrace=False,
        )


def _pg_url(database: str) -> str:
    base = PG_ADMIN_URL.rsplit("/", 1)[0].replace("postgresql://", "postgresql+psycopg://", 1)
    return f"{base}/{database}"


@pytest.fixture(scope="session")
def sqlite_template(tmp_path_factory) -> Path:
    """A migrated SQLite file that each test copies (migrating once per session)."""
    from codesharp_archive.migrate import upgrade

    path = tmp_path_factory.mktemp("template") / "archive.db"
    upgrade(f"sqlite:///{path}")
    return path


@pytest.fixture(scope="session")
def pg_template() -> Iterator[str]:
    """A migrated PostgreSQL database that each test clones with CREATE DATABASE TEMPLATE."""
    from codesharp_archive.migrate import upgrade

    name = f"cs_tpl_{uuid.uuid4().hex[:10]}"
    with _pg_admin() as admin:
        admin.execute(f'CREATE DATABASE "{name}"')
    upgrade(_pg_url(name))
    yield name
    with _pg_admin() as admin:
        admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


_counter = itertools.count()


def new_database(backend: str, tmp_path: Path, request) -> Iterator[str]:
    if backend == "sqlite":
        target = tmp_path / f"archive{next(_counter)}.db"
        shutil.copy(request.getfixturevalue("sqlite_template"), target)
        yield f"sqlite:///{target}"
        return
    template = request.getfixturevalue("pg_template")
    name = f"cs_t_{uuid.uuid4().hex[:12]}"
    with _pg_admin() as admin:
        admin.execute(f'CREATE DATABASE "{name}" TEMPLATE "{template}"')
    try:
        yield _pg_url(name)
    finally:
        with _pg_admin() as admin:
            admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture(params=BACKENDS)
def db_url(request, tmp_path) -> Iterator[str]:
    """A fresh, migrated archive database on each backend."""
    yield from new_database(request.param, tmp_path, request)


@pytest.fixture
def other_db_url(request, tmp_path, db_url) -> Iterator[str]:
    """A second fresh database, on the other backend than ``db_url``."""
    backend = "postgresql" if db_url.startswith("sqlite") else "sqlite"
    yield from new_database(backend, tmp_path, request)


@contextlib.contextmanager
def live_archive(db: str, token: str | None = TOKEN, **settings) -> Iterator[ThreadedServer]:
    """A live archive; writes by hand with the bearer token are allowed (``bearer``) unless said otherwise."""
    from codesharp_archive.app import create_app
    from codesharp_archive.settings import ArchiveSettings

    app = create_app(ArchiveSettings(db=db, token=token, **{"bearer": True, **settings}))
    with ThreadedServer(app) as server:
        yield server


@pytest.fixture
def archive(db_url) -> Iterator[ThreadedServer]:
    """A live archive server (real HTTP) on a fresh database of each backend."""
    with live_archive(db_url) as server:
        yield server


@pytest.fixture
def client(archive):
    from codesharp.clients.archive import ArchiveClient

    with ArchiveClient(archive.url, TOKEN, attempts=2) as c:
        yield c


@pytest.fixture
def http(archive) -> Iterator[httpx.Client]:
    """Raw HTTP against the live archive, without the token."""
    with httpx.Client(base_url=archive.url, timeout=30) as c:
        yield c


AUTH = {"Authorization": f"Bearer {TOKEN}"}


def enable_jax_cache() -> None:
    """Persistent XLA compilation cache outside the clone, shared by test runs."""
    from codesharp.jax_cache import enable_persistent_cache

    enable_persistent_cache()


def pytest_configure(config):
    enable_jax_cache()  # every test process compiles through the persistent cache


# The files that take longest on a 2-core machine, longest first. `make test` runs the suite on
# pytest-xdist workers with `--dist loadfile --no-loadscope-reorder`, which hands whole files out in
# collection order: these start first and the many short files fill the gaps behind them.
LONGEST_FIRST = (
    "test_run_e2e.py",
    "test_evaluation_learns.py",
    "test_deploy_compose.py",
    "test_shared_programs.py",
    "test_learner_ppo.py",
    "test_sharp_bench.py",
    "test_learner_bench.py",
    "test_sandbox_cli.py",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: position for position, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the rest keep their order


@pytest.fixture(scope="session")
def sandbox():
    """One warm sandbox runner for the session, with tight limits."""
    from codesharp_sandbox.runner import SandboxLimits, SandboxRunner

    runner = SandboxRunner(SandboxLimits(timeout_s=12, cpu_s=8, memory_mb=2048), key=SANDBOX_KEY)
    yield runner
    runner.close()


SANDBOX_KEY = "test-sandbox-key-0123456789"


@pytest.fixture(scope="session")
def ray_cluster():
    """A real local Ray cluster for the session (two CPUs, no dashboard)."""
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture
def fake():
    """A fake OpenAI-compatible FM server over real HTTP; ``fake.url`` ends in /v1."""
    from codesharp.fm.fake_server import FakeFM

    fm = FakeFM()
    with ThreadedServer(fm.app()) as server:
        fm.url = server.url + "/v1"
        yield fm
