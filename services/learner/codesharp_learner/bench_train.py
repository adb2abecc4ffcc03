"""``codesharp bench train``: how fast the learner runs and how well its update uses the
hardware, all measured in one process.

- ``env_sps``: the SHARP environment alone (random actions) over a demo-size archive of
  library skills; ``rollout_sps``: environment + policy inference (PPO's collection
  phase) in one program; ``host_rollout_sps``: the same rollout as the learner runs it, a
  host loop over the run's shared programs and the layout's evaluation
  (:class:`~codesharp_learner.programs.HostCollect`; its one read of the state's rebind
  flag per rollout is the only host transfer allowed there; ``host_rollout_minor_faults``:
  the process's minor page faults per such rollout, the mean of the timed ones); ``train_sps``: full updates
  (rollout + GAE + every PPO epoch and minibatch) in one program.
- ``update_flops_per_s``: FLOPs of one compiled PPO gradient step (a minibatch of whole
  rollouts: forward, backward, AdamW), from XLA's cost analysis, per second of its
  measured run time. (The step has no loops; XLA counts a loop body once, so a whole
  update's cost analysis would undercount.) ``matmul_flops_per_s``: a plain dense matmul
  of the same size as the network's largest (tokens x observation -> d_model), the best of
  this machine under either CPU threading of XLA (``matmul_threading``: measured in a fresh
  process each, single-threaded operations as the CLI sets them and XLA's default Eigen
  thread pool; ``matmul_flops_per_s_by_threading``), so the reference cannot fall with this
  process's flags; ``efficiency`` is the ratio. ``xla_flags``: this process's XLA flags.
- ``compile_s``: compiling the full update with the persistent cache off (the other
  programs use the cache; ``--compile-cache``: with it, as a warm run loads it). The timed
  loops call ahead-of-time compiled executables under ``jax.transfer_guard("disallow")``
  while counting XLA compilations: ``compiles_in_loop`` and the guard prove there is no
  recompilation and no host round trip inside the training loop.
- ``peak_mem_mb``: the process's peak resident memory (and the accelerator's, where JAX
  reports it).
"""

import argparse
import contextlib
import json
import os
import resource
import subprocess
import sys
import time

from codesharp.cli_options import add_json_option, add_preset_option
from codesharp.config import load_config
from codesharp.jax_cache import (
    CPU_THREADING_FLAGS,
    add_compile_cache_option,
    compilation_cache_off,
    enable_persistent_cache,
)
from codesharp.sharp.library import library_by_name

#: XLA's CPU threadings the matmul reference is measured under: the CLI's (no Eigen thread
#: pool, :data:`codesharp.jax_cache.CPU_THREADING_FLAGS`) and XLA's default.
THREADINGS = {"single": " ".join(CPU_THREADING_FLAGS), "eigen": ""}

BENCH_SKILLS = (
    "FindTree",
    "FindLake",
    "FindCow",
    "MineWood",
    "DrinkWater",
    "PlaceCraftingTable",
    "CraftWoodPickaxe",
    "FindStone",
    "MineStone",
    "CraftStonePickaxe",
)


def register(subparsers) -> None:
    bench = subparsers.add_parser("train", help="learner speed: env, rollout and training SPS, update FLOP/s")
    add_preset_option(bench)
    bench.add_argument("--envs", type=int, default=256, help="parallel environments (a multiple of minibatches)")
    bench.add_argument("--repeats", type=int, default=2, help="timed calls of each phase (the best is kept)")
    add_json_option(bench)
    add_compile_cache_option(bench)
    bench.set_defaults(func=bench_command)


class CompileCounter:
    """Counts XLA backend compilations while active."""

    EVENT = "/jax/core/compile/backend_compile_duration"

    def __init__(self):
        import jax

        self.count = 0
        self.active = False
        jax.monitoring.register_event_duration_secs_listener(self._on_event)

    def _on_event(self, event: str, _duration: float, **_kwargs) -> None:
        if self.active and event == self.EVENT:
            self.count += 1


