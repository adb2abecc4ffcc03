"""One sandbox check process: ``python -I -m codesharp_sandbox.child STATES LIMITS_JSON``.

The parent spawns it (a fresh interpreter, never a fork of a process holding JAX) with a
clean environment in an empty temporary directory. Before it reads any untrusted code it
isolates itself:

1. a new network namespace (only a downed loopback) via ``unshare(CLONE_NEWNET)``, or a
   new user + network namespace when unprivileged; recorded as ``isolation.network``;
2. imports JAX and Craftax, loads the batch of real states and runs one trusted skill
   through every check (so nothing needs loading after privileges are dropped);
3. when it runs as root, drops to ``nobody`` (uid/gid 65534, no supplementary groups);
4. resource limits: CPU seconds (counted from now), data segment (heap and anonymous
   mappings; an address-space limit would break XLA's reservations), file size, open
   files, processes (not enforced for root; unneeded as nothing can spawn), no core dumps.

Then it prints ``{"ready": ...}``, reads one request line ``{"code", "archive"}`` from
stdin, prints one result line of JSON and exits. Nothing else crosses the boundary.
"""

import ctypes
import json
import os
import resource
import sys

CLONE_NEWUSER = 0x10000000
CLONE_NEWNET = 0x40000000
NOBODY = 65534
MAX_REQUEST = 4 * 1024 * 1024


def _unshare(flags: int) -> bool:
    libc = ctypes.CDLL(None, use_errno=True)
    return libc.unshare(flags) == 0


def isolate_network() -> str:
    if _unshare(CLONE_NEWNET):
        return "netns"
    if _unshare(CLONE_NEWUSER | CLONE_NEWNET):
        return "userns+netns"
    return "none"


def drop_privileges() -> int:
    if os.geteuid() == 0:
        os.setgroups([])
        os.setgid(NOBODY)
        os.setuid(NOBODY)
    return os.geteuid()


def apply_limits(limits: dict) -> dict:
    mib = 1024 * 1024
    used = resource.getrusage(resource.RUSAGE_SELF)
    cpu = int(used.ru_utime + used.ru_stime) + int(limits["cpu_s"])
    table = {
        resource.RLIMIT_CPU: (cpu, cpu + 5),
        resource.RLIMIT_DATA: (limits["memory_mb"] * mib,) * 2,
        resource.RLIMIT_FSIZE: (limits["file_size_mb"] * mib,) * 2,
        resource.RLIMIT_NOFILE: (limits["open_files"],) * 2,
        resource.RLIMIT_NPROC: (limits["processes"],) * 2,
        resource.RLIMIT_CORE: (0, 0),
    }
    for which, value in table.items():
        resource.setrlimit(which, value)
    return {"cpu_s": limits["cpu_s"], "memory_mb": limits["memory_mb"], "file_size_mb": limits["file_size_mb"],
            "open_files": limits["open_files"], "processes": limits["processes"]}


def _warm_up(run_checks, batch) -> None:
    from codesharp.sharp.library import SEEDS

    result = run_checks(SEEDS[0].to_code(0, {}), None, batch)
    if not result["ok"]:
        raise RuntimeError(f"the sandbox cannot check a seed skill: {result['error']}")


def _write(message: dict) -> None:
    sys.stdout.write(json.dumps(message) + "\n")
    sys.stdout.flush()


def main() -> None:
    states_path, limits = sys.argv[1], json.loads(sys.argv[2])
    network = isolate_network()
    from codesharp_sandbox import states
    from codesharp_sandbox.checks import run_checks

    batch = states.load(states_path)
    _warm_up(run_checks, batch)
    uid = drop_privileges()
    applied = apply_limits(limits)
    isolation = {"network": network, "uid": uid, "rlimits": applied}
    _write({"ready": True, "isolation": isolation})
    request = json.loads(sys.stdin.buffer.readline(MAX_REQUEST) or b"{}")
    archive = request.get("archive")
    if archive is not None:
        archive = {int(k): [int(p) for p in v] for k, v in archive.items()}
    result = run_checks(request.get("code", ""), archive, batch)
    result["isolation"] = isolation
    _write(result)
    sys.stdout.flush()
    os._exit(0)


if __name__ == "__main__":
    main()
