"""The archive's REST API over real HTTP, on SQLite and on PostgreSQL."""

import threading

import pytest
from archive_data import SEED_NAMES, add_seed, learnability_test, skill, version
from conftest import TOKEN, live_archive
from pydantic import ValidationError

from codesharp.clients.archive import ArchiveError
from codesharp.hashing import content_hash
from codesharp.schemas import archive as s


def test_skill_lifecycle_and_listing(client):
    add_seed(client)
    wood = client.create_skill(skill("MineWood", "FindTree", category="Resource Gathering", iteration=1))
    assert wood.index == 3 and wood.prerequisites == ["FindTree"] and wood.version == 1
    assert wood.content_hash == content_hash(wood.code)
    assert wood.conditions[0].prerequisite_index == 0
    assert "C1: not (needs FindTree)? -> FindTree" in wood.pseudo_code
    page = client.list_skills()
    assert [item.name for item in page.items] == [*SEED_NAMES, "MineWood"]
    assert page.next_cursor is None
    assert [i.name for i in client.list_skills(category="Navigation").items] == list(SEED_NAMES)
    assert [i.name for i in client.list_skills(iteration=1).items] == ["MineWood"]
    assert [i.name for i in client.list_skills(max_iteration=0).items] == list(SEED_NAMES)
    assert client.get_skill("MineWood").description == "The agent does MineWood."


def test_keyset_pagination_visits_every_skill_once(client):
    for i in range(23):
        client.create_skill(skill(f"S{i}", *([f"S{i - 1}"] if i else [])))
    names, cursor, pages = [], None, 0
    while True:
        page = client.list_skills(limit=5, cursor=cursor)
        names += [item.name for item in page.items]
        pages += 1
        if page.next_cursor is None:
            break
        cursor = page.next_cursor
    assert names == [f"S{i}" for i in range(23)] and pages == 5
    assert [sk.name for sk in client.iter_skills()] == names


def test_explicit_index_and_index_conflict(client):
    client.create_skill(skill("FindTree", index=50))
    with pytest.raises(ArchiveError) as taken:
        client.create_skill(skill("FindLake", index=50))
    assert taken.value.status_code == 409 and "next free index is 51" in taken.value.detail
    assert client.create_skill(skill("FindLake")).index == 51


def test_create_is_idempotent_and_names_are_unique(client):
    first = client.create_skill(skill("FindTree"))
    again = client.create_skill(skill("FindTree"))
    assert again.index == first.index and len(client.list_skills().items) == 1
    with pytest.raises(ArchiveError) as clash:
        client.create_skill(skill("FindTree", code="class Skill:\n    other = 1\n"))
    assert clash.value.status_code == 409 and "already exists" in clash.value.detail


def test_unknown_prerequisite_is_rejected_and_nothing_is_written(client):
    add_seed(client)
    before = client.export()
    with pytest.raises(ArchiveError) as bad:
        client.create_skill(skill("MineWood", "FindTree", "NoSuchSkill"))
    assert bad.value.status_code == 422 and "'NoSuchSkill'" in bad.value.detail and "condition 2" in bad.value.detail
    assert client.export()["skills"] == before["skills"]


def test_cycles_are_refused(client):
    add_seed(client)
    client.create_skill(skill("MineWood", "FindTree"))
    client.create_skill(skill("CraftTable", "MineWood"))
    with pytest.raises(ArchiveError) as cycle:
        client.add_version("FindTree", version("class Skill: cyc = 1", "CraftTable"))
    assert cycle.value.status_code == 409
    assert "FindTree -> CraftTable -> MineWood -> FindTree" in cycle.value.detail
    with pytest.raises(ArchiveError) as itself:
        client.add_version("MineWood", version("class Skill: me = 1", "MineWood"))
    assert itself.value.status_code == 409
    assert len(client.list_versions("FindTree")) == 1 and len(client.list_versions("MineWood")) == 1


