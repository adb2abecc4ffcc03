"""Skill-name embeddings from the offline MiniLM package, stored in the archive."""

import numpy as np
import pytest

from codesharp_learner.embed import DIM, MODEL_NAME, SkillEmbedder, archive_embeddings

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def embedder():
    return SkillEmbedder()


def test_embeddings_are_normalised_and_meaningful(embedder):
    vectors = embedder.embed(["MineWood", "CollectWood", "KillZombie"])
    assert vectors.shape == (3, DIM) and vectors.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(vectors, axis=1), 1.0, atol=1e-5)
    assert vectors[0] @ vectors[1] > vectors[0] @ vectors[2]
    assert embedder.embed([]).shape == (0, DIM)


def test_embeddings_are_computed_once_and_stored_with_the_skill(embedder, client):
    from archive_data import add_seed

    add_seed(client)
    names = ["FindTree", "FindLake", "FindCow"]
    first = archive_embeddings(client, embedder, names)
    stored = {e.skill: e for e in client.list_embeddings()}
    assert set(stored) == set(names) and all(e.model == MODEL_NAME and e.dim == DIM for e in stored.values())
    again = archive_embeddings(client, None, names)  # no embedder needed: all stored
    np.testing.assert_allclose(first, again, atol=1e-6)
    np.testing.assert_allclose(first, embedder.embed(names), atol=1e-5)
