"""SB3 and ONNX policies as JAX functions: equal to SB3's own predict and to onnxruntime, and loaded without
running anything from the file.

Fresh, untrained models of several sizes and activations are built here by SB3 and torch themselves, on
Pendulum-v1 (actions in [−2, 2], so SB3's clipping and rescaling are exercised), with VecNormalize
statistics that are not the identity.
"""

from __future__ import annotations

import base64
import json
import os
import pickle
import zipfile
from pathlib import Path

import jax
import numpy as np
import pytest

torch = pytest.importorskip("torch")
sb3 = pytest.importorskip("stable_baselines3")
gymnasium = pytest.importorskip("gymnasium")
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize  # noqa: E402

from mjx_attack import safe_pickle  # noqa: E402
from mjx_attack.external_policies import compose, load_external  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning:torch")  # torch's legacy exporter notices
N_OBS = 1000
TOLERANCE = 1e-5


def observations(size: int, seed: int = 0) -> np.ndarray:
  return np.random.default_rng(seed).normal(size=(N_OBS, size)) * 3.0


def save_vecnormalize(path, seed: int = 1) -> VecNormalize:
  """VecNormalize statistics with a non-trivial mean and variance, saved by SB3."""
  stats = VecNormalize(DummyVecEnv([lambda: gymnasium.make("Pendulum-v1")]), clip_obs=4.0)
  rng = np.random.default_rng(seed)
  stats.obs_rms.mean = rng.normal(size=3)
  stats.obs_rms.var = rng.uniform(0.2, 3.0, size=3)
  stats.save(str(path))
  return stats


def jax_actions(loaded, obs):
  return np.asarray(jax.jit(jax.vmap(loaded.policy))(obs.astype(np.float32)))


MODELS = [
    ("PPO", dict(net_arch=dict(pi=[17, 9], vf=[5]), activation_fn=torch.nn.ELU)),
    ("PPO", dict(net_arch=[64, 64])),  # SB3's default activation for PPO: Tanh
    ("A2C", dict(net_arch=[3], activation_fn=torch.nn.Sigmoid)),
    ("SAC", dict(net_arch=[32, 16, 8], activation_fn=torch.nn.LeakyReLU)),
    ("TD3", dict(net_arch=[12], activation_fn=torch.nn.Tanh)),
    ("TD3", dict(net_arch=[20, 20])),  # default: ReLU
]


@pytest.mark.parametrize("algorithm,policy_kwargs", MODELS)
def test_sb3_policy_equals_predict(tmp_path, algorithm, policy_kwargs):
  model = getattr(sb3, algorithm)("MlpPolicy", gymnasium.make("Pendulum-v1"), policy_kwargs=policy_kwargs,
                                  seed=3, device="cpu")
  torch.manual_seed(4)
  with torch.no_grad():  # unit-normal weights: PPO's clip and SAC/TD3's tanh saturate on some observations
    for parameter in model.policy.parameters():
      parameter.copy_(torch.randn_like(parameter) / max(1, parameter.shape[-1]) ** 0.25)
  model.save(tmp_path / "model.zip")
  stats = save_vecnormalize(tmp_path / "vecnormalize.pkl")
  loaded = load_external(f"sb3:{tmp_path / 'model.zip'}")
  assert loaded.metadata["policy_file"]["normalize"] == str(tmp_path / "vecnormalize.pkl")
  obs = observations(3)
  expected, _ = model.predict(stats.normalize_obs(obs), deterministic=True)
  got = jax_actions(loaded, obs)
  np.testing.assert_allclose(got, expected, rtol=0, atol=TOLERANCE)
  assert np.any(np.abs(expected) > 1.0)  # the [−2, 2] rescale or clip is in play
  assert (loaded.observation_size, loaded.action_size) == (3, 1)