def test_versions_elites_and_mutation_guard(client):
    add_seed(client)
    client.create_skill(skill("MineWood", "FindTree"))
    v2 = client.add_version(
        "MineWood",
        version(
            "class Skill: v = 2",
            "FindTree",
            "FindLake",
            origin=s.SkillOrigin.mutation,
            parent_version=1,
            mutation_heuristic=s.MutationHeuristic.crossover,
        ),
    )
    assert v2.number == 2 and not v2.is_elite and v2.parent_version == 1
    assert (
        client.add_version("MineWood", version("class Skill: v = 2", "FindTree", "FindLake")).number == 2
    )  # idempotent
    assert client.get_skill("MineWood").version == 1
    assert client.set_elite("MineWood", 2).prerequisites == ["FindTree", "FindLake"]
    versions = client.list_versions("MineWood")
    assert [v.is_elite for v in versions] == [False, True]
    with pytest.raises(ArchiveError) as changed:
        client.add_version(
            "MineWood",
            version(
                "class Skill: v = 3",
                "FindTree",
                success="cur.inventory.wood >= 2",
                origin=s.SkillOrigin.mutation,
                parent_version=2,
            ),
        )
    assert changed.value.status_code == 422 and "success condition" in changed.value.detail
    v3 = client.add_version("MineWood", version("class Skill: v = 3", "FindCow", make_elite=True, certificate="c" * 64))
    assert v3.is_elite and client.get_skill("MineWood").version == 3
    assert v3.certificate == client.get_skill("MineWood").certificate == "c" * 64 and versions[0].certificate == ""
    with pytest.raises(ArchiveError) as missing:
        client.set_elite("MineWood", 9)
    assert missing.value.status_code == 404


def test_artifacts_are_served_only_when_asked_and_quarantine_keeps_the_first_reason(client):
    add_seed(client)
    client.create_skill(skill("MineWood", "FindTree"))
    client.add_version(
        "MineWood",
        version(
            "class Skill: v = 2",
            "FindTree",
            artifact='{"format": "x"}',
            certificate="k" * 16 + ":" + "c" * 64,
            make_elite=True,
        ),
    )
    assert client.get_skill("MineWood").artifact is None
    assert client.get_skill("MineWood", artifacts=True).artifact == '{"format": "x"}'
    listed = {k.name: k for k in client.list_skills(artifacts=True).items}
    assert listed["MineWood"].artifact == '{"format": "x"}' and listed["FindTree"].artifact == ""
    assert [v.artifact for v in client.list_versions("MineWood", artifacts=True)] == ["", '{"format": "x"}']
    marked = client.quarantine_version("MineWood", 2, "the certified artifact does not load")
    again = client.quarantine_version("MineWood", 2, "a later reason")  # a retry or a second report
    assert marked.quarantine_reason == again.quarantine_reason == "the certified artifact does not load"
    assert client.get_skill("MineWood").quarantine_reason == "the certified artifact does not load"
    assert client.list_versions("MineWood")[0].quarantine_reason is None
    with pytest.raises(ArchiveError) as missing:
        client.quarantine_version("MineWood", 7, "no such version")
    assert missing.value.status_code == 404


def test_quarantine_marks_the_proposal_or_mutation_the_version_came_from(client, tmp_path):
    add_seed(client)
    proposal = client.create_proposal(s.ProposalCreate(iteration=1, name="MineWood", status=s.ProposalStatus.accepted))
    from_proposal = version("class Skill: v = 1", "FindTree", proposal_id=proposal.id)
    client.create_skill(skill("MineWood", "FindTree").model_copy(update={"version": from_proposal}))
    mutation = client.create_mutation(
        s.MutationCreate(iteration=2, skill="MineWood", parent_version=1, heuristic=s.MutationHeuristic.simplicity)
    )
    client.add_version(
        "MineWood",
        version(
            "class Skill: v = 2", "FindTree", origin=s.SkillOrigin.mutation, parent_version=1, mutation_id=mutation.id
        ),
    )
    client.quarantine_version("MineWood", 2, "its reward was not finite")
    assert client.list_mutations().items[0].quarantine_reason == "its reward was not finite"
    assert client.list_proposals().items[0].quarantine_reason is None  # version 1 still runs
    client.quarantine_version("MineWood", 1, "its certificate does not check out")
    assert client.list_proposals().items[0].quarantine_reason == "its certificate does not check out"
    from codesharp.clients.archive import ArchiveClient
    from codesharp_archive.migrate import upgrade

    document, copy_url = client.export(), f"sqlite:///{tmp_path / 'copy.db'}"
    upgrade(copy_url)
    with live_archive(copy_url) as server:
        with ArchiveClient(server.url, TOKEN) as copy:
            copy.import_archive(document)
            assert copy.list_proposals().items[0].quarantine_reason == "its certificate does not check out"
            assert copy.list_mutations().items[0].quarantine_reason == "its reward was not finite"


