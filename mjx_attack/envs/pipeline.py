"""A robot's physics on ``mujoco.mjx`` under either implementation: JAX or MuJoCo Warp.

Brax's MJX pipeline builds its model with ``mjx.put_model(mj_model)`` (JAX only)
and its data from that model, so a Brax env cannot step in MuJoCo Warp. Here
the env owns its init and step: :class:`Pipeline` puts the robot's MjModel
(with the env's solver options) on the device in the implementation asked for
and steps it with ``mjx.step``, returning Brax's ``State`` (MJX data plus Brax's
``q``, ``qd``, ``x``, ``xd``) so the env's own reward and observation code and
Brax PPO keep working. :class:`PipelineMixin` plugs it into a Brax
``PipelineEnv`` (its ``pipeline_init`` and ``pipeline_step``).

MuJoCo Warp differs from JAX in two ways the rest of the engine sees:

* Its contact buffers are shared by all the worlds stepped together (they are
  not vmapped), so their size is fixed per batch: :func:`for_batch` gives an env
  whose buffers hold ``n`` rollouts (:meth:`Pipeline.for_worlds`); the evaluator
  sizes every batch it steps. The capacities are upper bounds computed from the
  model (:func:`contacts_per_world`, :func:`constraint_rows_per_world`), so no
  contact or constraint is dropped. An env not sized holds
  :data:`DEFAULT_CONTACTS` contacts (Ant: 16,384 worlds); a bigger vmapped batch
  overflows them, which Warp reports as a broadphase overflow and answers by
  dropping contacts.
* Its Newton solver stops each world at its tolerance, and its line search ends
  early per world; the JAX solver makes every rollout of a vmapped batch pay for
  the slowest one's iterations.

External (contact) forces for a contact cost come from ``mjx.rne_postconstraint``
under JAX and from Warp's ``run_rne_postconstraint`` option, which computes the
same ``cfrc_ext`` at the end of each step's forward pass (:meth:`Pipeline.external_forces`).

A robot whose reference is MuJoCo C (Gymnasium's) asks for MuJoCo C's contact frames
(``mujoco_c_contact_frames``): under JAX its init and step trace inside
:func:`mjx_attack.envs.contact_frames.mujoco_c_contact_frames`; MuJoCo Warp makes C's frames already.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import mujoco
import numpy as np
from brax import base as brax_base
from brax.mjx.base import State
from mujoco import mjx

from mjx_attack.envs.contact_frames import mujoco_c_contact_frames


# --- capacities -------------------------------------------------------------------------------------

# Most contacts one geom pair can make, by (sorted) geom types; pairs not listed (meshes, height fields,
# SDFs) get MuJoCo's per-pair maximum, mjMAXCONPAIR.
_MAX_CONTACTS_PER_PAIR = 50
_G = mujoco.mjtGeom
_PAIR_CONTACTS_BY_TYPE = {
    (_G.mjGEOM_PLANE, _G.mjGEOM_SPHERE): 1, (_G.mjGEOM_PLANE, _G.mjGEOM_CAPSULE): 2,
    (_G.mjGEOM_PLANE, _G.mjGEOM_ELLIPSOID): 1, (_G.mjGEOM_PLANE, _G.mjGEOM_CYLINDER): 4,
    (_G.mjGEOM_PLANE, _G.mjGEOM_BOX): 8, (_G.mjGEOM_SPHERE, _G.mjGEOM_SPHERE): 1,
    (_G.mjGEOM_SPHERE, _G.mjGEOM_CAPSULE): 1, (_G.mjGEOM_SPHERE, _G.mjGEOM_CYLINDER): 1,
    (_G.mjGEOM_SPHERE, _G.mjGEOM_BOX): 1, (_G.mjGEOM_SPHERE, _G.mjGEOM_ELLIPSOID): 1,
    (_G.mjGEOM_CAPSULE, _G.mjGEOM_CAPSULE): 2, (_G.mjGEOM_CAPSULE, _G.mjGEOM_BOX): 2,
    (_G.mjGEOM_CAPSULE, _G.mjGEOM_ELLIPSOID): 1, (_G.mjGEOM_CAPSULE, _G.mjGEOM_CYLINDER): 2,
    (_G.mjGEOM_BOX, _G.mjGEOM_BOX): 8,
}
_PAIR_CONTACTS = {tuple(sorted((int(a), int(b)))): n for (a, b), n in _PAIR_CONTACTS_BY_TYPE.items()}


def _collidable(m: mujoco.MjModel, g1: int, g2: int) -> bool:
  """MuJoCo's default contact filter for a geom pair (contype/conaffinity, same body, parent-child, welded
  static bodies, excluded body pairs)."""
  b1, b2 = int(m.geom_bodyid[g1]), int(m.geom_bodyid[g2])
  if not ((m.geom_contype[g1] & m.geom_conaffinity[g2]) or (m.geom_contype[g2] & m.geom_conaffinity[g1])):
    return False
  w1, w2 = int(m.body_weldid[b1]), int(m.body_weldid[b2])
  if w1 == w2:
    return False  # same body, or bodies welded together (both static: both welded to the world)
  filter_parent = not (m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_FILTERPARENT)
  p1, p2 = int(m.body_weldid[m.body_parentid[w1]]), int(m.body_weldid[m.body_parentid[w2]])
  if filter_parent and w1 != 0 and w2 != 0 and (p1 == w2 or p2 == w1):
    return False
  signature = (min(b1, b2) + 1) << 16 | (max(b1, b2) + 1)
  return signature not in set(int(s) for s in m.exclude_signature)


def contacts_per_world(m: mujoco.MjModel) -> int:
  """An upper bound on the contacts of one world: every collidable geom pair (and explicit ``<pair>``)
  times the most contacts its geom types can make."""
  def most(t1: int, t2: int) -> int:
    key = tuple(sorted((int(t1), int(t2))))
    return _PAIR_CONTACTS.get(key, _MAX_CONTACTS_PER_PAIR)

  total = sum(most(m.geom_type[g1], m.geom_type[g2])
              for g1 in range(m.ngeom) for g2 in range(g1 + 1, m.ngeom) if _collidable(m, g1, g2))
  total += sum(most(m.geom_type[m.pair_geom1[i]], m.geom_type[m.pair_geom2[i]]) for i in range(m.npair))
  return max(int(total), 1)


def constraint_rows_per_world(m: mujoco.MjModel) -> int:
  """An upper bound on one world's constraint rows: every contact at its widest (pyramidal: 2·(condim−1)
  rows, elliptic: condim), every joint and tendon limit, friction loss and equality constraint."""
  condim = int(max(np.max(m.geom_condim, initial=1), np.max(m.pair_dim, initial=1)))
  per_contact = 1 if condim == 1 else (2 * (condim - 1) if m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL else condim)
  equality_rows = {mujoco.mjtEq.mjEQ_CONNECT: 3, mujoco.mjtEq.mjEQ_WELD: 6}
  rows = contacts_per_world(m) * per_contact
  rows += int(np.sum(m.jnt_limited)) + int(np.sum(m.tendon_limited))
  rows += int(np.sum(m.dof_frictionloss > 0)) + int(np.sum(m.tendon_frictionloss > 0))
  rows += sum(equality_rows.get(int(t), 1) for t in m.eq_type)
  return max(rows, 1)


# --- the pipeline -----------------------------------------------------------------------------------

DEFAULT_CONTACTS = 65_536  # the contact buffer of an env not sized for its batch (~12 MB)

def mj_model_of(sys) -> mujoco.MjModel:
  """A copy of a Brax/MJX system's ``mj_model`` with the solver options of ``sys.opt`` (which Brax's env
  constructors and a physics setting change on the system, not on its MjModel)."""
  model = copy.deepcopy(sys.mj_model)
  for field in dataclasses.fields(sys.opt):
    if field.name.startswith("_") or not hasattr(model.opt, field.name):
      continue
    value = np.asarray(getattr(sys.opt, field.name))
    current = getattr(model.opt, field.name)
    if isinstance(current, np.ndarray):
      current[...] = value
    else:
      setattr(model.opt, field.name, type(current)(value.item() if value.ndim == 0 else value))
  return model


@dataclasses.dataclass(frozen=True, eq=False)
class Pipeline:
  """One robot's MJX model in one implementation, and its init and step.

  Attributes:
    mj_model: the MuJoCo C model it was put from (solver options applied).
    impl: 'jax' or 'warp'.
    n_frames: physics steps per env step.
    external_forces_needed: whether :meth:`external_forces` is used (Warp then computes ``cfrc_ext``
      in every step).
    num_worlds: rollouts stepped together that Warp's shared contact buffers hold (JAX: unused); None:
      as many as :data:`DEFAULT_CONTACTS` contacts allow.
    mujoco_c_contact_frames: contact frames as MuJoCo C makes them (JAX: see
      :mod:`mjx_attack.envs.contact_frames`); False: MJX's own.
  """

  mj_model: mujoco.MjModel
  impl: str
  n_frames: int
  external_forces_needed: bool = False
  num_worlds: int | None = None
  mujoco_c_contact_frames: bool = False

  @functools.cached_property
  def model(self) -> mjx.Model:
    """The model on the device (one per robot and implementation, shared by every batch size).

    Made on first use, eagerly even inside a trace (a cached value must hold arrays, not tracers).
    """
    with jax.ensure_compile_time_eval():
      return _put_model(self.mj_model, self.impl, self.external_forces_needed)

  @functools.cached_property
  def _data(self) -> mjx.Data:
    """Blank data to start from (Warp: contact buffers for ``num_worlds`` worlds)."""
    with jax.ensure_compile_time_eval():
      if self.impl == "jax":
        return mjx.make_data(self.model)
      per_world = contacts_per_world(self.mj_model)
      worlds = self.num_worlds if self.num_worlds is not None else max(1, DEFAULT_CONTACTS // per_world)
      return mjx.make_data(self.mj_model, impl="warp", njmax=constraint_rows_per_world(self.mj_model),
                           naconmax=per_world * worlds)

  def for_worlds(self, num_worlds: int) -> "Pipeline":
    """This pipeline with contact buffers for ``num_worlds`` rollouts stepped together (Warp; JAX: itself)."""
    if self.impl == "jax" or num_worlds == self.num_worlds:
      return self
    pipeline = dataclasses.replace(self, num_worlds=num_worlds)
    pipeline.__dict__["model"] = self.model  # cached_property's slot: share the device model
    return pipeline

  def init(self, q: jax.Array, qd: jax.Array, act: jax.Array | None = None, ctrl: jax.Array | None = None) -> State:
    """The state at joint positions ``q`` [nq] and velocities ``qd`` [nv], after one forward pass."""
    data = self._data.replace(qpos=q, qvel=qd)
    if act is not None:
      data = data.replace(act=act)
    if ctrl is not None:
      data = data.replace(ctrl=ctrl)
    with self._collisions():
      return _brax_state(mjx.forward(self.model, data), self.mj_model)

  def step(self, state: State, ctrl: jax.Array) -> State:
    """``n_frames`` physics steps under ``ctrl`` [nu]."""
    def physics_step(data, _):
      return mjx.step(self.model, data), None

    data = _mjx_data(state).replace(ctrl=ctrl)
    with self._collisions():
      data, _ = jax.lax.scan(physics_step, data, (), length=self.n_frames)
    return _brax_state(data, self.mj_model)

  def _collisions(self):
    """The context that init and step trace in: MuJoCo C's contact frames where asked for (JAX)."""
    if self.mujoco_c_contact_frames and self.impl == "jax":
      return mujoco_c_contact_frames()
    return contextlib.nullcontext()

  def external_forces(self, state: State) -> jax.Array:
    """[nbody, 6] ``cfrc_ext`` of the last physics step: the external (contact) force on each body."""
    if not self.external_forces_needed:
      raise ValueError("this pipeline was built without external_forces_needed")
    data = _mjx_data(state)
    if self.impl == "jax":
      data = mjx.rne_postconstraint(self.model, data)
    return data._impl.cfrc_ext


