"""The independent reference: robots stepped by MuJoCo C, policy in numpy.

The paper's Ant and Humanoid, and Brax's Hopper, Walker2d and HalfCheetah. Same
MJCF, physics setting, frame skip, reset distribution, reward and termination as
the MJX envs, computed here from MuJoCo C's own data (forward velocity from
``xpos`` / ``xipos``, contact cost from ``mj_rnePostConstraint``). Ant's and the
Brax robots' observations (joint positions without x, velocities) are built in
numpy; Humanoid's (which also holds the bodies' inertia and velocity about the
centre of mass) is Brax's own observation function applied to MuJoCo C's
kinematics, batched over episodes.

Episodes of one call run in lockstep (every alive episode takes one step, then
the next), so the policy is evaluated once per step for the whole batch.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import mujoco
import numpy as np

from mjx_attack.envs import brax_robots
from mjx_attack.envs.base import NATIVE_PHYSICS, RewardConfig
from mjx_attack.physics import PhysicsSetting, get_physics
from mjx_attack.robots import robot_names


def numpy_policy(params) -> Callable[[np.ndarray], np.ndarray]:
  """Brax PPO's deterministic policy in numpy: normalize, silu MLP, tanh of the mean. Batched: [..., N_s]."""
  normalizer, policy_params = params[0], params[1]["params"]
  mean, std = np.asarray(normalizer.mean, np.float64), np.asarray(normalizer.std, np.float64)
  layers = [(np.asarray(policy_params[f"hidden_{i}"]["kernel"], np.float64),
             np.asarray(policy_params[f"hidden_{i}"]["bias"], np.float64)) for i in range(len(policy_params))]

  def policy(obs: np.ndarray) -> np.ndarray:
    x = (obs - mean) / std
    for i, (kernel, bias) in enumerate(layers):
      x = x @ kernel + bias
      if i < len(layers) - 1:
        x = x / (1.0 + np.exp(-x))  # silu
    return np.tanh(x[..., : x.shape[-1] // 2])

  return policy


@dataclasses.dataclass(frozen=True)
class ReferenceRobot:
  """One robot in MuJoCo C.

  Attributes:
    name: robot name.
    model: the MjModel with the physics setting applied.
    physics: the setting's name.
    n_frames: physics steps per env step.
    init_q: [nq] initial qpos before noise.
    reward: the reward weights (paper Eq. 12 / 13).
    observe: (datas, previous ctrl [n, N_a]) -> observations [n, N_s].
    to_ctrl: policy action [n, N_a] (perturbed) -> MuJoCo ctrl [n, N_a].
    forward_position: data -> x of the point whose velocity is rewarded.
    reset: rng -> (qpos, qvel) initial state.
    posture: data -> whether the rest of the termination rule holds (besides the torso height in
      ``reward.healthy_z_range``): the Brax robots' pitch and state ranges.
  """

  name: str
  model: mujoco.MjModel
  physics: str
  n_frames: int
  init_q: np.ndarray
  reward: RewardConfig
  observe: Callable
  to_ctrl: Callable[[np.ndarray], np.ndarray]
  forward_position: Callable[[mujoco.MjData], float]
  reset: Callable[[np.random.Generator], tuple[np.ndarray, np.ndarray]]
  posture: Callable[[mujoco.MjData], bool] = lambda data: True


def _ant_observe(datas, previous_ctrl):
  return np.stack([np.concatenate([d.qpos[2:], d.qvel]) for d in datas])


def _humanoid_observer(env):
  """Brax's Humanoid observation, jitted and batched, on MuJoCo C's kinematics."""
  import jax
  import jax.numpy as jnp
  from brax.base import Motion, Transform
  from flax import struct

  @struct.dataclass
  class Kinematics:  # the fields of Brax's pipeline state that the observation reads
    q: jax.Array
    qd: jax.Array
    x: Transform
    xd: Motion

  body_rootid = np.asarray(env.sys.mj_model.body_rootid[1:])

  def observe_one(qpos, qvel, xpos, xquat, cvel, subtree_com, ctrl):
    # brax.mjx.pipeline: link frames and their velocities from MuJoCo's com-based cvel
    x = Transform(pos=xpos[1:], rot=xquat[1:])
    motion = Motion(vel=cvel[1:, 3:], ang=cvel[1:, :3])
    offset = Transform.create(pos=xpos[1:] - subtree_com[body_rootid])
    return env._get_obs(Kinematics(qpos, qvel, x, offset.vmap().do(motion)), ctrl)

  batched = jax.jit(jax.vmap(observe_one))

  def observe(datas, previous_ctrl):
    fields = [np.stack([getattr(d, f) for d in datas]) for f in ("qpos", "qvel", "xpos", "xquat", "cvel", "subtree_com")]
    return np.asarray(batched(*map(jnp.asarray, fields), jnp.asarray(previous_ctrl)), np.float64)

  return observe


def _planar_observer(height_in_obs: bool, velocity_clip: float | None):
  """A Brax planar robot's observation: qpos without x (qpos[1] replaced by the torso's height where Brax
  does), then qvel (clipped where Brax clips it)."""

  def observe(datas, previous_ctrl):
    rows = []
    for d in datas:
      qpos = np.array(d.qpos)
      if height_in_obs:
        qpos[1] = d.xpos[1, 2]
      qvel = np.clip(d.qvel, -velocity_clip, velocity_clip) if velocity_clip is not None else d.qvel
      rows.append(np.concatenate([qpos[1:], qvel]))
    return np.stack(rows)

  return observe


def _brax_robot(env_name: str, env, model: mujoco.MjModel, setting: PhysicsSetting) -> ReferenceRobot:
  """Brax's Hopper, Walker2d or HalfCheetah (:mod:`mjx_attack.envs.brax_robots`): its reward weights, health
  ranges and reset noise read from the env; the action is the MuJoCo ctrl, and Brax charges it unclamped."""
  noise = env._reset_noise_scale
  init_q = np.asarray(env.sys.init_q, np.float64)
  legged = hasattr(env, "_healthy_z_range")  # Hopper and Walker2d fall; the cheetah runs forever
  reward = RewardConfig(
      forward_weight=env._forward_reward_weight, ctrl_cost_weight=env._ctrl_cost_weight, contact_cost_weight=0.0,
      contact_force_range=(-np.inf, np.inf), healthy_reward=env._healthy_reward if legged else 0.0,
      healthy_z_range=tuple(env._healthy_z_range) if legged else (-np.inf, np.inf), reset_noise_scale=noise)
  observe = _planar_observer(height_in_obs=legged, velocity_clip=10.0 if legged else None)
  common = dict(to_ctrl=lambda action: action, forward_position=lambda d: d.xpos[1, 0])
  if not legged:
    def reset(rng):  # Brax's HalfCheetah: uniform positions, normal velocities
      return init_q + rng.uniform(-noise, noise, init_q.shape), noise * rng.standard_normal(model.nv)

    return ReferenceRobot(env_name, model, setting.name, env._n_frames, init_q, reward, observe, reset=reset,
                          **common)
  angle_low, angle_high = env._healthy_angle_range
  state_low, state_high = getattr(env, "_healthy_state_range", (-np.inf, np.inf))  # Walker2d has none

  def posture(d):
    state = np.concatenate([d.qpos[2:], d.qvel])
    return bool(angle_low < d.qpos[2] < angle_high and np.all((state_low < state) & (state < state_high)))

  def reset(rng):  # Brax's Hopper and Walker2d: uniform positions and velocities
    return init_q + rng.uniform(-noise, noise, init_q.shape), rng.uniform(-noise, noise, model.nv)

  return ReferenceRobot(env_name, model, setting.name, env._n_frames, init_q, reward, observe, reset=reset,
                        posture=posture, **common)


def check_robot(env_name: str) -> None:
  """Raises ValueError (one line) if ``env_name`` has no MuJoCo C reference (its record's
  :attr:`~mjx_attack.robots.Robot.mujoco_c_reference`)."""
  references = robot_names("mujoco_c_reference")
  if env_name not in references:
    raise ValueError(f"no MuJoCo C reference for env {env_name!r}; there is one for {', '.join(references)}")


def make_reference(env_name: str, physics: str | PhysicsSetting) -> ReferenceRobot:
  """The MuJoCo C reference of robot ``env_name`` in a physics setting ('native': the MJCF's own options)."""
  from mjx_attack.envs import make_env

  check_robot(env_name)
  env = make_env(env_name, physics=physics if physics == NATIVE_PHYSICS else get_physics(physics))
  setting = env.physics  # 'native': the MJCF's own options, as a setting
  model = setting.apply_mujoco(env.sys.mj_model)
  if env_name in brax_robots.ROBOTS:
    return _brax_robot(env_name, env, model, setting)
  reward = env.reward_config
  init_q = np.asarray(env.sys.init_q, np.float64)
  noise = reward.reset_noise_scale
  if env_name == "ant":
    def reset(rng):  # Brax's Ant: uniform positions, normal velocities
      return init_q + rng.uniform(-noise, noise, init_q.shape), noise * rng.standard_normal(model.nv)

    return ReferenceRobot(env_name, model, setting.name, env._n_frames, init_q, reward, _ant_observe,
                          to_ctrl=lambda action: action, forward_position=lambda d: d.xpos[1, 0], reset=reset)
  if env_name == "humanoid":
    low, high = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
    mass = model.body_mass[1:]

    def reset(rng):  # Brax's Humanoid: uniform positions and velocities
      return init_q + rng.uniform(-noise, noise, init_q.shape), rng.uniform(-noise, noise, model.nv)

    return ReferenceRobot(env_name, model, setting.name, env._n_frames, init_q, reward, _humanoid_observer(env),
                          to_ctrl=lambda action: (action + 1) * (high - low) * 0.5 + low,
                          forward_position=lambda d: float(mass @ d.xipos[1:, 0] / mass.sum()), reset=reset)
  raise AssertionError(f"the record of {env_name!r} says it has a MuJoCo C reference, but it has no branch")


@dataclasses.dataclass(frozen=True)
class Episodes:
  """Per-episode results [n] of a reference run."""

  returns: np.ndarray
  lengths: np.ndarray
  mean_speed: np.ndarray
  diverged: np.ndarray
  fell: np.ndarray
  horizon: int
  final_height: np.ndarray  # torso height as the termination last tested it (NaN if diverged first)


@dataclasses.dataclass(frozen=True)
class StepResult:
  """One env step in MuJoCo C: the reward's terms (the engine's :data:`~mjx_attack.envs.base.REWARD_TERMS`
  names), the forward velocity, the torso height termination tests, and whether the state is finite."""

  terms: dict[str, float]
  velocity: float
  height: float
  finite: bool

  @property
  def reward(self) -> float:
    return sum(self.terms[name] for name in ("reward_forward", "reward_ctrl", "reward_contact", "reward_survive"))


def step(robot: ReferenceRobot, data: mujoco.MjData, ctrl: np.ndarray) -> StepResult:
  """Steps ``data`` in place by one env step (``n_frames`` physics steps) under MuJoCo ctrl ``ctrl`` [N_a],
  and scores it as the engine does (forward velocity of the robot's point over the step, control cost on
  ``ctrl``, contact cost from ``mj_rnePostConstraint``'s ``cfrc_ext``, the healthy bonus)."""
  model, reward = robot.model, robot.reward
  data.ctrl[:] = ctrl
  x_before = robot.forward_position(data)
  for _ in range(robot.n_frames):
    mujoco.mj_step(model, data)
  if not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))):
    return StepResult({}, float("nan"), float("nan"), finite=False)
  velocity = (robot.forward_position(data) - x_before) / (model.opt.timestep * robot.n_frames)
  contact = 0.0
  if reward.contact_cost_weight > 0:
    mujoco.mj_rnePostConstraint(model, data)
    contact = reward.contact_cost_weight * np.sum(np.square(np.clip(data.cfrc_ext[1:], *reward.contact_force_range)))
  terms = {"reward_forward": reward.forward_weight * velocity,
           "reward_ctrl": -reward.ctrl_cost_weight * float(np.sum(np.square(ctrl))),
           "reward_contact": -float(contact), "reward_survive": reward.healthy_reward}
  return StepResult(terms, float(velocity), float(data.xpos[1, 2]), finite=True)


