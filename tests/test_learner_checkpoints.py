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
