"""Goal-conditioned PPO on the SHARP environment (paper §2.5, Algorithm 2, Table 7).

``make_train(network, ppo, env, goal_dim, schedule_updates)`` returns ``init(rng, tables,
mode, goals) -> state`` and ``update(state) -> (state, metrics)``, which is two programs: ``collect(state)
-> (state, batch)``, one rollout of ``rollout`` steps in every environment (the only part
that holds the archive), and ``learn(params, opt_state, rng, batch)``, generalised advantage
estimation and ``epochs`` passes of clipped PPO over minibatches of environments, each
recomputing the Transformer-XL over its whole rollout (the gradient window) from the memory
saved at the rollout's start. ``learn`` holds no archive, so one compiled copy serves a
whole run; goal embeddings, slot tables and the mode are data of the state, so one compiled
``collect`` serves every use of an archive program (training, learnability, zero-shot).
``collect`` is also given as its pieces (:class:`RolloutPieces`: a rollout's start, one
step's action and Craftax step, its settling after the archive's evaluation, and the end),
which hold no archive: a host loop can run them as programs compiled once per run around
the archive's own small :meth:`~codesharp.sharp.wrapper.SharpEnv.evaluate_step`.
The policy sees the Craftax symbolic observation concatenated with the text embedding of
the active skill.

Success rates ρ (state of the learner, fed to the environment for adaptive reward scaling
and prerequisite-aware sampling): per skill, exponentially decayed counts of target
attempts that ended and of those that succeeded, ``S ← d·S + successes``,
``A ← d·A + attempts`` per update, and ``ρ = (S + w·ρ₀) / (A + w)`` with prior ``ρ₀`` of
weight ``w`` (so an untried skill starts at ρ₀ and a skill's estimate follows roughly its
last ``1 / (1 - d)`` updates).
"""

import functools
from collections.abc import Callable
from typing import NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from codesharp.config import NetworkConfig, PPOConfig
from codesharp.sharp.wrapper import SharpEnv, attempt_counts
from codesharp_learner.network import ActorCritic, Rings, close_rings, empty_memory, open_rings, remember


class Metrics(flax.struct.PyTreeNode):
    loss: jax.Array
    policy_loss: jax.Array
    value_loss: jax.Array
    entropy: jax.Array
    reward: jax.Array
    rho: jax.Array
    attempts: jax.Array
    successes: jax.Array
    unmet_attempts: jax.Array  # [K] attempts that began with the skill's success not holding
    first_step_successes: jax.Array  # [K] ... that succeeded on their first step
    invalid_rewards: jax.Array  # [K] transitions whose reward of the skill broke its promise (or was not finite)
    episode_return: jax.Array  # mean return of the episodes that ended in the rollout (NaN: none, or not tracked)
    episodes: jax.Array  # episodes that ended in the rollout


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
    goals: jax.Array  # [C, E] text embedding of each slot's skill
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
    ended: jax.Array  # [T, N] the lane's target attempt ended in this step
    won: jax.Array  # [T, N] ... with the target's success
    returns: jax.Array  # [T, N] the return of an episode that ended in this step (0 elsewhere)


class Losses(NamedTuple):
    loss: jax.Array
    policy_loss: jax.Array
    value_loss: jax.Array
    entropy: jax.Array


class Minibatch(flax.struct.PyTreeNode):
    """What a gradient step learns from: some environments' whole rollouts, [envs, T, ...]."""

    inputs: jax.Array
    starts: jax.Array
    actions: jax.Array
    old_log_probs: jax.Array
    old_values: jax.Array
    advantages: jax.Array
    returns: jax.Array


class Walk(flax.struct.PyTreeNode):
    """What a rollout carries from step to step."""

    env_state: object
    obs: jax.Array
    active: jax.Array
    starts: jax.Array
    rings: Rings  # the policy's memory and its keys and values under the rollout's parameters
    attempts: jax.Array  # [C] target attempts that ended in the rollout so far
    successes: jax.Array
    unmet_attempts: jax.Array
    first_step_successes: jax.Array
    invalid: jax.Array


