"""``codesharp bench fm``: do the FM roles overlap their calls?

A fake OpenAI-compatible server (real HTTP on loopback) answers every call after a fixed
latency. Ten proposals and ten implementations go through the real roles, client and
parsers at once; with concurrent calls the wall time stays near the slowest single call.
The last line printed is JSON.
"""

import argparse
import asyncio
import json
import random
import time

from codesharp.cli_options import add_json_option
from codesharp.fm.client import ChatClient, RoleSettings
from codesharp.fm.context import context_from_specs
from codesharp.fm.fake_server import FakeFM, Step
from codesharp.fm.roles import OpenAIBackend, Roles, sample_categories
from codesharp.localserver import ThreadedServer
from codesharp.schemas.fm import ConditionParsed, ProposalParsed
from codesharp.sharp.library import library_by_name


def register(subparsers) -> None:
    bench = subparsers.add_parser("fm", help="concurrency of FM calls against a fake server with fixed latency")
    bench.add_argument("--latency", type=float, default=2.0, help="seconds the fake server takes per call")
    bench.add_argument("--proposals", type=int, default=10, help="proposer calls")
    bench.add_argument("--implementations", type=int, default=10, help="implementor calls")
    add_json_option(bench)
    bench.set_defaults(func=bench_command)


def _answers(latency: float):
    spec = library_by_name()["CraftWoodPickaxe"]
    proposal = (
        "</proposal_start>\n"
        + json.dumps(
            {
                "Skill Name": spec.name,
                "Skill Type": spec.category,
                "Skill Description": spec.description,
                "Assigned Reward": 1,
                "Success Condition": spec.success_condition,
                "Starting Conditions": {
                    f"Condition {i}": [c.condition, c.prerequisite] for i, c in enumerate(spec.conditions, 1)
                },
            }
        )[1:-1]
        + "\n</proposal_end>"
    )
    code = spec.to_code(8, {"MineWood": 4, "PlaceCraftingTable": 6})
    implementation = (
        '</start_proposal>\n"Skill Name": "CraftWoodPickaxe",\n"Skill Index": "8",\n'
        f'"Skill Description": "{spec.description}",\n"Skill Function": {json.dumps(code)}\n</end_proposal>'
    )

    def respond(body: dict) -> Step:
        prompt = body["messages"][-1]["content"]
        return Step(content=proposal if "</proposal_start>" in prompt else implementation, delay_s=latency)

    return respond


async def _run(url: str, proposals: int, implementations: int) -> dict:
    names = ["FindTree", "FindLake", "FindCow", "MineWood", "KillCow", "DrinkWater", "PlaceCraftingTable"]
    context = context_from_specs([library_by_name()[n] for n in names])
    spec = library_by_name()["CraftWoodPickaxe"]
    proposal = ProposalParsed(
        name=spec.name,
        category=spec.category,
        description=spec.description,
        success_condition=spec.success_condition,
        conditions=[ConditionParsed(condition=c.condition, prerequisite=c.prerequisite) for c in spec.conditions],
    )
    latencies: list[float] = []

    async def record(call) -> None:
        latencies.append(call.latency_s)

    async with ChatClient({"default": RoleSettings(url, "bench-model")}, concurrency=64, recorder=record) as client:
        roles = Roles(OpenAIBackend(client), "(environment description)")
        started = time.perf_counter()
        proposed, implemented = await asyncio.gather(
            roles.propose(context, sample_categories(proposals, random.Random(0)), iteration=1),
            asyncio.gather(
                *(roles.implement(proposal, 8, context, 1, f"bench/impl{i}") for i in range(implementations))
            ),
        )
        wall = time.perf_counter() - started
    return {
        "calls": len(latencies),
        "parsed_proposals": sum(o.proposal is not None for o in proposed),
        "parsed_implementations": sum(i.code is not None for i in implemented),
        "wall_s": round(wall, 3),
        "slowest_call_s": round(max(latencies), 3),
        "ratio": round(wall / max(latencies), 3),
    }


def measure(latency: float, proposals: int, implementations: int) -> dict:
    """The FM client benchmark's figures against a fake OpenAI server answering after
    ``latency`` seconds: ``proposals`` proposals and ``implementations`` implementations
    asked concurrently: the calls made and answers parsed, the wall time, the slowest call
    and their ratio (near 1 when the calls overlap)."""
    fake = FakeFM(responder=_answers(latency))
    with ThreadedServer(fake.app()) as server:
        result = asyncio.run(_run(server.url + "/v1", proposals, implementations))
    return {**result, "latency_s": latency}


def bench_command(args: argparse.Namespace) -> int:
    result = measure(args.latency, args.proposals, args.implementations)
    if not args.json:
        print(
            f"{result['calls']} FM calls in {result['wall_s']} s; slowest call {result['slowest_call_s']} s "
            f"(ratio {result['ratio']})"
        )
    print(json.dumps(result))
    return 0
