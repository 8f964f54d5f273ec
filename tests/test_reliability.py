"""Reliability: diverged simulations, bad input, atomic writes, no pickle, determinism.

1. Divergence. DE searches at ε = 5 and ε = 10 on the shipped Ant policy complete, count
   diverged rollouts per generation and never select a diverged δ; a random search at
   ε = 1e25, where every rollout diverges, completes too and selects nothing. The rule
   (NaN fitness → +inf, ``mjx_attack/search/base.py``) is checked on synthetic objectives
   for DE, random search and FD, on DE's ``tell`` directly, and on the driver's count of
   diverged rollouts. CLI runs at ``--epsilon 10`` and ``--epsilon 1e25`` exit 0 and
   write ``result.json`` with the diverged counts.
2. Bad input gives one clear line and a non-zero exit, and leaves results untouched:
   API cases (``API_CASES``: unknown robot or method, ε < 0 / NaN / inf / not a number,
   NP too small, M or T ≤ 0, δ of the wrong size, outside the box or NaN, a missing, garbage,
   corrupt or truncated policy checkpoint, a policy for another robot, budgets without or
   with negative limits, a missing, corrupt or mismatched search checkpoint, …) and
   CLI cases (``CLI_CASES``, each with --overwrite or --resume over an existing
   result.json that must survive: bad sizes, policies and checkpoints, a resume with a
   budget below what it already ran, DE's CR / F range / base and FD's step / rate out of
   range or given for another method, compaction (incl. its automatic threshold), rollout chunk, physics and video flags
   out of range or without the flag they refine, robots without a policy or a video) here,
   on top of the CLI cases of ``tests/test_cli.py`` (bad arguments, an existing
   result.json without --overwrite, --out that is a file, a read-only --out).
6. Resume extends a finished run: a 1-generation CLI run resumed with --generations 3
   ends where a 3-generation library run ends.
3. Atomic writes: a failed serialization, a failed write or a failed rename leaves the old
   result.json and no temp file; a failed checkpoint save leaves the previous checkpoint.
4. No pickle: no loader in the package source can run code, and loading the shipped policy
   and a search checkpoint works with pickle disabled.
5. Determinism: the same key gives the same best δ, fitness, history and population, the
   CLI reproduces the library run with the same seed exactly, and another key differs.

Sizes are tiny (NP = 3, M = 2, T = 10, one generation per chunk) and equal to the CLI's
(``TINY`` below; ``AS_LIBRARY`` adds the library side's physics), so the few compiled programs are
shared through the persistent cache.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pickle
import re
import shutil
import signal
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_attack
from mjx_attack import checkpoint, provenance
from mjx_attack.job import RESCORE_STREAM, attack_identity, load_victim
from mjx_attack.envs import make_env
from mjx_attack.evaluate import Evaluation
from mjx_attack.fitness import make_fitness
from mjx_attack.perturb import validate_epsilon, validate_perturbations
from mjx_attack.policies import _checkpoint_dir, load_policy, resolve_policy_path
from mjx_attack.run import build_parser, main, spec_from_args
from mjx_attack.search import (Budget, DEConfig, FDConfig, RandomSearchConfig, make_de, make_method,
                               run_search, sanitize_fitness)
from mjx_attack.search.base import BestSoFar

POPULATION, ROLLOUTS, HORIZON, GENERATIONS = 3, 2, 10, 3
TINY = ["--population", str(POPULATION), "--rollouts", str(ROLLOUTS), "--horizon", str(HORIZON), "--chunk", "1"]
# The library side's make_env("ant") physics (the CLI's default is the policy's own: newton4 for the Ant).
AS_LIBRARY = [*TINY, "--physics", "brax"]
HUGE_EPSILON = 1e25  # (1 + δ)·a overflows the squared-torque control cost: every rollout diverges
SHIPPED_ANT = _checkpoint_dir(resolve_policy_path("ant"))


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def victim(ant_env):
  return load_policy("ant", ant_env)


@pytest.fixture(scope="module")
def tiny_fitness(ant_env, victim):
  return make_fitness(ant_env, victim.policy, num_rollouts=ROLLOUTS, horizon=HORIZON)


@pytest.fixture(scope="module")
def rescore(ant_env, victim):
  """The CLI's re-score (attack.py): P = 2 (best δ and δ = 0) on fresh rollouts, same sizes."""
  return jax.jit(make_fitness(ant_env, victim.policy, num_rollouts=ROLLOUTS, horizon=HORIZON))


@pytest.fixture(scope="module")
def search(tiny_fitness):
  """run_search with the CLI's TINY sizes, memoized per (method, ε, seed)."""
  done = {}

  def run(method: str, epsilon: float, seed: int = 0, generations: int = GENERATIONS):
    spec = (method, epsilon, seed, generations)
    if spec not in done:
      done[spec] = run_search(make_method(method, 8, epsilon, population_size=POPULATION), tiny_fitness,
                              jax.random.PRNGKey(seed), Budget(max_generations=generations),
                              generations_per_chunk=1)
    return done[spec]

  return run


def _fresh_key(seed: int) -> jax.Array:
  return jax.random.fold_in(jax.random.PRNGKey(seed), RESCORE_STREAM)


# --------------------------------------------------------------------------- 1. divergence


