"""The shared-program path gives the rates the separate programs gave (issue: one compiled
program per iteration). On the same agent, seeds and worlds:

- learnability on the iteration layout (archive + candidates + a mutation variant in
  padded slots, ``collect`` and ``learn`` as two programs) against the separate program:
  an archive of exactly the agent's skills and the candidates, all updates fused in one
  jitted ``lax.scan``;
- zero-shot of an elite and its variant in one shared rollout against the fixed-target
  rollout program of each version's own archive (``make_fixed_target_rollout``, which the
  benchmarks still use). The two draw actions from differently split keys, so the rates are
  compared as binomial estimates on the same worlds.
"""

import math

import jax
import numpy as np
import pytest
from learner_setup import KEY, certified, tiny_run_config

ROWS = tiny_run_config().env.step_rows

# Each test compiles its own programs: with an empty compile cache beside another test file, more than
# the 600 s pytest-timeout default gives a test (seen on 2 cores); seconds to a few minutes when warm.
pytestmark = [pytest.mark.slow, pytest.mark.timeout(1800)]
EPISODES, MAX_STEPS = 64, 24


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from codesharp.sharp.certified import certify_trusted
    from codesharp.sharp.library import library_by_name
    from codesharp_learner.learner import Learner

    config = tiny_run_config(zero_shot_episodes=EPISODES, zero_shot_max_steps=MAX_STEPS)
    learner = Learner(config, tmp_path_factory.mktemp("run"), KEY, seed=11)
    archive = certified("FindTree", "MineWood")
    learner.set_archive(archive, np.eye(2, 384, dtype=np.float32))
    learner.train(2)
    candidates = certified("FindTree", "MineWood", "PlaceCraftingTable")[2:]
    # A mutation of FindTree (same index and name) whose success condition is FindLake's.
    variant = certify_trusted(
        archive[0].index, "FindTree", library_by_name()["FindLake"].to_code(archive[0].index, {}), KEY
    )
    yield config, learner, archive, candidates, variant
    learner.close()


def test_learnability_on_the_shared_program_equals_the_separate_program(setup):
    import dataclasses

    from codesharp.sharp.certified import compile_certified
    from codesharp.sharp.wrapper import SharpEnv
    from codesharp_learner.evaluator import learnability
    from codesharp_learner.ppo import make_train, repeated
    from codesharp_learner.programs import Layout, ProgramCache

    config, learner, archive, candidates, variant = setup
    agent = learner.snapshot()
    goals = np.eye(4, 384, dtype=np.float32)
    layout = Layout.of(archive, goals[:2], [(candidates[0], goals[2]), (variant, goals[0])])
    shared = learnability(config, ProgramCache(config, KEY).get(layout), agent, candidates, seed=4)

    program = compile_certified(archive + candidates, KEY, ROWS)  # the separate program: exactly these skills
    env = SharpEnv(program, dataclasses.replace(config.env, open_ended=False))
    fns = make_train(config.network, config.ppo, env, 384, config.schedule_updates())
    updates = config.updates_for_episodes(config.learner.learnability_episodes)
    mode = env.mode((2,), timeout=config.learner.learnability_timeout)
    state = fns.init(jax.random.PRNGKey(4), program.tables(), mode, goals[:3], agent.params, agent.opt_state)
    _, metrics = jax.jit(repeated(fns.update, updates))(state)
    separate = (int(np.asarray(metrics.successes)[:, 2].sum()), int(np.asarray(metrics.attempts)[:, 2].sum()))
    assert (shared[0].while_training.successes, shared[0].while_training.trials) == separate
    assert separate[1] >= config.env.num_envs


def _separate_zero_shot(config, archive, version, agent, seed: int) -> float:
    from codesharp.sharp.certified import compile_certified
    from codesharp.sharp.wrapper import SharpEnv
    from codesharp_learner.fixed_target import make_fixed_target_rollout

    program = compile_certified(tuple(version if s.index == version.index else s for s in archive), KEY, ROWS)
    env = SharpEnv(program, config.env)

    def track(succeeded, prev, cur, outcome, step, target):
        return succeeded | outcome.success[:, target]

    run = make_fixed_target_rollout(
        config.network, env, np.eye(2, 384, dtype=np.float32), EPISODES, MAX_STEPS, track, np.zeros(EPISODES, bool)
    )
    target = program.position(version.index)
    return float(np.mean(jax.jit(run, static_argnums=2)(agent.params, jax.random.PRNGKey(seed), target)))


