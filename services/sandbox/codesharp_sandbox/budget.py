"""The cost budget of a sandbox check (:mod:`codesharp.sharp.cost`), measured once per machine.

The reference, the paper library's heaviest skill in each measure at a batch of ``rows``
transitions, is measured in a separate process on the CPU (the backend the check processes
compile on; this process may hold a GPU), about 10 s for the 72 skills (each compiled and
timed), and kept in a file
under ``~/.cache/codesharp/sandbox`` named by everything the figures depend on: the rows,
the library's code and the JAX, jaxlib and Craftax versions.
``python -m codesharp_sandbox.budget ROWS`` prints the reference as JSON.
"""

import hashlib
import json
import os
import subprocess
import sys
import time
from importlib.metadata import version

from codesharp.sharp.artifact import state_template
from codesharp.sharp.cost import CostBudget, EvaluationCost, library_cost
from codesharp.sharp.library import library_sources
from codesharp_sandbox import states

FORMAT = 2  # 2: transcendentals, program size and time beside XLA's figures


def _cache_path(rows: int) -> str:
    identity = json.dumps(
        [
            FORMAT,
            rows,
            version("jax"),
            version("jaxlib"),
            states.craftax_version(),
            [code for _, _, code in library_sources()],
        ]
    )
    digest = hashlib.sha256(identity.encode()).hexdigest()[:16]
    return os.path.join(states.DEFAULT_DIR, f"library-cost-{rows}-{digest}.json")


def reference(rows: int, timeout_s: float = 600) -> EvaluationCost:
    """The library's heaviest skill at ``rows`` transitions: from this machine's cache, or
    measured now (in a separate process) and cached."""
    path = _cache_path(rows)
    try:
        with open(path, encoding="utf-8") as file:
            return EvaluationCost(**json.load(file))
    except (OSError, ValueError, TypeError):
        pass
    print(
        f"codesharp sandbox: measuring the paper library's cost at {rows:,} transitions, once per machine "
        f"(about 10 s): {path}",
        file=sys.stderr,
        flush=True,
    )
    started = time.perf_counter()
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    done = subprocess.run(
        [sys.executable, "-m", "codesharp_sandbox.budget", str(rows)],
        timeout=timeout_s,
        env=env,
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        raise RuntimeError(
            f"measuring the library's cost failed (status {done.returncode}): {done.stderr.strip()[-2000:]}"
        )
    cost = EvaluationCost(**json.loads(done.stdout.strip().splitlines()[-1]))
    os.makedirs(os.path.dirname(path), exist_ok=True)
    partial = f"{path}.{os.getpid()}.tmp"
    with open(partial, "w", encoding="utf-8") as file:
        json.dump(cost.as_dict(), file)
    os.replace(partial, path)
    print(
        f"codesharp sandbox: library cost measured in {time.perf_counter() - started:.0f} s",
        file=sys.stderr,
        flush=True,
    )
    return cost


def budget(rows: int, factor: float) -> CostBudget:
    """``factor`` times the library's heaviest skill, at ``rows`` transitions."""
    return CostBudget(rows, factor, reference(rows))


def _measure(rows: int) -> EvaluationCost:

    return library_cost(rows, state_template())


if __name__ == "__main__":  # python -m codesharp_sandbox.budget ROWS
    print(json.dumps(_measure(int(sys.argv[1])).as_dict()))
