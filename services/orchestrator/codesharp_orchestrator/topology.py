"""Placing a run's actors on the Ray cluster, and where a resumed run starts."""

from typing import Any


from codesharp.config import RunConfig
from codesharp_orchestrator.actors import EvaluatorActor, FMActor, LearnerActor
from codesharp_orchestrator.loop import Actors

# CPU shares: the learner takes a core; evaluators and sandbox workers share the rest
# (on two cores the whole run fits: 1 + 0.5 + 2 x 0.25).
LEARNER_CPUS, EVALUATOR_CPUS, SANDBOX_CPUS = 1.0, 0.5, 0.25


def create_actors(config: RunConfig, settings: dict[str, Any], url: str) -> Actors:
    from codesharp_sandbox.pool import SandboxPool

    key, token, run_dir, loop = settings["key"], settings["token"], settings["run_dir"], config.loop
    sandbox = SandboxPool(loop.sandbox_workers, key=key, cpus_per_worker=SANDBOX_CPUS, hidden=[run_dir])

    def fm(role: str, workers=None):
        return FMActor.remote(role, settings["fm"], url, token, run_dir, loop, workers)

    actors = Actors(
        proposer=fm("proposer"), implementor=fm("implementor", sandbox.workers), judge=fm("judge"),
        mutator=fm("mutator"),
        learner=LearnerActor.options(num_cpus=LEARNER_CPUS).remote(config, run_dir, key, url, token, settings["seed"]),
        evaluators=[EvaluatorActor.options(num_cpus=EVALUATOR_CPUS).remote(config, key) for _ in range(loop.evaluators)],
        sandbox=sandbox,
    )
    sandbox.wait_ready()
    return actors


async def first_iteration(archive) -> int:
    """1 for a new run; after a stop or crash, the iteration after the last one whose
    training epoch completed (an interrupted iteration runs again; its records are keyed,
    so nothing is duplicated, and the learner restored its latest checkpoint)."""
    done = [i.number for i in (await archive.list_iterations(limit=500)).items if i.status.value == "completed"]
    return max(done, default=0) + 1
