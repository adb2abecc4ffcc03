"""When a failed proposal may be proposed again: failures are context, not bans.

A skill the agent could not learn yet (or whose code never passed the checks) is worth
another try once the agent has grown. Proposals are grouped by what they are about, their
success condition (:func:`failure_key`); a group that failed may be proposed again when

- the weakest of its prerequisites has gained at least :attr:`RetryRule.margin` in success
  rate since its last failure (the rates the proposal was made with, recorded on it; when
  one of them was not measured yet, there is no baseline and only the cool-down counts), or
- :attr:`RetryRule.cooldown` iterations have passed since its last failure,

and it has failed fewer than :attr:`RetryRule.max_failures` times. The proposer's prompt
shows each failure with this verdict; the offline proposer follows it, and the loop records
on a proposal that repeats a failure why it was allowed (:func:`retry_note`).
"""

import ast
from collections.abc import Mapping, Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class RetryRule:
    """When a skill that failed its learnability test may be proposed again: once its
    weakest prerequisite has gained ``margin``, or ``cooldown`` iterations after its last
    failure, until it has failed ``max_failures`` times."""

    margin: float = 0.2
    """Gain of the weakest prerequisite's success rate (absolute) that earns a retry."""
    cooldown: int = 3
    """Iterations after the last failure that earn a retry whatever the rates."""
    max_failures: int = 4
    """Failures after which the skill is not proposed again."""


RULE = RetryRule()


def normalised(expression: str) -> str:
    """An expression's syntax tree as text: equal for the same condition written differently."""
    try:
        return ast.dump(ast.parse(expression.strip(), mode="eval"))
    except SyntaxError:
        return " ".join(expression.split())


def failure_key(name: str, success_condition: str) -> str:
    """What a proposal is about: its success condition (normalised), else its name."""
    return normalised(success_condition) if success_condition.strip() else f"name:{name}"


@dataclass(frozen=True)
class RetryVerdict:
    """Whether a failed skill may be proposed again, and why (recorded on the proposal)."""

    allowed: bool
    reason: str


def weakest(rates: Mapping[str, float | None], names: Sequence[str]) -> float | None:
    """The lowest success rate among ``names`` (an untried skill counts 0); None without names."""
    return min((rates.get(n) or 0.0 for n in names), default=None)


def verdict(
    failures: int,
    last_iteration: int,
    rates_then: Mapping[str, float | None],
    rates_now: Mapping[str, float | None],
    iteration: int,
    rule: RetryRule = RULE,
) -> RetryVerdict:
    """Whether a skill that failed ``failures`` times, last in ``last_iteration`` with its
    prerequisites at ``rates_then``, may be proposed in ``iteration`` (rates ``rates_now``)."""
    if failures >= rule.max_failures:
        return RetryVerdict(False, f"failed {failures} times: not to be proposed again")
    names = sorted(rates_then)
    # A prerequisite not yet measured when the skill failed gives no baseline to grow from.
    measured = all(rates_then[n] is not None for n in names)
    then, now = (weakest(rates_then, names) if measured else None), weakest(rates_now, names)
    if then is not None and now is not None and now - then >= rule.margin - 1e-9:
        grown = ", ".join(f"{n} {rates_then[n] or 0:.2f} -> {rates_now.get(n) or 0:.2f}" for n in names)
        return RetryVerdict(True, f"its prerequisites grew since it failed ({grown})")
    waited = iteration - last_iteration
    if waited >= rule.cooldown:
        return RetryVerdict(True, f"{waited} iterations since it failed (cool-down {rule.cooldown})")
    growth = "" if then is None else f", and its weakest prerequisite gained {now - then:+.2f} of {rule.margin}"
    return RetryVerdict(False, f"failed {waited} iteration(s) ago (cool-down {rule.cooldown}){growth}")
