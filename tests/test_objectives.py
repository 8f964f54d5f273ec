"""The search driver knows nothing of robots: objectives carry their own sizes and auxiliary data.

Analytic objectives only (no physics); each test compiles a few small programs.
"""

import ast
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

import mjx_attack.search
from mjx_attack.search import Budget, make_method, objective_sizes, run_search

SEARCH_DIR = Path(mjx_attack.search.__file__).parent
ALLOWED_INTERNAL = ("mjx_attack.search", "mjx_attack.perturb", "mjx_attack.sharding")
ALLOWED_EXTERNAL = ("jax", "numpy", "flax", "evosax", "optax", "scipy")  # evosax: its strategies; scipy: t quantiles


def _imports(path: Path) -> list[str]:
  modules = []
  for node in ast.walk(ast.parse(path.read_text())):
    if isinstance(node, ast.Import):
      modules += [alias.name for alias in node.names]
    elif isinstance(node, ast.ImportFrom):  # "from a import b": a.b (b may be a module)
      package = node.module if node.level == 0 else "mjx_attack.search." + (node.module or "")
      modules += [f"{package}.{alias.name}" for alias in node.names]
  return modules


def test_search_package_imports_no_env_evaluator_or_brax():
  files = sorted(SEARCH_DIR.glob("*.py"))
  assert {"driver.py", "de.py", "base.py"} <= {f.name for f in files}
  bad = []
  for path in files:
    for module in _imports(path):
      top = module.split(".")[0]
      if module.startswith("mjx_attack"):
        if not module.startswith(ALLOWED_INTERNAL):
          bad.append(f"{path.name}: {module}")
      elif top not in ALLOWED_EXTERNAL and top not in ("__future__", "dataclasses", "math", "time", "collections",
                                                         "typing", "functools", "inspect"):
        bad.append(f"{path.name}: {module}")
  assert not bad, bad


def sphere(key, x):
  del key
  return jnp.sum(x**2, axis=1)


def test_sizes_come_from_the_objective_else_one():
  assert objective_sizes(sphere) == (1, 1)

  def sized(key, x):
    return sphere(key, x)

  sized.num_rollouts, sized.horizon = 3, 20
  assert objective_sizes(sized) == (3, 20)
  assert objective_sizes(jax.jit(sized)) == (3, 20)  # jit keeps the function's attributes
  sized.horizon = 0
  with pytest.raises(ValueError, match="the objective's horizon must be an integer >= 1, got 0"):
    objective_sizes(sized)
  sized.horizon = 20

  result = run_search(make_method("de", 2, 0.5, population_size=4), sized, jax.random.PRNGKey(0),
                      Budget(max_env_steps=2 * 8 * 3 * 20), generations_per_chunk=1)
  # Env steps = generations × 2·NP candidates × M × T: the budget of 2 generations, counted by the objective.
  np.testing.assert_array_equal(result.history["generation"], [1, 2])
  np.testing.assert_array_equal(result.history["rollouts"], [8 * 3, 16 * 3])
  np.testing.assert_array_equal(result.history["env_steps"], [8 * 3 * 20, 16 * 3 * 20])


@struct.dataclass
class Scored:
  """Not an Evaluation: any object with mean_return (and diverged) is an objective's output."""

  mean_return: jax.Array  # [B]
  diverged: jax.Array  # [B, M]


def test_any_object_with_mean_return_is_an_objective_output():
  def objective(key, x):
    del key
    batch = x.shape[0]
    diverged = (jnp.arange(batch)[:, None] == 0) & (jnp.arange(3)[None, :] < 2)  # candidate 0: 2 of 3 diverge
    return Scored(jnp.where(diverged[:, 0], jnp.nan, jnp.sum(x**2, axis=1)), diverged)

  result = run_search(make_method("random", 2, 0.5, batch_size=5), objective, jax.random.PRNGKey(1),
                      Budget(max_generations=3), generations_per_chunk=3)
  np.testing.assert_array_equal(result.history["num_diverged"], [2, 2, 2])
  np.testing.assert_allclose(result.best_fitness, np.sum(result.best_params**2), rtol=1e-6)

  def without_diverged(key, x):
    return Scored(sphere(key, x), None)

  plain = run_search(make_method("random", 2, 0.5, batch_size=5), without_diverged, jax.random.PRNGKey(1),
                     Budget(max_generations=1))
  np.testing.assert_array_equal(plain.history["num_diverged"], [0])
