"""Proof that the learner learns: the demo preset trained on MineWood (via FindTree) on
this CPU, against the same policy untrained, on the same seeded worlds."""

import numpy as np
import pytest

from learner_setup import KEY, certified

pytestmark = pytest.mark.slow


def test_demo_preset_learns_to_mine_wood(tmp_path):
    from codesharp.config import load_config
    from codesharp_learner.learner import Learner

    config = load_config("demo", overrides={"learner": {"tensorboard": False}})
    learner = Learner(config, tmp_path, KEY, seed=0)
    learner.set_archive(certified("FindTree", "MineWood"), np.eye(2, 384, dtype=np.float32))
    wood = learner.skills[1]
    untrained = learner.zero_shot(wood, seed=123, episodes=128, max_steps=60)
    learner.train(100)  # 100 updates x 64 envs x 32 steps = 204,800 steps
    trained = learner.zero_shot(wood, seed=123, episodes=128, max_steps=60)
    learner.close()
    print(f"MineWood zero-shot: untrained {untrained.as_dict()}, trained {trained.as_dict()}")
    assert trained.low > untrained.high, (untrained, trained)  # 95 % intervals apart
    assert trained.rate >= untrained.rate + 0.25
