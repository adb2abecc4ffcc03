"""Skill artifacts: one trace, exported, checked, and the only thing programs run."""

import base64
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import export
from sharp_states import reset_state

from codesharp.sharp.artifact import (
    MAX_ARRAY_ELEMENTS,
    PLATFORMS,
    ArtifactError,
    ArtifactTooLarge,
    export_skill,
    export_trusted,
    input_paths,
    load_artifact,
    state_template,
    template_of,
)
from codesharp.sharp.compiler import LoadedSkill, compile_archive
from codesharp.sharp.library import library_by_name, library_sources
from codesharp.sharp.skill import load_trusted_skill

pytestmark = pytest.mark.slow


def batched(*states):
    return jax.tree.map(lambda *leaves: jnp.stack([jnp.asarray(x) for x in leaves]), *states)


class TraceCounting:
    """Not loadable skill code (the static checks forbid state on self): a program object
    whose every trace after the first returns NaN, as code that told the sandbox's trace
    from the learner's could."""

    parent_skill_index = 3
    assigned_reward = 1.0

    def __init__(self):
        self.traces = 0
        self.cond_fns = (lambda states: states[1].inventory.wood >= 1,)
        self.prereq_fns = (lambda states: (0, 0.0, False),)

    def _finalize(self, prev, cur):
        self.traces += 1
        success = cur.inventory.wood >= 1
        bad = jnp.nan if self.traces > 1 else 0.0
        return self.parent_skill_index, jnp.where(success, 1.0, 0.0) + bad, success


def test_the_template_read_off_the_sandbox_states_is_the_traced_one():
    """The sandbox's check processes export for the shapes of their batch of states; the
    learner loads artifacts against the traced template: the two must be the same."""
    from codesharp_sandbox import states

    with open(states.ensure(), "rb") as file:
        prev, cur, _ = states.load(file)
    traced = state_template()
    for batch in (prev, cur):
        read = template_of(batch)
        assert jax.tree.structure(read) == jax.tree.structure(traced)
        assert [(x.shape, x.dtype, x.weak_type) for x in jax.tree.leaves(read)] == [
            (x.shape, x.dtype, x.weak_type) for x in jax.tree.leaves(traced)
        ]


def test_a_program_is_traced_once_and_the_artifact_is_what_runs():
    program = TraceCounting()
    template = state_template()
    artifact = load_artifact(export_skill(program, template), template)
    assert program.traces == 1
    archive = compile_archive(
        [
            LoadedSkill(
                0,
                "Base",
                load_artifact(export_trusted(library_by_name()["FindTree"].to_code(0, {}), template), template),
            ),
            LoadedSkill(3, "Counting", artifact),
        ]
    )
    state = reset_state(0)
    wooded = state.replace(inventory=state.inventory.replace(wood=2))
    evaluate = jax.jit(archive.evaluate)
    for prev, cur in ((state, state), (state, wooded), (wooded, wooded)):
        ev = evaluate(batched(prev, prev), batched(cur, cur))
        assert np.isfinite(np.asarray(ev.reward)).all() and not bool(ev.invalid.any())
    assert float(evaluate(batched(state), batched(wooded)).reward[0, 1]) == 1.0
    assert program.traces == 1  # compiling and running the archive never called the skill's Python


def test_artifacts_match_the_python_skills_on_real_states():
    sources = library_sources([library_by_name()[n] for n in ("FindTree", "MineWood", "PlaceCraftingTable")])
    template = state_template()
    prev = [reset_state(seed) for seed in range(3)]
    cur = [p.replace(inventory=p.inventory.replace(wood=seed)) for seed, p in enumerate(prev)]
    leaves = dict(zip(input_paths(template), jax.tree_util.tree_leaves((batched(*prev), batched(*cur))), strict=True))
    for index, _spec, code in sources:
        program = load_trusted_skill(code)
        loaded = load_artifact(export_trusted(code, template), template)
        assert loaded.skill_index == index and loaded.num_conditions == len(program.cond_fns)
        assert set(loaded.inputs) < set(leaves)  # only what the skill reads
        conds, reward, done = jax.jit(loaded.evaluate)(leaves)
        for lane, (p, c) in enumerate(zip(prev, cur, strict=True)):
            expected = [bool(fn((p, c))) for fn in program.cond_fns]
            _, want_reward, want_done = program._finalize(p, c)
            assert np.asarray(conds[lane]).tolist() == expected
            assert float(reward[lane]) == float(want_reward) and bool(done[lane]) == bool(want_done)


