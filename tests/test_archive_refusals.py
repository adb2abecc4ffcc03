"""One size limit for a skill's artifact (sandbox, schema, archive), and a write the archive
refuses fails that proposal or mutation, not the run (issue 39, point 2)."""

import asyncio
import secrets

import httpx
import pytest
from conftest import AUTH, TOKEN, live_archive, new_database
from sandbox_cases import skill

from codesharp.schemas import archive as s
from codesharp.sharp.check_result import CheckResult

# A skill carrying a 2^18-element int32 constant (every array within the sandbox's element
# bound): a 1.4 MB artifact, the largest kind the sandbox certifies.
BIG_CONSTANT = "jnp.asarray(list(range(262144)), dtype=jnp.int32)[cur.inventory.wood] >= 0"
KEY = secrets.token_hex(32)


def big_skill(index: int) -> str:
    return skill(success=f"(cur.inventory.wood >= 1) & ({BIG_CONSTANT})", index=index)


@pytest.fixture(scope="module")
def certified():
    """The big skill at index 40 (a new skill) and at index 2 (a mutation of FindCow), both
    exported and certified like the sandbox's output."""
    from codesharp.sharp.certified import certify_trusted

    return {
        index: certify_trusted(index, name, big_skill(index), KEY)
        for index, name in ((40, "MineWoodBig"), (2, "FindCow"))
    }


@pytest.fixture
def sqlite_url(tmp_path, request):
    yield from new_database("sqlite", tmp_path, request)


def new_skill(certified, proposal_id: int | None = None) -> s.SkillCreate:
    return s.SkillCreate(
        name="MineWoodBig",
        category="Resource Gathering",
        description="Mine wood, with a big table.",
        iteration=1,
        index=40,
        version=s.VersionCreate(
            code=certified.code,
            certificate=certified.certificate,
            artifact=certified.artifact,
            success_condition="cur.inventory.wood >= 1",
            proposal_id=proposal_id,
            conditions=[s.ConditionCreate(condition="cur.inventory.wood >= 1", prerequisite="FindTree")],
        ),
        embedding=s.EmbeddingIn(model="m", vector=[0.5] * 8),
    )


def loop_state(archive, events: list):
    from codesharp.config import DEMO
    from codesharp_orchestrator.phases.state import LoopState

    return LoopState(DEMO, None, archive, None, key=KEY, report=events.append)


def test_the_sandbox_schema_and_archive_hold_one_artifact_bound(db_url, certified):
    from codesharp.sharp import artifact
    from codesharp_archive.settings import ArchiveSettings

    assert artifact.MAX_ARTIFACT_CHARS == s.MAX_ARTIFACT_CHARS
    assert ArchiveSettings(db="sqlite://").max_body_bytes == s.MAX_WRITE_BYTES
    assert len(certified[40].artifact) > 1_000_000  # the archive's former limit, 1 MiB
    # A write with every field at its bound, characters chosen to escape worst, fits the limit.
    worst = s.SkillCreate(
        name="W" * 80,
        category="C" * 80,
        description="\x01" * s.MAX_TEXT_CHARS,
        index=s.MAX_INDEX,
        version=s.VersionCreate(
            code="\x01" * s.MAX_CODE_CHARS,
            certificate="c" * 128,
            artifact='"' * s.MAX_ARTIFACT_CHARS,
            success_condition="\x01" * s.MAX_TEXT_CHARS,
            pseudo_code="\x01" * s.MAX_TEXT_CHARS,
            conditions=[s.ConditionCreate(condition="\x01" * s.MAX_TEXT_CHARS, prerequisite="P" * 80)]
            * s.MAX_CONDITIONS,
        ),
        embedding=s.EmbeddingIn(model="m" * 200, vector=[-1.2345678901234567e-300] * s.MAX_EMBEDDING_DIM),
    )
    body = httpx.Request("POST", "http://x", json=worst.model_dump(mode="json")).content
    assert len(body) <= s.MAX_WRITE_BYTES
    # The certified big skill lands in an archive with the default limit; a body beyond it is 413.
    from archive_data import add_seed

    from codesharp.clients.archive import ArchiveClient

    with live_archive(db_url) as server, ArchiveClient(server.url, TOKEN) as client:
        add_seed(client)
        made = client.create_skill(new_skill(certified[40]))
        assert (
            made.name == "MineWoodBig"
            and client.get_skill("MineWoodBig", artifacts=True).artifact == certified[40].artifact
        )
        over = httpx.post(
            f"{server.url}/v1/skills",
            content=b" " * (s.MAX_WRITE_BYTES + 1),
            timeout=60,
            headers={"Content-Type": "application/json", **AUTH},
        )
        assert over.status_code == 413 and str(s.MAX_WRITE_BYTES) in over.json()["detail"]


