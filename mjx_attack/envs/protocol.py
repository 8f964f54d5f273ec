"""The env protocol: what a robot must offer to be attacked here.

Any object with these members can be registered (:func:`mjx_attack.envs.register_env`)
and attacked; Brax's ``PipelineEnv`` subclasses have all but the last two already.

Required:
  ``reset(key) -> State``
      One episode's initial state from a PRNG key. Pure: the evaluator jits and
      vmaps it (one key per rollout).
  ``step(state, action [N_a]) -> State``
      One control step under ``action``. Pure. The evaluator passes the
      *perturbed* action a' = a + δ⊙a, so a control cost computed from
      ``action`` is the cost of the perturbed torque signal.
  ``action_size: int``
      N_a, the number of actuators: the length of the policy's action and of δ.
  ``observation_size: int``
      N_s, the length of ``state.obs``. Brax's own property runs ``reset``
      eagerly (a minute of MJX on CPU); put
      :class:`mjx_attack.envs.base.AbstractObservationSize` before the Brax
      class to get it from an abstract trace instead.
  ``State``
      ``brax.envs.base.State`` or any pytree with its fields: ``obs`` [N_s],
      ``reward`` [] (float), ``done`` [] (float; non-zero ends the episode, e.g.
      a fall; the evaluator stops scoring the rollout there), ``metrics``
      (dict of [] floats, the *same keys* at reset and after every step: the
      evaluator's scan carries them).
  Actuator names
      Read from the MJCF when the env has ``sys.mj_model`` (a Brax/MJX system):
      the actuator's name, else the name of the joint it drives. An env without
      one gives an ``actuator_names`` attribute (N_a strings). They key the
      attack δ in ``result.json``.

Optional:
  ``metrics['x_velocity']``
      The forward (+x) speed in m/s; the evaluator's mean speed is NaN without it.
  ``metrics`` named in :data:`mjx_attack.envs.base.REWARD_TERMS`
      Summed per rollout and reported; name a term so only if it means the same
      (forward, ctrl, contact, survive, ctrl_applied).
  ``physics``
      The :class:`~mjx_attack.physics.PhysicsSetting` it steps in; recorded in
      ``result.json``. :class:`mjx_attack.envs.base.PhysicsMixin` sets it.

A registered factory is called as ``factory(physics=..., **reward_overrides)``,
``physics`` a :class:`~mjx_attack.physics.PhysicsSetting` or 'native' (keep the
env's own solver options); it applies the setting to an MJX model
(``PhysicsMixin._set_physics`` does) and raises ValueError for overrides it
does not take.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco

from mjx_attack.envs.base import traced_once


def actuator_names(env) -> tuple[str, ...]:
  """Human names of the actuators, in action order.

  The MJCF actuator name where it has one, else the name of the joint it drives
  (Ant's motors are unnamed: hip_4, ankle_4, hip_1, … in the MJCF's order). An
  env without ``sys.mj_model`` gives its own ``actuator_names`` attribute.

  Raises:
    ValueError: the env has neither, or its names do not match ``action_size``.
  """
  model = getattr(getattr(env, "sys", None), "mj_model", None)
  if model is not None:
    names = []
    for i in range(model.nu):
      name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i)
      if not name:
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, model.actuator_trnid[i, 0]) or f"actuator_{i}"
      names.append(name)
    names = tuple(names)
  elif getattr(env, "actuator_names", None) is not None:
    names = tuple(str(name) for name in env.actuator_names)
  else:
    raise ValueError(f"env {type(env).__name__} has no sys.mj_model to read actuator names from; "
                     "give it an actuator_names attribute (one string per action entry)")
  if len(names) != env.action_size or len(set(names)) != len(names):
    raise ValueError(f"env {type(env).__name__} needs {env.action_size} distinct actuator names, "
                     f"got {list(names)}")
  return names


def check_env(env, name: str = "env") -> None:
  """Checks ``env`` against the protocol above, by an abstract trace of reset and one step (nothing runs).

  Raises:
    ValueError: naming the first member that is missing or of the wrong shape.
  """
  for member in ("reset", "step"):
    if not callable(getattr(env, member, None)):
      raise ValueError(f"{name} ({type(env).__name__}) has no {member}() method; see mjx_attack.envs.protocol")
  action_size = getattr(env, "action_size", None)
  if not isinstance(action_size, int) or action_size < 1:
    raise ValueError(f"{name} ({type(env).__name__}) needs action_size, an integer >= 1, got {action_size!r}")
  actuator_names(env)
  try:
    state = jax.eval_shape(traced_once(env.reset), jax.random.PRNGKey(0))  # the traces the evaluator reuses
    stepped = jax.eval_shape(traced_once(env.step), state, jnp.zeros((action_size,), jnp.float32))
  except Exception as error:  # the env's own error, with context
    raise ValueError(f"{name} ({type(env).__name__}): reset/step cannot be traced: "
                     f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}") from error
  for field in ("obs", "reward", "done", "metrics"):
    if not hasattr(stepped, field):
      raise ValueError(f"{name} ({type(env).__name__}): step's state has no {field!r} field")
  observation_size = env.observation_size
  if state.obs.shape != (observation_size,) or stepped.obs.shape != (observation_size,):
    raise ValueError(f"{name} ({type(env).__name__}): observation_size is {observation_size} but reset gives obs "
                     f"{state.obs.shape} and step {stepped.obs.shape}")
  for field in ("reward", "done"):
    if getattr(stepped, field).shape != ():
      raise ValueError(f"{name} ({type(env).__name__}): step's {field} must be a scalar, "
                       f"got shape {getattr(stepped, field).shape}")
  if set(state.metrics) != set(stepped.metrics):
    raise ValueError(f"{name} ({type(env).__name__}): reset and step metrics differ "
                     f"(only at reset: {sorted(set(state.metrics) - set(stepped.metrics))}, only after a step: "
                     f"{sorted(set(stepped.metrics) - set(state.metrics))}); the evaluator's scan needs one structure")
