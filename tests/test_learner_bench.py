"""``codesharp bench train`` at tiny scale: the contract keys, and its loop checks."""

import json
import subprocess
import sys

import pytest


def test_compile_counter_sees_compilations():
    import jax
    import jax.numpy as jnp

    from codesharp_learner.bench_train import CompileCounter

    counter = CompileCounter()
    counter.active = True
    jax.jit(lambda x: x * 3 + 1)(jnp.arange(7.0)).block_until_ready()
    counter.active = False
    assert counter.count >= 1


@pytest.mark.slow
@pytest.mark.timeout(1200)  # as long as the command itself may take
def test_bench_train_prints_the_contract_keys():
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "codesharp.cli",
            "bench",
            "train",
            "--preset",
            "demo",
            "--envs",
            "8",
            "--repeats",
            "1",
            "--compile-cache",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    figures = json.loads(result.stdout.strip().splitlines()[-1])
    assert {
        "env_sps",
        "rollout_sps",
        "host_rollout_sps",
        "host_rollout_minor_faults",
        "train_sps",
        "update_flops_per_s",
        "matmul_flops_per_s",
        "efficiency",
        "compile_s",
        "peak_mem_mb",
    } <= set(figures)
    assert figures["envs"] == 8 and figures["compiles_in_loop"] == 0
    assert isinstance(figures["host_rollout_minor_faults"], int) and figures["host_rollout_minor_faults"] >= 0
    # Figures only: their order (env > rollout > train) is a timing, and on a noisy 2-core machine with 8
    # environments and one repeat the policy's share is small enough for env and rollout to swap
    # (CI saw 825.7 vs 835.5).
    assert min(figures["env_sps"], figures["rollout_sps"], figures["host_rollout_sps"], figures["train_sps"]) > 0
    assert 0 < figures["efficiency"] and figures["update_flops_per_s"] > 0 and figures["compile_s"] > 0
    assert figures["compile_cache"] is True


@pytest.mark.slow
@pytest.mark.timeout(1200)  # as long as the command itself may take
def test_bench_eval_prints_episodes_per_second_and_compile_time():
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "codesharp.cli",
            "bench",
            "eval",
            "--episodes",
            "4",
            "--max-steps",
            "16",
            "--repeats",
            "1",
            "--compile-cache",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    figures = json.loads(result.stdout.strip().splitlines()[-1])
    assert figures["benchmark"] == "crafting" and figures["episodes"] == 4 and figures["max_steps"] == 16
    assert figures["episodes_per_s"] > 0 and figures["steps_per_s"] == pytest.approx(
        16 * figures["episodes_per_s"], rel=0.01
    )
    assert figures["compile_s"] > 0 and figures["compile_cache"] is True
