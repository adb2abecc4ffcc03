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


def learnability_test() -> s.Learnability:
    """A candidate's learnability test: 0 of 64 before training, 19 of 64 after."""
    before = {"successes": 0, "trials": 64, "rate": 0.0, "low": 0.0, "high": 0.06}
    after = {"successes": 19, "trials": 64, "rate": 19 / 64, "low": 0.2, "high": 0.42}
    return s.Learnability(
        before=before,
        after=after,
        while_training=after,
        rule=s.LearnabilityRule.rate,
        horizon=300,
        training_steps=32768,
        measurement_steps=4096,
    )