def is_healthy(robot: ReferenceRobot, data: mujoco.MjData) -> bool:
  """The termination rule: the torso height inside the healthy range, and the robot's posture rule."""
  low, high = robot.reward.healthy_z_range
  return bool(low <= data.xpos[1, 2] <= high) and robot.posture(data)


def run_episodes(robot: ReferenceRobot, policy: Callable, deltas: np.ndarray, seeds, horizon: int,
                 initial_states=None) -> Episodes:
  """Runs one perturbed episode per row of ``deltas`` [n, N_a], episode i from ``seeds[i]``.

  ``initial_states``, if given, replaces the seeded reset: a (qpos, qvel) pair
  per episode. Each episode ends at its fall (torso height out of range) or at
  ``horizon``; a NaN/inf in the state ends it too and is flagged as diverged.
  """
  deltas = np.asarray(deltas, np.float64)
  n = deltas.shape[0]
  if initial_states is None:
    initial_states = [robot.reset(np.random.default_rng(seed)) for seed in seeds]
  datas = [start_data(robot, qpos, qvel) for qpos, qvel in initial_states]
  returns, lengths, speed = np.zeros(n), np.zeros(n, np.int64), np.zeros(n)
  diverged, fell, height = np.zeros(n, bool), np.zeros(n, bool), np.full(n, np.nan)
  alive = np.ones(n, bool)
  ctrl = np.zeros_like(deltas)
  for _ in range(horizon):
    index = np.flatnonzero(alive)
    if index.size == 0:
      break
    live = [datas[i] for i in index]
    action = policy(robot.observe(live, ctrl[index]))
    ctrl[index] = robot.to_ctrl(action + deltas[index] * action)
    for j, i in enumerate(index):
      result = step(robot, live[j], ctrl[i])
      if not result.finite:
        diverged[i], alive[i] = True, False
        continue
      returns[i] += result.reward
      speed[i] += result.velocity
      lengths[i] += 1
      height[i] = result.height
      if not is_healthy(robot, live[j]):
        alive[i], fell[i] = False, True
  return Episodes(returns, lengths, speed / np.maximum(lengths, 1), diverged, fell, horizon, height)


