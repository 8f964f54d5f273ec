"""Runs one policy's audit with the reproduction's units and assembles ``audit.json``.

Steps (each a unit of :mod:`mjx_attack.experiments.units`, at the sizes of a
:class:`~mjx_attack.experiments.sizes.RobotScale`, a preset's: :func:`mjx_attack.presets.audit_scale`): the
ε sweep (DE at every ε of
:data:`~mjx_attack.experiments.sizes.EPSILONS` as lanes of one search, until every
lane stalls), the fresh re-score of δ = 0 and every ε's worst δ on shared
initial states, and the joint attribution of the ε = 0.5 δ that scored lowest
there (each actuator alone at ±ε, and the δ with each left out); for a
``gymnasium:<id>`` robot, that δ and δ = 0 re-scored in Gymnasium's own env
(:func:`mjx_attack.confirm.confirm`, as ``run`` confirms its best δ); then, for a
robot with a MuJoCo model (``env.sys.mj_model``), the video of that δ.

``audit.json`` (schema version 2) keeps the units in the reproduction's layout,
so its figures and tables read it unchanged, plus what a reader wants first.
Version 1's ``epsilon_summary[].paired_test.relative_drop`` was 1 − attacked
mean / unattacked mean, whose sign inverts when returns are negative (and its
``first_clear_epsilon`` judged by it); version 2 adds ``direction``,
``baseline_mean`` and ``attacked_mean``. Its keys:

``schema_version``, ``env``, ``policy`` (name or folder), ``algorithm``, ``physics``
``scale_name`` ('cpu' or 'paper'), ``scale`` (the RobotScale as a dict), ``search_seed``
``epsilons``, ``compare_epsilon`` (0.5: the ε attributed), ``methods`` ([]: no comparison), ``actuators``
``unattacked``            δ = 0 on the fresh rollouts (:func:`~mjx_attack.audit.summary.unattacked`)
``epsilon_summary``       per ε: worst δ by actuator name, fresh scores, falls, and ``paired_test``
                          (:func:`mjx_attack.stats.paired_t_test` against δ = 0: mean_drop R0 − Rδ,
                          relative_drop mean_drop / |R0|, direction 'fell' | 'rose' | 'unchanged', t, df, p_value)
``first_clear_epsilon``   the smallest ε whose return fell by ≥ 10 % of |R0| with paired p < 0.01, or null
``strongest``             the rescore label of the attributed δ
``confirmation``          ``gymnasium:<id>`` robots only: that δ's drop in Gymnasium (MuJoCo C) beside its drop
                          on the fresh MJX rollouts, each with its 95 % interval (result.json's ``confirmation``)
``video``                 what :func:`mjx_attack.video.write_attack_video` returned, or {``skipped``|``error``: why}
``policies``              {'0': {sweeps {seed: sweep unit}, rescore, attribution, policy, physics}}
``wall_s``, ``versions``, ``device``, ``commit``, ``host``, ``created``
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mjx_attack import confirm, job, provenance
from mjx_attack.audit import summary
from mjx_attack.experiments import units
from mjx_attack.experiments.sizes import COMPARE_EPSILON, EPSILONS, RobotScale
from mjx_attack.spec import VictimSpec, VideoSpec

SCHEMA_VERSION = 2
VIDEO = VideoSpec()
POLICY_KEY = "0"  # the audited policy's key under 'policies' (the reproduction's figures are per policy seed)


def load_audit_victim(env_name: str, policy, physics: str, impl: str = "jax", name: str | None = None) -> units.Victim:
  """The policy (a shipped name, a checkpoint folder or a JAX ``obs -> action`` function, recorded as ``name``)
  on ``env_name``."""
  label = policy if isinstance(policy, str) else name or "function"
  victim = job.load_victim(VictimSpec(env_name, label, physics, impl), policy=policy)
  return units.Victim(victim.spec, victim.env, victim.loaded, int(POLICY_KEY))


def run_audit(victim: units.Victim, scale: RobotScale, out: Path, *, scale_name: str = "custom",
              video: bool = True, confirm_episodes: int = 0, log: Callable[[str], None] = lambda line: None,
              should_stop: Callable[[], bool] | None = None) -> dict | None:
  """Runs every step into ``out`` and writes ``out/audit.json``; returns its dict (JSON-able).

  ``confirm_episodes`` > 0 (a ``gymnasium:<id>`` robot): the attributed δ and δ = 0 are re-scored on that many
  episodes of Gymnasium's own env (:func:`mjx_attack.confirm.confirm`).

  Each step's result is kept under ``out/checkpoints`` as it ends (the sweep's chunks too); called again it
  continues from there. ``should_stop`` is polled after every sweep chunk, between steps and between the
  video's frames: True returns None, the steps done kept (a function policy is keyed by its name; one
  without a name, 'function', keeps none)."""
  started = time.perf_counter()
  stop = should_stop or (lambda: False)
  (search_seed,) = scale.search_seeds
  keep = victim.loaded.path is not None or victim.policy != "function"  # a function is keyed by its name
  steps = out / "checkpoints"

  def step(name: str, compute: Callable[[], dict | None]) -> dict | None:
    path = steps / f"{name}.json"
    if keep and path.is_file():
      return json.loads(path.read_text())
    if stop():
      return None
    result = compute()
    result = None if result is None else provenance.to_jsonable(result)  # as a resumed audit reads it back
    if result is not None and keep:
      provenance.write_json(path, result)
    return result

  log(f"ε sweep {', '.join(map(str, EPSILONS))}: DE, NP = {scale.population}, M = {scale.rollouts}, "
      f"T = {scale.horizon}, at most {scale.sweep_max_generations} generations (compiling first)…")
  sweep = step("sweep", lambda: units.sweep(victim, scale, search_seed, steps / "sweep" if keep else None,
                                            should_stop=stop,
                                            on_chunk=lambda g: log(f"  generation {g}/{scale.sweep_max_generations}")))
  if sweep is None:
    return None
  log(f"  {sweep['history']['generation'][-1]} generations ({sweep['stopped_by']}) in {sweep['wall_s']:.0f} s")
  labels = units.sweep_labels(scale.search_seeds)  # label -> (search seed, ε index)
  deltas = {label: np.asarray(sweep["best_delta"][k]) for label, (_, k) in labels.items()}
  log(f"re-scoring δ = 0 and {len(deltas)} δ on {scale.rescore_rollouts} shared fresh rollouts…")
  rescore = step("rescore", lambda: units.rescore(victim, scale, deltas, should_stop=stop))
  if rescore is None:
    return None
  strongest = units.best_at_compare_epsilon(rescore, scale.search_seeds)  # the ε = 0.5 δ lowest on fresh rollouts
  attacked = np.asarray(rescore["scores"][strongest]["delta"])
  log(f"joint attribution at ε = {COMPARE_EPSILON}: {2 + 3 * victim.env.action_size} δ on "
      f"{scale.attribution_rollouts} fresh rollouts…")
  attribution = step("attribution", lambda: units.attribution(victim, scale, attacked, should_stop=stop))
  if attribution is None:
    return None
  confirmation = None
  if confirm_episodes:
    log(f"confirming in Gymnasium's own env (MuJoCo C): δ = 0 and the attributed δ, {confirm_episodes} episodes each…")
    paired = {"baseline": rescore["scores"]["none"], "attacked": rescore["scores"][strongest]}
    confirmation = step("confirmation", lambda: confirm.confirm(
        victim.env, victim.loaded.policy, attacked, paired, episodes=confirm_episodes, horizon=scale.horizon,
        seed=search_seed))
    if confirmation is None:
      return None
  audit = {
      "schema_version": SCHEMA_VERSION, "env": victim.env_name, "policy": victim.policy,
      "algorithm": victim.loaded.algorithm, "physics": victim.physics, "scale_name": scale_name,
      "scale": dataclasses.asdict(scale), "search_seed": search_seed, "epsilons": list(EPSILONS),
      "compare_epsilon": COMPARE_EPSILON, "methods": [], "actuators": victim.actuators, "strongest": strongest,
      "policies": {POLICY_KEY: {"sweeps": {str(search_seed): sweep}, "rescore": rescore,
                                "attribution": attribution, "policy": victim.policy, "physics": victim.physics}},
  }
  if confirmation is not None:
    audit["confirmation"] = confirmation
  audit = provenance.to_jsonable(audit)
  rows = summary.epsilon_summary(audit)
  audit.update(unattacked=summary.unattacked(audit), epsilon_summary=rows,
               first_clear_epsilon=summary.first_clear_epsilon(rows))
  audit["video"] = _video(out, victim, attacked, log, stop) if video else {"skipped": "video turned off (--no-video)"}
  if audit["video"].get("skipped") == job.VIDEO_INTERRUPTED:
    return None
  audit.update(wall_s=time.perf_counter() - started, **provenance.provenance())
  provenance.write_json(out / "audit.json", audit)
  shutil.rmtree(steps, ignore_errors=True)
  return provenance.to_jsonable(audit)


def _video(out: Path, victim: units.Victim, delta: np.ndarray, log: Callable[[str], None],
           should_stop: Callable[[], bool]) -> dict:
  """``out/attack.mp4`` of δ = 0 beside ``delta``, or why there is none (no MuJoCo model, no OpenGL, a stop)."""
  log(f"rendering the video: δ = 0 beside the attributed δ, {VIDEO.horizon} steps…")
  return job.make_video(out / "attack.mp4", victim, delta, VIDEO, should_stop=should_stop)
