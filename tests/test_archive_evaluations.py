"""Benchmark evaluations as archive records: written with the token, listed with filters,
idempotent, validated, and carried by export/import, on SQLite and PostgreSQL."""

import pytest

from codesharp.clients.archive import ArchiveClient, ArchiveError
from codesharp.schemas import archive as s
from conftest import AUTH, TOKEN, live_archive


def evaluation(benchmark="crafting", score=12.5, **fields) -> s.EvaluationCreate:
    milestones = [s.MilestoneRate(name="craft_wood_pickaxe", rate=0.5, low=0.3, high=0.7, successes=8, mean_step=41.5),
                  s.MilestoneRate(name="craft_stone_pickaxe", rate=0.0, low=0.0, high=0.2, successes=0)]
    values = {"benchmark": benchmark, "checkpoint_step": 100, "env_step": 204800, "episodes": 16, "max_steps": 500,
              "seed": 3, "score": score, "score_unfloored": 0.0, "milestones": milestones,
              "reached_at": [[41, -1]] * 8 + [[42, -1]] * 8,
              "coverage": [s.MilestoneCoverage(milestone="craft_wood_pickaxe", skill="CraftWoodPickaxe", score=1.0),
                           s.MilestoneCoverage(milestone="craft_stone_pickaxe")],
              "solver_code": "class BenchmarkSolver: pass", "solver_certificate": "ab" * 32,
              "planner": {"backend": "offline", "attempts": 1}, **fields}
    return s.EvaluationCreate(**values)


def test_evaluations_are_recorded_listed_and_filtered(client):
    run = client.create_run(s.RunCreate(client_key="run-1"))
    first = client.create_evaluation(evaluation(run_id=run.id, client_key="e1", iteration=2))
    again = client.create_evaluation(evaluation(run_id=run.id, client_key="e1", score=99.0))
    assert again.id == first.id and again.score == 12.5  # same client key: the first record
    client.create_evaluation(evaluation("dungeon", score=3.0))
    assert first.archive_revision > 0 and first.milestones[0].mean_step == 41.5 and first.coverage[1].skill is None
    assert first.reached_at[0] == [41, -1] and len(first.reached_at) == 16
    everything = client.list_evaluations()
    assert [e.benchmark for e in everything.items] == ["crafting", "dungeon"]
    assert [e.id for e in client.list_evaluations(benchmark="dungeon").items] == [everything.items[1].id]
    assert [e.id for e in client.list_evaluations(run=run.id).items] == [first.id]
    page = client.list_evaluations(limit=1)
    assert len(page.items) == 1 and client.list_evaluations(cursor=page.next_cursor).items[0].benchmark == "dungeon"


def test_evaluation_writes_need_the_token_and_valid_bodies(client, http):
    body = evaluation().model_dump(mode="json")
    assert http.post("/v1/evaluations", json=body).status_code == 401
    bad = {**body, "score": 150.0}
    assert http.post("/v1/evaluations", json=bad, headers=AUTH).status_code == 422
    wrong_name = {**body, "milestones": [{**body["milestones"][0], "name": "Craft Wood!"}]}
    assert http.post("/v1/evaluations", json=wrong_name, headers=AUTH).status_code == 422
    assert http.post("/v1/evaluations", json={**body, "surprise": 1}, headers=AUTH).status_code == 422
    with pytest.raises(ArchiveError, match="no run 77"):
        client.create_evaluation(evaluation(run_id=77))
    assert client.list_evaluations().items == []


def test_evaluations_survive_export_and_import(client, other_db_url):
    run = client.create_run(s.RunCreate(client_key="run-x"))
    client.create_evaluation(evaluation(run_id=run.id, client_key="e-x"))
    document = client.export()
    assert len(document["evaluations"]) == 1
    with live_archive(other_db_url) as other, ArchiveClient(other.url, TOKEN) as target:
        target.create_run(s.RunCreate(client_key="another run"))  # ids differ between the archives
        target.import_archive(document)
        target.import_archive(document)
        (copied,) = target.list_evaluations().items
        runs = {r.client_key: r.id for r in target.list_runs()}
        assert copied.run_id == runs["run-x"] and copied.client_key == "e-x"
        assert [m.model_dump() for m in copied.milestones] == [m.model_dump() for m in client.list_evaluations().items[0].milestones]
