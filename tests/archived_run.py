"""A small CODE-SHARP run directory as the loop would leave it, without running the loop:
run.json, a tiny configuration, and an archive whose skills joined over three iterations
(certified artifacts, embeddings), one of them refined by an accepted mutation."""

import json
import secrets
from pathlib import Path

from learner_setup import KEY
from run_setup import TINY_RUN

#: (skill, iteration it was accepted in); MineWood is refined at iteration 2.
JOINED = (("FindTree", 0), ("FindLake", 0), ("MineWood", 1), ("PlaceCraftingTable", 2))
REFINED = ("MineWood", 2)
#: The proposed skills' learnability tests, (successes, trials) after the copy trained, and
#: the zero-shot rate that made MineWood's mutation the elite.
LEARNT = {"MineWood": (40, 64), "PlaceCraftingTable": (12, 64)}
REFINED_RATE = 0.75


def _learnability(successes: int, trials: int):
    from codesharp.evaluation.scoring import wilson_interval
    from codesharp.schemas import archive as s

    def measured(k: int) -> s.MeasuredRate:
        low, high = wilson_interval(k, trials)
        return s.MeasuredRate(rate=k / trials, successes=k, trials=trials, low=low, high=high)

    return s.Learnability(
        before=measured(0),
        after=measured(successes),
        while_training=measured(successes // 2),
        rule=s.LearnabilityRule.rate,
        horizon=300,
        training_steps=4096,
        measurement_steps=2 * trials * 300,
    )


def _mutated(code: str) -> str:
    """The same skill, another version (its reward doubled: the success condition is kept)."""
    return code.replace("self.assigned_reward = 1.0", "self.assigned_reward = 2.0")


def make_run(run_dir: Path, evaluate_every: int = 2) -> dict:
    """Write the run directory (``evaluation.eval_every``: ``evaluate_every``); its settings (run.json)."""
    from codesharp.clients.archive import ArchiveClient
    from codesharp.localserver import ThreadedServer
    from codesharp.schemas import archive as s
    from codesharp.sharp.certified import certify_trusted
    from codesharp.sharp.library import library_by_name
    from codesharp_archive.app import create_app
    from codesharp_archive.migrate import upgrade
    from codesharp_archive.settings import ArchiveSettings
    from codesharp_learner.embed import SkillEmbedder

    run_dir.mkdir(parents=True)
    (run_dir / "tiny.toml").write_text(TINY_RUN.replace("eval_every = 2", f"eval_every = {evaluate_every}"))
    token, db = secrets.token_hex(12), f"sqlite:///{run_dir / 'archive.db'}"
    settings = {
        "run_dir": str(run_dir),
        "preset": "demo",
        "config_file": str(run_dir / "tiny.toml"),
        "iterations": 2,
        "db": db,
        "token": token,
        "key": KEY,
        "fm": {"backend": "offline", "seed": 0},
        "seed": 0,
    }
    (run_dir / "run.json").write_text(json.dumps(settings))
    upgrade(db)
    library, names = library_by_name(), [name for name, _ in JOINED]
    vectors = SkillEmbedder().embed(names)
    with (
        ThreadedServer(create_app(ArchiveSettings(db=db, token=token))) as server,
        ArchiveClient(server.url, token) as client,
    ):
        for index, ((name, iteration), vector) in enumerate(zip(JOINED, vectors, strict=True)):
            spec = library[name]
            skill = certify_trusted(index, name, spec.to_code(index, {n: i for i, n in enumerate(names)}), KEY)
            conditions = [
                s.ConditionCreate(condition=c.condition, prerequisite=c.prerequisite) for c in spec.conditions
            ]
            proposal = None
            if name in LEARNT:
                proposal = client.create_proposal(
                    s.ProposalCreate(iteration=iteration, name=name, status=s.ProposalStatus.implemented)
                )
                client.update_proposal(proposal.id, s.ProposalUpdate(learnability=_learnability(*LEARNT[name])))
            client.create_skill(
                s.SkillCreate(
                    name=name,
                    category=spec.category,
                    description=spec.description,
                    index=index,
                    iteration=iteration,
                    embedding=s.EmbeddingIn(model="all-MiniLM-L6-v2", vector=[float(x) for x in vector]),
                    version=s.VersionCreate(
                        code=skill.code,
                        certificate=skill.certificate,
                        artifact=skill.artifact,
                        success_condition=spec.success_condition,
                        conditions=conditions,
                        proposal_id=proposal and proposal.id,
                    ),
                )
            )
            if name == REFINED[0]:
                better = certify_trusted(index, name, _mutated(skill.code), KEY)
                mutation = client.create_mutation(
                    s.MutationCreate(
                        iteration=REFINED[1],
                        skill=name,
                        parent_version=1,
                        heuristic=s.MutationHeuristic.hyperparameters,
                    )
                )
                client.add_version(
                    name,
                    s.VersionCreate(
                        code=better.code,
                        certificate=better.certificate,
                        artifact=better.artifact,
                        success_condition=spec.success_condition,
                        conditions=conditions,
                        origin=s.SkillOrigin.mutation,
                        parent_version=1,
                        mutation_id=mutation.id,
                        make_elite=True,
                    ),
                )
                client.update_mutation(
                    mutation.id, s.MutationUpdate(version=2, accepted=True, rate_before=0.5, rate_after=REFINED_RATE)
                )
        for number in (1, 2):
            client.upsert_iteration(
                s.IterationUpsert(number=number, phase=s.IterationPhase.done, status=s.IterationStatus.completed)
            )
        client.create_run(s.RunCreate(client_key=f"run/{run_dir.name}/1"))
    return settings
