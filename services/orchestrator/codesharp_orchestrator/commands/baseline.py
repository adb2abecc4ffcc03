"""``codesharp baseline``: the paper's baselines (§3.2, Table 1), trained as runs of their own.

- ``craftax-rewards``: PPO on Craftax's own reward (the paper's "pretrained agent");
- ``task-expert --benchmark NAME``: PPO on the benchmark's milestone rewards (1 each time
  the next milestone in order is reached), scored on that benchmark;
- ``react``: a foundation model acting on a text rendering of the game
  (:mod:`codesharp_orchestrator.react`), which needs no training: the command plays the
  benchmarks and records them.

The first two are the CODE-SHARP learner with another reward source (``env.reward``,
:mod:`codesharp.sharp.rewards`): the same Transformer-XL, PPO settings, environments
(episode length, health floor, optimistic resets) and, by default, step budget as the
CODE-SHARP learner of the preset (:attr:`~codesharp.config.RunConfig.env_step_budget`); the
learning rate decays over the baseline's own steps. The policy's goal input is one constant
(the embedding slot of the never-completing goal that is its whole archive).

A baseline's run directory is like ``codesharp run``'s: ``run.json`` (mode 600: the agent,
preset, budget, the key its goal is certified under and the archive's token), Orbax
checkpoints, TensorBoard logs and an archive (SQLite) holding the run's record and, after
``codesharp eval --run-dir DIR``, its evaluations. ``--resume`` continues from the last
checkpoint.
"""

import argparse
import json
import secrets
import sys
import time
from pathlib import Path
from typing import Any

from codesharp.cli_options import add_json_option, add_preset_option
from codesharp.clients.archive import ArchiveClient
from codesharp.config import BENCHMARK_NAMES, ConfigError, RunConfig, config_dict, load_config
from codesharp.evaluation.benchmarks import UnknownBenchmark, select
from codesharp.jax_cache import enable_persistent_cache
from codesharp.learner_reports import TrainingSummary
from codesharp.run_settings import FMSettings, RunSettings
from codesharp.schemas.archive import CheckpointCreate, RunCreate, RunStatus
from codesharp.schemas.evaluations import CRAFTAX_REWARDS, REACT, TASK_EXPERT
from codesharp_orchestrator.commands.agents import agent_config, play_react, react_config
from codesharp_orchestrator.commands.rundir import (
    RUN_FILE,
    is_run_dir,
    load_settings,
    served_archive,
    write_settings,
)

REACT_RENDERS = ("craftax", "compact")
"""The ReAct observation's text: Craftax's own renderer (the default) or our compact one."""
REACT_MAX_TOKENS = 32768
"""The ReAct answer length by default: room for a thinking model's reasoning (as Qwen3 advises)."""


def register(subparsers) -> None:
    baseline = subparsers.add_parser(
        "baseline",
        help="train one of the paper's baselines (PPO on Craftax's rewards, a task expert)",
        description="The paper's baselines (§3.2, Table 1): the CODE-SHARP learner with another reward source, "
        "trained as a run of its own; codesharp eval --run-dir scores it.",
    )
    kinds = baseline.add_subparsers(dest="kind", metavar="KIND")
    kinds.required = True
    craftax = kinds.add_parser(CRAFTAX_REWARDS, help="PPO on Craftax's own reward, goal input constant")
    expert = kinds.add_parser("task-expert", help="PPO on one benchmark's milestone rewards")
    expert.add_argument("--benchmark", required=True, choices=BENCHMARK_NAMES, help="the benchmark it is an expert of")
    for parser in (craftax, expert):
        add_preset_option(parser)
        parser.add_argument("--config", help="TOML file overriding preset fields by section")
        parser.add_argument(
            "--steps",
            type=int,
            help="environment steps to train for (default: the preset's "
            "CODE-SHARP budget, iterations x training episodes x episode length x environments)",
        )
        parser.add_argument("--run-dir", help="directory of this baseline (default: runs/<agent>-<time>)")
        parser.add_argument("--resume", action="store_true", help="continue the baseline in --run-dir")
        parser.add_argument("--seed", type=int, default=0, help="seed of training (worlds, network, sampling)")
        add_json_option(parser)
        parser.set_defaults(func=baseline_command)
    react = kinds.add_parser("react", help="a foundation model acting on a text rendering of Craftax (ReAct)")
    react.add_argument(
        "--fm",
        choices=("offline", "openai"),
        default="openai",
        help="the FM backend (only openai: the offline FM cannot play)",
    )
    react.add_argument("--fm-base-url", help="OpenAI-compatible server, e.g. http://127.0.0.1:8000/v1")
    react.add_argument("--fm-model", help="model name on that server")
    react.add_argument(
        "--benchmarks", help=f"comma-separated subset of {','.join(BENCHMARK_NAMES)} (default: all four)"
    )
    react.add_argument("--episodes", type=int, default=3, help="episodes per benchmark (the paper played few)")
    react.add_argument("--max-steps", type=int, default=300, help="step budget per episode")
    react.add_argument(
        "--token-budget",
        type=int,
        default=300_000,
        help="prompt and answer tokens per episode; the episode ends when they are spent",
    )
    react.add_argument(
        "--render",
        choices=REACT_RENDERS,
        default=REACT_RENDERS[0],
        help="the observation's text: Craftax's own renderer (every visible cell) or ours (each thing's nearest "
        "offsets, shorter)",
    )
    react.add_argument(
        "--max-tokens",
        type=int,
        default=REACT_MAX_TOKENS,
        help="answer length per step; a thinking model needs room to reason (an answer cut at it is a NOOP, "
        "counted as truncated)",
    )
    add_preset_option(react, "demo", help="the preset whose environment (health floor) it plays in")
    react.add_argument("--config", help="TOML file overriding preset fields by section")
    react.add_argument("--run-dir", help="directory of this baseline (default: runs/react-<time>)")
    react.add_argument("--seed", type=int, default=0, help="seed of the evaluation worlds")
    add_json_option(react)
    react.set_defaults(func=react_command)