def test_an_archive_can_refuse_versions_not_certified_under_its_key(db_url):
    from codesharp.clients.archive import ArchiveClient
    from codesharp.sharp.acceptance import certify, key_id

    key = "the-run-sandbox-key-0123456789abcdef"
    with live_archive(db_url, require_key_id=key_id(key)) as server, ArchiveClient(server.url, TOKEN, attempts=2) as c:
        for bad in (
            {},
            {"certificate": certify("a" * 64, "b" * 64, "another-key-0123456789abcdef"), "artifact": "{}"},
            {"certificate": certify("a" * 64, "b" * 64, key)},
        ):  # no artifact
            with pytest.raises(ArchiveError) as refused:
                c.create_skill(
                    s.SkillCreate(name="FindTree", category="Navigation", version=version("class Skill: pass", **bad))
                )
            assert refused.value.status_code == 422 and key_id(key) in refused.value.detail
        good = version("class Skill: pass", certificate=certify("a" * 64, "b" * 64, key), artifact="{}")
        assert c.create_skill(s.SkillCreate(name="FindTree", category="Navigation", version=good)).name == "FindTree"
        assert c.list_skills().items[0].name == "FindTree"
        document = c.export()
        foreign = certify("c" * 64, "d" * 64, "another-key-0123456789abcdef")
        document["skills"].append(
            {
                **document["skills"][0],
                "name": "FindLake",
                "index": 1,
                "versions": [
                    {**document["skills"][0]["versions"][0], "code": "class Skill: lake = 1", "certificate": foreign}
                ],
            }
        )
        with pytest.raises(ArchiveError) as refused:
            c.import_archive(document)  # an import is held to the same rule
        assert refused.value.status_code == 422 and "version 1 of FindLake" in refused.value.detail
        assert [k.name for k in c.list_skills().items] == ["FindTree"]
        document["skills"][-1]["versions"][0]["certificate"] = certify("c" * 64, "d" * 64, key)
        assert c.import_archive(document).skills_created == 1


def test_success_rates_are_atomic_per_batch(client):
    add_seed(client)
    recorded = client.record_success_rates([s.SuccessRateIn(skill="FindTree", value=0.25, episodes=8, env_step=100)])
    assert recorded == {"recorded": 1}
    assert client.get_skill("FindTree").success_rate == 0.25
    with pytest.raises(ArchiveError) as bad:
        client.record_success_rates(
            [s.SuccessRateIn(skill="FindLake", value=0.5), s.SuccessRateIn(skill="Nope", value=0.5)]
        )
    assert bad.value.status_code == 422 and "rate 2" in bad.value.detail
    assert client.get_skill("FindLake").success_rate is None
    history = client.list_success_rates("FindTree")
    assert [(r.value, r.episodes, r.env_step) for r in history.items] == [(0.25, 8, 100)]


def test_every_write_retried_after_its_commit_changes_nothing(client):
    """A client that retries a write whose answer it lost (the write committed) must not
    duplicate anything: each write below is sent twice."""
    add_seed(client)
    twice = lambda call, *args: [call(*args), call(*args)]  # noqa: E731
    batch = [s.SuccessRateIn(skill=n, value=0.5, episodes=4, env_step=64) for n in SEED_NAMES]
    twice(client.record_success_rates, batch)
    assert all(len(client.list_success_rates(n).items) == 1 for n in SEED_NAMES)
    made = client.create_proposal(s.ProposalCreate(client_key="it1/p0", iteration=1, name="MineWood"))
    twice(client.update_proposal, made.id, s.ProposalUpdate(status=s.ProposalStatus.compile_failed, error="NameError"))
    assert [h["status"] for h in client.list_proposals(iteration=1).items[0].history] == ["parsed", "compile_failed"]
    twice(client.create_skill, skill("MineWood", "FindTree"))
    twice(client.add_version, "MineWood", version("class Skill: v = 2", "FindTree"))
    twice(client.quarantine_version, "MineWood", 2, "a reason")
    assert [v.number for v in client.list_versions("MineWood")] == [1, 2]
    twice(
        client.create_mutation,
        s.MutationCreate(
            client_key="it1/MineWood/v1/m0",
            iteration=1,
            skill="MineWood",
            parent_version=1,
            heuristic=s.MutationHeuristic.crossover,
        ),
    )
    twice(client.upsert_iteration, s.IterationUpsert(number=1, phase=s.IterationPhase.training))
    twice(client.create_checkpoint, s.CheckpointCreate(step=64, location="/ckpt/64"))
    assert len(client.list_mutations(skill="MineWood").items) == 1 and len(client.list_iterations().items) == 1
    assert len(client.list_checkpoints().items) == 1