class Acted(flax.struct.PyTreeNode):
    """One step's action for every environment and the worlds it leads to (the step's
    memory is written into the walk's rings)."""

    inputs: jax.Array
    action: jax.Array
    log_prob: jax.Array
    value: jax.Array
    next_env: object


class Batch(flax.struct.PyTreeNode):
    """What ``collect`` hands to ``learn``: the rollout, the memory it started from, the
    inputs and memory after it (for the bootstrap value) and the step's counts."""

    rollout: Rollout
    memory: jax.Array
    memory_valid: jax.Array
    last_inputs: jax.Array
    last_memory: jax.Array
    last_valid: jax.Array
    last_starts: jax.Array
    attempts: jax.Array  # [C]
    successes: jax.Array  # [C]
    unmet_attempts: jax.Array  # [C]
    first_step_successes: jax.Array  # [C]
    invalid_rewards: jax.Array  # [C]


def policy_step(net: ActorCritic, params, inputs, rings: Rings, starts, key):
    """One acting step for every environment over the memory's ``rings``
    (:func:`~codesharp_learner.network.open_rings` under ``params``): (action, log_prob,
    value, the rings with the step written in; in place where the program owns them)."""
    logits, value, layer_inputs, cache = net.apply(params, inputs[:, None], None, None, starts[:, None], rings)
    action = jax.random.categorical(key, logits[:, 0])
    log_prob = jnp.take_along_axis(jax.nn.log_softmax(logits[:, 0]), action[:, None], axis=-1)[:, 0]
    return action, log_prob, value[:, 0], remember(rings, cache, layer_inputs, starts)


def success_rates(state: TrainState, ppo: PPOConfig) -> jax.Array:
    """Each archive slot's success rate ρ: its counted successes over attempts, pulled
    toward ``ppo.rho_prior`` with the weight of ``ppo.rho_prior_weight`` attempts."""
    return (state.rho_successes + ppo.rho_prior_weight * ppo.rho_prior) / (state.rho_attempts + ppo.rho_prior_weight)


def measured_counts(rate: float, trials: int, ppo: PPOConfig) -> tuple[float, float]:
    """(successes, attempts) counts from which :func:`success_rates` gives ``rate`` as if
    ``trials`` attempts had been seen: how a skill enters training with the rate its
    learnability test or zero-shot comparison measured (Algorithm 1, line 13). Successes
    are never negative, so a rate below the prior's pull starts slightly above it."""
    attempts = float(trials)
    successes = max(0.0, rate * (attempts + ppo.rho_prior_weight) - ppo.rho_prior_weight * ppo.rho_prior)
    return successes, attempts


def gae(rollout: Rollout, last_value: jax.Array, gamma: float, lam: float) -> tuple[jax.Array, jax.Array]:
    """(advantages, returns) [T, N]; ``dones[t]`` ends the episode after step t."""

    def back(carry, step):
        advantage, next_value = carry
        reward, value, done = step
        live = 1.0 - done.astype(jnp.float32)
        delta = reward + gamma * next_value * live - value
        advantage = delta + gamma * lam * live * advantage
        return (advantage, value), advantage

    _, advantages = jax.lax.scan(
        back, (jnp.zeros_like(last_value), last_value), (rollout.rewards, rollout.values, rollout.dones), reverse=True
    )
    return advantages, advantages + rollout.values