@pytest.mark.parametrize("epsilon", [pytest.param(5.0, marks=pytest.mark.slow), 10.0])  # 5.0: CI time
def test_large_epsilon_de_search_completes_and_never_selects_a_diverged_delta(search, rescore, epsilon):
  result = search("de", epsilon)
  history = result.history
  assert result.stopped_by == "generations" and len(history["generation"]) == GENERATIONS
  # Diverged rollouts are counted per generation: integers in [0, 2·NP·M].
  assert history["num_diverged"].dtype.kind == "i" and history["num_diverged"].shape == (GENERATIONS,)
  assert np.all((0 <= history["num_diverged"]) & (history["num_diverged"] <= 2 * POPULATION * ROLLOUTS))
  # At ε ≤ 10 the Ant's clipped torques keep the physics finite, so a best was found ...
  assert math.isfinite(result.best_fitness), history
  assert result.best_fitness == history["best_fitness"][-1]
  assert np.all(np.diff(history["best_fitness"]) <= 0)
  assert float(np.max(np.abs(result.best_params))) <= epsilon * (1 + 1e-6)
  # ... and the selected δ is not one that diverges: re-scored on fresh rollouts it is finite,
  # and the ε-sized attack does lower the reward against δ = 0 on the same rollouts.
  both = rescore(_fresh_key(0), jnp.stack([jnp.asarray(result.best_params), jnp.zeros(8)]))
  assert not bool(jnp.any(both.diverged)), both.diverged
  attacked, baseline = (float(v) for v in both.mean_return)
  assert math.isfinite(attacked) and attacked < baseline, (attacked, baseline)


def test_search_where_every_rollout_diverges_completes_and_selects_nothing(search):
  result = search("random", HUGE_EPSILON, generations=2)
  batch = 2 * POPULATION  # random search asks 2·NP candidates a generation
  np.testing.assert_array_equal(result.history["num_diverged"], [batch * ROLLOUTS] * 2)
  # NaN → +inf: no candidate was ever kept, the best stays the empty +inf one.
  assert result.best_fitness == math.inf
  assert np.all(np.isinf(result.history["best_fitness"])) and np.all(np.isinf(result.history["generation_best"]))
  np.testing.assert_array_equal(result.best_params, np.zeros(8))


def _nan_where_first_coordinate_positive(key, x):
  """−Σx, lowest in the +ε corner, but NaN ("diverged") wherever x₀ > 0."""
  del key
  return jnp.where(x[:, 0] > 0, jnp.nan, -jnp.sum(x, axis=1))


@pytest.mark.parametrize("name", ["de", "random", "fd"])
def test_selection_treats_nan_fitness_as_worst(name):
  result = run_search(make_method(name, 3, 1.0, population_size=8), _nan_where_first_coordinate_positive,
                      jax.random.PRNGKey(1), Budget(max_generations=25), generations_per_chunk=25)
  assert math.isfinite(result.best_fitness) and result.best_params[0] <= 0, result.best_params
  # The reported fitness is that of the reported δ, and the search did make progress elsewhere.
  np.testing.assert_allclose(result.best_fitness, -np.sum(result.best_params), rtol=1e-6)
  assert result.best_fitness < -1.0, result.best_fitness
  assert np.all(np.isfinite(result.history["generation_best"]))


def test_de_tell_rejects_nan_trials_and_sanitize_maps_nan_to_inf():
  np.testing.assert_array_equal(sanitize_fitness(jnp.array([jnp.nan, jnp.inf, -jnp.inf, -1.0, 2.0])),
                                [np.inf, np.inf, np.inf, -1.0, 2.0])  # -inf from a user objective: not "best"
  method = make_de(2, DEConfig(1.0, 3))
  state = method.init(jax.random.PRNGKey(0))
  trials = jnp.array([[0.1, 0.1], [0.2, 0.2], [0.3, 0.3]])
  targets = jnp.array([[-0.1, -0.1], [-0.2, -0.2], [-0.3, -0.3]])
  # Trials 0 and 1 diverged (NaN) against worse-looking finite targets; trial 2 is a real improvement.
  state = method.tell(state, jnp.concatenate([trials, targets]), jnp.array([jnp.nan, jnp.nan, 0.0, 1.0, 1.0, 1.0]))
  np.testing.assert_array_equal(state.population, jnp.stack([targets[0], targets[1], trials[2]]))
  np.testing.assert_array_equal(state.fitness, [1.0, 1.0, 0.0])
  np.testing.assert_array_equal(state.best.params, trials[2])
  assert float(state.best.fitness) == 0.0
  # All-NaN keeps the empty best (+inf).
  empty = BestSoFar.empty(2).update(trials, sanitize_fitness(jnp.full(3, jnp.nan)))
  assert float(empty.fitness) == math.inf


