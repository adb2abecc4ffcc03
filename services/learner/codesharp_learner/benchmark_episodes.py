"""Benchmark evaluation on an agent snapshot (paper §3.2): the planner's certified
``BenchmarkSolver`` joins the archive at a reserved index and is every episode's fixed
top-level target; the agent follows the traversal (Eq. 2) from it zero-shot, and each
benchmark's milestones are tracked in order (:mod:`codesharp.evaluation.scoring`).

One compiled program per benchmark, vectorised over episodes: ``(params, rng) ->
reached_at [episodes, milestones]``.
"""

from collections.abc import Iterable

import jax
import numpy as np

from codesharp.config import RunConfig
from codesharp.evaluation.benchmarks import Benchmark
from codesharp.evaluation.scoring import BenchmarkResult, score_episodes
from codesharp.sharp.certified import CertifiedSkill, compile_certified
from codesharp.sharp.wrapper import SharpEnv
from codesharp_learner.evaluator import AgentSnapshot
from codesharp_learner.fixed_target import make_benchmark


def solver_index(indices: Iterable[int], base: int = 500) -> int:
    """The ``BenchmarkSolver``'s index: ``base`` (the paper's 500), or the next multiple of
    it above every archive index, so it never collides with a skill."""
    top = max(indices, default=-1)
    return base * (top // base + 1) if top >= base else base


def min_health(config: RunConfig) -> float:
    """The health floor during evaluation (see ``EvalConfig.health_floor``)."""
    return config.env.min_health if config.evaluation.health_floor else 0.0


def benchmark_program(
    config: RunConfig,
    key: str,
    skills: tuple[CertifiedSkill, ...],
    goals: np.ndarray,
    solver: CertifiedSkill,
    solver_goal: np.ndarray,
    benchmark: Benchmark,
    episodes: int,
    max_steps: int,
):
    """The jitted evaluation of ``benchmark`` with ``solver`` (certified, at an index no
    skill has) over an agent trained on ``skills``: (params, rng) -> reached_at."""
    if any(s.index == solver.index for s in skills):
        raise ValueError(f"the solver's index {solver.index} is taken by an archive skill")
    all_goals = np.concatenate([np.asarray(goals, np.float32), np.asarray(solver_goal, np.float32).reshape(1, -1)])
    return _targeted(config, key, tuple(skills) + (solver,), all_goals, solver.index, benchmark, episodes, max_steps)


def _targeted(
    config: RunConfig,
    key: str,
    skills: tuple[CertifiedSkill, ...],
    goals: np.ndarray,
    target: int,
    benchmark: Benchmark,
    episodes: int,
    max_steps: int,
):
    """``benchmark``'s evaluation with the skill of archive index ``target`` (one of
    ``skills``) as every episode's fixed top-level target: (params, rng) -> reached_at."""
    program = compile_certified(skills, key, episodes)
    env = SharpEnv(program, config.env)
    run = make_benchmark(
        config.network, env, np.asarray(goals, np.float32), benchmark, episodes, max_steps, min_health(config)
    )
    position = program.position(target)
    return jax.jit(lambda params, rng: run(params, rng, position))


def _scored(program, agent: AgentSnapshot, benchmark: Benchmark, seed: int, max_steps: int) -> BenchmarkResult:
    reached = np.asarray(program(agent.params, jax.random.PRNGKey(seed)))
    return score_episodes(benchmark.name, benchmark.milestone_names, reached, max_steps)


def run_benchmark(
    config: RunConfig,
    key: str,
    agent: AgentSnapshot,
    solver: CertifiedSkill,
    solver_goal: np.ndarray,
    benchmark: Benchmark,
    seed: int,
    episodes: int | None = None,
    max_steps: int | None = None,
) -> BenchmarkResult:
    """Evaluate ``agent`` on ``benchmark`` (the worlds of ``seed``) and score it."""
    episodes = episodes or config.evaluation.episodes
    max_steps = max_steps or config.evaluation.max_steps
    program = benchmark_program(
        config, key, agent.skills, agent.goals, solver, solver_goal, benchmark, episodes, max_steps
    )
    return _scored(program, agent, benchmark, seed, max_steps)


def run_baseline_benchmark(
    config: RunConfig,
    key: str,
    agent: AgentSnapshot,
    benchmark: Benchmark,
    seed: int,
    episodes: int | None = None,
    max_steps: int | None = None,
) -> BenchmarkResult:
    """Evaluate a baseline ``agent`` (its archive: the one goal of
    :mod:`codesharp.sharp.rewards`) on ``benchmark``: it acts on its own, with its goal as
    the fixed target, on the same worlds, episodes, horizon and health floor as a
    CODE-SHARP agent with its solver."""
    if len(agent.skills) != 1:
        raise ValueError(f"a baseline agent has one goal, this one {len(agent.skills)} skills")
    episodes = episodes or config.evaluation.episodes
    max_steps = max_steps or config.evaluation.max_steps
    program = _targeted(config, key, agent.skills, agent.goals, agent.skills[0].index, benchmark, episodes, max_steps)
    return _scored(program, agent, benchmark, seed, max_steps)