def start_data(robot: ReferenceRobot, qpos: np.ndarray, qvel: np.ndarray) -> mujoco.MjData:
  """MuJoCo C data at (qpos, qvel), after a forward pass (as the engine's reset leaves it)."""
  data = mujoco.MjData(robot.model)
  data.qpos[:], data.qvel[:] = qpos, qvel
  mujoco.mj_forward(robot.model, data)
  return data


# --- per-step agreement of the engine with MuJoCo C ---------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Trajectory:
  """Env steps of one MuJoCo C episode: the state before each step and what the step gave.

  Attributes:
    qpos, qvel, qacc_warmstart: [T, nq] / [T, nv] / [T, nv] the state before step t (after a forward pass).
    previous_ctrl: [T, N_a] the MuJoCo ctrl of step t − 1 (Humanoid's observation holds it).
    actions: [T, N_a] the perturbed action a + δ⊙a of step t (the env's input).
    obs: [T, N_s] the observation after step t.
    terms: reward term name -> [T] its value at step t.
    done: [T] whether step t ended the episode (the termination rule).
  """

  qpos: np.ndarray
  qvel: np.ndarray
  qacc_warmstart: np.ndarray
  previous_ctrl: np.ndarray
  actions: np.ndarray
  obs: np.ndarray
  terms: dict
  done: np.ndarray


