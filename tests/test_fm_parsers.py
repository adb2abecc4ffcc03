"""The role parsers on answers written the way real models write them."""

import json
import subprocess
import sys

import pytest
from fm_answers import (
    IMPLEMENTATION_ESCAPED,
    IMPLEMENTATION_RAW,
    IMPLEMENTATION_REFUSAL,
    IMPLEMENTATION_UNQUOTED,
    JUDGE_PYTHONIC,
    JUDGE_REFUSAL,
    MUTATION,
    PLAN,
    PROPOSAL_CLEAN,
    PROPOSAL_NO_END_NO_CONDITIONS,
    PROPOSAL_NO_SUCCESS,
    PROPOSAL_PYTHONIC,
    PROPOSAL_UNKNOWN_PREREQUISITE,
)
from sandbox_cases import PAPER_SKILLS

from codesharp.fm import parsers
from codesharp.fm.parsers import ParseError

KNOWN = ["FindTree", "FindStone", "MineWood", "PlaceCraftingTable", "CraftWoodPickaxe"]


def test_clean_proposal_with_reasoning():
    (proposal,) = parsers.parse_proposals(PROPOSAL_CLEAN, KNOWN).proposals
    assert proposal.name == "CraftWoodPickaxe" and proposal.category == "Crafting" and proposal.reward == 1.0
    assert proposal.success_condition == "cur.inventory.pickaxe >= 1"
    assert [(c.condition, c.prerequisite) for c in proposal.conditions] == [
        ("cur.inventory.wood >= 1", "MineWood"),
        ("is_near_block(cur, BlockType.CRAFTING_TABLE.value)", "PlaceCraftingTable"),
    ]


def test_pythonic_proposal_in_fences_with_comments_and_trailing_commas():
    (proposal,) = parsers.parse_proposals(PROPOSAL_PYTHONIC, KNOWN).proposals
    assert proposal.name == "MineStone" and proposal.category == "Resource Gathering"
    assert [c.prerequisite for c in proposal.conditions] == ["CraftWoodPickaxe", "FindStone"]


def test_missing_end_marker_and_placeholder_conditions():
    (proposal,) = parsers.parse_proposals(PROPOSAL_NO_END_NO_CONDITIONS).proposals
    assert proposal.name == "FindStone" and proposal.category == "Navigation" and proposal.conditions == []


@pytest.mark.parametrize(
    "text, message",
    [
        (PROPOSAL_UNKNOWN_PREREQUISITE, "unknown prerequisite 'ChopWoodFast'"),
        (PROPOSAL_NO_SUCCESS, "no success condition"),
        ("I would like to propose mining diamonds.", "no skill proposal in the answer"),
        (PROPOSAL_CLEAN.replace('"Crafting"', '"Cooking"'), "unknown skill category"),
        (PROPOSAL_CLEAN.replace('"CraftWoodPickaxe"', '"!!!"'), "not a usable name"),
    ],
)
def test_proposals_that_mean_nothing_are_refused(text, message):
    with pytest.raises(ParseError, match=message):
        parsers.parse_proposals(text, KNOWN)


@pytest.mark.parametrize("text", [IMPLEMENTATION_ESCAPED, IMPLEMENTATION_RAW, IMPLEMENTATION_UNQUOTED])
def test_implementation_code_in_every_wrapping(text):
    parsed = parsers.parse_implementation(text)
    assert parsed.name == "MineWood" and parsed.index == 4
    assert parsed.code.strip() == PAPER_SKILLS["MineWood"].strip()


def test_implementation_without_code_is_refused():
    with pytest.raises(ParseError, match="no skill code"):
        parsers.parse_implementation(IMPLEMENTATION_REFUSAL)
    with pytest.raises(ParseError, match="defines no class"):
        parsers.parse_implementation(
            '</start_proposal>\n"Skill Name": "X",\n"Skill Function": "return 1"\n</end_proposal>'
        )


def test_judge_pythonic_list_and_refusal():
    answer = parsers.parse_judge(JUDGE_PYTHONIC, ["CraftWoodPickaxe", "MineWood", "FindStone"])
    assert [(s.name, s.proposal_index) for s in answer.selected] == [("CraftWoodPickaxe", 0), ("FindStone", 2)]
    assert parsers.parse_judge(JUDGE_REFUSAL).selected == []


def test_judge_rejections_are_read_and_never_taken_for_picks():
    rejections = (
        "</rejections_start>\n[{'Skill Names': 'MineWood', 'Proposal Index': 1, "
        "'Decision Reason': 'holds at reset'}, {'Proposal Index': 7, 'Decision Reason': 'no such'}]\n"
        "</rejections_end>\n"
    )
    answer = parsers.parse_judge(rejections + JUDGE_PYTHONIC, ["CraftWoodPickaxe", "MineWood", "FindStone"])
    assert [s.proposal_index for s in answer.selected] == [0, 2] and answer.rejected == {1: "holds at reset"}
    refused = parsers.parse_judge(rejections + "Skill did not pass judgement", ["CraftWoodPickaxe", "MineWood"])
    assert refused.selected == [] and refused.rejected == {1: "holds at reset"}
    broken = parsers.parse_judge(
        "</rejections_start> [{'Proposal Index': </rejections_end>\n" + JUDGE_PYTHONIC,
        ["CraftWoodPickaxe", "MineWood", "FindStone"],
    )
    assert len(broken.selected) == 2 and broken.rejected == {}  # a malformed block only loses its reasons


