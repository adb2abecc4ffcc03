"""Loads a seccomp profile in Docker's JSON format into this process with libseccomp, as
runc does for a container: ``python seccomp_profile.py PROFILE COMMAND...`` applies it and
executes COMMAND under it (the filter is inherited by every child)."""

import ctypes
import ctypes.util
import json
import os
import sys

ACT_ALLOW = 0x7FFF0000
OPS = {
    "SCMP_CMP_NE": 1,
    "SCMP_CMP_LT": 2,
    "SCMP_CMP_LE": 3,
    "SCMP_CMP_EQ": 4,
    "SCMP_CMP_GE": 5,
    "SCMP_CMP_GT": 6,
    "SCMP_CMP_MASKED_EQ": 7,
}


class ArgCmp(ctypes.Structure):
    _fields_ = [
        ("arg", ctypes.c_uint),
        ("op", ctypes.c_int),
        ("datum_a", ctypes.c_uint64),
        ("datum_b", ctypes.c_uint64),
    ]


def _action(name: str, errno: int | None) -> int:
    if name == "SCMP_ACT_ALLOW":
        return ACT_ALLOW
    if name == "SCMP_ACT_ERRNO":
        return 0x00050000 | ((1 if errno is None else errno) & 0xFFFF)
    raise ValueError(f"action {name} is not supported here")


def apply(profile: dict) -> None:
    lib = ctypes.CDLL(ctypes.util.find_library("seccomp") or "libseccomp.so.2", use_errno=True)
    lib.seccomp_init.restype = ctypes.c_void_p
    lib.seccomp_rule_add_array.argtypes = [
        ctypes.c_void_p,
        ctypes.c_uint32,
        ctypes.c_int,
        ctypes.c_uint,
        ctypes.POINTER(ArgCmp),
    ]
    lib.seccomp_load.argtypes = [ctypes.c_void_p]
    lib.seccomp_syscall_resolve_name.argtypes = [ctypes.c_char_p]
    context = lib.seccomp_init(_action(profile["defaultAction"], profile.get("defaultErrnoRet")))
    for rule in profile["syscalls"]:
        action = _action(rule["action"], rule.get("errnoRet"))
        args = rule.get("args") or []
        compare = (ArgCmp * max(len(args), 1))(
            *[ArgCmp(a["index"], OPS[a["op"]], a["value"], a.get("valueTwo", 0)) for a in args]
        )
        for name in rule["names"]:
            number = lib.seccomp_syscall_resolve_name(name.encode())
            if number < 0:
                continue  # not a system call of this architecture (runc skips these as well)
            if lib.seccomp_rule_add_array(context, action, number, len(args), compare) != 0:
                raise OSError(f"libseccomp refused the rule for {name}")
    if lib.seccomp_load(context) != 0:
        raise OSError("libseccomp could not load the filter")


if __name__ == "__main__":
    with open(sys.argv[1]) as file:
        apply(json.load(file))
    os.execvp(sys.argv[2], sys.argv[2:])