def test_a_promotion_is_one_write_that_a_retry_or_an_interruption_cannot_split(client):
    """Promoting a mutation writes the version, makes it the elite, accepts the mutation
    and records its zero-shot rate in one transaction; sent again it changes nothing."""
    add_seed(client)
    client.create_skill(skill("MineWood", "FindTree"))
    mutation = client.create_mutation(
        s.MutationCreate(
            client_key="it2/MineWood/v1/m0",
            iteration=2,
            skill="MineWood",
            parent_version=1,
            heuristic=s.MutationHeuristic.efficiency,
        )
    )
    promoted = version(
        "class Skill: v = 2",
        "FindTree",
        origin=s.SkillOrigin.mutation,
        parent_version=1,
        mutation_heuristic=s.MutationHeuristic.efficiency,
        mutation_id=mutation.id,
        make_elite=True,
        initial_rate=0.75,
    )
    for _ in range(2):
        written = client.add_version("MineWood", promoted)
    assert written.number == 2 and written.is_elite and client.get_skill("MineWood").version == 2
    recorded = client.list_mutations(skill="MineWood").items
    assert [(m.accepted, m.version) for m in recorded] == [(True, 2)]
    rates = client.list_success_rates("MineWood").items
    assert [(r.value, r.version) for r in rates] == [(0.75, 2)] and client.get_skill("MineWood").success_rate == 0.75


def test_graph_complexity_follows_section_3_3(client):
    add_seed(client)
    client.create_skill(skill("MineWood", "FindTree"))
    client.create_skill(skill("Table", "MineWood", "FindTree"))
    client.create_skill(skill("Pickaxe", "MineWood", "Table"))
    graph = client.graph()
    complexity = {n.name: n.complexity for n in graph.nodes}
    # C = 1 + sum of prerequisites' C, per condition.
    assert complexity == {"FindTree": 1, "FindLake": 1, "FindCow": 1, "MineWood": 2, "Table": 4, "Pickaxe": 7}
    # a prerequisite named by many conditions counts once: 32 conditions on MineWood are not 32 MineWoods
    client.create_skill(skill("Stacked", *["MineWood"] * 32))
    assert {n.name: n.complexity for n in client.graph().nodes}["Stacked"] == 1 + complexity["MineWood"]
    assert {(e.source, e.target) for e in graph.edges} == {
        ("FindTree", "MineWood"),
        ("MineWood", "Table"),
        ("FindTree", "Table"),
        ("MineWood", "Pickaxe"),
        ("Table", "Pickaxe"),
    }


def test_embeddings_round_trip_as_float32(client):
    client.create_skill(skill("FindTree", embedding=s.EmbeddingIn(model="all-MiniLM-L6-v2", vector=[0.5, -1.25, 3.0])))
    client.create_skill(skill("FindLake"))
    assert client.get_embedding("FindTree").vector == [0.5, -1.25, 3.0]
    assert client.get_embedding("FindLake") is None
    client.put_embedding("FindLake", s.EmbeddingIn(model="m", vector=[0.1] * 384))
    stored = {e.skill: e for e in client.list_embeddings()}
    assert stored["FindLake"].dim == 384 and stored["FindLake"].vector[0] == pytest.approx(0.1)


def test_proposal_lifecycle_is_recorded(client):
    add_seed(client)
    made = client.create_proposal(
        s.ProposalCreate(
            client_key="it1-p0",
            iteration=1,
            name="MineWood",
            category="Resource Gathering",
            payload={"success_condition": "cur.inventory.wood >= 1"},
        )
    )
    again = client.create_proposal(s.ProposalCreate(client_key="it1-p0", iteration=1, name="MineWood"))
    assert again.id == made.id and made.status == s.ProposalStatus.parsed
    client.update_proposal(made.id, s.ProposalUpdate(status=s.ProposalStatus.implemented, code="class Skill: pass"))
    client.update_proposal(made.id, s.ProposalUpdate(status=s.ProposalStatus.compile_failed, error="NameError: foo"))
    client.update_proposal(made.id, s.ProposalUpdate(status=s.ProposalStatus.implemented, code="class Skill: ok = 1"))
    client.create_skill(skill("MineWood", "FindTree"))
    done = client.update_proposal(
        made.id, s.ProposalUpdate(status=s.ProposalStatus.accepted, learnability_rate=0.4, skill="MineWood")
    )
    assert done.skill == "MineWood" and done.learnability_rate == 0.4
    assert [h["status"] for h in done.history] == ["parsed", "implemented", "compile_failed", "implemented", "accepted"]
    assert done.history[2]["error"] == "NameError: foo"
    rejected = client.create_proposal(
        s.ProposalCreate(iteration=1, name="Fly", status=s.ProposalStatus.judged_out, reason="not feasible")
    )
    assert rejected.client_key  # the client made one, so a retry cannot duplicate it
    assert [p.name for p in client.list_proposals(status=s.ProposalStatus.judged_out).items] == ["Fly"]
    assert len(client.list_proposals(iteration=1).items) == 2
    with pytest.raises(ArchiveError) as missing:
        client.update_proposal(999, s.ProposalUpdate(status=s.ProposalStatus.accepted))
    assert missing.value.status_code == 404


