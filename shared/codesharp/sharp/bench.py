"""``codesharp bench sharp``: the cost of the SHARP wrapper against raw Craftax.

In one process: the raw Craftax step (symbolic observation, no resets: ``raw_*``),
Craftax's own ``env.step`` (the same step with Craftax's reset of a finished episode, a
fresh world generated every step and selected where the episode ended: ``craftax_*``, the
program a PPO on Craftax compiles) and the full SHARP environment step (every skill
evaluated, rewards, traversal, target sampling, optimistic resets from a pool of fresh
worlds: ``wrapped_*``) over a K-skill archive of realistic skills, each rolled out for T
steps over N environments with random actions inside one jitted ``lax.scan``. The skills
enter as the sandbox's artifacts do (exported once, then loaded for every build).

Compile times (trace, lowering and XLA compile) are measured with the persistent
compilation cache off (with ``--compile-cache``, through it: what a warm run pays), the
fastest of ``--repeats`` fresh builds. ``compile_ratio`` is the wrapped program's against
the raw step's, ``craftax_compile_ratio`` against Craftax's own step. ``archive_compile_s``
is the archive's own program (every skill on a step's transitions and on the pool's
worlds), the only program a run compiles again when its archive changes;
``archive_compile_s_per_skill`` is what each skill adds to it: the slope between the K-skill
archive and its first K/10 skills (an archive closed under prerequisites). ``export_s_per_skill``
is the export's cost. The last line printed is JSON.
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


def _fresh_env(artifacts: list, envs: int):
    """A SHARP environment of ``envs`` environments over a freshly compiled archive of
    ``artifacts`` (loaded as the learner loads the sandbox's)."""
    # deferred: JAX, Flax and Craftax load only when the command runs (not for --help)
    from codesharp.sharp.artifact import load_artifact, state_template
    from codesharp.sharp.compiler import LoadedSkill, compile_archive
    from codesharp.sharp.wrapper import SharpEnv

    template = state_template()
    loaded = [LoadedSkill(index, name, load_artifact(artifact, template)) for index, name, artifact in artifacts]
    return SharpEnv(compile_archive(loaded), SharpEnvConfig(num_envs=envs))


def _rollouts(artifacts: list, envs: int, steps: int):
    """A freshly compiled archive of ``artifacts`` and fresh (unjitted) rollouts over it:
    (raw rollout, Craftax's own rollout, wrapped rollout, SHARP environment). Fresh objects
    every call, so no trace cached by an earlier call is reused and each compile is
    measured whole."""
    import jax
    import jax.numpy as jnp

    sharp = _fresh_env(artifacts, envs)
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

    def craftax_rollout(states, rng):
        def body(states, key):
            k_act, k_env = jax.random.split(key)
            step = jax.vmap(sharp.env.step, in_axes=(0, 0, 0, None))
            obs, states, reward, _done, _info = step(
                jax.random.split(k_env, envs), states, random_actions(k_act), sharp.params
            )
            return states, obs.sum() + reward.sum()

        return jax.lax.scan(body, states, jax.random.split(rng, steps))

    def wrapped_rollout(state, rng):
        def body(state, key):
            k_act, k_env = jax.random.split(key)
            state, ts = sharp.step(k_env, state, random_actions(k_act), rho)
            return state, ts.reward.sum() + ts.obs.sum()

        return jax.lax.scan(body, state, jax.random.split(rng, steps))

    return raw_rollout, craftax_rollout, wrapped_rollout, sharp


def _archive_compile_s(artifacts: list, envs: int, worlds) -> float:
    """Seconds compiling the archive's own program (:meth:`SharpEnv.evaluate_step`) of
    ``artifacts`` for ``envs`` environments, from a fresh build."""
    import jax

    sharp = _fresh_env(artifacts, envs)
    return _timed_compile(jax.jit(sharp.evaluate_step), worlds.env_state, worlds.env_state, worlds.pool.states)[1]


def measure(skills: int, envs: int, steps: int, repeats: int, compile_cache: bool = False) -> dict:
    """Both rollouts built and compiled ``repeats`` times (fastest compile of each kept,
    as for throughput: this machine's timings are noisy), then timed."""
    import jax

    if compile_cache:
        enable_persistent_cache()
    jax.config.update("jax_enable_compilation_cache", compile_cache)
    raw_compile_s = craftax_compile_s = wrapped_compile_s = archive_compile_s = few_compile_s = float("inf")
    artifacts, export_s = _exported(skills)
    few = max(1, skills // 10)
    for repeat in range(max(1, repeats)):
        raw_rollout, craftax_rollout, wrapped_rollout, sharp = _rollouts(artifacts, envs, steps)
        if repeat == 0:  # every build is of the same archive: one set of start states serves all
            wrapped_state, _ = jax.jit(sharp.reset)(jax.random.PRNGKey(0))
            raw_states = wrapped_state.env_state
        raw_compiled, seconds = _timed_compile(jax.jit(raw_rollout), raw_states, jax.random.PRNGKey(1))
        raw_compile_s = min(raw_compile_s, seconds)
        craftax_compiled, seconds = _timed_compile(jax.jit(craftax_rollout), raw_states, jax.random.PRNGKey(1))
        craftax_compile_s = min(craftax_compile_s, seconds)
        wrapped_compiled, seconds = _timed_compile(jax.jit(wrapped_rollout), wrapped_state, jax.random.PRNGKey(1))
        wrapped_compile_s = min(wrapped_compile_s, seconds)
        archive_compile_s = min(archive_compile_s, _archive_compile_s(artifacts, envs, wrapped_state))
        few_compile_s = min(few_compile_s, _archive_compile_s(artifacts[:few], envs, wrapped_state))
    raw_sps = _best_sps(raw_compiled, lambda i: (raw_states, jax.random.PRNGKey(10 + i)), steps, envs, repeats)
    craftax_sps = _best_sps(craftax_compiled, lambda i: (raw_states, jax.random.PRNGKey(10 + i)), steps, envs, repeats)
    wrapped_sps = _best_sps(
        wrapped_compiled, lambda i: (wrapped_state, jax.random.PRNGKey(10 + i)), steps, envs, repeats
    )
    per_skill = (archive_compile_s - few_compile_s) / (skills - few) if skills > few else archive_compile_s
    return {
        "raw_sps": round(raw_sps, 1),
        "wrapped_sps": round(wrapped_sps, 1),
        "ratio": round(wrapped_sps / raw_sps, 3),
        "raw_compile_s": round(raw_compile_s, 2),
        "wrapped_compile_s": round(wrapped_compile_s, 2),
        "compile_ratio": round(wrapped_compile_s / raw_compile_s, 3),
        "craftax_sps": round(craftax_sps, 1),
        "craftax_compile_s": round(craftax_compile_s, 2),
        "craftax_compile_ratio": round(wrapped_compile_s / craftax_compile_s, 3),
        "archive_compile_s": round(archive_compile_s, 2),
        "archive_compile_s_per_skill": round(per_skill, 4),
        "archive_compile_s_of_first": {"skills": few, "seconds": round(few_compile_s, 2)},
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
            f"{result['raw_compile_s']} s, Craftax's own step {result['craftax_compile_s']} s, wrapped "
            f"{result['wrapped_compile_s']} s; the archive's program {result['archive_compile_s']} s "
            f"({result['archive_compile_s_per_skill']} s per skill)"
        )
    print(json.dumps(result))
    return 0
