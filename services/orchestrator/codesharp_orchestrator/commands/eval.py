"""``codesharp eval``: score a run's agent on the paper's benchmarks (§3.2, Appendix B).

``codesharp eval --run-dir DIR`` restores the learner from the run's checkpoint (the
archive it was trained on comes with it), serves the run's archive (or uses
``--archive-url``), plans a ``BenchmarkSolver`` per benchmark with the run's FM (or
``--fm``), checks and certifies it in the sandbox under the run's key, runs the episodes as
one compiled program per benchmark, prints Table 2-5 style rates, writes each evaluation
to the archive and TensorBoard, and ends with one JSON line. ``--checkpoint 0,latest``
evaluates several checkpoints in one process (the archive, planner and sandbox started
once), with a JSON line each, in the order given. ``--archive-file`` and
``--checkpoints`` evaluate an archive export and a checkpoint directory instead (the
sandbox key then comes from ``CODESHARP_SANDBOX_KEY``).
"""

import argparse
import asyncio
import contextlib
import json
import secrets
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from codesharp.cli_options import add_fm_options, add_json_option, add_preset_option
from codesharp.clients.archive import TOKEN_ENV, AsyncArchiveClient
from codesharp.config import ConfigError, load_config
from codesharp.evaluation.benchmarks import BENCHMARKS, SOLVER_NAME, Benchmark, UnknownBenchmark, select
from codesharp.evaluation.custom import BenchmarkFileError, load_benchmark_file
from codesharp.fm.client import archive_recorder
from codesharp.fm.envdesc import environment_description
from codesharp.fm.roles import Roles
from codesharp.jax_cache import enable_persistent_cache
from codesharp.run_settings import FMSettings, RunSettings
from codesharp.schemas.evaluations import CODESHARP, REACT, TASK_EXPERT, AnalysisCreate
from codesharp.sharp.check_result import CheckResult
from codesharp_learner.embed import SkillEmbedder
from codesharp_orchestrator.commands.agents import agent_config, play_react, react_config
from codesharp_orchestrator.commands.rundir import archive_service, read_run_dir


def register(subparsers) -> None:

    ev = subparsers.add_parser("eval", help="score a run's agent on the paper's four benchmarks")
    ev.add_argument("--run-dir", help="the run to evaluate (its run.json, checkpoints and archive)")
    ev.add_argument(
        "--checkpoint",
        default="latest",
        help="learner update count of the checkpoint, or 'latest'; several comma-separated "
        "(e.g. 0,latest): each evaluated on the same worlds, a JSON line each",
    )
    ev.add_argument(
        "--benchmarks",
        help=f"comma-separated subset of {','.join(BENCHMARKS)} and the --benchmark-file's "
        "(default: the file's if given, else all four)",
    )
    ev.add_argument("--benchmark-file", help="a TOML file of benchmarks of one's own (see codesharp.evaluation.custom)")
    ev.add_argument("--episodes", type=int, help="episodes per benchmark (default: the preset's evaluation.episodes)")
    ev.add_argument("--max-steps", type=int, help="steps per episode (default: evaluation.max_steps)")
    ev.add_argument("--seed", type=int, default=0, help="seed of the evaluation worlds")
    ev.add_argument(
        "--over-time",
        action="store_true",
        help="evaluate every kept checkpoint (the evaluation iterations', evaluation.eval_every, and the "
        "latest), each planned over the archive it was trained on (the paper's Figure 5)",
    )
    ev.add_argument(
        "--refinement",
        action="store_true",
        help="instead of the benchmarks: the zero-shot success of each refined skill's first version and "
        "of its elite, on the checkpoint's agent (§3.4); --episodes and --max-steps per version",
    )
    add_fm_options(ev, None)
    ev.add_argument("--archive-url", help="a running archive service (token: CODESHARP_ARCHIVE_TOKEN)")
    ev.add_argument("--archive-file", help="an archive export (codesharp archive export) instead of a run")
    ev.add_argument("--checkpoints", help="a checkpoint directory (with --archive-file; default: RUN_DIR/checkpoints)")
    add_preset_option(ev, None, help="with --archive-file: the preset it was trained with")
    ev.add_argument("--config", help="with --archive-file: its TOML overrides")
    ev.add_argument("--list", action="store_true", help="print the benchmarks and their milestones, in order")
    add_json_option(ev)
    ev.set_defaults(func=eval_command)


