"""Stable-Baselines3 policies (PPO, A2C, SAC, TD3, DDPG; MLP of any size) as JAX ``obs -> action`` functions.

    loaded = load_sb3("policies/sb3-hopper-ppo/model.zip")             # vecnormalize.pkl beside it is applied
    loaded = load_sb3("model.zip", normalize="stats.pkl")              # or a VecNormalize file named

The function returns what ``model.predict(obs, deterministic=True)`` returns for the observation the env
gives (before VecNormalize): the observation normalized as VecNormalize does (``clip((obs − mean) /
sqrt(var + ε), ±clip_obs)``), the MLP with the zip's activation and layer sizes, the distribution's mode,
then SB3's own last step: PPO and A2C clip to the action space, SAC's tanh and TD3's tanh output are
rescaled to it.

Nothing from the zip runs: the weights (``policy.pth``) go through ``torch.load(weights_only=True)``;
``data``'s pickled entries and the VecNormalize file through :mod:`mjx_attack.safe_pickle`, which builds
only data. Only the entries needed are read (the spaces, ``policy_class``, ``policy_kwargs``).
"""

from __future__ import annotations

import base64
import dataclasses
import io
import json
import zipfile
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from mjx_attack import safe_pickle

NORMALIZE_FILES = ("vecnormalize.pkl", "vec_normalize.pkl")  # looked for beside the zip (RL Zoo's, common)
# SB3 policy class -> (kind, default activation)
POLICY_CLASSES = {
    "ActorCriticPolicy": ("actor_critic", "Tanh"), "SACPolicy": ("sac", "ReLU"), "TD3Policy": ("td3", "ReLU"),
}


@dataclasses.dataclass(frozen=True)
class Normalization:
  """VecNormalize's observation statistics."""

  mean: np.ndarray
  var: np.ndarray
  epsilon: float
  clip_obs: float

  def apply(self, obs):
    return jnp.clip((obs - self.mean) / jnp.sqrt(self.var + self.epsilon), -self.clip_obs, self.clip_obs)


@dataclasses.dataclass(frozen=True, eq=False)  # hashed by identity: jax.jit takes it as a function
class MLPPolicy:
  """A deterministic MLP policy: normalization, layers, activation, head, output mapping.

  Attributes:
    layers: (weight [out, in], bias [out]) of the hidden layers, each followed by ``activation``.
    head: (weight, bias) of the output layer.
    activation: a torch activation's name (:data:`~mjx_attack.safe_pickle.ACTIVATIONS`).
    squash: tanh the head's output and rescale [−1, 1] to [low, high] (SAC, TD3); else clip to it.
    low, high: the action space's bounds.
    normalization: the observations' VecNormalize statistics, or None.
  """

  layers: tuple[tuple[np.ndarray, np.ndarray], ...]
  head: tuple[np.ndarray, np.ndarray]
  activation: str
  squash: bool
  low: np.ndarray
  high: np.ndarray
  normalization: Normalization | None = None

  def __call__(self, obs):
    x = jnp.asarray(obs, jnp.float32)
    if self.normalization is not None:
      x = self.normalization.apply(x).astype(jnp.float32)
    act = safe_pickle.ACTIVATIONS[self.activation]
    for weight, bias in self.layers:
      x = act(x @ weight.T + bias)
    weight, bias = self.head
    action = x @ weight.T + bias
    if self.squash:
      return self.low + 0.5 * (jnp.tanh(action) + 1.0) * (self.high - self.low)
    return jnp.clip(action, self.low, self.high)

  def params(self) -> dict[str, np.ndarray]:
    """Every array that determines the function, by name (for the policy's fingerprint)."""
    named = {f"layer{i}.{part}": value for i, layer in enumerate(self.layers) for part, value in zip("wb", layer)}
    named.update({"head.w": self.head[0], "head.b": self.head[1], "low": self.low, "high": self.high})
    if self.normalization is not None:
      named.update({"obs_mean": self.normalization.mean, "obs_var": self.normalization.var})
    return named


def _data_entry(data: dict, name: str, zip_path: Path) -> Any:
  entry = data.get(name)
  if isinstance(entry, dict) and ":serialized:" in entry:
    return safe_pickle.loads(base64.b64decode(entry[":serialized:"]), f"{zip_path} data[{name!r}]")
  return entry


def _linear_stack(state: dict, prefix: str) -> list[tuple[np.ndarray, np.ndarray]]:
  """The Linear layers ``prefix.<i>.weight/bias`` of a torch Sequential, in order."""
  indices = sorted({int(key[len(prefix):].split(".")[0]) for key in state
                    if key.startswith(prefix) and key[len(prefix):].split(".")[0].isdigit()})
  return [(state[f"{prefix}{i}.weight"], state[f"{prefix}{i}.bias"]) for i in indices]


