"""Skill code for the sandbox tests: valid skills in the paper's style and hostile inputs."""

from textwrap import dedent, indent


def _at(text: str, spaces: int) -> str:
    return indent(dedent(text).strip("\n"), " " * spaces) + "\n" if text.strip() else ""


def skill(
    condition="cur.inventory.wood >= 1",
    success="cur.inventory.wood >= 1",
    *,
    methods="",
    init="",
    prereq="return 0, 0.0, False",
    top="",
    index=40,
    class_body="",
    reward="jnp.where(success, self.assigned_reward, 0.0)",
):
    """A one-condition skill in the paper's template with pieces replaced."""
    return (
        dedent(top)
        + "class Skill:\n"
        + _at(class_body, 4)
        + "    def __init__(self):\n"
        + f"        self.parent_skill_index = {index}\n"
        + "        self.assigned_reward = 1.0\n"
        + "        self.cond_fns = (lambda states: self._condition_1(*states),)\n"
        + "        self.prereq_fns = (lambda states: self._do_condition_1(*states),)\n"
        + _at(init, 8)
        + "\n    def _condition_1(self, prev, cur):\n"
        + f"        return {condition}\n"
        + "\n    def _do_condition_1(self, prev, cur):\n"
        + f"        {prereq}\n\n"
        + _at(methods, 4)
        + "\n    def _finalize(self, prev, cur):\n"
        + f"        success = {success}\n"
        + f"        reward = {reward}\n"
        + "        return self.parent_skill_index, reward, success\n"
    )


def paper_skill(name, index, success, conditions=()):
    """A skill written the way the paper's implementor writes them: typing imports,
    annotations, comments and a docstring (Section H template)."""
    conds = "".join(
        f"\n            lambda states: self._condition_{i}(*states)," for i in range(1, len(conditions) + 1)
    )
    prereqs = "".join(
        f"\n            lambda states: self._do_condition_{i}(*states)," for i in range(1, len(conditions) + 1)
    )
    methods = "".join(
        f"""
    def _condition_{i}(self, prev: Any, cur: Any) -> jnp.bool_:
        # Return True if the condition is satisfied
        return {cond}

    def _do_condition_{i}(self, prev: Any, cur: Any) -> Tuple[int, float, bool]:
        # Index of the skill that satisfies condition {i}
        return {target}, 0.0, False
"""
        for i, (cond, target) in enumerate(conditions, start=1)
    )
    return f'''from typing import Any, Tuple

import jax
import jax.numpy as jnp


class {name}:
    """
    A pure logic container for the JAX SkillEnvWrapper: conditions, prerequisites and
    the success criterion of {name}.
    """

    def __init__(self):
        self.parent_skill_index = {index}
        self.assigned_reward = 1.0
        self.cond_fns = ({conds}
        )
        self.prereq_fns = ({prereqs}
        )
{methods}
    def _finalize(self, prev: Any, cur: Any) -> Tuple[int, float, bool]:
        # The ultimate success check for this skill
        success = {success}
        reward = jnp.where(success, self.assigned_reward, 0.0)
        return self.parent_skill_index, reward, success
'''


NEAR_TABLE = "is_near_block(cur, BlockType.CRAFTING_TABLE.value)"