class RolloutPieces(NamedTuple):
    """``collect`` without the archive, as pure functions (none calls the archive):

    - ``rebound(state, conds) -> state``: targets and active skills from the conditions of
      the current worlds (:meth:`~codesharp.sharp.wrapper.SharpEnv.conditions`), for a state
      marked for a rebind;
    - ``begin(state) -> (state, walk, keys, rho)``: the rollout's start (``keys``: one per step);
    - ``act(params, goals, walk, key) -> (walk, acted)``: the actions, the Craftax step, and
      the walk with the step written into its memory (a program that donates ``walk``
      writes it in place);
    - ``settle(walk, acted, key, ev, pool, rho) -> (walk, transition)``: the rest of
      the step from :meth:`~codesharp.sharp.wrapper.SharpEnv.evaluate_step`'s arrays on
      ``walk.env_state``'s worlds, ``acted.next_env`` and the pool's worlds;
    - ``finish(state, walk, rollout) -> (state, batch)``: the end (``rollout`` stacked
      over steps; ``state`` is ``begin``'s).
    """

    rebound: Callable
    begin: Callable
    act: Callable
    settle: Callable
    finish: Callable


class TrainFunctions(NamedTuple):
    """The pure pieces of training: ``init``, ``update(state) -> (state, metrics)`` and its
    two programs ``collect(state) -> (state, batch)`` (also as :class:`RolloutPieces`) and
    ``learn(params, opt_state, rng, batch) -> (params, opt_state, rng, losses)``,
    ``sgd_step``, and ``metrics(state, batch, losses)``."""

    init: Callable
    update: Callable
    collect: Callable
    learn: Callable
    sgd_step: Callable
    metrics: Callable
    pieces: RolloutPieces


def repeated(update, times: int):
    """``times`` updates in one compiled ``lax.scan`` (no host round trip between them);
    returns (state, metrics stacked over the updates)."""

    def run(state):
        return jax.lax.scan(lambda carry, _: update(carry), state, None, length=times)

    return run


def learning_rate(ppo: PPOConfig, schedule_updates: int, updates):
    """The learning rate after ``updates`` updates (for the logs): linear from
    ``ppo.learning_rate`` to ``ppo.final_learning_rate`` over ``schedule_updates`` updates,
    then constant, as the optimiser's schedule of :func:`make_train` (in optimiser steps)."""
    done = jnp.clip(updates / schedule_updates, 0.0, 1.0)
    return ppo.learning_rate + (ppo.final_learning_rate - ppo.learning_rate) * done


def make_train(network: NetworkConfig, ppo: PPOConfig, env: SharpEnv, goal_dim: int, schedule_updates: int):
    """Training on ``env``'s program for goal embeddings of ``goal_dim`` values, the learning
    rate decaying over ``schedule_updates`` updates (``RunConfig.schedule_updates``). An
    update reads top-down: :func:`make_rollout`'s pieces scanned over the rollout's steps
    (:func:`scanned_collect`), then :func:`make_learn` (advantages, epochs of minibatches,
    :func:`ppo_loss`), then the metrics."""
    n = env.config.num_envs
    if n % ppo.minibatches:
        raise ValueError(f"num_envs {n} must be divisible by minibatches {ppo.minibatches}")
    if schedule_updates < 1:
        raise ValueError(f"the learning-rate schedule needs at least 1 update, got {schedule_updates}")
    net = ActorCritic(network, env.num_actions)
    optimizer = make_optimizer(ppo, schedule_updates)
    init = make_init(net, network, env, optimizer, goal_dim)
    pieces = make_rollout(net, ppo, env)
    collect = scanned_collect(env, pieces)
    learn, sgd_step = make_learn(net, ppo, optimizer, n)
    metrics = functools.partial(update_metrics, ppo=ppo)

    def update(state: TrainState):
        state, batch = collect(state)
        params, opt_state, rng, losses = learn(state.params, state.opt_state, state.rng, batch)
        state = state.replace(params=params, opt_state=opt_state, rng=rng, step=state.step + 1)
        return state, metrics(state, batch, losses)

    return TrainFunctions(
        init=init, update=update, collect=collect, learn=learn, sgd_step=sgd_step, metrics=metrics, pieces=pieces
    )