def test_only_the_archives_refusals_fail_a_write():
    from codesharp.clients.archive import ArchiveError, ArchiveUnavailable
    from codesharp_orchestrator.phases.state import refusal

    assert refusal(ArchiveError(413, "request body over the limit of 1 bytes", "POST", "/v1/skills")) == (
        "the archive refused the write (413): request body over the limit of 1 bytes"
    )
    assert refusal(ArchiveError(409, "name taken", "POST", "/v1/skills")).startswith(
        "the archive refused the write (409)"
    )
    assert refusal(ArchiveUnavailable(503, "down", "POST", "/v1/skills")) is None
    assert refusal(ArchiveError(500, "bug", "POST", "/v1/skills")) is None and refusal(ValueError("x")) is None


def test_a_refused_candidate_fails_its_proposal_and_a_resume_finds_it_decided(sqlite_url, certified):
    from archive_data import add_seed

    from codesharp.clients.archive import ArchiveClient, AsyncArchiveClient
    from codesharp_orchestrator.phases.archive_view import UNIMPLEMENTABLE
    from codesharp_orchestrator.phases.discovery import DECIDED, accept_skill

    limit = 1 << 20  # an operator's lower limit than the default: the 1.4 MB artifact is refused
    events = []
    with live_archive(sqlite_url, max_body_bytes=limit) as server:
        with ArchiveClient(server.url, TOKEN) as sync:
            add_seed(sync)

        async def refused():
            async with AsyncArchiveClient(server.url, TOKEN, attempts=2) as archive:
                made = s.ProposalCreate(client_key="it1/p0", iteration=1, name="MineWoodBig")
                record = await archive.create_proposal(made)
                accepted = await accept_skill(
                    loop_state(archive, events), 1, record, new_skill(certified[40], record.id)
                )
                return (
                    record,
                    accepted,
                    await archive.create_proposal(made),
                    [k.name async for k in archive.iter_skills()],
                )

        record, accepted, again, names = asyncio.run(refused())
    assert accepted is False
    assert again.id == record.id and again.status == s.ProposalStatus.archive_refused
    assert again.status in DECIDED and again.status in UNIMPLEMENTABLE  # a resume keeps it; the proposer hears of it
    assert (
        again.error
        == again.reason
        == f"the archive refused the write (413): request body over the limit of {limit} bytes"
    )
    assert events == [{"event": "archive_refused", "iteration": 1, "proposal": "MineWoodBig", "error": again.error}]
    assert "MineWoodBig" not in names


def test_a_refused_mutation_is_rejected_with_the_archives_reason(sqlite_url, certified):
    from archive_data import add_seed

    from codesharp.clients.archive import ArchiveClient, AsyncArchiveClient
    from codesharp.fm.context import ArchiveSkill
    from codesharp.fm.parsers import parse_mutation
    from codesharp.fm.roles import Implementation
    from codesharp_orchestrator.phases.refinement import Refinement, compare_mutations

    mutation = parse_mutation("""</mutation_start>
"Skill Name": "FindCow",
"Mutation Name": "FindCowAfterWood",
"Skill Index": "2",
"Mutation Index": "1",
"Skill Description": "Find a cow.",
"Assigned Reward": "1",
"Mutation Description": "Collect wood first.",
"Success Condition": "cur.inventory.wood >= 1",
"Mutation Starting Conditions": {"Condition 1": ["cur.inventory.wood >= 1", "FindTree"]}
</mutation_end>""")
    variant = certified[2]
    impl = Implementation(
        name="FindCow",
        index=2,
        code=variant.code,
        check=CheckResult(ok=True, stage="accepted", prerequisites=[0], source=variant.code),
    )
    events = []
    with live_archive(sqlite_url, max_body_bytes=1 << 20) as server:
        with ArchiveClient(server.url, TOKEN) as sync:
            add_seed(sync)

        async def measured():  # the zero-shot rates: the elite's, then the mutation's
            from codesharp_learner.evaluator import RateResult

            return [RateResult.of(1, 10), RateResult.of(5, 10)]

        async def refused():
            async with AsyncArchiveClient(server.url, TOKEN, attempts=2) as archive:
                parent = ArchiveSkill.from_public(await archive.get_skill("FindCow"))
                record = await archive.create_mutation(
                    s.MutationCreate(
                        iteration=3, skill="FindCow", parent_version=1, heuristic=s.MutationHeuristic.simplicity
                    )
                )
                plan = Refinement(parent, 1, None, [(record, mutation)], [impl], [variant])
                promoted = await compare_mutations(loop_state(archive, events), 3, plan, measured())
                return promoted, (await archive.list_mutations()).items, (await archive.get_skill("FindCow")).version

        promoted, (decided,), versions = asyncio.run(refused())
    assert promoted is False
    assert decided.accepted is False and decided.rate_after == 0.5 and decided.version is None
    assert decided.error == "the archive refused the write (413): request body over the limit of 1048576 bytes"
    assert versions == 1 and [e["event"] for e in events] == ["archive_refused"]
