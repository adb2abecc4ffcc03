"""SHARP skill programs: the paper's class template (Section H), its declarative form, and
the one function that turns skill source code into a program object.

A skill program is an object with ``parent_skill_index`` (its stable index),
``assigned_reward``, ``cond_fns`` and ``prereq_fns`` (equal-length tuples of functions of
``states = (prev, cur)``) and ``_finalize(prev, cur) -> (skill_index, reward, done)``.
Condition i holds when ``cond_fns[i](states)`` is True; when it does not, the skill hands
over to the prerequisite whose index ``prereq_fns[i](states)`` returns (Eq. 2).
"""

import ast
import enum
import numbers
import textwrap
import types
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from codesharp.pseudocode import render_pseudocode
from codesharp.sharp.policy import Facade, restricted_namespace


class SkillProgram(Protocol):
    """A loaded skill class as the compiler uses it: its index, reward, condition and
    prerequisite functions and its success test."""

    parent_skill_index: int
    assigned_reward: float
    cond_fns: tuple
    prereq_fns: tuple

    def _finalize(self, prev: Any, cur: Any) -> tuple[Any, Any, Any]: ...


class SkillLoadError(ValueError):
    """Skill source that does not define exactly one usable skill class."""


@dataclass(frozen=True)
class ConditionSpec:
    """Condition c_i as a boolean expression over ``prev``/``cur``, and the name of the
    prerequisite skill u_i that is active while it does not hold."""

    condition: str
    prerequisite: str


@dataclass(frozen=True)
class SkillSpec:
    """The declarative form of a skill: what a proposal states and the archive stores."""

    name: str
    category: str
    description: str
    success_condition: str
    conditions: tuple[ConditionSpec, ...] = ()
    assigned_reward: float = 1.0

    @property
    def prerequisites(self) -> tuple[str, ...]:
        return tuple(c.prerequisite for c in self.conditions)

    def pseudocode(self) -> str:
        """Figure-2 style pseudo-code, as FMs read the archive."""
        return render_pseudocode(self.name, self.success_condition, self.conditions, self.assigned_reward)

    def to_code(self, index: int, prerequisite_indices: dict[str, int]) -> str:
        """Source of this skill in the paper's class template."""
        return render_template(self, index, [prerequisite_indices[p] for p in self.prerequisites])


def render_template(spec: SkillSpec, index: int, prerequisite_indices: Sequence[int]) -> str:
    """Write ``spec`` as a skill class in the paper's template (Section H)."""
    count = len(spec.conditions)
    conds = "".join(f"\n            lambda states: self._condition_{i}(*states)," for i in range(1, count + 1))
    prereqs = "".join(f"\n            lambda states: self._do_condition_{i}(*states)," for i in range(1, count + 1))
    methods = []
    for i, (cond, target) in enumerate(zip(spec.conditions, prerequisite_indices, strict=True), start=1):
        methods.append(
            f"    def _condition_{i}(self, prev, cur):\n"
            f"        return {cond.condition}\n\n"
            f"    def _do_condition_{i}(self, prev, cur):\n"
            f"        return {int(target)}, 0.0, False  # {cond.prerequisite}\n"
        )
    body = "\n".join(methods)
    return (
        "class Skill:\n"
        f'    """{_docstring(spec.description)}"""\n\n'
        "    def __init__(self):\n"
        f"        self.parent_skill_index = {int(index)}\n"
        f"        self.assigned_reward = {float(spec.assigned_reward)!r}\n"
        f"        self.cond_fns = ({conds}\n        )\n"
        f"        self.prereq_fns = ({prereqs}\n        )\n\n"
        f"{body}{chr(10) if body else ''}"
        "    def _finalize(self, prev, cur):\n"
        f"        success = {spec.success_condition}\n"
        "        reward = jnp.where(success, self.assigned_reward, 0.0)\n"
        "        return self.parent_skill_index, reward, success\n"
    )


def _docstring(text: str) -> str:
    return " ".join(text.replace('"""', "'''").replace("\\", "/").split()) or "A SHARP skill."


def skill_class_name(code: str) -> str:
    """The name of the single class that ``code`` defines."""
    try:
        tree = ast.parse(textwrap.dedent(code))
    except SyntaxError as error:
        raise SkillLoadError(f"syntax error on line {error.lineno}: {error.msg}") from None
    classes = [node.name for node in tree.body if isinstance(node, ast.ClassDef)]
    if len(classes) != 1:
        raise SkillLoadError(f"skill code must define exactly one class at top level, found {len(classes)}: {classes}")
    return classes[0]


REQUIRED_ATTRIBUTES = ("parent_skill_index", "assigned_reward", "cond_fns", "prereq_fns", "_finalize")


def load_trusted_skill(code: str) -> SkillProgram:
    """Execute skill ``code`` in the policy's restricted namespace and return an instance
    of the class it defines.

    This runs the code: call it only on code the project wrote, or inside the sandbox's
    isolated check process. Programs never run it: they load the skill's exported artifact
    (:mod:`codesharp.sharp.artifact`).
    """
    name = skill_class_name(code)
    namespace = restricted_namespace()
    exec(compile(textwrap.dedent(code), "<skill>", "exec"), namespace)  # noqa: S102 - vetted code only
    program = namespace[name]()
    for attribute in REQUIRED_ATTRIBUTES:
        if not hasattr(program, attribute):
            raise SkillLoadError(f"class {name} has no {attribute!r}; follow the skill template")
    if (kept := kept_state(program)) is not None:
        raise SkillLoadError(kept)
    return program


def kept_state(program: Any) -> str | None:
    """Why ``program`` could keep state between calls (the first attribute of ``self`` that
    holds something changeable, such as a list a call returned), or None."""
    for attribute, value in vars(program).items():
        if (held := _changeable(value, program, set())) is not None:
            return (
                f"self.{attribute} holds {held}, which could change between calls: a skill keeps no state; "
                "hold only numbers, arrays, tuples of them or of functions, and helper facades"
            )
    return None


def _changeable(value: Any, program: Any, seen: set[int]) -> str | None:
    """What in ``value`` (held on the skill's ``self``) could change between calls, or None:
    anything but numbers, JAX arrays, enum members, facades, the skill itself, tuples of
    those, and functions (a Python function's closure is looked into; library functions
    and types hold nothing skill code can change)."""
    import jax

    if value is None or value is program or id(value) in seen:
        return None
    if isinstance(value, numbers.Number | str | enum.Enum | Facade | jax.Array):
        return None
    seen.add(id(value))
    if isinstance(value, tuple | frozenset):
        return next((held for item in value if (held := _changeable(item, program, seen)) is not None), None)
    if isinstance(value, types.MethodType):
        return _changeable(value.__func__, program, seen) if value.__self__ is program else "a method of another object"
    if isinstance(value, types.FunctionType):
        return next(
            (held for item in _closed_over(value) if (held := _changeable(item, program, seen)) is not None), None
        )
    if callable(value) and not hasattr(value, "__next__") and not isinstance(value, list | dict | set | bytearray):
        return None
    return f"a {type(value).__name__}"


def _closed_over(function: types.FunctionType) -> list[Any]:
    """The values a function's closure holds (an empty cell holds none)."""
    values = []
    for cell in function.__closure__ or ():
        try:
            values.append(cell.cell_contents)
        except ValueError:
            continue
    return values
