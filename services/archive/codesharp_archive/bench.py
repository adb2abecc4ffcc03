"""``codesharp bench archive``: read throughput and latency of a live archive server.

Starts ``codesharp archive serve`` as its own process on loopback, fills it with
``--skills`` skills of ``--versions`` versions each (prerequisite chains like a real
archive), then for ``--seconds`` runs ``--readers`` concurrent readers of
``GET /v1/skills`` while one writer adds versions at ``--write-rate`` per second. The last
line printed is the JSON summary.
"""

import argparse
import asyncio
import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import time

import aiohttp
import httpx

from codesharp.cli_options import add_json_option
from codesharp.clients.archive import ArchiveClient
from codesharp.clients.signing import SIGNATURE_HEADER, signature, signing_key
from codesharp.schemas import archive as s

SKILL_CODE = """class Skill:
    def __init__(self):
        self.parent_skill_index = {index}
        self.assigned_reward = 1.0
        self.cond_fns = ({conds})
        self.prereq_fns = ({prereqs})

    def _finalize(self, prev, cur):
        success = cur.inventory.wood >= {threshold}
        reward = jnp.where(success, self.assigned_reward, 0.0)
        return self.parent_skill_index, reward, success
"""


def register(subparsers) -> None:
    bench = subparsers.add_parser("archive", help="REST read throughput of a live archive server")
    bench.add_argument("--db", required=True, help="database URL the server under test uses")
    bench.add_argument("--skills", type=int, default=100, help="skills the archive is filled with")
    bench.add_argument("--versions", type=int, default=5, help="versions per skill")
    bench.add_argument("--readers", type=int, default=8, help="concurrent readers")
    bench.add_argument("--seconds", type=float, default=10.0, help="measured duration")
    bench.add_argument("--write-rate", type=float, default=10.0, help="versions added per second")
    bench.add_argument("--workers", type=int, default=2, help="server processes")
    add_json_option(bench)
    bench.set_defaults(func=bench_command)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _start_server(db: str, port: int, token: str, workers: int) -> subprocess.Popen:
    command = [
        sys.executable,
        "-m",
        "codesharp.cli",
        "archive",
        "serve",
        "--db",
        db,
        "--port",
        str(port),
        "--workers",
        str(workers),
    ]
    env = dict(os.environ, CODESHARP_ARCHIVE_TOKEN=token)
    return subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)


def _wait_ready(base: str, server: subprocess.Popen, deadline_s: float = 120.0) -> None:
    deadline = time.monotonic() + deadline_s
    while time.monotonic() < deadline:
        if server.poll() is not None:
            raise RuntimeError(f"archive server exited: {server.stderr.read().decode()[-2000:]}")
        try:
            if httpx.get(base + "/readyz", timeout=2.0).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    raise RuntimeError("archive server did not become ready")


def _version(index: int, number: int, prerequisites: list[str]) -> s.VersionCreate:
    conds = "".join(f"\n            lambda states: self._c{i}(*states)," for i in range(len(prerequisites)))
    prereqs = "".join(f"\n            lambda states: ({i}, 0.0, False)," for i in range(len(prerequisites)))
    return s.VersionCreate(
        code=SKILL_CODE.format(index=index, conds=conds, prereqs=prereqs, threshold=number),
        success_condition=f"cur.inventory.wood >= {number}",
        conditions=[
            s.ConditionCreate(condition=f"cur.inventory.wood >= {k}", prerequisite=p)
            for k, p in enumerate(prerequisites)
        ],
        origin=s.SkillOrigin.seed if number == 1 else s.SkillOrigin.proposal,
    )


def populate(client: ArchiveClient, tag: str, skills: int, versions: int) -> list[str]:
    """Skills with chained prerequisites (each on up to two earlier ones) and versions."""
    names: list[str] = []
    for i in range(skills):
        name = f"Bench{tag}S{i}"
        prerequisites = names[max(0, i - 2) : i]
        created = client.create_skill(
            s.SkillCreate(
                name=name,
                category="Crafting",
                description=f"benchmark skill {i}",
                version=_version(i, 1, prerequisites),
            )
        )
        for number in range(2, versions + 1):
            client.add_version(name, _version(created.index, number, prerequisites))
        names.append(name)
    return names