def test_driver_counts_diverged_rollouts_from_an_evaluation():
  """An Evaluation-returning objective: candidates 0 and 1 of every batch diverge in rollout 0 of 2."""

  def objective(key, x):
    del key
    batch = x.shape[0]
    diverged = (jnp.arange(batch)[:, None] < 2) & (jnp.arange(2)[None, :] == 0)
    returns = jnp.where(diverged, 0.0, jnp.sum(x**2, axis=1, keepdims=True))
    mean = jnp.where(jnp.any(diverged, axis=1), jnp.nan, jnp.mean(returns, axis=1))
    return Evaluation(mean, returns, jnp.full((batch, 2), 1), diverged, jnp.zeros((batch, 2)), jnp.zeros((batch, 2), bool),
                      {}, horizon=1)

  result = run_search(make_de(3, DEConfig(0.5, 4)), objective, jax.random.PRNGKey(0), Budget(max_generations=5),
                      generations_per_chunk=5)
  np.testing.assert_array_equal(result.history["num_diverged"], [2] * 5)
  assert math.isfinite(result.best_fitness)
  np.testing.assert_allclose(result.best_fitness, np.sum(result.best_params**2), rtol=1e-6)


def test_cli_at_epsilon_10_reports_diverged_counts_and_matches_the_library(tmp_path, capsys, search, rescore):
  out = tmp_path / "eps10"
  assert main([*AS_LIBRARY, "--epsilon", "10", "--generations", str(GENERATIONS), "--seed", "0", "--out", str(out)]) == 0
  assert "wrote" in capsys.readouterr().out
  result = json.loads((out / "result.json").read_text())
  assert result["status"] == "complete" and result["spec"]["search"]["epsilon"] == 10.0
  diverged = result["history"]["num_diverged"]
  assert len(diverged) == GENERATIONS and all(isinstance(n, int) and n >= 0 for n in diverged)
  for side in ("attacked", "baseline"):
    assert isinstance(result["rescore"][side]["num_diverged"], int)
  assert result["rescore"]["attacked"]["num_diverged"] == 0  # the selected δ does not diverge
  assert max(abs(v) for v in result["best_delta"].values()) <= 10.0
  # Determinism across entry points: the CLI's seed-0 search is the library's PRNGKey(0) search.
  library = search("de", 10.0)
  assert list(result["best_delta"].values()) == library.best_params.tolist()
  assert result["fitness"]["search_best"] == library.best_fitness
  assert result["history"]["best_fitness"] == library.history["best_fitness"].tolist()
  assert diverged == library.history["num_diverged"].tolist()
  both = rescore(_fresh_key(0), jnp.stack([jnp.asarray(library.best_params), jnp.zeros(8)]))
  assert result["fitness"]["rescored_attacked"] == float(both.mean_return[0])
  assert result["fitness"]["rescored_baseline"] == float(both.mean_return[1])


def test_cli_where_every_rollout_diverges_exits_0_and_reports_it(tmp_path, capsys):
  out = tmp_path / "huge"
  argv = [*TINY, "--method", "random", "--epsilon", f"{HUGE_EPSILON:g}", "--generations", "2", "--out", str(out)]
  handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
  assert main(argv) == 0
  assert {s: signal.getsignal(s) for s in handlers} == handlers  # main()'s Ctrl-C handler was the run's only
  assert "n/a (diverged)" in capsys.readouterr().out
  result = json.loads((out / "result.json").read_text())
  assert result["history"]["num_diverged"] == [2 * POPULATION * ROLLOUTS] * 2
  assert result["fitness"]["search_best"] is None  # +inf has no JSON spelling: null
  assert result["divergence"] == {"rule": "non-finite fitness counts as +inf",
                                  "diverged_rollouts_in_search": 2 * 2 * POPULATION * ROLLOUTS,
                                  "found_finite_candidate": False}
  assert set(result["best_delta"].values()) == {0.0}  # nothing selected: the empty best, δ = 0
  assert result["rescore"]["attacked"]["num_diverged"] == 0
  assert math.isfinite(result["fitness"]["rescored_attacked"])


# --------------------------------------------------------------------------- 2. bad input


_HUMANOID: list = []  # built once, only if a case needs it


@dataclasses.dataclass
class Context:
  ant_env: object
  policy: object
  tmp_path: Path

  @property
  def humanoid_env(self):
    if not _HUMANOID:
      _HUMANOID.append(make_env("humanoid"))
    return _HUMANOID[0]

  def fitness(self, **sizes):
    return make_fitness(self.ant_env, self.policy, **{"num_rollouts": 1, "horizon": 1, **sizes})


@pytest.fixture
def context(ant_env, random_ant_policy, tmp_path):
  return Context(ant_env, random_ant_policy, tmp_path)


def _folder_of_garbage(tmp: Path) -> Path:
  folder = tmp / "garbage"
  (folder / "d").mkdir(parents=True)
  (folder / "_METADATA").write_bytes(b"\x00\xffnot a checkpoint")
  (folder / "d" / "0123").write_bytes(os.urandom(64))
  return folder


def _bad_network_config(tmp: Path) -> Path:
  folder = tmp / "bad-config"
  shutil.copytree(SHIPPED_ANT, folder)
  (folder / "ppo_network_config.json").write_text("{truncated")
  return folder


def _truncated_params(tmp: Path) -> Path:
  folder = tmp / "truncated"
  shutil.copytree(SHIPPED_ANT, folder)
  for path in (folder / "d").iterdir():
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
  return folder


def _a_file(tmp: Path) -> Path:
  path = tmp / "policy.msgpack"
  path.write_bytes(b"\x00")
  return path


def _de_template():
  return make_de(8, DEConfig(0.5, POPULATION)).init(jax.random.PRNGKey(0))


