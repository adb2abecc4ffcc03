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


def test_only_a_missing_dependency_is_reported_as_an_extra_to_install(tmp_path, monkeypatch, capsys):
    """A group whose module needs an absent third-party package says how to install the
    extra; a module that fails to import for any other reason (a bug in our code) fails
    loudly instead of hiding behind "install the extra"."""
    import pytest

    from codesharp.cli import _add_groups

    (tmp_path / "needs_absent_dependency.py").write_text("import package_nobody_installed_xyz\n")
    (tmp_path / "broken_own_import.py").write_text("from codesharp.config import NOTHING_OF_THAT_NAME\n")
    (tmp_path / "missing_own_module.py").write_text("import codesharp_orchestrator.no_such_module\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    parser = argparse.ArgumentParser()
    subparsers = parser.add_subparsers()
    _add_groups(subparsers, [("extra", "needs_absent_dependency", "run")], "")
    args = parser.parse_args(["extra"])
    assert args.func(args) == 2 and "pip install 'codesharp[run]'" in capsys.readouterr().err
    for module in ("broken_own_import", "missing_own_module"):
        with pytest.raises(ImportError):
            _add_groups(subparsers, [(module, module, "run")], "")
