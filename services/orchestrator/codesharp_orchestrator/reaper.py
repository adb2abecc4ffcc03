"""``python -m codesharp_orchestrator.reaper PID...``: stop what a killed run leaves behind.

``codesharp run`` starts it, in its own session, with the processes of the local Ray it
started. When the run's process is gone (even killed with SIGKILL, when no cleanup of its
own can run), the reaper waits a moment and kills those that are still alive: Ray's raylet
and GCS follow their driver, but its dashboard and runtime-env agents outlive it. A run
that ends normally stops the reaper first.
"""

import os
import sys
import time

import psutil

GRACE_S = 5.0


def watch(processes: list[psutil.Process], poll_s: float = 1.0) -> int:
    """Wait until this process's parent is gone (polling every ``poll_s``), then, after a
    grace period, kill ``processes``; how many were killed."""
    parent = os.getppid()
    while os.getppid() == parent:
        time.sleep(poll_s)
    time.sleep(GRACE_S)
    killed = 0
    for process in processes:
        try:
            process.kill()  # psutil refuses if the PID now belongs to another process
            killed += 1
        except psutil.NoSuchProcess:
            pass
    return killed


def main(argv: list[str]) -> int:
    processes = []
    for pid in argv:
        try:
            processes.append(psutil.Process(int(pid)))  # remembers its start time
        except psutil.NoSuchProcess:
            pass
    watch(processes)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