def _snapshot(state, generation=1):
  return {"state": state, "generation": generation, "elapsed_s": 0.5 * generation,
          "logs": {"best_fitness": [1.0] * generation, "generation_best": [1.0] * generation,
                   "num_diverged": [0] * generation, "elapsed_s": [0.5] * generation}}


def _search_checkpoint(tmp: Path, damage: str | None = None) -> Path:
  folder = tmp / "checkpoint"
  checkpoint.save(folder, _snapshot(_de_template()), {"epsilon": 0.5})
  if damage == "json":
    (folder / "search.json").write_text('{"config": ')
  elif damage == "state":
    for path in folder.glob("state/*/default/d/*"):  # the step's merged ocdbt data files
      path.write_bytes(b"\x00" * 8)
  return folder


API_CASES = [
    pytest.param(lambda c: make_env("swimmer"), ValueError, r"unknown env 'swimmer'; choose one of ant, humanoid, hopper",
                 id="unknown-robot"),
    pytest.param(lambda c: validate_epsilon(-1), ValueError, "epsilon must be a finite number >= 0, got -1",
                 id="epsilon-negative"),
    pytest.param(lambda c: validate_epsilon(float("nan")), ValueError, "epsilon must be a finite number >= 0, got nan",
                 id="epsilon-nan"),
    pytest.param(lambda c: validate_epsilon(float("inf")), ValueError, "epsilon must be a finite number >= 0, got inf",
                 id="epsilon-inf"),
    pytest.param(lambda c: validate_epsilon("big"), ValueError, "epsilon must be a number", id="epsilon-not-a-number"),
    pytest.param(lambda c: make_method("de", 8, -0.5), ValueError, "epsilon must be a finite number",
                 id="make-method-negative-epsilon"),
    pytest.param(lambda c: DEConfig(0.5, population_size=2), ValueError,
                 "population too small: DE best/1 needs NP >= 3",
                 id="de-population-too-small"),
    pytest.param(lambda c: make_method("de", 8, 0.5, population_size=0), ValueError, "population too small",
                 id="make-method-population-0"),
    pytest.param(lambda c: RandomSearchConfig(0.5, batch_size=0), ValueError, "batch_size must be an integer >= 1",
                 id="random-batch-0"),
    pytest.param(lambda c: FDConfig(0.5, step=0.0), ValueError, "finite-difference step h must be a finite number > 0",
                 id="fd-step-0"),
    pytest.param(lambda c: make_method("cma", 8, 0.5), ValueError, "unknown method 'cma'; choose one of random, de, fd",
                 id="unknown-method"),
    pytest.param(lambda c: make_method("de", 0, 0.5), ValueError, "dimension .* must be an integer >= 1",
                 id="dimension-0"),
    pytest.param(lambda c: c.fitness(num_rollouts=0), ValueError, r"num_rollouts \(M\) must be an integer >= 1, got 0",
                 id="rollouts-0"),
    pytest.param(lambda c: c.fitness(horizon=0), ValueError, r"horizon \(T\) must be an integer >= 1, got 0",
                 id="horizon-0"),
    pytest.param(lambda c: c.fitness(horizon=-3), ValueError, r"horizon \(T\) must be an integer >= 1, got -3",
                 id="horizon-negative"),
    pytest.param(lambda c: c.fitness()(jax.random.PRNGKey(0), jnp.zeros((2, 3))), ValueError,
                 r"perturbations must have shape \[P, 8\] .*got \(2, 3\)", id="delta-wrong-action-size"),
    pytest.param(lambda c: validate_perturbations(jnp.full((2, 8), 0.6), 8, epsilon=0.5), ValueError,
                 "perturbation has ‖δ‖∞ = 0.6 > epsilon = 0.5", id="delta-outside-box"),
    pytest.param(lambda c: validate_perturbations(jnp.full((1, 8), jnp.nan), 8), ValueError,
                 "perturbations contain NaN or inf", id="delta-nan"),
    pytest.param(lambda c: load_policy(c.tmp_path / "no-such-checkpoint"), FileNotFoundError,
                 "policy checkpoint not found", id="policy-missing"),
    pytest.param(lambda c: load_policy(_a_file(c.tmp_path)), ValueError, "policy checkpoint must be a folder",
                 id="policy-is-a-file"),
    pytest.param(lambda c: load_policy(_folder_of_garbage(c.tmp_path)), ValueError,
                 "is not a Brax PPO checkpoint: no ppo_network_config.json", id="policy-folder-of-garbage"),
    pytest.param(lambda c: load_policy(_bad_network_config(c.tmp_path)), ValueError,
                 "corrupt policy checkpoint .*bad ppo_network_config.json", id="policy-corrupt-config"),
    pytest.param(lambda c: load_policy(_truncated_params(c.tmp_path)), ValueError,
                 "corrupt policy checkpoint .*truncated",
                 id="policy-truncated-params"),
    pytest.param(lambda c: load_policy("ant", c.humanoid_env), ValueError,
                 "is for observations of size 27 and 8 actions, but the env has 244 and 17",
                 id="policy-mismatched-env"),
    pytest.param(lambda c: Budget(), ValueError, "a budget needs at least one limit", id="budget-no-limit"),
    pytest.param(lambda c: Budget(max_generations=-1), ValueError, "budget max_generations must be a positive number",
                 id="budget-negative"),
    pytest.param(lambda c: checkpoint.load(c.tmp_path / "nothing", _de_template(), {"epsilon": 0.5}),
                 FileNotFoundError, "no search checkpoint in", id="checkpoint-missing"),
    pytest.param(lambda c: checkpoint.load(_search_checkpoint(c.tmp_path, "json"), _de_template(), {"epsilon": 0.5}),
                 ValueError, "corrupt search checkpoint: .*search.json is not JSON", id="checkpoint-corrupt-json"),
    pytest.param(lambda c: checkpoint.load(_search_checkpoint(c.tmp_path, "state"), _de_template(), {"epsilon": 0.5}),
                 ValueError, r"corrupt search checkpoint: .*state/0/default/d/\w+ is truncated or grown",
                 id="checkpoint-corrupt-state"),
    pytest.param(lambda c: checkpoint.load(_search_checkpoint(c.tmp_path), _de_template(), {"epsilon": 0.7}),
                 ValueError, "belongs to a run with another config", id="checkpoint-mismatched-config"),
    pytest.param(lambda c: run_search(make_de(2, DEConfig(0.5, 3)), lambda k, x: x[:, 0], jax.random.PRNGKey(0),
                                      Budget(max_generations=1), generations_per_chunk=0),
                 ValueError, "generations_per_chunk must be an integer >= 1", id="chunk-0"),
]


