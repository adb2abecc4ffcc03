"""Runs side by side, as the paper's Table 1 and Tables 2-5: ``codesharp report --run-dir A
--run-dir B ...``.

Each run contributes its latest evaluation per benchmark of its own agent. Runs of one
method (CODE-SHARP, PPO on Craftax's rewards, the task experts, ReAct) and preset are one
column: the mean over their runs (seeds), with the minimum and maximum, as Table 1 gives
them. The task experts' column takes each benchmark from its own expert. The relative gain
is the paper's "outperforming all baselines by over 134 %": CODE-SHARP's score averaged
over the benchmarks against the baseline with the best average, as a percentage (Table 1's
own figures give 133.8 % over PPO on Craftax's rewards).
"""

from collections import defaultdict
from statistics import mean
from typing import Any

from codesharp.evaluation.benchmarks import BENCHMARKS

#: Table 1 of the paper: benchmark -> method -> (mean, min, max).
PAPER_TABLE1 = {
    "navigation": {
        "codesharp": (12.72, 8.15, 17.47),
        "react": (0.773, 0.0, 1.16),
        "craftax-rewards": (6.89, 5.84, 8.69),
        "task-expert": (0.50, 0.48, 0.54),
    },
    "crafting": {
        "codesharp": (66.52, 1.68, 93.29),
        "react": (16.60, 5.33, 39.13),
        "craftax-rewards": (35.24, 32.50, 38.71),
        "task-expert": (5.29, 5.28, 5.31),
    },
    "dungeon": {
        "codesharp": (87.40, 71.45, 96.20),
        "react": (10.59, 2.52, 17.86),
        "craftax-rewards": (24.37, 18.93, 28.68),
        "task-expert": (38.19, 36.87, 39.06),
    },
    "mines": {
        "codesharp": (35.56, 28.63, 47.69),
        "react": (1.52, 2.99, 4.68),
        "craftax-rewards": (19.98, 19.50, 20.33),
        "task-expert": (4.68, 4.60, 4.77),
    },
}
#: Table 9 of the paper: each condition's average score over the four benchmarks (the
#: CODE-SHARP row is the run's own Table 1 average).
PAPER_TABLE9 = {"codesharp": 50.55, "no-os": 31.93, "no-sr-os": 21.20, "no-oe-sr-os": 13.50}
#: §4 of the paper: the mean success rate (percent) of the refined skills' base versions and
#: of their elites, with the same agent.
PAPER_REFINEMENT = (24.30, 41.02)
METHOD_NAMES = {
    "codesharp": "CODE-SHARP",
    "react": "ReAct agent",
    "craftax-rewards": "PPO on Craftax rewards",
    "task-expert": "PPO task experts",
}
METHOD_ORDER = ("codesharp", "react", "craftax-rewards", "task-expert")


def method_of(agent: str) -> str:
    """The Table 1 column of an agent (``task-expert:crafting`` -> ``task-expert``)."""
    return agent.split(":", 1)[0]


def run_entry(name: str, agent: str, preset: str, seed: int, document: dict[str, Any]) -> dict[str, Any]:
    """One run's latest evaluation per benchmark of its own agent."""
    latest: dict[str, dict] = {}
    for record in sorted(document.get("evaluations", []), key=lambda e: (e["checkpoint_step"], e["id"])):
        if record.get("agent", "codesharp") == agent:
            latest[record["benchmark"]] = record
    return {
        "run": name,
        "agent": agent,
        "method": method_of(agent),
        "preset": preset,
        "seed": seed,
        "latest": {
            b: {
                "score": r["score"],
                "milestones": r["milestones"],
                "episodes": r["episodes"],
                "max_steps": r["max_steps"],
                "checkpoint_step": r["checkpoint_step"],
                "env_step": r["env_step"],
            }
            for b, r in latest.items()
        },
    }


def _column(entry: dict[str, Any]) -> str:
    return f"{entry['method']} ({entry['preset']})"