def _network(state: dict, kind: str, zip_path: Path):
  """(hidden layers, head) of the actor in ``state`` (torch's state dict as numpy)."""
  if any(key.split(".")[0].endswith("features_extractor") for key in state):
    raise ValueError(f"{zip_path}: its features extractor has weights; only MLP policies (Flatten) are read")
  if kind == "actor_critic":
    return _linear_stack(state, "mlp_extractor.policy_net."), (state["action_net.weight"], state["action_net.bias"])
  if kind == "sac":
    return _linear_stack(state, "actor.latent_pi."), (state["actor.mu.weight"], state["actor.mu.bias"])
  stack = _linear_stack(state, "actor.mu.")  # TD3/DDPG: Linear, act, ..., Linear, Tanh
  return stack[:-1], stack[-1]


def read_normalization(path: Path) -> Normalization | None:
  """The observation statistics of a VecNormalize file (None if it does not normalize observations).

  Raises:
    FileNotFoundError / ValueError: no such file; not a VecNormalize pickle, or one naming anything else.
  """
  path = Path(path)
  if not path.is_file():
    raise FileNotFoundError(f"VecNormalize statistics not found: {path}")
  record = safe_pickle.loads(path.read_bytes(), f"VecNormalize file {path}")
  if getattr(record, "class_name", None) != "VecNormalize":
    raise ValueError(f"{path} is not a VecNormalize file (it holds a {type(record).__name__})")
  if not record.get("norm_obs", True):
    return None
  stats = record["obs_rms"]
  if isinstance(stats, dict) or getattr(stats, "class_name", None) != "RunningMeanStd":
    raise ValueError(f"{path}: dict observations' statistics are not supported, only a Box observation's")
  return Normalization(np.asarray(stats["mean"], np.float32), np.asarray(stats["var"], np.float32),
                       float(record["epsilon"]), float(record["clip_obs"]))


def _weights(archive: zipfile.ZipFile, zip_path: Path) -> dict[str, np.ndarray]:
  import torch

  try:
    state = torch.load(io.BytesIO(archive.read("policy.pth")), map_location="cpu", weights_only=True)
  except Exception as error:  # noqa: BLE001 (torch raises many types for a refused or damaged file)
    raise ValueError(f"{zip_path}: policy.pth is not a plain weights file ({type(error).__name__}: "
                     f"{str(error).splitlines()[0] if str(error) else ''})") from None
  return {key: value.detach().cpu().numpy() for key, value in state.items()}


def read_sb3(zip_path: str | Path, normalize: str | Path | None = None) -> tuple[MLPPolicy, dict]:
  """The policy of an SB3 ``model.zip`` and a description (algorithm, activation, sizes, normalization file).

  ``normalize``: a VecNormalize file; None: :data:`NORMALIZE_FILES` beside the zip if one is there.

  Raises:
    FileNotFoundError: no such zip or normalization file.
    ValueError: not an SB3 zip, a policy that is not an MLP over a Box, a refused pickle.
  """
  zip_path = Path(zip_path)
  if not zip_path.is_file():
    raise FileNotFoundError(f"SB3 model not found: {zip_path}")
  try:
    with zipfile.ZipFile(zip_path) as archive:
      data = json.loads(archive.read("data"))
      state = _weights(archive, zip_path)
  except (zipfile.BadZipFile, KeyError, json.JSONDecodeError) as error:
    raise ValueError(f"{zip_path} is not a Stable-Baselines3 model zip ({type(error).__name__}: {error})") from None
  policy_class = _data_entry(data, "policy_class", zip_path)
  kind, default_activation = POLICY_CLASSES.get(getattr(policy_class, "name", None), (None, None))
  if kind is None:
    raise ValueError(f"{zip_path}: policy class {policy_class!r} is not an MLP policy "
                     f"({', '.join(POLICY_CLASSES)})")
  kwargs = _data_entry(data, "policy_kwargs", zip_path) or {}
  activation = getattr(kwargs.get("activation_fn"), "name", default_activation)
  if activation not in safe_pickle.ACTIVATIONS:
    raise ValueError(f"{zip_path}: activation {activation} is not supported ({', '.join(safe_pickle.ACTIVATIONS)})")
  action_space = _data_entry(data, "action_space", zip_path)
  if getattr(action_space, "class_name", None) != "Box":
    raise ValueError(f"{zip_path}: its action space is not a Box")
  layers, head = _network(state, kind, zip_path)
  squash = kind != "actor_critic" or bool(kwargs.get("squash_output", False))
  if normalize is None:
    normalize = next((zip_path.parent / name for name in NORMALIZE_FILES if (zip_path.parent / name).is_file()), None)
  normalization = read_normalization(normalize) if normalize is not None else None
  policy = MLPPolicy(tuple(layers), head, activation, squash, np.asarray(action_space["low"], np.float32),
                     np.asarray(action_space["high"], np.float32), normalization)
  algorithm = {"sac": "sac", "td3": "td3" if "policy_delay" in data else "ddpg"}.get(
      kind, "ppo" if "clip_range" in data else "a2c")
  description = {"format": "sb3", "algorithm": algorithm, "activation": activation,
                 "hidden_sizes": [int(w.shape[0]) for w, _ in layers], "normalize": str(normalize) if normalize else None,
                 "observation_size": int(head[0].shape[1] if not layers else layers[0][0].shape[1]),
                 "action_size": int(head[0].shape[0])}
  return policy, description