def test_judge_index_is_mended_by_name_and_checked():
    mended = parsers.parse_judge(JUDGE_PYTHONIC, ["MineWood", "CraftWoodPickaxe", "X", "FindStone"])
    assert [s.proposal_index for s in mended.selected] == [1, 3]
    with pytest.raises(ParseError, match="does not exist"):
        parsers.parse_judge(JUDGE_PYTHONIC.replace("'FindStone'", "'Other'"), ["CraftWoodPickaxe", "MineWood"])
    three = JUDGE_PYTHONIC.replace("]\n</decision_end>", "{'Skill Names': 'A', 'Proposal Index': 1},]\n</decision_end>")
    with pytest.raises(ParseError, match="at most 2"):
        parsers.parse_judge(three)
    with pytest.raises(ParseError):
        parsers.parse_judge("</decision_start> [{'Skill Names': 'A', 'Proposal Index': </decision_end>")


def test_mutation_must_keep_the_success_condition():
    parsed = parsers.parse_mutation(
        MUTATION, ["FindStone", "CraftWoodPickaxe"], "(cur.inventory.stone > prev.inventory.stone)"
    )
    assert parsed.mutation_name == "MineStoneNearTable" and parsed.index == 9 and parsed.mutation_index == 3
    assert [c.prerequisite for c in parsed.conditions] == ["FindStone", "CraftWoodPickaxe"]
    with pytest.raises(ParseError, match="changes the success condition"):
        parsers.parse_mutation(MUTATION, None, "cur.inventory.stone >= 1")


def test_mutated_code_success_is_checked_mechanically():
    code = PAPER_SKILLS["MineStone"]
    parsers.check_success_kept(code, "cur.inventory.stone >= (1)")
    with pytest.raises(ParseError, match="must be exactly the parent's"):
        parsers.check_success_kept(code.replace("stone >= 1\n", "stone >= 2\n"), "cur.inventory.stone >= 1")
    helper = code.replace("success = cur.inventory.stone >= 1", "success = self._done(prev, cur)") + (
        "\n    def _done(self, prev, cur):\n        return cur.inventory.stone >= 1\n"
    )
    parsers.check_success_kept(helper, "cur.inventory.stone >= 1")


def test_plan():
    plan = parsers.parse_plan(PLAN)
    assert plan.name == "BenchmarkSolver" and "class BenchmarkSolver" in plan.code


@pytest.mark.parametrize(
    "garbage",
    [
        "",
        "\x00\x01\x02",
        "}{" * 500,
        "</proposal_start>" * 50,
        "🙂" * 1000,
        '</proposal_start>\n"Skill Name": ' + "[" * 5000,
    ],
)
def test_gibberish_never_crashes(garbage):
    for parse in (
        parsers.parse_proposals,
        parsers.parse_implementation,
        parsers.parse_judge,
        parsers.parse_mutation,
        parsers.parse_plan,
    ):
        with pytest.raises(ParseError):
            parse(garbage)


def test_hostile_answers_become_parse_errors_never_other_exceptions():
    deep = PROPOSAL_CLEAN.replace('"Assigned Reward": "1"', '"Assigned Reward": ' + "[" * 100000 + "]" * 100000)
    huge_index = JUDGE_PYTHONIC.replace("'Proposal Index': '0'", "'Proposal Index': '" + "7" * 5000 + "'")
    absurd_reward = PROPOSAL_CLEAN.replace('"Assigned Reward": "1"', '"Assigned Reward": "' + "9" * 5000 + '"')
    for parse, text in (
        (parsers.parse_proposals, deep),
        (parsers.parse_judge, huge_index),
        (parsers.parse_proposals, absurd_reward),
        (parsers.parse_proposals, PROPOSAL_CLEAN.replace('"Assigned Reward": "1"', '"Assigned Reward": "1e38"')),
        (parsers.parse_implementation, "```python\n" + "(" * 200000 + "\n```"),
    ):
        with pytest.raises(ParseError):
            parse(text, ["A", "B", "C"]) if parse is parsers.parse_judge else parse(text)


def test_cli_parse_prints_json_and_fails_clearly(tmp_path):
    good, bad = tmp_path / "judge.txt", tmp_path / "bad.txt"
    good.write_text(JUDGE_PYTHONIC)
    bad.write_text("no markers at all")
    run = subprocess.run(
        [sys.executable, "-m", "codesharp.cli", "fm", "parse", "--role", "judge", str(good), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0 and json.loads(run.stdout.splitlines()[-1])["selected"][1]["name"] == "FindStone"
    run = subprocess.run(
        [sys.executable, "-m", "codesharp.cli", "fm", "parse", "--role", "proposer", str(bad), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 1 and "cannot parse the proposer answer" in run.stderr
