"""Training and the programs it shares (paper Algorithm 1's training epoch): the
iteration's layout compiled on the evaluators while the previous epoch trains, the epoch
on the learner (the archive hot-swapped in, a dead learner restarted from its checkpoint),
the processes' compile events, and the quarantine of skills that training found broken
(rewards that broke their promise, successes that ask for no step)."""

import asyncio
import contextlib

import ray

from codesharp.learner_reports import TrainingSummary
from codesharp_orchestrator.phases.archive_view import certified_archive
from codesharp_orchestrator.phases.refinement import Refinement
from codesharp_orchestrator.phases.state import CompileTotals, LoopState

LEARNER_RESTARTS = 3  # learner deaths within one training epoch before the run gives up
LEARNER_RESTART_WAIT_S = 600.0  # how long a restarting learner may stay unavailable


async def prepare_evaluations(state: LoopState, certified, goals, plan: Refinement | None):
    """(layout, compiling) of this iteration: the layout holds the archive as the next
    agent snapshot is trained on, then the sandboxed candidates and mutation variants, in
    the slots of one program (the last iteration's, when it holds them all); every
    evaluator is asked to compile it now (``compiling``: those calls), while that agent
    is still training (only its shapes matter: an earlier snapshot)."""
    # deferred: JAX and Flax, needed once a layout is built
    from codesharp_learner.programs import Layout

    skills, archive_goals = await certified_archive(state)
    extra = list(zip(certified, goals, strict=True))
    if plan is not None:
        goal_of = {k.index: g for k, g in zip(skills, archive_goals, strict=True)}
        extra += [(v, goal_of.get(v.index, archive_goals[0])) for v in plan.variants if v is not None]
    layout = Layout.of(skills, archive_goals, extra)
    if state.layout is not None and state.layout.holds(layout.slots):
        layout = state.layout  # nothing new to compile: the last program serves
    state.layout = layout
    # An actor runs calls in order: its evaluations start once it has compiled. The
    # others start after the first, so they load what it compiled instead of compiling it too.
    first, *others = state.actors.evaluators
    compiling = first.prepare.remote(state.last_agent, layout)
    return layout, [
        compiling,
        *(asyncio.create_task(_prepare_after(compiling, e, state.last_agent, layout)) for e in others),
    ]


async def _prepare_after(earlier, evaluator, agent, layout) -> None:
    with contextlib.suppress(Exception):  # reported by whoever awaits ``earlier``
        await earlier
    await evaluator.prepare.remote(agent, layout)


async def wait_compiled(state: LoopState, t: int, compiling) -> None:
    """Wait for the evaluators' compilation of the iteration's program. One that failed
    is reported; the evaluations then compile what they need themselves."""
    for call in compiling:
        try:
            await call
        except Exception as error:  # noqa: BLE001 - reported, the iteration goes on
            state.report({"event": "prepare_failed", "iteration": t, "error": repr(error)[:2000]})


async def train_epoch(state: LoopState, t: int, skills, goals, layout=None, measured=None) -> TrainingSummary:
    """Epoch t on the learner (``measured``: the rates of the versions new this
    iteration, which they start training at). A learner process that dies is restarted
    by Ray from its latest checkpoint; the epoch then goes on from there to the same end."""
    learner, until, restarts, restarting, waited = state.actors.learner, None, 0, False, 0.0
    while True:
        try:
            await learner.set_archive.remote(
                skills, goals, layout, measured
            )  # after a restart: the checkpoint's -> this epoch's
            restarting = False
            if until is None:
                until = await learner.epoch_end.remote(state.config.loop.training_episodes)
            return await learner.train_epoch.remote(until, t)
        except ray.exceptions.RayActorError as error:
            if not (restarting and isinstance(error, ray.exceptions.ActorUnavailableError)):  # a new death
                restarts += 1
                if restarts > LEARNER_RESTARTS:
                    raise
                state.report({"event": "learner_restarted", "iteration": t, "restarts": restarts})
                restarting = True
            elif waited > LEARNER_RESTART_WAIT_S:  # still restoring its checkpoint, for too long
                raise
            await asyncio.sleep(2.0)
            waited += 2.0


async def report_compiles(state: LoopState, t: int, processes, env_steps: int | None = None) -> None:
    """Each XLA compilation the ``(name, actor)`` processes did since they were last
    asked, as ``compile`` events of iteration t (program, seconds, persistent-cache
    hit), added to the iteration's totals; with ``env_steps``, the totals so far go to
    TensorBoard (``compile/seconds``, ``compile/archive_programs``)."""
    totals = state.compiles.setdefault(t, CompileTotals())
    for name, actor in processes:
        for compilation in await actor.compile_events.remote():
            state.report({"event": "compile", "iteration": t, "process": name, **compilation.event()})
            totals.add(compilation)
    if env_steps is not None:
        state.report({"event": "compiles", "iteration": t, **totals.event()})
        state.log(env_steps, {"compile/seconds": totals.seconds, "compile/archive_programs": totals.archive_programs})


async def quarantine_broken_skills(state: LoopState, summary: TrainingSummary) -> None:
    """Skills that training found broken leave the training archive: quarantined in the
    archive, so the next hot swap drops them. Broken: a reward that broke its promise
    (not finite, outside [0, assigned_reward], or paid without success; counted as 0
    there), or successes on the first step of nearly every attempt (farming)."""
    reasons = {}
    for name, broken in summary.invalid_rewards.items():
        reasons[name, broken.version] = (
            f"its reward was not finite, outside [0, assigned_reward] or paid without success in "
            f"{broken.count} training transitions (counted as 0)"
        )
    for name, farming in summary.farming.items():
        reasons.setdefault(
            (name, farming.version),
            f"it succeeded on the first step of {farming.first_step_successes} of its {farming.attempts} training "
            "attempts: a success that asks for no step is farming, not a skill",
        )
    for (name, version), reason in reasons.items():
        await state.archive.quarantine_version(name, version, reason)
        state.report({"event": "quarantined", "skill": name, "version": version, "reason": reason})
