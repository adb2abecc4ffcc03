"""``codesharp run``: the whole CODE-SHARP loop.

With no arguments it is the embedded default: the demo preset, the offline FM, a local
Ray started for the run (dashboard on 127.0.0.1 when Ray's dashboard is installed), and
the archive service as its own process on 127.0.0.1 over a SQLite file in
``runs/<id>/``. The run directory keeps ``run.json`` (the run's settings, its sandbox key
and archive token; mode 600), the archive, the FM cache, checkpoints and TensorBoard logs,
so ``--resume --run-dir DIR`` continues a run that was stopped or killed.
"""

import argparse
import asyncio
import json
import os
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from codesharp.cli_options import add_fm_options, add_json_option, add_preset_option
from codesharp.clients.archive import AsyncArchiveClient
from codesharp.config import ConfigError, config_dict
from codesharp.logs import logger
from codesharp.run_settings import FMSettings, RunSettings
from codesharp.schemas.archive import RunCreate, RunStatus
from codesharp_learner.embed import SkillEmbedder
from codesharp_learner.training_log import TrainingLog
from codesharp_orchestrator.commands.rundir import (
    RUN_FILE,
    archive_service,
    external_token,
    is_run_dir,
    load_settings,
    run_config,
    write_settings,
)


def register(subparsers) -> None:
    run = subparsers.add_parser("run", help="run the CODE-SHARP loop (no arguments: the embedded demo)")
    add_preset_option(run)
    run.add_argument(
        "--config",
        default=os.environ.get("CODESHARP_CONFIG") or None,
        help="TOML file overriding preset fields by section (CODESHARP_CONFIG)",
    )
    run.add_argument("--run-dir", help="directory of this run (default: runs/<id>)")
    run.add_argument("--iterations", type=int, help="proposal iterations (default: the preset's)")
    run.add_argument("--resume", action="store_true", help="continue the run in --run-dir where it stopped")
    run.add_argument(
        "--resume-if-exists",
        action="store_true",
        help="continue the run in --run-dir if it holds one, start it there otherwise (what a restarted "
        "container or a resubmitted Ray job runs: never a second run in one directory)",
    )
    add_fm_options(run, "offline")
    run.add_argument(
        "--offline-proposer",
        choices=("generative", "library"),
        default="generative",
        help="what the offline FM proposes: skills composed from Craftax's vocabulary and the archive, "
        "besides the library's (generative, the default), or the hand-written library's only",
    )
    run.add_argument("--db", help="archive database URL (default: SQLite in the run directory)")
    run.add_argument(
        "--archive-url",
        help="use this running archive service (its write token in "
        "CODESHARP_ARCHIVE_TOKEN) instead of starting one; it is not supervised by the run",
    )
    run.add_argument("--ray-address", help="join this Ray cluster instead of starting a local one")
    run.add_argument("--seed", type=int, default=0, help="seed of the run (worlds, network, sampling, the offline FM)")
    add_json_option(run)
    run.set_defaults(func=run_command)


def _fail(message: str) -> int:
    print(f"codesharp run: {message}", file=sys.stderr)
    return 2


