"""Victim policies: Brax PPO and SAC checkpoints (orbax), or any JAX function, as ``obs -> action``.

A checkpoint is the folder Brax's ``ppo.checkpoint.save`` or ``sac.checkpoint.save``
writes: orbax-saved params (normalizer statistics and the policy MLP; PPO's also
the value MLP) beside ``ppo_network_config.json`` or ``sac_network_config.json``,
which hold the network's sizes, activation and distribution, so a checkpoint of
any network size loads. The policy is deterministic: the mode of the action
distribution (tanh of the mean for Brax's default tanh-Gaussian).

The shipped policies live in ``policies/<env>/seed<k>/`` at the top of the
repository (installed, in the data package ``mjx_attack._policies``), each with a
``metadata.json`` (training run; ``policy_physics``, else ``physics``, names the
physics setting it was trained in) and ``quality.json`` (δ = 0 check).

A JAX function ``obs [N_s] -> action [N_a]`` is a policy too:
``load_policy(fn, env)`` checks it against the env by shape and wraps it.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
from brax.envs.base import Env
from brax.training import networks as brax_networks
from brax.training.agents.ppo import checkpoint as ppo_checkpoint
from brax.training.agents.ppo import networks as ppo_networks
from brax.training.agents.sac import checkpoint as sac_checkpoint
from brax.training.agents.sac import networks as sac_networks

from mjx_attack import provenance
from mjx_attack._orbax import quiet_orbax
from mjx_attack.evaluate import Policy, check_policy
from mjx_attack.external_policies import is_external, load_external, trained_physics
from mjx_attack.physics import DEFAULT_PHYSICS


def _shipped_policies_dir() -> Path:
  """Where the shipped policies are: the installed data package ``mjx_attack/_policies`` (a wheel or
  ``pip install .``), else the source tree's ``policies/`` beside the package (a checkout, an editable install)."""
  package = Path(__file__).resolve().parent
  installed = package / "_policies"
  return installed if installed.is_dir() else package.parent / "policies"


SHIPPED_POLICIES_DIR = _shipped_policies_dir()
CONFIG_FILE = "ppo_network_config.json"
SAC_CONFIG_FILE = "sac_network_config.json"
CONFIG_FILES = {"ppo": CONFIG_FILE, "sac": SAC_CONFIG_FILE}  # algorithm -> the network config Brax saves
DEFAULT_SEED = 0


