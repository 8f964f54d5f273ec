"""What the installed Gymnasium says a MuJoCo v5 env is: its class, constructor defaults, XML and limits.

Nothing here is copied from Gymnasium by hand. For ``Hopper-v5`` it reads the registered spec
(``gymnasium.spec``: entry point, registered kwargs, ``max_episode_steps``), the env class's
constructor signature (``inspect.signature``: reward weights, healthy ranges, reset noise,
``frame_skip``, observation options, ``xml_file``) and the MuJoCo model that ``xml_file`` names,
compiled as Gymnasium compiles it. The JAX code of :mod:`mjx_attack.envs.gymnasium_robots` applies
those values; it holds only the formulas, which :data:`KNOWN_GYMNASIUM` and each robot's parameter
list tie to the Gymnasium releases it was checked against (``tests/test_gymnasium_envs.py`` steps
both side by side).

Env names take the form ``gymnasium:<id>``, optionally followed by constructor keyword arguments
as a JSON object, as ``gymnasium.make`` takes them: ``gymnasium:Hopper-v5{"ctrl_cost_weight": 0.01}``.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import inspect
import json
import warnings
from typing import Any

PREFIX = "gymnasium:"
EXTRA = "pip install -e '.[gymnasium]'"
# Gymnasium releases whose MuJoCo v5 envs the formulas here were checked against (major.minor).
KNOWN_GYMNASIUM = ("1.4",)
# MujocoEnv's rendering arguments: they change nothing the attack sees, so they are refused as kwargs.
_RENDER_ONLY = ("default_camera_config",)


def gymnasium_installed() -> bool:
  """Whether gymnasium is importable (without importing it)."""
  return importlib.util.find_spec("gymnasium") is not None


def require_gymnasium(what: str) -> None:
  """ValueError naming the extra when gymnasium (or SB3's pieces of the extra) is missing."""
  if not gymnasium_installed():
    raise ValueError(f"{what} needs the gymnasium extra, which is not installed: {EXTRA}")


def split_name(name: str) -> tuple[str, dict]:
  """``'gymnasium:Hopper-v5{"a": 1}'`` -> ``('Hopper-v5', {'a': 1})``.

  Raises:
    ValueError: no ``gymnasium:`` prefix, no id, or kwargs that are not a JSON object.
  """
  if not name.startswith(PREFIX):
    raise ValueError(f"{name!r} is not a Gymnasium env name (gymnasium:<id>)")
  rest = name[len(PREFIX):]
  env_id, brace, kwargs_text = rest.partition("{")
  if not env_id:
    raise ValueError(f"env {name!r}: no Gymnasium id after {PREFIX!r} (e.g. gymnasium:Hopper-v5)")
  if not brace:
    return env_id, {}
  try:
    kwargs = json.loads("{" + kwargs_text)
  except json.JSONDecodeError as error:
    raise ValueError(f"env {name!r}: its keyword arguments are not a JSON object ({error})") from None
  if not isinstance(kwargs, dict):
    raise ValueError(f"env {name!r}: its keyword arguments must be a JSON object")
  return env_id, kwargs


def join_name(env_id: str, kwargs: dict | None = None) -> str:
  """The canonical env name of ``env_id`` and ``kwargs`` (sorted, compact JSON; none: no braces)."""
  if not kwargs:
    return PREFIX + env_id
  return PREFIX + env_id + json.dumps(kwargs, sort_keys=True, separators=(",", ":"))


def env_argument(env: str, kwargs_json: str | None) -> str:
  """``--env`` with ``--env-kwargs`` (a JSON object) folded into its name (:func:`join_name`); other envs as given.

  Raises:
    ValueError: kwargs for an env that is not Gymnasium's, or not a JSON object.
  """
  if kwargs_json is None:
    return join_name(*split_name(env)) if env.startswith(PREFIX) else env
  if not env.startswith(PREFIX):
    raise ValueError(f"--env-kwargs applies to --env gymnasium:<id> only, not {env!r}")
  try:
    kwargs = json.loads(kwargs_json)
  except json.JSONDecodeError as error:
    raise ValueError(f"--env-kwargs is not JSON ({error})") from None
  if not isinstance(kwargs, dict):
    raise ValueError(f"--env-kwargs must be a JSON object, got {type(kwargs).__name__}")
  env_id, named = split_name(env)
  return join_name(env_id, {**named, **kwargs})


@dataclasses.dataclass(frozen=True)
class GymnasiumSource:
  """One Gymnasium MuJoCo env as the installed Gymnasium defines it.

  Attributes:
    env_id: the registered id, e.g. 'Hopper-v5'.
    class_name: the env class, e.g. 'HopperEnv'.
    kwargs: every constructor argument: the signature's defaults, then the registered kwargs,
      then the caller's (``gymnasium.make``'s order).
    max_episode_steps: the registered time limit (None: none).
    xml_path: the MJCF file ``xml_file`` resolves to.
    version: gymnasium's version.
  """

  env_id: str
  class_name: str
  kwargs: dict[str, Any]
  max_episode_steps: int | None
  xml_path: str
  version: str

  def make(self, **extra):
    """Gymnasium's own env (MuJoCo C), ``gymnasium.make(env_id, **kwargs)``, with its time limit.

    MuJoCo C prints its compiler's warnings (HalfCheetah's deprecated ``settotalmass``, for one) at every
    compile, so a confirmation of 200 episodes would print one 400 times: here each is a Python
    ``UserWarning``, which Python shows once."""
    import gymnasium
    import mujoco

    given = {name: value for name, value in self.kwargs.items() if name != "default_camera_config"}
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda text: warnings.warn(f"MuJoCo, compiling {self.env_id}: {text}", stacklevel=2))
    try:
      return gymnasium.make(self.env_id, **given, **extra)
    finally:
      mujoco.set_mju_user_warning(previous)

  def mj_model(self):
    """The MuJoCo model of ``xml_path``, compiled as Gymnasium compiles it (``MjModel.from_xml_path``;
    a deprecated ``settotalmass`` applied the way MuJoCo's warning names, without its warning)."""
    from mjx_attack.envs.brax_robots import load_total_mass_scaled

    return load_total_mass_scaled(self.xml_path)