def _put_model(mj_model: mujoco.MjModel, impl: str, external_forces: bool) -> mjx.Model:
  if impl == "jax":
    return mjx.put_model(mj_model)
  model = mjx.put_model(mj_model, impl="warp")
  warp_types = _warp_types()
  # A capped solve ('brax', 'newton4') reaches its iteration limit by design: keep the other overflow warnings.
  quiet = int(model.opt._impl.warn_overflow) & ~int(warp_types.OverflowType.ITERATIONS | warp_types.OverflowType.LS_ITERATIONS)
  return model.tree_replace({"opt._impl.warn_overflow": quiet, "opt._impl.run_rne_postconstraint": external_forces})


def _warp_types():
  from mujoco.mjx.third_party.mujoco_warp._src import types  # MuJoCo Warp's OverflowType

  return types


_DATA_FIELDS = tuple(field.name for field in dataclasses.fields(mjx.Data))


def _mjx_data(state: State) -> mjx.Data:
  """The MJX data inside Brax's state (Brax's extra fields dropped)."""
  return mjx.Data(**{name: getattr(state, name) for name in _DATA_FIELDS})


def _brax_state(data: mjx.Data, mj_model: mujoco.MjModel) -> State:
  """Brax's state of ``data``: q, qd and the bodies' world transforms and velocities (as Brax's pipeline
  computes them); no Brax contact (the envs here read contacts, if at all, from the MJX data)."""
  x = brax_base.Transform(pos=data.xpos[1:], rot=data.xquat[1:])
  cvel = brax_base.Motion(vel=data.cvel[1:, 3:], ang=data.cvel[1:, :3])
  offset = brax_base.Transform.create(pos=data.xpos[1:] - data.subtree_com[np.asarray(mj_model.body_rootid)[1:]])
  xd = offset.vmap().do(cvel)
  return State(q=data.qpos, qd=data.qvel, x=x, xd=xd, contact=None,
               **{name: getattr(data, name) for name in _DATA_FIELDS})


