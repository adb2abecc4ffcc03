"""The offline backend: answers every FM role with no network and no model.

THIS IS NOT A FOUNDATION MODEL. It is a deterministic, rule-based stand-in (seeded per
call slot) so that the whole loop runs on a laptop and in CI. It knows a fixed Craftax
knowledge base, the skill library of :mod:`codesharp.sharp.library` (what each skill
needs and achieves, from the Overworld down to the Sewers), and writes its answers in
exactly the output formats real models are asked for, so the parsers, the sandbox and the
repair loop all run on them:

- proposer: a frontier skill of the sampled category, preferring shallow levels and, at a
  level, the key skills that much of the library builds on (another category when the
  sampled one has no frontier left). In the ``library`` mode the frontier
  is the library's skills whose prerequisites are all archived; in the default
  ``generative`` mode it also holds the skills :mod:`codesharp.fm.composer` builds from
  Craftax's vocabulary on what the archive's skills achieve. A failed proposal returns to
  the frontier when :mod:`codesharp.fm.retry` allows it (its prerequisites grew, or a
  cool-down passed; a bounded number of times);
- implementor: the template code of the proposal; on a first attempt it sometimes (a
  seeded ``defect_rate``) writes Python ``and`` on traced values, which the sandbox
  rejects, and fixes it when the error comes back, so the repair loop is exercised;
- judge: rejects duplicates (by success condition), candidates whose success condition the
  sandbox found holding in nearly every reset state (nothing to learn as a target), and
  candidates whose prerequisites the agent rarely masters, then ranks by prerequisite
  success rate, category balance over recent additions, a bonus for reaching a new level
  and one for opening the way to more skills (up to 2x: the library skills built on it);
  keeps at most two and names the reason for each one it rejects;
- mutator: applies the four heuristics mechanically (Crossover adds a synergy condition,
  Efficiency orders conditions by prerequisite depth, Simplicity drops a redundant
  condition, Hyperparameters raises a count threshold), never touching the success condition;
- planner: maps each milestone, in order, to the archive skill whose success condition best
  matches it, an uncovered one to the deepest archived skill on the library's way to it
  (a partial chain: never a goal the agent did not train on).
"""

import ast
import json
import random
import re
import time
from functools import cache
from typing import Any

from codesharp.evaluation.benchmarks import Milestone
from codesharp.evaluation.chains import chain_targets
from codesharp.fm.client import Completion, Recorder, request_key
from codesharp.fm.composer import composed_frontier, named_level
from codesharp.fm.retry import failure_key, normalised
from codesharp.fm.roles import RoleRequest
from codesharp.schemas.archive import FMCallCreate
from codesharp.sharp.library import LIBRARY
from codesharp.sharp.skill import ConditionSpec, SkillSpec

MODEL = "offline-rules-v1"
PROPOSERS = ("generative", "library")
RESET_LIMIT = 0.9  # the judge rejects a candidate whose success holds in this share of reset states
OPENS_CAP = 4  # skills built on a candidate beyond which the judge's preference for it stops growing
_LEVEL = re.compile(r"player_level\s*==\s*(\d)")


def _is_expression(text: str) -> bool:
    try:
        ast.parse(text.strip(), mode="eval")
        return True
    except SyntaxError:
        return False


@cache
def knowledge_base() -> dict[str, SkillSpec]:
    """The offline FM's library skills by name."""
    return {spec.name: spec for spec in LIBRARY}


@cache
def level_of(name: str) -> int:
    """The deepest level a library skill's success condition or prerequisites name."""
    spec = knowledge_base().get(name)
    if spec is None:
        return 0
    own = [int(m) for m in _LEVEL.findall(spec.success_condition)]
    return max(own + [level_of(p) for p in spec.prerequisites] + [0])


def _levels(archive: list[dict]) -> dict[str, int]:
    """Each archived skill's level: the deepest its own text or its prerequisites name."""
    by_name, levels = {s["name"]: s for s in archive}, {}

    def level(name: str, trail: frozenset = frozenset()) -> int:
        if name not in levels:
            skill = by_name[name]
            below = [
                level(c["prerequisite"], trail | {name})
                for c in skill["conditions"]
                if c["prerequisite"] in by_name and c["prerequisite"] not in trail
            ]
            levels[name] = max([named_level(skill), *below])
        return levels[name]

    for name in by_name:
        level(name)
    return levels


