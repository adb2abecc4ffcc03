"""``codesharp report``: what runs produced, as Markdown with PNG figures and one JSON.

From a run's archive (served from its run directory, a running ``--archive-url``, or an
``--archive-file`` export): per-benchmark milestone rates with 95 % intervals (the layout
of the paper's Tables 2-5 / Figure 4a), benchmark scores over the run (Figure 4b / 5) with
the archive's average complexity and the solvers' (Figure 7), the ablations (Table 9,
Figure 6), the refinement gain (§3.4), the skill DAG by level and category (Figure 3),
archive growth, and each skill's success-rate curve. With several ``--run-dir`` (CODE-SHARP
runs of several seeds, baselines), Table 1 and Tables 2-5 set them side by side
(:mod:`codesharp_orchestrator.analysis.comparison`). ``report.json`` holds every number the figures show.
"""

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path
from statistics import mean
from typing import Any

from codesharp.cli_options import add_json_option
from codesharp.clients.archive import ArchiveClient
from codesharp.evaluation.benchmarks import BENCHMARKS
from codesharp.run_settings import RunSettings
from codesharp.schemas.evaluations import ABLATION, ABLATION_VARIANTS, CODESHARP
from codesharp_orchestrator.analysis.comparison import (
    PAPER_REFINEMENT,
    PAPER_TABLE9,
    common_benchmarks,
    comparison_markdown,
    left_out_line,
    milestone_tables,
    refinement_means,
    relative_gain,
    run_entry,
    table1,
)
from codesharp_orchestrator.commands.rundir import archive_service, is_run_dir, load_settings

CATEGORY_COLOURS = {
    "Navigation": "#4C72B0",
    "Survival": "#55A868",
    "Resource Gathering": "#C44E52",
    "Crafting": "#8172B2",
    "Fighting": "#CCB974",
}


def register(subparsers) -> None:
    rep = subparsers.add_parser("report", help="write a Markdown report with figures of a run")
    rep.add_argument(
        "--run-dir",
        action="append",
        help="a run to report on (its archive is served for the report); "
        "several: set side by side as Table 1 (seeds of one method and preset as mean, min, max)",
    )
    rep.add_argument("--archive-url", help="a running archive service instead")
    rep.add_argument("--archive-file", help="an archive export (codesharp archive export) instead")
    rep.add_argument("-o", "--output", required=True, help="directory for report.md, report.json and the figures")
    add_json_option(rep)
    rep.set_defaults(func=report_command)


def _documents(args: argparse.Namespace) -> list[tuple[RunSettings | None, dict[str, Any]]]:
    """(settings, archive export) of each run reported on (settings: None for a bare archive)."""

    if args.archive_file:
        return [(None, json.loads(Path(args.archive_file).read_text()))]
    if args.archive_url:
        with ArchiveClient(args.archive_url, None, attempts=3) as client:
            return [(None, client.export())]

    found = []
    for run_dir in args.run_dir:
        settings = load_settings(Path(run_dir))
        archive = archive_service(settings, Path(run_dir) / "archive.log")
        try:
            with ArchiveClient(archive.start(), settings.token, attempts=3) as client:
                found.append((settings, client.export()))
        finally:
            archive.stop()
    return found


def report_command(args: argparse.Namespace) -> int:
    if not (args.run_dir or args.archive_url or args.archive_file):
        print("codesharp report: give --run-dir DIR, --archive-url URL or --archive-file FILE", file=sys.stderr)
        return 2
    for run_dir in args.run_dir or ():
        if not is_run_dir(run_dir):
            print(f"codesharp report: {run_dir} is not a run directory (no run.json)", file=sys.stderr)
            return 2
    try:
        runs = _documents(args)
    except (OSError, ValueError) as error:
        print(f"codesharp report: cannot read the archive: {error}", file=sys.stderr)
        return 2
    data = write_report(runs[0][1], Path(args.output), runs=runs)
    print(f"codesharp report: wrote {Path(args.output) / 'report.md'}", file=sys.stderr)
    if args.json:
        print(
            json.dumps(
                {
                    "output": str(Path(args.output).absolute()),
                    "skills": len(data["skills"]),
                    "evaluations": len(data["evaluations"]),
                    "figures": data["figures"],
                }
            )
        )
    return 0


# ------------------------------------------------------------------- the numbers


def _elite(skill: dict) -> dict:
    return next((v for v in skill["versions"] if v.get("is_elite")), skill["versions"][-1])


