"""Zero-shot evaluation with a fixed target, and its confidence interval."""

import jax
import numpy as np
import pytest

from codesharp.evaluation.scoring import wilson_interval


def test_wilson_interval():
    low, high = wilson_interval(8, 10)
    assert 0.49 < low < 0.5 and 0.94 < high < 0.95
    assert wilson_interval(0, 0) == (0.0, 1.0)
    assert wilson_interval(0, 20)[0] == 0.0 and wilson_interval(20, 20)[1] == 1.0


@pytest.mark.slow
def test_zero_shot_is_reproducible_per_key_and_fixed_on_its_target():
    from codesharp.config import SharpEnvConfig
    from codesharp.sharp.wrapper import SharpEnv
    from codesharp_learner.evaluate import make_zero_shot
    from codesharp_learner.network import ActorCritic, empty_memory
    from learner_setup import TINY as network
    from learner_setup import wood_program

    env = SharpEnv(wood_program(), SharpEnvConfig(num_envs=4, reset_pool=1))
    goals = np.eye(2, 384, dtype=np.float32)
    net = ActorCritic(network, env.num_actions)
    memory, valid = empty_memory(network, 1)
    params = net.init(jax.random.PRNGKey(0), np.zeros((1, 1, env.obs_size + 384), np.float32), memory, valid,
                      np.ones((1, 1), bool))
    evaluate = jax.jit(make_zero_shot(network, env, goals, episodes=16, max_steps=60))
    first = np.asarray(evaluate(params, jax.random.PRNGKey(7), 0))
    again = np.asarray(evaluate(params, jax.random.PRNGKey(7), 0))
    assert first.shape == (16,) and first.dtype == bool and (first == again).all()
    other_worlds = np.asarray(evaluate(params, jax.random.PRNGKey(8), 0))
    wood = np.asarray(evaluate(params, jax.random.PRNGKey(7), 1))
    assert wood.shape == (16,) and other_worlds.shape == (16,)


def test_the_solver_index_is_outside_the_archive():
    from codesharp_learner.benchmark import solver_index

    assert solver_index([0, 1, 2]) == 500 and solver_index([]) == 500
    assert solver_index([0, 499]) == 500 and solver_index([3, 500]) == 1000 and solver_index([1234]) == 1500


def test_the_health_floor_during_evaluation_is_a_setting():
    from codesharp.config import load_config
    from codesharp_learner.benchmark import min_health

    assert min_health(load_config("demo")) == 1.0
    assert min_health(load_config("demo", overrides={"evaluation": {"health_floor": False}})) == 0.0