def _fail(message: str) -> int:
    print(f"codesharp eval: {message}", file=sys.stderr)
    return 2


def _settings(args: argparse.Namespace) -> RunSettings:
    """The evaluated run's settings (run.json), or ones for an archive export."""
    if args.archive_file:
        # deferred: JAX, Flax and Craftax load only when the command runs (not for --help)
        from codesharp.sharp.acceptance import KEY_ENV, NotAccepted, key_from_env

        if not args.checkpoints:
            raise ConfigError("--archive-file needs --checkpoints DIR (the learner's checkpoint directory)")
        try:
            key = key_from_env()
        except NotAccepted as error:
            raise ConfigError(
                f"{error} (the key the skills in {args.archive_file} were certified under; {KEY_ENV})"
            ) from None
        workdir = Path(tempfile.mkdtemp(prefix="codesharp-eval-"))
        return RunSettings(
            run_dir=str(workdir),
            preset=args.preset or "demo",
            config_file=args.config,
            db=f"sqlite:///{workdir / 'archive.db'}",
            token=secrets.token_hex(24),
            key=key,
            archive_file=args.archive_file,
        )
    if not args.run_dir:
        raise ConfigError(
            "give --run-dir DIR (a directory made by codesharp run), or --archive-file with --checkpoints"
        )
    return read_run_dir(args.run_dir)


def _config(settings: RunSettings, args: argparse.Namespace):
    evaluation = {k: v for k, v in {"episodes": args.episodes, "max_steps": args.max_steps}.items() if v is not None}
    if evaluation and min(evaluation.values()) < 1:
        raise ConfigError("--episodes and --max-steps must be at least 1")
    if settings.agent:
        return agent_config(settings, evaluation)
    return load_config(settings.preset, settings.config_file, {"evaluation": evaluation} if evaluation else None)


def _fm(settings: RunSettings, args: argparse.Namespace) -> FMSettings:
    """The run's FM, or the one ``--fm`` names (the planner's)."""
    fm = settings.fm
    if args.fm:
        fm = fm.model_copy(
            update={"backend": args.fm, "base_url": args.fm_base_url or fm.base_url, "model": args.fm_model or fm.model}
        )
    if fm.backend == "openai" and not (fm.base_url and fm.model):
        raise ConfigError("--fm openai needs --fm-base-url URL and --fm-model NAME")
    return fm


def _steps(value: str) -> list[int | None]:
    """The checkpoints ``--checkpoint`` names (None: the latest)."""
    steps = []
    for part in (p.strip() for p in value.split(",")):
        if part == "latest":
            steps.append(None)
            continue
        try:
            steps.append(int(part))
        except ValueError:
            raise ConfigError(
                f"--checkpoint must be update counts or 'latest', comma-separated (e.g. 0,latest), got {value!r}"
            ) from None
    return steps


def over_time_steps(checkpoints: Path) -> list[int]:
    """The checkpoints an over-time evaluation scores: the kept ones and the latest, in order."""
    # deferred: JAX, Flax and Craftax load only when the command runs (not for --help)
    from codesharp_learner.checkpoint import Checkpoints

    kept = Checkpoints(checkpoints)
    try:
        return sorted(set(kept.kept()) & set(kept.steps()) | ({kept.latest()} - {None}))
    finally:
        kept.close()


async def _checkpoint_iterations(archive) -> dict[int, int]:
    """Learner update count -> the iteration whose training epoch ended there (the run's
    checkpoint records)."""
    found = {}
    async for record in archive.iter_checkpoints(limit=500):
        if record.metadata.get("iteration") is not None and record.metadata.get("updates") is not None:
            found[int(record.metadata["updates"])] = int(record.metadata["iteration"])
    return found


def _benchmarks(args: argparse.Namespace) -> list[Benchmark]:
    return select(args.benchmarks, load_benchmark_file(args.benchmark_file) if args.benchmark_file else ())


