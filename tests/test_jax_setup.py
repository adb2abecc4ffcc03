"""The XLA settings every JAX process of ours starts with."""

import os
import subprocess
import sys

from codesharp.jax_cache import CPU_THREADING_FLAGS, single_threaded_cpu_ops


def test_the_cpu_threading_flags_are_added_once_and_a_users_own_stand():
    environ = {}
    single_threaded_cpu_ops(environ)
    assert environ["XLA_FLAGS"].split() == list(CPU_THREADING_FLAGS)
    single_threaded_cpu_ops(environ)
    assert environ["XLA_FLAGS"].split() == list(CPU_THREADING_FLAGS)  # not twice
    environ = {"XLA_FLAGS": "--xla_dump_to=/tmp/x --xla_cpu_multi_thread_eigen=true"}
    single_threaded_cpu_ops(environ)
    assert environ["XLA_FLAGS"].split() == [
        "--xla_dump_to=/tmp/x",
        "--xla_cpu_multi_thread_eigen=true",
        "intra_op_parallelism_threads=1",
    ]


def test_xla_accepts_the_flags_and_the_cli_hands_them_to_its_children():
    """XLA aborts on a flag it does not know: a real backend starts with them, in a process
    whose environment the CLI's own entry point set up."""
    code = (
        "import os, sys; from codesharp.cli import main; sys.argv = ['codesharp', '--help']\n"
        "try:\n    main()\nexcept SystemExit:\n    pass\n"
        "import jax.numpy as jnp; print(float(jnp.arange(4.0).sum())); print(os.environ['XLA_FLAGS'])"
    )
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.strip().splitlines()
    assert lines[-2] == "6.0" and lines[-1].split() == list(CPU_THREADING_FLAGS)
