"""The SHARP training environment on real Craftax, at tiny scale."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from sharp_states import clear_around, put_block, reset_state

from codesharp.config import SharpEnvConfig
from codesharp.jax_cache import compilation_cache_off
from codesharp.sharp.compiler import compile_trusted
from codesharp.sharp.helpers import BlockType
from codesharp.sharp.library import library_by_name, library_sources
from codesharp.sharp.wrapper import SharpEnv, attempt_counts

pytestmark = pytest.mark.slow
N = 4
NAMES = ("FindTree", "FindLake", "FindCow", "MineWood", "PlaceCraftingTable")


@pytest.fixture(scope="module", autouse=True)
def compiled_apart_from_the_persistent_cache():
    """This file's programs are compiled afresh, never read from or written to JAX's
    persistent compilation cache: in clean-clone CI a test worker died inside that cache
    in this file five times (a SIGABRT in its write after other compiles in the same
    process, a segfault in its read), never in another file (issue 51 point 5)."""
    with compilation_cache_off():
        yield


def test_this_file_compiles_apart_from_the_persistent_cache():
    events = []

    def listen(event: str, **_kwargs):
        events.append(event)

    jax.monitoring.register_event_listener(listen)
    try:
        jax.jit(lambda x: x * 7.25 + 0.5).lower(jnp.ones(3)).compile()
    finally:
        jax.monitoring.unregister_event_listener(listen)
    assert "/jax/compilation_cache/compile_requests_use_cache" not in events


@pytest.fixture(scope="module")
def program():
    by_name = library_by_name()
    sources = library_sources([by_name[n] for n in NAMES])
    return compile_trusted([(i, spec.name, code) for i, spec, code in sources])


def make(program, **overrides):
    env = SharpEnv(program, SharpEnvConfig(num_envs=N, reset_pool=2, **overrides))
    return env, jax.jit(env.reset), jax.jit(env.step)


@pytest.fixture(scope="module")
def open_ended(program):
    return make(program, target_timeout=3)


@pytest.fixture(scope="module")
def episodic(program):
    return make(program, open_ended=False, reward_scaling=False, opportunistic_sampling=False, target_timeout=2)


def test_reset_gives_observations_targets_and_active_skills(open_ended, program):
    env, reset, _ = open_ended
    state, ts = reset(jax.random.PRNGKey(0))
    assert ts.obs.shape == (N, env.obs_size) and ts.active.shape == (N,)
    assert ((0 <= np.asarray(state.target)) & (np.asarray(state.target) < program.num_skills)).all()
    assert not np.asarray(ts.info.on_cycle).any()


def test_targets_are_replaced_after_success_or_timeout(open_ended, program):
    env, reset, step = open_ended
    state, _ = reset(jax.random.PRNGKey(1))
    rho = jnp.full(program.num_skills, 0.5)
    finished_at = []
    for t in range(7):
        steps_before = np.asarray(state.target_steps)
        state, ts = step(jax.random.PRNGKey(100 + t), state, jnp.zeros(N, jnp.int32), rho)
        info = jax.device_get(ts.info)
        assert (np.asarray(info.attempt_steps) == steps_before + 1).all()
        finished_at.append(info.target_finished)
        timed_out = info.target_finished & ~info.target_success
        assert (np.asarray(state.target_steps)[info.target_finished] == 0).all()
        assert not np.asarray(ts.done).any()  # open-ended episodes last 4096 steps
        if t < 2:
            assert not timed_out.any()
    finished = np.array(finished_at)
    assert finished[2].all() or finished[:3].any(axis=0).all()  # every target ends within 3 steps


def test_rewards_follow_eq_4_with_and_without_scaling(open_ended, episodic, program):
    tree = program.names.index("FindTree")
    world = put_block(clear_around(reset_state(2)), 1, 1, BlockType.TREE.value)
    rho = jnp.full(program.num_skills, 0.25)
    for (_env, reset, step), alpha in ((open_ended, 4.0), (episodic, 1.0)):
        state, _ = reset(jax.random.PRNGKey(3))
        stacked = jax.tree_util.tree_map(lambda x: jnp.stack([x] * N), world)
        state = state.replace(env_state=stacked, target=jnp.full(N, tree), active=jnp.full(N, tree))
        _, ts = step(jax.random.PRNGKey(4), state, jnp.zeros(N, jnp.int32), rho)  # NOOP: the tree stays near
        assert np.allclose(ts.reward, alpha) and np.asarray(ts.info.target_success).all()


def test_episodic_ablation_ends_episodes_with_their_target(episodic, program):
    env, reset, step = episodic
    state, _ = reset(jax.random.PRNGKey(5))
    rho = jnp.full(program.num_skills, 0.5)
    done_count = 0
    for t in range(6):
        waiting = np.asarray(state.pending_reset)
        state, ts = step(jax.random.PRNGKey(200 + t), state, jnp.zeros(N, jnp.int32), rho)
        done = np.asarray(ts.done)
        # An episode ends with its target's attempt; those beyond the step's reset slots wait.
        assert ((done | np.asarray(state.pending_reset)) == (np.asarray(ts.info.target_finished) | waiting)).all()
        assert not (done & np.asarray(state.pending_reset)).any()
        assert (np.asarray(state.episode_steps)[done] == 0).all()
        done_count += done.sum()
    assert done_count >= N  # every environment reset at least once in 6 steps of 2-step episodes


def test_a_reset_environment_starts_in_a_pool_world_observed_and_traversed(episodic, program):
    env, reset, step = episodic
    state, _ = reset(jax.random.PRNGKey(9))
    rho = jnp.full(program.num_skills, 0.5)
    evaluate = jax.jit(program.evaluate)
    for t in range(6):
        pool_before = state.pool
        state, ts = step(jax.random.PRNGKey(300 + t), state, jnp.zeros(N, jnp.int32), rho)
        done = np.asarray(ts.done)
        if done.any():
            break
    assert done.any()
    pool_maps = np.asarray(pool_before.states.map)
    for lane in np.flatnonzero(done):
        assert any((np.asarray(state.env_state.map[lane]) == world).all() for world in pool_maps)
    np.testing.assert_array_equal(ts.obs, jax.vmap(env.env.get_obs)(state.env_state))
    unchanged = evaluate(state.env_state, state.env_state)
    active, _ = jax.vmap(program.active, in_axes=(0, 0, None))(unchanged.conds, state.target, program.tables())
    assert (np.asarray(active)[done] == np.asarray(ts.active)[done]).all()
    # The new attempt's success "held where it began": on its fresh world paired with itself.
    held = np.asarray(unchanged.success)[np.arange(N), np.asarray(state.target)]
    assert (np.asarray(state.start_held)[done] == held[done]).all()
    assert not (np.asarray(state.pool.states.map) == pool_maps).all()  # a taken world was replaced


def test_min_health_keeps_the_player_alive(open_ended, program):
    env, reset, step = open_ended
    state, _ = reset(jax.random.PRNGKey(6))
    dying = state.env_state.replace(
        player_health=jnp.full(N, 0.1),
        player_food=jnp.zeros(N, jnp.int32),
        player_drink=jnp.zeros(N, jnp.int32),
        player_energy=jnp.zeros(N, jnp.int32),
    )
    state, _ = step(
        jax.random.PRNGKey(7),
        state.replace(env_state=dying),
        jnp.zeros(N, jnp.int32),
        jnp.full(program.num_skills, 0.5),
    )
    assert (np.asarray(state.env_state.player_health) >= 1.0).all()


def test_prerequisite_aware_sampling_prefers_hard_to_reach_skills(open_ended, program):
    env, _, _ = open_ended
    k = program.num_skills
    table = program.names.index("PlaceCraftingTable")
    wood = program.names.index("MineWood")
    # Every condition holds, nothing succeeded yet: PlaceCraftingTable's satisfied
    # condition names MineWood, whose low success rate makes the table target likely.
    conds = jnp.ones((k, program.max_conditions), bool)
    success = jnp.zeros(k, bool)
    rho = jnp.full(k, 0.9).at[wood].set(0.01)
    draws = jax.random.uniform(jax.random.PRNGKey(8), (2000,))
    tables = program.tables()
    sample = jax.jit(jax.vmap(env._sample_next, in_axes=(0, None, None, None, None)))
    picks = np.asarray(sample(draws, conds, success, rho, tables))
    assert (picks == table).mean() > 0.8
    uniform_env = SharpEnv(program, dataclasses.replace(env.config, opportunistic_sampling=False))
    picks = np.asarray(
        jax.vmap(uniform_env._sample_next, in_axes=(0, None, None, None, None))(draws, conds, success, rho, tables)
    )
    assert np.allclose(np.bincount(picks, minlength=k) / len(picks), 1 / k, atol=0.05)
    # A slot left out of the selection is never drawn, whatever its weight.
    without_table = program.tables([p for p in range(k) if p != table])
    picks = np.asarray(sample(draws, conds, success, rho, without_table))
    assert table not in picks and len(set(picks.tolist())) > 1


def test_attempt_counts_feed_success_rates_and_count_first_step_successes_of_unmet_attempts(program):
    from codesharp.sharp.wrapper import StepInfo

    info = StepInfo(
        target=jnp.array([0, 0, 1, 2, 2, 2]),
        target_finished=jnp.array([True, True, False, True, True, True]),
        target_success=jnp.array([True, False, True, False, True, True]),
        attempt_steps=jnp.array([1, 1, 1, 1, 1, 7]),
        start_held=jnp.array([True, False, False, False, False, False]),
        active_success=jnp.zeros(6, bool),
        on_cycle=jnp.zeros(6, bool),
        invalid_rewards=jnp.zeros(program.num_skills, jnp.int32),
        ended_returns=jnp.zeros(6),
    )
    counts = attempt_counts(info, program.num_skills)
    assert counts.attempts.tolist()[:3] == [2, 0, 3] and counts.successes.tolist()[:3] == [1, 0, 2]
    # Skill 0's success held where its won attempt began: neither counted nor a first-step
    # success; a timeout or a later success is not one either.
    assert counts.unmet_attempts.tolist()[:3] == [1, 0, 3] and counts.first_step.tolist()[:3] == [0, 0, 1]


def test_config_is_validated():
    with pytest.raises(ValueError, match="top_k"):
        SharpEnvConfig(top_k=0)
    for bad in ("native", "milestones:cooking", "milestones"):
        with pytest.raises(ValueError, match="env.reward must be 'archive', 'craftax' or 'milestones:<benchmark>'"):
            SharpEnvConfig(reward=bad)
    assert SharpEnvConfig(reward="milestones:dungeon").reward == "milestones:dungeon"


def test_a_mode_fixes_targets_per_environment_as_data(program, episodic):
    env = SharpEnv(program, SharpEnvConfig(num_envs=5, reset_pool=1))
    mode = env.mode((3, 4), episodic=True, timeout=7)
    assert mode.lane_targets.tolist() == [3, 4, 3, 4, 3] and bool(mode.episodic) and int(mode.timeout) == 7
    assert env.mode().lane_targets.tolist() == [-1] * 5
    with pytest.raises(ValueError, match="outside this 5-slot program"):
        env.mode((5,))
    # The same compiled step serves a fixed-target mode: targets stay where the mode puts them.
    env, reset, step = episodic
    state, _ = reset(jax.random.PRNGKey(2), None, env.mode((1,), episodic=True, timeout=2))
    assert state.target.tolist() == [1] * N
    for t in range(4):
        state, _ = step(jax.random.PRNGKey(50 + t), state, jnp.zeros(N, jnp.int32), jnp.full(program.num_skills, 0.5))
        assert state.target.tolist() == [1] * N
