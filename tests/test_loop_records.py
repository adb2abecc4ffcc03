"""The archive records the code that runs: a version's success condition, conditions and
prerequisite edges come from its certified code and the prerequisites the sandbox traced;
where the implementor departed from the proposal, the proposal says so."""

from fm_answers import PROPOSAL_CLEAN
from sandbox_cases import NEAR_TABLE, PAPER_SKILLS

from codesharp.fm.parsers import parse_proposals
from codesharp.schemas import archive as s
from codesharp.sharp.code_facts import code_facts
from codesharp_orchestrator.version_records import certified_record

NAMES = {0: "FindTree", 4: "MineWood", 6: "PlaceCraftingTable", 7: "FindStone"}


def test_code_facts_read_the_success_and_each_condition_in_order():
    facts = code_facts(PAPER_SKILLS["CraftWoodPickaxe"])
    assert facts.success == "cur.inventory.pickaxe >= 1"
    assert facts.conditions == ("cur.inventory.wood >= 1", NEAR_TABLE)
    assert code_facts("class Broken(:\n").conditions == () and code_facts("x = 1").success is None


def test_an_implementation_that_changes_a_prerequisite_is_recorded_as_it_runs():
    proposal = parse_proposals(PROPOSAL_CLEAN).proposals[0]  # CraftWoodPickaxe: MineWood, then PlaceCraftingTable
    code = PAPER_SKILLS["CraftWoodPickaxe"].replace(NEAR_TABLE, "is_near_block(cur, BlockType.STONE.value)")
    recorded = certified_record(code, [4, 7], NAMES, proposal.success_condition, proposal.conditions)
    assert [(c.condition, c.prerequisite) for c in recorded.conditions] == [
        ("cur.inventory.wood >= 1", "MineWood"),
        ("is_near_block(cur, BlockType.STONE.value)", "FindStone"),
    ]
    assert recorded.success_condition == "cur.inventory.pickaxe >= 1"
    assert any(
        "condition 2: the code's prerequisite is FindStone, the proposal said PlaceCraftingTable" in m
        for m in recorded.mismatch
    )
    assert any("condition 2: the code checks" in m for m in recorded.mismatch)
    faithful = certified_record(
        PAPER_SKILLS["CraftWoodPickaxe"], [4, 6], NAMES, proposal.success_condition, proposal.conditions
    )
    assert faithful.mismatch == [] and [c.prerequisite for c in faithful.conditions] == [
        "MineWood",
        "PlaceCraftingTable",
    ]


def test_a_changed_success_condition_and_condition_count_are_mismatches():
    proposal = parse_proposals(PROPOSAL_CLEAN).proposals[0]
    code = PAPER_SKILLS["MineWood"]  # one condition (FindTree), success wood >= 1
    recorded = certified_record(code, [0], NAMES, proposal.success_condition, proposal.conditions)
    assert recorded.success_condition == "cur.inventory.wood >= 1"
    assert recorded.mismatch[:2] == [
        "success condition: the code checks 'cur.inventory.wood >= 1', the proposal said 'cur.inventory.pickaxe >= 1'",
        "conditions: the code has 1, the proposal 2",
    ]
    gone = certified_record(
        PAPER_SKILLS["CraftWoodPickaxe"], [4, 99, 98], NAMES, proposal.success_condition, proposal.conditions
    )  # 99: the proposal's name is kept; 98: nothing names it
    assert [c.prerequisite for c in gone.conditions] == ["MineWood", "PlaceCraftingTable"]
    assert "condition 3: its prerequisite, index 98, is not in the archive" in gone.mismatch


def test_the_archive_keeps_the_mismatch_and_the_codes_edges(client):
    from archive_data import add_seed

    add_seed(client)
    made = client.create_proposal(s.ProposalCreate(iteration=1, name="CraftWoodPickaxe"))
    recorded = ["condition 2: the code's prerequisite is FindTree, the proposal said PlaceCraftingTable"]
    updated = client.update_proposal(made.id, s.ProposalUpdate(mismatch=recorded))
    assert updated.mismatch == recorded and client.list_proposals().items[0].mismatch == recorded
    assert client.create_proposal(s.ProposalCreate(iteration=1, name="Other")).mismatch == []
