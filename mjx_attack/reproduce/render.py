"""Fig. 8: frames of normal vs attacked locomotion, rendered offscreen with MuJoCo.

One rollout per δ is replayed on the MJX env (same reset key for both, so the
two rows start from the same state); its joint positions are drawn by MuJoCo's
renderer (``MUJOCO_GL=egl`` headless) with a camera tracking the torso
(:func:`mjx_attack.rendering.render_frames`, at a distance scaled to the robot).
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from mjx_attack.perturb import perturb_action  # noqa: E402
from mjx_attack.rendering import render_frames  # noqa: E402
from mjx_attack.experiments.figures import save  # noqa: E402


def trajectory(env, policy, delta: np.ndarray, key: jax.Array, horizon: int) -> tuple[np.ndarray, int]:
  """qpos [T + 1, nq] of one perturbed rollout (frozen after a fall), and the steps survived."""
  delta = jnp.asarray(delta, jnp.float32)

  def step(carry, _):
    state, alive = carry
    next_state = env.step(state, perturb_action(policy(state.obs), delta))
    alive = alive * (1.0 - next_state.done)
    state = jax.tree.map(lambda new, old: jnp.where(alive > 0, new, old), next_state, state)
    return (state, alive), (state.pipeline_state.q, alive)

  @jax.jit
  def run(key):
    state = env.reset(key)
    _, (qpos, alive) = jax.lax.scan(step, (state, jnp.float32(1.0)), None, length=horizon)
    return jnp.concatenate([state.pipeline_state.q[None], qpos]), jnp.sum(alive)

  qpos, survived = run(key)
  return np.asarray(qpos), int(survived)


def frames(model: mujoco.MjModel, qpos: np.ndarray, times: list[int], size=(240, 320),
           distance: float | None = None) -> list:
  """RGB images of ``qpos[t]`` for each t, the camera tracking body 1 (the torso); ``distance`` m away
  (default: :func:`mjx_attack.rendering.camera_distance`)."""
  return list(render_frames(model, qpos[times], height=size[0], width=size[1], distance=distance))


def locomotion_figure(env, policy, delta: np.ndarray, path: Path, *, horizon: int = 1000, seed: int = 0,
                      columns: int = 6, title: str = "") -> dict:
  """Draws the two rows (no attack, attack δ) and returns the steps each survived."""
  key = jax.random.PRNGKey(seed)
  rows = {"normal (no attack)": trajectory(env, policy, np.zeros_like(delta), key, horizon),
          "adversarial joint attack": trajectory(env, policy, delta, key, horizon)}
  times = np.linspace(0, horizon, columns).astype(int).tolist()
  fig, axes = plt.subplots(2, columns, figsize=(2.2 * columns, 4.2))
  for row, (label, (qpos, survived)) in zip(axes, rows.items()):
    for axis, t, image in zip(row, times, frames(env.sys.mj_model, qpos, times)):
      axis.imshow(image)
      axis.set_xticks([]), axis.set_yticks([])
      axis.set_title(f"t = {t}" + (" (fallen)" if t > survived else ""), fontsize=8)
    row[0].set_ylabel(f"{label}\nsurvived {survived} steps", fontsize=8)
  fig.suptitle(title)
  save(fig, path, dpi=110)
  return {label: survived for label, (_, survived) in rows.items()}