def _settings(args: argparse.Namespace) -> RunSettings:
    """The run's settings: from the command line, or from run.json on --resume."""
    if args.resume_if_exists and not args.run_dir:
        raise ConfigError("--resume-if-exists needs --run-dir (the directory to continue or to start the run in)")
    if args.resume or (args.resume_if_exists and is_run_dir(args.run_dir)):
        if not is_run_dir(args.run_dir):
            raise ConfigError(f"--resume needs --run-dir of an earlier run (a directory with {RUN_FILE})")
        settings = load_settings(Path(args.run_dir))
        return settings.model_copy(
            update={
                "iterations": args.iterations or settings.iterations,
                "ray_address": args.ray_address or settings.ray_address,
                "ray_token": settings.ray_token or secrets.token_hex(32),  # a run from before Ray tokens
            }
        )
    run_dir = Path(args.run_dir or Path("runs") / time.strftime("%Y%m%d-%H%M%S")).absolute()
    if is_run_dir(run_dir):
        raise ConfigError(f"{run_dir} holds a run already: add --resume to continue it, or pick another --run-dir")
    if args.fm == "openai" and not (args.fm_base_url and args.fm_model):
        raise ConfigError("--fm openai needs --fm-base-url URL and --fm-model NAME")
    if args.archive_url and args.db:
        raise ConfigError("--archive-url uses a running archive, whose database is its own: leave out --db")
    return RunSettings(
        run_dir=str(run_dir),
        preset=args.preset,
        config_file=str(Path(args.config).absolute()) if args.config else None,
        iterations=args.iterations,
        seed=args.seed,
        ray_address=args.ray_address,
        db=None if args.archive_url else args.db or f"sqlite:///{run_dir / 'archive.db'}",
        archive_url=args.archive_url.rstrip("/") if args.archive_url else None,
        fm=FMSettings(
            backend=args.fm,
            base_url=args.fm_base_url,
            model=args.fm_model,
            seed=args.seed,
            proposer=args.offline_proposer,
        ),
        key=secrets.token_hex(32),
        token=external_token() if args.archive_url else secrets.token_hex(24),
        ray_token=secrets.token_hex(32),
    )


_log = logger("run")

# With it at 0, Ray on Linux takes 127.0.0.1 as the node's address (as on a laptop running
# macOS), and every Ray server binds to the node's address.
LOOPBACK_NODE_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """A ``HOST:PORT`` Ray address must accept a connection within ``timeout_s`` (other
    forms, ``auto`` or ``ray://``, are left to Ray)."""
    import socket

    host, _, port = address.rpartition(":")
    if not host or not port.isdigit() or "://" in address:
        return
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as error:
        raise ConfigError(
            f"cannot reach the Ray cluster at {address} ({error}); start its head "
            "(ray start --head) or fix --ray-address"
        ) from None


def start_ray(address: str | None, keep: set[int], token_path: Path) -> tuple[str | None, subprocess.Popen | None]:
    """Join ``address`` (or ``RAY_ADDRESS``) or start a local Ray. Returns the dashboard
    URL (if there is one) and, for a local Ray, the reaper that stops its processes (all
    this process's children but ``keep``) should this process be killed.

    Ray's token authentication is on (``RAY_AUTH_MODE=token``): a local Ray takes its
    token from ``token_path`` (in the run directory, hidden from sandbox children) and
    binds its GCS, raylet, workers and dashboard to 127.0.0.1 only; a joined cluster needs
    its own token here (``ray get-auth-token``), unless ``RAY_AUTH_MODE`` says otherwise.
    Without an address the run starts its own Ray even when a cluster from ``ray start``
    is up on this machine (Ray would otherwise join the latest one it finds)."""
    import psutil

    os.environ.setdefault("RAY_ACCEPT_DASHBOARD_WARNINGS", "1")
    reaper = None
    address = address or os.environ.get("RAY_ADDRESS")
    if address:
        os.environ.setdefault("RAY_AUTH_MODE", "token")
    else:  # before Ray is imported: it reads these once
        os.environ.update({"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN_PATH": str(token_path), LOOPBACK_NODE_ENV: "0"})
        os.environ.pop("RAY_AUTH_TOKEN", None)  # the file is the one source
    import ray

    if address:
        context = ray.init(address=address, log_to_driver=False)
    else:
        context = ray.init(
            address="local",
            num_cpus=os.cpu_count() or 2,
            include_dashboard=None,
            dashboard_host="127.0.0.1",
            log_to_driver=False,
            configure_logging=False,
        )
        local = [str(p.pid) for p in psutil.Process().children(recursive=True) if p.pid not in keep]
        reaper = subprocess.Popen(
            [sys.executable, "-m", "codesharp_orchestrator.reaper", *local], start_new_session=True
        )
    url = getattr(context, "dashboard_url", None)
    return (f"http://{url}" if url and not url.startswith("http") else url), reaper