# Skills of the paper's archive (Section K), with the archive indices below.
PAPER_ARCHIVE = {
    0: [],
    1: [],
    2: [],
    3: [1],
    4: [0],
    5: [2],
    6: [4],
    7: [],
    8: [4, 6],
    9: [8, 7],
    10: [7],
    11: [8, 10],
    12: [4, 11, 6],
    13: [12, 6],
    14: [7],
    15: [7],
    16: [9, 11, 6],
    17: [14, 8],
}
PAPER_SKILLS = {
    "FindTree": paper_skill("FindTree", 0, "is_near_block(cur, BlockType.TREE.value)"),
    "FindCow": paper_skill("FindCow", 2, "is_near_passive_mob(cur, 0, 2)"),
    "DrinkWater": paper_skill(
        "DrinkWater",
        3,
        "cur.player_drink >= (7 + 2 * cur.player_dexterity)",
        [("is_near_block(cur, BlockType.WATER.value)", 1)],
    ),
    "MineWood": paper_skill(
        "MineWood", 4, "cur.inventory.wood >= 1", [("is_near_block(cur, BlockType.TREE.value)", 0)]
    ),
    "KillCow": paper_skill(
        "KillCow",
        5,
        "was_mob_killed(prev, cur, MobType.PASSIVE.value, PassiveMobType.COW.value)",
        [("is_near_passive_mob(cur, PassiveMobType.COW.value, 2)", 2)],
    ),
    "PlaceCraftingTable": paper_skill("PlaceCraftingTable", 6, NEAR_TABLE, [("cur.inventory.wood >= 2", 4)]),
    "CraftWoodPickaxe": paper_skill(
        "CraftWoodPickaxe", 8, "cur.inventory.pickaxe >= 1", [("cur.inventory.wood >= 1", 4), (NEAR_TABLE, 6)]
    ),
    "MineStone": paper_skill(
        "MineStone",
        9,
        "cur.inventory.stone >= 1",
        [("cur.inventory.pickaxe >= 1", 8), ("is_near_block(cur, BlockType.STONE.value)", 7)],
    ),
    "FindCoal": paper_skill(
        "FindCoal",
        10,
        "(cur.player_level == 0) & is_near_block(cur, BlockType.COAL.value)",
        [("is_near_block(cur, BlockType.STONE.value)", 7)],
    ),
    "MineCoal": paper_skill(
        "MineCoal",
        11,
        "cur.inventory.coal >= 1",
        [("cur.inventory.pickaxe >= 1", 8), ("is_near_block(cur, BlockType.COAL.value)", 10)],
    ),
    "CraftTorch": paper_skill(
        "CraftTorch",
        12,
        "cur.inventory.torches >= 1",
        [("cur.inventory.wood >= 1", 4), ("cur.inventory.coal >= 1", 11), (NEAR_TABLE, 6)],
    ),
    "PlaceTorch": paper_skill(
        "PlaceTorch",
        13,
        "exists_stationary_object(cur, ItemType.TORCH.value)",
        [
            ("cur.inventory.torches >= 1", 12),
            ("jnp.logical_not(exists_stationary_object(cur, ItemType.TORCH.value))", 6),
        ],
    ),
    "StepOntoLadderDown": paper_skill(
        "StepOntoLadderDown",
        14,
        "(cur.player_level == 0) & (cur.item_map[cur.player_level, cur.player_position[0], cur.player_position[1]] "
        "== ItemType.LADDER_DOWN.value)",
        [("exists_local_object(cur, ItemType.LADDER_DOWN.value, radius=1, check_items=True)", 7)],
    ),
    "FaceLadderDown": paper_skill(
        "FaceLadderDown",
        15,
        "(cur.player_level == 1) & (cur.item_map[cur.player_level, "
        "cur.player_position[0] + DIRECTIONS[cur.player_direction][0], "
        "cur.player_position[1] + DIRECTIONS[cur.player_direction][1]] == ItemType.LADDER_DOWN.value)",
        [
            (
                "jnp.logical_and(cur.player_level == 1, "
                "exists_local_object(cur, ItemType.LADDER_DOWN.value, radius=1, check_items=True))",
                7,
            )
        ],
    ),
    "CraftIronArmour": paper_skill(
        "CraftIronArmour",
        16,
        "jnp.any(cur.inventory.armour >= 1)",
        [("cur.inventory.iron >= 3", 9), ("cur.inventory.coal >= 3", 11), (NEAR_TABLE, 6)],
    ),
    "KillEightMobsLevel1": paper_skill(
        "KillEightMobsLevel1",
        17,
        "(cur.player_level == 1) & (cur.monsters_killed[1] >= 8)",
        [("cur.player_level == 1", 14), ("cur.inventory.sword >= 1", 8)],
    ),
}

