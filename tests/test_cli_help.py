"""The ``codesharp`` command line: help that answers at once and says the same thing the same way."""

import argparse
import subprocess
import sys

from codesharp.cli import HelpFormatter, build_parser
from codesharp.cli_options import JSON_HELP
from codesharp.config import PRESETS


def _commands(parser: argparse.ArgumentParser, path=("codesharp",)):
    """(path, parser) of the command and of every sub-command, depth first."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _commands(sub, (*path, name))


def _options(parser: argparse.ArgumentParser):
    return [a for a in parser._actions if not isinstance(a, argparse._HelpAction | argparse._SubParsersAction)]


def test_help_imports_no_jax():
    probe = (
        "import sys; from codesharp.cli import build_parser; build_parser(); "
        "print(sorted(m for m in ('jax', 'craftax', 'flax', 'torch', 'ray') if m in sys.modules))"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=True)
    assert done.stdout.strip() == "[]", done.stdout


def test_every_command_has_a_description_and_every_option_help_with_its_default():
    for path, parser in _commands(build_parser()):
        assert parser.description, f"{' '.join(path)} has no description"
        assert parser.formatter_class is HelpFormatter
        for action in _options(parser):
            name = "/".join(action.option_strings) or action.dest
            assert action.help, f"{' '.join(path)} {name} has no help"
        text = parser.format_help()
        for action in _options(parser):
            if action.default not in (None, False) and "default" not in action.help:
                assert f"(default: {action.default})" in " ".join(text.split()), f"{' '.join(path)} {action.dest}"


def test_json_and_presets_are_described_one_way():
    jsons, presets = 0, 0
    for _, parser in _commands(build_parser()):
        for action in _options(parser):
            if "--json" in action.option_strings:
                jsons += 1
                assert action.help == JSON_HELP
            if "--preset" in action.option_strings:
                presets += 1
                assert tuple(action.choices) == tuple(PRESETS)
    assert jsons >= 10 and presets >= 5