def make_optimizer(ppo: PPOConfig, schedule_updates: int) -> optax.GradientTransformation:
    """Clipped AdamW whose learning rate decays linearly over ``schedule_updates`` updates
    (counted in optimiser steps: ``epochs * minibatches`` per update)."""
    schedule = optax.linear_schedule(
        ppo.learning_rate, ppo.final_learning_rate, schedule_updates * ppo.epochs * ppo.minibatches
    )
    return optax.chain(
        optax.clip_by_global_norm(ppo.max_grad_norm),
        optax.adamw(schedule, weight_decay=ppo.weight_decay),
    )


def policy_inputs(obs, active, goals):
    """The policy's input: the observation with the active skill's goal embedding."""
    return jnp.concatenate([obs, goals[active]], axis=-1)


def make_init(net: ActorCritic, network: NetworkConfig, env: SharpEnv, optimizer, goal_dim: int):
    """``init(rng, tables, mode, goals, params=None, opt_state=None, world_keys=None)``:
    a fresh :class:`TrainState`."""
    n = env.config.num_envs

    @functools.partial(jax.jit, static_argnums=1)
    def init_params(rng, obs_size: int):
        memory, valid = empty_memory(network, n)
        dummy = jnp.zeros((n, 1, obs_size + goal_dim), jnp.float32)
        return net.init(rng, dummy, memory, valid, jnp.ones((n, 1), bool))

    init_optimizer = jax.jit(optimizer.init)

    def init(rng, tables, mode, goals, params=None, opt_state=None, world_keys=None) -> TrainState:
        """Fresh environments (from ``world_keys``, default derived from ``rng``) and memory,
        marked for a rebind; fresh parameters unless ``params`` (and then ``opt_state``, or a
        fresh optimiser state) are given, as for a copy of an agent."""
        rng_env, rng_net, rng = jax.random.split(rng, 3)
        rng_worlds, rng_targets = jax.random.split(rng_env)
        keys = env.world_keys(rng_worlds) if world_keys is None else world_keys
        env_state, obs = env.fresh(keys, tables, mode, jax.random.uniform(rng_targets, (n,)))
        memory, valid = empty_memory(network, n)
        if params is None:
            params = init_params(rng_net, obs.shape[-1])
        zeros = jnp.zeros((env.num_skills,), jnp.float32)
        return TrainState(
            params=params,
            opt_state=init_optimizer(params) if opt_state is None else opt_state,
            env_state=env_state,
            obs=obs,
            active=env_state.active,
            starts=jnp.ones((n,), bool),
            memory=memory,
            memory_valid=valid,
            rho_successes=zeros,
            rho_attempts=zeros,
            goals=jnp.asarray(goals, jnp.float32),
            rng=rng,
            step=jnp.zeros((), jnp.int32),
        )

    return init