def skill_levels(skills: list[dict]) -> dict[str, int]:
    """Level of each skill in the DAG: 0 without prerequisites, else 1 + the deepest one."""
    prerequisites = {s["name"]: [c["prerequisite"] for c in _elite(s)["conditions"]] for s in skills}
    levels: dict[str, int] = {}

    def level(name: str, trail: frozenset = frozenset()) -> int:
        if name not in levels:
            parents = [p for p in prerequisites.get(name, []) if p not in trail and p in prerequisites]
            levels[name] = 1 + max((level(p, trail | {name}) for p in parents), default=-1)
        return levels[name]

    for name in prerequisites:
        level(name)
    return levels


def _latest_by(records: list[dict], key) -> dict:
    """The last record (in ``records``' order) of each ``key(record)``."""
    return {key(r): r for r in records}


def ablation_table(evaluations: list[dict], own: dict[str, float]) -> dict[str, Any] | None:
    """Table 9 as the paper computes it: the CODE-SHARP row is the run's own agent (``own``:
    its latest score per benchmark), then each replayed variant, ``full`` among them as the
    control that shows what replaying alone costs. Every row is averaged over the same
    benchmarks (those all rows have a score on; ``left_out``: the others), and its decrease
    is from the run's own row (from ``full`` when the run has no score of its own). None
    without ablation records."""
    latest = _latest_by(
        [e for e in evaluations if e.get("agent", "").startswith(ABLATION)],
        lambda e: (e["agent"][len(ABLATION) :], e["benchmark"]),
    )
    if not latest:
        return None
    scores = {CODESHARP: dict(own)} if own else {}
    for variant in (v for v in ABLATION_VARIANTS if any(k[0] == v for k in latest)):
        scores[variant] = {b: e["score"] for (v, b), e in latest.items() if v == variant}
    shared, left_out = common_benchmarks(scores)
    reference = next(iter(scores))
    rows = {
        name: {"benchmarks": cells, "average": mean(cells[b] for b in shared) if shared else None}
        for name, cells in scores.items()
    }
    for name, row in rows.items():
        row["decrease"] = None if row["average"] is None else row["average"] - rows[reference]["average"]
        row["paper_average"] = PAPER_TABLE9.get(name)
    return {"rows": rows, "benchmarks": shared, "left_out": left_out, "reference": reference}


def over_time(evaluations: list[dict], document: dict[str, Any]) -> dict[str, Any] | None:
    """The scores over the run (Figure 5), each with the mean complexity C(σ) of the skills
    its solver chains, and the archive's average complexity per iteration (Figure 7)."""
    # deferred: JAX, Flax and Craftax load only when the command runs (not for --help)
    from codesharp_orchestrator.history import ArchiveHistory

    timed = [e for e in evaluations if e.get("iteration") is not None]
    if not document.get("skills"):
        return None
    history = ArchiveHistory.of(document)
    complexity = {t: history.complexity_at(t) for t in range(history.iterations + 1)}
    names = {s["index"]: s["name"] for s in document["skills"]}
    benchmarks: dict[str, list] = defaultdict(list)
    for e in _latest_by(timed, lambda e: (e["benchmark"], e["iteration"])).values():
        used = [complexity[e["iteration"]].get(names.get(i)) for i in (e.get("planner") or {}).get("prerequisites", [])]
        used = [c for c in used if c is not None]
        benchmarks[e["benchmark"]].append(
            {
                "iteration": e["iteration"],
                "env_step": e["env_step"],
                "score": e["score"],
                "solver_complexity": sum(used) / len(used) if used else None,
            }
        )
    return {
        "benchmarks": {b: sorted(points, key=lambda p: p["iteration"]) for b, points in benchmarks.items()},
        "complexity": [
            {"iteration": t, "average": sum(c.values()) / len(c) if c else 0.0, "skills": len(c)}
            for t, c in complexity.items()
        ],
    }


def _with_means(refinement: dict[str, Any] | None) -> dict[str, Any] | None:
    """A refinement analysis with its means over the skills (older records lack them)."""
    return None if refinement is None else {**refinement, **refinement_means(refinement["skills"])}


def latest_analysis(document: dict[str, Any], kind: str) -> dict[str, Any] | None:
    """The payload of the latest analysis of ``kind`` in the export ``document`` (highest
    checkpoint step), or None."""
    found = [a for a in document.get("analyses", []) if a["kind"] == kind]
    return max(found, key=lambda a: (a["checkpoint_step"], a["id"]))["payload"] if found else None