@cache
def opens(success_condition: str) -> int:
    """How many library skills build on a skill with this success condition (name one that
    achieves it as a prerequisite): what it opens the way to (MineWood: most of the tech tree)."""
    key = normalised(success_condition)
    achievers = {spec.name for spec in LIBRARY if normalised(spec.success_condition) == key}
    return sum(1 for spec in LIBRARY if achievers & set(spec.prerequisites))


def _key_skill(spec: SkillSpec) -> bool:
    """A skill much of the library builds on (MineWood, PlaceCraftingTable, MineStone...):
    the proposer offers it first at its level, as a model that knows the game would."""
    return opens(spec.success_condition) >= OPENS_CAP


def _opening(success_condition: str) -> float:
    """The judge's preference for a skill that opens the way to others: 1 to 2."""
    return 1.0 + min(opens(success_condition), OPENS_CAP) / OPENS_CAP


def _spec_level(spec: SkillSpec, levels: dict[str, int]) -> int:
    return max([named_level(spec), *(levels.get(p, level_of(p)) for p in spec.prerequisites)])


def _depth(name: str, prerequisites: dict[str, list[str]], seen: frozenset = frozenset()) -> int:
    if name in seen:
        return 0
    return 1 + max((_depth(p, prerequisites, seen | {name}) for p in prerequisites.get(name, [])), default=-1)


def _closure(name: str, prerequisites: dict[str, list[str]]) -> set[str]:
    found, stack = set(), list(prerequisites.get(name, []))
    while stack:
        node = stack.pop()
        if node not in found:
            found.add(node)
            stack.extend(prerequisites.get(node, []))
    return found


def _graph(archive: list[dict]) -> dict[str, list[str]]:
    return {s["name"]: [c["prerequisite"] for c in s["conditions"]] for s in archive}


def _conditions_block(conditions: list[tuple[str, str]]) -> str:
    if not conditions:
        return '"No implementation for a condition needed"'
    items = ",\n".join(f'    "Condition {i}": {json.dumps(list(pair))}' for i, pair in enumerate(conditions, start=1))
    return "{\n" + items + "\n}"


def proposal_text(spec: SkillSpec, reasoning: str) -> str:
    """``spec`` as a proposer's answer in the proposal format, after ``reasoning``."""
    return (
        f"{reasoning}\n\n</proposal_start>\n"
        f'"Skill Name": {json.dumps(spec.name)},\n"Skill Type": {json.dumps(spec.category)},\n'
        f'"Skill Description": {json.dumps(spec.description)},\n"Assigned Reward": "1",\n'
        f'"Success Condition": {json.dumps(spec.success_condition)},\n'
        f'"Starting Conditions": {_conditions_block([(c.condition, c.prerequisite) for c in spec.conditions])}\n'
        "</proposal_end>\n"
    )