def table1(entries: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """benchmark -> column (method and preset) -> {"mean", "min", "max", "runs", "method"}."""
    scores: dict[tuple[str, str], list[float]] = defaultdict(list)
    methods = {}
    for entry in entries:
        for benchmark, record in entry["latest"].items():
            scores[(benchmark, _column(entry))].append(record["score"])
            methods[_column(entry)] = entry["method"]
    table: dict[str, dict[str, dict[str, Any]]] = {}
    for (benchmark, column), values in scores.items():
        table.setdefault(benchmark, {})[column] = {
            "mean": mean(values),
            "min": min(values),
            "max": max(values),
            "runs": len(values),
            "method": methods[column],
        }
    return {
        b: dict(sorted(table[b].items(), key=lambda kv: _order(kv[1]["method"], kv[0]))) for b in _benchmarks(table)
    }


def milestone_tables(entries: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, float]]]:
    """Tables 2-5: benchmark -> column -> milestone -> success rate (mean over the column's runs)."""
    rates: dict[tuple[str, str, str], list[float]] = defaultdict(list)
    for entry in entries:
        for benchmark, record in entry["latest"].items():
            for milestone in record["milestones"]:
                rates[(benchmark, _column(entry), milestone["name"])].append(milestone["rate"])
    tables: dict[str, dict[str, dict[str, float]]] = {}
    for (benchmark, column, milestone), values in rates.items():
        tables.setdefault(benchmark, {}).setdefault(column, {})[milestone] = mean(values)
    return tables


def common_benchmarks(scores: dict[str, dict[str, float]]) -> tuple[list[str], dict[str, list[str]]]:
    """The benchmarks every column of ``scores`` (column -> benchmark -> score) has a score
    on, in the paper's order, and those left out: benchmark -> the columns without one."""
    present = {b for cells in scores.values() for b in cells}
    missing = {b: [c for c, cells in scores.items() if b not in cells] for b in present}
    return _benchmarks({b: None for b, lacking in missing.items() if not lacking}), {
        b: lacking for b, lacking in missing.items() if lacking
    }


def relative_gain(table: dict[str, dict[str, dict[str, Any]]]) -> dict[str, Any] | None:
    """The first CODE-SHARP column's benchmark-averaged score against the baseline with the
    best average, as the paper states its gain. Every column is averaged over the same
    benchmarks, those on which all of them have a score (``left_out``: the others, with
    the columns that lack them); None without CODE-SHARP, a baseline or a shared benchmark."""
    columns = {column: data["method"] for cells in table.values() for column, data in cells.items()}
    ours = next((c for c, m in columns.items() if m == "codesharp"), None)
    baselines = [c for c, m in columns.items() if m != "codesharp"]
    if ours is None or not baselines:
        return None
    scores = {c: {b: cells[c]["mean"] for b, cells in table.items() if c in cells} for c in [ours, *baselines]}
    shared, left_out = common_benchmarks(scores)
    if not shared:
        return None
    means = {c: mean(scores[c][b] for b in shared) for c in scores}
    best = max(baselines, key=lambda c: means[c])
    return {
        "codesharp": ours,
        "best_baseline": best,
        "benchmarks": shared,
        "left_out": left_out,
        "means": means,
        "codesharp_mean": means[ours],
        "baseline_mean": means[best],
        "gain_percent": 100 * (means[ours] - means[best]) / means[best] if means[best] > 0 else None,
    }


def paper_gain() -> float:
    """The relative gain Table 1's own figures give (CODE-SHARP against PPO on Craftax's rewards)."""
    ours = mean(cells["codesharp"][0] for cells in PAPER_TABLE1.values())
    best = max(mean(cells[m][0] for cells in PAPER_TABLE1.values()) for m in METHOD_ORDER[1:])
    return 100 * (ours - best) / best


def _order(method: str, column: str) -> tuple[int, str]:
    return (METHOD_ORDER.index(method) if method in METHOD_ORDER else len(METHOD_ORDER), column)


def _benchmarks(table) -> list[str]:
    return [b for b in BENCHMARKS if b in table] + sorted(b for b in table if b not in BENCHMARKS)


