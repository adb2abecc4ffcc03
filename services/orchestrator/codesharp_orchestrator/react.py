"""The ReAct baseline (§3.2): a foundation model plays Craftax from a text rendering of what
the player sees, with a thought and one action per step (Yao et al.'s ReAct format).

It goes through an OpenAI-compatible server only (:class:`~codesharp.fm.client.ChatClient`:
timeouts, retries, the run's response cache, every call recorded), on the worlds a
benchmark evaluation uses (``evaluation.health_floor`` as well), for at most ``max_steps``
steps and ``token_budget`` tokens (prompt and answer, as the server counts them) per
episode. The observation is Craftax's own text rendering (``render_craftax_text``: every
visible cell, the inventory and the vitals) or, with ``render="compact"``, ours (each
visible thing's nearest offsets). An answer that names no valid action is a NOOP: one the
server cut at ``max_tokens`` (a thinking model that ran out of room) is counted as
truncated, any other as invalid, and the first few invalid ones are kept. Its milestones
are tracked in order as every agent's are (:mod:`codesharp.evaluation.scoring`).
"""

import asyncio
import re
from collections import deque
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from craftax.craftax.constants import OBS_DIM, Action, BlockType, ItemType
from craftax.craftax.renderer import render_craftax_text

from codesharp.evaluation.benchmarks import Benchmark, milestone_flags
from codesharp.evaluation.scoring import BenchmarkResult, advance, score_episodes, start_progress
from codesharp.fm.client import ChatClient, FMError, ResponseCache, RoleSettings, archive_recorder
from codesharp.fm.roles import render
from codesharp.run_settings import RunSettings
from codesharp.sharp.helpers import MeleeMobType, PassiveMobType, RangedMobType
from codesharp.sharp.wrapper import craftax_env
from codesharp_orchestrator.benchmark_evaluation import evaluation_record, summary, table

ROLE = "react"
HISTORY = 4
"""Earlier turns (observation and answer) each prompt repeats, besides the current one."""
NEAREST = 6
"""Offsets listed per visible thing (the nearest ones)."""
KEPT_INVALID = 5
"""Answers without a valid action kept per benchmark (all are counted)."""
LEVELS = (
    "Overworld",
    "Dungeon",
    "Gnomish Mines",
    "Sewers",
    "Vaults",
    "Troll Mines",
    "Fire Realm",
    "Ice Realm",
    "Boss Level",
)
FACING = {1: "left", 2: "right", 3: "up", 4: "down"}
ACTION_NAMES = tuple(a.name for a in Action)
_OFFSETS = {  # how each rendering places things, for the system prompt
    "craftax": "- The map lists each visible cell as `column, row: what is there`, offsets from you at 0, 0: "
    "a negative column is left, a negative row is up.",
    "compact": "- Offsets are (rows, columns) from you: a negative row is up, a negative column is left.",
}
_ACTION = re.compile(r"action\s*:\s*\**\s*([A-Za-z_ ]+)", re.IGNORECASE)


def parse_action(answer: str) -> int | None:
    """The action the answer's last ``Action:`` line names (None: no valid one)."""
    found = _ACTION.findall(answer)
    if not found:
        return None
    name = found[-1].strip().upper().replace(" ", "_")
    return Action[name].value if name in ACTION_NAMES else None


def _mob_names(state, level: int) -> dict[tuple[int, int], str]:
    names = {}
    for mobs, kinds in (
        (state.melee_mobs, MeleeMobType),
        (state.passive_mobs, PassiveMobType),
        (state.ranged_mobs, RangedMobType),
    ):
        for position, alive, kind in zip(
            np.asarray(mobs.position[level]), np.asarray(mobs.mask[level]), np.asarray(mobs.type_id[level]), strict=True
        ):
            if alive:
                names[tuple(int(x) for x in position)] = kinds(int(kind)).name.lower().replace("_", " ")
    return names


