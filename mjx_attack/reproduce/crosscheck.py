"""The claims cross-checked in MuJoCo C: every re-scored δ run again by the CPU reference, paired with δ = 0.

The re-score (``<env>/rescore-p<k>.json``) holds the fresh MJX returns of every search seed's best δ of
every ε (the sweep) and of every method (the comparison), beside δ = 0's on the same rollouts; the
report's verdicts rest on those δ. This module runs the same δ through :mod:`mjx_attack.reference`
(MuJoCo C, numpy policy) in the converged solve, every δ on the same episodes (numpy seeds
``first_seed …``), so each MuJoCo C drop is paired with its own δ = 0 as the MJX one is.

A cross-check is one JSON, ``crosscheck/<env>-p<k>.json`` beside the units, rewritten atomically after
each δ: an interrupted run loses at most the δ in progress, and the same command with ``--resume``
continues it. Its ``identity`` (robot, policy and its weights' sha256, physics, episodes, horizon,
seeds, the re-score it checks) must match for a resume; each δ's values are stored beside its scores.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mjx_attack import provenance, quality, reference
from mjx_attack.physics import get_physics

CROSSCHECK_PHYSICS = "converged"  # the reference solve (physics.SETTINGS), as quality.json's mujoco_c scores
SCHEMA_VERSION = 1
UNATTACKED = "none"


@dataclasses.dataclass(frozen=True)
class CrosscheckConfig:
  """What one cross-check runs.

  Attributes:
    env: robot name with a MuJoCo C reference ('ant', 'humanoid').
    policy_seed: the victim's policy seed (its re-score is ``rescore-p<policy_seed>.json``).
    policy: the victim, a shipped name or a checkpoint folder (the re-score's ``policy``).
    physics: MuJoCo C solver setting (default: the converged solve).
    episodes: episodes per δ, the same initial states for every δ (≥ 2 for an interval).
    horizon: T, env steps per episode.
    first_seed: numpy seed of the first episode's initial state.
  """

  env: str
  policy_seed: int
  policy: str
  physics: str = CROSSCHECK_PHYSICS
  episodes: int = 200
  horizon: int = 1000
  first_seed: int = 0

  def __post_init__(self):
    if self.episodes < 2:
      raise ValueError(f"CrosscheckConfig.episodes must be >= 2 (a paired interval needs two), got {self.episodes}")
    if self.horizon < 1:
      raise ValueError(f"CrosscheckConfig.horizon must be >= 1, got {self.horizon}")
    reference.check_robot(self.env)
    get_physics(self.physics)

  @property
  def seeds(self) -> list[int]:
    return list(range(self.first_seed, self.first_seed + self.episodes))


def output_path(out: Path, env_name: str, policy_seed: int, physics: str = CROSSCHECK_PHYSICS) -> Path:
  """Where a robot's cross-check of one policy seed lives: ``out/crosscheck/<env>-p<k>.json`` in the converged
  solve, ``<env>-p<k>-<physics>.json`` in another (the victims' training solve, say)."""
  suffix = "" if physics == CROSSCHECK_PHYSICS else f"-{physics}"
  return out / "crosscheck" / f"{env_name}-p{policy_seed}{suffix}.json"


def rescore_path(out: Path, env_name: str, policy_seed: int) -> Path:
  """The re-score unit whose δ a cross-check runs: ``out/<env>/rescore-p<k>.json``."""
  return out / env_name / f"rescore-p{policy_seed}.json"


def group_of(label: str) -> str:
  """The ε or method a re-scored δ belongs to: 'de_eps_0.3_s1' -> 'de_eps_0.3', 'compare_fd_s0' -> 'compare_fd'."""
  return label.rsplit("_s", 1)[0]


def deltas_to_check(rescore: dict) -> dict[str, np.ndarray]:
  """Every δ [N_a] of a re-score unit by label: ``none`` (δ = 0) first; then, per ε (``de_eps_<ε>_s<k>``) and
  per method (``compare_<m>_s<k>``), the search seed with the lowest fresh MJX return, so that a partial run
  covers every ε and method; then the other search seeds.

  Raises:
    ValueError: the re-score has no δ = 0 (nothing to pair the drops with) or no other δ.
  """
  scores = rescore["scores"]
  if UNATTACKED not in scores:
    raise ValueError(f"the re-score has no {UNATTACKED!r} (δ = 0) entry to pair the drops with")
  groups: dict[str, list[str]] = {}
  for label in scores:
    if label != UNATTACKED:
      groups.setdefault(group_of(label), []).append(label)
  ranked = [sorted(labels, key=lambda label: scores[label]["mean_return"]) for labels in groups.values()]
  order = [labels[0] for labels in ranked] + [label for labels in ranked for label in labels[1:]]
  if not order:
    raise ValueError("the re-score holds no attacked δ to cross-check")
  return {UNATTACKED: np.zeros(len(scores[order[0]]["delta"])),
          **{label: np.asarray(scores[label]["delta"], np.float64) for label in order}}


def score_episodes(episodes: reference.Episodes) -> dict:
  """A δ's MuJoCo C result: the summary of :func:`mjx_attack.quality.summarize_unattacked` (which reads
  any episodes) and the per-episode returns, lengths and falls [n] the paired tests need."""
  summary = quality.summarize_unattacked(episodes.lengths, episodes.returns, episodes.mean_speed,
                                         episodes.diverged, episodes.fell, episodes.horizon)
  return {**summary, "returns": episodes.returns, "lengths": episodes.lengths, "fell": episodes.fell}


def score_delta(robot: reference.ReferenceRobot, policy: Callable, delta: np.ndarray, config: CrosscheckConfig
                ) -> dict:
  """One δ [N_a] on the config's episodes in MuJoCo C: :func:`score_episodes` plus ``delta`` and ``wall_s``."""
  start = time.perf_counter()
  episodes = reference.run_episodes(robot, policy, np.tile(delta, (config.episodes, 1)), config.seeds,
                                    config.horizon)
  return {"delta": delta, **score_episodes(episodes), "wall_s": time.perf_counter() - start}


def identity(config: CrosscheckConfig, fingerprint: str | None, rescore: dict) -> dict:
  """What a resumed cross-check must share with the one it continues."""
  return {"env": config.env, "policy_seed": config.policy_seed, "policy": config.policy,
          "policy_sha256": fingerprint, "physics": get_physics(config.physics).to_json(),
          "episodes": config.episodes, "horizon": config.horizon, "seeds": [config.first_seed,
                                                                           config.first_seed + config.episodes - 1],
          "rescore": {"commit": rescore.get("commit"), "created": rescore.get("created"),
                      "rollouts": rescore.get("rollouts"), "physics": rescore.get("physics")}}


def _resumed(path: Path, expected: dict, deltas: dict[str, np.ndarray]) -> dict:
  """The scores already in ``path`` (``{}`` if none), after checking they belong to this cross-check."""
  if not path.is_file():
    return {}
  done = json.loads(path.read_text())
  if done.get("identity") != expected:
    changed = sorted(k for k in expected if done.get("identity", {}).get(k) != expected[k])
    raise ValueError(f"{path} is a cross-check of other inputs (differs in: {', '.join(changed)}); "
                     "move it away to start a new one")
  for label, score in done["scores"].items():
    if label not in deltas or not np.array_equal(score["delta"], deltas[label]):
      raise ValueError(f"{path}: δ {label!r} is not the re-score's; move the file away to start a new one")
  return done["scores"]


def run_crosscheck(config: CrosscheckConfig, rescore: dict, path: Path, *, deadline: float | None = None,
                   log: Callable[[str], None] = lambda line: None) -> dict:
  """Scores every δ of ``rescore`` (a re-score unit) in MuJoCo C and writes ``path`` after each; continues the
  δ already in ``path``. Stops starting δ after ``deadline`` (``time.time()``). Returns the record, whose
  ``complete`` says whether every δ is scored.

  Raises:
    ValueError: the re-score does not match the config, or ``path`` holds another cross-check.
  """
  from mjx_attack.policies import load_policy

  if rescore.get("policy") not in (None, config.policy):
    raise ValueError(f"the re-score attacked policy {rescore['policy']!r}, not {config.policy!r}")
  deltas = deltas_to_check(rescore)
  loaded = load_policy(config.policy)
  expected = identity(config, loaded.fingerprint, rescore)
  scores = dict(_resumed(path, expected, deltas))
  robot = reference.make_reference(config.env, config.physics)
  policy = reference.numpy_policy(loaded.params)
  record = {"unit": "crosscheck", "schema_version": SCHEMA_VERSION, "identity": expected,
            "engine": "MuJoCo C", "labels": list(deltas)}
  for label, delta in deltas.items():
    if label in scores:
      continue
    if deadline is not None and time.time() > deadline:
      break
    scores[label] = score_delta(robot, policy, delta, config)
    log(f"[crosscheck {config.env} p{config.policy_seed}] {label}: {scores[label]['mean_return']:.1f} "
        f"({len(scores)}/{len(deltas)}, {scores[label]['wall_s']:.0f} s)")
    _write(path, record, scores, deltas)
  if path.is_file():
    return json.loads(path.read_text())
  return {**record, "complete": False, "scores": scores}  # stopped before its first δ: nothing written


def _write(path: Path, record: dict, scores: dict, deltas: dict) -> None:
  path.parent.mkdir(parents=True, exist_ok=True)
  ordered = {label: scores[label] for label in deltas if label in scores}
  provenance.write_json(path, {**record, "complete": len(ordered) == len(deltas), "scores": ordered,
                               **provenance.provenance()})
