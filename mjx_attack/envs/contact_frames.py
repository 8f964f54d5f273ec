"""Contact frames as MuJoCo C makes them, for MJX's JAX implementation.

A contact's frame (normal, two tangents) orients the friction pyramid of a pyramidal cone: the same
contact force splits into different edge forces, and the solve gives a different friction force, when
the tangents are rotated. MuJoCo C's plane-capsule collision passes the capsule's axis as the tangent
hint to ``mju_makeFrame``, which projects it onto the plane whatever its angle to the normal (the hint
is replaced only when it is shorter than 0.5, and the axis has length 1). MJX's JAX ``plane_capsule``
tests the *projected* axis against 0.5 instead and falls back to the world's y axis whenever the
capsule is within 30° of the plane's normal: a leg that points steeply down (Ant-v5's ankles) gets a
friction pyramid rotated against MuJoCo C's, and its steps drift apart (MuJoCo Warp makes C's frame).

:func:`mujoco_c_contact_frames` gives traces made inside it MuJoCo C's plane-capsule frame. The
collision driver looks its functions up while a step is traced, so the choice lives in the traced
function only: robots whose reference is MuJoCo C (Gymnasium's) trace under it; robots whose reference
is Brax's MJX env keep MJX's own frames. Tracing is not thread-safe under it (it swaps one table entry
for the duration of the ``with``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import jax
import jax.numpy as jnp
from mujoco.mjx._src import collision_driver, collision_primitive
from mujoco.mjx._src.collision_types import Collision, GeomInfo
from mujoco.mjx._src.types import GeomType

_PLANE_CAPSULE = (GeomType.PLANE, GeomType.CAPSULE)
_PARALLEL = 1e-12  # squared length below which a projected hint is parallel to the normal


def _tangent(normal: jax.Array, hint: jax.Array) -> jax.Array:
  """``mju_makeFrame``'s first tangent: ``hint`` (replaced by y, or z where the normal is near y, when
  shorter than 0.5) made orthogonal to ``normal`` and normalized. A hint parallel to the normal becomes
  x, as C's ``mju_normalize3`` makes a zero vector, here projected so the frame stays orthonormal (y where
  the normal is x), as MuJoCo Warp does."""
  near_y = (-0.5 < normal[1]) & (normal[1] < 0.5)
  x, y, z = jnp.eye(3)
  hint = jnp.where(jnp.dot(hint, hint) < 0.25, jnp.where(near_y, y, z), hint)

  def project(vector):
    return vector - normal * jnp.dot(normal, vector)

  tangent = project(hint)
  for fallback in (x, y):
    tangent = jnp.where(jnp.dot(tangent, tangent) < _PARALLEL, project(fallback), tangent)
  return tangent / jnp.linalg.norm(tangent)


@collision_primitive.collider(ncon=2)
def plane_capsule(plane: GeomInfo, capsule: GeomInfo) -> Collision:
  """MJX's two plane-capsule contacts (one per end cap) with MuJoCo C's frame: the capsule's axis
  projected onto the plane as the first tangent."""
  normal, axis = plane.mat[:, 2], capsule.mat[:, 2]
  tangent = _tangent(normal, axis)
  frame = jnp.array([[normal, tangent, jnp.cross(normal, tangent)]])
  segment = axis * capsule.size[1]
  contacts = []
  for offset in (segment, -segment):
    dist, pos = collision_primitive._plane_sphere(normal, plane.pos, capsule.pos + offset, capsule.size[0])
    contacts.append((dist[None], pos[None], frame))
  return jax.tree_util.tree_map(lambda *parts: jnp.concatenate(parts), *contacts)


@contextlib.contextmanager
def mujoco_c_contact_frames() -> Iterator[None]:
  """Within the ``with``, MJX (JAX) traces plane-capsule contacts with MuJoCo C's frames."""
  table = collision_driver._COLLISION_FUNC
  previous = table[_PLANE_CAPSULE]
  table[_PLANE_CAPSULE] = plane_capsule
  try:
    yield
  finally:
    table[_PLANE_CAPSULE] = previous
