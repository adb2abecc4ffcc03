"""Benchmark evaluations as archive records: written with the token, listed with filters,
idempotent, validated, and carried by export/import, on SQLite and PostgreSQL."""

import pytest
from conftest import AUTH, TOKEN, live_archive

from codesharp.clients.archive import ArchiveClient, ArchiveError
from codesharp.evaluation.score import benchmark_score, geometric_mean_score
from codesharp.schemas import archive as s
from codesharp.schemas import evaluations as ev


def evaluation(benchmark="crafting", rates=(0.5, 0.0), **fields) -> ev.EvaluationCreate:
    names = ("craft_wood_pickaxe", "craft_stone_pickaxe")
    milestones = [
        ev.MilestoneRate(
            name=name,
            rate=rate,
            low=max(0.0, rate - 0.2),
            high=min(1.0, rate + 0.2),
            successes=round(16 * rate),
            mean_step=41.5 if rate else None,
        )
        for name, rate in zip(names, rates, strict=True)
    ]
    values = {
        "benchmark": benchmark,
        "checkpoint_step": 100,
        "env_step": 204800,
        "episodes": 16,
        "max_steps": 500,
        "seed": 3,
        "score": benchmark_score(rates),
        "score_unfloored": geometric_mean_score(rates),
        "milestones": milestones,
        "reached_at": [[41, -1]] * 8 + [[42, -1]] * 8,
        "coverage": [
            ev.MilestoneCoverage(milestone="craft_wood_pickaxe", skill="CraftWoodPickaxe", score=1.0),
            ev.MilestoneCoverage(milestone="craft_stone_pickaxe"),
        ],
        "solver_code": "class BenchmarkSolver: pass",
        "solver_certificate": "ab" * 32,
        "planner": {"backend": "offline", "attempts": 1},
        **fields,
    }
    return ev.EvaluationCreate(**values)


def test_evaluations_are_recorded_listed_and_filtered(client):
    run = client.create_run(s.RunCreate(client_key="run-1"))
    first = client.create_evaluation(evaluation(run_id=run.id, client_key="e1", iteration=2))
    again = client.create_evaluation(evaluation(run_id=run.id, client_key="e1", rates=(1.0, 0.25)))
    assert again.id == first.id and again.score == pytest.approx(51**0.5 - 1)  # same client key: the first record
    client.create_evaluation(evaluation("dungeon", rates=(0.25, 0.25)))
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
    floored = http.post("/v1/evaluations", json={**body, "score": 100 * (0.5 / 32) ** 0.5}, headers=AUTH)
    assert floored.status_code == 422 and "score 12.5000 does not follow from the milestone rates" in floored.text
    assert http.post("/v1/evaluations", json={**body, "score_unfloored": 6.1}, headers=AUTH).status_code == 422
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
        assert [m.model_dump() for m in copied.milestones] == [
            m.model_dump() for m in client.list_evaluations().items[0].milestones
        ]


def test_an_export_from_before_table1s_score_is_scored_again_on_import(client, other_db_url):
    client.create_evaluation(evaluation(client_key="old"))
    document = client.export()
    assert document["format_version"] == s.SCORE_FORMAT_VERSION
    old = {
        **document,
        "format_version": 1,
        "evaluations": [{**document["evaluations"][0], "score": 100 * (0.5 / 32) ** 0.5}],
    }  # the floor at 1/(2E), E = 16
    with live_archive(other_db_url) as other, ArchiveClient(other.url, TOKEN) as target:
        target.import_archive(old)
        (copied,) = target.list_evaluations().items
        assert copied.score == pytest.approx(51**0.5 - 1) and copied.score_unfloored == 0.0
        with pytest.raises(ArchiveError, match="does not follow from the milestone rates"):
            target.import_archive(
                {**old, "format_version": 2, "evaluations": [{**old["evaluations"][0], "client_key": "new"}]}
            )


