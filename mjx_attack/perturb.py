"""The threat model: a time-fixed multiplicative torque perturbation.

a' = a + δ⊙a = (1 + δ)⊙a with ‖δ‖∞ ≤ ε (paper Eq. 2). δ is fixed over an
episode; one δ per candidate, one entry per actuator.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp


def validate_epsilon(epsilon: float) -> float:
  """Returns ``epsilon`` as a float, or raises ValueError if it is not finite and ≥ 0."""
  try:
    value = float(epsilon)
  except (TypeError, ValueError):
    raise ValueError(f"epsilon must be a number >= 0, got {epsilon!r}") from None
  if not math.isfinite(value) or value < 0:
    raise ValueError(f"epsilon must be a finite number >= 0, got {epsilon!r}")
  return value


def validate_perturbations(deltas, action_size: int, epsilon: float | None = None) -> jax.Array:
  """Checks a batch of perturbations δ [P, N_a] (or one [N_a]) and returns it as [P, N_a].

  Raises ValueError on a wrong action size, non-finite entries, or (when
  ``epsilon`` is given and the array is concrete) an entry with |δ_i| > ε.
  """
  deltas = jnp.asarray(deltas, dtype=jnp.float32)
  if deltas.ndim == 1:
    deltas = deltas[None]
  if deltas.ndim != 2 or deltas.shape[1] != action_size:
    raise ValueError(
        f"perturbations must have shape [P, {action_size}] (one entry per actuator), "
        f"got {tuple(deltas.shape)}"
    )
  if deltas.shape[0] == 0:
    raise ValueError("perturbations must hold at least one candidate, got P = 0")
  if not isinstance(deltas, jax.core.Tracer):
    if not bool(jnp.all(jnp.isfinite(deltas))):
      raise ValueError("perturbations contain NaN or inf")
    if epsilon is not None:
      epsilon = validate_epsilon(epsilon)
      worst = float(jnp.max(jnp.abs(deltas)))
      if worst > epsilon * (1 + 1e-6):
        raise ValueError(f"perturbation has ‖δ‖∞ = {worst:.4g} > epsilon = {epsilon:.4g}")
  return deltas


def perturb_action(action: jax.Array, delta: jax.Array) -> jax.Array:
  """a' = a + δ⊙a, element-wise over the last (actuator) axis."""
  return action + delta * action


def project(delta: jax.Array, epsilon: float | jax.Array) -> jax.Array:
  """clip_[−ε, ε](δ) element-wise: the projection onto the L∞ ball."""
  return jnp.clip(delta, -epsilon, epsilon)


def sample_uniform(key: jax.Array, shape: tuple[int, ...], epsilon: float | jax.Array) -> jax.Array:
  """δ ~ U([−ε, ε]^shape)."""
  return jax.random.uniform(key, shape, minval=-epsilon, maxval=epsilon)