def test_a_skill_from_a_proposal_accepts_it_in_the_same_write(client):
    """A crash between archiving a skill and marking its proposal cannot leave the proposal
    undecided: creating the skill accepts it (and a retry changes nothing)."""
    add_seed(client)
    made = client.create_proposal(s.ProposalCreate(client_key="it1/p0", iteration=1, name="MineWood"))
    test = learnability_test()
    client.update_proposal(made.id, s.ProposalUpdate(learnability_rate=0.3, learnability=test))
    assert client.list_proposals().items[0].learnability == test  # what the test measured, as it was written
    with pytest.raises(ValidationError):  # a rate outside [0, 1] never reaches the archive
        s.Learnability.model_validate({**test.model_dump(), "after": {**test.after.model_dump(), "rate": 1.5}})
    from_proposal = s.SkillCreate(
        name="MineWood",
        category="Crafting",
        description="d",
        iteration=1,
        version=version("class Skill: w = 1", "FindTree", proposal_id=made.id),
    )
    client.create_skill(from_proposal)
    accepted = client.list_proposals(status=s.ProposalStatus.accepted).items
    assert [(p.id, p.skill, p.learnability_rate) for p in accepted] == [(made.id, "MineWood", 0.3)]
    assert accepted[0].history[-1]["learnability_rate"] == 0.3
    client.create_skill(from_proposal)  # a retry
    assert [h["status"] for h in client.list_proposals().items[0].history] == ["parsed", "accepted"]


def test_a_mutation_made_elite_is_accepted_in_the_same_write(client):
    add_seed(client)
    client.create_skill(skill("MineWood", "FindTree"))
    kept, other = (
        client.create_mutation(
            s.MutationCreate(
                client_key=f"it3/m{k}",
                iteration=3,
                skill="MineWood",
                parent_version=1,
                heuristic=s.MutationHeuristic.simplicity,
            )
        )
        for k in range(2)
    )
    client.create_mutation(
        s.MutationCreate(
            client_key="it4/m0",
            iteration=4,
            skill="MineWood",
            parent_version=1,
            heuristic=s.MutationHeuristic.crossover,
        )
    )
    client.add_version(
        "MineWood",
        version(
            "class Skill: m = 2",
            "FindTree",
            origin=s.SkillOrigin.mutation,
            parent_version=1,
            mutation_id=kept.id,
            make_elite=True,
        ),
    )
    third = client.list_mutations(iteration=3).items
    assert [(m.id, m.accepted, m.version) for m in third] == [(kept.id, True, 2), (other.id, None, None)]
    assert [m.client_key for m in client.list_mutations(iteration=4).items] == ["it4/m0"]


