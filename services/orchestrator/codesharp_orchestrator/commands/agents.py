"""The baseline agents a run directory can hold (paper §3.2): the configuration each trains
or plays under, read from its run.json, and a ReAct run played, which ``codesharp baseline
react`` starts and ``codesharp eval`` replays (the FM's answers come from the run's cache).
"""

import time
from typing import Any

from codesharp.clients.archive import AsyncArchiveClient
from codesharp.config import ConfigError, RunConfig, load_config
from codesharp.jax_cache import enable_persistent_cache
from codesharp.run_settings import RunSettings
from codesharp.schemas.archive import RunCreate, RunStatus
from codesharp.schemas.evaluations import CRAFTAX_REWARDS, TASK_EXPERT
from codesharp_orchestrator.commands.rundir import served_archive


def reward_of(agent: str) -> str:
    """The ``env.reward`` a baseline agent trains on."""
    if agent == CRAFTAX_REWARDS:
        return "craftax"
    if agent.startswith(TASK_EXPERT):
        return f"milestones:{agent[len(TASK_EXPERT) :]}"
    raise ConfigError(f"{agent!r} is not a trained baseline ({CRAFTAX_REWARDS} or {TASK_EXPERT}<benchmark>)")


def agent_config(settings: RunSettings, evaluation: dict[str, Any] | None = None) -> RunConfig:
    """A baseline run's configuration: its preset and config file, its reward source, the
    learning rate decaying over its own steps (and ``evaluation`` overrides)."""
    base = load_config(settings.preset, settings.config_file)
    overrides: dict[str, Any] = {
        "env": {"reward": reward_of(settings.agent)},
        "ppo": {"total_updates": base.updates_for_steps(settings.steps)},
    }
    if evaluation:
        overrides["evaluation"] = evaluation
    return load_config(settings.preset, settings.config_file, overrides)


def react_config(settings: RunSettings, episodes: int | None = None, max_steps: int | None = None) -> RunConfig:
    """A ReAct run's configuration: its preset, with the episodes and step budget it plays."""
    return load_config(
        settings.preset,
        settings.config_file,
        {"evaluation": {"episodes": episodes or settings.episodes, "max_steps": max_steps or settings.max_steps}},
    )


def play_react(settings: RunSettings, config: RunConfig, benchmarks, seed: int, as_json: bool) -> dict[str, Any]:
    """Serve the run's archive, record the run and play the benchmarks (progress printed
    unless ``as_json``); the summary. A ConfigError when the archive cannot start."""
    import asyncio

    # deferred: JAX, Flax and Craftax load only when the ReAct baseline runs
    from codesharp_orchestrator import react

    enable_persistent_cache()
    run_dir = settings.path

    async def play(url: str) -> dict[str, Any]:
        async with AsyncArchiveClient(url, settings.token, **config.loop.archive_client()) as client:
            run = await client.create_run(
                RunCreate(
                    client_key=f"run/{run_dir.name}/{time.time_ns()}",
                    name=settings.agent,
                    config={
                        "agent": settings.agent,
                        "fm": settings.fm.model_dump(),
                        "token_budget": settings.token_budget,
                    },
                )
            )
            out = await react.evaluate(
                settings, config, benchmarks, seed, client, run.id, settings.token_budget, None if as_json else print
            )
            await client.update_run(run.id, RunStatus.completed)
            return out

    with served_archive(settings) as url:
        return asyncio.run(play(url))
