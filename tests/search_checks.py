"""Checks several search tests share."""

from pathlib import Path

import jax
import numpy as np

from mjx_attack import job
from mjx_attack.search import Budget, SearchMethod


def assert_resumes_identically(method: SearchMethod, objective, key: jax.Array, folder: Path, *,
                               generations: int, chunk: int) -> None:
  """A checkpointed search stopped after its first chunk and resumed ends exactly as the uninterrupted one: the
  best δ, the history and every leaf of the final state, bit for bit."""
  identity, budget = {"method": method.name}, Budget(max_generations=generations)
  whole = job.checkpointed_search(method, objective, key, budget, chunk=chunk, folder=folder / "whole",
                                  identity=identity)
  chunks = []
  first = job.checkpointed_search(method, objective, key, budget, chunk=chunk, folder=folder / "cut",
                                  identity=identity, should_stop=lambda: bool(chunks),
                                  on_chunk=lambda snapshot: chunks.append(snapshot["generation"]))
  assert first.stopped_by == "interrupted" and len(first.history["generation"]) == chunk
  resumed = job.checkpointed_search(method, objective, key, budget, chunk=chunk, folder=folder / "cut",
                                    identity=identity, resume=True)
  np.testing.assert_array_equal(resumed.best_params, whole.best_params)
  np.testing.assert_array_equal(resumed.history["best_fitness"], whole.history["best_fitness"])
  for a, b in zip(jax.tree.leaves(resumed.state), jax.tree.leaves(whole.state), strict=True):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
