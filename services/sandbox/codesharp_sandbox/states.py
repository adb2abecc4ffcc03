"""The batch of real Craftax transitions every sandbox check runs skill code on.

Stored as plain arrays in a compressed ``.npz`` (no pickle). The package ships the batch
(``data/``, 0.3 MB), made by a trusted build step, ``python -m codesharp_sandbox.states
--package``, for the pinned Craftax, so a fresh machine checks its first skill at once;
with another Craftax version the batch is generated once per machine instead
(``python -m codesharp_sandbox.states PATH``, with the persistent compile cache).
Rows ``0..RESETS-1`` are reset states paired with themselves (``prev == cur``), used to
warn when a success condition already holds at reset; the other rows are consecutive
states ``(s_t, s_{t+1})``: after short random play from different seeds, after long play
(late timesteps), and played states moved to the deeper levels, at the lowest health,
food, drink and energy, and with a full inventory, so a skill is run where an agent will
take it, not only next to its spawn point.
"""

import dataclasses
import os
import subprocess
import sys
import time
import typing

import numpy as np

from codesharp.jax_cache import enable_persistent_cache

RESETS = 4
STEPPED = 4
RANDOM_STEPS = 24
LATE = 2
LATE_STEPS = 512
FORMAT = 3
DEFAULT_DIR = os.path.join(os.path.expanduser("~"), ".cache", "codesharp", "sandbox")
PACKAGED = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", f"states-v{FORMAT}.npz")
VERSION_KEY = "meta:craftax"


def default_path() -> str:
    return os.path.join(DEFAULT_DIR, f"states-v{FORMAT}.npz")


def craftax_version() -> str:
    from importlib.metadata import version

    return version("craftax")


