"""Rendering of a skill into the pseudo-code that FMs read (paper Figure 2, Section K)."""

from collections.abc import Sequence
from typing import Protocol


class ConditionLike(Protocol):
    condition: str
    prerequisite: str


def render_pseudocode(
    name: str,
    success_condition: str,
    conditions: Sequence[ConditionLike],
    assigned_reward: float = 1.0,
) -> str:
    """Render a SHARP skill as Figure-2 pseudo-code.

    Each environment condition is shown as "not (condition)? -> Prerequisite", in the
    order the traversal of Eq. 2 checks them.
    """
    lines = [name, "Environment Condition Functions"]
    if not conditions:
        lines.append("  (none)")
    for position, cond in enumerate(conditions, start=1):
        lines.append(f"  C{position}: not ({cond.condition})? -> {cond.prerequisite}")
    lines += [
        "Success Condition Function",
        f"  {success_condition}?: reward = {assigned_reward:g} done = True",
        "  else: reward = 0.0 done = False",
        f"  return {name}ID, reward, done",
    ]
    return "\n".join(lines)
