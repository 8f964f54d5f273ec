"""Sharding the P×M rollouts over devices: same means as one device, DE end to end, resume on another count.

The CPU gets several devices only through ``XLA_FLAGS`` set before JAX starts,
so the multi-device checks run ``tests/sharding_check.py`` in a subprocess
(one process for the default checks: each process recompiles MJX, about 40 s a
compile here). The one-device checks run in this process.

Agreement measured (Ant, untrained policy, P = 3, M = 5, T = 5, 4 CPU devices
against one): 14 of the 15 rollouts agree within 2e-5; one δ = 0 episode
matches the one-device run and a plain step loop through step 4 and then moves
by 0.05 at step 5 (a contact/solver threshold crossed on last-bit differences,
the batch-layout effect the README describes), which moves its candidate's mean
over M = 5 by 0.010. So means are compared to 0.05 and at least 13 of 15
rollouts to 1e-3; a misplaced key or padding row moves returns by whole units.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_attack import checkpoint, sharding

HELPER = Path(__file__).with_name("sharding_check.py")
ROOT = HELPER.parents[1]
MEAN_TOLERANCE, RETURN_TOLERANCE = 0.05, 1e-3


def run_helper(devices: int | None, *args: str, timeout: int = 600) -> dict:
  """Runs the helper on ``devices`` CPU devices (None: the default one) and returns its RESULT."""
  env = dict(os.environ)
  flags = [f for f in env.get("XLA_FLAGS", "").split() if "device_count" not in f]
  if devices is not None:
    flags.append(f"--xla_force_host_platform_device_count={devices}")
  env["XLA_FLAGS"] = " ".join(flags)
  done = subprocess.run([sys.executable, str(HELPER), *args], cwd=ROOT, env=env, capture_output=True, text=True,
                        timeout=timeout)
  lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
  assert done.returncode == 0 and lines, f"helper failed ({done.returncode}):\n{done.stderr[-4000:]}"
  return json.loads(lines[-1][len("RESULT "):])


def assert_agrees(agreement: dict) -> None:
  assert agreement["same_lengths"] and agreement["replicated"] and agreement["diverged"] == 0
  assert agreement["max_abs_mean_difference"] <= MEAN_TOLERANCE, agreement
  assert agreement["rollouts_within_1e-3"] >= agreement["rollouts"] - 2, agreement


def assert_same_search(resumed: dict, uninterrupted: dict) -> None:
  assert resumed["generations"] == uninterrupted["generations"] == [1, 2, 3, 4]
  assert resumed["resumed_from"] == uninterrupted["checkpoint_generation"] == 2
  np.testing.assert_allclose(resumed["history_best"], uninterrupted["history_best"], rtol=1e-4)
  np.testing.assert_allclose(resumed["best_params"], uninterrupted["best_params"], atol=1e-6)


# --- one device: the unsharded code path -------------------------------------------------------------------


def test_one_device_mesh_adds_no_sharding(ant_env, random_ant_policy):
  one = sharding.default_mesh(jax.devices()[:1])
  rows = lambda x: x * 2.0
  assert sharding.shard_rollouts(rows, one) is rows
  assert sharding.replicate({"x": 1}, one) == {"x": 1}
  from mjx_attack.fitness import make_fitness

  fitness = make_fitness(ant_env, random_ant_policy, num_rollouts=2, horizon=2)  # default mesh: the one CPU device
  assert fitness.mesh.size == 1
  jaxpr = str(jax.make_jaxpr(fitness)(jax.random.PRNGKey(0), jnp.zeros((3, ant_env.action_size))))
  assert "shard_map" not in jaxpr and "sharding_constraint" not in jaxpr


def test_padding_and_mesh_errors():
  np.testing.assert_array_equal(sharding.pad_rows(jnp.arange(3), 5), [0, 1, 2, 2, 2])
  assert sharding.pad_rows(jnp.arange(4), 4).shape == (4,)
  mesh = sharding.default_mesh()
  assert sharding.padded_count(15, mesh) == 15 and sharding.rollout_spec(mesh) == jax.sharding.PartitionSpec(("rollouts",))
  with pytest.raises(ValueError, match="at least one device"):
    sharding.default_mesh([])
  with pytest.raises(ValueError, match="jax.sharding.Mesh"):
    sharding.resolve_mesh(jax.devices())
  with sharding.local_models():  # one process: nothing patched
    pass


def test_only_process_zero_writes_checkpoints(tmp_path, monkeypatch):
  snapshot = {"state": {"x": jnp.ones(2)}, "generation": 1, "elapsed_s": 0.5,
              "logs": {"best_fitness": [1.0], "generation_best": [1.0], "num_diverged": [0], "elapsed_s": [0.5]}}
  monkeypatch.setattr(jax, "process_index", lambda: 1)
  checkpoint.save(tmp_path / "other", snapshot, {"a": 1})
  assert not (tmp_path / "other").exists()
  monkeypatch.setattr(jax, "process_index", lambda: 0)
  checkpoint.save(tmp_path / "main", snapshot, {"a": 1})
  assert checkpoint.load(tmp_path / "main", {"x": jnp.zeros(2)}, {"a": 1})["generation"] == 1


# --- several devices, in a subprocess -----------------------------------------------------------------


@pytest.mark.slow  # a one-device mesh runs the unsharded code everywhere else; several devices compile anew
def test_four_devices_evaluator_and_search(tmp_path):
  found = run_helper(4, "toy", "evaluator", "search", "--out", str(tmp_path / "checkpoint"), "--resume-on")
  assert found["device_count"] == 4
  # The mechanism, exactly: a row-wise toy function, every batch size 1..9 on 4, 3 and 2 devices.
  assert found["toy"]["max_abs_difference"] == 0.0 and found["toy"]["outputs_replicated"]
  # The evaluator: 15 rollouts padded to 16, against one device.
  assert_agrees(found["evaluator"]["4"])
  # DE end to end on 4 devices (50 rollouts a generation, padded to 52), replicated state.
  search = found["search"]
  assert search["stopped_by"] == "generations" and search["replicated_state"] and np.isfinite(search["best_fitness"])
  assert search["history_best"][-1] <= search["history_best"][0]


@pytest.mark.slow
def test_a_four_device_search_resumes_on_three(tmp_path):
  # The checkpoint after generation 2 resumed on 3 devices (padded to 51) continues the same search.
  found = run_helper(4, "search", "--out", str(tmp_path / "checkpoint"), "--resume-on", "3")
  assert_same_search(found["resumed"]["3"], found["search"])


@pytest.mark.slow
def test_three_devices_evaluator_and_per_device_compaction(tmp_path):
  found = run_helper(3, "evaluator", "compaction", "--out", str(tmp_path))
  assert found["device_count"] == 3
  assert_agrees(found["evaluator"]["3"])
  assert_agrees(found["compaction"]["3"])  # compaction runs per device on its shard


@pytest.mark.slow
def test_checkpoint_from_four_devices_resumes_in_a_one_device_process(tmp_path):
  saved = run_helper(4, "save", "--out", str(tmp_path / "checkpoint"))
  resumed = run_helper(None, "resume", "--out", str(tmp_path / "checkpoint"))
  assert resumed["device_count"] == 1
  assert_same_search(resumed["resumed"]["1"], saved["search"])


@pytest.mark.slow
def test_two_processes_share_one_mesh_and_only_process_zero_writes(tmp_path):
  with socket.socket() as probe:
    probe.bind(("localhost", 0))
    port = probe.getsockname()[1]
  env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
  procs = [subprocess.Popen([sys.executable, str(HELPER), "multihost", "--out", str(tmp_path), "--process-id", str(i),
                             "--num-processes", "2", "--port", str(port)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True) for i in range(2)]
  outputs = [p.communicate(timeout=600) for p in procs]
  results = []
  for p, (stdout, stderr) in zip(procs, outputs):
    lines = [line for line in stdout.splitlines() if line.startswith("RESULT ")]
    assert p.returncode == 0 and lines, stderr[-4000:]
    results.append(json.loads(lines[-1][len("RESULT "):]))
  for found in results:
    assert found["process_count"] == 2 and found["device_count"] == 4
    assert_same_search(found["resumed"]["4"], found["search"])
  same = ("best_fitness", "best_params", "history_best")  # one program on one global mesh
  assert [results[0]["search"][k] for k in same] == [results[1]["search"][k] for k in same]
  assert (tmp_path / "process0" / "search.json").is_file() and not (tmp_path / "process1").exists()