def _best_time(fn, make_args, repeats: int, counter: CompileCounter, reads: bool = False, faults=None) -> float:
    """Best of ``repeats`` timed calls with every host transfer refused (``reads``: but
    device-to-host reads); each timed call's minor page faults are appended to ``faults``
    when it is a list."""
    import jax

    jax.block_until_ready(fn(*make_args()))  # warm-up
    best = float("inf")
    for _ in range(repeats):
        args = make_args()
        jax.block_until_ready(args)
        counter.active = True
        with jax.transfer_guard("disallow"), jax.transfer_guard_device_to_host("allow" if reads else "disallow"):
            start, faulted = time.perf_counter(), _minor_faults()
            jax.block_until_ready(fn(*args))
            best = min(best, time.perf_counter() - start)
        if faults is not None:
            faults.append(_minor_faults() - faulted)
        counter.active = False
    return best


def _minor_faults() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def _compiled(fn, *args, cached: bool = True):
    """AOT-compile ``fn``; ``cached=False`` bypasses the persistent cache (to time it)."""
    import jax

    with contextlib.nullcontext() if cached else compilation_cache_off():
        start = time.perf_counter()
        compiled = jax.jit(fn).lower(*args).compile()
        elapsed = time.perf_counter() - start
    return compiled, elapsed