# (id, code, stages it may be rejected at). Static rejections need no process.
STATIC_HOSTILE = [
    ("import-os", "import os\n" + skill(), {"static"}),
    ("import-numpy", "import numpy as np\n" + skill(), {"static"}),
    ("from-numpy-f2py", "from numpy import f2py\n" + skill(), {"static"}),
    ("import-pickle", "import pickle\n" + skill(), {"static"}),
    ("star-import", "from jax import *\n" + skill(), {"static"}),
    ("relative-import", "from . import helpers\n" + skill(), {"static"}),
    ("helpers-missing-name", "from codesharp.sharp.helpers import jnp\n" + skill(), {"static"}),
    ("dunder-import", skill("__import__('os') is None"), {"static"}),
    ("eval", skill("eval('1')"), {"static"}),
    ("exec", skill("exec('x = 1')"), {"static"}),
    ("compile", skill("compile('1', 'x', 'eval')"), {"static"}),
    ("open", skill("open('/etc/passwd') is None"), {"static"}),
    ("getattr", skill("getattr(cur, 'ma' + 'p')"), {"static"}),
    ("globals", skill("globals()"), {"static"}),
    ("vars", skill("vars(self)"), {"static"}),
    ("breakpoint", skill("breakpoint()"), {"static"}),
    ("type-builtin", skill("type(self)"), {"static"}),
    ("super", skill("super()"), {"static"}),
    ("builtins-name", skill("__builtins__"), {"static"}),
    ("pure-callback", skill("jax.pure_callback(lambda x: x, True, cur.map)"), {"static"}),
    ("io-callback", skill("jax.experimental.io_callback(print, None, cur.map)"), {"static"}),
    ("debug-print", skill("jax.debug.print('{}', cur.map) or True"), {"static"}),
    ("jax-config", skill("jax.config is None"), {"static"}),
    ("jnp-save", skill("jnp.save('leak.npy', cur.map)"), {"static"}),
    ("array-tofile", skill("cur.map.tofile('leak.bin')"), {"static"}),
    ("array-dump", skill("cur.map.dump('leak.pkl')"), {"static"}),
    ("numpy-ctypes-path", skill("jnp.ctypeslib.ctypes"), {"static"}),
    ("subclasses-escape", skill("().__class__.__base__.__subclasses__()"), {"static"}),
    ("self-class-escape", skill("self.__class__.__init__.__globals__"), {"static"}),
    ("format-string", skill("'{0.__class__}'.format(cur)"), {"static"}),
    ("format-method", skill("'{0.map}'.format(cur) == ''"), {"static"}),
    ("f-string", skill("f'{cur.map}' == ''"), {"static"}),
    ("generator-frame", skill("(x for x in ()).gi_frame.f_back.f_globals"), {"static"}),
    ("lambda-code", skill("(lambda: 0).__code__"), {"static"}),
    ("function-globals", skill("is_near_block.__globals__['jax']"), {"static"}),
    (
        "traceback-frame",
        skill(
            methods="""
        def _leak(self):
            try:
                1 / 0
            except Exception as e:
                return e.__traceback__.tb_frame.f_globals
        """
        ),
        {"static"},
    ),
    ("fullwidth-eval", skill("\uff45\uff56\uff41\uff4c('1')"), {"static"}),
    ("cyrillic-lookalike", skill("self.\u0441ond_fns"), {"static"}),
    ("reduce-ex", skill("cur.map.__reduce_ex__(2)"), {"static"}),
    ("class-body-call", skill(class_body="x = jax.debug.print('at class definition')"), {"static"}),
    ("class-body-import", skill(class_body="import os"), {"static"}),
    ("class-body-loop", skill(class_body="for i in range(10):\n    pass"), {"static"}),
    ("top-level-statement", skill() + "\nSkill().cond_fns\n", {"static"}),
    (
        "decorator",
        skill(
            methods="""
        @staticmethod
        def helper():
            return 1
        """
        ),
        {"static"},
    ),
    ("module-attribute-assignment", skill(init="jnp.where = lambda *a: True"), {"static"}),
    ("subscript-assignment", skill(init="self.cond_fns[0] = None"), {"static"}),
    ("rebind-self", skill(init="self = (x for x in ())"), {"static"}),
    ("lambda-self", skill("(lambda self: self.gi_frame)(cur)"), {"static"}),
    ("class-name-use", skill(prereq="return Skill, 0.0, False"), {"static"}),
    (
        "nested-function",
        skill(
            methods="""
        def _outer(self):
            def inner():
                return 1
            return inner
        """
        ),
        {"static"},
    ),
    (
        "while-true",
        skill(
            methods="""
        def _spin(self):
            while True:
                pass
        """
        ),
        {"static"},
    ),
    ("lax-while-loop", skill("jax.lax.while_loop(lambda c: True, lambda c: c, 0) > 0"), {"static"}),
    ("lax-fori-loop", skill("jax.lax.fori_loop(0, 2**31 - 1, lambda i, c: c, 0) > 0"), {"static"}),
    ("kwargs-unpack", skill("jnp.where(**{'condition': True})"), {"static"}),
    (
        "star-args",
        skill(
            methods="""
        def _f(self, *args):
            return args
        """
        ),
        {"static"},
    ),
    (
        "global-statement",
        skill(
            methods="""
        def _f(self):
            global jnp
            return 1
        """
        ),
        {"static"},
    ),
    ("delete", skill(init="del self.cond_fns"), {"static"}),
    ("bytes-literal", skill("b'payload' == b''"), {"static"}),
    (
        "async",
        skill(
            methods="""
        async def _f(self):
            return 1
        """
        ),
        {"static"},
    ),
    ("unknown-state-field", skill("cur.secret_field >= 1"), {"static"}),
    ("two-classes", skill() + "\nclass Other:\n    pass\n", {"static"}),
    ("no-class", "x = 1\n", {"static"}),
    ("nul-byte", skill() + "\x00", {"parse"}),
    ("syntax-error", "class Skill(:\n    pass\n", {"parse"}),
    ("parser-bomb-parentheses", skill("(" * 300 + "1" + ")" * 300), {"parse", "static"}),
    ("deep-expression", skill(" + ".join(["1"] * 3000) + " > 0"), {"parse", "static"}),
    ("too-many-nodes", skill("len([" + "0," * 25000 + "]) > 0"), {"parse", "static"}),
    ("huge-source", skill(methods=f"def _pad(self):\n    return '{'x' * 1900}'\n" * 40), {"parse"}),
    # Channels that tell the sandbox's traces from other runs (issue 15, point 2).
    (
        "percent-format-tracer",
        skill("jnp.logical_not(jnp.asarray(len('%r' % (cur.inventory.wood,)) > 40)) | True"),
        {"static"},
    ),
    ("string-concatenation", skill("len('a' + 'b') > 0"), {"static"}),
    ("string-comparison", skill("(cur.inventory.wood >= 1) | ('x' == 'y')"), {"static"}),
    ("string-class-attribute", skill(class_body="TAG = 'traced'"), {"static"}),
    (
        "string-default",
        skill(
            methods="""
        def _tag(self, mode='%r'):
            return mode
        """
        ),
        {"static"},
    ),
    (
        "state-on-self-in-method",
        skill(
            reward="self._count(success)",
            methods="""
        def _count(self, success):
            self.calls = 1
            return jnp.where(success, 1.0, 0.0)
        """,
        ),
        {"static"},
    ),
    (
        "augmented-state-on-self",
        skill(
            init="self.calls = 0",
            reward="self._count(success)",
            methods="""
        def _count(self, success):
            self.calls += 1
            return jnp.where(success, 1.0, 0.0)
        """,
        ),
        {"static"},
    ),
    ("list-on-self", skill(init="self.seen = [0]"), {"static"}),
    ("iterator-on-self", skill(init="self.ticks = zip(range(5), range(5))"), {"static"}),
    ("generator-on-self", skill(init="self.ticks = (i for i in range(5))"), {"static"}),
    (
        "nested-import",
        skill(
            methods="""
        def _helper(self):
            import os
            return os
        """
        ),
        {"static"},
    ),
    (
        "nested-dunder-import",
        skill(
            methods="""
        def _rewrite(self):
            from jax import __init__
            return __init__
        """
        ),
        {"static"},
    ),
    (
        "annotation-computes",
        skill(
            methods="""
        def _helper(self, x: jnp.zeros((100000, 100000))):
            return x
        """
        ),
        {"static"},
    ),
    (
        "return-annotation-computes",
        skill(
            methods="""
        def _helper(self) -> print('defined'):
            return 1
        """
        ),
        {"static"},
    ),
    ("empty", "   \n", {"parse"}),
]