async def _reader(http: aiohttp.ClientSession, stop: float, latencies: list[float], errors: list[str]) -> None:
    while time.monotonic() < stop:
        start = time.perf_counter()
        try:
            async with http.get("/v1/skills") as response:
                await response.read()
                if response.status != 200:
                    errors.append(f"HTTP {response.status}")
                    continue
            latencies.append(time.perf_counter() - start)
        except (TimeoutError, aiohttp.ClientError) as error:
            errors.append(type(error).__name__)


async def _writer(
    http: aiohttp.ClientSession,
    key: bytes,
    names: list[str],
    rate: float,
    stop: float,
    latencies: list[float],
    counts: dict[str, int],
) -> None:
    """Signed writes, as the run's own client sends them, one every ``1 / rate`` seconds
    (or right after the previous one, when that took longer)."""
    number = 1000
    while (start := time.monotonic()) < stop:
        number += 1
        path = f"/v1/skills/{names[number % len(names)]}/versions"
        body = _version(0, number, []).model_dump_json().encode()
        headers = {"Content-Type": "application/json", SIGNATURE_HEADER: signature(key, "POST", path.encode(), body)}
        try:
            async with http.post(path, data=body, headers=headers) as response:
                await response.read()
                ok = response.status in (200, 201)
                counts["writes" if ok else "write_errors"] += 1
                if ok:
                    latencies.append(time.monotonic() - start)
        except (TimeoutError, aiohttp.ClientError):
            counts["write_errors"] += 1
        await asyncio.sleep(max(0.0, start + 1.0 / rate - time.monotonic()))


async def measure(base: str, token: str, names: list[str], readers: int, seconds: float, write_rate: float) -> dict:
    """Closed-loop readers plus one paced writer; aiohttp keeps the load generator light,
    which matters when it shares the machine's cores with the server."""
    latencies: list[float] = []
    write_latencies: list[float] = []
    errors: list[str] = []
    counts = {"writes": 0, "write_errors": 0}
    timeout = aiohttp.ClientTimeout(total=10.0)
    async with (
        aiohttp.ClientSession(base, timeout=timeout, connector=aiohttp.TCPConnector(limit=readers)) as http,
        aiohttp.ClientSession(base, timeout=timeout) as writer_http,
    ):
        async with http.get("/v1/skills") as warm_up:
            await warm_up.read()
        start = time.monotonic()
        stop = start + seconds
        tasks = [_reader(http, stop, latencies, errors) for _ in range(readers)]
        if write_rate > 0:
            tasks.append(_writer(writer_http, signing_key(token), names, write_rate, stop, write_latencies, counts))
        await asyncio.gather(*tasks)
        elapsed = time.monotonic() - start
    return {
        "rps": round(len(latencies) / elapsed, 1),
        "p50_ms": _percentile_ms(latencies, 0.50),
        "p99_ms": _percentile_ms(latencies, 0.99),
        "errors": len(errors),
        "requests": len(latencies),
        "writes": counts["writes"],
        "write_p50_ms": _percentile_ms(write_latencies, 0.50),
        "write_p99_ms": _percentile_ms(write_latencies, 0.99),
        "write_errors": counts["write_errors"],
        "seconds": round(elapsed, 2),
    }


def _percentile_ms(latencies: list[float], q: float) -> float | None:
    if not latencies:
        return None
    ordered = sorted(latencies)
    return round(1000 * ordered[min(len(ordered) - 1, int(q * len(ordered)))], 2)


def bench_command(args: argparse.Namespace) -> int:
    token = secrets.token_hex(16)
    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    server = _start_server(args.db, port, token, args.workers)
    try:
        _wait_ready(base, server)
        with ArchiveClient(base, token) as client:
            names = populate(client, secrets.token_hex(3), args.skills, args.versions)
        result = asyncio.run(measure(base, token, names, args.readers, args.seconds, args.write_rate))
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)
    backend = args.db.split(":", 1)[0]
    result.update(
        endpoint="GET /v1/skills",
        db=backend,
        skills=args.skills,
        versions_per_skill=args.versions,
        readers=args.readers,
        write_rate=args.write_rate,
        server_workers=args.workers,
    )
    if not args.json:
        print(
            f"archive bench on {backend}: {result['rps']} req/s, p50 {result['p50_ms']} ms, p99 {result['p99_ms']} ms"
        )
    print(json.dumps(result))
    return 0