def measure(preset: str, envs: int, repeats: int, compile_cache: bool = False) -> dict:
    """The training benchmark's figures for ``preset`` at ``envs`` environments: environment
    steps per second alone, in the scanned rollout, in the learner's host loop and in
    full training updates, the fastest of ``repeats`` after compiling (``compile_cache``:
    through the persistent cache), with the compile times."""
    import dataclasses

    import jax
    import jax.numpy as jnp
    import numpy as np

    # deferred: JAX, Flax and Craftax load only when the command runs (not for --help)
    from codesharp.sharp.acceptance import new_key
    from codesharp.sharp.certified import certified_library, compile_certified
    from codesharp.sharp.wrapper import SharpEnv
    from codesharp_learner.ppo import Minibatch, make_train
    from codesharp_learner.programs import ArchivePrograms, Layout

    enable_persistent_cache()
    counter = CompileCounter()
    config = load_config(preset)
    config = dataclasses.replace(config, env=dataclasses.replace(config.env, num_envs=envs))
    key = new_key()
    specs = [library_by_name()[n] for n in BENCH_SKILLS]
    skills = certified_library(specs, key)
    program = compile_certified(skills, key, config.env.step_rows)
    env = SharpEnv(program, config.env)
    goals = np.random.default_rng(0).normal(size=(len(skills), 384)).astype(np.float32)
    fns = make_train(config.network, config.ppo, env, goals.shape[1], config.schedule_updates())
    ppo, steps = config.ppo, config.ppo.rollout
    state = fns.init(jax.random.PRNGKey(0), program.tables(), env.mode(), goals)
    state, _ = jax.jit(fns.collect)(state)  # rebound: conditions and targets of the fresh worlds
    fresh = lambda: (jax.tree.map(jnp.copy, state),)  # noqa: E731

    def env_only(state):
        def body(carry, key):
            key_action, key_step = jax.random.split(key)
            actions = jax.random.randint(key_action, (envs,), 0, env.num_actions)
            env_state, timestep = env.step(key_step, carry, actions, jnp.full((env.num_skills,), 0.5))
            return env_state, timestep.reward.sum()

        return jax.lax.scan(body, state.env_state, jax.random.split(state.rng, steps))

    env_fn, _ = _compiled(env_only, state)
    collect_fn, _ = _compiled(fns.collect, state)
    update_fn, compile_s = _compiled(fns.update, state, cached=compile_cache)
    env_sps = steps * envs / _best_time(env_fn, fresh, repeats, counter)
    rollout_sps = steps * envs / _best_time(collect_fn, fresh, repeats, counter)
    train_sps = steps * envs / _best_time(update_fn, fresh, repeats, counter)

    host = ArchivePrograms(config, key, Layout.of(skills, goals))
    host_state = host.fns.init(
        jax.random.PRNGKey(0), host.tables(host.program.default_selection()), host.env.mode(), host.layout.goal_array()
    )
    host_state, _ = host.collect(host_state)  # rebound, and every program compiled
    host_fresh = lambda: (jax.tree.map(jnp.copy, host_state),)  # noqa: E731
    # The rebind flag is read once per rollout (device to host); nothing else may transfer.
    host_faults = []
    host_sps = steps * envs / _best_time(host.collect, host_fresh, repeats, counter, reads=True, faults=host_faults)

    size = envs // ppo.minibatches
    rng = np.random.default_rng(1)
    features = env.obs_size + goals.shape[1]
    batch = Minibatch(
        inputs=jnp.asarray(rng.random((size, steps, features), np.float32)),
        starts=jnp.zeros((size, steps), bool),
        actions=jnp.asarray(rng.integers(0, env.num_actions, (size, steps)), jnp.int32),
        old_log_probs=jnp.full((size, steps), -np.log(env.num_actions), jnp.float32),
        old_values=jnp.zeros((size, steps)),
        advantages=jnp.asarray(rng.normal(size=(size, steps)), jnp.float32),
        returns=jnp.asarray(rng.normal(size=(size, steps)), jnp.float32),
    )
    memory, valid = state.memory[:, :size], state.memory_valid[:size]
    sgd_args = (state.params, state.opt_state, batch, memory, valid)
    sgd_fn, _ = _compiled(fns.sgd_step, *sgd_args)
    sgd_flops = float(sgd_fn.cost_analysis().get("flops", 0.0))
    sgd_s = _best_time(sgd_fn, lambda: sgd_args, max(repeats, 3), counter)

    by_threading = {
        name: _matmul_elsewhere(size * steps, features, config.network.d_model, max(repeats, 3), flags)
        for name, flags in THREADINGS.items()
    }
    threading = max(by_threading, key=by_threading.get)

    update_flops_per_s = sgd_flops / sgd_s
    matmul_flops_per_s = by_threading[threading]
    result = {
        "preset": preset,
        "envs": envs,
        "skills": len(skills),
        "rollout": steps,
        "device": jax.devices()[0].device_kind,
        "env_sps": round(env_sps, 1),
        "rollout_sps": round(rollout_sps, 1),
        "host_rollout_sps": round(host_sps, 1),
        "host_rollout_minor_faults": round(sum(host_faults) / len(host_faults)),
        "train_sps": round(train_sps, 1),
        "update_flops": sgd_flops,
        "update_s": round(sgd_s, 5),
        "update_flops_per_s": round(update_flops_per_s),
        "matmul_flops_per_s": round(matmul_flops_per_s),
        "matmul_threading": threading,
        "matmul_flops_per_s_by_threading": {name: round(rate) for name, rate in by_threading.items()},
        "efficiency": round(update_flops_per_s / matmul_flops_per_s, 3),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "compile_s": round(compile_s, 2),
        "compile_cache": compile_cache,
        "compiles_in_loop": counter.count,
        "transfer_guard": "disallow",
        "peak_mem_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }
    stats = jax.devices()[0].memory_stats() or {}
    if "peak_bytes_in_use" in stats:
        result["device_peak_mem_mb"] = round(stats["peak_bytes_in_use"] / 2**20, 1)
    return result


def matmul_rate(tokens: int, features: int, width: int, repeats: int) -> float:
    """FLOP/s of a [tokens, features] x [features, width] float32 matmul in this process
    (the best of ``repeats`` timed calls)."""
    import jax.numpy as jnp
    import numpy as np

    rng = np.random.default_rng(1)
    a = jnp.asarray(rng.random((tokens, features), np.float32))
    b = jnp.asarray(rng.random((features, width), np.float32))
    matmul_fn, _ = _compiled(jnp.matmul, a, b)
    return 2.0 * tokens * features * width / _best_time(matmul_fn, lambda: (a, b), repeats, CompileCounter())


def _matmul_elsewhere(tokens: int, features: int, width: int, repeats: int, xla_flags: str) -> float:
    """:func:`matmul_rate` in a fresh process whose XLA flags are ``xla_flags``."""
    done = subprocess.run(
        [sys.executable, "-m", "codesharp_learner.bench_train", str(tokens), str(features), str(width), str(repeats)],
        env={**os.environ, "XLA_FLAGS": xla_flags},
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    )
    return float(done.stdout.split()[-1])


def bench_command(args: argparse.Namespace) -> int:
    result = measure(args.preset, args.envs, args.repeats, args.compile_cache)
    if not args.json:
        print(
            f"train bench ({args.preset}, {args.envs} envs): env {result['env_sps']} SPS, rollout "
            f"{result['rollout_sps']} SPS (host loop {result['host_rollout_sps']}), train {result['train_sps']} SPS; "
            f"update efficiency {result['efficiency']}"
        )
    print(json.dumps(result))
    return 0


if __name__ == "__main__":  # python -m codesharp_learner.bench_train TOKENS FEATURES WIDTH REPEATS: the matmul's FLOP/s
    print(matmul_rate(*map(int, sys.argv[1:5])))