def agent_name(args: argparse.Namespace) -> str:
    return CRAFTAX_REWARDS if args.kind == CRAFTAX_REWARDS else f"{TASK_EXPERT}{args.benchmark}"


def _settings(args: argparse.Namespace) -> RunSettings:

    if args.steps is not None and args.steps < 1:
        raise ConfigError("--steps must be at least 1")
    if args.resume:
        if not is_run_dir(args.run_dir):
            raise ConfigError(f"--resume needs --run-dir of an earlier baseline (a directory with {RUN_FILE})")
        settings = load_settings(Path(args.run_dir))
        if settings.agent != agent_name(args):
            raise ConfigError(f"{args.run_dir} holds {settings.agent or 'a CODE-SHARP run'}, not {agent_name(args)}")
        return settings.model_copy(update={"steps": args.steps or settings.steps})
    agent = agent_name(args)
    run_dir = Path(
        args.run_dir or Path("runs") / f"{agent.replace(':', '-')}-{time.strftime('%Y%m%d-%H%M%S')}"
    ).absolute()
    if is_run_dir(run_dir):
        raise ConfigError(f"{run_dir} holds a run already: add --resume to continue it, or pick another --run-dir")
    config_file = str(Path(args.config).absolute()) if args.config else None
    steps = args.steps or load_config(args.preset, config_file).env_step_budget
    return RunSettings(
        run_dir=str(run_dir),
        agent=agent,
        preset=args.preset,
        config_file=config_file,
        steps=steps,
        seed=args.seed,
        db=f"sqlite:///{run_dir / 'archive.db'}",
        fm=FMSettings(backend="offline", seed=args.seed),
        key=secrets.token_hex(32),
        token=secrets.token_hex(24),
    )


def _fail(message: str) -> int:
    print(f"codesharp baseline: {message}", file=sys.stderr)
    return 2


def baseline_command(args: argparse.Namespace) -> int:

    try:
        settings = _settings(args)
        config = agent_config(settings)
    except ConfigError as error:
        return _fail(str(error))
    write_settings(settings)
    try:
        with served_archive(settings) as url:
            summary = _train(config, settings, url, args.json)
    except ConfigError as error:
        return _fail(str(error))
    except KeyboardInterrupt:
        print(
            f"codesharp baseline: stopped; continue with codesharp baseline {args.kind} --resume --run-dir "
            f"{settings.run_dir}",
            file=sys.stderr,
        )
        return 130
    print(json.dumps({"event": "finished", **summary}), flush=True)
    return 0