def test_zero_shot_on_the_shared_program_matches_the_separate_programs(setup):
    from codesharp.jax_cache import CompileLog, compilation_cache_off
    from codesharp_learner.evaluator import zero_shot
    from codesharp_learner.programs import Layout, ProgramCache

    config, learner, archive, candidates, variant = setup
    agent = learner.snapshot()
    goals = np.eye(4, 384, dtype=np.float32)
    layout = Layout.of(archive, goals[:2], [(candidates[0], goals[2]), (variant, goals[0])])
    programs = ProgramCache(config, KEY).get(layout)
    elite = archive[0]
    # Compiled here by XLA, not served by the compilation cache (whose executables are never stored),
    # unless the executable store holds it already: either way the store has it afterwards.
    with compilation_cache_off():
        shared = [r.rate for r in zero_shot(config, programs, agent, [elite, variant], seed=9)]
    assert shared == [r.rate for r in zero_shot(config, programs, agent, [elite, variant], seed=9)]  # reproducible
    # The layout's program as another process gets it: loaded from the executable store, untraced, and the same.
    log = CompileLog.watch()
    log.drain()
    loaded = ProgramCache(config, KEY).get(layout)
    assert shared == [r.rate for r in zero_shot(config, loaded, agent, [elite, variant], seed=9)]
    assert any(e.program == "jit(evaluate_step)" and e.stored_executable for e in log.drain())
    separate = [_separate_zero_shot(config, archive, v, agent, seed=9) for v in (elite, variant)]
    for ours, theirs in zip(shared, separate, strict=True):
        spread = math.sqrt(max(0.05, (ours + theirs) / 2 * (1 - (ours + theirs) / 2)) * 2 / EPISODES)
        assert abs(ours - theirs) <= 3 * spread + 0.02, (shared, separate)
    if abs(separate[0] - separate[1]) > 0.3:  # the comparison a mutation is decided on keeps its sign
        assert (shared[0] > shared[1]) == (separate[0] > separate[1]), (shared, separate)


def test_the_host_loop_collect_is_the_one_program_collect_and_compiles_only_the_archive(setup):
    """On a layout of another archive than the learner's (same slot capacity and condition
    width): the host loop compiles only the layout's evaluation (the shared programs, built
    from the learner's layout, hold no archive) and gives bit for bit the batches and
    states of :func:`make_train`'s one-program ``collect``."""
    import jax.numpy as jnp

    from codesharp_learner.programs import Layout, ProgramCache

    config, learner, archive, candidates, variant = setup
    agent = learner.snapshot()
    programs = ProgramCache(config, KEY).get(Layout.of(archive + candidates, np.eye(3, 384, dtype=np.float32)))
    assert programs.collect.shared is learner.programs.collect.shared
    before = set(programs.collect.executables())
    state = programs.fns.init(
        jax.random.PRNGKey(3),
        programs.tables((0, 1, 2)),
        programs.env.mode(),
        programs.layout.goal_array(),
        agent.params,
        agent.opt_state,
    )
    host, fused = (jax.tree.map(jnp.copy, state) for _ in range(2))
    one_program = jax.jit(programs.fns.collect)
    rewards = 0.0
    for _ in range(3):
        host, host_batch = programs.collect(host)
        fused, fused_batch = one_program(fused)
        for ours, theirs in zip(
            jax.tree.leaves((host, host_batch)), jax.tree.leaves((fused, fused_batch)), strict=True
        ):
            np.testing.assert_array_equal(np.asarray(ours), np.asarray(theirs))
        rewards += float(np.abs(np.asarray(host_batch.rollout.rewards)).sum())
    assert rewards > 0  # the archive's rewards reached the batches
    assert {name for name, _ in set(programs.collect.executables()) - before} == {"evaluate"}


def test_the_host_loops_steps_write_over_the_buffers_they_are_lent(setup):
    """``act`` writes the step's new worlds over the spare and its policy inputs into the
    rollout's buffer; ``settle`` hands back the worlds the step began with as the next
    step's spare and leaves the settled worlds where ``act`` put the new ones: no step
    allocates worlds or inputs of its own (the maps: the arrays of three or more axes)."""
    import jax.numpy as jnp

    config, learner, archive, candidates, variant = setup
    agent, programs = learner.snapshot(), learner.programs
    shared = programs.collect.shared
    state = programs.fns.init(
        jax.random.PRNGKey(5),
        programs.tables(programs.layout.selection(archive)),
        programs.env.mode(),
        programs.layout.goal_array(),
        agent.params,
        agent.opt_state,
    )

    def places(tree):
        return [x.unsafe_buffer_pointer() for x in jax.tree.leaves(tree) if x.ndim >= 3]

    state, walk, keys, rho, spare, inputs, t = shared.begin(jax.tree.map(jnp.copy, state))
    lent, rows, began = places(spare), places(inputs), places(walk.env_state.env_state)
    assert lent and len(rows) == 1 and not set(lent) & set(began)
    walk, acted, inputs, t = shared.act(state.params, state.goals, walk, keys[0], spare, inputs, t)
    assert places(acted.next_env) == lent and places(inputs) == rows and int(t) == 1
    ev, pool = programs.collect.evaluate(walk.env_state.env_state, acted.next_env, walk.env_state.pool.states)
    spare, walk, _ = shared.settle(walk, acted, keys[0], ev, pool, rho)
    assert places(spare) == began and places(walk.env_state.env_state) == lent
