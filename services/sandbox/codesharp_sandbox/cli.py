"""``codesharp sandbox check FILE``: vet one skill's code in an isolated process."""

import argparse
import os
import sys

from codesharp.cli_options import add_json_option
from codesharp.config import DEFAULT_COST_FACTOR, DEFAULT_ROWS
from codesharp_sandbox import archive_graph


def register(subparsers) -> None:
    sandbox = subparsers.add_parser("sandbox", help="check FM-written skill code in an isolated process")
    commands = sandbox.add_subparsers(dest="sandbox_command", metavar="ACTION")
    commands.required = True
    check = commands.add_parser(
        "check",
        help="statically and dynamically check one skill file; exit 0 accepted, 1 rejected",
    )
    check.add_argument("file", help="a Python file holding one skill class in the paper's template")
    check.add_argument("--archive", help="archive URL, export file or /v1/graph file: check prerequisite indices")
    check.add_argument("--timeout", type=float, default=60.0, help="wall-clock seconds for the check")
    check.add_argument("--memory-mb", type=int, default=4096, help="data-segment limit of the check")
    check.add_argument(
        "--rows",
        type=int,
        default=DEFAULT_ROWS,
        help="batch of transitions the skill's cost is bounded at and certified for: at least the "
        "learner's environments plus its reset pool",
    )
    check.add_argument(
        "--cost-factor",
        type=float,
        default=DEFAULT_COST_FACTOR,
        help="the cost bound, as a multiple of the paper library's heaviest skill in FLOPs, bytes "
        "accessed and memory at the same batch",
    )
    add_json_option(check)
    check.set_defaults(func=check_command)


def check_command(args: argparse.Namespace) -> int:
    # deferred: JAX and Craftax load only when a check runs (not for --help)
    from codesharp.sharp.acceptance import KEY_ENV
    from codesharp_sandbox.runner import SandboxLimits, SandboxRunner

    try:
        with open(args.file, encoding="utf-8") as handle:
            code = handle.read()
    except (OSError, UnicodeDecodeError) as error:
        print(f"cannot read {args.file}: {error}", file=sys.stderr)
        return 2
    try:
        archive = archive_graph.load(args.archive) if args.archive else None
        limits = SandboxLimits(
            timeout_s=args.timeout, memory_mb=args.memory_mb, rows=args.rows, cost_factor=args.cost_factor
        )
    except Exception as error:  # noqa: BLE001 - unreadable archive or bad limits: say so and stop
        print(f"cannot use --archive {args.archive}: {error}" if args.archive else str(error), file=sys.stderr)
        return 2
    with SandboxRunner(limits, key=os.environ.get(KEY_ENV) or None, warm=False) as runner:
        result = runner.check(code, archive)
    if args.json:
        print(result.model_dump_json())
    else:
        verdict = "accepted" if result.ok else f"rejected at stage {result.stage}: {result.error}"
        print(f"{args.file}: {verdict}")
        for warning in result.warnings:
            print(f"warning: {warning}")
    return 0 if result.ok else 1
