"""``codesharp bench eval``: the speed of a benchmark evaluation program.

One benchmark (default Crafting) over an archive of library skills, the offline planner's
``BenchmarkSolver`` as fixed target, the preset's network (freshly initialised; speed does
not depend on the weights): ``compile_s`` (trace + lower + XLA, persistent cache off
unless ``--compile-cache``),
``episodes_per_s`` and ``steps_per_s`` of the compiled program (best of ``--repeats``).
"""

import argparse
import asyncio
import json
import time

from codesharp.cli_options import add_json_option, add_preset_option
from codesharp.config import load_config
from codesharp.evaluation.benchmarks import SOLVER_NAME, select
from codesharp.fm.context import context_from_specs
from codesharp.fm.offline import OfflineBackend
from codesharp.fm.roles import Roles
from codesharp.jax_cache import add_compile_cache_option, enable_persistent_cache
from codesharp.sharp.library import library_by_name
from codesharp_learner.bench_train import BENCH_SKILLS


def register(subparsers) -> None:
    bench = subparsers.add_parser("eval", help="benchmark evaluation speed: episodes/s and compile time")
    add_preset_option(bench)
    bench.add_argument("--benchmark", default="crafting", help="navigation, crafting, dungeon or mines")
    bench.add_argument("--episodes", type=int, default=64, help="episodes, one vectorised program")
    bench.add_argument("--max-steps", type=int, default=1000, help="steps per episode")
    bench.add_argument("--repeats", type=int, default=2, help="timed runs (the best is kept)")
    add_json_option(bench)
    add_compile_cache_option(bench)
    bench.set_defaults(func=bench_command)


def _solver(benchmark, specs, key: str):
    # deferred: JAX, Flax and Craftax load only when the command runs (not for --help)
    from codesharp.sharp.certified import certify_trusted
    from codesharp_learner.benchmark_episodes import solver_index

    context = context_from_specs(specs)
    index = solver_index(context.indices().values())
    plan = asyncio.run(Roles(OfflineBackend(), "").plan(benchmark, context, index, "bench"))
    return certify_trusted(index, SOLVER_NAME, plan.code, key)


def measure(preset: str, name: str, episodes: int, max_steps: int, repeats: int, compile_cache: bool = False) -> dict:
    """The evaluation benchmark's figures for benchmark ``name`` on ``preset``'s agent:
    ``episodes`` episodes of at most ``max_steps`` steps, steps per second the fastest of
    ``repeats`` after compiling (``compile_cache``: through the persistent cache), with
    the compile times."""
    import jax
    import numpy as np
    from craftax.craftax_env import make_craftax_env_from_name

    # deferred: JAX, Flax and Craftax load only when the command runs (not for --help)
    from codesharp.sharp.acceptance import new_key
    from codesharp.sharp.certified import certified_library
    from codesharp.sharp.wrapper import ENV_NAME
    from codesharp_learner.bench_train import _compiled
    from codesharp_learner.benchmark_episodes import benchmark_program
    from codesharp_learner.network import ActorCritic, empty_memory

    enable_persistent_cache()
    (benchmark,) = select(name)
    config = load_config(preset)
    key = new_key()
    specs = [library_by_name()[n] for n in BENCH_SKILLS]
    skills = certified_library(specs, key)
    solver = _solver(benchmark, specs, key)
    rng = np.random.default_rng(0)
    goals, solver_goal = rng.normal(size=(len(skills), 384)).astype(np.float32), rng.normal(size=384).astype(np.float32)
    program = benchmark_program(config, key, skills, goals, solver, solver_goal, benchmark, episodes, max_steps)
    env = make_craftax_env_from_name(ENV_NAME, auto_reset=False)
    net = ActorCritic(config.network, env.num_actions)
    memory, valid = empty_memory(config.network, 1)
    obs_size = int(env.observation_space(env.default_params).shape[0])
    params = net.init(
        jax.random.PRNGKey(0), np.zeros((1, 1, obs_size + 384), np.float32), memory, valid, np.ones((1, 1), bool)
    )
    compiled, compile_s = _compiled(program, params, jax.random.PRNGKey(0), cached=compile_cache)
    best = float("inf")
    for repeat in range(repeats):
        start = time.perf_counter()
        reached = jax.block_until_ready(compiled(params, jax.random.PRNGKey(repeat)))
        best = min(best, time.perf_counter() - start)
    return {
        "preset": preset,
        "benchmark": benchmark.name,
        "episodes": episodes,
        "max_steps": max_steps,
        "skills": len(skills),
        "compile_s": round(compile_s, 2),
        "compile_cache": compile_cache,
        "run_s": round(best, 3),
        "episodes_per_s": round(episodes / best, 2),
        "steps_per_s": round(episodes * max_steps / best, 1),
        "milestones_reached": int((np.asarray(reached) >= 0).sum()),
        "device": jax.devices()[0].device_kind,
    }


def bench_command(args: argparse.Namespace) -> int:
    result = measure(args.preset, args.benchmark, args.episodes, args.max_steps, args.repeats, args.compile_cache)
    if not args.json:
        print(
            f"eval bench ({args.preset}, {args.benchmark}, {args.episodes} episodes x {args.max_steps} steps): "
            f"{result['episodes_per_s']} episodes/s, compile {result['compile_s']} s"
        )
    print(json.dumps(result))
    return 0
