"""``codesharp bench sharp``: the cost of the SHARP wrapper against raw Craftax.

In one process: the raw Craftax step (symbolic observation, no resets) and the full SHARP
environment step (every skill evaluated, rewards, traversal, target sampling, optimistic
resets) over a K-skill archive of realistic skills, each rolled out for T steps over N
environments with random actions inside one jitted ``lax.scan``. The skills enter as the
sandbox's artifacts do (exported once, then loaded for every build). Compile times (trace,
lowering and XLA compile) are measured with the persistent compilation cache off (with
``--compile-cache``, through it: what a warm run pays), the fastest of ``--repeats`` fresh
builds; ``export_s_per_skill`` is the export's cost. The last line printed is JSON.
"""

import argparse
import json
import time

from codesharp.cli_options import add_json_option
from codesharp.config import SharpEnvConfig
from codesharp.jax_cache import add_compile_cache_option, enable_persistent_cache
from codesharp.sharp.synthetic import synthetic_archive


def register(subparsers) -> None:
    bench = subparsers.add_parser("sharp", help="raw Craftax step vs the SHARP environment step")
    bench.add_argument("--skills", type=int, default=100, help="archive size K")
    bench.add_argument("--envs", type=int, default=256, help="environments N")
    bench.add_argument("--steps", type=int, default=128, help="steps T per timed rollout")
    bench.add_argument(
        "--repeats", type=int, default=3, help="compiles and timed rollouts of each program (the fastest is kept)"
    )
    add_json_option(bench)
    add_compile_cache_option(bench)
    bench.set_defaults(func=bench_command)


def _timed_compile(fn, *args):
    start = time.perf_counter()
    compiled = fn.lower(*args).compile()
    return compiled, time.perf_counter() - start


def _best_sps(compiled, make_args, steps: int, envs: int, repeats: int) -> float:
    import jax

    jax.block_until_ready(compiled(*make_args(0)))  # warm-up
    best = float("inf")
    for i in range(repeats):
        args = make_args(i + 1)
        start = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - start)
    return steps * envs / best


def _exported(skills: int) -> tuple[list, float]:
    """The K-skill archive's artifacts ``[(index, name, artifact)]`` and the seconds
    exporting them took (what the sandbox adds per accepted skill)."""
    # deferred: JAX, Flax and Craftax load only when the command runs (not for --help)
    from codesharp.sharp.artifact import export_trusted, state_template

    template = state_template()
    start = time.perf_counter()
    artifacts = [(index, spec.name, export_trusted(code, template)) for index, spec, code in synthetic_archive(skills)]
    return artifacts, time.perf_counter() - start


def _rollouts(artifacts: list, envs: int, steps: int):
    """A freshly compiled archive of ``artifacts`` and fresh (unjitted) rollouts over it:
    (raw rollout, wrapped rollout, SHARP environment). Fresh objects every call, so no
    trace cached by an earlier call is reused and each compile is measured whole."""
    import jax
    import jax.numpy as jnp

    # deferred: JAX, Flax and Craftax load only when the command runs (not for --help)
    from codesharp.sharp.artifact import load_artifact, state_template
    from codesharp.sharp.compiler import LoadedSkill, compile_archive
    from codesharp.sharp.wrapper import SharpEnv

    template = state_template()
    loaded = [LoadedSkill(index, name, load_artifact(artifact, template)) for index, name, artifact in artifacts]
    sharp = SharpEnv(compile_archive(loaded), SharpEnvConfig(num_envs=envs))
    num_actions = sharp.num_actions
    rho = jnp.full(sharp.num_skills, 0.3)

    def random_actions(key):
        return jax.random.randint(key, (envs,), 0, num_actions)

    def raw_rollout(states, rng):
        def body(states, key):
            k_act, k_env = jax.random.split(key)
            states = jax.vmap(sharp._craftax_step)(jax.random.split(k_env, envs), states, random_actions(k_act))
            return states, jax.vmap(sharp.env.get_obs)(states).sum()

        return jax.lax.scan(body, states, jax.random.split(rng, steps))

    def wrapped_rollout(state, rng):
        def body(state, key):
            k_act, k_env = jax.random.split(key)
            state, ts = sharp.step(k_env, state, random_actions(k_act), rho)
            return state, ts.reward.sum() + ts.obs.sum()

        return jax.lax.scan(body, state, jax.random.split(rng, steps))

    return raw_rollout, wrapped_rollout, sharp


def measure(skills: int, envs: int, steps: int, repeats: int, compile_cache: bool = False) -> dict:
    """Both rollouts built and compiled ``repeats`` times (fastest compile of each kept,
    as for throughput: this machine's timings are noisy), then timed."""
    import jax

    if compile_cache:
        enable_persistent_cache()
    jax.config.update("jax_enable_compilation_cache", compile_cache)
    raw_compile_s = wrapped_compile_s = float("inf")
    artifacts, export_s = _exported(skills)
    for repeat in range(max(1, repeats)):
        raw_rollout, wrapped_rollout, sharp = _rollouts(artifacts, envs, steps)
        if repeat == 0:  # every build is of the same archive: one set of start states serves all
            wrapped_state, _ = jax.jit(sharp.reset)(jax.random.PRNGKey(0))
            raw_states = wrapped_state.env_state
        raw_compiled, seconds = _timed_compile(jax.jit(raw_rollout), raw_states, jax.random.PRNGKey(1))
        raw_compile_s = min(raw_compile_s, seconds)
        wrapped_compiled, seconds = _timed_compile(jax.jit(wrapped_rollout), wrapped_state, jax.random.PRNGKey(1))
        wrapped_compile_s = min(wrapped_compile_s, seconds)
    raw_sps = _best_sps(raw_compiled, lambda i: (raw_states, jax.random.PRNGKey(10 + i)), steps, envs, repeats)
    wrapped_sps = _best_sps(
        wrapped_compiled, lambda i: (wrapped_state, jax.random.PRNGKey(10 + i)), steps, envs, repeats
    )
    return {
        "raw_sps": round(raw_sps, 1),
        "wrapped_sps": round(wrapped_sps, 1),
        "ratio": round(wrapped_sps / raw_sps, 3),
        "raw_compile_s": round(raw_compile_s, 2),
        "wrapped_compile_s": round(wrapped_compile_s, 2),
        "compile_ratio": round(wrapped_compile_s / raw_compile_s, 3),
        "export_s_per_skill": round(export_s / skills, 3),
        "skills": sharp.num_skills,
        "max_conditions": sharp.program.max_conditions,
        "envs": envs,
        "steps": steps,
        "repeats": repeats,
        "compile_cache": compile_cache,
        "backend": jax.default_backend(),
    }


def bench_command(args: argparse.Namespace) -> int:
    result = measure(args.skills, args.envs, args.steps, args.repeats, args.compile_cache)
    if not args.json:
        print(
            f"SHARP bench K={result['skills']} N={result['envs']}: raw {result['raw_sps']} SPS, "
            f"wrapped {result['wrapped_sps']} SPS (ratio {result['ratio']}); compile raw "
            f"{result['raw_compile_s']} s, wrapped {result['wrapped_compile_s']} s"
        )
    print(json.dumps(result))
    return 0
