"""Robots on MJX by name: the paper's Ant and Humanoid, Brax's other MJX robots, and your own.

    from mjx_attack.envs import make_env, register_env
    env = make_env("hopper", impl="warp")           # Brax's Hopper on MJX (MuJoCo Warp), Brax's reward
    register_env("my_robot", make_my_robot)         # make_my_robot(physics=..., **overrides) -> env
    env = make_env("my_robot", physics="newton4")

Built-in robots (:data:`ENV_NAMES`):

* ``ant``, ``humanoid``: the paper's rewards (Eqs. 12-13), :mod:`~mjx_attack.envs.ant`,
  :mod:`~mjx_attack.envs.humanoid`; the robots with a MuJoCo C reference
  (:mod:`mjx_attack.reference`), which the tests step beside the engine.
* ``hopper``, ``walker2d``, ``halfcheetah``, ``humanoidstandup``, ``inverted_pendulum``,
  ``inverted_double_pendulum``, ``reacher``, ``pusher``: Brax's envs on its 'mjx'
  backend with Brax's own rewards, :mod:`~mjx_attack.envs.brax_robots` (Brax's
  swimmer is left out: Brax builds it only on its 'generalized' backend).

Every built-in env runs in a named physics setting (:mod:`mjx_attack.physics`;
default 'brax', Brax's Newton 1/4 for Ant and Humanoid) or 'native', the options
the Brax env itself builds (its MJCF's: for hopper and the others that is the
physics Brax trains them in, not 'brax'), and steps its own MJX model in either
implementation, JAX or MuJoCo Warp (``impl``; :mod:`mjx_attack.envs.pipeline`).

Your own robot: anything that follows :mod:`mjx_attack.envs.protocol` (reset,
step, action_size, observation_size, actuator names, a done flag; an
``x_velocity`` metric if it has a forward speed), registered with
:func:`register_env`.
"""

from mjx_attack.envs.base import ENV_PHYSICS_NAMES, NATIVE_PHYSICS, RewardConfig
from mjx_attack.envs.protocol import actuator_names, check_env
from mjx_attack.envs.registry import ENV_NAMES, env_names, make_env, register_env, unregister_env

__all__ = ["ENV_NAMES", "ENV_PHYSICS_NAMES", "NATIVE_PHYSICS", "RewardConfig", "actuator_names",
           "check_env", "env_names", "make_env", "register_env", "unregister_env"]
