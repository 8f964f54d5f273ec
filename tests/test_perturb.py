import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_attack import perturb


def test_multiplicative_perturbation_matches_the_paper():
  action = jnp.array([0.5, -0.2, 1.0])
  delta = jnp.array([0.1, -0.5, 0.0])
  np.testing.assert_allclose(perturb.perturb_action(action, delta), [0.55, -0.1, 1.0], rtol=1e-6)


def test_project_and_sample_stay_in_the_box():
  samples = perturb.sample_uniform(jax.random.PRNGKey(0), (1000, 8), 0.3)
  assert float(jnp.max(jnp.abs(samples))) <= 0.3
  assert float(jnp.max(samples)) > 0.25 and float(jnp.min(samples)) < -0.25  # fills the box
  np.testing.assert_allclose(perturb.project(jnp.array([-2.0, 0.1, 2.0]), 0.5), [-0.5, 0.1, 0.5])


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf"), "abc", None])
def test_bad_epsilon_is_a_clear_error(bad):
  with pytest.raises(ValueError, match="epsilon"):
    perturb.validate_epsilon(bad)


def test_validate_perturbations_shapes_and_bounds():
  assert perturb.validate_perturbations(jnp.zeros(8), 8).shape == (1, 8)
  with pytest.raises(ValueError, match=r"shape \[P, 8\]"):
    perturb.validate_perturbations(jnp.zeros((2, 7)), 8)
  with pytest.raises(ValueError, match="NaN"):
    perturb.validate_perturbations(jnp.full((1, 8), jnp.nan), 8)
  with pytest.raises(ValueError, match="epsilon"):
    perturb.validate_perturbations(jnp.full((1, 8), 0.6), 8, epsilon=0.5)
  with pytest.raises(ValueError, match="at least one"):
    perturb.validate_perturbations(jnp.zeros((0, 8)), 8)