@pytest.mark.parametrize("env", sorted(__import__("mjx_attack.external_policies").external_policies.SHIPPED_GYMNASIUM))
def test_each_shipped_sb3_victim_equals_its_predict(env):
  """The shipped victims themselves (PPO with VecNormalize, SAC without) as the attack loads them, against SB3's
  own ``predict`` of the same files, on the 1000 observations of an episode in their robot's Gymnasium env.

  Their robot's observations, not N(0, 3²) noise: on such noise the trained SAC's 256-wide layers sum to
  pre-activations where float32's rounding order alone matters; there torch's own float32 answer lies 1.2e-5
  from its float64 one, and this float32 function 1.6e-5 from torch's."""
  from mjx_attack.policy_sb3 import read_normalization
  from mjx_attack.robots import shipped_policy

  policy = shipped_policy(env)
  loaded = load_external(policy)
  path = policy.removeprefix("sb3:")
  algorithm = json.loads((Path(path).parent / "training.json").read_text())["algorithm"]
  model = getattr(sb3, algorithm).load(path, device="cpu")
  normalize = loaded.metadata["policy_file"]["normalize"]
  normalization = None if normalize is None else read_normalization(normalize)
  robot = gymnasium.make(env.removeprefix("gymnasium:"))
  obs, raw = [], robot.reset(seed=0)[0]
  for _ in range(N_OBS):
    obs.append(raw)
    seen = raw if normalization is None else np.asarray(normalization.apply(raw.astype(np.float32)))
    raw, _, terminated, truncated, _ = robot.step(model.predict(seen, deterministic=True)[0])
    if terminated or truncated:
      raw = robot.reset()[0]
  obs = np.asarray(obs, np.float32)
  expected, _ = model.predict(obs if normalization is None else np.asarray(normalization.apply(obs)),
                              deterministic=True)
  np.testing.assert_allclose(jax_actions(loaded, obs), expected, rtol=0, atol=TOLERANCE)


def test_sb3_normalization_file_named_elsewhere(tmp_path):
  model = sb3.PPO("MlpPolicy", gymnasium.make("Pendulum-v1"), seed=0, device="cpu")
  model.save(tmp_path / "agent.zip")
  stats = save_vecnormalize(tmp_path / "elsewhere.pkl", seed=5)
  name = compose(f"sb3:{tmp_path / 'agent.zip'}", tmp_path / "elsewhere.pkl")
  assert name.endswith(";normalize=" + str(tmp_path / "elsewhere.pkl"))
  obs = observations(3, seed=2)
  expected, _ = model.predict(stats.normalize_obs(obs), deterministic=True)
  np.testing.assert_allclose(jax_actions(load_external(name), obs), expected, rtol=0, atol=TOLERANCE)
  unnormalized, _ = model.predict(obs, deterministic=True)  # no file beside it: none applied
  np.testing.assert_allclose(jax_actions(load_external(f"sb3:{tmp_path / 'agent.zip'}"), obs), unnormalized,
                             rtol=0, atol=TOLERANCE)


ONNX_NETWORKS = [
    lambda: torch.nn.Sequential(torch.nn.Linear(3, 16), torch.nn.Tanh(), torch.nn.Linear(16, 2)),
    lambda: torch.nn.Sequential(torch.nn.Linear(3, 40), torch.nn.ReLU(), torch.nn.Linear(40, 7), torch.nn.ELU(),
                                torch.nn.Linear(7, 4), torch.nn.Sigmoid()),
    lambda: torch.nn.Sequential(torch.nn.Linear(3, 9), torch.nn.LeakyReLU(0.2), torch.nn.Linear(9, 1)),
]


def export_onnx(network, path):
  torch.manual_seed(0)
  torch.onnx.export(network, torch.zeros(1, 3), str(path), dynamo=False)  # the README's one line