def report_data(document: dict[str, Any]) -> dict[str, Any]:
    """Every number of the report, from an archive export."""
    skills = sorted(document.get("skills", []), key=lambda s: s["index"])
    levels = skill_levels(skills)
    rates = defaultdict(list)
    for entry in document.get("success_rates", []):
        rates[entry["skill"]].append({"env_step": entry.get("env_step", 0), "value": entry["value"]})
    everything = sorted(document.get("evaluations", []), key=lambda e: (e["checkpoint_step"], e["id"]))
    evaluations = [e for e in everything if e.get("agent", CODESHARP) == CODESHARP]
    latest = {}
    for e in evaluations:
        latest[e["benchmark"]] = e
    growth = defaultdict(int)
    for skill in skills:
        growth[skill["iteration"]] += 1
    cumulative, total = [], 0
    for iteration in sorted(growth):
        total += growth[iteration]
        cumulative.append({"iteration": iteration, "skills": total})
    proposals = defaultdict(int)
    for p in document.get("proposals", []):
        proposals[p["status"]] += 1
    return {
        "skills": [
            {
                "index": s["index"],
                "name": s["name"],
                "category": s["category"],
                "iteration": s["iteration"],
                "level": levels[s["name"]],
                "versions": len(s["versions"]),
                "success_rate": _elite(s).get("success_rate"),
                "prerequisites": [c["prerequisite"] for c in _elite(s)["conditions"]],
            }
            for s in skills
        ],
        "growth": cumulative,
        "success_rates": dict(rates),
        "proposals": dict(proposals),
        "evaluations": [
            {
                k: e.get(k)
                for k in (
                    "agent",
                    "benchmark",
                    "checkpoint_step",
                    "env_step",
                    "iteration",
                    "episodes",
                    "max_steps",
                    "score",
                    "score_unfloored",
                    "milestones",
                    "coverage",
                    "seed",
                )
            }
            for e in evaluations
        ],
        "ablations": ablation_table(everything, {name: e["score"] for name, e in latest.items()}),
        "over_time": over_time(evaluations, document),
        "refinement": _with_means(latest_analysis(document, "refinement")),
        "latest": {
            name: {
                "score": e["score"],
                "score_unfloored": e["score_unfloored"],
                "episodes": e["episodes"],
                "checkpoint_step": e["checkpoint_step"],
                "milestones": e["milestones"],
            }
            for name, e in latest.items()
        },
        "iterations": len(document.get("iterations", [])),
    }


# ------------------------------------------------------------------- the figures