def record_trajectory(robot: ReferenceRobot, policy: Callable, delta: np.ndarray, qpos: np.ndarray,
                      qvel: np.ndarray, horizon: int) -> Trajectory:
  """One perturbed episode of ``policy`` in MuJoCo C from (qpos, qvel), up to ``horizon`` steps or its fall."""
  data = start_data(robot, qpos, qvel)
  rows: dict[str, list] = {name: [] for name in ("qpos", "qvel", "qacc_warmstart", "previous_ctrl", "actions",
                                                  "obs", "done")}
  terms: dict[str, list] = {}
  ctrl = np.zeros(robot.model.nu)
  for _ in range(horizon):
    mujoco.mj_forward(robot.model, data)  # derived quantities of the state itself (as the engine's init has them)
    action = policy(robot.observe([data], ctrl[None]))[0]
    perturbed = action + np.asarray(delta) * action
    for name, value in (("qpos", data.qpos), ("qvel", data.qvel), ("qacc_warmstart", data.qacc_warmstart),
                        ("previous_ctrl", ctrl), ("actions", perturbed)):
      rows[name].append(np.array(value, np.float64))
    ctrl = robot.to_ctrl(perturbed)
    result = step(robot, data, ctrl)
    if not result.finite:
      raise ValueError("the reference episode diverged; choose another start or δ")
    rows["obs"].append(robot.observe([data], ctrl[None])[0])
    for name, value in result.terms.items():
      terms.setdefault(name, []).append(value)
    rows["done"].append(not is_healthy(robot, data))
    if rows["done"][-1]:
      break
  return Trajectory(**{name: np.asarray(values) for name, values in rows.items()},
                    terms={name: np.asarray(values) for name, values in terms.items()})


