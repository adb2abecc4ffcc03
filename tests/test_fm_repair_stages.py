"""The repair loop against the real sandbox, over the fake FM server: an implementation
rejected at each stage of the checks (static, trace, output types, archive graph) is sent
back with that stage and error, and the repaired answer is accepted."""

import asyncio

from fm_answers import PROPOSAL_CLEAN
from sandbox_cases import PAPER_SKILLS

from codesharp.fm.client import ChatClient, RoleSettings
from codesharp.fm.context import context_from_specs
from codesharp.fm.fake_server import Step
from codesharp.fm.parsers import parse_proposals
from codesharp.fm.roles import OpenAIBackend, Roles
from codesharp.sharp.check_result import CheckResult
from codesharp.sharp.library import library_by_name

GOOD = PAPER_SKILLS["MineWood"]  # skill 4; its condition's prerequisite is skill 0
SUCCESS = "        success = cur.inventory.wood >= 1\n"
BROKEN = {  # stage -> (a first draft rejected there, words of the sandbox's error)
    "static": ("import os\n" + GOOD, "import"),
    "trace": (GOOD.replace(SUCCESS, "        success = (cur.inventory.wood >= 1) and True\n"), "Tracer"),
    "types": (
        GOOD.replace(
            "        return self.parent_skill_index, reward, success",
            "        return self.parent_skill_index, reward * jnp.ones(3), success",
        ),
        "_finalize",
    ),
    "archive": (GOOD.replace("return 0, 0.0, False", "return 57, 0.0, False"), "[57] are not in the archive"),
}
ARCHIVE = {0: [], 1: [], 2: []}


def answer(code: str) -> str:
    return (
        f'</start_proposal>\n"Skill Name": "MineWood",\n"Skill Index": "4",\n'
        f'"Skill Function": """\n{code}"""\n</end_proposal>\n'
    )


def test_each_rejected_stage_goes_back_to_the_implementor_and_the_repair_is_accepted(fake, sandbox):
    assert SUCCESS in GOOD
    drafts = list(BROKEN.values())
    fake.push(*(Step(content=answer(code)) for code, _ in drafts), Step(content=answer(GOOD)))

    async def check(code: str) -> CheckResult:
        return await asyncio.to_thread(sandbox.check, code, ARCHIVE)

    async def go():
        client = ChatClient({"default": RoleSettings(fake.url, "m")}, backoff_s=0.01, max_backoff_s=0.02)
        async with client:
            roles = Roles(OpenAIBackend(client), "(environment)", repairs=len(drafts))
            context = context_from_specs([library_by_name()["FindTree"]])
            return await roles.implement(
                parse_proposals(PROPOSAL_CLEAN).proposals[0], 4, context, 1, "impl", check=check
            )

    impl = asyncio.run(go())
    assert impl.accepted and impl.attempts == len(drafts) + 1, impl.error
    for k, (stage, (_, words)) in enumerate(BROKEN.items(), start=1):
        repair = fake.requests[k]["body"]["messages"][-1]["content"]
        assert f'rejected at the "{stage}" stage' in repair and words in repair, (stage, repair[:600])
