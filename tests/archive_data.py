"""Builders of archive records for the tests."""

from codesharp.schemas import archive as s

SEED_NAMES = ("FindTree", "FindLake", "FindCow")


def version(code: str, *prerequisites: str, success: str = "cur.inventory.wood >= 1", **extra) -> s.VersionCreate:
    return s.VersionCreate(
        code=code,
        success_condition=success,
        conditions=[s.ConditionCreate(condition=f"needs {p}", prerequisite=p) for p in prerequisites],
        **extra,
    )


def skill(
    name: str, *prerequisites: str, category: str = "Crafting", iteration: int = 0, code: str | None = None, **extra
) -> s.SkillCreate:
    return s.SkillCreate(
        name=name,
        category=category,
        description=f"The agent does {name}.",
        iteration=iteration,
        version=version(code or f"class Skill:  # {name}\n    pass\n", *prerequisites),
        **extra,
    )


def add_seed(client) -> None:
    for name in SEED_NAMES:
        client.create_skill(skill(name, category="Navigation"))
