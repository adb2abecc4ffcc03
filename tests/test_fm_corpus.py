"""The answer corpus (tests/fm_corpus): answers to our prompts in the styles real
OpenAI-compatible models write them. Every answer that carries a usable answer parses to
it; every other one is refused with a message that names what is missing, and the
implementor's repair prompt quotes that message."""

import json
from pathlib import Path

import pytest

from codesharp.fm import parsers
from codesharp.fm.parsers import ParseError

CORPUS = Path(__file__).parent / "fm_corpus"
EXPECTED = json.loads((CORPUS / "expected.json").read_text())
ARCHIVE = ["FindTree", "MineWood", "PlaceCraftingTable", "CraftWoodPickaxe", "FindStone", "MineStone"]
JUDGED = ["CraftStonePickaxe", "MineIron", "FindWater"]  # the candidates the judge answers saw
PARENT_SUCCESS = "cur.inventory.stone > prev.inventory.stone"  # the mutated skill's (MineStone)


def parse(role: str, text: str):
    if role == "proposer":
        return parsers.parse_proposals(text, ARCHIVE).proposals[-1]
    if role == "implementor":
        return parsers.parse_implementation(text)
    if role == "judge":
        return parsers.parse_judge(text, JUDGED)
    if role == "mutator":
        return parsers.parse_mutation(text, ARCHIVE, PARENT_SUCCESS)
    return parsers.parse_plan(text)


def test_the_corpus_covers_every_role_in_many_styles():
    roles = [path.split("/")[0] for path in EXPECTED]
    assert len(EXPECTED) >= 40 and {roles.count(r) for r in set(roles)} and min(map(roles.count, set(roles))) >= 5
    assert sorted(p.relative_to(CORPUS).as_posix() for p in CORPUS.glob("*/*.txt")) == sorted(EXPECTED)


@pytest.mark.parametrize("path", sorted(p for p, e in EXPECTED.items() if "error" not in e))
def test_a_usable_answer_parses(path):
    role, expected = path.split("/")[0], EXPECTED[path]
    parsed = parse(role, (CORPUS / path).read_text())
    if role == "judge":
        assert [s.name for s in parsed.selected] == expected["selected"]
        assert all(JUDGED[s.proposal_index] == s.name for s in parsed.selected)
        return
    assert parsed.name == expected["name"]
    if "conditions" in expected:
        assert len(parsed.conditions) == expected["conditions"] and parsed.success_condition
    if "index" in expected:
        assert parsed.index == expected["index"]
    if role == "mutator":
        assert parsed.mutation_name == expected["mutation_name"]
        assert parsers.same_expression(parsed.success_condition, PARENT_SUCCESS)
    if role in ("implementor", "planner"):
        assert parsed.code.lstrip().startswith("class ") and "def _finalize(self, prev, cur):" in parsed.code
        compile(parsed.code, path, "exec")  # the code itself, not its wrapping


@pytest.mark.parametrize("path", sorted(p for p, e in EXPECTED.items() if "error" in e))
def test_an_unusable_answer_is_refused_saying_what_is_missing(path):
    with pytest.raises(ParseError, match=EXPECTED[path]["error"]):
        parse(path.split("/")[0], (CORPUS / path).read_text())