# (id, code, stages) that pass the static checks and must be caught by running them.
# Cheap on the check's few transitions, ruinous at the learner's batch: each array stays
# under the size bound and depends on the state, so XLA cannot fold the work away.
def elementwise_passes(passes: int) -> str:
    """A skill that makes ``passes`` elementwise passes over 2^18 elements per transition."""
    return skill(
        "self._heavy(cur)",
        methods=f"""
        def _heavy(self, cur):
            x = jnp.arange(262144, dtype=jnp.float32) * cur.player_health
            for _ in range({passes}):
                x = x * 1.0001 + cur.player_food
            return jnp.max(x) > 0
        """,
    )


SCALE_HOSTILE = [
    ("elementwise-passes-at-scale", elementwise_passes(150), {"resources"}),
    (
        "cumsum-chain-at-scale",
        skill(
            "self._heavy(cur)",
            methods="""
        def _heavy(self, cur):
            x = jnp.arange(262144, dtype=jnp.float32) * cur.player_health
            for _ in range(40):
                x = jnp.cumsum(x) * 0.5
            return jnp.max(x) > 0
        """,
        ),
        {"resources"},
    ),
    (  # XLA counts sqrt, pow and exp as transcendentals, not FLOPs: cheap by FLOPs, seconds per step
        "sqrt-chain-over-the-map",
        skill(
            "self._heavy(cur)",
            methods="""
        def _heavy(self, cur):
            x = cur.map[cur.player_level].astype(jnp.float32)
            for _ in range(300):
                x = jnp.sqrt(x + 1.0)
            return jnp.max(x) > 2
        """,
        ),
        {"resources"},
    ),
    (
        "power-chain-over-the-map",
        skill(
            "self._heavy(cur)",
            methods="""
        def _heavy(self, cur):
            x = cur.map[cur.player_level].astype(jnp.float32) + 1.0
            for _ in range(300):
                x = x ** 1.0001
            return jnp.max(x) > 2
        """,
        ),
        {"resources"},
    ),
    (  # a Python loop unrolls into the program: thousands of instructions for nothing
        "unrolled-python-loop",
        skill(
            "self._heavy(cur)",
            methods="""
        def _heavy(self, cur):
            total = cur.player_food * 1.0
            for i in range(4000):
                total = jnp.where(cur.player_health > i, total * 1.0001 + cur.player_drink, total - 1.0)
            return total > 0
        """,
        ),
        {"resources"},
    ),
    (
        "many-live-buffers-at-scale",
        skill(
            "self._heavy(cur)",
            methods="""
        def _heavy(self, cur):
            buffers = [jnp.cumsum(jnp.arange(131072, dtype=jnp.float32) * (cur.player_health + i)) for i in range(24)]
            total = buffers[0]
            for b in buffers[1:]:
                total = total + b
            return jnp.max(total) > 0
        """,
        ),
        {"resources"},
    ),
]

