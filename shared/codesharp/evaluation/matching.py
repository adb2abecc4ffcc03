"""Which archive skill achieves a milestone: matching success conditions to milestone
predicates by what they test (pure Python, on the syntax tree).

An expression's *subjects* are the state fields it reads (``inventory.pickaxe``,
``monsters_killed[1]``, ``player_level``) and the enum members it names
(``BlockType.DIAMOND``, ``PassiveMobType.BAT``); its *details* are the numbers a field is
compared with (``inventory.pickaxe`` with 2), rises and falls of a field between ``prev``
and ``cur``, and the helpers it calls. A skill covers a milestone when its success
condition shares a subject with the milestone's predicate or state condition (or, for a
milestone about the level alone, is about the same level alone), compares no shared field
with other numbers only, and their overlap (subjects weigh twice) is at
least :data:`COVERAGE`. The offline planner
maps milestones this way, and every evaluation reports the mapping, so a user sees which
milestones the archive has no skill for.
"""

import ast
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

COVERAGE = 0.4
#: Fields that say where or how strong the player is, not what a condition is about: they
#: are never subjects (a level still shows in the details, e.g. ``player_level`` with 1).
CONTEXT = frozenset({"player_level", "player_dexterity", "player_strength", "player_intelligence"})
_OPS = {ast.GtE: ">=", ast.Gt: ">", ast.LtE: "<=", ast.Lt: "<", ast.Eq: "==", ast.NotEq: "!="}
_ENUMS = ("BlockType", "ItemType", "MobType", "PassiveMobType", "MeleeMobType", "RangedMobType", "IntrinsicType")


@dataclass(frozen=True)
class Features:
    """What a success condition or milestone state reads: the subjects (items, blocks,
    levels, intrinsics) and their details, for matching one against the other."""

    subjects: frozenset[str]
    details: frozenset[str]
    floors: frozenset[str] = frozenset()
    """The ``field:number`` details that are lower bounds (``cur.field >= number``)."""


def _root(node: ast.AST) -> str | None:
    while isinstance(node, ast.Attribute | ast.Subscript):
        node = node.value
    return node.id if isinstance(node, ast.Name) else None


def _field(node: ast.AST) -> str | None:
    """``cur.inventory.wood`` -> ``inventory.wood``; ``cur.monsters_killed[1]`` -> with index."""
    if isinstance(node, ast.Subscript):
        base = _field(node.value)
        index = node.slice
        if base and isinstance(index, ast.Constant) and isinstance(index.value, int):
            return f"{base}[{index.value}]"
        return base
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name) and node.id in ("cur", "prev") and parts:
        return ".".join(reversed(parts))
    return None


def _number(node: ast.AST) -> float | None:
    if isinstance(node, ast.Constant) and isinstance(node.value, int | float) and not isinstance(node.value, bool):
        return node.value
    return None


# Helpers that read one field, and the field each enum member of IntrinsicType names.
_HELPER_FIELDS = {"has_eaten_food": "player_food"}
_INTRINSIC_FIELDS = {
    "HEALTH": "player_health",
    "FOOD": "player_food",
    "WATER": "player_drink",
    "DRINK": "player_drink",
    "ENERGY": "player_energy",
    "MANA": "player_mana",
}


def _comparison(node: ast.Compare) -> str | None:
    left, right, op = node.left, node.comparators[0], type(node.ops[0])
    name = _field(left)
    if name is None:
        return None
    where = "prev." if _root(left) == "prev" else ""
    if (value := _number(right)) is not None:
        return f"{where}{name}:{value:g}"
    if _field(right) == name and op in (ast.Gt, ast.Lt):
        rises = (op is ast.Gt) == (_root(left) == "cur")
        return f"{name}:{'rise' if rises else 'fall'}"
    return None


def _floor(node: ast.Compare, detail: str) -> bool:
    return isinstance(node.ops[0], ast.GtE) and _root(node.left) == "cur" and not detail.endswith(("rise", "fall"))


