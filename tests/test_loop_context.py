"""What the proposer is told of the proposals that did not join the archive: the newest
learnability failures (Algorithm 1's failed set) with their rates, the ideas whose code never
passed the sandbox apart from them, and nothing of candidates the judge merely did not pick."""

import asyncio

import pytest
from conftest import TOKEN

from codesharp.clients.archive import AsyncArchiveClient
from codesharp.config import load_config
from codesharp.fm.roles import render
from codesharp.schemas import archive as s
from codesharp_orchestrator.phases.archive_view import CONTEXT_FAILED, CONTEXT_UNIMPLEMENTABLE, context
from codesharp_orchestrator.phases.state import LoopState

PER_STATUS = 105  # more than one page of 100


def _fill(client) -> None:
    """PER_STATUS proposals of each failing status, interleaved, so ids order them by age."""
    for i in range(PER_STATUS):
        client.create_proposal(
            s.ProposalCreate(
                iteration=1 + i // 10,
                name=f"Unlearnable{i}",
                category="Combat",
                description=f"idea {i}",
                status=s.ProposalStatus.learnability_failed,
                learnability_rate=round(i / 1000, 3),
                reason="below the threshold",
                payload={"success_condition": f"cur.inventory.arrow >= {i}"},
            )
        )
        client.create_proposal(
            s.ProposalCreate(
                iteration=1 + i // 10,
                name=f"Unpicked{i}",
                status=s.ProposalStatus.judged_out,
                reason="another was better",
            )
        )
        status = s.ProposalStatus.compile_failed if i % 2 else s.ProposalStatus.implement_failed
        client.create_proposal(
            s.ProposalCreate(
                iteration=1 + i // 10, name=f"Broken{i}", status=status, error=f"TraceError {i}\nTraceback ..."
            )
        )


def read_context(url: str, iteration: int = 12):
    """The loop's archive context at ``iteration``, read from the archive at ``url``."""

    async def read():
        async with AsyncArchiveClient(url, TOKEN, attempts=2) as archive:
            return await context(LoopState(load_config(), None, archive, None, key=b"k" * 32), iteration)

    return asyncio.run(read())


def proposer_prompt(context, category: str = "Combat") -> str:
    """The proposer's prompt on ``context`` (its failure sections only)."""
    return render(
        "proposer.txt",
        environment="",
        category=category,
        repertoire="",
        success_rates="{}",
        failed=context.failed_text(),
        unimplementable=context.unimplementable_text(),
    )


def test_the_proposer_sees_the_newest_learnability_failures_apart_from_unimplementable_ones(client, archive):
    _fill(client)
    context = read_context(archive.url)
    newest = [f"Unlearnable{i}" for i in range(PER_STATUS - 1, PER_STATUS - 1 - CONTEXT_FAILED, -1)]
    assert [f.name for f in context.failed] == newest
    assert context.failed[0].rate == pytest.approx((PER_STATUS - 1) / 1000)
    assert [f.name for f in context.unimplementable] == [
        f"Broken{i}" for i in range(PER_STATUS - 1, PER_STATUS - 1 - CONTEXT_UNIMPLEMENTABLE, -1)
    ]
    prompt = proposer_prompt(context)
    failed, unimplementable = prompt.split("FAILED PROPOSALS")[1].split("PROPOSALS WHOSE CODE NEVER PASSED")
    assert f"Unlearnable{PER_STATUS - 1} (Combat): idea {PER_STATUS - 1}" in failed
    assert "learnability rate 0.10: below the threshold" in failed and "Broken" not in failed
    assert f"Broken{PER_STATUS - 1} ()" in unimplementable and f"TraceError {PER_STATUS - 1}" in unimplementable
    assert "Traceback" not in unimplementable  # the first line of the error only
    assert "Unpicked" not in prompt  # not picked by the judge is no failure


def test_proposals_page_newest_first(client):
    for i in range(7):
        client.create_proposal(s.ProposalCreate(iteration=1, name=f"P{i}"))
    pages, cursor = [], None
    while True:
        page = client.list_proposals(order="desc", limit=3, cursor=cursor)
        pages.append([p.name for p in page.items])
        if (cursor := page.next_cursor) is None:
            break
    assert pages == [["P6", "P5", "P4"], ["P3", "P2", "P1"], ["P0"]]
    assert [p.name for p in client.iter_proposals(order="asc", limit=2)] == [f"P{i}" for i in range(7)]
