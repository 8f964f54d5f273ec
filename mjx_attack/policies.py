"""Victim policies: Brax PPO checkpoints (orbax) loaded as plain ``obs -> action`` functions.

A checkpoint is the folder Brax's ``ppo.checkpoint.save`` writes: orbax-saved
params (normalizer statistics, policy and value MLPs) beside
``ppo_network_config.json``. The shipped policies live in ``policies/<env>/seed<k>/``,
each with a ``metadata.json`` (training run) and ``quality.json`` (δ = 0 check).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
from brax.envs.base import Env
from brax.training import networks as brax_networks
from brax.training.agents.ppo import checkpoint as ppo_checkpoint
from brax.training.agents.ppo import networks as ppo_networks

from mjx_attack.evaluate import Policy

SHIPPED_POLICIES_DIR = Path(__file__).resolve().parents[1] / "policies"
CONFIG_FILE = "ppo_network_config.json"
DEFAULT_SEED = 0


def shipped_policy_names() -> tuple[str, ...]:
  """Every shipped policy by name: '<env>/seed<k>' for each folder under ``policies/``."""
  return tuple(sorted(f"{p.parent.name}/{p.name}" for p in SHIPPED_POLICIES_DIR.glob("*/seed*")
                      if (p / "metadata.json").is_file()))


def _shipped_folder(name: str) -> Path | None:
  """'ant' (the default seed) or 'ant/seed1' -> its folder under ``policies/``; None for anything else."""
  parts = name.split("/")
  if len(parts) == 1 and parts[0].isidentifier():
    parts.append(f"seed{DEFAULT_SEED}")
  if len(parts) == 2 and parts[0].isidentifier() and parts[1].startswith("seed") and parts[1][4:].isdigit():
    return SHIPPED_POLICIES_DIR / parts[0] / parts[1]
  return None


@dataclasses.dataclass(frozen=True)
class LoadedPolicy:
  """A deterministic victim policy and where it came from.

  Attributes:
    policy: observation [N_s] -> action [N_a] in [−1, 1] (the mode of Brax's
      tanh-Gaussian), a pure function closed over the params.
    params: (normalizer, policy, value) params as saved by Brax.
    observation_size / action_size: sizes from the checkpoint's network config.
    path: the checkpoint folder.
    metadata: the shipped ``metadata.json`` (empty for other checkpoints).
  """

  policy: Policy
  params: Any
  observation_size: int
  action_size: int
  path: Path
  metadata: dict


def _checkpoint_dir(path: Path) -> Path:
  """The folder holding ``ppo_network_config.json``: ``path`` or its newest step folder."""
  if (path / CONFIG_FILE).is_file():
    return path
  steps = sorted(p for p in path.iterdir() if p.is_dir() and (p / CONFIG_FILE).is_file())
  if not steps:
    raise ValueError(
        f"{path} is not a Brax PPO checkpoint: no {CONFIG_FILE} in it or in a step folder below it"
    )
  return steps[-1]


def resolve_policy_path(name_or_path: str | Path) -> Path:
  """A shipped policy's folder by name ('ant' = 'ant/seed0', 'ant/seed1', ...), or the given path.

  A name is looked up under ``policies/`` only when no such path exists here.
  """
  path = Path(name_or_path)
  shipped = _shipped_folder(str(name_or_path)) if not path.exists() else None
  if shipped is not None:
    if not shipped.is_dir():
      raise FileNotFoundError(
          f"no shipped policy {str(name_or_path)!r} (expected {shipped}); shipped: {', '.join(shipped_policy_names())}")
    return shipped
  if not path.exists():
    raise FileNotFoundError(
        f"policy checkpoint not found: {path} (give a shipped name such as 'ant' or 'ant/seed1', "
        "or a Brax PPO checkpoint folder)"
    )
  if not path.is_dir():
    raise ValueError(f"policy checkpoint must be a folder, got the file {path}")
  return path


def _network_config(network_config: dict) -> ppo_checkpoint.config_dict.ConfigDict:
  """Brax's ``load_config``, minus its bug: it looks up unset (null) kernel initializers.

  Maps the saved activation and initializer names back to functions and leaves
  nulls as None (brax 0.14.2 raises KeyError: None on its own default config).
  """
  kwargs = dict(network_config["network_factory_kwargs"])
  if "activation" in kwargs:
    kwargs["activation"] = brax_networks.ACTIVATION[kwargs["activation"]]
  for name, value in kwargs.items():
    if name.endswith("kernel_init_fn") and value is not None:
      kwargs[name] = brax_networks.KERNEL_INITIALIZER[value]
  return ppo_checkpoint.config_dict.create(**{**network_config, "network_factory_kwargs": kwargs})


def make_policy_fn(network_config: dict, params: Any) -> Policy:
  """The deterministic ``obs -> action`` function of a Brax PPO network config (as saved) and params."""
  network = ppo_checkpoint._get_ppo_network(_network_config(network_config), ppo_networks.make_ppo_networks)
  return deterministic_policy(network, params)


def deterministic_policy(network: ppo_networks.PPONetworks, params: Any) -> Policy:
  """The mode of a Brax PPO network's tanh-Gaussian as an ``obs -> action`` function."""
  inference = ppo_networks.make_inference_fn(network)(params, deterministic=True)
  unused_key = jax.random.PRNGKey(0)  # the deterministic mode draws nothing

  def policy(obs: jax.Array) -> jax.Array:
    return inference(obs, unused_key)[0]

  return policy