def features(expression: str) -> Features:
    """The subjects and details of a condition expression (empty when it does not parse)."""
    try:
        tree = ast.parse(expression.strip(), mode="eval")
    except SyntaxError:
        return Features(frozenset(), frozenset())
    subjects, details, floors = set(), set(), set()
    inner = {id(n.value) for n in ast.walk(tree) if isinstance(n, ast.Attribute | ast.Subscript)}
    for node in ast.walk(tree):
        if (name := _field(node)) is not None:
            if id(node) in inner:  # part of a longer field (``cur.inventory`` in ``cur.inventory.wood``)
                continue
            subjects.add(name)
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in _ENUMS:
            subjects.add(
                _INTRINSIC_FIELDS.get(node.attr, "")
                if node.value.id == "IntrinsicType"
                else f"{node.value.id}.{node.attr}"
            )
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            details.add(node.func.id)
            if node.func.id in _HELPER_FIELDS:
                subjects.add(_HELPER_FIELDS[node.func.id])
        if isinstance(node, ast.Compare) and len(node.ops) == 1 and (detail := _comparison(node)):
            details.add(detail)
            if _floor(node, detail):
                floors.add(detail)
    return Features(frozenset(x for x in subjects if x and x not in CONTEXT), frozenset(details), frozenset(floors))


def _values(f: Features) -> dict[str, set[str]]:
    found: dict[str, set[str]] = {}
    for detail in f.details:
        field, _, value = detail.rpartition(":")
        if field and value not in ("rise", "fall"):
            found.setdefault(field, set()).add(value)
    return found


def _implies(b: Features, a: Features, field: str, va: set[str], vb: set[str]) -> bool:
    """``b`` bounds ``field`` from below at least as high as ``a`` does (eight kills imply two)."""
    floors_a = {v for v in va if f"{field}:{v}" in a.floors}
    floors_b = {v for v in vb if f"{field}:{v}" in b.floors}
    return floors_a == va and floors_b == vb and min(map(float, vb)) >= max(map(float, va))


def contradicts(a: Features, b: Features) -> bool:
    """True when both compare the same field with numbers, share none of them and ``b``
    (the skill) does not imply ``a`` (the milestone) by a higher lower bound (level 1 against
    level 0; a wooden pickaxe wanted, but not a stone one), or one has a field rise where
    the other has it fall."""
    va, vb = _values(a), _values(b)
    opposite = any(d.replace(":rise", ":fall") in b.details for d in a.details if d.endswith(":rise")) or any(
        d.replace(":fall", ":rise") in b.details for d in a.details if d.endswith(":fall")
    )
    return opposite or any(not (va[k] & vb[k]) and not _implies(b, a, k, va[k], vb[k]) for k in va.keys() & vb.keys())


def _related(wanted: Features, skill: Features) -> bool:
    """They are about the same thing: a shared subject, or, for a milestone about the level
    alone (descending), a skill about the level alone with the same level."""
    if wanted.subjects:
        return bool(wanted.subjects & skill.subjects)
    levels = {d for d in wanted.details if d.startswith("player_level:")}
    return not skill.subjects and bool(levels & skill.details)


def overlap(a: Features, b: Features) -> float:
    """Weighted Jaccard overlap (subjects count twice) of two feature sets."""
    shared = 2 * len(a.subjects & b.subjects) + len(a.details & b.details)
    union = 2 * len(a.subjects | b.subjects) + len(a.details | b.details)
    return shared / union if union else 0.0


def match_score(milestone, success_condition: str) -> float:
    """How well a skill with ``success_condition`` achieves ``milestone`` (0 when they
    share no subject)."""
    skill = features(success_condition)
    best = 0.0
    for expression in (milestone.predicate, milestone.state):
        wanted = features(expression)
        if _related(wanted, skill) and not contradicts(wanted, skill):
            best = max(best, overlap(wanted, skill))
    return best


@dataclass(frozen=True)
class Coverage:
    """The archive skill that best achieves a benchmark milestone, with its match score."""

    milestone: str
    skill: str | None
    """The archive skill that best achieves it, or None (uncovered)."""
    score: float


def cover(milestones: Sequence, skills: Iterable[dict]) -> list[Coverage]:
    """For each milestone, the skill (``{"name", "success_condition", "success_rate"}``)
    whose success condition best matches it, ties broken by success rate then name."""
    skills = list(skills)
    found = []
    for milestone in milestones:
        scored = [
            (match_score(milestone, s["success_condition"]), s.get("success_rate") or 0.0, s["name"]) for s in skills
        ]
        best = max(scored, key=lambda t: (t[0], t[1], [-ord(c) for c in t[2]]), default=(0.0, 0.0, None))
        found.append(Coverage(milestone.name, best[2] if best[0] >= COVERAGE else None, round(best[0], 3)))
    return found