def _agent_benchmarks(agent: str, args: argparse.Namespace, benchmarks: list[Benchmark]) -> list[Benchmark]:
    """A task expert is scored on its own benchmark (the default); every other agent on
    the benchmarks asked for."""
    if not agent.startswith(TASK_EXPERT):
        return benchmarks
    own = agent[len(TASK_EXPERT) :]
    if args.benchmarks or args.benchmark_file:
        if [b.name for b in benchmarks] != [own]:
            raise ConfigError(f"{agent} is scored on its own benchmark only: leave out --benchmarks or give {own}")
    return [BENCHMARKS[own]]


def eval_command(args: argparse.Namespace) -> int:
    try:
        benchmarks = _benchmarks(args)
    except (BenchmarkFileError, UnknownBenchmark) as error:
        return _fail(str(error))
    if args.list:
        print(json.dumps({b.name: list(b.milestone_names) for b in benchmarks}))
        return 0
    try:
        settings = _settings(args)
        if args.episodes is not None and args.episodes < 1 or args.max_steps is not None and args.max_steps < 1:
            raise ConfigError("--episodes and --max-steps must be at least 1")
        if (settings.agent or "").startswith(REACT):  # the FM plays again (answers from the run's cache)
            played = play_react(
                settings,
                react_config(settings, args.episodes, args.max_steps),
                select(args.benchmarks or settings.benchmarks),
                args.seed,
                args.json,
            )
            print(json.dumps(played), flush=True)
            return 0
        config = _config(settings, args)
        fm = _fm(settings, args)
        steps = _steps(args.checkpoint)
        if args.over_time and args.checkpoint != "latest":
            raise ConfigError("--over-time evaluates the kept checkpoints; leave out --checkpoint")
        if args.refinement and (args.over_time or len(steps) > 1 or settings.agent):
            raise ConfigError(
                "--refinement compares a CODE-SHARP run's refined skills on one checkpoint; "
                "leave out --over-time and give at most one --checkpoint"
            )
        benchmarks = _agent_benchmarks(settings.agent or CODESHARP, args, benchmarks)
    except ConfigError as error:
        return _fail(str(error))

    enable_persistent_cache()  # the benchmark programs (~40 s to compile on 2 cores) as the run's evaluations find them

    archive = None
    url, token = args.archive_url, None
    if url is None:
        archive = archive_service(settings, settings.path / "archive.log")
        try:
            url, token = archive.start(), settings.token
        except ConfigError as error:
            return _fail(str(error))
    summaries = []

    def emit(summary: dict[str, Any]) -> None:
        summaries.append(summary)
        print(json.dumps(summary), flush=True)

    try:
        asyncio.run(_evaluate(args, settings, config, fm, benchmarks, steps, url, token, emit))
    except (LookupError, ConfigError, PermissionError) as error:  # PermissionError: code not certified under the key
        return _fail(str(error))
    finally:
        if archive is not None:
            archive.stop()
    return 0 if all("error" not in b for s in summaries for b in s.get("benchmarks", {}).values()) else 1


class _Progress:
    """One bar over the benchmarks' stages (plan, compile and run), on stderr."""

    STAGES = 2

    def __init__(self, total: int, quiet: bool):
        self.bar = None
        if not quiet:
            from tqdm import tqdm

            self.bar = tqdm(total=total * self.STAGES, desc="eval", unit="stage", file=sys.stderr, dynamic_ncols=True)

    def stage(self, text: str) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(text, refresh=True)

    def done(self) -> None:
        if self.bar is not None:
            self.bar.update(1)

    def write(self, text: str) -> None:
        if self.bar is not None:
            self.bar.write(text)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


