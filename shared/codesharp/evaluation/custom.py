"""Benchmarks of one's own, from a TOML file (``codesharp eval --benchmark-file FILE``).

Each ``[[benchmark]]`` has a ``name``, a ``description`` (what the planner reads) and
ordered ``[[benchmark.milestone]]`` tables with ``name``, ``description``, ``predicate``
(a JAX expression over ``prev``/``cur``, in the language skill conditions use), an
optional ``state`` (the condition a solver tests for it; default: the predicate) and an
optional ``kind``: ``accomplishment`` (the default: latched from the first step its
predicate holds), ``event`` or ``move`` (both counted only at or after the previous
milestone; see :mod:`codesharp.evaluation.benchmarks`). ``docs/benchmarks/wood_and_table.toml`` is an example.

Predicates run inside the compiled evaluation, so they pass the skills' static checker
(the same allow-list of names and attributes) before anything uses them.
"""

import ast
import re
import tomllib
from pathlib import Path

from codesharp.evaluation.benchmarks import ACCOMPLISHMENT, BENCHMARKS, KINDS, Benchmark, Milestone
from codesharp.sharp.static_check import StaticRejection, validate_source

NAME = re.compile(r"^[a-z][a-z0-9_]*$")
BENCHMARK_KEYS = {"name", "description", "milestone"}
MILESTONE_KEYS = {"name", "description", "predicate", "state", "kind"}


class BenchmarkFileError(ValueError):
    """A benchmark file that cannot be used; the message says where and how to fix it."""


def load_benchmark_file(path: str | Path) -> list[Benchmark]:
    """The benchmarks defined in the TOML file at ``path``, validated."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as error:
        raise BenchmarkFileError(f"cannot read benchmark file {path}: {error}") from error
    unknown = set(data) - {"benchmark"}
    if unknown or not isinstance(data.get("benchmark"), list) or not data["benchmark"]:
        raise BenchmarkFileError(
            f"{path}: expected one or more [[benchmark]] tables and nothing else"
            f"{f' (unknown: {sorted(unknown)})' if unknown else ''}"
        )
    benchmarks = [_benchmark(table, f"{path}: benchmark {i + 1}") for i, table in enumerate(data["benchmark"])]
    names = [b.name for b in benchmarks]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise BenchmarkFileError(f"{path}: benchmark names must be unique; repeated: {repeated}")
    return benchmarks


def _text(table: dict, key: str, where: str, limit: int) -> str:
    value = table.get(key)
    if not isinstance(value, str) or not value.strip():
        raise BenchmarkFileError(f"{where}: '{key}' must be a non-empty string")
    if len(value) > limit:
        raise BenchmarkFileError(f"{where}: '{key}' is longer than {limit} characters")
    return value.strip()


def _name(table: dict, where: str, limit: int) -> str:
    name = _text(table, "name", where, limit)
    if not NAME.match(name):
        raise BenchmarkFileError(
            f"{where}: name {name!r} must be lower case letters, digits and '_', starting with a letter"
        )
    return name


def _keys(table, allowed: set[str], where: str) -> None:
    if not isinstance(table, dict):
        raise BenchmarkFileError(f"{where}: expected a table")
    unknown = set(table) - allowed
    if unknown:
        raise BenchmarkFileError(f"{where}: unknown keys {sorted(unknown)}; valid keys: {sorted(allowed)}")


def _benchmark(table, where: str) -> Benchmark:
    _keys(table, BENCHMARK_KEYS, where)
    name = _name(table, where, 40)
    where = f"{where.rsplit(':', 1)[0]}: benchmark {name}"
    if name in BENCHMARKS:
        raise BenchmarkFileError(f"{where}: {name!r} is one of the paper's benchmarks; choose another name")
    milestones = table.get("milestone")
    if not isinstance(milestones, list) or not milestones:
        raise BenchmarkFileError(f"{where}: needs one or more [[benchmark.milestone]] tables")
    parsed = tuple(_milestone(m, f"{where}, milestone {i + 1}") for i, m in enumerate(milestones))
    names = [m.name for m in parsed]
    if len(set(names)) != len(names):
        raise BenchmarkFileError(f"{where}: milestone names must be unique, got {names}")
    return Benchmark(name, _text(table, "description", where, 4000), parsed)


def _milestone(table, where: str) -> Milestone:
    _keys(table, MILESTONE_KEYS, where)
    name = _name(table, where, 80)
    where = f"{where.rsplit(',', 1)[0]}, milestone {name}"
    predicate = _expression(_text(table, "predicate", where, 2000), f"{where}: predicate")
    state = _expression(_text(table, "state", where, 2000), f"{where}: state") if "state" in table else predicate
    kind = table.get("kind", ACCOMPLISHMENT)
    if kind not in KINDS:
        raise BenchmarkFileError(f"{where}: kind must be one of {list(KINDS)}, got {kind!r}")
    return Milestone(name, _text(table, "description", where, 400), predicate, state, kind)


def _expression(text: str, where: str) -> str:
    """``text`` if it is one expression over ``prev`` and ``cur`` that the skills' static
    checker accepts."""

    try:
        ast.parse(text, mode="eval")
    except SyntaxError as error:
        raise BenchmarkFileError(f"{where} is not one Python expression: {error.msg}") from None
    try:
        validate_source(f"class Milestone:\n    def reached(self, prev, cur):\n        return ({text})\n")
    except StaticRejection as error:
        reason = str(error).split(": ", 1)[1] if error.line else str(error)  # the line is the wrapper's
        raise BenchmarkFileError(f"{where} is not allowed: {reason}") from None
    return text