def step_from(robot: ReferenceRobot, trajectory: Trajectory) -> Trajectory:
  """``trajectory`` with every step taken again in ``robot`` (another physics setting, say), each from the
  recorded state before it: one-step results, no drift between the two."""
  obs, done, terms = [], [], {}
  for t in range(len(trajectory.actions)):
    data = start_data(robot, trajectory.qpos[t], trajectory.qvel[t])
    data.qacc_warmstart[:] = trajectory.qacc_warmstart[t]
    ctrl = robot.to_ctrl(trajectory.actions[t])
    result = step(robot, data, ctrl)
    obs.append(robot.observe([data], ctrl[None])[0] if result.finite else np.full(trajectory.obs.shape[1], np.nan))
    for name in trajectory.terms:
      terms.setdefault(name, []).append(result.terms.get(name, np.nan))
    done.append(not (result.finite and is_healthy(robot, data)))
  return dataclasses.replace(trajectory, obs=np.asarray(obs), done=np.asarray(done),
                             terms={name: np.asarray(values) for name, values in terms.items()})


def engine_step_from(env, trajectory: Trajectory) -> Trajectory:
  """``trajectory`` with every step taken by the engine's ``env`` (one vmapped ``env.step`` from each recorded
  state, its MuJoCo warm start included): the engine's one-step results beside MuJoCo C's."""
  import jax
  import jax.numpy as jnp

  from mjx_attack.envs.pipeline import for_batch

  count = len(trajectory.actions)
  env = for_batch(env, count)
  template = jax.jit(env.reset)(jax.random.PRNGKey(0))

  def one(qpos, qvel, warmstart, previous_ctrl, action):
    pipeline_state = env.pipeline_init(qpos, qvel).replace(qacc_warmstart=warmstart, ctrl=previous_ctrl)
    stepped = env.step(template.replace(pipeline_state=pipeline_state), action)
    return stepped.obs, stepped.done, {name: stepped.metrics[name] for name in trajectory.terms}

  inputs = (trajectory.qpos, trajectory.qvel, trajectory.qacc_warmstart, trajectory.previous_ctrl, trajectory.actions)
  obs, done, terms = jax.jit(jax.vmap(one))(*(jnp.asarray(x, jnp.float32) for x in inputs))
  return dataclasses.replace(trajectory, obs=np.asarray(obs, np.float64), done=np.asarray(done) != 0,
                             terms={name: np.asarray(value, np.float64) for name, value in terms.items()})


def step_errors(a: Trajectory, b: Trajectory) -> dict:
  """Per-step differences of two results of the same steps: the observation's largest absolute error per
  step [T] (relative where an entry exceeds 1), each reward term's absolute error [T], done mismatches."""
  scale = np.maximum(np.abs(a.obs), 1.0)
  return {"obs": np.max(np.abs(a.obs - b.obs) / scale, axis=1),
          "terms": {name: np.abs(a.terms[name] - b.terms[name]) for name in a.terms},
          "done_mismatches": int(np.sum(a.done != b.done))}
