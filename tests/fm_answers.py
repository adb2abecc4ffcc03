"""FM answers as real models write them, for the parser and role tests."""

from sandbox_cases import PAPER_SKILLS

PROPOSAL_CLEAN = """<think>The agent has MineWood and PlaceCraftingTable; a pickaxe is next.</think>
The archive lacks a wooden pickaxe, which unlocks stone.

</proposal_start>

"Skill Name": "CraftWoodPickaxe",
"Skill Type": "Crafting",
"Skill Description": "Craft a wooden pickaxe at a crafting table.",
"Assigned Reward": "1",
"Success Condition": "cur.inventory.pickaxe >= 1",
"Starting Conditions": {
    "Condition 1": ["cur.inventory.wood >= 1", "MineWood"],
    "Condition 2": ["is_near_block(cur, BlockType.CRAFTING_TABLE.value)", "PlaceCraftingTable"]}
</proposal_end>
"""

PROPOSAL_PYTHONIC = """Thinking about it... here is my proposal.
```
</proposal_start>
{
  'Skill Name': 'Mine Stone',   # a resource skill
  'Skill Type': 'Gathering Resources',
  'Skill Description': 'Mine one stone block with a pickaxe.',
  'Assigned Reward': 1,
  'Success Condition': 'cur.inventory.stone > prev.inventory.stone',
  'Starting Conditions': {
      'Condition 1': ['cur.inventory.pickaxe >= 1', 'CraftWoodPickaxe'],
      'Condition 2': ['is_near_block(cur, BlockType.STONE.value)', 'FindStone'],   # trailing comma
  },
}
```
"""

PROPOSAL_NO_END_NO_CONDITIONS = """</think>
</proposal_start>
"Skill Name": "FindStone",
"Skill Type": "navigation",
"Skill Description": "Explore until stone is within two blocks.",
"Assigned Reward": 1,
"Success Condition": "is_near_block(cur, BlockType.STONE.value)",
"Starting Conditions": "No implementation for a condition needed"
"""

PROPOSAL_UNKNOWN_PREREQUISITE = PROPOSAL_CLEAN.replace('"MineWood"]', '"ChopWoodFast"]')
PROPOSAL_NO_SUCCESS = PROPOSAL_CLEAN.replace('"Success Condition": "cur.inventory.pickaxe >= 1",\n', "")

IMPLEMENTATION_ESCAPED = (
    "Here is the class.\n</start_proposal>\n"
    '"Skill Name": "MineWood",\n"Skill Index": "4",\n"Skill Description": "Mine a tree for wood.",\n'
    '"Skill Function": "' + PAPER_SKILLS["MineWood"].replace("\n", "\\n").replace('"', '\\"') + '"\n'
    "</end_proposal>\n"
)

IMPLEMENTATION_RAW = (
    '</think>\n</start_proposal>\n"Skill Name": "MineWood",\n"Skill Index": "The index is 4",\n'
    '"Skill Description": "Mine a tree for wood.",\n"Skill Function": ```python\n'
    + PAPER_SKILLS["MineWood"]
    + "```\n</end_proposal>\n"
)

IMPLEMENTATION_UNQUOTED = (
    '<proposal_start>\n"Skill Name": "MineWood",\n"Skill Index": 4,\n'
    '"Skill Description": "Mine a tree for wood.",\n"Skill Function":\n' + PAPER_SKILLS["MineWood"]
)

IMPLEMENTATION_REFUSAL = (
    "The proposal needs a skill that does not exist, so I reject it.\n"
    '</start_proposal>\n"Skill Name": "CraftDiamondSword",\n"Skill Function": ""\n</end_proposal>'
)

JUDGE_PYTHONIC = """<think>Proposal 2 duplicates MineWood.</think>
</decision_start>
[
  {'Skill Names': 'CraftWoodPickaxe', 'Proposal Index': '0', 'Decision Reason': 'Unlocks stone.'},
  {'Skill Names': 'FindStone', 'Proposal Index': 2, 'Decision Reason': 'A new tree of skills.',},
]
</decision_end>"""

JUDGE_REFUSAL = "None of the proposals is novel enough.\nSkill did not pass judgement"

MUTATION = """</mutation_start>
"Skill Name": "MineStone",
"Mutation Name": "MineStoneNearTable",
"Skill Index": "9",
"Mutation Index": "3",
"Skill Description": "Mine stone with a pickaxe.",
"Assigned Reward": "1",
"Mutation Description": "Check for stone before the pickaxe, so exploring comes first.",
"Success Condition": "cur.inventory.stone  >  prev.inventory.stone",
"Mutation Starting Conditions": {
    "Condition 1": ["is_near_block(cur, BlockType.STONE.value)", "FindStone"],
    "Condition 2": ["cur.inventory.pickaxe >= 1", "CraftWoodPickaxe"]
}
</mutation_end>"""

PLAN = (
    '</start_proposal>\n"Skill Name": "BenchmarkSolver",\n"Skill Description": "Crafting milestones in order.",\n'
    '"Skill Function": """'
    + PAPER_SKILLS["CraftTorch"].replace("class CraftTorch", "class BenchmarkSolver")
    + '"""\n</end_proposal>'
)