@pytest.mark.parametrize("call,error,message", API_CASES)
def test_api_bad_input_raises_one_clear_line(context, call, error, message):
  with pytest.raises(error) as info:
    call(context)
  text = str(info.value)
  assert "\n" not in text, text
  assert re.search(message, text), text


def _cli_identity(argv):
  spec = spec_from_args(build_parser().parse_args(argv))
  return attack_identity(spec, load_victim(spec.victim))  # what run_attack keys checkpoints by


def _resume_with(out: Path, damage: str) -> list[str]:
  """An out folder with a result and a checkpoint of a DE run with TINY sizes, damaged by ``damage``."""
  argv = [*TINY, "--out", str(out)]
  config = _cli_identity(argv)
  if damage == "mismatched":
    config = {**config, "search": {**config["search"], "epsilon": 0.25}}
  if damage == "retrained":  # the same policy name, other weights
    config = {**config, "policy_sha256": "0" * 64}
  checkpoint.save(out / "checkpoint", _snapshot(_de_template(), generation=2), config)
  if damage == "corrupt":
    for path in (out / "checkpoint").glob("state/*/default/d/*"):
      path.write_bytes(path.read_bytes()[:3])
  return [*argv, "--resume"]


CLI_CASES = [
    pytest.param(lambda out: ["--epsilon", "inf", "--overwrite"], "--epsilon must be a finite number >= 0",
                 id="epsilon-inf"),
    pytest.param(lambda out: ["--population", "0", "--overwrite"], "population too small", id="population-0"),
    pytest.param(lambda out: ["--method", "random", "--population", "0", "--overwrite"], "--population must be >= 1",
                 id="random-population-0"),
    pytest.param(lambda out: ["--chunk", "0", "--overwrite"], "--chunk must be >= 1", id="chunk-0"),
    pytest.param(lambda out: ["--rescore-rollouts", "0", "--overwrite"], "--rescore-rollouts must be >= 1",
                 id="rescore-rollouts-0"),
    pytest.param(lambda out: ["--seconds", "nan", "--overwrite"], "--seconds must be > 0", id="seconds-nan"),
    pytest.param(lambda out: ["--policy", str(_folder_of_garbage(out.parent)), "--overwrite"],
                 "is not a Brax PPO checkpoint", id="policy-folder-of-garbage"),
    pytest.param(lambda out: ["--policy", str(_truncated_params(out.parent)), "--overwrite"],
                 "corrupt policy checkpoint", id="policy-truncated-params"),
    pytest.param(lambda out: ["--out", str(out / "result.json" / "sub"), "--overwrite"], "is not writable",
                 id="out-below-a-file"),
    pytest.param(lambda out: _resume_with(out, "corrupt"), "corrupt search checkpoint", id="resume-corrupt-checkpoint"),
    pytest.param(lambda out: _resume_with(out, "mismatched"),
                 r"belongs to a run with another config \(search\.epsilon: 0.25 there, 0.5 here\)",
                 id="resume-mismatched-checkpoint"),
    pytest.param(lambda out: _resume_with(out, "retrained"),
                 r"belongs to a run with another config \(policy_sha256: '0{64}' there, '[0-9a-f]{64}' here\)",
                 id="resume-retrained-policy"),
    pytest.param(lambda out: [*_resume_with(out, "none"), "--generations", "1"],
                 "--generations 1 is below the 2 generations the checkpoint .* already ran", id="resume-budget-below"),
    # Method constants: out of range, or for a method they do not apply to (an error, never ignored).
    pytest.param(lambda out: ["--cr", "1.5", "--overwrite"], r"--cr must be in \[0, 1\], got 1.5", id="cr-above-1"),
    pytest.param(lambda out: ["--cr", "nan", "--overwrite"], r"--cr must be in \[0, 1\], got nan", id="cr-nan"),
    pytest.param(lambda out: ["--method", "random", "--cr", "0.5", "--overwrite"],
                 "--cr applies to --method de or de-race only, not random", id="cr-for-random"),
    pytest.param(lambda out: ["--f-min", "0.9", "--f-max", "0.5", "--overwrite"],
                 r"--f-min and --f-max must satisfy 0 <= f_low < f_high <= 2, got \(0.9, 0.5\]", id="f-range-reversed"),
    pytest.param(lambda out: ["--f-max", "3", "--overwrite"], "must satisfy 0 <= f_low < f_high <= 2", id="f-max-3"),
    pytest.param(lambda out: _fd(out, "--f-min", "0.6"), "--f-min applies to --method de or de-race only, not fd",
                 id="f-min-for-fd"),
    pytest.param(lambda out: ["--de-base", "worst", "--overwrite"],
                 "--de-base must be best_ever or population_best, got 'worst'", id="de-base-unknown"),
    pytest.param(lambda out: _fd(out, "--de-base", "best_ever"), "--de-base applies to --method de or de-race only",
                 id="de-base-for-fd"),
    pytest.param(lambda out: _fd(out, "--fd-step", "0"), "--fd-step must be a finite number > 0, got 0.0",
                 id="fd-step-0"),
    pytest.param(lambda out: _fd(out, "--fd-learning-rate", "-1"),
                 "--fd-learning-rate must be a finite number > 0, got -1.0", id="fd-learning-rate-negative"),
    pytest.param(lambda out: ["--fd-step", "0.1", "--overwrite"], "--fd-step applies to --method fd only, not de",
                 id="fd-step-for-de"),
    pytest.param(lambda out: _fd(out, "--population", "5"),
                 "--population applies to --method de or random or de-race or evosax:<strategy> only",
                 id="population-for-fd"),
    # Evaluator, physics, robot and video.
    pytest.param(lambda out: ["--compaction-segment", "10", "--overwrite"],
                 "--compaction-segment applies with --compaction on or auto only", id="compaction-segment-alone"),
    pytest.param(lambda out: ["--compaction", "--compaction-threshold", "0.5", "--overwrite"],
                 "--compaction-threshold applies with --compaction auto only", id="compaction-threshold-without-auto"),
    pytest.param(lambda out: ["--compaction", "auto", "--compaction-threshold", "1.5", "--overwrite"],
                 r"--compaction-threshold must be a living fraction in \[0, 1\], got 1.5", id="compaction-threshold-range"),
    pytest.param(lambda out: ["--compaction", "--compaction-segment", "0", "--overwrite"],
                 "--compaction-segment must be >= 1 step, got 0", id="compaction-segment-0"),
    pytest.param(lambda out: ["--compaction", "--compaction-levels", "-1", "--overwrite"],
                 "--compaction-levels must be >= 0, got -1", id="compaction-levels-negative"),
    pytest.param(lambda out: ["--rollout-chunk", "0", "--overwrite"], "--rollout-chunk must be >= 1, got 0",
                 id="rollout-chunk-0"),
    pytest.param(lambda out: ["--physics", "fast", "--overwrite"],
                 "--physics: unknown physics setting 'fast'; choose one of brax, newton4, converged, native",
                 id="physics-unknown"),
    pytest.param(lambda out: ["--policy", str(_with_metadata(out.parent, {"policy_physics": "bogus"})), "--overwrite"],
                 "metadata physics: unknown physics setting 'bogus'", id="policy-metadata-physics-unknown"),
    pytest.param(lambda out: ["--env", "swimmer", "--overwrite"], "unknown env 'swimmer'", id="env-swimmer"),
    pytest.param(lambda out: ["--env", "humanoidstandup", "--overwrite"], "no shipped policy 'humanoidstandup'",
                 id="env-without-a-shipped-policy"),
    pytest.param(lambda out: ["--video-seed", "3", "--overwrite"], "--video-seed applies with --video only",
                 id="video-seed-alone"),
    pytest.param(lambda out: ["--video", "--video-horizon", "0", "--overwrite"], "--video-horizon must be >= 1, got 0",
                 id="video-horizon-0"),
    pytest.param(lambda out: ["--video", "--video-seed", "-1", "--overwrite"], "--video-seed must be >= 0, got -1",
                 id="video-seed-negative"),
]


