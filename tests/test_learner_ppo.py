"""PPO pieces: GAE against a plain-Python reference, and real updates on the SHARP env."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from codesharp.config import PPOConfig
from codesharp_learner.ppo import Rollout, gae


def reference_gae(rewards, values, dones, last_value, gamma, lam):
    steps, envs = rewards.shape
    advantages = np.zeros_like(rewards)
    for e in range(envs):
        running, next_value = 0.0, last_value[e]
        for t in reversed(range(steps)):
            live = 1.0 - dones[t, e]
            delta = rewards[t, e] + gamma * next_value * live - values[t, e]
            running = delta + gamma * lam * live * running
            advantages[t, e] = running
            next_value = values[t, e]
    return advantages


def test_gae_matches_the_reference():
    rng = np.random.default_rng(0)
    rewards, values = rng.normal(size=(9, 4)).astype(np.float32), rng.normal(size=(9, 4)).astype(np.float32)
    dones = rng.random((9, 4)) < 0.2
    last = rng.normal(size=4).astype(np.float32)
    rollout = Rollout(
        None, None, None, None, jnp.asarray(values), jnp.asarray(rewards), jnp.asarray(dones), None, None, None
    )
    advantages, returns = gae(rollout, jnp.asarray(last), 0.99, 0.95)
    expected = reference_gae(rewards, values, dones.astype(np.float32), last, 0.99, 0.95)
    np.testing.assert_allclose(advantages, expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(returns, expected + values, rtol=1e-5, atol=1e-5)


def test_config_is_validated():
    with pytest.raises(ValueError, match="at least 1"):
        PPOConfig(rollout=0)
    with pytest.raises(ValueError, match="learning rates"):
        PPOConfig(learning_rate=1e-5, final_learning_rate=1e-4)


@pytest.mark.slow
def test_updates_on_the_sharp_environment():
    from learner_setup import TINY as network
    from learner_setup import wood_program

    from codesharp.config import SharpEnvConfig
    from codesharp.sharp.wrapper import SharpEnv
    from codesharp_learner.ppo import make_train

    env = SharpEnv(wood_program(), SharpEnvConfig(num_envs=8, reset_pool=2))
    ppo = PPOConfig(rollout=8, epochs=2, minibatches=2, learning_rate=3e-4, final_learning_rate=3e-5)
    with pytest.raises(ValueError, match="divisible"):
        make_train(network, PPOConfig(minibatches=3), env, 384, 4)
    init, update, *_ = make_train(network, ppo, env, 384, 4)
    state = init(jax.random.PRNGKey(0), env.program.tables(), env.mode(), np.eye(2, 384, dtype=np.float32))
    before = state.params
    update = jax.jit(update)
    for _ in range(2):
        state, metrics = update(state)
    assert int(state.step) == 2
    assert all(np.isfinite(float(x)) for x in (metrics.loss, metrics.value_loss, metrics.entropy))
    assert 0 < float(metrics.entropy) <= np.log(env.num_actions) + 1e-4
    assert metrics.rho.shape == (2,) and bool(((metrics.rho >= 0) & (metrics.rho <= 1)).all())
    changed = jax.tree.map(lambda a, b: bool(jnp.any(a != b)), before, state.params)
    assert any(jax.tree.leaves(changed))


def test_measured_counts_give_the_measured_rate():
    from codesharp.config import load_config
    from codesharp_learner.ppo import measured_counts

    ppo = load_config("demo").ppo
    for rate, trials in ((0.75, 4), (0.3, 64), (1.0, 10), (0.2, 5)):
        successes, attempts = measured_counts(rate, trials, ppo)
        rho = (successes + ppo.rho_prior_weight * ppo.rho_prior) / (attempts + ppo.rho_prior_weight)
        assert rho == pytest.approx(rate) and attempts == trials
    assert measured_counts(0.0, 3, ppo)[0] == 0.0  # never negative: starts just above 0
