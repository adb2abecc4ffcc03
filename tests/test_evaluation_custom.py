"""Benchmark files (``codesharp eval --benchmark-file``): what loads, what is refused and
why, the predicates on real Craftax states, and the CLI's listing and errors."""

import json
import subprocess
import sys
from pathlib import Path

import jax
import pytest
from sharp_states import reset_state

from codesharp.evaluation import benchmarks as b
from codesharp.evaluation.custom import BenchmarkFileError, load_benchmark_file

EXAMPLE = Path(__file__).parents[1] / "docs" / "benchmarks" / "wood_and_table.toml"
SAPLING = """
[[benchmark]]
name = "sapling"
description = "Collect a sapling."
[[benchmark.milestone]]
name = "collect_sapling"
description = "a sapling was collected"
predicate = "cur.inventory.sapling > prev.inventory.sapling"
"""
GOOD = EXAMPLE.read_text() + SAPLING


def _write(tmp_path, text: str):
    path = tmp_path / "benchmarks.toml"
    path.write_text(text)
    return path


def test_a_file_loads_in_order_and_joins_the_selection(tmp_path):
    wood, sapling = load_benchmark_file(_write(tmp_path, GOOD))
    assert (wood.name, wood.milestone_names) == ("wood_and_table", ("collect_wood", "place_crafting_table"))
    assert wood.milestones[0].state == "cur.inventory.wood >= 1"
    assert sapling.milestones[0].state == sapling.milestones[0].predicate  # state defaults to the predicate
    assert wood.latches == (True, True) and sapling.milestones[0].kind == b.ACCOMPLISHMENT  # the default kind
    assert "1. collect_wood: wood was collected" in wood.planner_text()
    assert [x.name for x in b.select(None, (wood, sapling))] == ["wood_and_table", "sapling"]
    assert [x.name for x in b.select("crafting,sapling", (wood, sapling))] == ["crafting", "sapling"]
    assert len(b.select(None)) == 4
    with pytest.raises(b.UnknownBenchmark, match="wood_and_table"):
        b.select("cooking", (wood,))


def test_predicates_from_a_file_hold_on_real_states(tmp_path):
    (wood, _) = load_benchmark_file(_write(tmp_path, GOOD))
    base = reset_state(0)
    more = base.replace(inventory=base.inventory.replace(wood=base.inventory.wood + 1))
    flags = jax.jit(b.milestone_flags(wood))
    assert flags(base, more).tolist() == [True, False]
    assert flags(base, base).tolist() == [False, False]


MILESTONE = '[[benchmark.milestone]]\nname = "m"\ndescription = "d"\n'
BENCH = '[[benchmark]]\nname = "mine"\ndescription = "d"\n'


@pytest.mark.parametrize(
    "text, message",
    [
        ("", "one or more \\[\\[benchmark\\]\\] tables"),
        ("name = 'x'\n", "unknown: \\['name'\\]"),
        ("[[benchmark]\n", "cannot read benchmark file"),
        ('[[benchmark]]\nname = "Crafting 2"\ndescription = "d"\n', "lower case letters"),
        (
            '[[benchmark]]\nname = "crafting"\ndescription = "d"\n'
            + MILESTONE
            + 'predicate = "cur.inventory.wood >= 1"\n',
            "one of the paper's benchmarks",
        ),
        (BENCH, "needs one or more \\[\\[benchmark.milestone\\]\\]"),
        (
            BENCH + 'colour = "red"\n' + MILESTONE + 'predicate = "cur.inventory.wood >= 1"\n',
            "unknown keys \\['colour'\\]",
        ),
        (BENCH + MILESTONE, "milestone m: 'predicate' must be a non-empty string"),
        (BENCH + MILESTONE + 'predicate = "cur.inventory.wood >="\n', "not one Python expression"),
        (BENCH + MILESTONE + 'predicate = "x = 1"\n', "not one Python expression"),
        (BENCH + MILESTONE + "predicate = \"__import__('os').system('true')\"\n", "not allowed"),
        (
            BENCH + MILESTONE + 'predicate = "cur.inventory.wood >= 1"\nstate = "open(\'/etc/passwd\')"\n',
            "milestone m: state is not allowed",
        ),
        (
            BENCH + MILESTONE + 'predicate = "True"\n' + MILESTONE + 'predicate = "True"\n',
            "milestone names must be unique",
        ),
        (
            BENCH + MILESTONE + 'predicate = "True"\nkind = "sighting"\n',
            "milestone m: kind must be one of \\['accomplishment', 'event', 'move'\\]",
        ),
        (
            BENCH + MILESTONE + 'predicate = "True"\n' + BENCH + MILESTONE + 'predicate = "True"\n',
            "benchmark names must be unique",
        ),
    ],
)
def test_bad_files_are_refused_with_where_and_why(tmp_path, text, message):
    with pytest.raises(BenchmarkFileError, match=message):
        load_benchmark_file(_write(tmp_path, text))


def _eval(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "codesharp.cli", "eval", *args], capture_output=True, text=True, timeout=120
    )


def test_the_cli_lists_a_files_benchmarks_and_refuses_a_bad_file(tmp_path):
    path = _write(tmp_path, GOOD)
    listed = _eval("--list", "--benchmark-file", str(path))
    assert listed.returncode == 0, listed.stderr
    assert json.loads(listed.stdout) == {
        "wood_and_table": ["collect_wood", "place_crafting_table"],
        "sapling": ["collect_sapling"],
    }
    both = _eval("--list", "--benchmark-file", str(path), "--benchmarks", "sapling,crafting")
    assert list(json.loads(both.stdout)) == ["sapling", "crafting"]
    bad = _eval("--run-dir", str(tmp_path), "--benchmark-file", str(_write(tmp_path, BENCH + MILESTONE)))
    assert bad.returncode == 2 and "'predicate' must be a non-empty string" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_checkpoints_are_update_counts_or_latest_comma_separated():
    from codesharp.config import ConfigError
    from codesharp_orchestrator.commands.eval import _steps

    assert _steps("latest") == [None] and _steps("0,latest") == [0, None] and _steps("5, 10") == [5, 10]
    for bad in ("", "0,,latest", "first", "1.5"):
        with pytest.raises(ConfigError, match="comma-separated"):
            _steps(bad)
