"""The joint-torque attack as a Gymnasium ``ActionWrapper``, for your own training or evaluation code.

    import gymnasium
    from mjx_attack.gymnasium_wrapper import JointTorqueAttack
    env = JointTorqueAttack(gymnasium.make("Hopper-v5"), delta)     # delta: result.json's best δ, in action order

Each action ``a`` the agent takes reaches the robot as ``a' = a + δ⊙a`` (the threat model the MJX search
optimizes), before MuJoCo clamps it to the actuators' control range as it does any action.
"""

from __future__ import annotations

import gymnasium
import numpy as np


class JointTorqueAttack(gymnasium.ActionWrapper):
  """Scales each action entry by ``1 + δ_i``: a joint-torque fault of relative size δ on each actuator."""

  def __init__(self, env: gymnasium.Env, delta):
    super().__init__(env)
    delta = np.asarray(delta, np.float64).ravel()
    shape = env.action_space.shape
    if shape is None or delta.shape != (int(np.prod(shape)),):
      raise ValueError(f"δ has {delta.size} entries but the env's actions have shape {shape}")
    self.delta = delta.reshape(shape)

  def action(self, action):
    """``a + δ⊙a``."""
    action = np.asarray(action)
    return (action + self.delta * action).astype(action.dtype)
