"""Failures are context, not bans: a failed proposal may be proposed again once the agent has
grown (its prerequisites' rates rose by the margin, or a cool-down passed), a bounded number
of times; the proposer sees the verdict, the offline proposer follows it, and the proposal
that repeats a failure records why (on real archives: SQLite and PostgreSQL)."""

import asyncio

import pytest
from test_loop_context import proposer_prompt, read_context

from codesharp.fm.offline import OfflineBackend
from codesharp.fm.retry import RULE, verdict
from codesharp.fm.roles import Roles
from codesharp.schemas import archive as s
from codesharp.schemas.fm import ProposalParsed
from codesharp.sharp.library import library_by_name
from codesharp_orchestrator.phases.discovery import proposal_payload

LIBRARY = library_by_name()
TABLE = LIBRARY["PlaceCraftingTable"]


def test_a_failure_may_be_retried_when_its_prerequisites_grew_or_after_the_cool_down():
    then = {"MineWood": 0.05}
    assert not verdict(1, 4, then, {"MineWood": 0.05 + RULE.margin / 2}, 5).allowed
    grown = verdict(1, 4, then, {"MineWood": 0.05 + RULE.margin}, 5)
    assert grown.allowed and "MineWood 0.05 -> 0.25" in grown.reason
    assert verdict(1, 4, then, {"MineWood": 0.0}, 4 + RULE.cooldown).allowed
    assert not verdict(1, 4, {}, {}, 4 + RULE.cooldown - 1).allowed  # no prerequisites: the cool-down alone
    # The weakest prerequisite decides; an untried one counts 0.
    assert not verdict(1, 4, {"A": 0.1, "B": 0.1}, {"A": 0.9, "B": None}, 5).allowed
    # Unmeasured when it failed: no baseline to have grown from, only the cool-down counts.
    assert not verdict(1, 4, {"A": None}, {"A": 0.9}, 5).allowed
    assert verdict(1, 4, {"A": None}, {"A": 0.9}, 7).reason == "3 iterations since it failed (cool-down 3)"
    assert not verdict(RULE.max_failures, 4, then, {"MineWood": 1.0}, 50).allowed  # bounded


def _spec_skill(name: str, iteration: int = 0) -> s.SkillCreate:
    spec = LIBRARY[name]
    return s.SkillCreate(
        name=name,
        category=spec.category,
        description=spec.description,
        iteration=iteration,
        version=s.VersionCreate(
            code=f"class Skill:  # {name}\n    pass\n",
            success_condition=spec.success_condition,
            conditions=[s.ConditionCreate(condition=c.condition, prerequisite=c.prerequisite) for c in spec.conditions],
        ),
    )


def _table_failed(client, iteration: int, wood_rate: float) -> None:
    client.create_proposal(
        s.ProposalCreate(
            iteration=iteration,
            name=TABLE.name,
            category=TABLE.category,
            description=TABLE.description,
            status=s.ProposalStatus.learnability_failed,
            learnability_rate=0.0,
            reason="after training, 0/64 <= tau_learn",
            payload={"success_condition": TABLE.success_condition, "prerequisite_rates": {"MineWood": wood_rate}},
        )
    )


def _proposed(ctx, mode: str, slots: int = 6) -> list[str]:
    outcomes = asyncio.run(Roles(OfflineBackend(proposer=mode), "").propose(ctx, ["Crafting"] * slots, ctx.iteration))
    return [o.proposal.name for o in outcomes if o.proposal is not None]


@pytest.fixture
def wood_archive(client):
    for name in ("FindTree", "FindLake", "FindCow", "MineWood"):
        client.create_skill(_spec_skill(name))
    _table_failed(client, iteration=4, wood_rate=0.05)
    return client


def _wood_rate(client, value: float) -> None:
    client.record_success_rates([s.SuccessRateIn(skill="MineWood", value=value, episodes=64)])


def test_a_failed_skill_is_not_proposed_again_until_the_agent_has_grown(wood_archive, archive):
    _wood_rate(wood_archive, 0.1)
    ctx = read_context(archive.url, 5)
    (verdict_now,) = ctx.retries().values()
    assert not verdict_now.allowed and "cool-down" in verdict_now.reason
    for mode in ("library", "generative"):
        assert TABLE.name not in _proposed(ctx, mode)
    text = proposer_prompt(ctx, "Crafting")
    assert "PlaceCraftingTable" in text and "do not repeat yet" in text


def test_a_failed_skill_is_proposed_again_once_its_prerequisites_grew(wood_archive, archive):
    _wood_rate(wood_archive, 0.6)
    ctx = read_context(archive.url, 5)
    (allowed,) = ctx.retries().values()
    assert allowed.allowed and "MineWood 0.05 -> 0.60" in allowed.reason
    assert "MAY BE PROPOSED AGAIN" in ctx.failed_text()
    assert _proposed(ctx, "library") == [TABLE.name] * 6  # the one crafting skill on MineWood
    assert TABLE.name in _proposed(ctx, "generative")
    # The proposal that repeats it records why, and the rates it is made with.
    proposal = ProposalParsed(
        name=TABLE.name,
        category=TABLE.category,
        description=TABLE.description,
        success_condition=TABLE.success_condition,
        conditions=[{"condition": "cur.inventory.wood >= 2", "prerequisite": "MineWood"}],
    )
    payload = proposal_payload(proposal, ctx)
    assert payload["prerequisite_rates"] == {"MineWood": pytest.approx(0.6)}
    assert payload["retry"].startswith("retry of a failed proposal: its prerequisites grew")


def test_a_failed_skill_is_proposed_again_after_the_cool_down(wood_archive, archive):
    _wood_rate(wood_archive, 0.05)
    ctx = read_context(archive.url, 4 + RULE.cooldown)
    (allowed,) = ctx.retries().values()
    assert allowed.allowed and "cool-down" in allowed.reason
    assert _proposed(ctx, "library") == [TABLE.name] * 6


def test_retries_are_bounded_per_skill(wood_archive, archive):
    for iteration in range(5, 4 + RULE.max_failures):
        _table_failed(wood_archive, iteration, wood_rate=0.05)
    _wood_rate(wood_archive, 0.9)
    ctx = read_context(archive.url, 20)
    (blocked,) = ctx.retries().values()
    assert not blocked.allowed and f"failed {RULE.max_failures} times" in blocked.reason
    for mode in ("library", "generative"):
        assert TABLE.name not in _proposed(ctx, mode)
