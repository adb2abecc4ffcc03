"""``codesharp ablate``: the paper's ablations (Appendix E, Table 9, Figure 6) on a run's archive.

Each variant trains a fresh agent on the run's own archive replayed in the order it was
discovered (:class:`~codesharp_orchestrator.history.ArchiveHistory`): the ``--steps`` are
spread evenly over the run's iterations, and at iteration t the agent trains on the skills
accepted up to t, each with its elite as of t, and a version starts at the success rate
the run measured when it joined (its learnability test after training, or the zero-shot
comparison that made a mutation the elite), as in the run itself. No FM is called for
training. The variants are the environment's three switches:

- ``full``: CODE-SHARP (open-ended training, adaptive reward scaling, opportunistic sampling);
- ``no-os``: targets sampled uniformly from the archive, rewards still scaled;
- ``no-sr-os``: open-ended, no reward scaling, uniform targets;
- ``no-oe-sr-os``: episodic (an episode ends with its uniformly drawn target's success or
  ``env.target_timeout`` steps), no scaling.

Every agent is then evaluated with the same solver code per benchmark (planned once, by
the run's FM, over the final archive with the full agent's success rates, and certified
once), on the same worlds. Records go to the run's archive as agent ``ablation:<variant>``;
each variant's checkpoints and TensorBoard logs to ``RUN_DIR/ablations/<variant>/``. A
second ``codesharp ablate`` with the same steps goes on from the variants' checkpoints.
"""

import argparse
import asyncio
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from codesharp.cli_options import add_json_option
from codesharp.clients.archive import AsyncArchiveClient
from codesharp.config import ConfigError, RunConfig
from codesharp.evaluation.benchmarks import SOLVER_NAME, UnknownBenchmark, select
from codesharp.fm.client import archive_recorder
from codesharp.fm.envdesc import environment_description
from codesharp.fm.roles import Roles
from codesharp.jax_cache import enable_persistent_cache
from codesharp.schemas.evaluations import ABLATION
from codesharp_orchestrator.commands.rundir import read_run_dir, run_config, served_archive

VARIANTS = {
    "full": {},
    "no-os": {"opportunistic_sampling": False},
    "no-sr-os": {"reward_scaling": False, "opportunistic_sampling": False},
    "no-oe-sr-os": {"open_ended": False, "reward_scaling": False, "opportunistic_sampling": False},
}


def register(subparsers) -> None:
    ab = subparsers.add_parser(
        "ablate",
        help="train and evaluate the paper's ablations on a run's archive",
        description="Appendix E: a fresh agent per variant on the run's archive in discovery "
        "order, each evaluated with the same solvers.",
    )
    ab.add_argument("--run-dir", required=True, help="the CODE-SHARP run whose archive is replayed")
    ab.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, of {','.join(VARIANTS)}")
    ab.add_argument("--steps", type=int, help="environment steps per variant (default: the run's own budget)")
    ab.add_argument("--benchmarks", help="comma-separated benchmarks (default: the four)")
    ab.add_argument("--episodes", type=int, help="episodes per benchmark (default: evaluation.episodes)")
    ab.add_argument("--max-steps", type=int, help="steps per episode (default: evaluation.max_steps)")
    ab.add_argument("--seed", type=int, default=0, help="seed of training and of the evaluation worlds")
    add_json_option(ab)
    ab.set_defaults(func=ablate_command)


def _fail(message: str) -> int:
    print(f"codesharp ablate: {message}", file=sys.stderr)
    return 2


def variant_config(config: RunConfig, variant: str, updates: int) -> RunConfig:
    """The run's configuration with ``variant``'s switches, its schedule over ``updates``."""
    return replace(config, env=replace(config.env, **VARIANTS[variant]), ppo=replace(config.ppo, total_updates=updates))