def test_mutations_iterations_fm_calls_runs_checkpoints(client):
    add_seed(client)
    client.create_skill(skill("MineWood", "FindTree"))
    mutation = client.create_mutation(
        s.MutationCreate(
            client_key="m1",
            iteration=15,
            skill="MineWood",
            parent_version=1,
            heuristic=s.MutationHeuristic.efficiency,
            rate_before=0.2,
        )
    )
    client.add_version(
        "MineWood",
        version(
            "class Skill: m = 1", "FindTree", origin=s.SkillOrigin.mutation, parent_version=1, mutation_id=mutation.id
        ),
    )
    updated = client.update_mutation(mutation.id, s.MutationUpdate(version=2, rate_after=0.5, accepted=True))
    assert (updated.version, updated.rate_after, updated.accepted) == (2, 0.5, True)
    assert [m.id for m in client.list_mutations(skill="MineWood").items] == [mutation.id]

    client.upsert_iteration(s.IterationUpsert(number=1, phase=s.IterationPhase.discovery))
    done = client.upsert_iteration(
        s.IterationUpsert(number=1, phase=s.IterationPhase.training, status=s.IterationStatus.completed)
    )
    assert done.finished_at is not None and len(client.list_iterations().items) == 1

    call = client.create_fm_call(
        s.FMCallCreate(
            role="proposer",
            model="qwen",
            tokens_in=10,
            tokens_out=20,
            latency_s=1.5,
            request={"messages": []},
            response="ok",
            reasoning="think",
        )
    )
    client.create_fm_call(s.FMCallCreate(role="judge", cache_hit=True, error="timeout"))
    assert [c.id for c in client.list_fm_calls(role="proposer").items] == [call.id]
    assert client.list_fm_calls().items[1].cache_hit

    run = client.create_run(s.RunCreate(client_key="run-a", name="demo", config={"preset": "demo"}))
    assert client.create_run(s.RunCreate(client_key="run-a")).id == run.id
    assert client.update_run(run.id, s.RunStatus.completed).status == s.RunStatus.completed

    assert client.latest_checkpoint() is None
    client.create_checkpoint(s.CheckpointCreate(step=100, location="/ckpt/100"))
    client.create_checkpoint(s.CheckpointCreate(step=200, location="/ckpt/200", metadata={"rng": 1}))
    client.create_checkpoint(s.CheckpointCreate(step=200, location="/ckpt/200"))
    assert client.latest_checkpoint().step == 200 and len(client.list_checkpoints().items) == 2


def test_reads_see_every_write_and_use_etags(client, http):
    client.create_skill(skill("FindTree"))
    first = http.get("/v1/skills")
    etag = first.headers["etag"]
    assert http.get("/v1/skills", headers={"If-None-Match": etag}).status_code == 304
    client.create_skill(skill("FindLake"))
    second = http.get("/v1/skills", headers={"If-None-Match": etag})
    assert second.status_code == 200 and [i["name"] for i in second.json()["items"]] == ["FindTree", "FindLake"]


def test_concurrent_identical_creates_make_one_skill(archive):
    from codesharp.clients.archive import ArchiveClient

    results, errors = [], []

    def create():
        with ArchiveClient(archive.url, "test-token") as c:
            try:
                results.append(c.create_skill(skill("FindTree")).index)
            except ArchiveError as error:  # a lost race answers 409 and may be retried
                errors.append(error.status_code)

    threads = [threading.Thread(target=create) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    with ArchiveClient(archive.url) as c:
        assert [sk.name for sk in c.list_skills().items] == ["FindTree"]
    assert set(results) == {0} and set(errors) <= {409}


def test_export_import_round_trip_across_backends(client, other_db_url):
    from conftest import TOKEN, live_archive

    from codesharp.clients.archive import ArchiveClient

    add_seed(client)
    client.create_skill(skill("MineWood", "FindTree", embedding=s.EmbeddingIn(model="m", vector=[1.0, 2.0])))
    client.add_version("MineWood", version("class Skill: v = 2", "FindTree", "FindLake", make_elite=True))
    client.record_success_rates([s.SuccessRateIn(skill="MineWood", value=0.75, episodes=4)])
    client.create_proposal(
        s.ProposalCreate(client_key="p", iteration=1, name="MineWood", status=s.ProposalStatus.accepted)
    )
    client.update_proposal(client.list_proposals().items[0].id, s.ProposalUpdate(learnability=learnability_test()))
    client.upsert_iteration(
        s.IterationUpsert(number=1, phase=s.IterationPhase.done, status=s.IterationStatus.completed)
    )
    document = client.export()
    with live_archive(other_db_url) as other, ArchiveClient(other.url, TOKEN) as target:
        first = target.import_archive(document)
        assert (first.skills_created, first.versions_created) == (4, 5)
        second = target.import_archive(document)
        assert (second.skills_created, second.versions_created, second.skills_existing) == (0, 0, 4)
        copied = target.get_skill("MineWood")
        assert copied.version == 2 and copied.success_rate == 0.75 and copied.prerequisites == ["FindTree", "FindLake"]
        assert target.get_embedding("MineWood").vector == [1.0, 2.0]
        assert len(target.list_success_rates("MineWood").items) == 1
        assert len(target.list_proposals().items) == 1 and len(target.list_iterations().items) == 1
        assert target.list_proposals().items[0].learnability == learnability_test()
        assert [n.model_dump() for n in target.graph().nodes] == [n.model_dump() for n in client.graph().nodes]
