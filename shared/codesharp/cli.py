"""The ``codesharp`` console script: one front for every service and tool.

Each service package registers its own sub-commands; a service whose extra is not
installed is reported with the pip command that installs it. Building the parser imports
no JAX (``codesharp --help`` answers at once): registering modules import their heavy
dependencies where a command runs. Every command's help shows the defaults, and its
description is its one-line help unless it has its own.
"""

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence

from codesharp.jax_cache import single_threaded_cpu_ops
from codesharp.logs import configure

# (command group, module that provides ``register(subparsers)``, extra that installs it)
COMMAND_GROUPS = [
    ("run", "codesharp_orchestrator.commands.run", "run"),
    ("eval", "codesharp_orchestrator.commands.eval", "run"),
    ("baseline", "codesharp_orchestrator.commands.baseline", "run"),
    ("ablate", "codesharp_orchestrator.commands.ablate", "run"),
    ("report", "codesharp_orchestrator.commands.report", "run"),
    ("archive", "codesharp_archive.cli", "archive"),
    ("sandbox", "codesharp_sandbox.cli", "sandbox"),
    ("fm", "codesharp.fm.cli", "archive"),
]
BENCHMARKS = [
    ("archive", "codesharp_archive.bench", "archive"),
    ("sharp", "codesharp.sharp.bench", "sharp"),
    ("sandbox", "codesharp_sandbox.bench", "sandbox"),
    ("fm", "codesharp.fm.bench", "archive"),
    ("train", "codesharp_learner.bench_train", "learner"),
    ("eval", "codesharp_learner.bench_eval", "learner"),
]


def _missing(group: str, extra: str, error: ImportError) -> Callable[[argparse.Namespace], int]:
    def explain(_args: argparse.Namespace) -> int:
        print(
            f"codesharp {group}: needs the '{extra}' extra ({error}); install it with pip install 'codesharp[{extra}]'",
            file=sys.stderr,
        )
        return 2

    return explain


# Our own packages: a module of theirs that does not import is a bug, never a missing extra.
OWN_PACKAGES = ("codesharp", "codesharp_archive", "codesharp_sandbox", "codesharp_learner", "codesharp_orchestrator")


def _missing_dependency(error: ImportError) -> bool:
    """The import failed because a third-party module (an extra's dependency) is absent."""
    name = getattr(error, "name", None)
    return isinstance(error, ModuleNotFoundError) and bool(name) and name.partition(".")[0] not in OWN_PACKAGES


def _add_groups(subparsers, groups, help_prefix: str) -> None:
    """Register each group's sub-commands; a group whose extra's dependencies are missing
    gets a command that says how to install them. Any other import error propagates."""
    for group, module_name, extra in groups:
        try:
            module = importlib.import_module(module_name)
        except ImportError as error:
            if not _missing_dependency(error):
                raise
            parser = subparsers.add_parser(group, help=f"{help_prefix}{group} (not installed)")
            parser.set_defaults(func=_missing(group, extra, error))
            continue
        module.register(subparsers)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows an option's default, unless it has none (None, off) or its help says it in words."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default in (None, False) or "default" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


def _finish(parser: argparse.ArgumentParser) -> None:
    """Every (sub)command: the help formatter, and its one-line help as its description."""
    parser.formatter_class = HelpFormatter
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {choice.dest: choice.help for choice in action._choices_actions}
            for name, sub in action.choices.items():
                sub.description = sub.description or helps.get(name)
                _finish(sub)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="codesharp",
        description="CODE-SHARP: open-ended discovery and evolution of skills as hierarchical reward programs.",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    commands.required = True
    _add_groups(commands, COMMAND_GROUPS, "")
    bench = commands.add_parser("bench", help="benchmarks that print figures as JSON (last line)")
    benches = bench.add_subparsers(dest="bench", metavar="BENCHMARK")
    benches.required = True
    _add_groups(benches, BENCHMARKS, "benchmark ")
    _finish(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:

    single_threaded_cpu_ops()  # before any JAX backend starts, here or in a process started from here (Ray's)
    args = build_parser().parse_args(argv)
    # An interactive run shows progress bars: its event log lines only from WARNING on, unless asked.
    quiet = args.command == "run" and not getattr(args, "json", False)
    configure(args.command, default_level="WARNING" if quiet else "INFO")
    return int(args.func(args) or 0)


if __name__ == "__main__":  # python -m codesharp.cli
    sys.exit(main())