def check_version(version: str) -> None:
  """ValueError (one line) unless gymnasium ``version`` is one of :data:`KNOWN_GYMNASIUM`."""
  if ".".join(version.split(".")[:2]) not in KNOWN_GYMNASIUM:
    raise ValueError(f"gymnasium {version} is not a version mjx_attack knows (it knows "
                     f"{', '.join(v + '.x' for v in KNOWN_GYMNASIUM)}): its MuJoCo envs' rewards, observations or "
                     f"resets may differ from the MJX copies; install gymnasium=={KNOWN_GYMNASIUM[-1]}.*")


def read_source(env_id: str, kwargs: dict, known_parameters: dict[str, tuple[str, ...]]) -> GymnasiumSource:
  """The installed Gymnasium's definition of ``env_id`` with ``kwargs`` applied.

  Args:
    env_id: a registered id ('Hopper-v5').
    kwargs: constructor keyword arguments, as ``gymnasium.make`` takes them.
    known_parameters: env class name -> the constructor parameters the MJX copy implements.

  Raises:
    ValueError: gymnasium missing or of an unknown version, an unknown id, an env class without an
      MJX copy, a constructor whose parameters differ from the copy's, or an unknown kwarg.
  """
  require_gymnasium(f"env {PREFIX}{env_id}")
  import gymnasium
  from gymnasium.envs.mujoco.mujoco_env import expand_model_path

  check_version(gymnasium.__version__)
  try:
    spec = gymnasium.spec(env_id)
  except gymnasium.error.Error as error:
    raise ValueError(f"env {PREFIX}{env_id}: {str(error).splitlines()[0]}") from None
  if not isinstance(spec.entry_point, str):
    raise ValueError(f"env {PREFIX}{env_id}: its entry point is not a Gymnasium MuJoCo env class")
  module_name, _, class_name = spec.entry_point.partition(":")
  if class_name not in known_parameters or not (module_name.startswith("gymnasium.envs.mujoco.")
                                                and module_name.endswith("_v5")):
    raise ValueError(f"env {PREFIX}{env_id} ({spec.entry_point}) has no MJX copy here; Gymnasium envs with one: "
                     f"{', '.join(sorted(known_parameters))} (v5)")
  env_class = getattr(importlib.import_module(module_name), class_name)
  parameters = {p.name: p.default for p in inspect.signature(env_class.__init__).parameters.values()
                if p.kind is inspect.Parameter.POSITIONAL_OR_KEYWORD and p.name != "self"}
  if set(parameters) != set(known_parameters[class_name]):
    raise ValueError(f"gymnasium {gymnasium.__version__}'s {class_name} takes {', '.join(sorted(parameters))}, "
                     f"not the arguments its MJX copy implements ({', '.join(sorted(known_parameters[class_name]))})")
  unknown = sorted(set(kwargs) - set(parameters) | set(kwargs) & set(_RENDER_ONLY))
  if unknown:
    allowed = ", ".join(name for name in parameters if name not in _RENDER_ONLY)
    raise ValueError(f"env {PREFIX}{env_id} takes the keyword arguments {allowed}; got {', '.join(unknown)}")
  merged = {**parameters, **dict(spec.kwargs), **kwargs}
  return GymnasiumSource(env_id, class_name, merged, spec.max_episode_steps,
                         expand_model_path(merged["xml_file"]), gymnasium.__version__)