def _fd(out: Path, *flags: str) -> list[str]:
  """FD arguments with TINY's sizes but not its --population (which FD does not take)."""
  return ["--method", "fd", "--rollouts", str(ROLLOUTS), "--horizon", str(HORIZON), "--chunk", "1", *flags,
          "--overwrite", "--out", str(out)]


def _with_metadata(tmp: Path, metadata: dict) -> Path:
  folder = tmp / "with-metadata"
  shutil.copytree(SHIPPED_ANT, folder / SHIPPED_ANT.name)
  (folder / "metadata.json").write_text(json.dumps(metadata))
  return folder


@pytest.mark.parametrize("make_argv,message", CLI_CASES)
def test_cli_bad_input_exits_2_with_one_line_and_keeps_results(tmp_path, capsys, make_argv,
                                                               message):
  out = tmp_path / "out"
  out.mkdir()
  (out / "result.json").write_text('{"keep": true}\n')
  argv = make_argv(out)
  if "--out" not in argv:
    argv = [*TINY, *argv, "--out", str(out)]
  assert main(argv) == 2
  # Exactly one line of ours (orbax/absl may log their own lines around it on a damaged checkpoint).
  errors = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error: ")]
  assert len(errors) == 1 and re.search(message, errors[0]), errors
  assert (out / "result.json").read_text() == '{"keep": true}\n'
  assert not (out / "history.png").exists()