def describe(state) -> str:
    """What the player sees, in words: the level, vitals, inventory and the visible area
    (what is at each offset, grouped by thing; unlit cells as darkness)."""
    state = jax.device_get(state)
    level, (row, col) = int(state.player_level), (int(x) for x in state.player_position)
    blocks, items = np.asarray(state.map[level]), np.asarray(state.item_map[level])
    light = np.asarray(state.light_map[level])
    mobs = _mob_names(state, level)
    seen: dict[str, list[str]] = {}
    half_rows, half_cols = OBS_DIM[0] // 2, OBS_DIM[1] // 2
    for d_row in range(-half_rows, half_rows + 1):
        for d_col in range(-half_cols, half_cols + 1):
            r, c = row + d_row, col + d_col
            if (d_row, d_col) == (0, 0) or not (0 <= r < blocks.shape[0] and 0 <= c < blocks.shape[1]):
                continue
            things = ["darkness"] if light[r, c] < 0.05 else [BlockType(int(blocks[r, c])).name.lower()]
            if light[r, c] >= 0.05 and items[r, c] != ItemType.NONE.value:
                things.append(ItemType(int(items[r, c])).name.lower())
            if light[r, c] >= 0.05 and (r, c) in mobs:
                things.append(mobs[(r, c)])
            for thing in things:
                seen.setdefault(thing, []).append((d_row, d_col))
    inventory = state.inventory
    owned = {
        name: int(getattr(inventory, name))
        for name in (
            "wood",
            "stone",
            "coal",
            "iron",
            "diamond",
            "sapphire",
            "ruby",
            "sapling",
            "torches",
            "arrows",
            "books",
        )
    }
    owned.update(pickaxe=int(inventory.pickaxe), sword=int(inventory.sword), bow=int(inventory.bow))
    owned.update({f"potion {i}": int(n) for i, n in enumerate(np.asarray(inventory.potions)) if n})
    armour = [int(a) for a in np.asarray(inventory.armour)]
    facing = FACING.get(int(state.player_direction), "?")
    lines = [
        f"Level: {LEVELS[level] if level < len(LEVELS) else level}; you face {facing}.",
        "Vitals: "
        + ", ".join(
            f"{name} {float(getattr(state, attr)):.0f}"
            for name, attr in (
                ("health", "player_health"),
                ("food", "player_food"),
                ("drink", "player_drink"),
                ("energy", "player_energy"),
                ("mana", "player_mana"),
            )
        ),
        "Inventory: "
        + (", ".join(f"{k} {v}" for k, v in owned.items() if v) or "nothing")
        + (f"; armour {armour}" if any(armour) else ""),
        *([f"Monsters killed on this level: {int(np.asarray(state.monsters_killed)[level])}."] if level else []),
        "You see (offsets, nearest first):",
        *(f"- {thing}: {_cells(cells)}" for thing, cells in sorted(seen.items(), key=lambda kv: len(kv[1]))),
    ]
    return "\n".join(lines)


def _cells(cells: list[tuple[int, int]]) -> str:
    """The nearest :data:`NEAREST` offsets of a thing (and how many more there are)."""
    nearest = sorted(cells, key=lambda rc: (abs(rc[0]) + abs(rc[1]), rc))
    shown = " ".join(f"({r},{c})" for r, c in nearest[:NEAREST])
    return shown + (f" and {len(cells) - NEAREST} more" if len(cells) > NEAREST else "")


def observe(state, rendering: str) -> str:
    """What the player sees as text: ``craftax`` (Craftax's own renderer) or ``compact``."""
    if rendering == "compact":
        return describe(state)
    return render_craftax_text(jax.device_get(state)).rstrip("\n")


def system_prompt(benchmark: Benchmark, rendering: str = "craftax") -> str:
    """The ReAct agent's system prompt for ``benchmark``: its milestones, the action names,
    and how the observation (``rendering``: craftax or compact) places cells."""
    return render(
        "react.txt", benchmark=benchmark.planner_text(), actions=", ".join(ACTION_NAMES), offsets=_OFFSETS[rendering]
    )


@dataclass
class EpisodeLog:
    reached_at: list[int]
    steps: int = 0
    tokens: int = 0
    invalid: int = 0
    """Answers that named no valid action (NOOPs), truncated ones apart."""
    truncated: int = 0
    """Answers the server cut at ``max_tokens`` before they named an action (NOOPs too)."""
    invalid_answers: list[str] = field(default_factory=list)
    stopped: str = "steps"
    """Why it ended: ``steps`` (the step budget), ``tokens`` (the token budget) or ``fm`` (no answer)."""


@cache
def _game(min_health: float):
    """(reset(key), step(key, state, action)) of Craftax, jitted, with the health floor."""
    env = craftax_env()

    def reset(key):
        return env.reset_env(key, env.default_params)[1]

    def step(key, state, action):
        from craftax.craftax.game_logic import craftax_step

        following = craftax_step(key, state, action, env.default_params, env.static_env_params)[0]
        if min_health > 0:
            return following.replace(player_health=jnp.maximum(following.player_health, min_health))
        return jax.tree.map(lambda new, old: jnp.where(state.player_health > 0, new, old), following, state)

    return jax.jit(reset), jax.jit(step)