async def _evaluate(args, settings, config, fm, benchmarks, steps, url, token, emit) -> None:
    """Evaluate the checkpoints ``steps`` on ``benchmarks``, handing each one's summary to
    ``emit``; every checkpoint is loaded first, so a missing one fails before anything runs."""
    import os

    # deferred: JAX, Flax and Craftax load only when the command runs (not for --help)
    from codesharp_learner.learner import load_agent
    from codesharp_learner.training_log import TrainingLog
    from codesharp_orchestrator.actors import fm_backend
    from codesharp_sandbox.runner import SandboxLimits, SandboxRunner

    run_dir = settings.path
    checkpoints = Path(args.checkpoints) if args.checkpoints else run_dir / "checkpoints"
    token = token or os.environ.get(TOKEN_ENV)
    async with AsyncArchiveClient(url, token, attempts=4, max_wait=2.0) as archive:
        if settings.archive_file:
            await archive.import_archive(json.loads(Path(settings.archive_file).read_text()))
        iterations = await _checkpoint_iterations(archive)
        if args.over_time:
            steps = over_time_steps(checkpoints)
        agents = []
        for step in steps:
            loaded = load_agent(config, checkpoints, settings.key, step)
            if loaded is None:
                raise LookupError(
                    f"no checkpoint {'latest' if step is None else step} in {args.checkpoints or run_dir}; "
                    "a run writes one at the end of every training epoch"
                )
            agent, rho, meta = loaded
            agents.append((agent, rho, {**meta, "iteration": iterations.get(meta["step"])}))
        runs = [r for r in await archive.list_runs() if r.client_key.startswith(f"run/{run_dir.name}/")]
        tensorboard = config.learner.tensorboard and not settings.archive_file
        kind = settings.agent or CODESHARP
        planned = kind == CODESHARP  # a baseline acts on its own: no planner, no solver
        evaluation = _Evaluation(
            args,
            config,
            fm,
            benchmarks,
            archive,
            run_dir.name,
            settings.key,
            runs[-1].id if runs else None,
            Roles(
                fm_backend(fm, str(run_dir), archive_recorder(archive)),
                environment_description(),
                repairs=config.loop.repairs,
            )
            if planned
            else None,
            SkillEmbedder().embed([SOLVER_NAME])[0] if planned else None,
            TrainingLog(run_dir / "tensorboard" / "evaluation", tensorboard),
            _Progress(len(benchmarks) * len(agents), args.json),
            kind,
        )
        if args.refinement:
            evaluation.close()
            emit(await _refinement(args, config, settings, archive, agents[0], evaluation.run_id))
            return
        try:
            with (
                SandboxRunner(SandboxLimits(rows=config.certified_rows()), key=settings.key, hidden=[str(run_dir)])
                if planned
                else contextlib.nullcontext() as sandbox
            ):
                for agent, rho, meta in agents:
                    emit(await evaluation.checkpoint(sandbox, agent, rho, meta))
        finally:
            evaluation.close()


async def _refinement(args, config, settings, archive, loaded, run_id) -> dict[str, Any]:
    """The refinement gain on one checkpoint's agent, recorded as an analysis; its JSON."""
    # deferred: JAX, Flax and Craftax load only when the command runs (not for --help)
    from codesharp_orchestrator.analysis.refinement_gain import KIND, refinement_gain
    from codesharp_orchestrator.history import ArchiveHistory

    agent, _, meta = loaded
    history = ArchiveHistory.of(await archive.export())
    gain = await asyncio.to_thread(
        refinement_gain, config, settings.key, agent, history, args.seed, args.episodes, args.max_steps
    )
    await archive.create_analysis(
        AnalysisCreate(
            client_key=f"{KIND}/{settings.path.name}/{meta['step']}/{args.seed}/{gain['episodes']}/{gain['max_steps']}",
            run_id=run_id,
            kind=KIND,
            checkpoint_step=meta["step"],
            env_step=meta.get("env_steps", 0),
            payload=gain,
        )
    )
    if not args.json:
        for row in gain["skills"]:
            print(
                f"{row['skill']}: version {row['first_version']} {100 * row['first']['rate']:.1f}% "
                f"-> elite {row['elite_version']} {100 * row['elite']['rate']:.1f}% ({100 * row['gain']:+.1f} points)",
                file=sys.stderr,
            )
    return {"checkpoint": meta["step"], "agent": CODESHARP, KIND: gain}


