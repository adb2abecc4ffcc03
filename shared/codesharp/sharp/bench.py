"""``codesharp bench sharp``: the cost of the SHARP wrapper against raw Craftax.

In one process: the raw Craftax step (symbolic observation, no resets) and the full SHARP
environment step (every skill evaluated, rewards, traversal, target sampling, optimistic
resets) over a K-skill archive of realistic skills, each rolled out for T steps over N
environments with random actions inside one jitted ``lax.scan``. Compile times are
measured with the persistent compilation cache off. The last line printed is JSON.
"""

import argparse
import json
import time

from codesharp.sharp.library import synthetic_archive


def register(subparsers) -> None:
    bench = subparsers.add_parser("sharp", help="raw Craftax step vs the SHARP environment step")
    bench.add_argument("--skills", type=int, default=100, help="archive size K")
    bench.add_argument("--envs", type=int, default=256, help="environments N")
    bench.add_argument("--steps", type=int, default=128, help="steps T per timed rollout")
    bench.add_argument("--repeats", type=int, default=3, help="timed rollouts (the best is kept)")
    bench.add_argument("--json", action="store_true", help="print only the JSON summary")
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


def measure(skills: int, envs: int, steps: int, repeats: int) -> dict:
    import jax
    import jax.numpy as jnp

    from codesharp.config import SharpEnvConfig
    from codesharp.sharp.compiler import compile_archive
    from codesharp.sharp.skill import LoadedSkill, load_trusted_skill
    from codesharp.sharp.wrapper import SharpEnv, sample_state

    jax.config.update("jax_enable_compilation_cache", False)
    sources = synthetic_archive(skills)
    loaded = [LoadedSkill(index, spec.name, load_trusted_skill(code)) for index, spec, code in sources]
    program = compile_archive(loaded, sample_state())
    sharp = SharpEnv(program, SharpEnvConfig(num_envs=envs))
    num_actions = sharp.num_actions

    def raw_rollout(states, rng):
        def body(states, key):
            k_act, k_env = jax.random.split(key)
            actions = jax.random.randint(k_act, (envs,), 0, num_actions)
            states = jax.vmap(sharp._craftax_step)(jax.random.split(k_env, envs), states, actions)
            obs = jax.vmap(sharp.env.get_obs)(states)
            return states, obs.sum()
        return jax.lax.scan(body, states, jax.random.split(rng, steps))

    rho = jnp.full(program.num_skills, 0.3)

    def wrapped_rollout(state, rng):
        def body(state, key):
            k_act, k_env = jax.random.split(key)
            actions = jax.random.randint(k_act, (envs,), 0, num_actions)
            state, ts = sharp.step(k_env, state, actions, rho)
            return state, ts.reward.sum() + ts.obs.sum()
        return jax.lax.scan(body, state, jax.random.split(rng, steps))

    wrapped_state, _ = jax.jit(sharp.reset)(jax.random.PRNGKey(0))
    raw_states = wrapped_state.env_state
    raw_jit, wrapped_jit = jax.jit(raw_rollout), jax.jit(wrapped_rollout)
    raw_compiled, raw_compile_s = _timed_compile(raw_jit, raw_states, jax.random.PRNGKey(1))
    wrapped_compiled, wrapped_compile_s = _timed_compile(wrapped_jit, wrapped_state, jax.random.PRNGKey(1))
    raw_sps = _best_sps(raw_compiled, lambda i: (raw_states, jax.random.PRNGKey(10 + i)), steps, envs, repeats)
    wrapped_sps = _best_sps(wrapped_compiled, lambda i: (wrapped_state, jax.random.PRNGKey(10 + i)), steps, envs, repeats)
    return {
        "raw_sps": round(raw_sps, 1),
        "wrapped_sps": round(wrapped_sps, 1),
        "ratio": round(wrapped_sps / raw_sps, 3),
        "raw_compile_s": round(raw_compile_s, 2),
        "wrapped_compile_s": round(wrapped_compile_s, 2),
        "compile_ratio": round(wrapped_compile_s / raw_compile_s, 3),
        "skills": program.num_skills,
        "max_conditions": program.max_conditions,
        "envs": envs,
        "steps": steps,
        "backend": jax.default_backend(),
    }


def bench_command(args: argparse.Namespace) -> int:
    result = measure(args.skills, args.envs, args.steps, args.repeats)
    if not args.json:
        print(
            f"SHARP bench K={result['skills']} N={result['envs']}: raw {result['raw_sps']} SPS, "
            f"wrapped {result['wrapped_sps']} SPS (ratio {result['ratio']}); compile raw "
            f"{result['raw_compile_s']} s, wrapped {result['wrapped_compile_s']} s"
        )
    print(json.dumps(result))
    return 0