# --- batches ----------------------------------------------------------------------------------------

def _shared_fields() -> frozenset[str]:
  from mujoco.mjx.warp import types as warp_data_types

  return frozenset(warp_data_types.DATA_NON_VMAP)


def _is_warp_data(node: Any) -> bool:
  return type(node).__name__ == "DataWarp"


def map_rollouts(fn: Callable, *trees):
  """``jax.tree.map(fn, *trees)`` over a batch of rollouts (leading axis: rollouts), for any implementation.

  MuJoCo Warp's data holds buffers shared by the whole batch (contacts, counters: not vmapped); they take
  the last tree's value unchanged instead of ``fn`` (they are scratch that every step rewrites).
  """
  def apply(node, *others):
    if not _is_warp_data(node):
      return fn(node, *others)
    shared = _shared_fields()
    fields = {f.name: (getattr(others[-1] if others else node, f.name) if f.name in shared
                       else jax.tree.map(fn, getattr(node, f.name), *(getattr(o, f.name) for o in others)))
              for f in dataclasses.fields(node)}
    return type(node)(**fields)

  return jax.tree.map(apply, *trees, is_leaf=_is_warp_data)


@functools.lru_cache(maxsize=64)
def _for_batch(env, num_rollouts: int):
  return env.for_batch(num_rollouts)