# --------------------------------------------------------------------------- 3. atomic writes


def _only(folder: Path) -> list[str]:
  return sorted(p.name for p in folder.iterdir())


def test_failed_serialization_leaves_the_old_result_and_no_temp_file(tmp_path):
  path = tmp_path / "result.json"
  provenance.write_json(path, {"run": 1, "fitness": float("nan")})
  old = path.read_text()
  assert json.loads(old) == {"run": 1, "fitness": None}  # NaN/inf become null, never invalid JSON
  with pytest.raises(TypeError):
    provenance.write_json(path, {"run": 2, "not_json": object()})
  with pytest.raises(UnicodeEncodeError):  # fails while writing the temp file, after it was created
    provenance.write_atomic(path, '{"run": 3, "text": "\ud800"}')
  assert path.read_text() == old and _only(tmp_path) == ["result.json"]


def test_failed_rename_leaves_the_old_result_and_no_temp_file(tmp_path, monkeypatch):
  path = tmp_path / "result.json"
  provenance.write_json(path, {"run": 1})

  def crash(*args):
    raise OSError("simulated crash before the rename")

  monkeypatch.setattr(os, "replace", crash)
  with pytest.raises(OSError, match="simulated crash"):
    provenance.write_json(path, {"run": 2})
  monkeypatch.undo()
  assert json.loads(path.read_text()) == {"run": 1} and _only(tmp_path) == ["result.json"]
  provenance.write_json(path, {"run": 2})
  assert json.loads(path.read_text()) == {"run": 2} and _only(tmp_path) == ["result.json"]


def test_failed_checkpoint_save_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
  import orbax.checkpoint as ocp

  folder = tmp_path / "checkpoint"
  template = _de_template()
  first = jax.tree.map(lambda x: x + 1, template)
  checkpoint.save(folder, _snapshot(first, generation=1), {"epsilon": 0.5})

  def crash(self, *args, **kwargs):
    raise OSError("disk full")

  monkeypatch.setattr(ocp.CheckpointManager, "save", crash)
  with pytest.raises(OSError, match="disk full"):
    checkpoint.save(folder, _snapshot(template, generation=2), {"epsilon": 0.5})
  monkeypatch.undo()
  restored = checkpoint.load(folder, template, {"epsilon": 0.5})
  assert restored["generation"] == 1
  np.testing.assert_array_equal(restored["state"].population, first.population)
  assert json.loads((folder / "search.json").read_text())["generation"] == 1
  # A later successful save replaces it and leaves no staging or old copy behind.
  checkpoint.save(folder, _snapshot(template, generation=2), {"epsilon": 0.5})
  restored = checkpoint.load(folder, template, {"epsilon": 0.5})
  assert restored["generation"] == 2 and restored["logs"]["num_diverged"] == [0, 0]
  np.testing.assert_array_equal(restored["state"].population, template.population)
  assert _only(folder) == ["search.json", "state"]


def test_a_save_killed_before_its_index_still_resumes(tmp_path, monkeypatch):
  folder = tmp_path / "checkpoint"
  template = _de_template()
  checkpoint.save(folder, _snapshot(template, generation=1), {"epsilon": 0.5})

  def killed(*args, **kwargs):
    raise KeyboardInterrupt

  monkeypatch.setattr(checkpoint.provenance, "write_json", killed)  # the new step is whole, search.json is not yet
  with pytest.raises(KeyboardInterrupt):
    checkpoint.save(folder, _snapshot(jax.tree.map(lambda x: x + 1, template), generation=2), {"epsilon": 0.5})
  monkeypatch.undo()
  restored = checkpoint.load(folder, template, {"epsilon": 0.5})
  assert restored["generation"] == 1
  np.testing.assert_array_equal(restored["state"].population, template.population)


# --------------------------------------------------------------------------- 4. no pickle

UNSAFE_LOADERS = {
    "pickle": r"\bimport pickle\b|\bpickle\.(load|loads|Unpickler)\b",
    "cloudpickle": r"cloudpickle",
    "dill": r"\bdill\b",
    "joblib": r"\bjoblib\b",
    "shelve": r"\bshelve\b",
    "marshal": r"\bmarshal\b",
    "np.load(allow_pickle=True)": r"allow_pickle\s*=\s*True",
    "torch.load without weights_only=True": r"torch\.load\((?!.*weights_only=True)",
    "yaml.load": r"yaml\.(unsafe_)?load\(",
    "eval/exec": r"(?<![\w.])(eval|exec)\(",
}


# The one unpickler of the package: a restricted one that builds data and named references only, never calls
# what a file names (tests/test_external_policies.py hands it a pickle that would write a file: refused).
RESTRICTED_UNPICKLER = "safe_pickle.py"


