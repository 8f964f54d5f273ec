"""See the robot fall: the unattacked and the attacked robot side by side in one video.

Both episodes are stepped by the engine's own env (any robot of
:mod:`mjx_attack.envs`, in the env's physics setting) from one initial state,
``env.reset(PRNGKey(seed))``, under the victim policy: δ = 0 on the left and the
attack δ on the right, a batch of two in one jitted ``lax.scan`` that returns
only their joint positions and the steps of their falls (the env's done flag)
and divergence. :mod:`mjx_attack.rendering` draws the joint positions headless
on the env's MjModel (``env.sys.mj_model``) with a camera tracking the root
body at a distance scaled to the robot (``MUJOCO_GL``: egl, else osmesa, unless
set); each half is labelled and marked in red from the frame of its fall on.
The video is an MP4 written through imageio-ffmpeg when it finds an ffmpeg
(``pip install imageio-ffmpeg`` ships one), else a GIF.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import math
import os
import tempfile
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from mjx_attack import provenance
from mjx_attack.perturb import perturb_action
from mjx_attack.physics import DEFAULT_PHYSICS, PhysicsSetting
from mjx_attack.rendering import extend_floor, render_frames, root_body, root_positions, select_gl_backend

MAX_REALTIME_FPS = 30.0  # the default frame stride keeps real-time playback at or below this
FLOOR_BEYOND_ROBOT = 20.0  # m of floor drawn past the farthest point the robot reaches: to the camera's horizon
FALL_COLOR = (230, 30, 30, 255)  # the border
TEXT_FALL_COLOR = (255, 80, 80, 255)  # lighter: legible on the dark box
SIDES = ("unattacked", "attacked")


# --- episodes --------------------------------------------------------------------------------------

@struct.dataclass
class Recording:
  """Episodes stepped side by side from one initial state.

  Attributes:
    qpos: [n, T + 1, nq] joint positions at steps 0..T, held from the end of an episode on.
    fall_steps: [n] the step whose state first had ``done`` set (the episode's
      length as the evaluator counts it), -1 if none did.
    diverged_steps: [n] the step whose state was first non-finite (reward, obs
      or qpos), -1 if none was; the episode is held at the step before.
  """

  qpos: jax.Array
  fall_steps: jax.Array
  diverged_steps: jax.Array


class _Carry(NamedTuple):
  states: Any  # the env's State, batched [n]
  stepping: jax.Array  # [n] still stepped: neither diverged nor past its steps after the fall
  fall_steps: jax.Array  # [n]
  diverged_steps: jax.Array  # [n]


def make_recorder(env, policy: Callable[[jax.Array], jax.Array], horizon: int,
                  steps_after_fall: int = 0) -> Callable[[jax.Array, jax.Array], Recording]:
  """``record(key, deltas [n, N_a]) -> Recording``: n episodes from ``env.reset(key)``, one per δ; pure, jittable.

  Each step is the evaluator's (a' = a + δ⊙a of the policy's action on the
  observation, then ``env.step``). An episode is stepped until it diverges, or
  ``steps_after_fall`` steps past its fall, then held. Going on long after a fall
  shows little that is real: only the feet of Brax's Ant and Humanoid collide
  with the floor, so a fallen body sinks through it.
  """

  def step(state, stepping, delta):
    stepped = env.step(state, perturb_action(policy(state.obs), delta))
    finite = (jnp.isfinite(stepped.reward) & jnp.all(jnp.isfinite(stepped.obs))
              & jnp.all(jnp.isfinite(stepped.pipeline_state.qpos)))
    moved = stepping & finite
    return jax.tree.map(lambda new, old: jnp.where(moved, new, old), stepped, state), moved, stepped.done != 0

  def record(key: jax.Array, deltas: jax.Array) -> Recording:
    count = deltas.shape[0]
    start = env.reset(key)
    states = jax.tree.map(lambda x: jnp.broadcast_to(x, (count, *jnp.shape(x))), start)

    def body(carry: _Carry, t: jax.Array):
      states, moved, done = jax.vmap(step)(carry.states, carry.stepping, deltas)
      fall_steps = jnp.where(moved & done & (carry.fall_steps < 0), t, carry.fall_steps)
      diverged_steps = jnp.where(carry.stepping & ~moved, t, carry.diverged_steps)
      stepping = moved & ((fall_steps < 0) | (t < fall_steps + steps_after_fall))
      return _Carry(states, stepping, fall_steps, diverged_steps), states.pipeline_state.qpos

    none = jnp.full((count,), -1, jnp.int32)
    carry = _Carry(states, jnp.ones((count,), bool), none, none)
    carry, qpos = jax.lax.scan(body, carry, jnp.arange(1, horizon + 1, dtype=jnp.int32))  # [T, n, nq]
    qpos = jnp.concatenate([states.pipeline_state.qpos[None], qpos])
    return Recording(jnp.swapaxes(qpos, 0, 1), carry.fall_steps, carry.diverged_steps)

  return record


def record_episodes(key: jax.Array, env, policy: Callable[[jax.Array], jax.Array], deltas: Any, *, horizon: int,
                    steps_after_fall: int = 0) -> Recording:
  """:func:`make_recorder`'s episodes of ``deltas`` [n, N_a] from ``env.reset(key)``, jitted; numpy arrays."""
  record = jax.jit(make_recorder(env, policy, horizon, steps_after_fall))
  return jax.device_get(record(key, jnp.asarray(deltas, jnp.float32)))


