"""``codesharp bench sandbox``: throughput and memory of a warm Ray pool of sandbox workers.

Starts a local Ray with one CPU per worker, waits until every worker's child is warm,
then checks ``--checks`` typical skills (the library's, with one to four conditions) as
fast as the pool takes them. The last line printed is JSON.
"""

import argparse
import json
import os
import statistics
import time

from codesharp.cli_options import add_json_option
from codesharp.sharp.library import LIBRARY, library_sources


def register(subparsers) -> None:
    bench = subparsers.add_parser("sandbox", help="checks per minute of a warm sandbox worker pool")
    bench.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="pool size (one per core)")
    bench.add_argument("--checks", type=int, default=24, help="skills to check")
    bench.add_argument("--ray-address", help="join this Ray cluster instead of starting a local one")
    add_json_option(bench)
    bench.set_defaults(func=bench_command)


def measure(workers: int, checks: int, ray_address: str | None = None) -> dict:
    """The sandbox benchmark's figures: ``checks`` library skills checked through a pool of
    ``workers`` warm workers (on the Ray cluster at ``ray_address``, or a local one): checks
    per minute (per core too), median check and total times, the pool's warm-up time and
    each worker's memory."""
    import ray

    # deferred: the sandbox pool imports JAX and Craftax
    from codesharp_sandbox.pool import SandboxPool

    sources = [code for _, _, code in library_sources(LIBRARY)]
    requests = [(sources[i % len(sources)].replace("A SHARP skill", f"check {i}"), None) for i in range(checks)]
    if ray_address:
        ray.init(address=ray_address, log_to_driver=False)
    else:
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    try:
        pool = SandboxPool(workers)
        started = time.perf_counter()
        pool.wait_ready()
        warm_s = time.perf_counter() - started
        memory = pool.memory_mb()
        started = time.perf_counter()
        results = pool.check_many(requests)
        wall = time.perf_counter() - started
        pool.shutdown()
    finally:
        ray.shutdown()
    per_minute = checks / wall * 60
    cores = min(workers, os.cpu_count() or 1)
    return {
        "checks": checks,
        "accepted": sum(r.ok for r in results),
        "workers": workers,
        "cores": cores,
        "wall_s": round(wall, 2),
        "checks_per_min": round(per_minute, 1),
        "checks_per_min_per_core": round(per_minute / cores, 1),
        "check_p50_s": round(statistics.median(r.timings["check_s"] for r in results), 3),
        "total_p50_s": round(statistics.median(r.timings["total_s"] for r in results), 3),
        "pool_warm_s": round(warm_s, 2),
        "worker_rss_mb": round(max(m["worker"] for m in memory), 1),
        "child_rss_mb": round(max(m["child"] for m in memory), 1),
        "memory_per_worker_mb": round(max(m["worker"] + m["child"] for m in memory), 1),
    }


def bench_command(args: argparse.Namespace) -> int:
    result = measure(args.workers, args.checks, args.ray_address)
    if not args.json:
        print(
            f"sandbox pool of {result['workers']}: {result['checks_per_min']} checks/min "
            f"({result['checks_per_min_per_core']} per core), {result['memory_per_worker_mb']} MiB per worker"
        )
    print(json.dumps(result))
    return 0