def test_artifacts_are_lowered_for_every_platform_and_tied_to_state_paths():
    template = state_template()
    text = export_trusted(library_by_name()["MineWood"].to_code(4, {"FindTree": 0}), template)
    envelope = json.loads(text)
    exported = export.deserialize(bytearray(base64.b64decode(envelope["module"])))
    assert set(PLATFORMS) <= set(exported.platforms)
    assert envelope["prerequisites"] == [0] and envelope["skill_index"] == 4
    renamed = json.dumps(
        {**envelope, "inputs": ["cur.inventory.secret" if p == "cur.inventory.wood" else p for p in envelope["inputs"]]}
    )
    with pytest.raises(ArtifactError, match="cur.inventory.secret"):
        load_artifact(renamed, template)
    with pytest.raises(ArtifactError, match="inputs"):
        load_artifact(json.dumps({**envelope, "inputs": envelope["inputs"][:-1]}), template)
    with pytest.raises(ArtifactError, match="condition"):
        load_artifact(json.dumps({**envelope, "prerequisites": [0, 0]}), template)  # the module returns one condition
    for garbage in ("", "{", json.dumps({"format": "other"}), json.dumps({**envelope, "module": "!!"})):
        with pytest.raises(ArtifactError):
            load_artifact(garbage, template)


def test_custom_calls_in_a_module_are_refused_at_load():
    template = state_template()
    envelope = json.loads(export_trusted(library_by_name()["FindTree"].to_code(0, {}), template))
    (b,) = export.symbolic_shape("b")

    def with_lapack(player_position):  # LAPACK through a custom call: allowed by jax.export, not by us
        matrix = jnp.eye(3, dtype=jnp.float32) * player_position[:, :1, None].astype(jnp.float32)
        return (
            jnp.ones((player_position.shape[0], 0), bool),
            jnp.linalg.eigh(matrix)[0][:, 0],
            jnp.zeros(player_position.shape[0], bool),
        )

    spec = jax.ShapeDtypeStruct((b, 2), jnp.int32)
    module = export.export(jax.jit(with_lapack), platforms=("cpu",))(spec)
    assert "custom_call" in module.mlir_module()
    forged = json.dumps(
        {
            **envelope,
            "prerequisites": [],
            "inputs": ["cur.player_position"],
            "module": base64.b64encode(module.serialize()).decode(),
        }
    )
    with pytest.raises(ArtifactError, match="custom calls"):
        load_artifact(forged, template)


class DeadAllocation:
    parent_skill_index = 0
    assigned_reward = 1.0
    cond_fns = ()
    prereq_fns = ()

    def _finalize(self, prev, cur):
        _unused = jnp.ones((MAX_ARRAY_ELEMENTS + 1,)) * 2.0
        success = cur.inventory.wood >= 1
        return self.parent_skill_index, jnp.where(success, 1.0, 0.0), success


def test_arrays_beyond_the_bound_are_refused_even_when_dead():
    with pytest.raises(ArtifactTooLarge, match="elements"):
        export_skill(DeadAllocation(), state_template())


def test_vetting_leaves_out_bad_versions_and_what_depends_on_them():
    from dataclasses import replace

    from learner_setup import KEY, certified

    from codesharp.sharp.certified import compile_certified, vet_archive

    skills = {
        k.name: k for k in certified("FindTree", "MineWood", "PlaceCraftingTable", "FindLake", "FindCow", "FindStone")
    }
    tree, wood = skills["FindTree"], skills["MineWood"]
    forged = replace(tree, certificate=tree.certificate[:-4] + "0000")
    moved = replace(skills["FindStone"], index=40)  # a valid artifact under another index
    stale = replace(skills["FindCow"], quarantine_reason="rewards were not finite")
    vetted = [forged, wood, skills["PlaceCraftingTable"], skills["FindLake"], stale, moved]
    kept, quarantined = vet_archive(vetted, KEY, 64)
    assert [k.name for k in kept] == ["FindLake"]
    reasons = {q.skill.name: q.reason for q in quarantined}
    assert set(reasons) == {"FindTree", "MineWood", "PlaceCraftingTable", "FindStone"}  # FindCow was marked before
    assert "certificate" in reasons["FindTree"] and f"prerequisite index {tree.index}" in reasons["MineWood"]
    assert "exported for index" in reasons["FindStone"]
    assert compile_certified(kept, KEY, 64).names == ("FindLake",)
    whole = tuple(skills.values())
    assert vet_archive(whole, KEY, 64) == (whole, [])


def test_a_version_vetted_once_is_remembered_but_a_changed_one_is_checked_again():
    from dataclasses import replace

    from learner_setup import KEY, certified

    from codesharp.sharp.acceptance import certify
    from codesharp.sharp.artifact import artifact_hash
    from codesharp.sharp.certified import vet_archive
    from codesharp.sharp.static_check import validate_source

    (tree,) = certified("FindTree")
    assert vet_archive([tree], KEY, 64) == ((tree,), [])
    assert vet_archive([tree], KEY, 64) == ((tree,), [])  # from the process's memory
    tampered = replace(tree, artifact=tree.artifact[:-8] + "AAAAAAAA")
    assert "certificate" in vet_archive([tampered], KEY, 64)[1][0].reason
    checked_for_64 = replace(
        tree,
        certificate=certify(validate_source(tree.code).content_hash, artifact_hash(tree.artifact), KEY, "strict", 64),
    )
    assert vet_archive([checked_for_64], KEY, 64) == ((checked_for_64,), [])
    assert "check it again with the sandbox" in vet_archive([checked_for_64], KEY, 128)[1][0].reason
    assert "certificate" in vet_archive([tree], "another-key", 64)[1][0].reason
