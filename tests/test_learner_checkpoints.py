"""Checkpoint retention: the last ``keep`` checkpoints, and those of evaluation iterations."""

import numpy as np

from codesharp.config import EvalConfig
from codesharp_learner.checkpoint import Checkpoints


def _save(checkpoints: Checkpoints, step: int, keep: bool = False) -> None:
    checkpoints.save(step, {"w": np.full(3, step, np.float32)}, {"step": step}, keep=keep)


def test_kept_checkpoints_outlive_the_last_n_across_processes(tmp_path):
    first = Checkpoints(tmp_path / "checkpoints", keep=2)
    for step in range(1, 7):
        _save(first, step, keep=step in (2, 4))
    assert first.steps() == [2, 4, 5, 6] and first.kept() == [2, 4]
    first.close()
    again = Checkpoints(tmp_path / "checkpoints", keep=2)  # a resumed run's learner
    for step in (7, 8):
        _save(again, step)
    _save(again, 8, keep=True)  # saved again at the end of an evaluation iteration (a replayed epoch)
    _save(again, 8, keep=True)
    _save(again, 9)
    _save(again, 10)
    assert again.steps() == [2, 4, 8, 9, 10] and again.kept() == [2, 4, 8] and again.latest() == 10
    assert again.restore(2, {"w": np.zeros(3, np.float32)})["w"].tolist() == [2.0] * 3
    again.close()


def test_the_evaluation_iterations_are_the_kept_ones():
    assert [t for t in range(1, 31) if EvalConfig(eval_every=10).evaluates(t)] == [10, 20, 30]
    assert not any(EvalConfig(eval_every=0).evaluates(t) for t in range(1, 31))


def test_a_checkpoint_from_before_a_field_without_arrays_still_restores(tmp_path):
    """A CODE-SHARP run's checkpoint written before ``SharpEnvState.reward_state`` existed
    (a baseline's reward state; None, no arrays, for the archive's rewards)."""
    from typing import Any, NamedTuple

    import flax.struct
    import pytest

    class Before(flax.struct.PyTreeNode):
        weights: Any
        optimiser: Any

    class After(flax.struct.PyTreeNode):
        weights: Any
        optimiser: Any
        reward_state: Any = None

    class Moments(NamedTuple):
        mu: Any
        count: Any

    checkpoints = Checkpoints(tmp_path / "checkpoints")
    saved = Before(
        {"dense": np.arange(6, dtype=np.float32).reshape(2, 3)}, (Moments(np.ones(3, np.float32), np.int32(7)), ())
    )
    checkpoints.save(5, saved, {})
    like = After({"dense": np.zeros((2, 3), np.float32)}, (Moments(np.zeros(3, np.float32), np.int32(0)), ()))
    restored = checkpoints.restore(5, like)
    assert isinstance(restored, After) and restored.reward_state is None
    assert np.asarray(restored.weights["dense"]).tolist() == [[0, 1, 2], [3, 4, 5]]
    assert int(restored.optimiser[0].count) == 7 and isinstance(restored.optimiser[0], Moments)
    grown = After({"dense": np.zeros((2, 4), np.float32)}, like.optimiser)
    with pytest.raises(ValueError):  # another shape: not the same state
        checkpoints.restore(5, grown)
    checkpoints.close()


def test_a_checkpoint_from_before_an_added_array_restores_with_its_stated_value(tmp_path):
    """``SharpEnvState.start_held`` came after checkpoints of running runs: restored, every
    attempt under way counts as begun with its success held (not counted as farming
    evidence); an array not named in ADDED_LEAVES stays an error."""
    from typing import Any

    import flax.struct
    import pytest

    class Before(flax.struct.PyTreeNode):
        target: Any

    class After(flax.struct.PyTreeNode):
        target: Any
        start_held: Any

    class Other(flax.struct.PyTreeNode):
        target: Any
        something_new: Any

    checkpoints = Checkpoints(tmp_path / "checkpoints")
    checkpoints.save(3, Before(np.arange(4, dtype=np.int32)), {})
    restored = checkpoints.restore(3, After(np.zeros(4, np.int32), np.zeros(4, bool)))
    assert np.asarray(restored.target).tolist() == [0, 1, 2, 3] and np.asarray(restored.start_held).all()
    with pytest.raises(ValueError):
        checkpoints.restore(3, Other(np.zeros(4, np.int32), np.zeros(4, bool)))
    checkpoints.close()