def schedule(updates: int, iterations: int) -> list[int]:
    """Updates of each iteration: ``updates`` spread evenly over ``iterations``."""
    return [updates * t // iterations - updates * (t - 1) // iterations for t in range(1, iterations + 1)]


def _variants(text: str) -> list[str]:
    chosen = [v.strip() for v in text.split(",") if v.strip()]
    unknown = [v for v in chosen if v not in VARIANTS]
    if unknown or not chosen:
        raise ConfigError(f"unknown variants {unknown or text!r}; choose among {','.join(VARIANTS)}")
    return list(dict.fromkeys(chosen))


def ablate_command(args: argparse.Namespace) -> int:

    try:
        settings = read_run_dir(args.run_dir)
        if settings.agent:
            raise ConfigError(
                f"{args.run_dir} holds the baseline {settings.agent}; ablations replay a CODE-SHARP run's archive"
            )
        variants, benchmarks = _variants(args.variants), select(args.benchmarks)
        evaluation = {
            k: v for k, v in {"episodes": args.episodes, "max_steps": args.max_steps}.items() if v is not None
        }
        if (args.steps is not None and args.steps < 1) or (evaluation and min(evaluation.values()) < 1):
            raise ConfigError("--steps, --episodes and --max-steps must be at least 1")
        config = run_config(settings)
        config = replace(config, evaluation=replace(config.evaluation, **evaluation))
        steps = args.steps or config.env_step_budget
    except (ConfigError, UnknownBenchmark) as error:
        return _fail(str(error))
    enable_persistent_cache()
    try:
        with served_archive(settings) as url:
            out = asyncio.run(
                _ablate(settings, config, variants, benchmarks, config.updates_for_steps(steps), args, url)
            )
    except ConfigError as error:
        return _fail(str(error))
    print(json.dumps({"run_dir": settings.run_dir, "steps": steps, **out}), flush=True)
    return 0


def train_variant(
    config: RunConfig, variant: str, history, updates: int, run_dir: Path, key: str, seed: int, progress=None
):
    """A fresh agent of ``variant`` trained for ``updates`` on the archive replayed in
    discovery order (going on from the variant's checkpoint when there is one); the learner."""
    # deferred: JAX, Flax and Craftax load only when the command runs (not for --help)
    from codesharp.sharp.certified import vet_archive
    from codesharp_learner.learner import Learner

    learner = Learner(variant_config(config, variant, updates), run_dir / "ablations" / variant, key, seed=seed)
    learner.restore()
    measured, done = history.measured(config.learner.zero_shot_episodes), 0
    for iteration, count in enumerate(schedule(updates, history.iterations), start=1):
        done += count
        if learner.updates >= done:
            continue
        skills, goals = history.archive_at(iteration)
        kept, _ = vet_archive(skills, key, learner.config.env.step_rows)
        learner.set_archive(kept, goals[[skills.index(k) for k in kept]], measured=measured)
        learner.train(done - learner.updates, progress=progress)
    learner.save()
    return learner


async def _ablate(settings, config, variants, benchmarks, updates: int, args, url: str) -> dict[str, Any]:
    # deferred: JAX, Flax and Craftax load only when the command runs (not for --help)
    from codesharp_learner.benchmark_episodes import min_health, run_benchmark, solver_index
    from codesharp_learner.embed import SkillEmbedder
    from codesharp_orchestrator.actors import fm_backend, prerequisite_graph
    from codesharp_orchestrator.benchmark_evaluation import (
        evaluation_record,
        plan_solver,
        planner_context,
        summary,
        table,
    )
    from codesharp_orchestrator.history import ArchiveHistory
    from codesharp_sandbox.runner import SandboxLimits, SandboxRunner

    run_dir, key = settings.path, settings.key
    show = (lambda text: None) if args.json else (lambda text: print(text, file=sys.stderr, flush=True))
    async with AsyncArchiveClient(url, settings.token, **config.loop.archive_client()) as archive:
        history = ArchiveHistory.of(await archive.export())
        agents = {}
        for variant in variants:
            show(f"{variant}: training {updates} updates over {history.iterations} iterations")
            learner = await asyncio.to_thread(train_variant, config, variant, history, updates, run_dir, key, args.seed)
            agents[variant] = (learner.snapshot(), learner.success_rates(), learner.env_steps)
            learner.close()
        reference, rho, _ = agents["full"] if "full" in agents else next(iter(agents.values()))
        context = await planner_context(archive, reference.skills, rho)
        index = solver_index((k.index for k in reference.skills), config.evaluation.solver_index)
        roles = Roles(
            fm_backend(settings.fm, str(run_dir), archive_recorder(archive)),
            environment_description(),
            repairs=config.loop.repairs,
        )
        goal = SkillEmbedder().embed([SOLVER_NAME])[0]
        graph = prerequisite_graph(context)
        out = {"variants": {v: {"benchmarks": {}} for v in variants}, "solvers": {}}
        with SandboxRunner(SandboxLimits(rows=config.certified_rows()), key=key, hidden=[str(run_dir)]) as sandbox:
            for benchmark in benchmarks:
                planned = await plan_solver(
                    roles,
                    benchmark,
                    context,
                    index,
                    lambda code: asyncio.to_thread(sandbox.check, code, graph),
                    f"ablate/{benchmark.name}",
                    backend=settings.fm.backend,
                )
                out["solvers"][benchmark.name] = planned.error or "ok"
                if not planned.ok:
                    show(f"{benchmark.name}: no solver: {planned.error}")
                    continue
                for variant, (agent, _, env_steps) in agents.items():
                    vconfig = variant_config(config, variant, updates)
                    result = await asyncio.to_thread(
                        run_benchmark, vconfig, key, agent, planned.solver(index), goal, benchmark, args.seed
                    )
                    out["variants"][variant]["benchmarks"].update(
                        summary({benchmark.name: result}, updates)["benchmarks"]
                    )
                    await archive.create_evaluation(
                        evaluation_record(
                            planned,
                            result,
                            checkpoint_step=updates,
                            env_step=env_steps,
                            seed=args.seed,
                            health_floor=min_health(vconfig),
                            skills=len(agent.skills),
                            agent=f"{ABLATION}{variant}",
                            client_key=f"ablate/{run_dir.name}/{variant}/{updates}/{benchmark.name}/{benchmark.digest}/"
                            f"{args.seed}/{result.episodes}/{result.max_steps}",
                        )
                    )
                    show(f"[{variant}] " + table(result, planned.coverage, planned.targets))
    return out