def shipped_policy_names() -> tuple[str, ...]:
  """Every shipped policy by name: '<env>/seed<k>' for each folder under :data:`SHIPPED_POLICIES_DIR`."""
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
    params: the params as saved by Brax (PPO: normalizer, policy, value; SAC:
      normalizer, policy); None for a policy function.
    observation_size / action_size: sizes from the checkpoint's network config
      (a policy function: the env's).
    path: the checkpoint folder; None for a policy function.
    metadata: the ``metadata.json`` beside the checkpoint (empty if none).
    algorithm: 'ppo', 'sac' or 'function'.
  """

  policy: Policy
  params: Any
  observation_size: int
  action_size: int
  path: Path | None
  metadata: dict
  algorithm: str = "ppo"

  @functools.cached_property
  def fingerprint(self) -> str | None:
    """sha256 (hex) over the params' leaves (:func:`~mjx_attack.provenance.tree_digest`): which weights a
    checkpointed search attacks, whatever the folder is called. None for a policy function."""
    return None if self.params is None else provenance.tree_digest(self.params)


def _algorithm(folder: Path) -> str | None:
  """'ppo' or 'sac' by the network config file in ``folder``, None if it has neither."""
  return next((name for name, file in CONFIG_FILES.items() if (folder / file).is_file()), None)


def _checkpoint_dir(path: Path) -> Path:
  """The folder holding the network config (PPO's or SAC's): ``path`` or its newest step folder."""
  if _algorithm(path) is not None:
    return path
  steps = sorted(p for p in path.iterdir() if p.is_dir() and _algorithm(p) is not None)
  if not steps:
    raise ValueError(
        f"{path} is not a Brax PPO checkpoint: no {CONFIG_FILE} in it or in a step folder below it "
        f"(nor a Brax SAC checkpoint: no {SAC_CONFIG_FILE})"
    )
  return steps[-1]


def policy_argument(policy: str) -> str:
  """A policy as recorded and loaded: a shipped name as given, an existing folder as its absolute path
  (the result says where it came from whatever the working folder; orbax refuses relative paths)."""
  path = Path(policy).expanduser()
  return str(path.resolve()) if path.exists() else policy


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
  """Brax's ``load_config`` (PPO's and SAC's are one), minus its bug: it looks up unset (null) kernel initializers.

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


def make_policy_fn(network_config: dict, params: Any, algorithm: str = "ppo") -> Policy:
  """The deterministic ``obs -> action`` function of a Brax PPO or SAC network config (as saved) and params."""
  if algorithm == "sac":
    network = sac_checkpoint._get_network(_network_config(network_config), sac_networks.make_sac_networks)
    return _mode_policy(sac_networks.make_inference_fn(network)(params, deterministic=True))
  network = ppo_checkpoint._get_ppo_network(_network_config(network_config), ppo_networks.make_ppo_networks)
  return deterministic_policy(network, params)


def _mode_policy(inference: Callable) -> Policy:
  """``obs -> action`` from Brax's deterministic ``(obs, key) -> (action, extras)``."""
  unused_key = jax.random.PRNGKey(0)  # the deterministic mode draws nothing

  def policy(obs: jax.Array) -> jax.Array:
    return inference(obs, unused_key)[0]

  return policy


def deterministic_policy(network: ppo_networks.PPONetworks, params: Any) -> Policy:
  """The mode of a Brax PPO network's tanh-Gaussian as an ``obs -> action`` function."""
  return _mode_policy(ppo_networks.make_inference_fn(network)(params, deterministic=True))


def load_policy(policy: str | Path | Policy | LoadedPolicy, env: Env | None = None) -> LoadedPolicy:
  """Loads a shipped policy by name, a Brax PPO or SAC checkpoint folder, or wraps a policy function.

  Args:
    policy: ``sb3:<model.zip>`` or ``onnx:<file>`` (:mod:`mjx_attack.external_policies`); a shipped policy
      ('ant' or 'humanoid' for the default seed, 'ant/seed1', ...); a checkpoint folder (the step folder Brax writes, or
      its parent, in which case the newest step is taken), PPO or SAC of any
      network size; a JAX function ``obs [N_s] -> action [N_a]`` (needs
      ``env``); or a :class:`LoadedPolicy` (checked against ``env``).
    env: if given, the policy's observation and action sizes must match it.

  Raises:
    FileNotFoundError: the checkpoint does not exist.
    ValueError: it is not a Brax PPO or SAC checkpoint, is corrupt, or does
      not fit ``env``; a policy function without ``env`` or of the wrong shape.
  """
  if is_external(policy):  # sb3:<model.zip>, onnx:<file> (mjx_attack.external_policies)
    return load_external(policy, env)
  if isinstance(policy, LoadedPolicy):
    if env is not None:
      _check_sizes(policy.path or "policy", policy.observation_size, policy.action_size, env)
    return policy
  if callable(policy):
    return _wrap_function(policy, env)
  root = resolve_policy_path(policy).resolve()  # orbax refuses relative paths
  folder = _checkpoint_dir(root)
  algorithm = _algorithm(folder)
  config_file = CONFIG_FILES[algorithm]
  try:
    network_config = json.loads((folder / config_file).read_text())
    observation_size = int(network_config["observation_size"])
    action_size = int(network_config["action_size"])
  except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
    raise ValueError(f"corrupt policy checkpoint {folder}: bad {config_file} ({error})") from None
  if env is not None:
    _check_sizes(f"policy checkpoint {folder}", observation_size, action_size, env)
  try:
    with quiet_orbax():
      params = jax.tree.map(jnp.asarray, ppo_checkpoint.load(folder))  # Brax's one loader, PPO's and SAC's
    policy_fn = make_policy_fn(network_config, params, algorithm)
    jax.eval_shape(policy_fn, jax.ShapeDtypeStruct((observation_size,), jnp.float32))
  except Exception as error:  # orbax/flax raise many types on a damaged checkpoint
    raise ValueError(f"corrupt policy checkpoint {folder}: {type(error).__name__}: {error}") from None
  return LoadedPolicy(policy_fn, params, observation_size, action_size, folder, read_metadata(root), algorithm)


def _check_sizes(what, observation_size: int, action_size: int, env: Env) -> None:
  if (observation_size, action_size) != (env.observation_size, env.action_size):
    raise ValueError(
        f"{what} is for observations of size {observation_size} and "
        f"{action_size} actions, but the env has {env.observation_size} and {env.action_size}"
    )


def _wrap_function(policy: Policy, env: Env | None) -> LoadedPolicy:
  """A JAX ``obs -> action`` function as a :class:`LoadedPolicy`, checked against ``env`` by shape."""
  if env is None:
    raise ValueError("a policy function needs env= (load_policy(fn, env)): its observation and action sizes "
                     "are checked against the env's")
  check_policy(env, policy)
  return LoadedPolicy(policy, None, env.observation_size, env.action_size, None, {}, "function")


def read_metadata(root: Path) -> dict:
  """``root/metadata.json`` (a shipped policy's training record), or {} if there is none.

  Raises:
    ValueError: it exists but is not a JSON object.
  """
  metadata_file = Path(root) / "metadata.json"
  if not metadata_file.is_file():
    return {}
  try:
    metadata = json.loads(metadata_file.read_text())
  except json.JSONDecodeError as error:
    raise ValueError(f"corrupt policy metadata {metadata_file}: not JSON ({error})") from None
  if not isinstance(metadata, dict):
    raise ValueError(f"corrupt policy metadata {metadata_file}: expected a JSON object, got {type(metadata).__name__}")
  return metadata


def training_physics(metadata: dict) -> str:
  """The physics setting a policy was trained in, from its metadata: ``policy_physics`` (the last training
  phase's, after a fine-tune in other physics), else ``physics``, else the default ('brax': policies trained
  before the metadata named it trained in Brax's solver options).

  Raises:
    ValueError: the metadata names it with something other than a string.
  """
  physics = metadata.get("policy_physics", metadata.get("physics", DEFAULT_PHYSICS))
  if not isinstance(physics, str):
    raise ValueError(f"policy metadata names its physics as {physics!r}; expected a physics setting's name")
  return physics


def policy_physics(name_or_path: str | Path) -> str:
  """:func:`training_physics` of a policy (a shipped name or a folder); reads only ``metadata.json``.
  An ``sb3:`` or ``onnx:`` policy: its metadata's, else 'native'."""
  if is_external(str(name_or_path)):
    return trained_physics(str(name_or_path))
  return training_physics(read_metadata(resolve_policy_path(name_or_path)))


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


def save_random_checkpoint(folder: str | Path, key: jax.Array, env: Env, hidden_layer_sizes=(32, 32),
                           value_hidden_layer_sizes=(32,)) -> Path:
  """Writes an untrained PPO policy for ``env`` as Brax's ``ppo.checkpoint.save`` does; returns its step folder.

  For tests and examples: a checkpoint of any robot to attack before a trained one exists.
  """
  import functools

  from brax.training.acme import running_statistics, specs  # local: only tests need it

  factory = functools.partial(ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=tuple(hidden_layer_sizes),
                              value_hidden_layer_sizes=tuple(value_hidden_layer_sizes))
  sizes = (env.observation_size, env.action_size)
  config = ppo_checkpoint.network_config(*sizes, normalize_observations=True, network_factory=factory)
  network = factory(*sizes, preprocess_observations_fn=running_statistics.normalize)
  policy_key, value_key = jax.random.split(key)
  normalizer = running_statistics.init_state(specs.Array((env.observation_size,), jnp.float32))
  params = (normalizer, network.policy_network.init(policy_key), network.value_network.init(value_key))
  return save_ppo_checkpoint(folder, 0, params, config)


def save_ppo_checkpoint(folder: str | Path, step: int, params, config) -> Path:
  """Brax's ``ppo.checkpoint.save`` of ``params`` at ``step`` into ``folder`` (relative paths too: orbax
  refuses them); returns the step folder."""
  folder = Path(folder).resolve()
  ppo_checkpoint.save(folder, step, params, config)
  return folder / f"{step:012d}"