def comparison_markdown(entries: list[dict[str, Any]], table: dict, milestones: dict, gain: dict | None) -> list[str]:
    """Table 1 (ours beside the paper's), the relative gain, and Tables 2-5, as Markdown lines."""
    columns = list(dict.fromkeys(c for cells in table.values() for c in cells))
    lines = [
        "## Table 1: benchmark scores, mean (min, max) over runs",
        "",
        "| benchmark | "
        + " | ".join(columns)
        + " | paper: "
        + " | paper: ".join(METHOD_NAMES[m] for m in METHOD_ORDER)
        + " |",
        "|---|" + "---:|" * (len(columns) + len(METHOD_ORDER)),
    ]
    for benchmark, cells in table.items():
        ours = [_cell(cells[c]) if c in cells else "-" for c in columns]
        printed = [PAPER_TABLE1.get(benchmark, {}).get(m) for m in METHOD_ORDER]
        paper = [f"{v[0]:.2f} ({v[1]:.2f}, {v[2]:.2f})" if v else "-" for v in printed]
        lines.append(f"| {benchmark} | " + " | ".join(ours + paper) + " |")
    lines += [
        "",
        "Runs: " + "; ".join(f"{e['run']} ({e['agent']}, {e['preset']}, seed {e['seed']})" for e in entries),
        "",
    ]
    if gain is not None:
        percent = "n/a (the baseline scores 0)" if gain["gain_percent"] is None else f"{gain['gain_percent']:+.1f} %"
        lines += [
            f"Relative gain of {gain['codesharp']} over the best baseline, {gain['best_baseline']}, averaged over "
            f"{', '.join(gain['benchmarks'])}: {gain['codesharp_mean']:.2f} against {gain['baseline_mean']:.2f}, "
            f"{percent} (the paper's Table 1 gives {paper_gain():+.1f} %).",
            *left_out_line(gain["left_out"]),
            "",
        ]
    for benchmark, by_column in milestones.items():
        names = (
            [m.name for m in BENCHMARKS[benchmark].milestones]
            if benchmark in BENCHMARKS
            else list(dict.fromkeys(n for rates in by_column.values() for n in rates))
        )
        lines += [
            f"### {benchmark} milestones (success rate, mean over runs)",
            "",
            "| milestone | " + " | ".join(by_column) + " |",
            "|---|" + "---:|" * len(by_column),
        ]
        lines += [
            f"| {name} | "
            + " | ".join(f"{100 * rates[name]:.1f}%" if name in rates else "-" for rates in by_column.values())
            + " |"
            for name in names
        ]
        lines.append("")
    return lines


def left_out_line(left_out: dict[str, list[str]]) -> list[str]:
    """What the averages leave out, for every method alike, and why."""
    if not left_out:
        return []
    why = "; ".join(f"{b} (no score for {', '.join(columns)})" for b, columns in left_out.items())
    return [f"Left out of every average, as a method has no score there: {why}."]


def _cell(data: dict[str, Any]) -> str:
    if data["runs"] == 1:
        return f"{data['mean']:.2f}"
    return f"{data['mean']:.2f} ({data['min']:.2f}, {data['max']:.2f})"


def refinement_means(skills: list[dict[str, Any]]) -> dict[str, float | None]:
    """The refinement gain as the paper's §4 reports it, over the refined ``skills`` (rows
    of :func:`~codesharp_orchestrator.analysis.refinement_gain.refinement_gain`): ``mean_first`` and
    ``mean_elite`` (the mean success rates of the first versions and of the elites),
    ``mean_gain`` (the mean of the per-skill differences) and ``relative_gain_percent``
    (the elites' mean against the first versions', in percent; None when that is 0)."""
    if not skills:
        return {"mean_first": None, "mean_elite": None, "mean_gain": None, "relative_gain_percent": None}
    first = sum(s["first"]["rate"] for s in skills) / len(skills)
    elite = sum(s["elite"]["rate"] for s in skills) / len(skills)
    return {
        "mean_first": first,
        "mean_elite": elite,
        "mean_gain": elite - first,
        "relative_gain_percent": 100 * (elite - first) / first if first > 0 else None,
    }
