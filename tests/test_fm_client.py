"""The OpenAI-compatible client against a fake FM server over real HTTP."""

import asyncio
import time

import pytest

from codesharp.fm.client import BudgetExhausted, ChatClient, FMError, ResponseCache, RoleSettings, TokenBudget
from codesharp.fm.fake_server import Step
from codesharp.localserver import free_port

MESSAGES = [{"role": "user", "content": "propose a skill"}]


def client_for(url, **options):
    options.setdefault("backoff_s", 0.01)
    options.setdefault("max_backoff_s", 0.05)
    return ChatClient({"default": RoleSettings(url, "fake-model", max_tokens=256)}, **options)


def run(coro):
    return asyncio.run(coro)


async def one(url, **options):
    async with client_for(url, **options) as client:
        return await client.complete("proposer", MESSAGES)


def test_reasoning_is_kept_apart(fake):
    fake.push(Step(content="<think>hmm</think>The answer.", reasoning="first thoughts"))
    completion = run(one(fake.url))
    assert completion.content == "The answer." and completion.reasoning == "first thoughts\n\nhmm"
    assert completion.tokens_in > 0 and completion.tokens_out == 2
    assert fake.requests[0]["body"]["model"] == "fake-model" and fake.requests[0]["body"]["max_tokens"] == 256


def test_server_errors_truncation_and_empty_answers_are_retried(fake):
    fake.push(
        Step("error", status=500), Step("error", status=503), Step("truncated"), Step("empty"), Step(content="finally")
    )
    assert run(one(fake.url, attempts=5)).content == "finally"
    assert len(fake.requests) == 5


def test_an_answer_cut_at_max_tokens_says_so_and_is_not_asked_again(fake):
    fake.push(Step(content="", reasoning="so much to think", finish_reason="length"))
    cut = run(one(fake.url))
    assert cut.content == "" and cut.finish_reason == "length" and cut.reasoning == "so much to think"
    fake.push(Step(content="Thought: chop.\nAction: DO"))
    assert run(one(fake.url)).finish_reason == "stop" and len(fake.requests) == 2


def test_429_honours_retry_after(fake):
    fake.push(Step("error", status=429, retry_after=0.4), Step(content="ok"))
    assert run(one(fake.url)).content == "ok"
    assert fake.requests[1]["at"] - fake.requests[0]["at"] >= 0.4


def test_timeouts_are_retried_then_give_up(fake):
    fake.push(Step("hang"), Step(content="after the hang"))
    assert run(one(fake.url, read_timeout_s=0.3)).content == "after the hang"
    fake.push(*[Step("hang")] * 3)
    with pytest.raises(FMError, match="after 2 attempts: timed out"):
        run(one(fake.url, read_timeout_s=0.2, attempts=2))


def test_overall_deadline(fake):
    fake.push(*[Step("error", status=429, retry_after=0.05)] * 100)
    started = time.perf_counter()
    with pytest.raises(FMError):
        run(one(fake.url, attempts=1000, deadline_s=0.5))
    assert time.perf_counter() - started < 3


def test_client_errors_and_enormous_answers_are_not_retried(fake):
    fake.push(Step("error", status=400))
    with pytest.raises(FMError, match="HTTP 400"):
        run(one(fake.url))
    fake.push(Step("huge", size=300_000))
    with pytest.raises(FMError, match="larger than"):
        run(one(fake.url, max_answer_bytes=100_000))
    assert len(fake.requests) == 2


def test_unreachable_server():
    with pytest.raises(FMError, match="connection failed"):
        run(one(f"http://127.0.0.1:{free_port()}/v1", attempts=2))


def test_budget_stops_the_run(fake):
    budget = TokenBudget(limit=3)

    async def two():
        async with client_for(fake.url, budget=budget) as client:
            await client.complete("proposer", MESSAGES, slot="a")
            await client.complete("proposer", MESSAGES, slot="b")

    with pytest.raises(BudgetExhausted, match="token budget of 3 is spent"):
        run(two())
    assert len(fake.requests) == 1 and budget.spent >= 3


def test_cache_serves_the_same_slot_and_survives_restarts(fake, tmp_path):
    cache_path = str(tmp_path / "fm-cache.sqlite")

    async def calls(slot):
        async with client_for(fake.url, cache=ResponseCache(cache_path)) as client:
            return await client.complete("proposer", MESSAGES, slot=slot)

    first = run(calls("it1/p0"))
    again = run(calls("it1/p0"))  # a new client, as after a resume
    other = run(calls("it1/p1"))
    assert not first.cached and again.cached and again.content == first.content and not other.cached
    assert len(fake.requests) == 2


def test_concurrency_is_limited(fake):
    fake.default = Step(content="slow", delay_s=0.3)

    async def many():
        async with client_for(fake.url, concurrency=2) as client:
            return await asyncio.gather(*(client.complete("proposer", MESSAGES, slot=str(i)) for i in range(6)))

    started = time.perf_counter()
    assert len(run(many())) == 6
    assert time.perf_counter() - started >= 0.85


def test_every_call_is_recorded_in_the_archive(fake, tmp_path):
    from conftest import TOKEN, live_archive

    from codesharp.clients.archive import ArchiveClient, AsyncArchiveClient
    from codesharp.fm.client import archive_recorder

    fake.push(Step(content="answer", reasoning="why"), Step("error", status=400))
    from codesharp_archive.migrate import upgrade

    upgrade(f"sqlite:///{tmp_path}/a.db")
    with live_archive(f"sqlite:///{tmp_path}/a.db") as server:

        async def calls():
            async with AsyncArchiveClient(server.url, TOKEN) as archive:
                async with client_for(
                    fake.url, recorder=archive_recorder(archive), cache=ResponseCache(str(tmp_path / "c.sqlite"))
                ) as client:
                    await client.complete("judge", MESSAGES, slot="x", iteration=3)
                    await client.complete("judge", MESSAGES, slot="x", iteration=3)
                    with pytest.raises(FMError):
                        await client.complete("mutator", MESSAGES, slot="y")

        run(calls())
        with ArchiveClient(server.url) as reader:
            records = sorted(reader.list_fm_calls().items, key=lambda r: r.id)
    assert [(r.role, r.cache_hit, r.error is not None) for r in records] == [
        ("judge", False, False),
        ("judge", True, False),
        ("mutator", False, True),
    ]
    assert records[0].reasoning == "why" and records[0].tokens_out == 1 and records[0].iteration == 3
    assert records[1].tokens_in == 0 and "HTTP 400" in records[2].error


def test_bench_fm_overlaps_calls():
    import json
    import subprocess
    import sys

    run = subprocess.run(
        [sys.executable, "-m", "codesharp.cli", "bench", "fm", "--latency", "0.5", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    figures = json.loads(run.stdout.splitlines()[-1])
    assert figures["calls"] == 20 and figures["parsed_proposals"] == 10 and figures["parsed_implementations"] == 10
    assert figures["wall_s"] > 0 and figures["slowest_call_s"] >= 0.5