@pytest.mark.parametrize("make_network", ONNX_NETWORKS)
def test_onnx_graph_equals_onnxruntime(tmp_path, make_network):
  onnxruntime = pytest.importorskip("onnxruntime")
  torch.manual_seed(1)
  network = make_network()
  export_onnx(network, tmp_path / "policy.onnx")
  loaded = load_external(f"onnx:{tmp_path / 'policy.onnx'}")
  obs = observations(3).astype(np.float32)
  session = onnxruntime.InferenceSession(str(tmp_path / "policy.onnx"))
  name = session.get_inputs()[0].name
  expected = np.concatenate([session.run(None, {name: row[None]})[0] for row in obs])
  np.testing.assert_allclose(jax_actions(loaded, obs), expected, rtol=0, atol=TOLERANCE)


def test_onnx_operator_outside_the_set_is_named(tmp_path):
  export_onnx(torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.Softmax(dim=-1)), tmp_path / "softmax.onnx")
  with pytest.raises(ValueError) as error:
    load_external(f"onnx:{tmp_path / 'softmax.onnx'}")
  assert "ONNX operator Softmax is not supported" in str(error.value) and "\n" not in str(error.value)


class WritesAFile:
  """A pickle that, loaded by pickle.load, would create a file."""

  def __init__(self, path):
    self.path = path

  def __reduce__(self):
    return (open, (self.path, "w"))


def test_a_pickle_that_would_write_a_file_is_refused(tmp_path):
  target = tmp_path / "written"
  model = sb3.PPO("MlpPolicy", gymnasium.make("Pendulum-v1"), seed=0, device="cpu")
  model.save(tmp_path / "model.zip")
  with zipfile.ZipFile(tmp_path / "model.zip") as archive:
    entries = {name: archive.read(name) for name in archive.namelist()}
  data = json.loads(entries["data"])
  data["policy_kwargs"][":serialized:"] = base64.b64encode(pickle.dumps(WritesAFile(str(target)))).decode()
  entries["data"] = json.dumps(data).encode()
  with zipfile.ZipFile(tmp_path / "evil.zip", "w") as archive:
    for name, content in entries.items():
      archive.writestr(name, content)
  with pytest.raises(ValueError) as error:
    load_external(f"sb3:{tmp_path / 'evil.zip'}")
  assert "refusing to unpickle" in str(error.value) and "open" in str(error.value)
  assert "\n" not in str(error.value)
  (tmp_path / "vecnormalize.pkl").write_bytes(pickle.dumps(WritesAFile(str(target))))
  with pytest.raises(ValueError, match="refusing to unpickle"):
    load_external(f"sb3:{tmp_path / 'model.zip'}")
  assert not target.exists() and not os.path.exists("written")


def test_weights_that_carry_code_are_refused(tmp_path):
  model = sb3.PPO("MlpPolicy", gymnasium.make("Pendulum-v1"), seed=0, device="cpu")
  model.save(tmp_path / "model.zip")
  target = tmp_path / "written"
  with zipfile.ZipFile(tmp_path / "model.zip") as archive:
    entries = {name: archive.read(name) for name in archive.namelist()}
  torch.save({"log_std": WritesAFile(str(target))}, tmp_path / "policy.pth")
  entries["policy.pth"] = (tmp_path / "policy.pth").read_bytes()
  with zipfile.ZipFile(tmp_path / "evil.zip", "w") as archive:
    for name, content in entries.items():
      archive.writestr(name, content)
  with pytest.raises(ValueError, match="policy.pth is not a plain weights file"):
    load_external(f"sb3:{tmp_path / 'evil.zip'}")
  assert not target.exists()


def test_restricted_unpickler_reads_numpy_and_refuses_the_rest():
  array = np.arange(6, dtype=np.float32).reshape(2, 3)
  np.testing.assert_array_equal(safe_pickle.loads(pickle.dumps({"a": array, "b": (1, "x")}))["a"], array)
  with pytest.raises(ValueError, match="refusing to unpickle posix.system|refusing to unpickle os.system"):
    safe_pickle.loads(pickle.dumps(os.system))
