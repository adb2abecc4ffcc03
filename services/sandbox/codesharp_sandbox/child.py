"""One sandbox check process: ``python -I -m codesharp_sandbox.child STATES_FD LIMITS HIDDEN BUDGET``.

The parent spawns it (a fresh interpreter, never a fork of a process holding JAX) with a
clean environment in an empty temporary directory, the batch of states as an open file
descriptor, a JSON list of directories it must not see and the cost budget
(:class:`codesharp.sharp.cost.CostBudget`, as JSON). Before it reads any untrusted
code it isolates itself:

1. still single-threaded, new network and mount namespaces (``unshare``; when
   unprivileged, inside a new user namespace that maps only its own uid), recorded as
   ``isolation.network``; every directory in HIDDEN (the run directory, the compile cache,
   Ray's session and token directories) is covered by an empty read-only tmpfs and checked
   to look empty, recorded as ``isolation.hidden``; an unprivileged child then drops every
   capability the user namespace gave it, so it cannot uncover them;
2. imports JAX and Craftax, loads the batch of real states and runs one trusted skill
   through every check (so nothing needs loading after privileges are dropped);
3. when it runs as root, drops to ``nobody`` (uid/gid 65534, no supplementary groups);
4. resource limits: CPU seconds (counted from now), data segment (heap and anonymous
   mappings; an address-space limit would break XLA's reservations), file size, open
   files, processes (not enforced for root; unneeded as nothing can spawn), no core dumps.

Then it prints ``{"ready": ...}`` (with ``isolation.capabilities``, its effective
capability mask), reads one request line ``{"code", "archive"}`` from stdin, prints one
result line of JSON and exits. Nothing else crosses the boundary.
"""

import ctypes
import json
import os
import resource
import sys

CLONE_NEWNS = 0x00020000
CLONE_NEWUSER = 0x10000000
CLONE_NEWNET = 0x40000000
MS_RDONLY, MS_NOSUID, MS_NODEV, MS_NOEXEC, MS_REC, MS_PRIVATE = 1, 2, 4, 8, 1 << 14, 1 << 18
PR_SET_NO_NEW_PRIVS = 38
LINUX_CAPABILITY_VERSION_3 = 0x20080522
NOBODY = 65534
MAX_REQUEST = 4 * 1024 * 1024

_libc = ctypes.CDLL(None, use_errno=True)


def _unshare(flags: int) -> bool:
    return _libc.unshare(flags) == 0


def _map_own_ids(uid: int, gid: int) -> None:
    """In a fresh user namespace: the process keeps its own uid and gid, and nothing else."""
    for name, line in (("setgroups", "deny"), ("uid_map", f"{uid} {uid} 1"), ("gid_map", f"{gid} {gid} 1")):
        with open(f"/proc/self/{name}", "w") as file:
            file.write(line)


def _hide(paths: list[str]) -> list[str]:
    """Cover each directory with an empty read-only tmpfs; the ones that now look empty."""
    if _libc.mount(None, b"/", None, MS_REC | MS_PRIVATE, None) != 0:
        return []  # mounts would propagate back to the host: cover nothing
    hidden = []
    for path in paths:
        flags = MS_RDONLY | MS_NOSUID | MS_NODEV | MS_NOEXEC
        if _libc.mount(b"codesharp-hidden", path.encode(), b"tmpfs", flags, b"size=4k,mode=0") != 0:
            continue
        try:
            if not os.listdir(path):
                hidden.append(path)
        except OSError:
            hidden.append(path)  # not even listable: hidden as well
    return hidden


class _CapHeader(ctypes.Structure):
    _fields_ = [("version", ctypes.c_uint32), ("pid", ctypes.c_int)]


class _CapData(ctypes.Structure):
    _fields_ = [("effective", ctypes.c_uint32), ("permitted", ctypes.c_uint32), ("inheritable", ctypes.c_uint32)]


def _drop_capabilities() -> None:
    """No capabilities, and none regained by exec (single-threaded: threads inherit this)."""
    _libc.prctl(PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0)
    _libc.capset(ctypes.byref(_CapHeader(LINUX_CAPABILITY_VERSION_3, 0)), (_CapData * 2)())


def effective_capabilities() -> str:
    """This process's effective capability mask (hex, from /proc/self/status)."""
    with open("/proc/self/status") as status:
        return next((line.split()[1] for line in status if line.startswith("CapEff:")), "unknown")


def isolate(hidden: list[str]) -> dict:
    """Steps 1 of the module docstring: ``{"network", "hidden"}`` as achieved."""
    uid, gid = os.geteuid(), os.getegid()
    if _unshare(CLONE_NEWNET | CLONE_NEWNS):
        network = "netns"
    elif _unshare(CLONE_NEWUSER | CLONE_NEWNET | CLONE_NEWNS):
        _map_own_ids(uid, gid)
        network = "userns+netns"
    else:
        return {"network": "none", "hidden": []}
    covered = _hide(hidden)
    if network == "userns+netns":
        _drop_capabilities()
    return {"network": network, "hidden": covered}


def drop_privileges() -> int:
    """Root becomes ``nobody``; the uid it runs as afterwards (unchanged where it cannot)."""
    if os.geteuid() == 0:
        try:
            os.setgroups([])
            os.setgid(NOBODY)
            os.setuid(NOBODY)
        except OSError:
            pass  # e.g. a user namespace without nobody mapped: the parent sees the uid and refuses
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
    return {
        "cpu_s": limits["cpu_s"],
        "memory_mb": limits["memory_mb"],
        "file_size_mb": limits["file_size_mb"],
        "open_files": limits["open_files"],
        "processes": limits["processes"],
    }


def _warm_up(run_checks, batch, budget) -> None:
    # deferred: nothing of the project loads before the isolation (step 2 above)
    from codesharp.sharp.library import SEEDS

    result = run_checks(SEEDS[0].to_code(0, {}), None, batch, budget)
    if not result["ok"]:
        raise RuntimeError(f"the sandbox cannot check a seed skill: {result['error']}")


def _write(message: dict) -> None:
    sys.stdout.write(json.dumps(message) + "\n")
    sys.stdout.flush()


def main() -> None:
    states_fd, limits, hidden = int(sys.argv[1]), json.loads(sys.argv[2]), json.loads(sys.argv[3])
    isolation = isolate(hidden)
    # deferred: nothing of the project loads before the isolation (step 2 above)
    from codesharp.sharp.cost import CostBudget
    from codesharp_sandbox import states
    from codesharp_sandbox.checks import run_checks

    budget = CostBudget.from_dict(json.loads(sys.argv[4]))

    with os.fdopen(states_fd, "rb") as states_file:
        batch = states.load(states_file)
    _warm_up(run_checks, batch, budget)
    isolation["uid"] = drop_privileges()
    isolation["rlimits"] = apply_limits(limits)
    isolation["capabilities"] = effective_capabilities()
    _write({"ready": True, "isolation": isolation})
    request = json.loads(sys.stdin.buffer.readline(MAX_REQUEST) or b"{}")
    archive = request.get("archive")
    if archive is not None:
        archive = {int(k): [int(p) for p in v] for k, v in archive.items()}
    result = run_checks(request.get("code", ""), archive, batch, budget)
    result["isolation"] = isolation
    _write(result)
    sys.stdout.flush()
    os._exit(0)


if __name__ == "__main__":
    main()
