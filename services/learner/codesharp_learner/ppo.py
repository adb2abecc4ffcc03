"""Goal-conditioned PPO on the SHARP environment (paper §2.5, Algorithm 2, Table 7).

``make_train(network, ppo, env, goals)`` returns pure ``init(rng) -> state`` and
``update(state) -> (state, metrics)`` (with its parts): one rollout of ``rollout`` steps in
every environment, generalised advantage estimation, then ``epochs`` passes of clipped PPO over
minibatches of environments, each recomputing the Transformer-XL over its whole rollout
(the gradient window) from the memory saved at the rollout's start. The policy sees the
Craftax symbolic observation concatenated with the text embedding of the active skill.

Success rates ρ (state of the learner, fed to the environment for adaptive reward scaling
and prerequisite-aware sampling): per skill, exponentially decayed counts of target
attempts that ended and of those that succeeded, ``S ← d·S + successes``,
``A ← d·A + attempts`` per update, and ``ρ = (S + w·ρ₀) / (A + w)`` with prior ``ρ₀`` of
weight ``w`` (so an untried skill starts at ρ₀ and a skill's estimate follows roughly its
last ``1 / (1 - d)`` updates).
"""

from collections.abc import Callable
from typing import NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from codesharp.config import NetworkConfig, PPOConfig
from codesharp.sharp.wrapper import SharpEnv, attempt_counts
from codesharp_learner.network import ActorCritic, empty_memory, push_memory


class Metrics(flax.struct.PyTreeNode):
    loss: jax.Array
    policy_loss: jax.Array
    value_loss: jax.Array
    entropy: jax.Array
    reward: jax.Array
    rho: jax.Array
    attempts: jax.Array
    successes: jax.Array
    invalid_rewards: jax.Array  # [K] transitions whose reward of the skill was not finite


class TrainState(flax.struct.PyTreeNode):
    params: dict
    opt_state: optax.OptState
    env_state: object
    obs: jax.Array
    active: jax.Array
    starts: jax.Array
    memory: jax.Array
    memory_valid: jax.Array
    rho_successes: jax.Array
    rho_attempts: jax.Array
    rng: jax.Array
    step: jax.Array


class Rollout(flax.struct.PyTreeNode):
    inputs: jax.Array  # [T, N, F]
    starts: jax.Array  # [T, N]
    actions: jax.Array
    log_probs: jax.Array
    values: jax.Array
    rewards: jax.Array
    dones: jax.Array


def policy_step(net: ActorCritic, params, inputs, memory, memory_valid, starts, key):
    """One acting step for every environment: (action, log_prob, value, memory, valid)."""
    logits, value, layer_inputs = net.apply(params, inputs[:, None], memory, memory_valid, starts[:, None])
    action = jax.random.categorical(key, logits[:, 0])
    log_prob = jnp.take_along_axis(jax.nn.log_softmax(logits[:, 0]), action[:, None], axis=-1)[:, 0]
    memory, memory_valid = push_memory(memory, memory_valid, layer_inputs, starts[:, None])
    return action, log_prob, value[:, 0], memory, memory_valid


def success_rates(state: TrainState, ppo: PPOConfig) -> jax.Array:
    return (state.rho_successes + ppo.rho_prior_weight * ppo.rho_prior) / (state.rho_attempts + ppo.rho_prior_weight)


def gae(rollout: Rollout, last_value: jax.Array, gamma: float, lam: float) -> tuple[jax.Array, jax.Array]:
    """(advantages, returns) [T, N]; ``dones[t]`` ends the episode after step t."""

    def back(carry, step):
        advantage, next_value = carry
        reward, value, done = step
        live = 1.0 - done.astype(jnp.float32)
        delta = reward + gamma * next_value * live - value
        advantage = delta + gamma * lam * live * advantage
        return (advantage, value), advantage

    _, advantages = jax.lax.scan(back, (jnp.zeros_like(last_value), last_value),
                                 (rollout.rewards, rollout.values, rollout.dones), reverse=True)
    return advantages, advantages + rollout.values


class TrainFunctions(NamedTuple):
    """The pure pieces of training: ``init(rng[, params, opt_state]) -> state``,
    ``update(state) -> (state, metrics)`` (one rollout then PPO), and its parts
    ``collect(state) -> (state, rollout, attempts, successes, invalid_rewards)`` and ``sgd_step``."""

    init: Callable
    update: Callable
    collect: Callable
    sgd_step: Callable


def repeated(update, times: int):
    """``times`` updates in one compiled ``lax.scan`` (no host round trip between them);
    returns (state, metrics stacked over the updates)."""

    def run(state):
        return jax.lax.scan(lambda carry, _: update(carry), state, None, length=times)

    return run


