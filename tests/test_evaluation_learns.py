"""Proof on this machine that the learner learns and that the benchmarks measure it: the
demo preset trained briefly on the chain that leads to the Crafting benchmark's first
milestone (FindTree -> MineWood -> PlaceCraftingTable -> CraftWoodPickaxe), compared with
the same agent untrained on the same seeded worlds: zero-shot MineWood success, and
``codesharp eval`` (planner, sandbox, certified solver, scoring) on a benchmark of the
first two links, from a benchmark file (one training serves both, to keep CI short).

Why not the Crafting benchmark itself: 200 updates of the demo preset on this chain learn
FindTree, MineWood and PlaceCraftingTable, but not CraftWoodPickaxe (its success rate stays
near 0.1 % in training: crafting needs a table within one block and a wood left over), so
its milestone would compare chance with chance."""

import json
import secrets
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from learner_setup import KEY, certified

# ~5 min alone with a warm compile cache; with an empty one beside another test file, over 25 min
pytestmark = [pytest.mark.slow, pytest.mark.timeout(3600)]

CHAIN = ("FindTree", "MineWood", "PlaceCraftingTable", "CraftWoodPickaxe")
TRAINING = """
[ppo]
total_updates = 2000
[learner]
tensorboard = false
keep_checkpoints = 10
"""  # otherwise the demo preset as it is: open-ended training on the chain (checkpoint 0 kept), the
# learning rate nearly constant over the test's 100 updates (as this test was calibrated)
UPDATES = 100  # 100 updates x 64 envs x 32 steps = 204,800 steps
BENCHMARK = (
    Path(__file__).parents[1] / "docs" / "benchmarks" / "wood_and_table.toml"
)  # collect_wood, place_crafting_table


def _archive_of(run_dir, skills, token: str) -> str:
    """The run's archive: a SQLite file holding ``skills`` as the loop would have archived them."""
    from codesharp.clients.archive import ArchiveClient
    from codesharp.localserver import ThreadedServer
    from codesharp.schemas import archive as s
    from codesharp.sharp.library import library_by_name
    from codesharp_archive.app import create_app
    from codesharp_archive.migrate import upgrade
    from codesharp_archive.settings import ArchiveSettings

    db = f"sqlite:///{run_dir / 'archive.db'}"
    upgrade(db)
    with (
        ThreadedServer(create_app(ArchiveSettings(db=db, token=token))) as server,
        ArchiveClient(server.url, token) as client,
    ):
        for skill in skills:
            spec = library_by_name()[skill.name]
            client.create_skill(
                s.SkillCreate(
                    name=spec.name,
                    category=spec.category,
                    description=spec.description,
                    index=skill.index,
                    version=s.VersionCreate(
                        code=skill.code,
                        certificate=skill.certificate,
                        success_condition=spec.success_condition,
                        conditions=[
                            s.ConditionCreate(condition=c.condition, prerequisite=c.prerequisite)
                            for c in spec.conditions
                        ],
                    ),
                )
            )
        client.create_run(s.RunCreate(client_key=f"run/{run_dir.name}/1"))
    return db


def _evaluate(run_dir, checkpoints: str) -> list[dict]:
    """``codesharp eval`` of ``checkpoints`` (comma-separated) in one process: a summary each."""
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "codesharp.cli",
            "eval",
            "--run-dir",
            str(run_dir),
            "--checkpoint",
            checkpoints,
            "--benchmark-file",
            str(BENCHMARK),
            "--episodes",
            "128",
            "--max-steps",
            "150",
            "--seed",
            "0",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert out.returncode == 0, out.stderr[-4000:]
    return [json.loads(line) for line in out.stdout.strip().splitlines() if line.startswith("{")]


def test_trained_agent_mines_wood_and_places_a_table_more_often_than_untrained(tmp_path):
    from codesharp.config import load_config
    from codesharp_learner.embed import SkillEmbedder
    from codesharp_learner.learner import Learner

    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "training.toml").write_text(TRAINING)
    skills, token = certified(*CHAIN), secrets.token_hex(12)
    settings = {
        "run_dir": str(run_dir),
        "preset": "demo",
        "config_file": str(run_dir / "training.toml"),
        "db": _archive_of(run_dir, skills, token),
        "token": token,
        "key": KEY,
        "fm": {"backend": "offline", "seed": 0},
        "seed": 0,
    }
    (run_dir / "run.json").write_text(json.dumps(settings))
    config = load_config("demo", settings["config_file"])
    learner = Learner(config, run_dir, KEY, seed=0)
    learner.set_archive(skills, SkillEmbedder().embed(list(CHAIN)))
    learner.save()  # checkpoint 0: the untrained agent
    wood = learner.skills[1]
    (wood_before,) = learner.zero_shot([wood], seed=123, episodes=128, max_steps=60)
    learner.train(UPDATES)
    learner.save()
    (wood_after,) = learner.zero_shot([wood], seed=123, episodes=128, max_steps=60)
    learner.close()
    print(f"MineWood zero-shot: untrained {wood_before.as_dict()}, trained {wood_after.as_dict()}")
    assert wood_after.low > wood_before.high, (wood_before, wood_after)  # 95 % intervals apart

    untrained, trained = _evaluate(run_dir, "0,latest")
    assert untrained["checkpoint"] == 0 and trained["checkpoint"] == UPDATES
    before, after = (r["benchmarks"]["wood_and_table"] for r in (untrained, trained))
    print(f"wood_and_table: untrained {before}, trained {after}")
    for early, late in zip(before["milestones"], after["milestones"], strict=True):
        assert early["name"] == late["name"]
        assert late["low"] > early["high"], (early, late)  # 95 % intervals apart
    assert [m["name"] for m in after["milestones"]] == ["collect_wood", "place_crafting_table"]
    assert after["score"] > before["score"] and after["score_unfloored"] > 0
    assert np.isfinite(after["score_unfloored"])
