"""Benchmark evaluation (paper §3.2) beside the loop: after an epoch, the implementor's
actor plans and sandboxes each benchmark's solver, an evaluator runs the agent on it, and
the result goes to the archive and TensorBoard (``eval/<benchmark>/...``)."""

from codesharp.evaluation.benchmarks import SOLVER_NAME
from codesharp_orchestrator.benchmark_evaluation import evaluation_record, planner_context
from codesharp_orchestrator.phases.state import LoopState


async def evaluate_benchmarks(state: LoopState, t: int, agent, view) -> None:
    """The agent after epoch t on every configured benchmark, beside the loop: the
    implementor's actor plans and sandboxes each ``BenchmarkSolver``, an evaluator runs
    it, and the result goes to the archive and TensorBoard (``eval/<benchmark>/...``).
    A failed evaluation is reported as an event; it never stops the run."""
    # deferred: JAX and Flax, needed once an evaluation is prepared
    from codesharp_learner.benchmark_episodes import solver_index

    try:
        view = await view
        context = await planner_context(state.archive, view.skills, view.rho)
    except Exception as error:  # noqa: BLE001 - reported, the loop goes on
        state.report({"event": "evaluation_failed", "iteration": t, "benchmark": "*", "error": repr(error)[:2000]})
        return
    index = solver_index((k.index for k in view.skills), state.config.evaluation.solver_index)
    goal = state.embedder.embed([SOLVER_NAME])[0]
    for name in state.config.evaluation.benchmarks:
        try:
            await evaluate_benchmark(state, t, name, agent, view, context, index, goal)
        except Exception as error:  # noqa: BLE001 - reported, the next benchmark and the loop go on
            state.report({"event": "evaluation_failed", "iteration": t, "benchmark": name, "error": repr(error)[:2000]})


async def evaluate_benchmark(state: LoopState, t: int, name: str, agent, view, context, index: int, goal) -> None:
    """Benchmark ``name`` for the agent snapshot ``agent`` after epoch ``t``: the
    implementor plans a solver over ``context`` as skill ``index`` (conditioned on
    ``goal``), an evaluator plays it, and the result goes to the archive (with ``view``'s
    counts) and TensorBoard; a failed plan is reported as an event."""
    # deferred: JAX and Flax, needed once an evaluation is prepared
    from codesharp_learner.benchmark_episodes import min_health

    planned = await state.actors.implementor.plan.remote(name, context, index, f"it{t}/eval/{name}", t)
    if not planned.ok:
        state.report({"event": "evaluation_failed", "iteration": t, "benchmark": name, "error": planned.error})
        return
    solver = planned.solver(index)
    seed = state.seed * 1000 + t
    result = await state.actors.evaluators[-1].benchmark.remote(agent, solver, goal, name, seed)
    await state.archive.create_evaluation(
        evaluation_record(
            planned,
            result,
            checkpoint_step=view.updates,
            env_step=view.env_steps,
            seed=seed,
            health_floor=min_health(state.config),
            skills=len(view.skills),
            run_id=state.run_id,
            iteration=t,
            client_key=f"it{t}/eval/{name}",
        )
    )
    state.log(
        view.env_steps,
        {f"eval/{name}/score": result.score, **{f"eval/{name}/{m.name}": m.rate for m in result.milestones}},
    )
    state.report({"event": "evaluated", "iteration": t, "benchmark": name, "score": round(result.score, 3)})