def make_rollout(net: ActorCritic, ppo: PPOConfig, env: SharpEnv) -> RolloutPieces:
    """A rollout's pieces (:class:`RolloutPieces`), none of which holds the archive."""

    def rebound(state: TrainState, conds) -> TrainState:
        # fold_in leaves the rng stream as it is
        env_state = env.rebind(jax.random.fold_in(state.rng, 1), state.env_state, conds)
        return state.replace(env_state=env_state, active=env_state.active)

    def begin(state: TrainState):
        rng, key = jax.random.split(state.rng)
        zeros = jnp.zeros((env.num_skills,), jnp.float32)
        walk = Walk(
            env_state=state.env_state,
            obs=state.obs,
            active=state.active,
            starts=state.starts,
            rings=open_rings(net, state.params, state.memory, state.memory_valid),
            attempts=zeros,
            successes=zeros,
            unmet_attempts=zeros,
            first_step_successes=zeros,
            invalid=jnp.zeros((env.num_skills,), jnp.int32),
        )
        return state.replace(rng=rng), walk, tuple(jax.random.split(key, ppo.rollout)), success_rates(state, ppo)

    def act(params, goals, walk: Walk, key) -> tuple[Walk, Acted]:
        key_act, key_env = jax.random.split(key)
        inputs = policy_inputs(walk.obs, walk.active, goals)
        action, log_prob, value, rings = policy_step(net, params, inputs, walk.rings, walk.starts, key_act)
        return walk.replace(rings=rings), Acted(
            inputs=inputs,
            action=action,
            log_prob=log_prob,
            value=value,
            next_env=env.advance(key_env, walk.env_state, action),
        )

    def settle(walk: Walk, acted: Acted, key, ev, pool, rho):
        env_state, timestep = env.settle(jax.random.split(key)[1], walk.env_state, acted.next_env, ev, pool, rho)
        info = timestep.info
        counts = attempt_counts(info, env.num_skills)
        transition = Rollout(
            inputs=acted.inputs,
            starts=walk.starts,
            actions=acted.action,
            log_probs=acted.log_prob,
            values=acted.value,
            rewards=timestep.reward,
            dones=timestep.done,
            ended=info.target_finished,
            won=info.target_finished & info.target_success,
            returns=info.ended_returns,
        )
        walk = walk.replace(
            env_state=env_state,
            obs=timestep.obs,
            active=timestep.active,
            starts=timestep.done,
            attempts=walk.attempts + counts.attempts,
            successes=walk.successes + counts.successes,
            unmet_attempts=walk.unmet_attempts + counts.unmet_attempts,
            first_step_successes=walk.first_step_successes + counts.first_step,
            invalid=walk.invalid + info.invalid_rewards,
        )
        return walk, transition

    def finish(state: TrainState, walk: Walk, rollout: Rollout):
        decay = ppo.rho_decay
        memory, valid = close_rings(walk.rings)
        batch = Batch(
            rollout=rollout,
            memory=state.memory,
            memory_valid=state.memory_valid,
            last_inputs=policy_inputs(walk.obs, walk.active, state.goals),
            last_memory=memory,
            last_valid=valid,
            last_starts=walk.starts,
            attempts=walk.attempts,
            successes=walk.successes,
            unmet_attempts=walk.unmet_attempts,
            first_step_successes=walk.first_step_successes,
            invalid_rewards=walk.invalid,
        )
        state = state.replace(
            env_state=walk.env_state,
            obs=walk.obs,
            active=walk.active,
            starts=walk.starts,
            memory=memory,
            memory_valid=valid,
            rho_successes=decay * state.rho_successes + walk.successes,
            rho_attempts=decay * state.rho_attempts + walk.attempts,
        )
        return state, batch

    return RolloutPieces(rebound=rebound, begin=begin, act=act, settle=settle, finish=finish)


def scanned_collect(env: SharpEnv, pieces: RolloutPieces):
    """``collect(state) -> (state, batch)``: one rollout, its steps in one ``lax.scan``, the
    archive evaluated inside (:meth:`~codesharp.sharp.wrapper.SharpEnv.evaluate_isolated`)."""

    def collect(state: TrainState):
        state = jax.lax.cond(
            state.env_state.rebind, lambda s: pieces.rebound(s, env.conditions(s.env_state)), lambda s: s, state
        )
        state, walk, keys, rho = pieces.begin(state)

        def step(walk, key):
            walk, acted = pieces.act(state.params, state.goals, walk, key)
            ev, pool = env.evaluate_isolated(walk.env_state, acted.next_env)
            return pieces.settle(walk, acted, key, ev, pool, rho)

        walk, rollout = jax.lax.scan(step, walk, jnp.stack(keys))
        return pieces.finish(state, walk, rollout)

    return collect


