"""Partial chains: what a solver targets for a milestone no archive skill covers.

The agent has trained on the archive's skills only, so a solver that hands a milestone to
no skill leaves the agent on a goal it has never seen. The paper's planner may prepare and
approximate instead; we do so with the library's knowledge of Craftax: the library skill
that achieves the milestone names what it needs (a wooden pickaxe: wood, and a table
nearby), and the milestone's *stand-in* is the deepest of those prerequisites (in the
library's own prerequisite graph) that an archive skill achieves: the table when the
archive can place one, else the wood. Where the library knows no way to the milestone, the
stand-in is the target before it (the agent keeps to the chain it was on), and for a first
milestone the archive skill the agent succeeds at most often.
"""

from collections.abc import Sequence
from functools import cache

from codesharp.evaluation.benchmarks import Milestone
from codesharp.evaluation.matching import COVERAGE, Coverage, cover, match_score
from codesharp.sharp.library import library_by_name
from codesharp.sharp.skill import SkillSpec


@cache
def _library_depth(name: str) -> int:
    spec = library_by_name()[name]
    return 1 + max((_library_depth(p) for p in spec.prerequisites), default=-1)


def _closure(spec: SkillSpec) -> set[str]:
    library, found, stack = library_by_name(), set(), list(spec.prerequisites)
    while stack:
        name = stack.pop()
        if name not in found:
            found.add(name)
            stack.extend(library[name].prerequisites)
    return found


def on_the_way(milestone: Milestone) -> list[SkillSpec]:
    """The library skills that lead to ``milestone``, the deepest first: the prerequisites
    (transitively) of the library skill that best achieves it (none when none does)."""
    library = library_by_name()
    scored = [(match_score(milestone, spec.success_condition), spec.name) for spec in library.values()]
    score, best = max(scored, key=lambda pair: (pair[0], -_library_depth(pair[1])), default=(0.0, None))
    if best is None or score < COVERAGE:
        return []
    return sorted((library[n] for n in _closure(library[best])), key=lambda s: (-_library_depth(s.name), s.name))


def _achieving(spec: SkillSpec, skills: Sequence[dict]) -> str | None:
    """The archive skill that achieves what library skill ``spec`` does, if any."""
    wanted = Milestone(spec.name, "", spec.success_condition, spec.success_condition)
    (found,) = cover([wanted], skills)
    return found.skill


def stand_in(milestone: Milestone, skills: Sequence[dict]) -> str | None:
    """The deepest archive skill on the library's way to ``milestone`` (None: none known)."""
    for spec in on_the_way(milestone):
        if (name := _achieving(spec, skills)) is not None:
            return name
    return None


def chain_targets(milestones: Sequence[Milestone], skills: Sequence[dict]) -> list[tuple[Coverage, str | None]]:
    """Each milestone's coverage and the skill a solver should hand it to: the covering
    skill, else its :func:`stand_in`, else the previous milestone's target, else (first
    milestone) the archive skill with the highest success rate; None only without skills."""
    skills = list(skills)
    fallback = max(skills, key=lambda s: (s.get("success_rate") or 0.0, -s.get("index", 0)), default=None)
    targets, previous = [], None if fallback is None else fallback["name"]
    for milestone, covered in zip(milestones, cover(milestones, skills), strict=True):
        target = covered.skill or stand_in(milestone, skills) or previous
        targets.append((covered, target))
        previous = target
    return targets
