"""See the robot fall: the unattacked and the attacked robot side by side in one video.

Both episodes are stepped by MuJoCo C (:mod:`mjx_attack.reference`) from one
initial state, the policy in numpy, δ = 0 on the left and the attack δ on the
right; :mod:`mjx_attack.rendering` draws their joint positions headless with a
camera tracking each torso (``MUJOCO_GL``: egl, else osmesa, unless set), and
each half is labelled and marked in red from the frame of its fall (torso
height out of the healthy range) on. The video is an MP4 when an ffmpeg is
found (``pip install imageio-ffmpeg`` ships one), else a GIF.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from mjx_attack import provenance
from mjx_attack.physics import DEFAULT_PHYSICS, PhysicsSetting
from mjx_attack.reference import ReferenceRobot, make_reference, numpy_policy
from mjx_attack.rendering import CAMERA_DISTANCE, extend_floor, render_frames, select_gl_backend

MAX_REALTIME_FPS = 30.0  # the default frame stride keeps real-time playback at or below this
FALL_COLOR = (230, 30, 30, 255)  # the border
TEXT_FALL_COLOR = (255, 80, 80, 255)  # lighter: legible on the dark box


# --- episodes --------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Recording:
  """Episodes stepped side by side from one initial state.

  Attributes:
    qpos: [n, T + 1, nq] joint positions at steps 0..T, held from the end of an episode on.
    fall_steps: [n] the step at whose end the torso first left the healthy height
      range (the episode's length as ``run_episodes`` counts it), -1 if it never did.
    fall_heights: [n] the torso height (m) at the end of that step (NaN if no fall):
      below the range the robot fell down; above it, it was thrown up.
    diverged_steps: [n] the step whose state was first non-finite, -1 if none was.
  """

  qpos: np.ndarray
  fall_steps: np.ndarray
  fall_heights: np.ndarray
  diverged_steps: np.ndarray


def record_episodes(robot: ReferenceRobot, policy: Callable[[np.ndarray], np.ndarray], deltas: np.ndarray,
                    initial_state: tuple[np.ndarray, np.ndarray], horizon: int, steps_after_fall: int = 0) -> Recording:
  """Steps one episode per row of ``deltas`` [n, N_a] from ``initial_state`` (qpos, qvel), recording qpos.

  The stepping is ``reference.run_episodes``'s (lockstep, policy in numpy): an
  episode ends at its fall or divergence, or ``steps_after_fall`` steps after its
  fall. Going on long after a fall shows nothing real: only the feet of Brax's
  Ant and Humanoid collide with the floor, so a fallen body sinks through it.
  """
  deltas = np.asarray(deltas, np.float64)
  model, n = robot.model, deltas.shape[0]
  datas = []
  for _ in range(n):
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = initial_state
    mujoco.mj_forward(model, data)
    datas.append(data)
  qpos = np.empty((n, horizon + 1, model.nq))
  qpos[:, 0] = datas[0].qpos
  fall_steps, fall_heights, diverged_steps = np.full(n, -1), np.full(n, np.nan), np.full(n, -1)
  last_step = np.full(n, horizon)  # each episode is stepped up to here, then held
  ctrl = np.zeros_like(deltas)
  low_z, high_z = robot.reward.healthy_z_range
  for step in range(1, horizon + 1):
    live = np.flatnonzero(last_step >= step)
    if live.size:
      action = policy(robot.observe([datas[i] for i in live], ctrl[live]))
      ctrl[live] = robot.to_ctrl(action + deltas[live] * action)
    for i in live:
      data = datas[i]
      data.ctrl[:] = ctrl[i]
      for _ in range(robot.n_frames):
        mujoco.mj_step(model, data)
      if not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))):
        diverged_steps[i], last_step[i] = step, step - 1
        continue
      qpos[i, step] = data.qpos
      if fall_steps[i] < 0 and not low_z <= data.xpos[1, 2] <= high_z:
        fall_steps[i], fall_heights[i] = step, data.xpos[1, 2]
        last_step[i] = min(last_step[i], step + steps_after_fall)
    held = np.flatnonzero(last_step < step)
    qpos[held, step] = qpos[held, step - 1]
  return Recording(qpos, fall_steps, fall_heights, diverged_steps)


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


def _event(recording: Recording, episode: int, step: int) -> str | None:
  """What has happened to ``episode`` by ``step``: 'fell at step k (torso z m)', a divergence, or None."""
  diverged, fell = int(recording.diverged_steps[episode]), int(recording.fall_steps[episode])
  if 0 <= diverged <= step:
    return f"diverged at step {diverged}"
  if 0 <= fell <= step:
    return f"fell at step {fell} (torso {recording.fall_heights[episode]:.2f} m)"
  return None


# --- files -----------------------------------------------------------------------------------------

def mp4_encoder() -> str | None:
  """The absolute path of an ffmpeg (imageio-ffmpeg's, else one on PATH), or None when there is none."""
  try:
    import imageio_ffmpeg

    found = imageio_ffmpeg.get_ffmpeg_exe()
  except (ImportError, RuntimeError):
    found = shutil.which("ffmpeg")
  return os.path.abspath(found) if found else None


def _temp_beside(path: Path) -> Path:
  fd, temp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
  os.close(fd)
  os.chmod(temp, provenance.default_file_mode())  # mkstemp makes it 0600
  return Path(temp)


def _write_mp4(path: Path, frames: Iterator[np.ndarray], fps: float, ffmpeg: str) -> int:
  """Pipes RGB frames into ffmpeg (H.264 if it has libx264, else MPEG-4 part 2); returns the frame count."""
  first = next(frames)
  height, width = first.shape[:2]
  encoders = subprocess.run([ffmpeg, "-hide_banner", "-encoders"], capture_output=True, text=True,
                            close_fds=False).stdout
  codec = ["-c:v", "libx264", "-crf", "20"] if " libx264 " in encoders else ["-c:v", "mpeg4", "-q:v", "3"]
  temp = _temp_beside(path)
  command = [ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{width}x{height}",
             "-r", f"{fps:.6g}", "-i", "-", "-an", *codec, "-pix_fmt", "yuv420p", "-movflags", "+faststart",
             "-f", "mp4", str(temp)]
  count = 0
  try:
    with tempfile.TemporaryFile() as log:
      process = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=log,
                                 close_fds=False)  # posix_spawn, not fork: see rendering.probe_gl_backend
      try:
        for frame in itertools.chain([first], frames):
          process.stdin.write(np.ascontiguousarray(frame, np.uint8).tobytes())
          count += 1
        process.stdin.close()
      except BrokenPipeError:
        pass  # ffmpeg stopped early: its log below says why
      except BaseException:
        process.kill()
        raise
      finally:
        process.wait()
      if process.returncode != 0:
        log.seek(0)
        raise RuntimeError(f"ffmpeg ({ffmpeg}) failed writing {path}: {log.read().decode(errors='replace').strip()}")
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

def _numpy_policy_of(policy: Any, action_size: int) -> Callable[[np.ndarray], np.ndarray]:
  """A numpy ``obs [n, N_s] -> action [n, N_a]`` from a name, checkpoint folder, LoadedPolicy, params or function."""
  from mjx_attack.policies import LoadedPolicy, load_policy

  if isinstance(policy, (str, Path)):
    policy = load_policy(policy)
  if isinstance(policy, LoadedPolicy):
    if policy.action_size != action_size:
      raise ValueError(f"policy {policy.path} has {policy.action_size} actions, the robot {action_size}")
    return numpy_policy(policy.params)
  if callable(policy):
    return lambda obs: np.asarray(policy(obs), np.float64)
  return numpy_policy(policy)


def _delta_vector(delta: Any, env_name: str, physics: str | PhysicsSetting, action_size: int) -> np.ndarray:
  """δ [N_a] from an array or from ``{actuator name: value}`` (``result.json``'s ``best_delta``)."""
  if isinstance(delta, Mapping):
    from mjx_attack.envs import actuator_names, make_env

    names = actuator_names(make_env(env_name, physics=physics))
    if set(delta) != set(names):
      raise ValueError(f"delta by name must name exactly the actuators {', '.join(names)}; got {', '.join(delta)}")
    delta = [delta[name] for name in names]
  delta = np.asarray(delta, np.float64)
  if delta.shape != (action_size,):
    raise ValueError(f"delta must have one entry per actuator ({action_size}), got shape {delta.shape}")
  if not np.all(np.isfinite(delta)):
    raise ValueError(f"delta must be finite, got {delta.tolist()}")
  return delta


def _check_sizes(path: Path, horizon: int, width: int, height: int, fps: float | None, steps_per_frame: int | None):
  if path.suffix.lower() not in (".mp4", ".gif"):
    raise ValueError(f"video path must end in .mp4 or .gif, got {path}")
  if not path.parent.is_dir():
    raise FileNotFoundError(f"no folder {path.parent} to write {path.name} into")
  if horizon < 1:
    raise ValueError(f"horizon must be >= 1 step, got {horizon}")
  for name, value in (("width", width), ("height", height)):
    if value < 16 or value % 2:
      raise ValueError(f"{name} must be an even number of pixels >= 16 (MP4 needs even sizes), got {value}")
  if fps is not None and not (math.isfinite(fps) and fps > 0):
    raise ValueError(f"fps must be a finite number > 0, got {fps}")
  if steps_per_frame is not None and steps_per_frame < 1:
    raise ValueError(f"steps_per_frame must be >= 1, got {steps_per_frame}")


def write_attack_video(path: str | Path, env_name: str, policy: Any, delta: Any, *, seed: int = 0,
                       horizon: int = 300, physics: str | PhysicsSetting = DEFAULT_PHYSICS,
                       initial_state: tuple[np.ndarray, np.ndarray] | None = None, width: int = 320,
                       height: int = 240, fps: float | None = None, steps_per_frame: int | None = None,
                       steps_after_fall: int = 10) -> dict:
  """Writes a video of the robot unattacked (left) and attacked by ``delta`` (right), from the same initial state.

  Args:
    path: the file to write, ``.mp4`` or ``.gif``; an ``.mp4`` becomes a ``.gif``
      beside it when no ffmpeg is found (the returned ``path`` says which).
    env_name: 'ant' or 'humanoid' (robots with a MuJoCo C reference).
    policy: a shipped policy name ('ant', 'ant/seed1'), a checkpoint folder, a
      ``LoadedPolicy``, Brax PPO params, or a function obs [n, N_s] -> action [n, N_a].
    delta: the attack δ [N_a] (a' = a + δ⊙a), or ``{actuator name: δ}``.
    seed: seed of the reference's reset (numpy), used unless ``initial_state`` is given.
    horizon: env steps T shown.
    physics: the physics setting to step in.
    initial_state: (qpos [nq], qvel [nv]) to start both episodes from.
    width, height: pixels of each half (even); the video is 2·width × height.
    fps: frames per second (default: real time).
    steps_per_frame: env steps between frames (default: the fewest that keep
      real-time playback at <= 30 fps; 1 for Ant, 3 for Humanoid).
    steps_after_fall: env steps an episode goes on after its fall before its
      last frame is held: 10 (half a second for Ant) shows the tumble; 0 ends it
      at the fall, as the env's episode ends; many more would show a body
      sinking through the floor, which only the robots' feet collide with.

  Returns:
    path and format written, frames, fps, size [W, H], steps_per_frame, the
    step of each half's fall and divergence (None if none), gl_backend,
    fallback (why an MP4 became a GIF, or None).
  """
  path = Path(path)
  _check_sizes(path, horizon, width, height, fps, steps_per_frame)
  if steps_after_fall < 0:
    raise ValueError(f"steps_after_fall must be >= 0, got {steps_after_fall}")
  robot = make_reference(env_name, physics)
  model, dt = robot.model, robot.model.opt.timestep * robot.n_frames
  delta = _delta_vector(delta, env_name, physics, model.nu)
  seeded = initial_state is None
  qpos0, qvel0 = (np.asarray(x, np.float64)
                  for x in (robot.reset(np.random.default_rng(seed)) if seeded else initial_state))
  if qpos0.shape != (model.nq,) or qvel0.shape != (model.nv,):
    raise ValueError(f"initial_state must be (qpos [{model.nq}], qvel [{model.nv}]), "
                     f"got shapes {qpos0.shape} and {qvel0.shape}")
  recording = record_episodes(robot, _numpy_policy_of(policy, model.nu), np.stack([np.zeros_like(delta), delta]),
                              (qpos0, qvel0), horizon, steps_after_fall)
  stride = steps_per_frame or max(1, math.ceil(1.0 / (dt * MAX_REALTIME_FPS) - 1e-9))
  fps = fps or 1.0 / (dt * stride)
  steps = range(0, horizon + 1, stride)
  backend = select_gl_backend()
  frames = _side_by_side(model, recording, steps, delta, width, height, CAMERA_DISTANCE.get(env_name, 4.0))
  ffmpeg = mp4_encoder() if path.suffix.lower() == ".mp4" else None
  fallback = "no ffmpeg found (pip install imageio-ffmpeg)" if path.suffix.lower() == ".mp4" and not ffmpeg else None
  if ffmpeg:
    count = _write_mp4(path, frames, fps, ffmpeg)
  else:
    path = path.with_suffix(".gif")
    count = _write_gif(path, frames, fps)
  as_step = lambda values: {name: (int(v) if v >= 0 else None) for name, v in zip(("unattacked", "attacked"), values)}
  return {"path": str(path), "format": path.suffix[1:].lower(), "frames": count, "fps": fps,
          "size": [2 * width, height], "steps_per_frame": stride, "horizon": horizon, "env": env_name,
          "physics": robot.physics, "seed": seed if seeded else None, "delta": delta.tolist(),
          "fall_step": as_step(recording.fall_steps),
          "fall_torso_height_m": dict(zip(("unattacked", "attacked"), _finite_or_none(recording.fall_heights))),
          "diverged_step": as_step(recording.diverged_steps),
          "gl_backend": backend, "fallback": fallback}


def _finite_or_none(values: np.ndarray) -> list[float | None]:
  return [float(v) if np.isfinite(v) else None for v in values]


def _side_by_side(model, recording: Recording, steps: range, delta: np.ndarray, width: int, height: int,
                  distance: float) -> Iterator[np.ndarray]:
  """Frames [H, 2W, 3]: episode 0 (unattacked) left, episode 1 (attacked) right, each annotated."""
  titles = ("unattacked", f"attacked, ‖δ‖∞ = {np.max(np.abs(delta)):.2f}")
  if model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE:  # a long walk leaves the drawn floor: draw it further
    model = extend_floor(model, float(np.abs(recording.qpos[:, :, :2]).max()) + 20.0)
  halves = [render_frames(model, recording.qpos[i, list(steps)], height=height, width=width, distance=distance)
            for i in range(2)]
  for step, left, right in zip(steps, *halves):
    yield np.concatenate([annotate(image, title, step, _event(recording, i, step))
                          for i, (title, image) in enumerate(zip(titles, (left, right)))], axis=1)