def test_package_source_uses_no_loader_that_can_run_code():
  files = sorted(f for f in Path(mjx_attack.__file__).parent.rglob("*.py") if f.name != RESTRICTED_UNPICKLER)
  assert len(files) >= 15 and any(f.name == "checkpoint.py" for f in files)
  found = [f"{f.relative_to(Path(mjx_attack.__file__).parent)}:{n}: {name}"
           for f in files for n, line in enumerate(f.read_text().splitlines(), 1)
           for name, pattern in UNSAFE_LOADERS.items() if re.search(pattern, line)]
  assert not found, found


def test_policy_and_checkpoint_load_with_pickle_disabled(ant_env, tmp_path, monkeypatch):
  def refuse(*args, **kwargs):
    raise AssertionError("pickle used while loading")

  for name in ("load", "loads", "Unpickler"):
    monkeypatch.setattr(pickle, name, refuse)
  real_np_load = np.load
  monkeypatch.setattr(np, "load", lambda *a, allow_pickle=False, **k: (
      refuse() if allow_pickle else real_np_load(*a, allow_pickle=False, **k)))
  victim = load_policy("ant", ant_env)
  assert (victim.observation_size, victim.action_size) == (27, 8)
  template = _de_template()
  checkpoint.save(tmp_path / "checkpoint", _snapshot(template), {"epsilon": 0.5})
  restored = checkpoint.load(tmp_path / "checkpoint", template, {"epsilon": 0.5})
  np.testing.assert_array_equal(restored["state"].population, template.population)


# --------------------------------------------------------------------------- 5. determinism


def test_same_key_same_device_gives_identical_results(search):
  first = search("de", 10.0)
  # A second search built from scratch: new env, policy load, fitness and method.
  env = make_env("ant")
  fitness = make_fitness(env, load_policy("ant", env).policy, num_rollouts=ROLLOUTS, horizon=HORIZON)
  second = run_search(make_method("de", 8, 10.0, population_size=POPULATION), fitness, jax.random.PRNGKey(0),
                      Budget(max_generations=GENERATIONS), generations_per_chunk=1)
  np.testing.assert_array_equal(first.best_params, second.best_params)
  assert first.best_fitness == second.best_fitness
  assert set(first.history) == set(second.history) >= {"best_fitness", "generation_best", "num_diverged"}
  for name, values in first.history.items():
    if name != "elapsed_s":  # wall time
      np.testing.assert_array_equal(values, second.history[name], err_msg=name)
  np.testing.assert_array_equal(first.state.population, second.state.population)
  np.testing.assert_array_equal(first.state.fitness, second.state.fitness)
  # ... and the key does matter.
  other = search("de", 10.0, seed=1)
  assert not np.array_equal(first.best_params, other.best_params)
  assert not np.array_equal(first.history["generation_best"], other.history["generation_best"])


# --------------------------------------------------------------------------- 6. resume extends a finished run


def test_resume_extends_a_finished_run_to_the_longer_runs_result(tmp_path, capsys, search):
  out = tmp_path / "extend"
  argv = [*AS_LIBRARY, "--epsilon", "10", "--seed", "0", "--out", str(out)]
  assert main([*argv, "--generations", "1"]) == 0
  first = json.loads((out / "result.json").read_text())
  assert first["status"] == "complete" and len(first["history"]["best_fitness"]) == 1
  # A larger budget continues from the checkpoint (and may change --rescore-rollouts: it is not the search's).
  assert main([*argv, "--generations", str(GENERATIONS), "--rescore-rollouts", str(ROLLOUTS), "--resume"]) == 0
  extended = json.loads((out / "result.json").read_text())
  library = search("de", 10.0)  # the same search, 3 generations from the start
  assert extended["status"] == "complete" and extended["spec"]["generations"] == GENERATIONS
  assert extended["history"]["best_fitness"] == library.history["best_fitness"].tolist()
  assert extended["history"]["generation"] == [1, 2, 3]
  assert list(extended["best_delta"].values()) == library.best_params.tolist()
  assert extended["history"]["best_fitness"][0] == first["history"]["best_fitness"][0]
  # The same budget again is a finished run: nothing more to search, the same answer.
  assert main([*argv, "--generations", str(GENERATIONS), "--resume"]) == 0
  again = json.loads((out / "result.json").read_text())
  assert again["history"] == extended["history"] and again["best_delta"] == extended["best_delta"]
  capsys.readouterr()


def test_stop_flag_is_set_by_a_signal_and_its_handlers_leave_with_it(capfd):
  from mjx_attack import cli

  before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
  wakeup = signal.set_wakeup_fd(-1)
  signal.set_wakeup_fd(wakeup)
  with cli.StopFlag() as stop:
    assert not stop.stopped
    os.kill(os.getpid(), signal.SIGTERM)
    deadline = time.monotonic() + 10
    while not stop.stopped and time.monotonic() < deadline:  # the watcher thread reads the signal
      time.sleep(0.01)
    assert stop.stopped
  assert "SIGTERM: stopping after this chunk" in capfd.readouterr().err
  assert signal.set_wakeup_fd(wakeup) == wakeup  # the wakeup descriptor given back
  # The process is stopping: until it exits, a second signal exits at once (the stop flag's own handler).
  assert all(signal.getsignal(s).__self__ is stop for s in before)
  for number, handler in before.items():
    signal.signal(number, handler)
  with cli.StopFlag():  # no signal came: the caller's handlers come back as they were
    pass
  assert {s: signal.getsignal(s) for s in before} == before
