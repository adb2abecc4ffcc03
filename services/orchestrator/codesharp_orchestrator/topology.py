"""Placing a run's actors on the Ray cluster, and where a resumed run starts."""

from codesharp.config import RunConfig
from codesharp.run_settings import RunSettings
from codesharp_orchestrator.actors import EvaluatorActor, FMActor, LearnerActor
from codesharp_orchestrator.phases.state import Actors

# CPU shares: the learner takes a core; evaluators and sandbox workers share the rest
# (on two cores the whole run fits: 1 + 0.5 for the evaluators together + 2 x 0.25).
LEARNER_CPUS, EVALUATOR_CPUS, SANDBOX_CPUS = 1.0, 0.5, 0.25


def evaluator_cpus(cluster_cpus: float, evaluators: int, sandbox_workers: int) -> float:
    """Each evaluator's CPU share: an even share of what the learner and the sandbox
    workers leave, at most :data:`EVALUATOR_CPUS` (Ray places an actor only where its
    share fits, so the run's actors must fit the cluster together)."""
    left = cluster_cpus - LEARNER_CPUS - sandbox_workers * SANDBOX_CPUS
    return max(0.05, min(EVALUATOR_CPUS, left / max(1, evaluators)))


def gpu_shares(
    cluster_gpus: float, evaluators: int, learner: float = -1.0, evaluator: float = -1.0
) -> tuple[float, float]:
    """GPUs of the learner and of each evaluator: the configured values, or for -1 from the
    cluster's GPUs (the learner 1 when there are 2 or more, half of a single one; the
    evaluators an even share of the rest, at most 0.5 each; none without GPUs)."""
    if learner == -1:
        learner = 0.0 if cluster_gpus <= 0 else 1.0 if cluster_gpus >= 2 else cluster_gpus / 2
    if evaluator == -1:
        evaluator = 0.0 if cluster_gpus <= learner else min(0.5, (cluster_gpus - learner) / max(1, evaluators))
    return learner, evaluator


def _on_gpus(actor, cpus: float, gpus: float):
    """``actor`` with its resources; a JAX process given part of a GPU preallocates only that
    part of its memory (JAX takes 75 % by default, which two processes cannot share)."""
    if not gpus:
        return actor.options(num_cpus=cpus)
    fraction = f"{0.9 * min(1.0, gpus):.2f}"
    return actor.options(
        num_cpus=cpus, num_gpus=gpus, runtime_env={"env_vars": {"XLA_PYTHON_CLIENT_MEM_FRACTION": fraction}}
    )


def create_actors(config: RunConfig, settings: RunSettings, url: str) -> Actors:
    """Start the run's Ray actors (FM roles, learner, evaluators) and its sandbox pool, with
    the resources ``config`` gives each, against the archive served at ``url``."""
    import ray

    # deferred: the sandbox pool imports JAX and Craftax
    from codesharp_sandbox.pool import SandboxPool
    from codesharp_sandbox.runner import SandboxLimits

    key, token, run_dir, loop = settings.key, settings.token, settings.run_dir, config.loop
    cpus = evaluator_cpus(ray.cluster_resources().get("CPU", 1.0), loop.evaluators, loop.sandbox_workers)
    learner_gpus, evaluator_gpus = gpu_shares(
        ray.cluster_resources().get("GPU", 0.0), loop.evaluators, loop.learner_gpus, loop.evaluator_gpus
    )
    sandbox = SandboxPool(
        loop.sandbox_workers,
        SandboxLimits(rows=config.certified_rows()),
        key=key,
        cpus_per_worker=SANDBOX_CPUS,
        hidden=[run_dir],
    )

    def fm(role: str, workers=None):
        return FMActor.remote(role, settings.fm, url, token, run_dir, loop, workers)

    actors = Actors(
        proposer=fm("proposer"),
        implementor=fm("implementor", sandbox.workers),
        judge=fm("judge"),
        mutator=fm("mutator"),
        learner=_on_gpus(LearnerActor, LEARNER_CPUS, learner_gpus).remote(
            config, run_dir, key, url, token, settings.seed
        ),
        evaluators=[_on_gpus(EvaluatorActor, cpus, evaluator_gpus).remote(config, key) for _ in range(loop.evaluators)],
        sandbox=sandbox,
    )
    sandbox.wait_ready()
    return actors


async def first_iteration(archive) -> int:
    """1 for a new run; after a stop or crash, the iteration after the last one whose
    training epoch completed (an interrupted iteration runs again; its records are keyed,
    so nothing is duplicated, and the learner restored its latest checkpoint)."""
    done = [i.number async for i in archive.iter_iterations(limit=500) if i.status.value == "completed"]
    return max(done, default=0) + 1