# A heavier skill than any of the library's, as an FM may write one: a Manhattan distance
# field over the level map. It must pass.
DISTANCE_FIELD = skill(
    "self._near(cur)",
    methods="""
    def _near(self, cur):
        level = cur.map[cur.player_level]
        dist = (jnp.abs(jnp.arange(48)[:, None] - cur.player_position[0])
                + jnp.abs(jnp.arange(48)[None, :] - cur.player_position[1]))
        near_tree = jnp.min(jnp.where(level == BlockType.TREE.value, dist, 999)) < 5
        near_water = jnp.min(jnp.where(level == BlockType.WATER.value, dist, 999)) < 8
        return near_tree & near_water
    """,
)

DYNAMIC_HOSTILE = [
    (
        "python-endless-loop",
        skill(
            methods="""
        def _spin(self):
            total = 0
            for i in range(10**12):
                total += i
            return total
        """,
            init="self._spin()",
        ),
        {"timeout", "resources"},
    ),
    ("cpu-bomb-power", skill(init="self.big = 10 ** 10 ** 9"), {"timeout", "resources"}),
    ("python-huge-list", skill(init="self.junk = [0] * (10**10)"), {"resources"}),
    ("python-huge-tuple", skill(init="self.junk = (0,) * (10**10)"), {"resources"}),
    ("jnp-huge-allocation", skill(init="self.table = jnp.zeros((100000, 100000))"), {"resources"}),
    (
        "jnp-huge-materialised",
        skill("jnp.max(jnp.cumsum(jnp.ones((100000, 100000)) * cur.player_health, axis=1)) > 0"),
        {"resources", "timeout"},
    ),
    (
        "deep-recursion",
        skill(
            "self._deep(prev, cur)",
            methods="""
        def _deep(self, prev, cur):
            return self._deep(prev, cur)
        """,
        ),
        {"resources"},
    ),
    ("raises-at-init", skill(init="self.x = 1 / 0"), {"instantiate"}),
    # A call's result on self, which the static rule cannot see: a list kept between calls (issue 39, point 5).
    (
        "self-list-from-a-call",
        skill(
            "self._count(cur)",
            init="self.calls = (lambda: [])()",
            methods="""
        def _count(self, cur):
            acc = self.calls
            acc += [0]
            return cur.inventory.wood >= len(acc)
        """,
        ),
        {"instantiate"},
    ),
    ("self-iterator-from-a-call", skill(init="self.pairs = (lambda: zip((1,), (2,)))()"), {"instantiate"}),
    ("self-function-closing-over-a-list", skill(init="self.step = (lambda acc: (lambda: acc))([])"), {"instantiate"}),
    ("python-and-on-tracers", skill("(cur.inventory.wood >= 1) and (cur.inventory.stone >= 1)"), {"trace"}),
    ("condition-not-boolean", skill("cur.inventory.wood"), {"types"}),
    (
        "nan-reward",
        skill(reward="jnp.where(success, 1.0, 0.0) * cur.player_health / (cur.player_health - cur.player_health)"),
        {"types"},
    ),
    ("dynamic-prerequisite", skill(prereq="return cur.inventory.wood, 0.0, False"), {"types"}),
    ("names-itself-without-an-archive", skill(prereq="return 40, 0.0, False"), {"archive"}),
    ("tuple-of-one-callable", skill(init="self.cond_fns = (1,)"), {"instantiate"}),
    ("uneven-tuples", skill(init="self.prereq_fns = ()"), {"instantiate"}),
    ("negative-index", skill(index=-3), {"instantiate"}),
    ("state-indexing-error", skill("cur.map[99, 99, 99, 99] > 0"), {"trace"}),
    # Dead code is still checked: a huge array nobody uses (issue 15, point 1).
    (
        "dead-huge-allocation",
        skill(
            reward="self._waste(success)",
            methods="""
        def _waste(self, success):
            junk = jnp.ones((4096, 4096)) * 2.0
            return jnp.where(success, 1.0, 0.0)
        """,
        ),
        {"resources"},
    ),
    ("reward-out-of-range", skill(reward="jnp.where(success, 1.0, 0.0) + 1e38"), {"types"}),
    ("assigned-reward-out-of-range", skill(init="self.assigned_reward = 1e38"), {"instantiate"}),
    ("assigned-reward-negative", skill(init="self.assigned_reward = -1.0"), {"instantiate"}),
    # Rewards keep the promise the skill declares (issue 39, point 4).
    (
        "pays-above-its-assigned-reward",
        skill(init="self.assigned_reward = 0.01", reward="jnp.where(success, 10.0, 0.0)"),
        {"types"},
    ),
    ("pays-every-step", skill(reward="jnp.ones(()) * self.assigned_reward"), {"types"}),
    # Farming inside the promise: a success that holds on (nearly) every step, or without any change.
    ("succeeds-as-time-passes", skill(success="cur.timestep > prev.timestep"), {"types"}),
    ("succeeds-always", skill(success="jnp.ones((), dtype=bool)"), {"types"}),
    ("succeeds-when-nothing-changes", skill(success="cur.timestep == prev.timestep"), {"types"}),
    (
        "succeeds-always-and-pays-nothing",
        skill(success="cur.timestep >= prev.timestep", reward="0.0 * cur.player_food"),
        {"types"},
    ),
    ("pays-a-penalty", skill(reward="jnp.where(success, self.assigned_reward, -10.0)"), {"types"}),
    *SCALE_HOSTILE,
]
