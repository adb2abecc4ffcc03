"""Typed configuration for every part, in one place, with the two presets.

``paper`` is Tables 6-8 of the paper exactly; ``demo`` shrinks the same loop so it
finishes on two CPU cores in minutes. A TOML file (``--config FILE``) overrides fields by
section, e.g. ``[ppo] learning_rate = 1e-4``; unknown sections or keys are errors that
list the valid ones.
"""

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

BENCHMARK_NAMES = ("navigation", "crafting", "dungeon", "mines")
#: The batch of transitions the sandbox bounds a skill's cost at when no run says
#: otherwise, and the least a run's sandbox certifies (:meth:`RunConfig.certified_rows`):
#: room for evaluations with more episodes than the run has environments.
DEFAULT_ROWS = 1024
#: The sandbox's cost bound, as a multiple of the paper library's heaviest skill
#: (:mod:`codesharp.sharp.cost` says how it was chosen).
DEFAULT_COST_FACTOR = 1000.0


@dataclass(frozen=True)
class SharpEnvConfig:
    """Settings of the SHARP environment. The three switches are the paper's ablations."""

    num_envs: int = 256
    episode_length: int = 4096
    """Steps before an open-ended episode ends (§2.5)."""
    target_timeout: int = 300
    """Steps a target may take before a new one is sampled (§2.5)."""
    open_ended: bool = True
    """False: an episode ends with its first target's success or timeout (No OE)."""
    reward_scaling: bool = True
    """Adaptive reward scaling α = min(1/ρ, alpha_max) (Eq. 4); False gives α = 1 (No SR)."""
    opportunistic_sampling: bool = True
    """Prerequisite-aware top-K sampling (Eq. 3); False samples uniformly (No OS)."""
    top_k: int = 5
    eps: float = 0.01
    """ε of Eq. 3."""
    alpha_max: float = 10.0
    min_health: float = 1.0
    """Health floor applied after every step; 0 lets the player die (and end nothing)."""
    reset_pool: int = 16
    """Fresh worlds kept for optimistic resets."""
    max_resets_per_step: int = 0
    """Environments reset in one step (0: num_envs // 16, at least 1). Further finished
    environments wait a step, so a reset costs O(this) instead of O(num_envs) copies."""
    reward: str = "archive"
    """Where the reward comes from: ``archive`` (CODE-SHARP), ``craftax`` (Craftax's own:
    the PPO baseline) or ``milestones:<benchmark>`` (a task expert); :mod:`codesharp.sharp.rewards`.
    ``codesharp baseline`` sets it."""

    @property
    def reset_slots(self) -> int:
        return self.max_resets_per_step or max(1, self.num_envs // 16)

    @property
    def step_rows(self) -> int:
        """Transitions a step evaluates every skill on: the environments' and the reset pool's."""
        return self.num_envs + self.reset_pool

    def __post_init__(self) -> None:
        checks = {
            "num_envs": self.num_envs >= 1,
            "episode_length": self.episode_length >= 1,
            "target_timeout": self.target_timeout >= 1,
            "top_k": self.top_k >= 1,
            "eps": self.eps > 0,
            "alpha_max": self.alpha_max >= 1,
            "min_health": self.min_health >= 0,
            "reset_pool": self.reset_pool >= 1,
            "max_resets_per_step": self.max_resets_per_step >= 0,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            raise ValueError(
                f"invalid SharpEnvConfig fields {bad}: counts must be >= 1, eps > 0, alpha_max >= 1, min_health >= 0"
            )
        if not (
            self.reward in ("archive", "craftax")
            or self.reward.startswith("milestones:")
            and self.reward.split(":", 1)[1] in BENCHMARK_NAMES
        ):
            raise ValueError(
                f"env.reward must be 'archive', 'craftax' or 'milestones:<benchmark>' with a benchmark "
                f"of {list(BENCHMARK_NAMES)}, got {self.reward!r}"
            )


@dataclass(frozen=True)
class NetworkConfig:
    """The gated Transformer-XL (paper Table 8)."""

    num_layers: int = 2
    num_heads: int = 8
    d_model: int = 256
    qkv_dim: int = 256
    mlp_dim: int = 256
    memory: int = 128
    """Memory window N_mem; the gradient window N_grad is the PPO rollout length."""
    gate_bias: float = 2.0

    def __post_init__(self):
        if self.qkv_dim % self.num_heads:
            raise ValueError(f"network.qkv_dim {self.qkv_dim} must be divisible by network.num_heads {self.num_heads}")
        if min(self.num_layers, self.num_heads, self.d_model, self.mlp_dim, self.memory) < 1:
            raise ValueError("network sizes and the memory window must be positive")


@dataclass(frozen=True)
class PPOConfig:
    """PPO (paper Table 7). ``rollout`` steps per environment per update are also the
    Transformer-XL's gradient window; batch = ``env.num_envs`` environments."""

    rollout: int = 128
    epochs: int = 4
    minibatches: int = 8
    learning_rate: float = 2e-5
    final_learning_rate: float = 2e-6
    total_updates: int = 0
    """Updates over which the learning rate decays linearly to ``final_learning_rate``
    (then stays there). 0: the run's own budget, ``loop.iterations`` epochs of
    ``loop.training_episodes`` episodes (:meth:`RunConfig.schedule_updates`); for the paper
    preset 100 x 10 x 4096 / 128 = 32,000 updates of 512 x 128 steps, 2.1e9 environment
    steps (Table 7's 2e9; see :class:`RunConfig`). ``--resume`` with more ``--iterations``
    recomputes the budget: from the update it has reached, the rate follows the longer
    schedule (so it rises to that schedule's value there). A positive value fixes the
    schedule whatever the iterations."""
    weight_decay: float = 1e-4
    gamma: float = 0.99
    gae_lambda: float = 0.99
    clip: float = 0.2
    entropy: float = 0.02
    value_coef: float = 0.5
    value_clip: float = 0.0
    """Clip range of the value update (0: unclipped; α up to 10 makes returns large)."""
    max_grad_norm: float = 1.0
    bootstrap_resets: bool = True
    """Treat episode ends as truncations: the SHARP env's episodes end by a time limit or
    because every skill was done, never by failure (the health floor prevents death), so
    returns bootstrap through them. False cuts the return at every episode end, which
    punishes completing the archive (the episode ends) and, measured, unlearns it."""
    rho_decay: float = 0.95
    """Success-rate estimator: per update, S <- d S + successes, A <- d A + attempts."""
    rho_prior: float = 0.1
    rho_prior_weight: float = 1.0
    """rho = (S + w rho_prior) / (A + w): an untried skill starts at rho_prior."""

    def __post_init__(self):
        if min(self.rollout, self.epochs, self.minibatches) < 1 or self.total_updates < 0:
            raise ValueError("ppo.rollout, epochs and minibatches must be at least 1, total_updates not negative")
        if not 0 < self.final_learning_rate <= self.learning_rate:
            raise ValueError("ppo learning rates must be positive, the final one at most the start one")
        if not (
            0 < self.gamma <= 1 and 0 <= self.gae_lambda <= 1 and 0 < self.rho_decay < 1 and 0 < self.rho_prior < 1
        ):
            raise ValueError("ppo.gamma in (0, 1], gae_lambda in [0, 1], rho_decay and rho_prior in (0, 1)")


@dataclass(frozen=True)
class LearnerConfig:
    """The long-running learner and its evaluations (paper §2.3-2.5)."""

    checkpoint_every: int = 50
    """Updates between orbax checkpoints (one is also written at every archive swap)."""
    keep_checkpoints: int = 3
    tau_learn: float = 0.05
    """Learnability threshold: a candidate is accepted when the copy of the agent, after
    training on it, completes it in more than this share of its measured attempts (or shows
    progress: see :func:`codesharp_learner.evaluator.accepts`). 5 %: a skill the agent
    cannot reach (impossible or buggy code) scores 0, while one it starts to learn is
    already above it; higher values would reject hard but sound skills."""
    learnability_episodes: float = 5.0
    """Episodes of ``env.episode_length`` steps in every environment that a candidate's copy
    of the agent trains for, the candidate every environment's fixed target (each attempt
    at most ``learnability_timeout`` steps, then a fresh world). Our reading of Table 6:
    its 5 proposal evaluation episodes and its 10 training episodes per iteration count
    the same episodes, so with ``loop.judge_keep`` = 2 candidates the test of an
    iteration's candidates trains on as many environment steps as its training epoch:
    ``loop.training_episodes / loop.judge_keep`` (5 in the paper preset, 0.5 in the demo)."""
    learnability_timeout: int = 300
    """Steps an attempt at a candidate may take in the learnability test, in its training
    and in its measurements (§2.5's target timeout)."""
    learnability_measure_episodes: int = 64
    """Fresh worlds (the same ones before and after) on which the copy's success on the
    candidate is measured before training (the zero-shot rate) and after it."""
    zero_shot_episodes: int = 256
    zero_shot_max_steps: int = 300
    farming_share: float = 0.9
    """A skill that succeeds on the first step of at least this share of its training
    attempts begun with its success not holding (once it has ``farming_attempts`` of them)
    is quarantined: a success that asks for no step is farming, not a skill. The sandbox
    refuses the farming it can see on sampled states; this catches what only training shows."""
    farming_attempts: int = 64
    tensorboard: bool = True
    wandb_project: str = ""
    """Weights & Biases project to log to as well (empty: off; needs ``pip install wandb``)."""

    def __post_init__(self):
        if (
            min(
                self.checkpoint_every,
                self.keep_checkpoints,
                self.learnability_timeout,
                self.learnability_measure_episodes,
                self.zero_shot_episodes,
                self.zero_shot_max_steps,
                self.farming_attempts,
            )
            < 1
        ):
            raise ValueError("learner intervals, episode and step counts must be at least 1")
        if not 0 < self.farming_share <= 1:
            raise ValueError(f"learner.farming_share must be in (0, 1], got {self.farming_share}")
        if not self.learnability_episodes > 0:
            raise ValueError(f"learner.learnability_episodes must be above 0, got {self.learnability_episodes}")
        if not 0 <= self.tau_learn < 1:
            raise ValueError(f"learner.tau_learn must be in [0, 1), got {self.tau_learn}")


@dataclass(frozen=True)
class LoopConfig:
    """The CODE-SHARP loop (paper Algorithm 1, Table 6). Table 6's proposal evaluation
    episodes are ``learner.learnability_episodes``; its one skill sampled for mutation per
    iteration is how refinement works (one skill, ``mutations`` mutations of it)."""

    iterations: int = 100
    training_episodes: int = 10
    """Training episodes (of ``env.episode_length`` steps per environment) per iteration."""
    mutation_start: int = 15
    proposals: int = 10
    mutations: int = 5
    judge_keep: int = 2
    repairs: int = 3
    sandbox_workers: int = 2
    evaluators: int = 1
    """Learnability / zero-shot evaluator actors beside the learner."""
    learner_gpus: float = -1.0
    """GPUs the learner actor takes (its JAX programs run on one when it has it). -1: from the
    cluster: 1 when it has 2 GPUs or more, half of a single GPU, 0 without GPUs."""
    evaluator_gpus: float = -1.0
    """GPUs each evaluator takes. -1: an even share of what the learner leaves, at most 0.5."""
    archive_attempts: int = 12
    """Tries of each archive call by the run's clients (backing off up to 5 s between them)
    before it counts as an outage: about 30 s, longer than a killed archive takes to restart."""
    archive_timeout_s: float = 30.0
    """How long one archive call may take."""
    archive_patience_s: float = 1800.0
    """How long the run waits out an archive outage (reporting ``archive_unavailable``
    events) before a call fails."""

    def __post_init__(self):
        if (
            min(
                self.iterations,
                self.training_episodes,
                self.proposals,
                self.judge_keep,
                self.sandbox_workers,
                self.evaluators,
                self.archive_attempts,
            )
            < 1
        ):
            raise ValueError(
                "loop.iterations, training_episodes, proposals, judge_keep, sandbox_workers, evaluators "
                "and archive_attempts must be at least 1"
            )
        if min(self.mutation_start, self.mutations, self.repairs) < 0:
            raise ValueError("loop counts must not be negative")
        if self.archive_timeout_s <= 0 or self.archive_patience_s < 0:
            raise ValueError("loop.archive_timeout_s must be positive and loop.archive_patience_s not negative")
        if not all(g == -1 or g >= 0 for g in (self.learner_gpus, self.evaluator_gpus)):
            raise ValueError("loop.learner_gpus and loop.evaluator_gpus must be -1 (from the cluster) or at least 0")

    def archive_client(self) -> dict:
        """Keyword arguments of the run's archive clients (:mod:`codesharp.clients.archive`)."""
        return {
            "attempts": self.archive_attempts,
            "max_wait": 5.0,
            "timeout": self.archive_timeout_s,
            "patience_s": self.archive_patience_s,
        }


@dataclass(frozen=True)
class EvalConfig:
    """Benchmark evaluation (paper §3.2, Appendix B): the planner's ``BenchmarkSolver`` as
    the agent's fixed top-level target on seeded worlds."""

    benchmarks: tuple[str, ...] = BENCHMARK_NAMES
    episodes: int = 128
    """Episodes per benchmark, run as one vectorised program."""
    max_steps: int = 10_000
    """Steps per episode: long enough for the Navigation benchmark's six levels of work."""
    health_floor: bool = True
    """Keep the training's health floor (``env.min_health``) during evaluation. On by
    default: the agent was trained under it, and the paper's benchmarks measure whether the
    skills' rewards encode their goals, isolated from survival (§3); off, the player can
    die and a dead player's episode stops making progress."""
    eval_every: int = 0
    """During ``codesharp run``: evaluate every this many iterations (0: never). The
    checkpoints of these iterations are kept beside the last ``learner.keep_checkpoints``,
    so the scores over the run can be recomputed afterwards (the paper's Figure 5)."""
    solver_index: int = 500
    """Index of the ``BenchmarkSolver`` (the paper's 500); raised to the next multiple of
    it above the archive's largest index, so it is always outside the archive's range."""

    def evaluates(self, iteration: int) -> bool:
        """Whether the run evaluates the agent after training epoch ``iteration``."""
        return bool(self.eval_every) and iteration % self.eval_every == 0

    def __post_init__(self):
        unknown = [b for b in self.benchmarks if b not in BENCHMARK_NAMES]
        if unknown or not self.benchmarks:
            raise ValueError(
                f"evaluation.benchmarks {list(self.benchmarks)}: choose one or more of {list(BENCHMARK_NAMES)}"
            )
        if min(self.episodes, self.max_steps, self.solver_index) < 1 or self.eval_every < 0:
            raise ValueError("evaluation.episodes, max_steps and solver_index must be at least 1, eval_every >= 0")


@dataclass(frozen=True)
class RunConfig:
    """A whole run. The defaults are the ``paper`` preset, Tables 6-8.

    Its budget reconciles Tables 6 and 7: 100 iterations of 10 training episodes of 4096
    steps (§2.5) in 512 environments are 100 x 10 x 4096 x 512 = 2.1e9 environment steps,
    Table 7's "Total Environment Steps 2e9". Table 7's "Batch Size 1024" cannot also be
    the number of environments: with 1024 the same iterations make 4.2e9 steps, twice the
    total. We keep Table 6's iterations and episodes, §2.5's episode length and Table 7's
    total, so the batch of an update is 512 environments x 128 steps (the gradient window);
    the paper does not say what its 1024 counted. :attr:`env_step_budget` gives the total.
    """

    preset: str = "paper"
    network: NetworkConfig = NetworkConfig()
    ppo: PPOConfig = PPOConfig()
    env: SharpEnvConfig = SharpEnvConfig(num_envs=512)
    learner: LearnerConfig = LearnerConfig()
    loop: LoopConfig = LoopConfig()
    evaluation: EvalConfig = EvalConfig(eval_every=10)

    def __post_init__(self):
        if self.env.num_envs % self.ppo.minibatches:
            raise ValueError(
                f"env.num_envs {self.env.num_envs} must be divisible by ppo.minibatches {self.ppo.minibatches}"
            )

    def updates_for_episodes(self, episodes: float) -> int:
        """PPO updates covering ``episodes`` episodes in every environment (rounded up)."""
        return math.ceil(episodes * self.env.episode_length / self.ppo.rollout)

    def updates_for_steps(self, steps: int) -> int:
        """PPO updates covering ``steps`` environment steps over all environments (at least one)."""
        return max(1, math.ceil(steps / (self.ppo.rollout * self.env.num_envs)))

    @property
    def env_step_budget(self) -> int:
        """Environment steps of the run's training epochs: iterations x episodes x episode
        length x environments (2.1e9 for the paper preset)."""
        return self.loop.iterations * self.loop.training_episodes * self.env.episode_length * self.env.num_envs

    def largest_rows(self, episodes: int | None = None) -> int:
        """Transitions the largest of this run's programs evaluates every skill on at once:
        a training step's (:attr:`SharpEnvConfig.step_rows`), or an evaluation's episodes
        (default ``evaluation.episodes``)."""
        return max(self.env.step_rows, episodes or self.evaluation.episodes)

    def certified_rows(self, episodes: int | None = None) -> int:
        """The batch the run's sandbox bounds a skill's cost at, and certifies
        (:mod:`codesharp.sharp.cost`): :meth:`largest_rows`, and at least
        :data:`DEFAULT_ROWS`. A program over more rows refuses the skill."""
        return max(self.largest_rows(episodes), DEFAULT_ROWS)

    def schedule_updates(self) -> int:
        """Updates over which the learning rate decays: ``ppo.total_updates``, or the run's
        budget of ``loop.iterations`` training epochs."""
        return self.ppo.total_updates or self.loop.iterations * self.updates_for_episodes(self.loop.training_episodes)


DEMO = RunConfig(
    preset="demo",
    network=NetworkConfig(num_layers=1, num_heads=4, d_model=64, qkv_dim=64, mlp_dim=64, memory=16),
    ppo=PPOConfig(rollout=32, epochs=4, minibatches=4, learning_rate=3e-4, final_learning_rate=3e-5, entropy=0.01),
    env=SharpEnvConfig(num_envs=64, episode_length=512, target_timeout=100, reset_pool=8),
    # learnability: a copy of the agent per candidate trains half an episode (256 steps) in all
    # 64 environments (the two candidates: one training epoch), attempts of up to 300 steps,
    # measured on 64 fresh worlds before and after
    learner=LearnerConfig(
        checkpoint_every=25, learnability_episodes=0.5, zero_shot_episodes=64, zero_shot_max_steps=100
    ),
    # two evaluators: the two candidates' learnability tests run side by side, one per core
    loop=LoopConfig(iterations=6, training_episodes=1, mutation_start=3, proposals=4, mutations=2, evaluators=2),
    # no periodic benchmark evaluation during the demo (the paper preset evaluates every 10th
    # iteration); `codesharp eval` scores the finished run
    evaluation=EvalConfig(episodes=32, max_steps=1_000, eval_every=0),
)
PRESETS = {"paper": RunConfig(preset="paper"), "demo": DEMO}


class ConfigError(ValueError):
    """A configuration that cannot be used; the message says how to fix it."""


def _same_kind(current, value) -> bool:
    if isinstance(current, bool) or isinstance(value, bool):
        return isinstance(current, bool) and isinstance(value, bool)
    if isinstance(current, float):
        return isinstance(value, (int, float))
    if isinstance(current, tuple):  # TOML arrays
        return isinstance(value, (list, tuple))
    return isinstance(value, type(current))


def _override(base, values: dict[str, Any], where: str):
    fields = {f.name: f for f in dataclasses.fields(base)}
    changes = {}
    for key, value in values.items():
        if key not in fields:
            raise ConfigError(f"unknown key {where}{key}; valid keys: {sorted(fields)}")
        current = getattr(base, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, dict):
                raise ConfigError(f"{where}{key} must be a table of settings")
            changes[key] = _override(current, value, f"{where}{key}.")
        elif not _same_kind(current, value):
            raise ConfigError(f"{where}{key} must be a {type(current).__name__}, got {value!r}")
        else:
            changes[key] = type(current)(value)
    try:
        return dataclasses.replace(base, **changes)
    except ValueError as error:
        raise ConfigError(str(error)) from error


def load_config(
    preset: str = "demo", path: str | Path | None = None, overrides: dict[str, Any] | None = None
) -> RunConfig:
    """The preset, then the TOML file at ``path``, then ``overrides`` (nested dicts)."""
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
    config = PRESETS[preset]
    if path is not None:
        try:
            values = tomllib.loads(Path(path).read_text())
        except (OSError, tomllib.TOMLDecodeError) as error:
            raise ConfigError(f"cannot read config file {path}: {error}") from error
        config = _override(config, values, "")
    if overrides:
        config = _override(config, overrides, "")
    return config


def config_dict(config) -> dict[str, Any]:
    """Plain nested dict (for JSON, checkpoints and logs)."""
    return dataclasses.asdict(config)