@dataclass
class ReactAgent:
    """Plays one benchmark's episodes through ``client`` (a ChatClient)."""

    client: Any
    min_health: float
    max_steps: int
    token_budget: int
    rendering: str = "craftax"

    async def episode(self, benchmark: Benchmark, world, key, slot: str) -> EpisodeLog:
        """Play one episode of ``benchmark`` from ``world`` (``key``: the environment's
        randomness), one FM call per step recorded under ``slot``; when each milestone
        was reached and how the answers went."""
        reset, step = _game(self.min_health)
        flags_of = jax.jit(milestone_flags(benchmark))
        progress = start_progress(1, len(benchmark.milestones))
        log = EpisodeLog(reached_at=[-1] * len(benchmark.milestones))
        state, history = world, deque(maxlen=2 * HISTORY)
        system = {"role": "system", "content": system_prompt(benchmark, self.rendering)}
        for t in range(1, self.max_steps + 1):
            observation = {"role": "user", "content": f"Step {t}.\n{observe(state, self.rendering)}"}
            try:
                answer = await self.client.complete(ROLE, [system, *history, observation], slot=f"{slot}/{t}")
            except FMError as error:
                log.stopped = f"fm: {error}"[:300]
                break
            log.tokens += answer.tokens_in + answer.tokens_out
            action = parse_action(answer.content)
            if action is None and answer.finish_reason == "length":
                log.truncated += 1
            elif action is None:
                log.invalid += 1
                log.invalid_answers.append(answer.content[-300:].replace("\x00", ""))
            action = Action.NOOP.value if action is None else action
            following = step(jax.random.fold_in(key, t), state, jnp.int32(action))
            flags = jnp.asarray(flags_of(state, following))[None]
            progress = advance(progress, flags, benchmark.latches, jnp.int32(t))
            state, log.steps = following, t
            history.extend([observation, {"role": "assistant", "content": answer.content}])
            if log.tokens >= self.token_budget:
                log.stopped = "tokens"
                break
        log.reached_at = [int(x) for x in np.asarray(progress.reached_at)[0]]
        return log

    async def benchmark(
        self, benchmark: Benchmark, seed: int, episodes: int, slot: str
    ) -> tuple[BenchmarkResult, dict]:
        """The benchmark's episodes on the evaluation's worlds of ``seed`` (all at once);
        its result and the ReAct figures (tokens, invalid answers, why episodes ended)."""
        reset, _ = _game(self.min_health)
        world_key, run_key = jax.random.split(jax.random.PRNGKey(seed))
        worlds = [reset(key) for key in jax.random.split(world_key, episodes)]
        logs = await asyncio.gather(
            *(
                self.episode(benchmark, world, jax.random.fold_in(run_key, e), f"{slot}/{e}")
                for e, world in enumerate(worlds)
            )
        )
        result = score_episodes(
            benchmark.name, benchmark.milestone_names, np.array([log.reached_at for log in logs]), self.max_steps
        )
        stats = {
            "steps": [log.steps for log in logs],
            "tokens": [log.tokens for log in logs],
            "invalid_actions": [log.invalid for log in logs],
            "truncated_answers": [log.truncated for log in logs],
            "stopped": [log.stopped for log in logs],
            "invalid_answers": [a for log in logs for a in log.invalid_answers][:KEPT_INVALID],
            "token_budget": self.token_budget,
            "render": self.rendering,
        }
        return result, stats


async def evaluate(
    settings: RunSettings,
    config,
    benchmarks: list[Benchmark],
    seed: int,
    archive,
    run_id,
    token_budget: int,
    show=None,
) -> dict[str, Any]:
    """Play ``benchmarks`` with the run's FM (``settings.fm``: an OpenAI-compatible
    server), write an evaluation record each (``show``: called with each one's table), and
    return the summary (``codesharp eval``'s JSON, with each benchmark's ReAct figures)."""

    # deferred: JAX, Flax and Craftax load only when the baseline runs
    from codesharp_learner.benchmark_episodes import min_health

    fm, run_dir = settings.fm, settings.path
    agent_name = f"react:{fm.model}"
    role = RoleSettings(  # a run recorded before --max-tokens and --render replays as it played
        base_url=fm.base_url, model=fm.model, temperature=0.6, max_tokens=fm.max_tokens or 1024
    )
    rendering = settings.render or "compact"
    async with ChatClient(
        {"default": role}, cache=ResponseCache(str(run_dir / "fm-cache.sqlite")), recorder=archive_recorder(archive)
    ) as client:
        agent = ReactAgent(client, min_health(config), config.evaluation.max_steps, token_budget, rendering)
        results, figures = {}, {}
        for benchmark in benchmarks:
            result, stats = await agent.benchmark(
                benchmark, seed, config.evaluation.episodes, f"react/{benchmark.name}"
            )
            results[benchmark.name], figures[benchmark.name] = result, stats
            record = evaluation_record(
                None,
                result,
                checkpoint_step=0,
                env_step=0,
                seed=seed,
                health_floor=min_health(config),
                skills=0,
                run_id=run_id,
                agent=agent_name,
                client_key=f"eval/{run_dir.name}/react/{benchmark.name}/{benchmark.digest}/{seed}/{result.episodes}/"
                f"{result.max_steps}/{token_budget}/{fm.model}/{rendering}/{role.max_tokens}",
            )
            await archive.create_evaluation(
                record.model_copy(update={"planner": {"backend": ROLE, "model": fm.model, **stats}})
            )
            if show is not None:
                show(table(result))
    out = summary(results, None, agent_name)
    for name, stats in figures.items():
        out["benchmarks"][name]["react"] = stats
    return out
