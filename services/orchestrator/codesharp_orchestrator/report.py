"""``codesharp report``: what a run produced, as Markdown with PNG figures and one JSON.

From the run's archive (served from its run directory, a running ``--archive-url``, or an
``--archive-file`` export): per-benchmark milestone rates with 95 % intervals (the layout
of the paper's Tables 2-5 / Figure 4a), benchmark scores over the run (Figure 4b / 5), the
skill DAG by level and category (Figure 3), archive growth, and each skill's success-rate
curve. ``report.json`` holds every number the figures show.
"""

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

from codesharp.evaluation.benchmarks import BENCHMARKS

CATEGORY_COLOURS = {"Navigation": "#4C72B0", "Survival": "#55A868", "Resource Gathering": "#C44E52",
                    "Crafting": "#8172B2", "Fighting": "#CCB974"}


def register(subparsers) -> None:
    rep = subparsers.add_parser("report", help="write a Markdown report with figures of a run")
    rep.add_argument("--run-dir", help="the run to report on (its archive is served for the report)")
    rep.add_argument("--archive-url", help="a running archive service instead")
    rep.add_argument("--archive-file", help="an archive export (codesharp archive export) instead")
    rep.add_argument("-o", "--output", required=True, help="directory for report.md, report.json and the figures")
    rep.add_argument("--json", action="store_true", help="print the report's JSON summary as the last line")
    rep.set_defaults(func=report_command)


def _document(args: argparse.Namespace) -> dict[str, Any]:
    from codesharp.clients.archive import ArchiveClient

    if args.archive_file:
        return json.loads(Path(args.archive_file).read_text())
    if args.archive_url:
        with ArchiveClient(args.archive_url, None, attempts=3) as client:
            return client.export()
    from codesharp_orchestrator.run import archive_service, load_settings

    settings = load_settings(Path(args.run_dir))
    archive = archive_service(settings, Path(args.run_dir) / "archive.log")
    try:
        with ArchiveClient(archive.start(), settings["token"], attempts=3) as client:
            return client.export()
    finally:
        archive.stop()


def report_command(args: argparse.Namespace) -> int:
    if not (args.run_dir or args.archive_url or args.archive_file):
        print("codesharp report: give --run-dir DIR, --archive-url URL or --archive-file FILE", file=sys.stderr)
        return 2
    if args.run_dir and not (Path(args.run_dir) / "run.json").exists():
        print(f"codesharp report: {args.run_dir} is not a run directory (no run.json)", file=sys.stderr)
        return 2
    try:
        document = _document(args)
    except (OSError, ValueError) as error:
        print(f"codesharp report: cannot read the archive: {error}", file=sys.stderr)
        return 2
    data = write_report(document, Path(args.output))
    print(f"codesharp report: wrote {Path(args.output) / 'report.md'}", file=sys.stderr)
    if args.json:
        print(json.dumps({"output": str(Path(args.output).absolute()), "skills": len(data["skills"]),
                          "evaluations": len(data["evaluations"]), "figures": data["figures"]}))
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


def report_data(document: dict[str, Any]) -> dict[str, Any]:
    """Every number of the report, from an archive export."""
    skills = sorted(document.get("skills", []), key=lambda s: s["index"])
    levels = skill_levels(skills)
    rates = defaultdict(list)
    for entry in document.get("success_rates", []):
        rates[entry["skill"]].append({"env_step": entry.get("env_step", 0), "value": entry["value"]})
    evaluations = sorted(document.get("evaluations", []), key=lambda e: (e["checkpoint_step"], e["id"]))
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
        "skills": [{"index": s["index"], "name": s["name"], "category": s["category"], "iteration": s["iteration"],
                    "level": levels[s["name"]], "versions": len(s["versions"]),
                    "success_rate": _elite(s).get("success_rate"),
                    "prerequisites": [c["prerequisite"] for c in _elite(s)["conditions"]]} for s in skills],
        "growth": cumulative,
        "success_rates": dict(rates),
        "proposals": dict(proposals),
        "evaluations": [{k: e[k] for k in ("benchmark", "checkpoint_step", "env_step", "iteration", "episodes",
                                           "max_steps", "score", "score_unfloored", "milestones", "coverage", "seed")}
                        for e in evaluations],
        "latest": {name: {"score": e["score"], "score_unfloored": e["score_unfloored"], "episodes": e["episodes"],
                          "checkpoint_step": e["checkpoint_step"], "milestones": e["milestones"]}
                   for name, e in latest.items()},
        "iterations": len(document.get("iterations", [])),
    }