def write_ray_token(settings: RunSettings) -> Path:
    """The run's Ray token file (0600, in the run directory)."""
    path = settings.path / "ray_token"
    path.touch(mode=0o600)
    path.chmod(0o600)
    path.write_text(settings.ray_token)
    return path


class Progress:
    """Progress bars (iteration, phase, archive size, mean ρ, SPS) or JSON event lines."""

    def __init__(self, total: int, first: int, as_json: bool, run: str = ""):
        self.as_json, self.run = as_json, run
        self.state: dict[str, Any] = {}
        self.bar = None
        if not as_json:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=first - 1, desc="iterations", unit="it", dynamic_ncols=True)

    def __call__(self, event: dict[str, Any]) -> None:
        kind = event.get("event")
        _log.info(
            "%s %s",
            kind,
            json.dumps({k: v for k, v in event.items() if k not in ("event", "iteration", "skill")}, default=str)[
                :2000
            ],
            extra={"run": self.run, "event": kind, "iteration": event.get("iteration"), "skill": event.get("skill")},
        )
        if self.as_json:
            print(json.dumps(event), flush=True)
            return
        if kind == "phase":
            self.state["phase"] = event["phase"]
        elif kind == "iteration":
            self.state["archive"] = event["archive"]
            self.bar.update(1)
        elif kind == "trained":
            self.state["mean_rho"] = f"{event.get('mean_rho', 0):.2f}"
            self.state["sps"] = f"{event.get('sps', 0):.0f}"
        elif kind == "resumed":
            step = event["learner_restored_from"]
            self.bar.write(
                f"resuming at iteration {event['iteration']}; the learner "
                + (f"restored its checkpoint at update {step}" if step is not None else "has no checkpoint yet")
            )
            for problem in event["restore_problems"]:
                self.bar.write(f"  {problem}")
        elif kind == "mutation":
            self.bar.write(
                f"iteration {event['iteration']}: {event['skill']} improved "
                f"{event['before']:.2f} -> {event['after']:.2f}"
            )
        elif kind == "evaluated":
            self.bar.write(f"iteration {event['iteration']}: {event['benchmark']} benchmark score {event['score']:.2f}")
        elif kind == "archive_unavailable":
            self.bar.write(
                f"the archive has not answered for {event['waited_s']:.0f} s; waiting for it ({event['error']})"
            )
        elif kind == "evaluation_failed":
            self.bar.write(f"iteration {event['iteration']}: no {event['benchmark']} solver: {event['error']}")
        self.bar.set_postfix(self.state, refresh=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_command(args: argparse.Namespace) -> int:
    try:
        settings = _settings(args)
        config = run_config(settings)
    except ConfigError as error:
        return _fail(str(error))
    run_dir = settings.path
    run_dir.mkdir(parents=True, exist_ok=True)
    archive = archive_service(settings, run_dir / "archive.log")
    try:
        url = archive.start()
        if settings.ray_address:
            check_reachable(settings.ray_address)
    except ConfigError as error:
        archive.stop()
        return _fail(str(error))
    write_settings(settings)
    _stop_cleanly_on_sigterm()
    reaper = None
    try:
        dashboard, reaper = start_ray(
            settings.ray_address,
            keep={archive.process.pid} if archive.process else set(),
            token_path=write_ray_token(settings),
        )
        _stop_cleanly_on_sigterm()  # again: Ray's start puts its own handler (an abort) in place
        where = {
            "event": "started",
            "run_dir": str(run_dir),
            "archive_url": url,
            "page_url": f"{url}/ui/",
            "dashboard_url": dashboard,
            "tensorboard_dir": str(run_dir / "tensorboard"),
            "preset": config.preset,
            "iterations": config.loop.iterations,
            "env_step_budget": config.env_step_budget,
            "fm": settings.fm.backend,
        }
        if args.json:
            print(json.dumps(where), flush=True)
        else:
            print(
                f"codesharp run ({config.preset} preset, {settings.fm.backend} FM, "
                f"{config.env_step_budget:.3g} training steps) in {run_dir}\n"
                f"  archive      {url}   (try: curl {url}/v1/skills)\n"
                f"  page         {url}/ui/   (the skill DAG, code, proposals, scores; live)\n"
                f"  dashboard    {dashboard or 'not available (pip install ray[default])'}\n"
                f"  tensorboard  tensorboard --logdir {run_dir / 'tensorboard'}",
                flush=True,
            )
        summary = asyncio.run(_run(config, settings, url, args.json))
        print(json.dumps({"event": "finished", **summary}), flush=True)
        return 0
    except KeyboardInterrupt:
        print("codesharp run: stopped; continue with --resume --run-dir " + str(run_dir), file=sys.stderr)
        return 130
    finally:
        import ray

        if ray.is_initialized():
            ray.shutdown()
        if reaper is not None:
            reaper.terminate()
        archive.stop()


def _stop_cleanly_on_sigterm() -> None:
    """SIGTERM stops the run as Ctrl-C does: the archive process and Ray go down with it,
    and it says how to resume."""

    def interrupt(*_args) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)