def for_batch(env, num_rollouts: int):
  """``env`` ready to step ``num_rollouts`` rollouts together in one vmapped batch.

  An env whose physics sizes buffers per batch (MuJoCo Warp's shared contact buffers: see
  :meth:`PipelineMixin.for_batch`) gives a resized copy, the same object for the same size; any other env
  is returned as is.
  """
  if not hasattr(env, "for_batch"):
    return env
  try:
    return _for_batch(env, int(num_rollouts))
  except TypeError:  # an unhashable env
    return env.for_batch(int(num_rollouts))


class PipelineMixin:
  """Mixin for a Brax ``PipelineEnv`` on MJX: its physics steps through :class:`Pipeline` in ``impl``.

  Call :meth:`_build_pipeline` once ``self.sys`` has its final solver options. ``external_forces_needed``
  asks Warp to compute ``cfrc_ext`` in every step (for a contact cost); ``mujoco_c_contact_frames`` asks
  for MuJoCo C's contact frames (:class:`Pipeline`).
  """

  _pipeline: Pipeline

  def _build_pipeline(self, impl: str, external_forces_needed: bool = False,
                      mujoco_c_contact_frames: bool = False) -> None:
    self._pipeline = Pipeline(mj_model_of(self.sys), impl, int(self._n_frames), external_forces_needed,
                              mujoco_c_contact_frames=mujoco_c_contact_frames)

  @property
  def impl(self) -> str:
    """The physics implementation the env steps in: 'jax' or 'warp'."""
    return self._pipeline.impl

  def pipeline_init(self, q, qd, act=None, ctrl=None) -> State:
    return self._pipeline.init(q, qd, act, ctrl)

  def pipeline_step(self, pipeline_state: State, action: jax.Array) -> State:
    return self._pipeline.step(pipeline_state, action)

  def for_batch(self, num_rollouts: int):
    """This env with physics buffers for ``num_rollouts`` rollouts stepped together (use :func:`for_batch`)."""
    pipeline = self._pipeline.for_worlds(num_rollouts)
    if pipeline is self._pipeline:
      return self
    env = copy.copy(self)
    env._pipeline = pipeline
    return env
