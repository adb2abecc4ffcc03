"""Writes ``sandbox.json``: the seccomp profile of the containers that run sandbox checks
(``python deploy/seccomp/generate.py [UNISTD_H]``; the committed file is its output).

Docker's default profile refuses ``unshare`` and ``mount`` to a container without
``CAP_SYS_ADMIN``, so a sandbox child there could not enter the user, network and mount
namespaces it isolates itself in, and the sandbox would refuse to check code. This profile
is, like Docker's, deny-by-default (EPERM) with an explicit allowlist: every system call the
kernel headers name except the ones below, which an unprivileged, capability-less container
never needs (Docker's default profile refuses them too). It then allows, unlike Docker's:

- ``unshare`` with no flags but CLONE_NEWUSER, CLONE_NEWNET and CLONE_NEWNS (what
  ``codesharp_sandbox.child.isolate`` asks for);
- ``mount`` and ``umount2``, which without capabilities in the container's own namespaces
  only work inside such a child's user and mount namespace (its read-only tmpfs covers);

and keeps ``clone`` from creating namespaces (``clone3``, whose flags seccomp cannot read,
answers ENOSYS, so the C library falls back to ``clone``).
"""

import json
import re
import sys
from pathlib import Path

HEADER = "/usr/include/x86_64-linux-gnu/asm/unistd_64.h"
CLONE_NEWNS, CLONE_NEWCGROUP, CLONE_NEWUTS, CLONE_NEWIPC = 0x00020000, 0x02000000, 0x04000000, 0x08000000
CLONE_NEWUSER, CLONE_NEWPID, CLONE_NEWNET = 0x10000000, 0x20000000, 0x40000000
NAMESPACES = CLONE_NEWNS | CLONE_NEWCGROUP | CLONE_NEWUTS | CLONE_NEWIPC | CLONE_NEWUSER | CLONE_NEWPID | CLONE_NEWNET
SANDBOX_NAMESPACES = CLONE_NEWUSER | CLONE_NEWNET | CLONE_NEWNS
ENOSYS = 38

# Kernel modules, kexec, reboot, swap, clocks, accounting, quotas, keyrings, BPF,
# performance counters, tracing other processes, file handles, the new mount API, setns,
# userfaultfd, io_uring, NUMA policy, the kernel log, obsolete calls; and the ones allowed
# below only with restrictions.
DENIED = {
    "acct",
    "add_key",
    "afs_syscall",
    "bpf",
    "clock_adjtime",
    "clock_settime",
    "create_module",
    "delete_module",
    "fanotify_init",
    "finit_module",
    "fsconfig",
    "fsmount",
    "fsopen",
    "fspick",
    "get_kernel_syms",
    "getpmsg",
    "init_module",
    "io_uring_enter",
    "io_uring_register",
    "io_uring_setup",
    "ioperm",
    "iopl",
    "kcmp",
    "kexec_file_load",
    "kexec_load",
    "keyctl",
    "lookup_dcookie",
    "mbind",
    "migrate_pages",
    "mount_setattr",
    "move_mount",
    "move_pages",
    "name_to_handle_at",
    "nfsservctl",
    "open_by_handle_at",
    "open_tree",
    "perf_event_open",
    "pivot_root",
    "process_madvise",
    "process_vm_readv",
    "process_vm_writev",
    "ptrace",
    "putpmsg",
    "query_module",
    "quotactl",
    "quotactl_fd",
    "reboot",
    "request_key",
    "security",
    "set_mempolicy",
    "set_mempolicy_home_node",
    "setns",
    "settimeofday",
    "swapoff",
    "swapon",
    "syslog",
    "_sysctl",
    "sysfs",
    "tuxcall",
    "uselib",
    "userfaultfd",
    "ustat",
    "vhangup",
    "vserver",
    "unshare",
    "clone",
    "clone3",
    "personality",
}


def syscall_names(header: str) -> list[str]:
    text = Path(header).read_text()
    return sorted(set(re.findall(r"#define __NR_(\w+)\s+\d+", text)))


def masked(index: int, mask: int, value: int = 0) -> dict:
    """The argument ``index``, masked with ``mask``, equals ``value``."""
    return {"index": index, "value": mask, "valueTwo": value, "op": "SCMP_CMP_MASKED_EQ"}


def profile(names: list[str]) -> dict:
    allowed = [name for name in names if name not in DENIED]
    return {
        "defaultAction": "SCMP_ACT_ERRNO",
        "defaultErrnoRet": 1,
        "archMap": [
            {"architecture": "SCMP_ARCH_X86_64", "subArchitectures": ["SCMP_ARCH_X86", "SCMP_ARCH_X32"]},
            {"architecture": "SCMP_ARCH_AARCH64", "subArchitectures": ["SCMP_ARCH_ARM"]},
        ],
        "syscalls": [
            {"names": allowed, "action": "SCMP_ACT_ALLOW"},
            {"names": ["unshare"], "action": "SCMP_ACT_ALLOW", "args": [masked(0, 0xFFFFFFFF & ~SANDBOX_NAMESPACES)]},
            {"names": ["clone"], "action": "SCMP_ACT_ALLOW", "args": [masked(0, NAMESPACES)]},
            {"names": ["clone3"], "action": "SCMP_ACT_ERRNO", "errnoRet": ENOSYS},
            # Reading the execution domain (0xffffffff) and the default one (0); never changing it.
            {
                "names": ["personality"],
                "action": "SCMP_ACT_ALLOW",
                "args": [{"index": 0, "value": 0, "op": "SCMP_CMP_EQ"}],
            },
            {
                "names": ["personality"],
                "action": "SCMP_ACT_ALLOW",
                "args": [{"index": 0, "value": 0xFFFFFFFF, "op": "SCMP_CMP_EQ"}],
            },
        ],
    }


def main() -> None:
    header = sys.argv[1] if len(sys.argv) > 1 else HEADER
    target = Path(__file__).with_name("sandbox.json")
    target.write_text(json.dumps(profile(syscall_names(header)), indent=1) + "\n")
    print(f"wrote {target}")


if __name__ == "__main__":
    main()
