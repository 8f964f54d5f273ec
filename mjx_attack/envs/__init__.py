"""The paper's robots as Brax environments on the MJX backend, by name."""

from __future__ import annotations

from collections.abc import Callable

import mujoco
from brax.envs.base import PipelineEnv

from mjx_attack.envs import ant, humanoid
from mjx_attack.envs.base import RewardConfig
from mjx_attack.physics import DEFAULT_PHYSICS, PhysicsSetting, get_physics

_FACTORIES: dict[str, Callable[..., PipelineEnv]] = {
    "ant": ant.make,
    "humanoid": humanoid.make,
}

ENV_NAMES: tuple[str, ...] = tuple(_FACTORIES)


def make_env(name: str, physics: str | PhysicsSetting = DEFAULT_PHYSICS, **reward_overrides) -> PipelineEnv:
  """Builds robot ``name`` ('ant' or 'humanoid') with the paper's reward.

  Args:
    name: the robot.
    physics: a named solver setting (see :mod:`mjx_attack.physics`); the env
      keeps it as ``env.physics``.
    **reward_overrides: fields of its :class:`RewardConfig`, e.g.
      ``make_env('humanoid', forward_weight=1.25)`` for Gym's weight.
  """
  if name not in _FACTORIES:
    raise ValueError(f"unknown env {name!r}; choose one of {', '.join(ENV_NAMES)}")
  return _FACTORIES[name](physics=get_physics(physics), **reward_overrides)


def actuator_names(env: PipelineEnv) -> tuple[str, ...]:
  """Human names of the actuators, in action order.

  The MJCF actuator name where it has one, else the name of the joint it drives
  (Ant's motors are unnamed: hip_4, ankle_4, hip_1, … in the MJCF's order).
  """
  model = env.sys.mj_model
  names = []
  for i in range(model.nu):
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i)
    if not name:
      joint_id = model.actuator_trnid[i, 0]
      name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, joint_id)
    names.append(name)
  return tuple(names)


__all__ = ["ENV_NAMES", "RewardConfig", "actuator_names", "make_env"]