# ------------------------------------------------------------------- the figures


def _milestone_figure(latest: dict, path: Path) -> None:
    import matplotlib.pyplot as plt

    names = [b for b in BENCHMARKS if b in latest]
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.2 + 0.45 * sum(len(latest[b]["milestones"]) for b in names)),
                             squeeze=False, gridspec_kw={"height_ratios": [len(latest[b]["milestones"]) for b in names]})
    for ax, name in zip(axes[:, 0], names, strict=True):
        milestones = latest[name]["milestones"]
        rates = [100 * m["rate"] for m in milestones]
        errors = [[100 * (m["rate"] - m["low"]) for m in milestones], [100 * (m["high"] - m["rate"]) for m in milestones]]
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


# ------------------------------------------------------------------- the report


def _markdown(data: dict[str, Any], figures: dict[str, str]) -> str:
    lines = ["# codesharp run report", "",
             f"{len(data['skills'])} skills after {data['iterations']} iterations; proposals by outcome: "
             + (", ".join(f"{k} {v}" for k, v in sorted(data["proposals"].items())) or "none"), ""]
    if data["latest"]:
        lines += ["## Benchmark scores (latest evaluation)", "",
                  "The score is the paper's (Table 1): the geometric mean of (1 + milestone success rate in percent), "
                  "minus 1, so a milestone no episode reached counts as 0 % without zeroing the rest; the geometric "
                  "mean column is the plain geometric mean of the rates in percent (0 as soon as one milestone is "
                  "never reached).", "",
                  "| benchmark | score | geometric mean | episodes | checkpoint |", "|---|---:|---:|---:|---:|"]
        for name, e in data["latest"].items():
            lines.append(f"| {name} | {e['score']:.2f} | {e['score_unfloored']:.2f} | {e['episodes']} | {e['checkpoint_step']} |")
        for name, e in data["latest"].items():
            lines += ["", f"### {name}", "", "| milestone | success | 95 % interval |", "|---|---:|---:|"]
            lines += [f"| {m['name']} | {100 * m['rate']:.1f}% | {100 * m['low']:.1f}-{100 * m['high']:.1f} |"
                      for m in e["milestones"]]
    else:
        lines += ["No benchmark evaluations yet: run `codesharp eval --run-dir DIR`.", ""]
    titles = {"milestones": "Milestone success rates", "scores": "Scores over the run", "dag": "The skill DAG",
              "growth": "Archive growth", "success_rates": "Success rates of the skills"}
    for key, file in figures.items():
        lines += ["", f"## {titles[key]}", "", f"![{titles[key]}]({file})"]
    lines += ["", "## Skills", "", "| index | skill | category | level | iteration | versions | ρ |",
              "|---:|---|---|---:|---:|---:|---:|"]
    for s in data["skills"]:
        rho = "-" if s["success_rate"] is None else f"{s['success_rate']:.2f}"
        lines.append(f"| {s['index']} | {s['name']} | {s['category']} | {s['level']} | {s['iteration']} | {s['versions']} | {rho} |")
    return "\n".join(lines) + "\n"


def write_report(document: dict[str, Any], output: Path) -> dict[str, Any]:
    """Write report.md, report.json and the figures to ``output``; returns the data."""
    import matplotlib

    matplotlib.use("Agg")
    output.mkdir(parents=True, exist_ok=True)
    data = report_data(document)
    figures = {}
    plots = [("milestones", data["latest"], _milestone_figure), ("scores", data["evaluations"], _score_figure),
             ("dag", data["skills"], _dag_figure), ("growth", data["growth"], _growth_figure),
             ("success_rates", data["success_rates"], _rates_figure)]
    for key, values, draw in plots:
        if values:
            draw(values, output / f"{key}.png")
            figures[key] = f"{key}.png"
    data["figures"] = figures
    (output / "report.json").write_text(json.dumps(data, indent=2, default=str))
    (output / "report.md").write_text(_markdown(data, figures))
    return data