def load_policy(name_or_path: str | Path, env: Env | None = None) -> LoadedPolicy:
  """Loads a shipped policy by name or a Brax PPO checkpoint folder.

  Args:
    name_or_path: a shipped policy ('ant' or 'humanoid' for the default seed,
      'ant/seed1', ...), or a checkpoint folder (the step folder Brax writes,
      or its parent, in which case the newest step is taken).
    env: if given, the checkpoint's observation and action sizes must match it.

  Raises:
    FileNotFoundError: the checkpoint does not exist.
    ValueError: it is not a Brax PPO checkpoint, is corrupt, or does not fit ``env``.
  """
  root = resolve_policy_path(name_or_path)
  folder = _checkpoint_dir(root)
  try:
    network_config = json.loads((folder / CONFIG_FILE).read_text())
    observation_size = int(network_config["observation_size"])
    action_size = int(network_config["action_size"])
  except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
    raise ValueError(f"corrupt policy checkpoint {folder}: bad {CONFIG_FILE} ({error})") from None
  if env is not None and (observation_size, action_size) != (env.observation_size, env.action_size):
    raise ValueError(
        f"policy checkpoint {folder} is for observations of size {observation_size} and "
        f"{action_size} actions, but the env has {env.observation_size} and {env.action_size}"
    )
  try:
    params = jax.tree.map(jnp.asarray, ppo_checkpoint.load(folder))
    policy = make_policy_fn(network_config, params)
    jax.eval_shape(policy, jax.ShapeDtypeStruct((observation_size,), jnp.float32))
  except Exception as error:  # orbax/flax raise many types on a damaged checkpoint
    raise ValueError(f"corrupt policy checkpoint {folder}: {type(error).__name__}: {error}") from None
  metadata_file = root / "metadata.json"
  metadata = json.loads(metadata_file.read_text()) if metadata_file.is_file() else {}
  return LoadedPolicy(policy, params, observation_size, action_size, folder, metadata)


def init_random_policy(key: jax.Array, env: Env, hidden_layer_sizes=(32, 32)) -> Policy:
  """An untrained PPO policy network of the right sizes, for tests and examples."""
  network = ppo_networks.make_ppo_networks(
      env.observation_size, env.action_size, policy_hidden_layer_sizes=hidden_layer_sizes
  )
  policy_params = network.policy_network.init(key)
  from brax.training.acme import running_statistics, specs  # local: only tests need it

  normalizer = running_statistics.init_state(specs.Array((env.observation_size,), jnp.float32))
  inference = ppo_networks.make_inference_fn(network)((normalizer, policy_params), deterministic=True)
  return lambda obs: inference(obs, key)[0]