# --- annotation ------------------------------------------------------------------------------------

@functools.cache
def _font(size: int):
  from PIL import ImageFont

  import matplotlib  # ships DejaVu Sans, which has δ and ‖

  try:
    return ImageFont.truetype(str(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"), size)
  except OSError:
    return ImageFont.load_default(size)


def annotate(image: np.ndarray, title: str, step: int, event: str | None) -> np.ndarray:
  """``image`` [H, W, 3] with ``title`` and the step on dark boxes, and ``event`` in red inside a red border."""
  from PIL import Image, ImageDraw

  height, width = image.shape[:2]
  size, pad = max(8, height // 16), max(1, height // 80)
  font = _font(size)
  texts = [((2 * pad, 2 * pad), title, "white", "la"), ((2 * pad, height - 2 * pad), f"step {step}", "white", "ld")]
  if event:
    texts.append(((2 * pad, 4 * pad + size), event, TEXT_FALL_COLOR, "la"))
  overlay = Image.new("RGBA", (width, height), (0, 0, 0, 0))
  draw = ImageDraw.Draw(overlay)
  boxes = [draw.textbbox(xy, text, font=font, anchor=anchor) for xy, text, _, anchor in texts]
  for left, top, right, bottom in boxes:  # all boxes first: a box must not cover the line above
    draw.rectangle([left - pad, top - pad, right + pad, bottom + pad], fill=(0, 0, 0, 150))
  for xy, text, color, anchor in texts:
    draw.text(xy, text, fill=color, font=font, anchor=anchor)
  if event:
    draw.rectangle([0, 0, width - 1, height - 1], outline=FALL_COLOR, width=max(2, height // 40))
  return np.asarray(Image.alpha_composite(Image.fromarray(image).convert("RGBA"), overlay).convert("RGB"))


def _event(recording: Recording, episode: int, step: int, root: str, fall_height: float | None) -> str | None:
  """What has happened to ``episode`` by ``step``: 'fell at step k (torso z m)', a divergence, or None."""
  diverged, fell = int(recording.diverged_steps[episode]), int(recording.fall_steps[episode])
  if 0 <= diverged <= step:
    return f"diverged at step {diverged}"
  if 0 <= fell <= step:
    return f"fell at step {fell} ({root} {fall_height:.2f} m)"
  return None


# --- files -----------------------------------------------------------------------------------------

def mp4_encoder() -> str | None:
  """The absolute path of the ffmpeg imageio-ffmpeg writes with (its own, else one on PATH), or None."""
  try:
    import imageio_ffmpeg

    found = imageio_ffmpeg.get_ffmpeg_exe()
  except (ImportError, RuntimeError):
    return None
  return os.path.abspath(found)


def _temp_beside(path: Path) -> Path:
  fd, temp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
  os.close(fd)
  os.chmod(temp, provenance.default_file_mode())  # mkstemp makes it 0600
  return Path(temp)


@contextlib.contextmanager
def _ffmpeg_without_preexec():
  """imageio-ffmpeg runs ``os.setpgrp`` in the forked child unless this variable is set; Python code
  between fork and exec can deadlock a multithreaded (JAX) process, so ffmpeg is started without it."""
  name = "IMAGEIO_FFMPEG_NO_PREVENT_SIGINT"
  saved = os.environ.get(name)
  os.environ[name] = "1"
  try:
    yield
  finally:
    if saved is None:
      os.environ.pop(name, None)
    else:
      os.environ[name] = saved


def _write_mp4(path: Path, frames: Iterator[np.ndarray], fps: float) -> int:
  """Writes RGB frames through imageio-ffmpeg (H.264, yuv420p); returns the frame count."""
  import imageio_ffmpeg

  first = next(frames)
  height, width = first.shape[:2]
  temp = _temp_beside(path)
  count = 0
  try:
    writer = imageio_ffmpeg.write_frames(str(temp), (width, height), fps=fps, quality=6,  # 6: libx264's crf 20
                                         macro_block_size=2, ffmpeg_log_level="error",
                                         output_params=["-movflags", "+faststart"])
    try:
      with _ffmpeg_without_preexec():
        writer.send(None)  # starts ffmpeg
      for frame in itertools.chain([first], frames):
        writer.send(np.ascontiguousarray(frame, np.uint8))
        count += 1
    finally:
      writer.close()
    os.replace(temp, path)
  except BaseException:
    temp.unlink(missing_ok=True)
    raise
  return count


def _write_gif(path: Path, frames: Iterator[np.ndarray], fps: float) -> int:
  """Writes an endlessly looping GIF (one palette per frame, no dithering); returns the frame count."""
  from PIL import Image

  images = [Image.fromarray(frame).quantize(256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
            for frame in frames]
  temp = _temp_beside(path)
  try:
    # Pillow merges a frame identical to the one before it; the step counter keeps every frame distinct.
    images[0].save(temp, format="GIF", save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
    os.replace(temp, path)
  except BaseException:
    temp.unlink(missing_ok=True)
    raise
  return len(images)


# --- the video -------------------------------------------------------------------------------------

def render_model(env) -> mujoco.MjModel | None:
  """The MjModel a video draws ``env`` with (``env.sys.mj_model``: Brax's and MJX's systems), None if it has none."""
  return getattr(getattr(env, "sys", None), "mj_model", None)


def _env_of(env: Any, physics: str | PhysicsSetting | None, env_name: str | None) -> tuple[Any, str]:
  """The env object and the name the video records for it."""
  if isinstance(env, str):
    from mjx_attack.envs import make_env

    env_name, env = env_name or env, make_env(env, physics=DEFAULT_PHYSICS if physics is None else physics)
  elif physics is not None:
    raise ValueError("physics applies to an env given by name; an env object steps in its own setting")
  env_name = env_name or type(env).__name__
  if render_model(env) is None:
    raise ValueError(f"env {env_name} has no MuJoCo model (sys.mj_model) to render")
  return env, env_name


def _delta_vector(delta: Any, env) -> np.ndarray:
  """δ [N_a] from an array or from ``{actuator name: value}`` (``result.json``'s ``best_delta``)."""
  if isinstance(delta, Mapping):
    from mjx_attack.envs import actuator_names

    names = actuator_names(env)
    if set(delta) != set(names):
      raise ValueError(f"delta by name must name exactly the actuators {', '.join(names)}; got {', '.join(delta)}")
    delta = [delta[name] for name in names]
  delta = np.asarray(delta, np.float64)
  if delta.shape != (env.action_size,):
    raise ValueError(f"delta must have one entry per actuator ({env.action_size}), got shape {delta.shape}")
  if not np.all(np.isfinite(delta)):
    raise ValueError(f"delta must be finite, got {delta.tolist()}")
  return delta


def _check_settings(path: Path, seed: int, horizon: int, width: int, height: int, fps: float | None,
                    steps_per_frame: int | None, steps_after_fall: int) -> None:
  if path.suffix.lower() not in (".mp4", ".gif"):
    raise ValueError(f"video path must end in .mp4 or .gif, got {path}")
  if not path.parent.is_dir():
    raise FileNotFoundError(f"no folder {path.parent} to write {path.name} into")
  if not isinstance(seed, (int, np.integer)) or seed < 0:
    raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
  if horizon < 1:
    raise ValueError(f"horizon must be >= 1 step, got {horizon}")
  for name, value in (("width", width), ("height", height)):
    if value < 16 or value % 2:
      raise ValueError(f"{name} must be an even number of pixels >= 16 (MP4 needs even sizes), got {value}")
  if fps is not None and not (math.isfinite(fps) and fps > 0):
    raise ValueError(f"fps must be a finite number > 0, got {fps}")
  if steps_per_frame is not None and steps_per_frame < 1:
    raise ValueError(f"steps_per_frame must be >= 1, got {steps_per_frame}")
  if steps_after_fall < 0:
    raise ValueError(f"steps_after_fall must be >= 0, got {steps_after_fall}")


def write_attack_video(path: str | Path, env: Any, policy: Any, delta: Any, *, seed: int = 0, horizon: int = 300,
                       physics: str | PhysicsSetting | None = None, env_name: str | None = None, width: int = 320,
                       height: int = 240, fps: float | None = None, steps_per_frame: int | None = None,
                       steps_after_fall: int = 10, should_stop: Callable[[], bool] | None = None) -> dict:
  """Writes a video of the robot unattacked (left) and attacked by ``delta`` (right), from the same initial state.

  Args:
    path: the file to write, ``.mp4`` or ``.gif``; an ``.mp4`` becomes a ``.gif``
      beside it when no ffmpeg is found (the returned ``path`` says which).
    env: the env the attack stepped (any :mod:`mjx_attack.envs` protocol env with
      ``sys.mj_model``), or a registered robot's name to build in ``physics``.
    policy: a shipped policy name ('ant', 'ant/seed1'), a checkpoint folder, a
      ``LoadedPolicy``, or a JAX function obs [N_s] -> action [N_a].
    delta: the attack δ [N_a] (a' = a + δ⊙a), or ``{actuator name: δ}``.
    seed: both episodes start from ``env.reset(jax.random.PRNGKey(seed))``.
    horizon: env steps T shown.
    physics: with ``env`` a name, the physics setting to build it in (default 'brax').
    env_name: the name recorded for the env (default: ``env`` if a name, else its class name).
    width, height: pixels of each half (even); the video is 2·width × height.
    fps: frames per second (default: real time).
    steps_per_frame: env steps between frames (default: the fewest that keep
      real-time playback at <= 30 fps; 1 for Ant, 3 for Humanoid, 5 for Hopper;
      1 for an env without ``dt``).
    steps_after_fall: env steps an episode goes on after its fall before its
      last frame is held: 10 (half a second for Ant) shows the tumble; 0 ends it
      at the fall, as the env's episode ends.
    should_stop: polled before the episodes and before every frame; True raises :class:`VideoStopped`
      and leaves no file.

  Returns:
    path and format written, frames, fps, size [W, H], steps_per_frame,
    horizon, env, physics (the setting's name; None if the env has none), seed, delta, fall_step
    (the step whose ``done`` was first set), fall_torso_height_m (the root
    body's height then), diverged_step (each {unattacked, attacked}, None if
    none), gl_backend, fallback (why an MP4 became a GIF, or None).
  """
  path = Path(path)
  _check_settings(path, seed, horizon, width, height, fps, steps_per_frame, steps_after_fall)
  env, env_name = _env_of(env, physics, env_name)
  delta = _delta_vector(delta, env)
  from mjx_attack.policies import load_policy

  victim = load_policy(policy, env)
  backend = select_gl_backend()  # before the episodes: no OpenGL fails in seconds, not after a compile
  stopping = should_stop or (lambda: False)
  if stopping():
    raise VideoStopped("stopped before the episodes were recorded")
  recording = record_episodes(jax.random.PRNGKey(seed), env, victim.policy, np.stack([np.zeros_like(delta), delta]),
                              horizon=horizon, steps_after_fall=steps_after_fall)
  model = render_model(env)
  dt = getattr(env, "dt", None)
  dt = round(float(dt), 9) if dt is not None else None  # MJX's is float32: Ant's 0.05 s reads 0.0500000007
  stride = steps_per_frame or (max(1, math.ceil(1.0 / (dt * MAX_REALTIME_FPS) - 1e-9)) if dt else 1)
  fps = fps or (1.0 / (dt * stride) if dt else MAX_REALTIME_FPS)
  positions = root_positions(model, recording.qpos)  # [2, T + 1, 3]
  heights = [float(positions[i, s, 2]) if s >= 0 else None for i, s in enumerate(recording.fall_steps.tolist())]
  frames = _side_by_side(model, recording, positions, heights, range(0, horizon + 1, stride), delta, width, height)
  frames = (frame for frame in frames if not stopping() or _stopped())
  wants_mp4 = path.suffix.lower() == ".mp4"
  fallback = "no ffmpeg found (pip install imageio-ffmpeg)" if wants_mp4 and not mp4_encoder() else None
  if wants_mp4 and not fallback:
    count = _write_mp4(path, frames, fps)
  else:
    path = path.with_suffix(".gif")
    count = _write_gif(path, frames, fps)
  as_step = lambda values: {side: (int(v) if v >= 0 else None) for side, v in zip(SIDES, values)}
  return {"path": str(path), "format": path.suffix[1:].lower(), "frames": count, "fps": fps,
          "size": [2 * width, height], "steps_per_frame": stride, "horizon": horizon, "env": env_name,
          "physics": getattr(getattr(env, "physics", None), "name", None), "seed": int(seed),
          "delta": delta.tolist(), "fall_step": as_step(recording.fall_steps),
          "fall_torso_height_m": dict(zip(SIDES, heights)), "diverged_step": as_step(recording.diverged_steps),
          "gl_backend": backend, "fallback": fallback}


class VideoStopped(Exception):
  """:func:`write_attack_video`'s ``should_stop`` turned True: no video was written."""


def _stopped():
  raise VideoStopped("stopped between frames")


def _side_by_side(model: mujoco.MjModel, recording: Recording, positions: np.ndarray, heights: list,
                  steps: range, delta: np.ndarray, width: int, height: int) -> Iterator[np.ndarray]:
  """Frames [H, 2W, 3]: episode 0 (unattacked) left, episode 1 (attacked) right, each annotated."""
  titles = ("unattacked", f"attacked, ‖δ‖∞ = {np.max(np.abs(delta)):.2f}")
  root = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, root_body(model)) or "root"
  if np.ptp(positions[..., :2], axis=(0, 1)).max() > 1e-3:  # a robot that walks may leave the drawn floor
    model = extend_floor(model, float(np.abs(positions[..., :2]).max()) + FLOOR_BEYOND_ROBOT)
  halves = [render_frames(model, recording.qpos[i, list(steps)], height=height, width=width) for i in range(2)]
  for step, left, right in zip(steps, *halves):
    yield np.concatenate([annotate(image, title, step, _event(recording, i, step, root, heights[i]))
                          for i, (title, image) in enumerate(zip(titles, (left, right)))], axis=1)
