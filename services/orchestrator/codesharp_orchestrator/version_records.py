"""What the archive records of a certified skill: the success condition and the conditions
its code evaluates, each with the prerequisite the sandbox traced, and where that differs
from the proposal (or mutation) the code was written for."""

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from codesharp.fm.parsers import same_expression
from codesharp.schemas import archive as s
from codesharp.sharp.code_facts import code_facts


@dataclass(frozen=True)
class CertifiedRecord:
    success_condition: str
    conditions: list[s.ConditionCreate]
    mismatch: list[str]  # empty when the code does what its proposal said


def certified_record(
    code: str, prerequisites: Sequence[int], names: Mapping[int, str], proposed_success: str, proposed: Sequence
) -> CertifiedRecord:
    """The record of ``code``, whose condition ``i`` the sandbox traced to the skill at index
    ``prerequisites[i]`` (``names`` maps archive indices to names). ``proposed_success`` and
    ``proposed`` (conditions with ``condition`` and ``prerequisite``) are what the proposal
    said; an expression the code computes without one (a multi-statement helper) keeps the
    proposal's text."""
    facts = code_facts(code)
    success = facts.success or proposed_success
    mismatch = []
    if facts.success is not None and not same_expression(facts.success, proposed_success):
        mismatch.append(f"success condition: the code checks {facts.success!r}, the proposal said {proposed_success!r}")
    if len(prerequisites) != len(proposed):
        mismatch.append(f"conditions: the code has {len(prerequisites)}, the proposal {len(proposed)}")
    conditions = []
    for i, index in enumerate(prerequisites):
        said = proposed[i] if i < len(proposed) else None
        expression = facts.conditions[i] if i < len(facts.conditions) else None
        text = expression or (said.condition if said is not None else f"condition {i + 1} (see the code)")
        name = names.get(index) or (said.prerequisite if said is not None else None)
        if name is None:  # an index the archive no longer holds (quarantined since the check)
            mismatch.append(f"condition {i + 1}: its prerequisite, index {index}, is not in the archive")
            continue
        conditions.append(s.ConditionCreate(condition=text, prerequisite=name))
        if said is None:
            continue
        if said.prerequisite != name:
            mismatch.append(
                f"condition {i + 1}: the code's prerequisite is {name}, the proposal said {said.prerequisite}"
            )
        if expression is not None and not same_expression(expression, said.condition):
            mismatch.append(f"condition {i + 1}: the code checks {expression!r}, the proposal said {said.condition!r}")
    return CertifiedRecord(success, conditions, mismatch)