def made_for(path: str) -> str | None:
    """The Craftax version the batch at ``path`` was generated with (None: unknown)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return str(data[VERSION_KEY]) if VERSION_KEY in data.files else None
    except (OSError, ValueError):
        return None


def generate(path: str) -> None:
    """Run Craftax and write the batch to ``path`` (atomically)."""
    import jax
    import jax.numpy as jnp
    from craftax.craftax.game_logic import craftax_step
    from craftax.craftax_env import make_craftax_env_from_name

    # deferred: with Craftax, only when states are generated
    from codesharp.sharp.wrapper import ENV_NAME

    enable_persistent_cache()
    env = make_craftax_env_from_name(ENV_NAME, auto_reset=False)
    params, static = env.default_params, env.static_env_params
    count = RESETS + STEPPED
    keys = jax.random.split(jax.random.PRNGKey(20261214), count)
    resets = jax.jit(jax.vmap(lambda k: env.reset_env(k, params)[1]))(keys)

    def play_for(key, state, steps: int):
        def one(carry, key):
            prev, _ = carry
            action_key, step_key = jax.random.split(key)
            action = jax.random.randint(action_key, (), 0, env.action_space(params).n)
            cur = craftax_step(step_key, prev, action, params, static)[0]
            return (cur, prev), None

        (cur, prev), _ = jax.lax.scan(one, (state, state), jax.random.split(key, steps))
        return prev, cur

    def play(key, state):
        return play_for(key, state, RANDOM_STEPS)

    prev, cur = jax.jit(jax.vmap(play))(keys, resets)
    pick = lambda a, b: jnp.concatenate([a[:RESETS], b[RESETS:]])  # noqa: E731
    prev = jax.tree.map(pick, resets, prev)
    cur = jax.tree.map(pick, resets, cur)
    late_keys = jax.random.split(jax.random.PRNGKey(7), LATE)
    late = jax.jit(jax.vmap(lambda k, s: play_for(k, s, LATE_STEPS)))(
        late_keys, jax.tree.map(lambda x: x[:LATE], resets)
    )
    played = (jax.tree.map(lambda x: x[RESETS:], prev), jax.tree.map(lambda x: x[RESETS:], cur))
    varied = [late] + [
        tuple(edit(s) for s in played) for edit in (_on_level(1), _on_level(2), _exhausted, _full_inventory)
    ]
    prev = jax.tree.map(lambda *xs: jnp.concatenate(xs), prev, *(p for p, _ in varied))
    cur = jax.tree.map(lambda *xs: jnp.concatenate(xs), cur, *(c for _, c in varied))
    arrays = {
        f"prev:{jax.tree_util.keystr(path)}": np.asarray(leaf)
        for path, leaf in jax.tree_util.tree_leaves_with_path(prev)
    }
    arrays.update(
        {
            f"cur:{jax.tree_util.keystr(path)}": np.asarray(leaf)
            for path, leaf in jax.tree_util.tree_leaves_with_path(cur)
        }
    )
    arrays[VERSION_KEY] = np.asarray(craftax_version())
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    partial = f"{path}.{os.getpid()}.tmp.npz"
    np.savez_compressed(partial, **arrays)
    os.chmod(partial, 0o644)
    os.replace(partial, path)


def _on_level(level: int):
    """States moved to dungeon ``level`` (the worlds of every level are in the state)."""

    def move(states):
        return states.replace(player_level=states.player_level * 0 + level)

    return move


def _exhausted(states):
    """The lowest health the floor allows, and nothing to eat, drink or rest on."""
    zero = states.player_food * 0
    return states.replace(
        player_health=states.player_health * 0 + 1, player_food=zero, player_drink=zero, player_energy=zero
    )


def _full_inventory(states):
    """Every material at 9 and the best tools and armour."""
    levels = {"pickaxe": 4, "sword": 4, "bow": 1, "armour": 2}
    inventory = states.inventory
    full = {f.name: getattr(inventory, f.name) * 0 + levels.get(f.name, 9) for f in dataclasses.fields(inventory)}
    return states.replace(inventory=inventory.replace(**full))


def ensure(path: str | None = None, timeout_s: float = 600) -> str:
    """The path of the batch: ``path``, generated first (in a separate process) if missing;
    by default the packaged batch when it was made for this Craftax, else one generated
    once on this machine."""
    if path is None and made_for(PACKAGED) == craftax_version():
        return PACKAGED
    path = path or default_path()
    if not os.path.exists(path):
        print(
            f"codesharp sandbox: generating the batch of real Craftax states every check runs on, once per machine "
            f"(compiling Craftax takes a minute or more on a CPU): {path}",
            file=sys.stderr,
            flush=True,
        )
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "codesharp_sandbox.states", path], check=True, timeout=timeout_s)
        print(
            f"codesharp sandbox: state batch ready after {time.perf_counter() - started:.0f} s",
            file=sys.stderr,
            flush=True,
        )
    return path


def _rebuild(cls, data, prefix: str):
    """A ``cls`` dataclass (``EnvState`` and its nested ones) from arrays keyed by path."""
    hints = typing.get_type_hints(cls)
    values = {}
    for field in dataclasses.fields(cls):
        key, kind = f"{prefix}.{field.name}", hints.get(field.name)
        if dataclasses.is_dataclass(kind):
            values[field.name] = _rebuild(kind, data, key)
        elif key in data or field.default is dataclasses.MISSING:
            values[field.name] = data[key]
    return cls(**values)


def load(path):
    """(prev, cur, resets): batched ``EnvState``s rebuilt from the arrays at ``path`` (a
    path or an open binary file)."""
    from craftax.craftax.craftax_state import EnvState

    with np.load(path, allow_pickle=False) as data:
        arrays = dict(data.items())
    try:
        return _rebuild(EnvState, arrays, "prev:"), _rebuild(EnvState, arrays, "cur:"), RESETS
    except KeyError as missing:
        raise ValueError(
            f"{path} does not match this Craftax version (no {missing}); delete it to regenerate"
        ) from None


if __name__ == "__main__":  # python -m codesharp_sandbox.states PATH | --package
    generate(PACKAGED if sys.argv[1] == "--package" else sys.argv[1])
