"""Attack videos: rendered headless, read back from disk, halves and fall marks checked against the reference."""

import os

import numpy as np
import pytest

from mjx_attack import reference, rendering, video

# From the reference's reset with seed 3, the shipped Ant stands through 14 steps at δ = 0 and falls
# (its torso jumps above 1 m) at step 13 under δ = 10; run_episodes says so independently below.
SEED, HORIZON, STRONG = 3, 14, 10.0
WIDTH, HEIGHT = 128, 96
MIDDLE = (slice(HEIGHT // 3, 3 * HEIGHT // 4), slice(WIDTH // 8, 7 * WIDTH // 8))  # below the labels, inside the border


@pytest.fixture(scope="module")
def gl_backend():
  saved = os.environ.get("MUJOCO_GL")
  try:
    yield rendering.select_gl_backend()
  except RuntimeError as error:
    pytest.skip(f"no headless OpenGL backend renders on this machine: {error}")
  finally:
    if saved is None:
      os.environ.pop("MUJOCO_GL", None)  # leave the environment of later tests as it was


@pytest.fixture(scope="module")
def ant():
  """The first shipped Ant in its Brax physics: STRONG δ throws it above its healthy range within HORIZON steps
  (the shipped one, which walks on a converged solve, does not fall that soon)."""
  from mjx_attack.policies import SHIPPED_POLICIES_DIR, load_policy

  robot = reference.make_reference("ant", "brax")
  return robot, load_policy(SHIPPED_POLICIES_DIR / "candidates" / "ant-seed0-v1-brax")


def _reference_falls(robot, victim, delta):
  """Fall steps (None: none) of δ = 0 and δ from reference.run_episodes, the engine-checked stepping."""
  episodes = reference.run_episodes(robot, reference.numpy_policy(victim.params),
                                    np.stack([np.zeros_like(delta), delta]), [SEED, SEED], HORIZON)
  return [int(n) if fell else None for n, fell in zip(episodes.lengths, episodes.fell)]


def _gif_frames(path):
  from PIL import Image, ImageSequence

  with Image.open(path) as image:
    return [np.asarray(frame.convert("RGB")) for frame in ImageSequence.Iterator(image)]


def _red_border(panel, tolerance=60):
  edges = np.concatenate([panel[:2].reshape(-1, 3), panel[-2:].reshape(-1, 3),
                          panel[:, :2].reshape(-1, 3), panel[:, -2:].reshape(-1, 3)]).astype(float).mean(axis=0)
  return edges[0] > 230 - tolerance and edges[1] < 30 + tolerance and edges[2] < 30 + tolerance


def test_gif_shows_both_robots_from_one_state_and_marks_the_fall(gl_backend, ant, tmp_path, monkeypatch):
  robot, victim = ant
  delta = np.full(8, STRONG)
  expected = _reference_falls(robot, victim, delta)
  assert expected[0] is None and expected[1] is not None, f"the test's setting no longer makes a fall: {expected}"
  monkeypatch.setattr(video, "mp4_encoder", lambda: None)  # no ffmpeg: the .mp4 asked for becomes a GIF
  result = video.write_attack_video(tmp_path / "attack.mp4", "ant", victim, delta, seed=SEED, horizon=HORIZON,
                                    width=WIDTH, height=HEIGHT)
  assert result["path"] == str(tmp_path / "attack.gif") and result["format"] == "gif" and result["fallback"]
  assert not (tmp_path / "attack.mp4").exists() and [p.name for p in tmp_path.iterdir()] == ["attack.gif"]
  assert result["fall_step"] == {"unattacked": None, "attacked": expected[1]}
  assert result["gl_backend"] == gl_backend and result["fps"] == pytest.approx(20.0)  # Ant: dt = 0.05 s

  frames = _gif_frames(result["path"])
  assert len(frames) == result["frames"] == HORIZON + 1
  assert all(frame.shape == (HEIGHT, 2 * WIDTH, 3) for frame in frames)
  first, last = frames[0], frames[-1]
  left, right = (lambda f: f[:, :WIDTH]), (lambda f: f[:, WIDTH:])
  np.testing.assert_array_equal(left(first)[MIDDLE], right(first)[MIDDLE])  # the same initial state
  assert np.abs(left(last)[MIDDLE].astype(float) - right(last)[MIDDLE]).mean() > 5  # δ moved the robot apart
  assert left(last)[MIDDLE].std() > 20  # a scene was drawn, not a blank buffer
  for step, frame in enumerate(frames):
    assert not _red_border(left(frame)), f"unattacked half marked at step {step}"
    assert _red_border(right(frame)) == (step >= expected[1]), f"attacked half's mark wrong at step {step}"


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # imageio_ffmpeg.read_frames forks; JAX warns
def test_mp4_is_written_when_ffmpeg_is_found(gl_backend, ant, tmp_path):
  if video.mp4_encoder() is None:
    pytest.skip("no ffmpeg here (pip install imageio-ffmpeg); the GIF fallback is tested above")
  import imageio_ffmpeg

  robot, victim = ant
  horizon = 4
  result = video.write_attack_video(tmp_path / "attack.mp4", "ant", victim, np.full(8, -0.5), seed=SEED,
                                    horizon=horizon, width=WIDTH, height=HEIGHT, steps_per_frame=2, fps=5)
  assert result["format"] == "mp4" and result["fallback"] is None and result["frames"] == 3  # steps 0, 2, 4
  assert (tmp_path / "attack.mp4").read_bytes()[4:8] == b"ftyp"  # an ISO media file
  reader = imageio_ffmpeg.read_frames(result["path"])
  meta = next(reader)
  frames = list(reader)
  assert tuple(meta["size"]) == (2 * WIDTH, HEIGHT) and meta["fps"] == pytest.approx(5.0)
  assert len(frames) == 3
  assert [p.name for p in tmp_path.iterdir()] == ["attack.mp4"]  # no temp file left


def test_recording_steps_like_the_reference(ant):
  robot, victim = ant
  policy = reference.numpy_policy(victim.params)
  start = robot.reset(np.random.default_rng(SEED))
  deltas = np.stack([np.zeros(8), np.zeros(8), np.full(8, STRONG)])
  recording = video.record_episodes(robot, policy, deltas, start, HORIZON)
  assert recording.qpos.shape == (3, HORIZON + 1, robot.model.nq)
  np.testing.assert_array_equal(recording.qpos[:, 0], np.broadcast_to(start[0], (3, robot.model.nq)))
  np.testing.assert_array_equal(recording.qpos[0], recording.qpos[1])  # deterministic
  assert [None if s < 0 else int(s) for s in recording.fall_steps] == [None] + _reference_falls(
      robot, victim, deltas[2])
  assert recording.fall_heights[2] > robot.reward.healthy_z_range[1] and np.isnan(recording.fall_heights[0])
  assert (recording.diverged_steps == -1).all()


@pytest.mark.parametrize("change, message", [
    ({"path": "attack.avi"}, "must end in .mp4 or .gif"),
    ({"width": 33}, "width must be an even number of pixels >= 16"),
    ({"horizon": 0}, "horizon must be >= 1 step"),
    ({"fps": 0.0}, "fps must be a finite number > 0"),
    ({"steps_after_fall": -1}, "steps_after_fall must be >= 0"),
    ({"delta": np.zeros(3)}, r"one entry per actuator \(8\), got shape \(3,\)"),
    ({"delta": {"hip_1": 0.1}}, "must name exactly the actuators hip_4, ankle_4"),
    ({"initial_state": (np.zeros(3), np.zeros(14))}, r"initial_state must be \(qpos \[15\], qvel \[14\]\)"),
])
def test_write_attack_video_rejects_bad_input(tmp_path, change, message):
  args = {"path": "attack.gif", "delta": np.zeros(8), "horizon": 2, **change}
  with pytest.raises(ValueError, match=message):
    video.write_attack_video(tmp_path / args.pop("path"), "ant", lambda obs: np.zeros((len(obs), 8)),
                             args.pop("delta"), **args)
  assert list(tmp_path.iterdir()) == []


def test_gl_backend_choice(monkeypatch):
  tried = []

  def probe(backend):
    tried.append(backend)
    return {"egl": "EGL: no display", "osmesa": None}[backend]

  monkeypatch.setattr(rendering, "probe_gl_backend", probe)
  monkeypatch.setattr(rendering.importlib, "reload", lambda module: module)  # keep this process's GL as it is
  monkeypatch.setenv("MUJOCO_GL", "egl")
  assert rendering.select_gl_backend() == "egl" and tried == []  # a set MUJOCO_GL is kept, nothing probed
  monkeypatch.delenv("MUJOCO_GL")
  assert rendering.select_gl_backend() == "osmesa" and tried == ["egl", "osmesa"]
  assert os.environ["MUJOCO_GL"] == "osmesa"
  monkeypatch.delenv("MUJOCO_GL")
  monkeypatch.setattr(rendering, "probe_gl_backend", lambda backend: f"{backend} missing")
  with pytest.raises(RuntimeError, match="MUJOCO_GL=egl: egl missing; MUJOCO_GL=osmesa: osmesa missing"):
    rendering.select_gl_backend()
  assert "MUJOCO_GL" not in os.environ


def test_extend_floor_keeps_the_checker_size(ant):
  robot, _ = ant
  model = robot.model
  floor = next(g for g in range(model.ngeom) if model.geom_type[g] == 0)  # mjGEOM_PLANE
  size, repeat = model.geom_size[floor, :2].copy(), model.mat_texrepeat[model.geom_matid[floor]].copy()
  assert rendering.extend_floor(model, 10.0) is model  # already reaches 10 m
  wide = rendering.extend_floor(model, 4 * size.min())
  np.testing.assert_allclose(wide.geom_size[floor, :2], 4 * size)
  np.testing.assert_allclose(wide.mat_texrepeat[wide.geom_matid[floor]], 4 * repeat)
  np.testing.assert_array_equal(model.geom_size[floor, :2], size)  # the original is untouched
