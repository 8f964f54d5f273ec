"""Robots by name: the built-in ones and any a user registers.

    make_env("hopper", physics="native")             # a built-in robot
    register_env("my_robot", make_my_robot)           # factory(physics=..., **reward_overrides) -> env
    make_env("my_robot", physics="brax")

Built in: the paper's Ant and Humanoid (its rewards, :mod:`mjx_attack.envs.ant`,
:mod:`~mjx_attack.envs.humanoid`) and Brax's other robots that run on MJX with
Brax's rewards (:mod:`mjx_attack.envs.brax_robots`). What a registered env must
offer is :mod:`mjx_attack.envs.protocol`; :func:`make_env` checks a user env
against it (an abstract trace of reset and one step) every time it builds one.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable

from mjx_attack.envs import ant, brax_robots, humanoid
from mjx_attack.envs.base import NATIVE_PHYSICS, resolve_env_physics
from mjx_attack.envs.gymnasium_source import PREFIX as GYMNASIUM_PREFIX
from mjx_attack.envs.protocol import check_env
from mjx_attack.physics import DEFAULT_PHYSICS, PhysicsSetting, resolve_impl

EnvFactory = Callable[..., object]  # (physics=PhysicsSetting | 'native', [impl='jax' | 'warp'], **overrides) -> env

_BUILT_IN: dict[str, EnvFactory] = {
    "ant": ant.make,
    "humanoid": humanoid.make,
    **{name: functools.partial(brax_robots.make, name) for name in brax_robots.ROBOTS},
}
ENV_NAMES: tuple[str, ...] = tuple(_BUILT_IN)  # the built-in robots; env_names() adds registered ones
_REGISTERED: dict[str, EnvFactory] = {}


def env_names() -> tuple[str, ...]:
  """Every robot :func:`make_env` knows now: the built-in ones, then the registered ones."""
  return (*ENV_NAMES, *_REGISTERED)


def _takes(factory: EnvFactory, argument: str) -> bool:
  try:
    parameters = inspect.signature(factory).parameters.values()
  except (TypeError, ValueError):  # not introspectable (a C function): trust it
    return True
  return any(p.name == argument or p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters)


def register_env(name: str, factory: EnvFactory, *, replace: bool = False) -> None:
  """Makes ``make_env(name, physics=..., **reward_overrides)`` call ``factory`` with those arguments.

  Args:
    name: the robot's name (``--env`` on the command line of a script that registers it).
    factory: ``factory(physics=..., **reward_overrides) -> env``, ``env`` following
      :mod:`mjx_attack.envs.protocol`; ``physics`` is a :class:`PhysicsSetting` or 'native'.
    replace: allow replacing an env registered earlier under ``name``.

  Raises:
    ValueError: a bad name, a built-in or taken name, or a factory without a ``physics`` argument.
  """
  if not isinstance(name, str) or not name or name != name.strip():
    raise ValueError(f"env name must be a non-empty string without surrounding spaces, got {name!r}")
  if name in _BUILT_IN:
    raise ValueError(f"env {name!r} is built in; register yours under another name")
  if name in _REGISTERED and not replace:
    raise ValueError(f"env {name!r} is already registered; pass replace=True to replace it")
  if not callable(factory):
    raise ValueError(f"the factory of env {name!r} must be callable, got {type(factory).__name__}")
  if not _takes(factory, "physics"):
    raise ValueError(f"the factory of env {name!r} must take a physics= argument "
                     "(a PhysicsSetting or 'native'; apply it with mjx_attack.envs.base.PhysicsMixin)")
  _REGISTERED[name] = factory


def unregister_env(name: str) -> None:
  """Forgets an env :func:`register_env` added (built-in ones stay)."""
  if name not in _REGISTERED:
    raise ValueError(f"env {name!r} is not a registered env; registered: {', '.join(_REGISTERED) or 'none'}")
  del _REGISTERED[name]


def is_env_name(name: str) -> bool:
  """Whether ``name`` names a robot :func:`make_env` can build: one of :func:`env_names` or 'gymnasium:<id>'."""
  return name in env_names() or name.startswith(GYMNASIUM_PREFIX)


def make_env(name: str, physics: str | PhysicsSetting | None = None, impl: str | None = None,
             **reward_overrides):
  """Builds robot ``name`` in a physics setting and MJX implementation.

  Args:
    name: one of :func:`env_names` ('ant', 'humanoid', 'hopper', … or a registered one).
    physics: a named solver setting (see :mod:`mjx_attack.physics`), a
      :class:`PhysicsSetting`, or 'native' (the env's own solver options); None: 'brax' for the
      built-in robots, 'native' for Gymnasium's ('gymnasium:Hopper-v5', :mod:`~mjx_attack.envs.gymnasium_robots`,
      whose ``reward_overrides`` are its constructor's keyword arguments); the
      env keeps it as ``env.physics``. To attack a policy in the solve it was
      trained in, as the CLI does, pass ``policy_physics(policy)`` (the shipped
      Ant: 'newton4').
    impl: 'jax' or 'warp' (MuJoCo Warp); None: :func:`~mjx_attack.physics.default_impl` (Warp on a
      CUDA GPU when warp-lang is installed, else JAX). The env keeps it as ``env.physics.impl``. A
      registered factory without an ``impl`` argument builds its env as it does.
    **reward_overrides: for Ant and Humanoid fields of their :class:`RewardConfig`,
      e.g. ``make_env('humanoid', forward_weight=1.25)`` for Gym's weight; for
      Brax's robots the arguments of Brax's constructor, e.g.
      ``make_env('hopper', ctrl_cost_weight=1e-2)``; for a registered env its factory's.

  Raises:
    ValueError: an unknown name, physics setting, implementation or override, 'warp' without
      warp-lang, or a registered env that does not follow :mod:`mjx_attack.envs.protocol`.
  """
  if name.startswith(GYMNASIUM_PREFIX):
    from mjx_attack.envs import gymnasium_robots

    physics = resolve_env_physics(NATIVE_PHYSICS if physics is None else physics)
    return gymnasium_robots.make(name, physics=physics, impl=resolve_impl(impl), **reward_overrides)
  physics = DEFAULT_PHYSICS if physics is None else physics
  factory = _BUILT_IN.get(name) or _REGISTERED.get(name)
  if factory is None:
    raise ValueError(f"unknown env {name!r}; choose one of {', '.join(env_names())}")
  physics = resolve_env_physics(physics)
  if _takes(factory, "impl"):
    env = factory(physics=physics, impl=resolve_impl(impl), **reward_overrides)
  elif impl not in (None, "jax"):
    raise ValueError(f"env {name!r}: its factory takes no impl= argument, so it cannot be built in {impl!r}")
  else:
    env = factory(physics=physics, **reward_overrides)
  if name in _REGISTERED:
    check_env(env, f"env {name!r}")
  return env