async def _run(config, settings: RunSettings, url: str, as_json: bool) -> dict[str, Any]:

    # deferred: Ray loads only when the command runs
    from codesharp_orchestrator.loop import Orchestrator
    from codesharp_orchestrator.phases.archive_view import seed_archive
    from codesharp_orchestrator.phases.state import LoopState
    from codesharp_orchestrator.topology import create_actors, first_iteration

    started = time.monotonic()
    run_dir = settings.run_dir
    actors = create_actors(config, settings, url)
    report = [lambda event: _log.warning("%s", json.dumps(event, default=str))]  # until the progress display

    def outage(error, waited_s: float) -> None:
        report[0]({"event": "archive_unavailable", "waited_s": round(waited_s, 1), "error": str(error)[:500]})

    async with AsyncArchiveClient(url, settings.token, **config.loop.archive_client(), on_outage=outage) as archive:
        state = LoopState(config, actors, archive, SkillEmbedder(), key=settings.key, seed=settings.seed)
        await seed_archive(state)
        size_before = len([k async for k in archive.iter_skills(limit=500)])
        first = await first_iteration(archive)
        progress = Progress(config.loop.iterations, first, as_json, Path(run_dir).name)
        state.report = report[0] = progress
        learner = await actors.learner.status.remote()
        restored = learner.restored_from
        if first > 1 or restored is not None:
            progress(
                {
                    "event": "resumed",
                    "iteration": first,
                    "learner_restored_from": restored,
                    "restore_problems": learner.restore_problems,
                }
            )
        run = await archive.create_run(_run_record(settings, config))
        state.run_id = run.id
        log = None
        if config.learner.tensorboard:  # the loop's own scalars: benchmark scores, compile time
            log = TrainingLog(Path(run_dir) / "tensorboard" / "loop")
            state.log = log.scalars
        try:
            await Orchestrator(state).run(first, config.loop.iterations)
        finally:
            progress.close()
            if log is not None:
                log.close()

        await archive.update_run(run.id, RunStatus.completed)
        skills = [k async for k in archive.iter_skills(limit=500)]
        status = await actors.learner.status.remote()
    return {
        "run_dir": run_dir,
        "archive_url": url,
        "iterations": config.loop.iterations,
        "first_iteration": first,
        "skills_before": size_before,
        "skills_after": len(skills),
        "learner_updates": status.updates,
        "env_steps": status.env_steps,
        "learner_restored_from": status.restored_from,
        "compile_s": {t: c.seconds for t, c in state.compiles.items()},
        "archive_programs": {t: c.archive_programs for t, c in state.compiles.items()},
        "compile_s_total": round(sum(c.seconds for c in state.compiles.values()), 1),
        "time_s": state.times.totals(),
        "time_s_by_iteration": {t: dict(state.times.of(t)) for t in sorted(state.times.by_iteration)},
        "elapsed_s": round(time.monotonic() - started, 1),
    }


def _run_record(settings: RunSettings, config):
    return RunCreate(
        client_key=f"run/{settings.path.name}/{time.time_ns()}",
        config={"preset": config.preset, "fm": settings.fm.model_dump(), "config": config_dict(config)},
    )