@dataclass
class _Evaluation:
    """What the evaluations of one ``codesharp eval`` share: the archive, the planner's FM
    roles, the solver's goal embedding, the TensorBoard log and the progress bar."""

    args: argparse.Namespace
    config: Any
    fm: FMSettings
    benchmarks: list[Benchmark]
    archive: Any
    run_name: str
    key: str
    run_id: int | None
    roles: Any
    goal: Any
    log: Any
    progress: _Progress
    agent: str = CODESHARP

    async def checkpoint(self, sandbox, agent, rho: dict[str, float], meta: dict[str, Any]) -> dict[str, Any]:
        """Plan, check and run every benchmark on one checkpoint's agent; its summary."""
        if self.agent != CODESHARP:
            return await self.baseline(agent, meta)
        # deferred: JAX, Flax and Craftax load only when the command runs (not for --help)
        from codesharp_learner.benchmark_episodes import run_benchmark, solver_index
        from codesharp_orchestrator.actors import prerequisite_graph
        from codesharp_orchestrator.benchmark_evaluation import plan_solver, planner_context, summary, table

        args, config, fm, progress = self.args, self.config, self.fm, self.progress
        context = await planner_context(self.archive, agent.skills, rho)
        index = solver_index((k.index for k in agent.skills), config.evaluation.solver_index)
        graph = prerequisite_graph(context)

        async def check(code: str) -> CheckResult:
            return await asyncio.to_thread(sandbox.check, code, graph)

        results, errors = {}, {}
        for benchmark in self.benchmarks:
            progress.stage(f"{benchmark.name}: planning")
            planned = await plan_solver(
                self.roles,
                benchmark,
                context,
                index,
                check,
                f"eval/{meta['step']}/{benchmark.name}",
                backend=fm.backend,
            )
            progress.done()
            if not planned.ok:
                errors[benchmark.name] = planned.error
                progress.write(f"{benchmark.name}: no solver: {planned.error}")
                progress.done()
                continue
            progress.stage(f"{benchmark.name}: {config.evaluation.episodes} episodes")
            solver = planned.solver(index)
            result = await asyncio.to_thread(
                run_benchmark, config, self.key, agent, solver, self.goal, benchmark, args.seed
            )
            progress.done()
            results[benchmark.name] = result
            await self.record(planned, result, meta, len(agent.skills), f"{fm.backend}/{fm.model or ''}")
            if not args.json:
                progress.write(table(result, planned.coverage, planned.targets))
        out = summary(results, meta["step"])
        out["benchmarks"].update({name: {"error": error} for name, error in errors.items()})
        return out

    async def baseline(self, agent, meta: dict[str, Any]) -> dict[str, Any]:
        """Run every benchmark on one checkpoint of a baseline, which acts on its own with
        its constant goal; its summary."""
        # deferred: JAX, Flax and Craftax load only when the command runs (not for --help)
        from codesharp_learner.benchmark_episodes import run_baseline_benchmark
        from codesharp_orchestrator.benchmark_evaluation import summary, table

        results = {}
        for benchmark in self.benchmarks:
            self.progress.done()  # no planning
            self.progress.stage(f"{benchmark.name}: {self.config.evaluation.episodes} episodes")
            result = await asyncio.to_thread(
                run_baseline_benchmark, self.config, self.key, agent, benchmark, self.args.seed
            )
            self.progress.done()
            results[benchmark.name] = result
            await self.record(None, result, meta, 0, self.agent)
            if not self.args.json:
                self.progress.write(table(result))
        return summary(results, meta["step"], self.agent)

    async def record(self, planned, result, meta: dict[str, Any], skills: int, planner: str) -> None:
        """Write one benchmark's evaluation to the archive and TensorBoard."""
        # deferred: JAX, Flax and Craftax load only when the command runs (not for --help)
        from codesharp_learner.benchmark_episodes import min_health
        from codesharp_orchestrator.benchmark_evaluation import evaluation_record

        benchmark = next(b for b in self.benchmarks if b.name == result.benchmark)
        record = evaluation_record(
            planned,
            result,
            checkpoint_step=meta["step"],
            env_step=meta.get("env_steps", 0),
            seed=self.args.seed,
            health_floor=min_health(self.config),
            skills=skills,
            run_id=self.run_id,
            agent=self.agent,
            iteration=meta.get("iteration"),
            client_key=f"eval/{self.run_name}/{meta['step']}/{benchmark.name}/{benchmark.digest}/{self.args.seed}/"
            f"{result.episodes}/{result.max_steps}/{planner}",
        )
        await self.archive.create_evaluation(record)
        self.log.scalars(
            meta.get("env_steps", 0),
            {
                f"eval/{benchmark.name}/score": result.score,
                **{f"eval/{benchmark.name}/{m.name}": m.rate for m in result.milestones},
            },
        )

    def close(self) -> None:
        self.progress.close()
        self.log.close()
