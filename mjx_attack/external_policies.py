"""Policies trained outside JAX, by the name ``--policy`` takes: ``sb3:<model.zip>`` and ``onnx:<file>``.

    load_external("sb3:policies/sb3-hopper-ppo/model.zip", env)
    load_external("sb3:model.zip;normalize=stats.pkl", env)      # a VecNormalize file not beside the zip
    load_external("onnx:actor.onnx;normalize=stats.pkl", env)

``;normalize=<file>`` (``--policy-normalize``) names VecNormalize statistics applied to the observations
before the network; an SB3 zip takes ``vecnormalize.pkl`` beside it by default. The loaders are
:mod:`mjx_attack.policy_sb3` and :mod:`mjx_attack.policy_onnx`; both need the ``gymnasium`` extra.
A ``metadata.json`` beside the file, if there is one, is the policy's record (its ``policy_physics``
names the physics it was trained in; without one, 'native': the MJCF's own solver options, which is
what Gymnasium's envs step in).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from mjx_attack.envs.gymnasium_source import EXTRA

PREFIXES = {"sb3:": ("torch", "stable-baselines3 zip"), "onnx:": ("onnx", "ONNX file")}
NORMALIZE = ";normalize="
TRAINED_IN = "native"
SHIPPED_GYMNASIUM = {"gymnasium:Hopper-v5": "sb3-hopper-ppo/model.zip",  # env -> its victim under policies/
                     "gymnasium:HalfCheetah-v5": "sb3-halfcheetah-sac/model.zip"}


def is_external(policy) -> bool:
  """Whether ``policy`` is an ``sb3:`` or ``onnx:`` policy name."""
  return isinstance(policy, str) and policy.startswith(tuple(PREFIXES))


def parse(policy: str) -> tuple[str, Path, Path | None]:
  """``'sb3:a.zip;normalize=b.pkl'`` -> ``('sb3:', Path('a.zip'), Path('b.pkl'))``."""
  prefix = next(p for p in PREFIXES if policy.startswith(p))
  path, _, normalize = policy[len(prefix):].partition(NORMALIZE)
  if not path:
    raise ValueError(f"VictimSpec.policy {policy!r}: no file after {prefix!r}")
  return prefix, Path(path).expanduser(), Path(normalize).expanduser() if normalize else None


def compose(policy: str, normalize: str | Path | None = None) -> str:
  """The policy name with its files made absolute and ``normalize`` (a VecNormalize file) added."""
  prefix, path, given = parse(policy)
  normalize = Path(normalize).expanduser() if normalize is not None else given
  name = prefix + str(path.resolve())
  return name + (NORMALIZE + str(normalize.resolve()) if normalize is not None else "")


def policy_with_normalize(policy: str, normalize: str | None) -> str:
  """``--policy`` with ``--policy-normalize`` folded in and its files made absolute; other policies as given.

  Raises:
    ValueError: ``--policy-normalize`` for a policy that is not ``sb3:`` or ``onnx:``.
  """
  if is_external(policy):
    return compose(policy, normalize)
  if normalize is not None:
    raise ValueError(f"--policy-normalize applies to --policy sb3:<zip> or onnx:<file> only, not {policy!r}")
  return policy


def shipped_gymnasium_policy(env: str) -> str:
  """The shipped victim of a Gymnasium env with its default kwargs ('gymnasium:Hopper-v5'), as an ``sb3:`` name.

  Raises:
    ValueError: none is shipped for it.
  """
  from mjx_attack.policies import SHIPPED_POLICIES_DIR

  if env not in SHIPPED_GYMNASIUM:
    raise ValueError(f"env {env!r} has no shipped policy (shipped: {', '.join(SHIPPED_GYMNASIUM)}); "
                     "give --policy sb3:<model.zip> or onnx:<file>")
  return "sb3:" + str(SHIPPED_POLICIES_DIR / SHIPPED_GYMNASIUM[env])


def installed(module: str) -> bool:
  """Whether ``module`` is importable (without importing it)."""
  return importlib.util.find_spec(module) is not None


def require_extra(policy: str) -> None:
  """ValueError naming the extra when the loader's package is missing."""
  prefix = next(p for p in PREFIXES if policy.startswith(p))
  module, what = PREFIXES[prefix]
  if not installed(module):
    raise ValueError(f"--policy {prefix}<file> (a {what}) needs the gymnasium extra, which is not installed: {EXTRA}")


def metadata_of(policy: str) -> dict:
  """The ``metadata.json`` beside the policy's file, or {}."""
  from mjx_attack.policies import read_metadata

  return read_metadata(parse(policy)[1].parent)


def trained_physics(policy: str) -> str:
  """The physics the policy was trained in: its metadata's ``policy_physics``, else 'native'."""
  physics = metadata_of(policy).get("policy_physics", TRAINED_IN)
  if not isinstance(physics, str):
    raise ValueError(f"policy metadata names its physics as {physics!r}; expected a physics setting's name")
  return physics


def load_external(policy: str, env=None):
  """The :class:`~mjx_attack.policies.LoadedPolicy` of an ``sb3:`` or ``onnx:`` policy, checked against ``env``.

  Raises:
    FileNotFoundError / ValueError: a missing file, the extra not installed, an unreadable or refused file,
      or sizes that do not fit ``env``.
  """
  from mjx_attack.policies import LoadedPolicy, _check_sizes

  require_extra(policy)
  prefix, path, normalize = parse(policy)
  if prefix == "sb3:":
    from mjx_attack.policy_sb3 import read_sb3

    network, description = read_sb3(path, normalize)
    function, params = network, network.params()
  else:
    from mjx_attack.policy_onnx import load_onnx
    from mjx_attack.policy_sb3 import read_normalization

    graph, params, description = load_onnx(path)
    normalization = read_normalization(normalize) if normalize is not None else None
    function = graph if normalization is None else (lambda obs: graph(normalization.apply(obs)))
    if normalization is not None:
      params = {**params, "obs_mean": normalization.mean, "obs_var": normalization.var}
  observation_size = description.get("observation_size") or (env.observation_size if env is not None else None)
  if observation_size is None:
    raise ValueError(f"{path}: the graph does not state its observation size; load it with an env")
  import jax

  action_size = int(jax.eval_shape(function, jax.ShapeDtypeStruct((observation_size,), np.float32)).shape[0])
  if env is not None:
    _check_sizes(f"policy {path}", observation_size, action_size, env)
  metadata = {**metadata_of(policy), "policy_file": description}
  return LoadedPolicy(function, params, int(observation_size), action_size, path, metadata,
                      f"{prefix[:-1]}-{description.get('algorithm', 'graph')}")