def make_train(network: NetworkConfig, ppo: PPOConfig, env: SharpEnv, goals: jax.Array):
    """``goals`` [K, E]: the embedding of each archive skill, in dense order."""
    n = env.config.num_envs
    if n % ppo.minibatches:
        raise ValueError(f"num_envs {n} must be divisible by minibatches {ppo.minibatches}")
    net = ActorCritic(network, env.num_actions)
    steps = ppo.total_updates * ppo.epochs * ppo.minibatches
    optimizer = optax.chain(
        optax.clip_by_global_norm(ppo.max_grad_norm),
        optax.adamw(optax.linear_schedule(ppo.learning_rate, ppo.final_learning_rate, steps), weight_decay=ppo.weight_decay),
    )
    goals = jnp.asarray(goals, jnp.float32)

    def policy_inputs(obs, active):
        return jnp.concatenate([obs, goals[active]], axis=-1)

    def init(rng, params=None, opt_state=None) -> TrainState:
        """Fresh environments and memory; fresh parameters unless ``params`` (and then
        ``opt_state``, or a fresh optimiser state) are given, as for a copy of an agent."""
        rng_env, rng_net, rng = jax.random.split(rng, 3)
        env_state, timestep = env.reset(rng_env)
        memory, valid = empty_memory(network, n)
        starts = jnp.ones((n,), bool)
        if params is None:
            params = net.init(rng_net, policy_inputs(timestep.obs, timestep.active)[:, None], memory, valid, starts[:, None])
        opt_state = optimizer.init(params) if opt_state is None else opt_state
        zeros = jnp.zeros((env.num_skills,), jnp.float32)
        return TrainState(params, opt_state, env_state, timestep.obs, timestep.active, starts, memory,
                          valid, zeros, zeros, rng, jnp.zeros((), jnp.int32))

    def act(state: TrainState, key):
        inputs = policy_inputs(state.obs, state.active)
        action, log_prob, value, memory, valid = policy_step(
            net, state.params, inputs, state.memory, state.memory_valid, state.starts, key)
        return inputs, action, log_prob, value, memory, valid

    def collect(state: TrainState):
        rho = success_rates(state, ppo)

        def body(carry, key):
            state, attempts, successes, invalid = carry
            key_act, key_env = jax.random.split(key)
            inputs, action, log_prob, value, memory, valid = act(state, key_act)
            env_state, timestep = env.step(key_env, state.env_state, action, rho)
            tried, won = attempt_counts(timestep.info, env.num_skills)
            transition = Rollout(inputs, state.starts, action, log_prob, value, timestep.reward, timestep.done)
            state = state.replace(env_state=env_state, obs=timestep.obs, active=timestep.active, starts=timestep.done,
                                  memory=memory, memory_valid=valid)
            return (state, attempts + tried, successes + won, invalid + timestep.info.invalid_rewards), transition

        rng, key = jax.random.split(state.rng)
        zeros = jnp.zeros((env.num_skills,), jnp.float32)
        carry = (state.replace(rng=rng), zeros, zeros, jnp.zeros((env.num_skills,), jnp.int32))
        (state, attempts, successes, invalid), rollout = jax.lax.scan(body, carry, jax.random.split(key, ppo.rollout))
        return state, rollout, attempts, successes, invalid

    def loss_fn(params, batch, memory, valid):
        inputs, starts, actions, old_log_probs, old_values, advantages, returns = batch
        logits, values, _ = net.apply(params, inputs, memory, valid, starts)
        log_probs_all = jax.nn.log_softmax(logits)
        log_probs = jnp.take_along_axis(log_probs_all, actions[..., None], axis=-1)[..., 0]
        ratio = jnp.exp(log_probs - old_log_probs)
        normalised = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        policy_loss = -jnp.minimum(ratio * normalised, jnp.clip(ratio, 1 - ppo.clip, 1 + ppo.clip) * normalised).mean()
        value_loss = (values - returns) ** 2
        if ppo.value_clip > 0:
            clipped = old_values + jnp.clip(values - old_values, -ppo.value_clip, ppo.value_clip)
            value_loss = jnp.maximum(value_loss, (clipped - returns) ** 2)
        value_loss = 0.5 * value_loss.mean()
        entropy = -(jnp.exp(log_probs_all) * log_probs_all).sum(-1).mean()
        loss = policy_loss + ppo.value_coef * value_loss - ppo.entropy * entropy
        return loss, (policy_loss, value_loss, entropy)

    def sgd_step(params, opt_state, batch, memory, valid):
        """One gradient step on a minibatch of environments' whole rollouts:
        ((params, opt_state), (loss, policy_loss, value_loss, entropy))."""
        (loss, parts), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, batch, memory, valid)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state), (loss, *parts)

    def update(state: TrainState):
        memory, valid = state.memory, state.memory_valid
        state, rollout, attempts, successes, invalid = collect(state)
        last_inputs = policy_inputs(state.obs, state.active)[:, None]
        _, last_value, _ = net.apply(state.params, last_inputs, state.memory, state.memory_valid, state.starts[:, None])
        terminals = rollout.dones & (not ppo.bootstrap_resets)
        advantages, returns = gae(rollout.replace(dones=terminals), last_value[:, 0], ppo.gamma, ppo.gae_lambda)
        by_env = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), (
            rollout.inputs, rollout.starts, rollout.actions, rollout.log_probs, rollout.values, advantages, returns))
        size = n // ppo.minibatches

        def epoch(carry, key):
            params, opt_state = carry
            order = jax.random.permutation(key, n).reshape(ppo.minibatches, size)

            def minibatch(carry, envs):
                batch = jax.tree.map(lambda x: x[envs], by_env)
                return sgd_step(*carry, batch, memory[:, envs], valid[envs])

            return jax.lax.scan(minibatch, (params, opt_state), order)

        rng, key = jax.random.split(state.rng)
        (params, opt_state), (loss, policy_loss, value_loss, entropy) = jax.lax.scan(
            epoch, (state.params, state.opt_state), jax.random.split(key, ppo.epochs))
        decay = ppo.rho_decay
        state = state.replace(params=params, opt_state=opt_state, rng=rng, step=state.step + 1,
                              rho_successes=decay * state.rho_successes + successes,
                              rho_attempts=decay * state.rho_attempts + attempts)
        metrics = Metrics(loss.mean(), policy_loss.mean(), value_loss.mean(), entropy.mean(), rollout.rewards.mean(),
                          success_rates(state, ppo), attempts, successes, invalid)
        return state, metrics

    return TrainFunctions(init, update, collect, sgd_step)
