"""Plane-capsule contact frames under MJX (JAX) against MuJoCo C's, on a one-capsule model.

The capsule stands on the floor about 21° from vertical, the pose where MJX's own ``plane_capsule`` falls back
to the world's y axis and MuJoCo C projects the capsule's axis (mjx_attack.envs.contact_frames). Under a
pyramidal cone the frame orients the friction pyramid, so the constrained acceleration shows it too.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from mjx_attack.envs.contact_frames import mujoco_c_contact_frames

CAPSULE_ON_FLOOR = """
<mujoco>
  <option cone="pyramidal"/>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 .1"/>
    <body pos="0 0 0.23" euler="15 15 0">
      <freejoint/>
      <geom type="capsule" size="0.05 0.2" friction="1 0.5 0.5"/>
    </body>
  </worldbody>
</mujoco>
"""


def forward_both(model):
  data = mujoco.MjData(model)
  data.qvel[:3] = [3.0, -2.0, -0.1]  # sliding fast: the friction force depends on the pyramid's orientation
  mujoco.mj_forward(model, data)
  mx = mjx.put_model(model)
  dx = mjx.make_data(mx).replace(qpos=jnp.asarray(data.qpos, jnp.float32), qvel=jnp.asarray(data.qvel, jnp.float32))
  # Two functions: jax.jit(mjx.forward) twice would share one trace, and the table is read while tracing.
  own = jax.jit(lambda m, d: mjx.forward(m, d))(mx, dx)
  with mujoco_c_contact_frames():
    as_c = jax.jit(lambda m, d: mjx.forward(m, d))(mx, dx)
  return data, own, as_c


def test_plane_capsule_frames_and_accelerations_are_mujoco_cs():
  model = mujoco.MjModel.from_xml_string(CAPSULE_ON_FLOOR)
  data, own, as_c = forward_both(model)
  assert data.ncon == 1  # the lower end cap touches, the upper one is far above the floor
  touching = np.asarray(as_c._impl.contact.dist) < 0
  assert touching.sum() == 1
  frame_c = data.contact.frame[0].reshape(3, 3)
  np.testing.assert_allclose(np.asarray(as_c._impl.contact.frame)[touching][0], frame_c, atol=1e-6)
  np.testing.assert_allclose(np.asarray(as_c.qacc), data.qacc, rtol=1e-4, atol=1e-3)
  # MJX's own frame is rotated against C's (tangent along y), and so is its friction: the reason the
  # module exists; should MJX make C's frame, this fails and the module can go.
  own_tangent = np.asarray(own._impl.contact.frame)[touching][0][1]
  assert abs(np.dot(own_tangent, frame_c[1])) < 0.99
  assert np.max(np.abs(np.asarray(own.qacc) - data.qacc)) > 1e-2


def test_the_table_is_restored_after_the_with():
  from mujoco.mjx._src import collision_driver
  from mujoco.mjx._src.types import GeomType

  before = collision_driver._COLLISION_FUNC[(GeomType.PLANE, GeomType.CAPSULE)]
  try:
    with mujoco_c_contact_frames():
      raise RuntimeError("a trace that fails")
  except RuntimeError:
    pass
  assert collision_driver._COLLISION_FUNC[(GeomType.PLANE, GeomType.CAPSULE)] is before