def _milestone_figure(latest: dict, path: Path) -> None:
    import matplotlib.pyplot as plt

    names = [b for b in BENCHMARKS if b in latest]
    fig, axes = plt.subplots(
        len(names),
        1,
        figsize=(8, 2.2 + 0.45 * sum(len(latest[b]["milestones"]) for b in names)),
        squeeze=False,
        gridspec_kw={"height_ratios": [len(latest[b]["milestones"]) for b in names]},
    )
    for ax, name in zip(axes[:, 0], names, strict=True):
        milestones = latest[name]["milestones"]
        rates = [100 * m["rate"] for m in milestones]
        errors = [
            [100 * (m["rate"] - m["low"]) for m in milestones],
            [100 * (m["high"] - m["rate"]) for m in milestones],
        ]
        ax.barh(range(len(milestones)), rates, xerr=errors, color="#4C72B0", capsize=3)
        ax.set_yticks(range(len(milestones)), [m["name"] for m in milestones])
        ax.invert_yaxis()
        ax.set_xlim(0, 100)
        ax.set_title(f"{name}: score {latest[name]['score']:.2f} ({latest[name]['episodes']} episodes)", fontsize=10)
    axes[-1, 0].set_xlabel("milestone success rate (%), 95 % Wilson interval")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _score_figure(evaluations: list[dict], path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    by_benchmark = defaultdict(list)
    for e in evaluations:
        by_benchmark[e["benchmark"]].append(e)
    for name, points in by_benchmark.items():
        ax.plot([p["env_step"] for p in points], [p["score"] for p in points], marker="o", label=name)
    ax.set_xlabel("environment steps of the evaluated checkpoint")
    ax.set_ylabel("benchmark score (Table 1)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _dag_figure(skills: list[dict], path: Path) -> None:
    import matplotlib.pyplot as plt
    import networkx as nx

    graph = nx.DiGraph()
    for s in skills:
        graph.add_node(s["name"], level=s["level"], category=s["category"])
    for s in skills:
        for p in s["prerequisites"]:
            graph.add_edge(p, s["name"])
    positions = nx.multipartite_layout(graph, subset_key="level", align="horizontal", scale=1.0)
    width = max(6.0, 0.9 * max(sum(1 for s in skills if s["level"] == lv) for lv in {s["level"] for s in skills}))
    fig, ax = plt.subplots(figsize=(min(width, 30), 1.4 + 1.3 * (1 + max(s["level"] for s in skills))))
    colours = [CATEGORY_COLOURS.get(graph.nodes[n]["category"], "#999999") for n in graph.nodes]
    nx.draw_networkx_edges(graph, positions, ax=ax, alpha=0.35, arrows=True, arrowsize=8)
    nx.draw_networkx_nodes(graph, positions, ax=ax, node_color=colours, node_size=260)
    nx.draw_networkx_labels(graph, positions, ax=ax, font_size=6)
    for category, colour in CATEGORY_COLOURS.items():
        ax.scatter([], [], color=colour, label=category)
    ax.legend(loc="upper left", fontsize=7, frameon=False)
    ax.set_title("skill DAG by level (prerequisite depth) and category")
    ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _growth_figure(growth: list[dict], path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.step([g["iteration"] for g in growth], [g["skills"] for g in growth], where="post", marker="o")
    ax.set_xlabel("iteration")
    ax.set_ylabel("skills in the archive")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _rates_figure(rates: dict[str, list[dict]], path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.set_prop_cycle(color=plt.cm.tab20.colors, marker=["."] * 20)  # one colour a skill, up to 20
    for name, points in sorted(rates.items()):
        points = sorted(points, key=lambda p: p["env_step"])
        ax.plot([p["env_step"] for p in points], [p["value"] for p in points], label=name)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("success rate ρ")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=6, ncol=2, loc="upper left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _over_time_figure(timeline: dict[str, Any], path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, (by_iteration, by_steps, complexity) = plt.subplots(1, 3, figsize=(13, 3.8))
    for name, points in timeline["benchmarks"].items():
        by_iteration.plot([p["iteration"] for p in points], [p["score"] for p in points], marker="o", label=name)
        by_steps.plot([p["env_step"] for p in points], [p["score"] for p in points], marker="o", label=name)
        solved = [p for p in points if p["solver_complexity"] is not None]
        complexity.plot(
            [p["iteration"] for p in solved],
            [p["solver_complexity"] for p in solved],
            marker="x",
            linestyle="--",
            label=f"{name} solver",
        )
    archive = timeline["complexity"]
    complexity.plot([c["iteration"] for c in archive], [c["average"] for c in archive], color="black", label="archive")
    for ax, xlabel, ylabel in (
        (by_iteration, "iteration", "benchmark score (Table 1)"),
        (by_steps, "environment steps", "benchmark score (Table 1)"),
        (complexity, "iteration", "mean complexity C(σ)"),
    ):
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _bars_figure(groups: dict[str, dict[str, float]], path: Path, ylabel: str) -> None:
    """One panel per benchmark, a bar per column (variant or method)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(groups), figsize=(3.4 * len(groups), 3.6), squeeze=False)
    for ax, (benchmark, bars) in zip(axes[0], groups.items(), strict=True):
        ax.bar(range(len(bars)), list(bars.values()), color=plt.cm.tab10.colors[: len(bars)])
        ax.set_xticks(range(len(bars)), list(bars), rotation=35, ha="right", fontsize=7)
        ax.set_title(benchmark, fontsize=10)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _ablation_bars(table: dict[str, Any]) -> dict[str, dict[str, float]]:
    rows = table["rows"]
    benchmarks = list(dict.fromkeys(b for row in rows.values() for b in row["benchmarks"]))
    return {b: {v: row["benchmarks"][b] for v, row in rows.items() if b in row["benchmarks"]} for b in benchmarks}


def _table1_bars(table: dict[str, Any]) -> dict[str, dict[str, float]]:
    return {b: {column: data["mean"] for column, data in cells.items()} for b, cells in table.items()}


# ------------------------------------------------------------------- the report


def _markdown(data: dict[str, Any], figures: dict[str, str]) -> str:
    lines = [
        "# codesharp run report",
        "",
        f"{len(data['skills'])} skills after {data['iterations']} iterations; proposals by outcome: "
        + (", ".join(f"{k} {v}" for k, v in sorted(data["proposals"].items())) or "none"),
        "",
    ]
    if data["latest"]:
        lines += [
            "## Benchmark scores (latest evaluation)",
            "",
            "The score is the paper's (Table 1): the geometric mean of (1 + milestone success rate in percent), "
            "minus 1, so a milestone no episode reached counts as 0 % without zeroing the rest; the geometric "
            "mean column is the plain geometric mean of the rates in percent (0 as soon as one milestone is "
            "never reached).",
            "",
            "| benchmark | score | geometric mean | episodes | checkpoint |",
            "|---|---:|---:|---:|---:|",
        ]
        for name, e in data["latest"].items():
            lines.append(
                f"| {name} | {e['score']:.2f} | {e['score_unfloored']:.2f} | {e['episodes']} | {e['checkpoint_step']} |"
            )
        for name, e in data["latest"].items():
            lines += ["", f"### {name}", "", "| milestone | success | 95 % interval |", "|---|---:|---:|"]
            lines += [
                f"| {m['name']} | {100 * m['rate']:.1f}% | {100 * m['low']:.1f}-{100 * m['high']:.1f} |"
                for m in e["milestones"]
            ]
    else:
        lines += ["No benchmark evaluations yet: run `codesharp eval --run-dir DIR`.", ""]
    lines += _analysis_markdown(data)
    titles = {
        "milestones": "Milestone success rates",
        "scores": "Scores over the run",
        "dag": "The skill DAG",
        "growth": "Archive growth",
        "success_rates": "Success rates of the skills",
        "over_time": "The archive over time: scores and complexity (Figures 5 and 7)",
        "ablations": "Ablations per benchmark (Figure 6)",
        "table1": "Table 1 as bars",
    }
    for key, file in figures.items():
        lines += ["", f"## {titles[key]}", "", f"![{titles[key]}]({file})"]
    lines += [
        "",
        "## Skills",
        "",
        "| index | skill | category | level | iteration | versions | ρ |",
        "|---:|---|---|---:|---:|---:|---:|",
    ]
    for s in data["skills"]:
        rho = "-" if s["success_rate"] is None else f"{s['success_rate']:.2f}"
        lines.append(
            f"| {s['index']} | {s['name']} | {s['category']} | {s['level']} | {s['iteration']} "
            f"| {s['versions']} | {rho} |"
        )
    return "\n".join(lines) + "\n"


def _analysis_markdown(data: dict[str, Any]) -> list[str]:
    """Table 1 and Tables 2-5 of the runs, Table 9, the scores over time and the refinement gain."""

    lines = []
    if data.get("table1"):
        lines += [""] + comparison_markdown(
            data["runs"], data["table1"], data["milestone_tables"], data["relative_gain"]
        )
    if data["ablations"]:
        lines += _table9_markdown(data["ablations"])
    if data["over_time"] and data["over_time"]["benchmarks"]:
        lines += [
            "## Scores over the run",
            "",
            "| benchmark | iteration | env steps | score | solver's mean C(σ) |",
            "|---|---:|---:|---:|---:|",
        ]
        for name, points in data["over_time"]["benchmarks"].items():
            lines += [
                f"| {name} | {p['iteration']} | {p['env_step']} | {p['score']:.2f} | "
                + ("-" if p["solver_complexity"] is None else f"{p['solver_complexity']:.2f}")
                + " |"
                for p in points
            ]
        lines.append("")
    if data["refinement"]:
        gain = data["refinement"]
        lines += [
            "## Refinement gain (§3.4)",
            "",
            f"Zero-shot success of each refined skill's first version and of its elite, the same agent on the same "
            f"{gain['episodes']} worlds ({gain['max_steps']} steps).",
            "",
            "| skill | first version | elite | gain |",
            "|---|---:|---:|---:|",
        ]
        for row in gain["skills"]:
            first, elite = row["first"], row["elite"]
            lines.append(
                f"| {row['skill']} | v{row['first_version']}: {100 * first['rate']:.1f}% "
                f"[{100 * first['low']:.1f}, {100 * first['high']:.1f}] | v{row['elite_version']}: "
                f"{100 * elite['rate']:.1f}% [{100 * elite['low']:.1f}, {100 * elite['high']:.1f}] | "
                f"{100 * row['gain']:+.1f} |"
            )
        lines += ["", _refinement_means(gain), ""]
    return lines


TABLE9_LABELS = {CODESHARP: "CODE-SHARP (the run's own agent)", "full": "full (replayed: the control)"}


def _table9_markdown(table: dict[str, Any]) -> list[str]:
    bars = _ablation_bars(table)
    reference = TABLE9_LABELS.get(table["reference"], table["reference"])
    lines = [
        "## Ablations (Table 9)",
        "",
        f"Average over {', '.join(table['benchmarks']) or 'no benchmark every row has'}; the decrease is from "
        f"{reference}. The paper's CODE-SHARP row is its run's own Table 1 average; the replayed full agent "
        "shows what replaying the archive alone costs.",
        *left_out_line(table["left_out"]),
        "",
        "| condition | average score | absolute decrease | paper: average | " + " | ".join(bars) + " |",
        "|---|---:|---:|---:|" + "---:|" * len(bars),
    ]
    for name, row in table["rows"].items():
        average = "-" if row["average"] is None else f"{row['average']:.2f}"
        decrease = "—" if name == table["reference"] or row["decrease"] is None else f"{row['decrease']:+.2f}"
        paper = "-" if row["paper_average"] is None else f"{row['paper_average']:.2f}"
        cells = [f"{row['benchmarks'][b]:.2f}" if b in row["benchmarks"] else "-" for b in bars]
        label = TABLE9_LABELS.get(name, name)
        lines.append(f"| {label} | {average} | {decrease} | {paper} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def _refinement_means(summary: dict[str, Any]) -> str:
    if summary["mean_first"] is None:
        return "No skill was refined."
    relative = summary["relative_gain_percent"]
    return (
        f"Mean success of the first versions {100 * summary['mean_first']:.2f} %, of the elites "
        f"{100 * summary['mean_elite']:.2f} %: {100 * summary['mean_gain']:+.2f} percentage points, a relative gain "
        f"of {'n/a (the first versions never succeed)' if relative is None else f'{relative:+.1f} %'} (the paper, "
        f"§4: {PAPER_REFINEMENT[0]:.2f} % to {PAPER_REFINEMENT[1]:.2f} %, "
        f"{100 * (PAPER_REFINEMENT[1] - PAPER_REFINEMENT[0]) / PAPER_REFINEMENT[0]:+.1f} %)."
    )


def _run_entries(runs: list[tuple[RunSettings | None, dict[str, Any]]]) -> list[dict[str, Any]]:
    """Table 1's entries: each run's own agent (a bare archive: each agent it holds but ablations)."""

    entries = []
    for settings, document in runs:
        if settings is not None:
            entries.append(
                run_entry(settings.path.name, settings.agent or CODESHARP, settings.preset, settings.seed, document)
            )
            continue
        agents = dict.fromkeys(e.get("agent", CODESHARP) for e in document.get("evaluations", []))
        entries += [
            run_entry("archive", agent, "-", 0, document) for agent in agents if not agent.startswith("ablation:")
        ]
    return [e for e in entries if e["latest"]]


def write_report(
    document: dict[str, Any], output: Path, runs: list[tuple[RunSettings | None, dict[str, Any]]] | None = None
) -> dict[str, Any]:
    """Write report.md, report.json and the figures to ``output``; returns the data.
    ``document`` is the run reported on in full; ``runs`` ((settings, export) pairs, it
    among them) are set side by side as Table 1."""
    import matplotlib

    matplotlib.use("Agg")
    output.mkdir(parents=True, exist_ok=True)
    data = report_data(document)
    entries = _run_entries(runs or [(None, document)])
    data.update(runs=entries, table1=table1(entries), milestone_tables=milestone_tables(entries))
    data["relative_gain"] = relative_gain(data["table1"])
    figures = {}
    plots = [
        ("milestones", data["latest"], _milestone_figure),
        ("scores", data["evaluations"], _score_figure),
        (
            "over_time",
            data["over_time"] if data["over_time"] and data["over_time"]["benchmarks"] else None,
            _over_time_figure,
        ),
        (
            "ablations",
            data["ablations"] and _ablation_bars(data["ablations"]),
            lambda v, path: _bars_figure(v, path, "score (Table 1)"),
        ),
        (
            "table1",
            len({c for cells in data["table1"].values() for c in cells}) > 1 and _table1_bars(data["table1"]),
            lambda v, path: _bars_figure(v, path, "score, mean over runs"),
        ),
        ("dag", data["skills"], _dag_figure),
        ("growth", data["growth"], _growth_figure),
        ("success_rates", data["success_rates"], _rates_figure),
    ]
    for key, values, draw in plots:
        if values:
            draw(values, output / f"{key}.png")
            figures[key] = f"{key}.png"
    data["figures"] = figures
    (output / "report.json").write_text(json.dumps(data, indent=2, default=str))
    (output / "report.md").write_text(_markdown(data, figures))
    return data
