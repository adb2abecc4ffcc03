"""Orbax checkpoints of the whole learner state.

A checkpoint holds the ``TrainState`` (parameters, optimiser state, Transformer-XL memory,
environment and episode state, success-rate counts, RNG key and update count) and a JSON
record of what is needed to rebuild its shapes: the archive it was trained on (each
skill's index, name, version, code and certificate) and the goal embeddings. Restoring
therefore needs nothing but the directory. Saves are synchronous and atomic (orbax
writes to a temporary directory and renames it), so a process killed mid-save leaves the
previous checkpoint intact.
"""

import json
import os
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from orbax.checkpoint.checkpoint_managers import preservation_policy

KEPT_FILE = "kept.json"
"""In the checkpoints' directory: the steps kept beyond the last ``keep`` (a JSON list)."""


class _Kept(preservation_policy.PreservationPolicy):
    """Preserves the steps listed in ``path`` (read at each decision, so every process
    that saves into the directory honours what earlier ones kept)."""

    def __init__(self, path: Path):
        self.path = path

    def should_preserve(self, checkpoints, *, context) -> list[bool]:
        kept = set(read_kept(self.path))
        return [c.step in kept for c in checkpoints]


def read_kept(path: Path) -> list[int]:
    return json.loads(path.read_text()) if path.exists() else []


class Checkpoints:
    """Numbered checkpoints (by update count) under ``directory``: the last ``keep`` ones,
    and those saved with ``keep=True`` (listed in :data:`KEPT_FILE`)."""

    def __init__(self, directory: str | Path, keep: int = 3):
        self.directory = Path(directory).absolute()
        self.directory.mkdir(parents=True, exist_ok=True)
        self.kept_path = self.directory / KEPT_FILE
        policy = preservation_policy.AnyPreservationPolicy([preservation_policy.LatestN(keep), _Kept(self.kept_path)])
        options = ocp.CheckpointManagerOptions(
            preservation_policy=policy, enable_async_checkpointing=False, create=True
        )
        self.manager = ocp.CheckpointManager(self.directory, options=options, item_names=("state", "meta"))

    def latest(self) -> int | None:
        return self.manager.latest_step()

    def steps(self) -> list[int]:
        return sorted(self.manager.all_steps())

    def kept(self) -> list[int]:
        """The steps kept beyond the last ``keep``."""
        return read_kept(self.kept_path)

    def save(self, step: int, state: Any, meta: dict[str, Any], keep: bool = False) -> Path:
        """Write checkpoint ``step`` (replacing one of the same step) and return its path;
        ``keep``: never delete it to make room for later ones."""
        if keep and step not in self.kept():
            partial = self.kept_path.with_suffix(".partial")
            partial.write_text(json.dumps(sorted([*self.kept(), step])))
            os.replace(partial, self.kept_path)  # a process killed mid-write leaves the list as it was
        if step in self.manager.all_steps():
            self.manager.delete(step)
        self.manager.save(
            step, args=ocp.args.Composite(state=ocp.args.StandardSave(state), meta=ocp.args.JsonSave(meta))
        )
        self.manager.wait_until_finished()
        return self.directory / str(step)

    def meta(self, step: int) -> dict[str, Any]:
        return dict(self.manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore())).meta)

    def restore(self, step: int, like: Any) -> Any:
        """The state saved at ``step``, with the structure, shapes and dtypes of ``like``.
        A checkpoint written before ``like`` gained a field (a reward state that a
        CODE-SHARP run does not have, an array of :data:`ADDED_LEAVES`) is read array by
        array, by name."""
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, like)
        try:
            return self.manager.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract))).state
        except ValueError as mismatch:
            saved = self.manager.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore())).state
            try:
                return by_path(saved, abstract)
            except (KeyError, IndexError, TypeError, ValueError):
                raise mismatch from None

    def close(self) -> None:
        self.manager.close()


# Arrays a checkpoint written before they existed does not hold, and the value they take
# when it is restored: an attempt under way is not counted as begun with its success unmet.
ADDED_LEAVES = {"start_held": True}


def by_path(saved: Any, abstract: Any) -> Any:
    """``abstract``'s structure with each array taken from ``saved`` (nested dicts and
    lists, as orbax reads a checkpoint without a target) at the same path, or filled as
    :data:`ADDED_LEAVES` says when ``saved`` predates it; an array of another shape, or
    any other one not in ``saved``, is an error."""
    paths, tree = jax.tree_util.tree_flatten_with_path(abstract)
    leaves = []
    for path, like in paths:
        names = [getattr(key, "name", getattr(key, "key", getattr(key, "idx", None))) for key in path]
        try:
            value = saved
            for name in names:
                value = value[name if not isinstance(value, dict) or name in value else str(name)]
        except KeyError:
            if names[-1] not in ADDED_LEAVES:
                raise
            value = np.full(like.shape, ADDED_LEAVES[names[-1]], like.dtype)
        if tuple(value.shape) != tuple(like.shape):
            raise ValueError(f"{jax.tree_util.keystr(path)}: saved shape {value.shape}, expected {like.shape}")
        leaves.append(jnp.asarray(value, like.dtype))
    return jax.tree.unflatten(tree, leaves)
