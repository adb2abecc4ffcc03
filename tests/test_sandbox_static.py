"""The static checker and the policy facade: pure, fast, no processes."""

import dataclasses
import types

import pytest
from sandbox_cases import PAPER_SKILLS, STATIC_HOSTILE, skill

from codesharp.sharp import policy
from codesharp.sharp.library import LIBRARY, library_sources
from codesharp.sharp.skill import load_trusted_skill
from codesharp.sharp.static_check import StaticRejection, normalise_source, validate_source


@pytest.mark.parametrize("case", STATIC_HOSTILE, ids=[c[0] for c in STATIC_HOSTILE])
def test_hostile_code_is_rejected_before_it_runs(case):
    _, code, stages = case
    with pytest.raises(StaticRejection) as caught:
        validate_source(code)
    assert caught.value.stage in stages
    assert str(caught.value)


def test_there_are_at_least_forty_hostile_inputs():
    from sandbox_cases import DYNAMIC_HOSTILE

    assert len(STATIC_HOSTILE) + len(DYNAMIC_HOSTILE) >= 40


@pytest.mark.parametrize("name", sorted(PAPER_SKILLS))
def test_paper_style_skills_pass(name):
    assert validate_source(PAPER_SKILLS[name]).class_name == name


def test_every_library_skill_passes_and_loads_in_the_facade():
    for _, spec, code in library_sources(LIBRARY):
        validated = validate_source(code)
        program = load_trusted_skill(validated.source)
        assert len(program.cond_fns) == len(spec.conditions)


def test_messages_name_the_line_and_the_fix():
    with pytest.raises(StaticRejection, match=r"line 1: import 'os' is not allowed; only jax"):
        validate_source("import os\n" + skill())
    with pytest.raises(StaticRejection, match=r"attribute \.tofile is not available"):
        validate_source(skill("cur.map.tofile('x')"))
    with pytest.raises(StaticRejection, match=r"name 'np' is not defined for skill code"):
        validate_source(skill("np.any(cur.map)"))


def test_normalised_source_is_canonical():
    code = skill()
    variants = [
        "    " + code.replace("\n", "\n    "),
        code.replace("\n", "\r\n"),
        "\ufeff" + code + "\n\n\n",
        code.replace("\n", "   \n"),
    ]
    hashes = {validate_source(v).content_hash for v in variants}
    assert hashes == {validate_source(code).content_hash}
    assert normalise_source(normalise_source(code)) == normalise_source(code)


def test_policy_state_fields_track_craftax():
    from craftax.craftax.craftax_state import EnvState, Inventory, Mobs

    fields = {f.name for cls in (EnvState, Inventory, Mobs) for f in dataclasses.fields(cls)}
    assert policy.STATE_FIELDS <= fields
    assert fields - policy.STATE_FIELDS == {"state_rng", "fractal_noise_angles"}


def test_facade_holds_no_modules_and_is_read_only():
    namespace = policy.restricted_namespace()
    assert set(namespace["__builtins__"]) == policy.BUILTIN_NAMES | {"__build_class__", "__import__"}
    facades = [namespace["jax"], namespace["jnp"], namespace["jax"].lax]
    for facade in facades:
        assert not any(isinstance(v, types.ModuleType) for v in policy.facade_members(facade).values())
        with pytest.raises(AttributeError):
            facade.where = None
        with pytest.raises(AttributeError):  # what `from jax import __init__` would reach
            facade.__init__(where=None)
        with pytest.raises(TypeError):
            policy.facade_members(facade)["where"] = None
    assert not hasattr(namespace["jnp"], "save") and not hasattr(namespace["jax"], "debug")
    do_import = namespace["__builtins__"]["__import__"]
    assert do_import("jax.numpy", fromlist=("where",)) is namespace["jnp"]
    with pytest.raises(ImportError, match="may import only"):
        do_import("os")
