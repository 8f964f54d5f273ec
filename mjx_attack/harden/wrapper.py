"""Randomized torque gains for training: every episode draws its own δ and steps a' = (1 + δ)⊙a.

The threat model of :mod:`mjx_attack.perturb`, turned into a training-time env:
the wrapper keeps the episode's δ [N_a] in ``state.info`` (the policy never
observes it) and perturbs every action exactly as the evaluator does
(:func:`~mjx_attack.perturb.perturb_action`).

Brax's PPO wraps the env in ``EpisodeWrapper`` + ``AutoResetWrapper``, outside
this one. ``AutoResetWrapper`` swaps in the first state's physics and
observation on done and never calls ``reset`` again, so a δ drawn only at reset
would last the whole training run. This wrapper therefore redraws δ inside
``step`` when the episode ends: on the robot's own done (a fall), and on the
time limit, which ``EpisodeWrapper`` sets outside and which is counted here
(``episode_length``, the same as PPO's). Its PRNG key lives in ``state.info``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State, Wrapper

from mjx_attack.perturb import perturb_action, sample_uniform, validate_epsilon, validate_perturbations

GAIN_INFO = "torque_gain"  # state.info[GAIN_INFO] = {"delta": [N_a], "key": key, "steps": []}
GAIN_STREAM = 0x6A17  # folded into the reset key: δ's draws never share the reset's randomness

DeltaSampler = Callable[[jax.Array], jax.Array]  # key -> δ [N_a]


@dataclasses.dataclass(frozen=True)
class GainDistribution:
  """Where each training episode's δ comes from.

  Attributes:
    epsilon: ε of the uniform part, δ ~ U([−ε, ε]^N_a).
    attack_fraction: share of episodes whose δ is instead a member (chosen
      uniformly) of an attack population; 0 draws every δ uniformly.
  """

  epsilon: float
  attack_fraction: float = 0.0

  def __post_init__(self):
    validate_epsilon(self.epsilon)
    if not 0.0 <= self.attack_fraction <= 1.0:
      raise ValueError(f"attack_fraction must be in [0, 1], got {self.attack_fraction!r}")


def make_sampler(distribution: GainDistribution, action_size: int,
                 population: np.ndarray | jax.Array | None = None) -> DeltaSampler:
  """``sample(key) -> δ [N_a]`` of ``distribution``.

  Args:
    distribution: ε and the share of attack-population episodes.
    action_size: N_a.
    population: [K, N_a] perturbations (e.g. DE's final population), each with
      ‖δ‖∞ ≤ ε; required when ``attack_fraction > 0``.

  Raises:
    ValueError: a population is missing, has the wrong shape, or leaves the ε box.
  """
  epsilon = distribution.epsilon
  if population is None:
    if distribution.attack_fraction > 0:
      raise ValueError(f"attack_fraction = {distribution.attack_fraction} needs an attack population, got None")
    return lambda key: sample_uniform(key, (action_size,), epsilon)
  members = validate_perturbations(population, action_size, epsilon=epsilon)  # [K, N_a]
  fraction = distribution.attack_fraction

  def sample(key: jax.Array) -> jax.Array:
    choose_key, member_key, uniform_key = jax.random.split(key, 3)
    member = members[jax.random.randint(member_key, (), 0, members.shape[0])]
    uniform = sample_uniform(uniform_key, (action_size,), epsilon)
    return jnp.where(jax.random.uniform(choose_key) < fraction, member, uniform)

  return sample


class TorqueGainWrapper(Wrapper):
  """An env whose every episode steps a' = (1 + δ)⊙a with its own δ, unobserved by the policy.

  Args:
    env: a single (unbatched) Brax env; PPO's Vmap/Episode/AutoReset wrappers go outside.
    sample_delta: ``key -> δ [N_a]`` (see :func:`make_sampler`).
    episode_length: PPO's episode length, so a δ is redrawn when the time limit
      ends an episode; None for an env without a time limit outside it.
  """

  def __init__(self, env: Env, sample_delta: DeltaSampler, episode_length: int | None = None):
    super().__init__(env)
    if episode_length is not None and (not isinstance(episode_length, int) or episode_length < 1):
      raise ValueError(f"episode_length must be an integer >= 1 or None, got {episode_length!r}")
    self.sample_delta = sample_delta
    self.episode_length = episode_length

  def reset(self, rng: jax.Array) -> State:
    state = self.env.reset(rng)  # the plain env's initial state for this key
    draw_key, carry_key = jax.random.split(jax.random.fold_in(rng, GAIN_STREAM))
    gain = {"delta": self.sample_delta(draw_key), "key": carry_key, "steps": jnp.int32(0)}
    return state.replace(info={**state.info, GAIN_INFO: gain})

  def step(self, state: State, action: jax.Array) -> State:
    gain = state.info[GAIN_INFO]
    next_state = self.env.step(state, perturb_action(action, gain["delta"]))
    steps = gain["steps"] + 1
    over = next_state.done != 0
    if self.episode_length is not None:
      over = over | (steps >= self.episode_length)
    draw_key, carry_key = jax.random.split(gain["key"])
    gain = {"delta": jnp.where(over, self.sample_delta(draw_key), gain["delta"]), "key": carry_key,
            "steps": jnp.where(over, jnp.int32(0), steps)}
    return next_state.replace(info={**next_state.info, GAIN_INFO: gain})


def current_delta(state: State) -> jax.Array:
  """The δ [N_a] (or [B, N_a] for a batch) the next step of a wrapped env applies."""
  return state.info[GAIN_INFO]["delta"]