def test_the_migration_scores_old_records_again_and_back(db_url):
    """0008 recomputes stored scores from the stored rates (and its downgrade restores the
    floored geometric mean), on both databases."""
    import sqlalchemy as sa
    from alembic import command

    from codesharp_archive.db import make_engine
    from codesharp_archive.migrate import alembic_config

    engine, config = make_engine(db_url), alembic_config()

    def migrate(step, revision):
        with engine.connect() as connection:
            config.attributes["connection"] = connection
            step(config, revision)
            connection.commit()

    def scores():
        with engine.connect() as connection:
            return connection.execute(sa.text("SELECT score, score_unfloored FROM evaluations")).one()

    try:
        migrate(command.downgrade, "0007")
        row = evaluation(rates=(0.5, 0.25)).model_dump(mode="json", exclude={"client_key", "run_id", "agent"})
        table = sa.Table("evaluations", sa.MetaData(), autoload_with=engine)
        with engine.begin() as connection:
            connection.execute(
                table.insert().values(
                    {**row, "score": 1.0, "score_unfloored": 2.0, "archive_revision": 0, "created_at": sa.func.now()}
                )
            )
        migrate(command.upgrade, "head")
        assert scores() == pytest.approx((51**0.5 * 26**0.5 - 1, 100 * 0.125**0.5))
        migrate(command.downgrade, "0007")
        assert scores() == pytest.approx((100 * 0.125**0.5,) * 2)  # no rate below the floor 1/32
        migrate(command.upgrade, "head")
    finally:
        engine.dispose()


def test_the_migrations_build_the_schema_the_models_declare(db_url):
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    from codesharp_archive.db import make_engine
    from codesharp_archive.models import Base

    engine = make_engine(db_url)
    try:
        with engine.connect() as connection:
            assert compare_metadata(MigrationContext.configure(connection), Base.metadata) == []
    finally:
        engine.dispose()


def test_an_evaluation_names_its_agent_and_lists_filter_by_it(client, http):
    assert client.create_evaluation(evaluation(client_key="c")).agent == "codesharp"  # the default
    expert = client.create_evaluation(evaluation(client_key="t", agent="task-expert:crafting"))
    client.create_evaluation(evaluation(client_key="r", agent="react:Qwen/Qwen3-8B"))
    assert [e.id for e in client.list_evaluations(agent="task-expert:crafting").items] == [expert.id]
    assert len(client.list_evaluations().items) == 3
    body = evaluation().model_dump(mode="json")
    for bad in ("", "ppo", "task-expert:", "react:two words"):
        assert http.post("/v1/evaluations", json={**body, "agent": bad}, headers=AUTH).status_code == 422


def test_analyses_are_recorded_listed_and_carried_by_export_and_import(client, http, other_db_url):
    run = client.create_run(s.RunCreate(client_key="run-a"))
    payload = {
        "skills": [{"skill": "MineWood", "first": {"rate": 0.25}, "elite": {"rate": 0.5}, "gain": 0.25}],
        "mean_gain": 0.25,
    }
    first = client.create_analysis(
        ev.AnalysisCreate(
            client_key="a1", run_id=run.id, kind="refinement", checkpoint_step=8, env_step=2048, payload=payload
        )
    )
    again = client.create_analysis(ev.AnalysisCreate(client_key="a1", kind="refinement", payload={}))
    assert again.id == first.id and again.payload == payload  # the same client key: the first record
    client.create_analysis(ev.AnalysisCreate(kind="other-kind", payload={"x": 1}))
    assert [a.id for a in client.list_analyses(kind="refinement").items] == [first.id]
    assert [a.id for a in client.list_analyses(run=run.id).items] == [first.id]
    assert len(client.list_analyses().items) == 2
    for bad in (
        {"kind": "Refinement!", "payload": {}},
        {"kind": "refinement"},
        {
            "kind": "x",
            "payload": [],
        },
    ):
        assert http.post("/v1/analyses", json=bad, headers=AUTH).status_code == 422
    assert http.post("/v1/analyses", json={"kind": "x", "payload": {}}).status_code == 401
    with pytest.raises(ArchiveError, match="no run 77"):
        client.create_analysis(ev.AnalysisCreate(kind="refinement", run_id=77, payload={}))
    document = client.export()
    with live_archive(other_db_url) as other, ArchiveClient(other.url, TOKEN) as target:
        target.import_archive(document)
        target.import_archive(document)
        copied = target.list_analyses(kind="refinement").items
        assert len(copied) == 1 and copied[0].payload == payload and copied[0].client_key == "a1"
        assert copied[0].run_id == {r.client_key: r.id for r in target.list_runs()}["run-a"]