def ppo_loss(net: ActorCritic, ppo: PPOConfig, params, batch: Minibatch, memory, valid):
    """Clipped PPO loss of a minibatch (normalised advantages, optionally clipped values,
    an entropy bonus): (loss, (policy_loss, value_loss, entropy)), the form ``jax.value_and_grad`` takes."""
    logits, values, _ = net.apply(params, batch.inputs, memory, valid, batch.starts)
    log_probs_all = jax.nn.log_softmax(logits)
    log_probs = jnp.take_along_axis(log_probs_all, batch.actions[..., None], axis=-1)[..., 0]
    ratio = jnp.exp(log_probs - batch.old_log_probs)
    advantages, returns, old_values = batch.advantages, batch.returns, batch.old_values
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


def make_learn(net: ActorCritic, ppo: PPOConfig, optimizer, n: int):
    """(``learn(params, opt_state, rng, batch)``, ``sgd_step``): PPO on one collected
    rollout of ``n`` environments."""
    loss_fn = functools.partial(ppo_loss, net, ppo)

    def sgd_step(params, opt_state, batch: Minibatch, memory, valid):
        """One gradient step on a minibatch of environments' whole rollouts:
        ((params, opt_state), :class:`Losses`)."""
        (loss, (policy_loss, value_loss, entropy)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            params, batch, memory, valid
        )
        updates, opt_state = optimizer.update(grads, opt_state, params)
        losses = Losses(loss=loss, policy_loss=policy_loss, value_loss=value_loss, entropy=entropy)
        return (optax.apply_updates(params, updates), opt_state), losses

    def learn(params, opt_state, rng, batch: Batch):
        """PPO on one collected rollout: (params, opt_state, rng, mean :class:`Losses`)."""
        rollout = batch.rollout
        _, last_value, _ = net.apply(
            params, batch.last_inputs[:, None], batch.last_memory, batch.last_valid, batch.last_starts[:, None]
        )
        terminals = rollout.dones & (not ppo.bootstrap_resets)
        advantages, returns = gae(rollout.replace(dones=terminals), last_value[:, 0], ppo.gamma, ppo.gae_lambda)
        by_step = Minibatch(
            inputs=rollout.inputs,
            starts=rollout.starts,
            actions=rollout.actions,
            old_log_probs=rollout.log_probs,
            old_values=rollout.values,
            advantages=advantages,
            returns=returns,
        )
        by_env = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), by_step)
        size = n // ppo.minibatches
        memory, valid = batch.memory, batch.memory_valid

        def epoch(carry, key):
            params, opt_state = carry
            order = jax.random.permutation(key, n).reshape(ppo.minibatches, size)

            def minibatch(carry, envs):
                mini = jax.tree.map(lambda x: x[envs], by_env)
                return sgd_step(*carry, mini, memory[:, envs], valid[envs])

            return jax.lax.scan(minibatch, (params, opt_state), order)

        rng, key = jax.random.split(rng)
        (params, opt_state), losses = jax.lax.scan(epoch, (params, opt_state), jax.random.split(key, ppo.epochs))
        return params, opt_state, rng, jax.tree.map(jnp.mean, losses)

    return learn, sgd_step


def update_metrics(state: TrainState, batch: Batch, losses: Losses, *, ppo: PPOConfig) -> Metrics:
    """An update's :class:`Metrics` from its rollout, counts and losses."""
    rollout = batch.rollout
    episodes = rollout.dones.sum()
    episode_return = jnp.where(episodes > 0, rollout.returns.sum() / jnp.maximum(episodes, 1), jnp.nan)
    return Metrics(
        loss=losses.loss,
        policy_loss=losses.policy_loss,
        value_loss=losses.value_loss,
        entropy=losses.entropy,
        reward=rollout.rewards.mean(),
        rho=success_rates(state, ppo),
        attempts=batch.attempts,
        successes=batch.successes,
        unmet_attempts=batch.unmet_attempts,
        first_step_successes=batch.first_step_successes,
        invalid_rewards=batch.invalid_rewards,
        episode_return=episode_return,
        episodes=episodes,
    )