class OfflineBackend:
    """Deterministic answers from ``seed`` and each call's slot; calls are recorded like
    real ones (``model`` is ``offline-rules-v1``, tokens 0)."""

    def __init__(
        self, seed: int = 0, recorder: Recorder | None = None, defect_rate: float = 0.2, proposer: str = "generative"
    ):
        if proposer not in PROPOSERS:
            raise ValueError(f"unknown offline proposer {proposer!r}; choose one of {', '.join(PROPOSERS)}")
        self.seed = seed
        self.recorder = recorder
        self.defect_rate = defect_rate
        self.proposer = proposer

    async def answer(self, request: RoleRequest) -> Completion:
        started = time.perf_counter()
        rng = random.Random(f"{self.seed}:{request.slot}")
        content, reasoning = getattr(self, f"_{request.role}")(request.payload, rng)
        completion = Completion(
            content=content, reasoning=reasoning, model=MODEL, latency_s=time.perf_counter() - started
        )
        if self.recorder is not None:
            await self.recorder(
                FMCallCreate(
                    role=request.role,
                    model=MODEL,
                    prompt_hash=request_key({"messages": request.messages}, request.slot),
                    request={"backend": "offline", "slot": request.slot},
                    response=content,
                    reasoning=reasoning,
                    latency_s=completion.latency_s,
                    iteration=request.iteration,
                )
            )
        return completion

    # -- proposer ------------------------------------------------------------------------
    def _proposer(self, payload: dict[str, Any], rng: random.Random) -> tuple[str, str]:
        archive = payload["archive"]
        frontier = self._frontier(payload)
        if not frontier:
            return (
                "Every skill I know is already in the archive or failed too recently; I have no proposal.",
                "frontier empty",
            )
        category, levels = payload["category"], _levels(archive)
        pool = [s for s in frontier if s.category == category] or frontier
        pool.sort(key=lambda s: (_spec_level(s, levels), not _key_skill(s), len(s.prerequisites), s.name))
        spec = rng.choices(pool[:3], weights=[3, 2, 1][: len(pool[:3])])[0]
        new = "" if spec.name in knowledge_base() else ", composed"
        retry = payload.get("retries", {}).get(failure_key(spec.name, spec.success_condition))
        reasoning = (
            f"Frontier of {len(frontier)} skills; {len(pool)} candidates for {category}; "
            f"chose {spec.name} (level {_spec_level(spec, levels)}{new})"
            + (f"; it failed before and may be tried again: {retry}." if retry else ".")
        )
        return proposal_text(spec, reasoning), reasoning

    def _frontier(self, payload: dict[str, Any]) -> list[SkillSpec]:
        """The library's skills whose prerequisites are archived, and in the generative mode
        the compositions the archive supports; neither any failed proposal that may not be
        proposed again yet (:mod:`codesharp.fm.retry`)."""
        archive = payload["archive"]
        names = {s["name"] for s in archive}
        successes = {normalised(s["success_condition"]) for s in archive}
        blocked = set(payload.get("blocked", []))
        frontier = [
            spec
            for spec in knowledge_base().values()
            if spec.name not in names
            and normalised(spec.success_condition) not in successes
            and all(p in names for p in spec.prerequisites)
            and failure_key(spec.name, spec.success_condition) not in blocked
        ]
        if self.proposer == "generative":
            frontier += composed_frontier(archive, blocked)
        return frontier

    # -- implementors --------------------------------------------------------------------
    def _write_class(
        self,
        name: str,
        category: str,
        description: str,
        success: str,
        conditions: list[dict],
        index: int,
        indices: dict[str, int],
        payload: dict,
        rng: random.Random,
    ) -> tuple[str, str]:
        unknown = [c["prerequisite"] for c in conditions if c["prerequisite"] not in indices]
        unusable = [c["condition"] for c in conditions if not _is_expression(c["condition"])]
        if unknown or not _is_expression(success) or unusable:
            why = (
                f"prerequisites {unknown} are not in the archive"
                if unknown
                else f"the conditions {unusable or [success]} are not code I can translate"
            )
            return f"I reject this proposal: {why}.", why
        spec = SkillSpec(
            name,
            category,
            description,
            success,
            tuple(ConditionSpec(c["condition"], c["prerequisite"]) for c in conditions),
        )
        code = spec.to_code(index, indices)
        reasoning = "template code"
        success_line = f"        success = {success}\n"
        if payload.get("attempt", 0) == 0 and " & " in success and rng.random() < self.defect_rate:
            code = code.replace(success_line, success_line.replace(" & ", " and ", 1))
            reasoning = "template code (first draft)"
        text = (
            f'</start_proposal>\n"Skill Name": {json.dumps(name)},\n"Skill Index": "{index}",\n'
            f'"Skill Description": {json.dumps(description)},\n"Skill Function": {json.dumps(code)}\n</end_proposal>\n'
        )
        return text, reasoning

    def _implementor(self, payload: dict[str, Any], rng: random.Random) -> tuple[str, str]:
        p = payload["proposal"]
        return self._write_class(
            p["name"],
            p["category"],
            p["description"],
            p["success_condition"],
            p["conditions"],
            payload["index"],
            payload["archive_indices"],
            payload,
            rng,
        )

    def _mutation_implementor(self, payload: dict[str, Any], rng: random.Random) -> tuple[str, str]:
        m = payload["mutation"]
        return self._write_class(
            m["name"],
            "",
            m["description"],
            payload["parent_success"],
            m["conditions"],
            payload["index"],
            payload["archive_indices"],
            payload,
            rng,
        )

    # -- judge ---------------------------------------------------------------------------
    def _judge(self, payload: dict[str, Any], rng: random.Random) -> tuple[str, str]:
        archive = payload["archive"]
        rates = {s["name"]: s["success_rate"] for s in archive}
        taken = {normalised(s["success_condition"]) for s in archive}
        recent = [s["category"] for s in sorted(archive, key=lambda s: s["index"])[-10:]]
        levels = _levels(archive)
        deepest = max(levels.values(), default=0)
        scored, rejected = [], {}
        for i, c in enumerate(payload["candidates"]):
            key = normalised(c["success_condition"])
            at_reset = c.get("success_at_reset")
            if c["name"] in rates or key in taken:
                rejected[i] = "not novel: the archive or an earlier candidate has this success condition"
                continue
            if not c.get("code"):
                rejected[i] = "no code"
                continue
            if at_reset is not None and at_reset >= RESET_LIMIT:
                rejected[i] = (
                    f"its success condition already holds in {at_reset:.0%} of the sandbox's reset states: "
                    "as a target it teaches nothing"
                )
                continue
            prerequisites = [x["prerequisite"] for x in c["conditions"]]
            feasibility = min((0.25 if rates.get(p) is None else rates[p] for p in prerequisites), default=1.0)
            if feasibility < 0.02:
                rejected[i] = f"its prerequisites are barely learned (success rate {feasibility:.2f})"
                continue
            taken.add(key)
            level = max([named_level(c), *(levels.get(p, 0) for p in prerequisites)])
            bonus = (1.5 if level > deepest else 1.0) * _opening(c["success_condition"])
            scored.append((feasibility * bonus / (1 + recent.count(c["category"])), i, c))
        scored.sort(key=lambda item: (-item[0], item[1]))
        chosen = scored[: payload.get("keep", 2)]
        for score, i, _ in scored[len(chosen) :]:
            rejected[i] = f"ranked below the kept candidates (score {score:.3f})"
        reasoning = "; ".join(
            [f"{i}: {why}" for i, why in sorted(rejected.items())]
            + [f"{i}: score {score:.3f}" for score, i, _ in chosen]
        )
        names = [c["name"] for c in payload["candidates"]]
        rejections = (
            ""
            if not rejected
            else (
                "</rejections_start>\n"
                + json.dumps(
                    [
                        {"Skill Names": names[i], "Proposal Index": i, "Decision Reason": why}
                        for i, why in sorted(rejected.items())
                    ],
                    indent=2,
                )
                + "\n</rejections_end>\n"
            )
        )
        if not chosen:
            return f"{reasoning}\n{rejections}Skill did not pass judgement", reasoning
        picks = [
            {
                "Skill Names": c["name"],
                "Proposal Index": i,
                "Decision Reason": f"feasible (score {score:.3f}) and new for category {c['category']}",
            }
            for score, i, c in chosen
        ]
        return (
            f"{reasoning}\n{rejections}</decision_start>\n{json.dumps(picks, indent=2)}\n</decision_end>\n",
            reasoning,
        )

    # -- mutator -------------------------------------------------------------------------
    _SYNERGIES = (
        ("cur.inventory.sword >= 1", "CraftWoodSword", ("Fighting",)),
        ("cur.inventory.pickaxe >= 1", "CraftWoodPickaxe", ("Resource Gathering",)),
        ("cur.player_food >= 4", "EatFood", ("Fighting", "Navigation", "Resource Gathering", "Crafting", "Survival")),
        (
            "cur.player_drink >= 4",
            "DrinkWater",
            ("Fighting", "Navigation", "Resource Gathering", "Crafting", "Survival"),
        ),
        ("cur.inventory.torches >= 1", "CraftTorch", ("Navigation", "Fighting")),
    )

    def _mutated_conditions(self, heuristic: str, parent: dict, archive: list[dict], rng: random.Random):
        graph = _graph(archive)
        conditions = [(c["condition"], c["prerequisite"]) for c in parent["conditions"]]
        names = set(graph)
        if heuristic == "Crossover":
            present = {cond for cond, _ in conditions}
            options = [
                (cond, skill)
                for cond, skill, cats in self._SYNERGIES
                if parent["category"] in cats
                and skill in names
                and skill != parent["name"]
                and cond not in present
                and parent["name"] not in _closure(skill, graph) | {skill}
            ]
            return [rng.choice(options)] + conditions if options else None
        if heuristic == "Efficiency":
            if len(conditions) < 2:
                return None
            ordered = sorted(conditions, key=lambda pair: _depth(pair[1], graph))
            return ordered if ordered != conditions else [conditions[1], conditions[0]] + conditions[2:]
        if heuristic == "Simplicity":
            for i, (_, skill) in enumerate(conditions):
                if any(skill in _closure(other, graph) for j, (_, other) in enumerate(conditions) if j != i):
                    return conditions[:i] + conditions[i + 1 :]
            return conditions[:-1] if conditions else None
        for i, (cond, skill) in enumerate(conditions):  # Hyperparameters
            match = re.search(r"(inventory\.\w+\s*>=\s*)(\d+)", cond)
            if match and int(match.group(2)) < 9:
                raised = cond[: match.start(2)] + str(int(match.group(2)) + 1) + cond[match.end(2) :]
                return conditions[:i] + [(raised, skill)] + conditions[i + 1 :]
        return None

    def _mutator(self, payload: dict[str, Any], rng: random.Random) -> tuple[str, str]:
        parent, heuristic, number = payload["parent"], payload["heuristic"], payload["mutation_index"]
        conditions = self._mutated_conditions(heuristic, parent, payload["archive"], rng)
        if conditions is None:
            reason = f"{heuristic} has nothing to change in {parent['name']}"
            return f"{reason}; no mutation.", reason
        reasoning = f"{heuristic}: conditions {[c for _, c in conditions]}"
        text = (
            f"{reasoning}\n</mutation_start>\n"
            f'"Skill Name": {json.dumps(parent["name"])},\n"Mutation Name": "{parent["name"]}{heuristic}{number}",\n'
            f'"Skill Index": "{parent["index"]}",\n"Mutation Index": "{number}",\n'
            f'"Skill Description": {json.dumps(parent["description"])},\n"Assigned Reward": "1",\n'
            f'"Mutation Description": {json.dumps(f"{heuristic} applied to the conditions")},\n'
            f'"Success Condition": {json.dumps(parent["success_condition"])},\n'
            f'"Mutation Starting Conditions": {_conditions_block(conditions)}\n</mutation_end>\n'
        )
        return text, reasoning

    # -- planner -------------------------------------------------------------------------
    def _planner(self, payload: dict[str, Any], rng: random.Random) -> tuple[str, str]:
        """Each milestone mapped, in order, to the archive skill whose success condition
        best matches it (:func:`codesharp.evaluation.matching.cover`), or where none does to
        the deepest archived skill on the way to it (a partial chain,
        :func:`codesharp.evaluation.chains.chain_targets`), so the agent only ever pursues
        goals it trained on; its condition is the milestone's state condition. The success
        condition is the last milestone's predicate."""
        milestones = [Milestone(m["name"], "", m["predicate"], m["state"]) for m in payload["milestones"]]
        if not milestones:
            return "There are no milestones to plan for.", "no milestones"
        targets = chain_targets(milestones, payload["archive"])
        conditions = [
            {"condition": m.state, "prerequisite": target}
            for m, (_, target) in zip(milestones, targets, strict=True)
            if target is not None
        ]
        stand_ins = [(c.milestone, target) for c, target in targets if c.skill is None]
        reasoning = (
            f"milestones -> {[(c.milestone, c.skill) for c, _ in targets]}; "
            f"uncovered, approached through: {stand_ins or 'none'}"
        )
        text, _ = self._write_class(
            "BenchmarkSolver",
            "Benchmark",
            f"Reach the {payload['benchmark']} milestones in order.",
            milestones[-1].predicate,
            conditions,
            payload["index"],
            payload["archive_indices"],
            {"attempt": 1},
            rng,
        )
        return f"{reasoning}\n{text.replace('class Skill:', 'class BenchmarkSolver:')}", reasoning
