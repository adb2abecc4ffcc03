"""The ReAct baseline: the text it reads, the answers it accepts, and the whole protocol
against a fake OpenAI-compatible server over real HTTP (bad answers are NOOPs, counted and
kept; the token budget ends an episode; a replay is served from the run's cache)."""

import json
import os
import re
import sqlite3
import subprocess
import sys

import pytest
from sharp_states import clear_around, put_block, reset_state

from codesharp.localserver import ThreadedServer


def test_answers_name_one_action_or_none():
    from codesharp_orchestrator.react import parse_action

    assert parse_action("Thought: a tree is left of me.\nAction: DO") == 5
    assert parse_action("action: make wood pickaxe") == 11 and parse_action("Action: **PLACE_TABLE**") == 8
    assert parse_action("Action: LEFT\nor rather\nAction: RIGHT") == 2  # the last one
    for bad in ("Action: fly", "I would chop the tree", "", "Action:", "Action: DO it now"):
        assert parse_action(bad) is None, bad


def test_the_observation_text_says_what_the_player_sees():
    from craftax.craftax.constants import BlockType

    from codesharp_orchestrator.react import describe, observe

    state = put_block(clear_around(reset_state(0)), -1, 2, BlockType.CRAFTING_TABLE.value)
    state = state.replace(inventory=state.inventory.replace(wood=3, pickaxe=1))
    text = describe(state)
    assert text.startswith("Level: Overworld; you face ")
    assert "Inventory: wood 3, pickaxe 1" in text and "- crafting_table: (-1,2)\n" in text
    assert re.search(r"- grass: (\(-?\d,-?\d\) ){6}and \d+ more", text)  # the six nearest of many
    craftax = observe(state, "craftax")  # Craftax's own renderer: `column, row: what is there`, and the inventory
    assert craftax.startswith("Map:\n") and "\n2, -1: crafting_table\n" in craftax
    assert "Wood: 3\n" in craftax and "Wood Pickaxe\n" in craftax and observe(state, "compact") == text
    dark = describe(state.replace(player_level=2))  # the Mines start unlit
    assert (
        dark.startswith("Level: Gnomish Mines")
        and "- darkness:" in dark
        and "Monsters killed on this level: 0." in dark
    )


def _codesharp(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "codesharp.cli", *args], capture_output=True, text=True, timeout=1200, env=os.environ
    )


def test_the_offline_fm_cannot_play_and_settings_are_checked(tmp_path):
    offline = _codesharp("baseline", "react", "--fm", "offline", "--run-dir", str(tmp_path / "r"))
    assert offline.returncode == 2 and "--fm openai" in offline.stderr and "Traceback" not in offline.stderr
    missing = _codesharp("baseline", "react", "--run-dir", str(tmp_path / "r"))
    assert missing.returncode == 2 and "--fm-base-url URL and --fm-model NAME" in missing.stderr
    zero = _codesharp(
        "baseline",
        "react",
        "--fm-base-url",
        "http://127.0.0.1:9/v1",
        "--fm-model",
        "m",
        "--episodes",
        "0",
        "--run-dir",
        str(tmp_path / "r"),
    )
    assert zero.returncode == 2 and "at least 1" in zero.stderr
    assert not (tmp_path / "r").exists()


def _answer(body: dict):
    """Step 2: no action named; step 3: an action that does not exist; step 4: cut at
    max_tokens while thinking; otherwise DO."""
    from codesharp.fm.fake_server import Step

    step = int(re.match(r"Step (\d+)\.", body["messages"][-1]["content"]).group(1))
    if step == 4:
        return Step(content="", reasoning="the tree, or the stone first? " * 20, finish_reason="length")
    return Step(
        content={2: "I am not sure what to do.", 3: "Thought: fly away.\nAction: FLY"}.get(
            step, "Thought: chop what I face.\nAction: DO"
        )
    )


@pytest.mark.slow
def test_react_plays_against_an_openai_server_and_records_everything(tmp_path):
    from codesharp.fm.fake_server import FakeFM

    fm = FakeFM(responder=_answer)
    run_dir = tmp_path / "react"
    with ThreadedServer(fm.app()) as server:
        url = server.url + "/v1"
        out = _codesharp(
            "baseline",
            "react",
            "--fm-base-url",
            url,
            "--fm-model",
            "fake/qwen3",
            "--benchmarks",
            "crafting",
            "--episodes",
            "2",
            "--max-steps",
            "6",
            "--token-budget",
            "5000",
            "--max-tokens",
            "64",
            "--run-dir",
            str(run_dir),
            "--json",
        )
        assert out.returncode == 0, out.stderr[-3000:]
        summary = json.loads(out.stdout.strip().splitlines()[-1])
        played = len(fm.requests)
        replay = _codesharp("eval", "--run-dir", str(run_dir), "--max-steps", "2", "--json")
        assert replay.returncode == 0, replay.stderr[-3000:]
        assert len(fm.requests) == played  # every answer came from the run's cache
    assert summary["agent"] == "react:fake/qwen3" and summary["checkpoint"] is None
    crafting = summary["benchmarks"]["crafting"]
    assert crafting["episodes"] == 2 and crafting["max_steps"] == 6 and len(crafting["milestones"]) == 5
    react = crafting["react"]
    steps = react["steps"]
    assert 4 <= steps[0] == steps[1] < 6 and react["stopped"] == ["tokens", "tokens"]  # the budget ended both
    assert react["invalid_actions"] == [2, 2] and "I am not sure what to do." in react["invalid_answers"]
    assert react["truncated_answers"] == [1, 1] and react["render"] == "craftax"  # cut while thinking: apart
    assert min(react["tokens"]) >= 5000 and played == sum(steps)
    first = fm.requests[0]["body"]
    assert first["model"] == "fake/qwen3" and first["messages"][0]["role"] == "system" and first["max_tokens"] == 64
    assert (
        "craft_iron_armour" in first["messages"][0]["content"]
        and "MAKE_WOOD_PICKAXE" in first["messages"][0]["content"]
    )
    assert first["messages"][-1]["content"].startswith("Step 1.\nMap:\n")  # Craftax's own rendering
    assert "`column, row: what is there`" in first["messages"][0]["content"]
    later = next(r["body"] for r in fm.requests if r["body"]["messages"][-1]["content"].startswith("Step 3."))
    assert [m["role"] for m in later["messages"]] == ["system", "user", "assistant", "user", "assistant", "user"]
    again = json.loads(replay.stdout.strip().splitlines()[-1])
    assert again["benchmarks"]["crafting"]["react"]["steps"] == [2, 2]
    with sqlite3.connect(run_dir / "archive.db") as db:
        records = db.execute("SELECT agent, benchmark, max_steps, planner FROM evaluations ORDER BY id").fetchall()
        calls = db.execute("SELECT role, model FROM fm_calls").fetchall()
    assert [(a, b, m) for a, b, m, _ in records] == [
        ("react:fake/qwen3", "crafting", 6),
        ("react:fake/qwen3", "crafting", 2),
    ]
    assert json.loads(records[0][3])["invalid_actions"] == [2, 2] and json.loads(records[0][3])["backend"] == "react"
    assert len(calls) == played + 4 and {role for role, _ in calls} == {
        "react"
    }  # the replay's calls are recorded as cache hits
