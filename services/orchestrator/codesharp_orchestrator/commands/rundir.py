"""A run directory, what every command reads and writes in it: ``run.json`` (the run's
settings, its sandbox key and archive token; mode 600), the configuration it names, and its
archive service (the running one at ``archive_url``, or a process of its own over the
directory's database).

Three kinds of run write one (:class:`RunSettings`): ``codesharp run`` (no ``agent``), a
trained baseline (``agent`` and its ``steps``) and a ReAct run (``agent`` ``react:<model>``
and what it plays)."""

import contextlib
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from pydantic import ValidationError

from codesharp.clients.archive import TOKEN_ENV, ArchiveClient, ArchiveError
from codesharp.config import ConfigError, RunConfig, load_config
from codesharp.logs import logger
from codesharp.run_settings import RunSettings

RUN_FILE = "run.json"

_log = logger("run")


def is_run_dir(run_dir: str | Path | None) -> bool:
    return run_dir is not None and (Path(run_dir) / RUN_FILE).exists()


def read_run_dir(run_dir: str | Path) -> RunSettings:
    """The settings of the run in ``run_dir``; a ConfigError saying so when it holds none."""
    if not is_run_dir(run_dir):
        raise ConfigError(f"{run_dir} is not a run directory (no {RUN_FILE}); codesharp run makes one")
    return load_settings(Path(run_dir))


def external_token() -> str:
    token = os.environ.get(TOKEN_ENV)
    if not token:
        raise ConfigError(f"--archive-url needs the archive's write token in {TOKEN_ENV}")
    return token


def load_settings(run_dir: Path) -> RunSettings:
    """A run's settings from its run.json; a run on a running archive (``archive_url``)
    takes that archive's token from the environment, where run.json never stores it."""
    try:
        settings = RunSettings.model_validate_json((run_dir / RUN_FILE).read_text())
    except ValidationError as error:
        problems = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'the file'}: {e['msg']}" for e in error.errors()[:5])
        raise ConfigError(f"{run_dir / RUN_FILE} is not a run's settings file ({problems})") from None
    if settings.archive_url:
        settings = settings.model_copy(update={"token": external_token()})
    return settings


def run_config(settings: RunSettings) -> RunConfig:
    """The configuration a ``codesharp run`` directory names: its preset, config file and iterations."""
    overrides = {"loop": {"iterations": settings.iterations}} if settings.iterations else None
    return load_config(settings.preset, settings.config_file, overrides)


def write_settings(settings: RunSettings) -> None:
    """Write run.json (mode 600, in a directory of mode 700); a running archive's token is not kept."""
    path = settings.path / RUN_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    path.parent.chmod(0o700)  # also on --resume: the directory holds the key, the token and the database
    path.touch(mode=0o600)
    path.chmod(0o600)
    stored = settings.model_copy(update={"token": None}) if settings.archive_url else settings  # not the run's to keep
    path.write_text(json.dumps(stored.model_dump(exclude_none=True), indent=2))


class ExternalArchive:
    """A running archive service (``--archive-url``), used as it is: the run spawns no
    process and no watchdog for it; supervising it is the platform's (compose restart
    policies, Kubernetes). :meth:`start` fails within seconds, saying so, when the service
    does not answer, is not ready, or does not prove it holds the token."""

    process = None

    def __init__(self, url: str, token: str):
        self.url, self.token = url, token

    def start(self) -> str:
        try:
            with ArchiveClient(self.url, self.token, attempts=1, timeout=5) as client:
                health = client.ready()
        except ArchiveError as error:
            raise ConfigError(
                f"cannot use the archive at {self.url}: {error}; start it (codesharp archive serve), "
                f"fix --archive-url, or set its write token in CODESHARP_ARCHIVE_TOKEN"
            ) from None
        if health.status != "ready":
            raise ConfigError(f"the archive at {self.url} is not ready ({health.status}); run its migrations first")
        return self.url

    def stop(self) -> None:
        """Nothing to stop: the service is not the run's."""


def archive_service(settings: RunSettings, log_path: Path):
    """The run's archive: the running service at ``archive_url``, or a process of its own."""
    if settings.archive_url:
        return ExternalArchive(settings.archive_url, settings.token)
    return ArchiveProcess(settings, log_path)


class ArchiveProcess:
    """The archive service in its own process on 127.0.0.1, kept alive for the run.

    The first start binds a free port itself (``--port 0 --port-file``), so no other
    process can take the port between picking and binding it. A watchdog restarts the
    service on the same port if it exits (killed, crashed); the run's clients retry for
    long enough (``loop.archive_attempts``) that they carry on, and send their token only
    over connections on which the service proved it holds it (:mod:`codesharp.clients.identity`).
    It stops by itself if the run's process is killed."""

    RESTARTS = 5

    def __init__(self, settings: RunSettings, log_path: Path):
        self.settings, self.log_path = settings, log_path
        self.port_file = log_path.with_name("archive.port")
        self.port = 0  # until the first start has bound one
        self.restarts = 0
        self.process: subprocess.Popen | None = None
        self._stopping = threading.Event()
        self._watchdog = threading.Thread(target=self._watch, name="archive-watchdog", daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def _spawn(self) -> None:
        self.port_file.unlink(missing_ok=True)
        with open(self.log_path, "ab") as log:
            self.process = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "codesharp.cli",
                    "archive",
                    "serve",
                    "--db",
                    self.settings.db,
                    "--host",
                    "127.0.0.1",
                    "--port",
                    str(self.port),
                    "--port-file",
                    str(self.port_file),
                    "--exit-with-parent",
                ],
                env={**os.environ, TOKEN_ENV: self.settings.token},
                stdout=log,
                stderr=log,
                start_new_session=True,
            )  # Ctrl-C reaches the run, which then stops the archive last

    def _wait_ready(self, timeout_s: float = 120) -> None:
        """Until the new process listens, is migrated and proves it holds the run's token."""

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"the archive service exited with {self.process.returncode}; see {self.log_path}")
            try:
                if self.port_file.exists():
                    self.port = int(self.port_file.read_text())
                    with ArchiveClient(self.url, self.settings.token, attempts=1, timeout=2) as client:
                        if client.ready().status == "ready":
                            return
            except (ArchiveError, ValueError):
                pass
            time.sleep(0.3)
        self.process.kill()
        raise RuntimeError(f"the archive service did not become ready in {timeout_s:.0f} s; see {self.log_path}")

    def start(self) -> str:
        self._spawn()
        self._wait_ready()
        self._watchdog.start()
        return self.url

    def _watch(self) -> None:
        while not self._stopping.wait(0.5):
            if self.process.poll() is None or self.restarts >= self.RESTARTS:
                continue
            self.restarts += 1
            _log.warning(
                "the archive service exited (%s); restarting it (%d/%d)",
                self.process.returncode,
                self.restarts,
                self.RESTARTS,
            )
            self._spawn()

    def stop(self) -> None:
        self._stopping.set()
        if self._watchdog.is_alive():
            self._watchdog.join()  # no restart can race the stop
        if self.process is None:
            return
        self.process.terminate()
        try:
            self.process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.process.kill()


@contextlib.contextmanager
def served_archive(settings: RunSettings) -> Iterator[str]:
    """The run's archive served for the block (its URL); a ConfigError when it cannot start."""

    archive = archive_service(settings, settings.path / "archive.log")
    try:
        yield archive.start()
    finally:
        archive.stop()