def _train(config: RunConfig, settings: RunSettings, url: str, as_json: bool) -> dict[str, Any]:
    """Train (or go on training) the baseline up to its steps; the run's summary."""
    import numpy as np

    # deferred: JAX, Flax and Craftax load only when the command runs (not for --help)
    from codesharp.sharp.certified import certify_trusted
    from codesharp.sharp.rewards import BASELINE_GOAL_CODE, BASELINE_GOAL_NAME
    from codesharp_learner.embed import DIM
    from codesharp_learner.learner import Learner

    enable_persistent_cache()
    started = time.monotonic()
    run_dir, agent = settings.path, settings.agent
    total = config.ppo.total_updates
    with ArchiveClient(url, settings.token, **config.loop.archive_client()) as archive:
        run = archive.create_run(
            RunCreate(
                client_key=f"run/{run_dir.name}/{time.time_ns()}",
                name=agent,
                config={
                    "agent": agent,
                    "preset": config.preset,
                    "steps": settings.steps,
                    "config": config_dict(config),
                },
            )
        )
        learner = Learner(config, run_dir, settings.key, seed=settings.seed)
        try:
            restored = learner.restore()
            if restored is None:
                goal = certify_trusted(0, BASELINE_GOAL_NAME, BASELINE_GOAL_CODE, settings.key)
                learner.set_archive((goal,), np.zeros((1, DIM), np.float32))
            progress = _Progress(total, learner.updates, as_json, restored)
            try:
                last = learner.train(max(0, total - learner.updates), progress=progress)
            finally:
                progress.close()
            path = learner.save()
            archive.create_checkpoint(
                CheckpointCreate(
                    step=learner.env_steps, location=str(path), metadata={"updates": learner.updates, "agent": agent}
                )
            )
            summary = {
                "run_dir": str(run_dir),
                "agent": agent,
                "updates": learner.updates,
                "env_steps": learner.env_steps,
                "restored_from": restored,
                "episode_return": last.episode_return,
                "elapsed_s": round(time.monotonic() - started, 1),
            }
        finally:
            learner.close()
        archive.update_run(run.id, RunStatus.completed)
    return summary


class _Progress:
    """A bar over the updates with SPS and the mean return of the episodes that ended (or
    JSON ``trained`` events with ``--json``)."""

    def __init__(self, total: int, done: int, as_json: bool, restored: int | None):
        self.as_json, self.bar = as_json, None
        if as_json:
            print(json.dumps({"event": "started", "updates": total, "restored_from": restored}), flush=True)
        else:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=done, desc="updates", unit="update", dynamic_ncols=True)

    def __call__(self, summary: TrainingSummary) -> None:
        fields = ("updates", "env_steps", "sps", "loss", "entropy", "episode_return")
        event = {"event": "trained", **{name: getattr(summary, name) for name in fields}}
        if self.as_json:
            print(json.dumps(event), flush=True)
            return
        self.bar.n = summary.updates
        shown = {"sps": f"{summary.sps:.0f}"}
        if summary.episode_return is not None:
            shown["return"] = f"{summary.episode_return:.2f}"
        self.bar.set_postfix(shown, refresh=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _react_settings(args: argparse.Namespace) -> RunSettings:

    if args.fm != "openai":
        raise ConfigError(
            "the ReAct agent needs a foundation model that answers: use --fm openai with "
            "--fm-base-url URL and --fm-model NAME (any OpenAI-compatible server, e.g. vLLM); "
            "the offline FM only writes skills"
        )
    if not (args.fm_base_url and args.fm_model):
        raise ConfigError("--fm openai needs --fm-base-url URL and --fm-model NAME")
    if min(args.episodes, args.max_steps, args.token_budget, args.max_tokens) < 1:
        raise ConfigError("--episodes, --max-steps, --token-budget and --max-tokens must be at least 1")
    run_dir = Path(args.run_dir or Path("runs") / f"react-{time.strftime('%Y%m%d-%H%M%S')}").absolute()
    if is_run_dir(run_dir):
        raise ConfigError(
            f"{run_dir} holds a run already; pick another --run-dir (codesharp eval --run-dir plays it again)"
        )
    return RunSettings(
        run_dir=str(run_dir),
        agent=f"{REACT}{args.fm_model}",
        preset=args.preset,
        config_file=str(Path(args.config).absolute()) if args.config else None,
        seed=args.seed,
        benchmarks=args.benchmarks,
        episodes=args.episodes,
        max_steps=args.max_steps,
        token_budget=args.token_budget,
        render=args.render,
        db=f"sqlite:///{run_dir / 'archive.db'}",
        fm=FMSettings(
            backend="openai",
            base_url=args.fm_base_url.rstrip("/"),
            model=args.fm_model,
            max_tokens=args.max_tokens,
            seed=args.seed,
        ),
        key=secrets.token_hex(32),
        token=secrets.token_hex(24),
    )


def react_command(args: argparse.Namespace) -> int:

    try:
        settings = _react_settings(args)
        config = react_config(settings)
        benchmarks = select(args.benchmarks)
    except (ConfigError, UnknownBenchmark) as error:
        return _fail(str(error))
    write_settings(settings)
    try:
        summary = play_react(settings, config, benchmarks, args.seed, args.json)
    except ConfigError as error:
        return _fail(str(error))
    print(json.dumps(summary), flush=True)
    return 0
