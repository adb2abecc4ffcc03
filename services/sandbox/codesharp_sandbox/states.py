"""The batch of real Craftax transitions every sandbox check runs skill code on.

Generated once per machine by trusted code (``python -m codesharp_sandbox.states PATH``,
with the persistent compile cache) and stored as plain arrays in ``.npz`` (no pickle).
Rows ``0..RESETS-1`` are reset states paired with themselves (``prev == cur``), used to
warn when a success condition already holds at reset; the other rows are consecutive
states ``(s_t, s_{t+1})`` after random play from different seeds.
"""

import dataclasses
import os
import subprocess
import sys
import typing

import numpy as np

RESETS = 4
STEPPED = 4
RANDOM_STEPS = 24
FORMAT = 2
DEFAULT_DIR = os.path.join(os.path.expanduser("~"), ".cache", "codesharp", "sandbox")


def default_path() -> str:
    return os.path.join(DEFAULT_DIR, f"states-v{FORMAT}.npz")


def generate(path: str) -> None:
    """Run Craftax and write the batch to ``path`` (atomically)."""
    import jax
    import jax.numpy as jnp
    from craftax.craftax.game_logic import craftax_step
    from craftax.craftax_env import make_craftax_env_from_name

    from codesharp.jax_cache import enable_persistent_cache
    from codesharp.sharp.wrapper import ENV_NAME

    enable_persistent_cache()
    env = make_craftax_env_from_name(ENV_NAME, auto_reset=False)
    params, static = env.default_params, env.static_env_params
    count = RESETS + STEPPED
    keys = jax.random.split(jax.random.PRNGKey(20261214), count)
    resets = jax.jit(jax.vmap(lambda k: env.reset_env(k, params)[1]))(keys)

    def play(key, state):
        def one(carry, key):
            prev, _ = carry
            action_key, step_key = jax.random.split(key)
            action = jax.random.randint(action_key, (), 0, env.action_space(params).n)
            cur = craftax_step(step_key, prev, action, params, static)[0]
            return (cur, prev), None

        (cur, prev), _ = jax.lax.scan(one, (state, state), jax.random.split(key, RANDOM_STEPS))
        return prev, cur

    prev, cur = jax.jit(jax.vmap(play))(keys, resets)
    pick = lambda a, b: jnp.concatenate([a[:RESETS], b[RESETS:]])  # noqa: E731
    prev = jax.tree.map(pick, resets, prev)
    cur = jax.tree.map(pick, resets, cur)
    arrays = {f"prev:{jax.tree_util.keystr(path)}": np.asarray(leaf) for path, leaf in jax.tree_util.tree_leaves_with_path(prev)}
    arrays.update({f"cur:{jax.tree_util.keystr(path)}": np.asarray(leaf) for path, leaf in jax.tree_util.tree_leaves_with_path(cur)})
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    partial = f"{path}.{os.getpid()}.tmp.npz"
    np.savez(partial, **arrays)
    os.chmod(partial, 0o644)
    os.replace(partial, path)


def ensure(path: str | None = None, timeout_s: float = 600) -> str:
    """The path of the batch, generating it first (in a separate process) if missing."""
    path = path or default_path()
    if not os.path.exists(path):
        subprocess.run([sys.executable, "-m", "codesharp_sandbox.states", path], check=True, timeout=timeout_s)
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


def load(path: str):
    """(prev, cur, resets): batched ``EnvState``s rebuilt from the arrays at ``path``."""
    from craftax.craftax.craftax_state import EnvState

    with np.load(path, allow_pickle=False) as data:
        arrays = dict(data.items())
    try:
        return _rebuild(EnvState, arrays, "prev:"), _rebuild(EnvState, arrays, "cur:"), RESETS
    except KeyError as missing:
        raise ValueError(f"{path} does not match this Craftax version (no {missing}); delete it to regenerate") from None


if __name__ == "__main__":
    generate(sys.argv[1])
