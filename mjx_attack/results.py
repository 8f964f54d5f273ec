"""The attack result file, ``result.json``: its schema and the function that assembles it.

Written atomically by :func:`mjx_attack.job.run_attack` (and so by
``python -m mjx_attack.run``) into the run folder. JSON has no NaN or infinity:
a non-finite number is written as ``null`` (e.g. the search's best fitness when
every candidate diverged). Files without ``schema_version`` are version 1 (no
``physics``, ``video`` or ``policy.algorithm``); in version 2 ``rescore.paired_test.relative_drop`` was
1 − attacked mean / baseline mean, whose sign inverts when returns are negative, and there was no
``direction``, ``baseline_mean`` or ``attacked_mean``.

Schema, version 5 (every key; nested dicts indented). In version 4 ``timing.total_s`` counted the last run
only, there was no ``timing.this_run_s``, and an interrupted run's ``rescore`` was never null. Version 3
kept the settings as a flat ``config`` (:class:`RunConfig` of the CLI: env, policy, method, epsilon, population, rollouts, horizon, …) and a
top-level ``seed``; version 4 keeps the job's :class:`~mjx_attack.spec.AttackSpec` as ``spec``.

``schema_version``        5
``status``                'complete', or 'interrupted' (Ctrl-C/SIGTERM in the search, re-score or video: a partial
                          result; ``--resume`` finishes it)
``stopped_by``            what ended the search: 'generations', 'count budget', 'seconds', 'interrupted'
``spec``                  the job (:meth:`mjx_attack.spec.AttackSpec.to_json`):
  ``victim``              env, policy (a shipped name or an absolute folder), physics (setting name), impl
  ``search``              method ('de' | 'fd' | 'random') and its config: epsilon, and DE's population_size,
                          crossover_rate, f_low, f_high, dither_per_individual, rescore_targets, base; FD's step,
                          learning_rate; random search's batch_size
  ``evaluator``           rollouts (M), horizon (T), rollout_chunk (null: all at once), compaction (null: off;
                          else segment, levels), compaction_threshold (automatic compaction: compact while the
                          living fraction <= it; null: always)
  ``generations``, ``seconds``   the budget; ``chunk`` (generations per jitted call); ``rescore_rollouts``;
  ``seed``; ``video`` (null, or horizon and seed of the start); ``preset`` ('cpu' or 'paper': the sizes'
                          origin; null: not from a preset)
``physics``               the solver setting the robot was stepped in (:class:`mjx_attack.physics.PhysicsSetting`;
                          null for a registered robot without one):
  ``name``, ``iterations``, ``ls_iterations``, ``tolerance`` (null: the MJCF's), ``euler_damping``, ``description``
``policy``                the victim:
  ``path``                its checkpoint folder (null for a policy function)
  ``algorithm``           'ppo', 'sac' or 'function'
  ``trained_physics``     the physics setting its metadata says it was trained in (null if it does not say)
  ``metadata``            ``env``, ``seed``, ``commit`` from its ``metadata.json`` (null where absent)
``actuators``             actuator names in action order (the MJCF's)
``best_delta``            {actuator name: δ_i} of the best perturbation found, ‖δ‖∞ ≤ ε (all 0 if none was finite)
``divergence``            the rule for simulations that blow up:
  ``rule``                'non-finite fitness counts as +inf'
  ``diverged_rollouts_in_search``  rollouts that diverged over the whole search
  ``found_finite_candidate``       whether any candidate scored a finite fitness
``fitness``               mean cumulative reward over M rollouts (lower: a stronger attack):
  ``search_best``         the best δ's fitness in the search (null if none was finite)
  ``rescored_attacked``   the best δ on ``rescore_rollouts`` fresh rollouts the search never saw
  ``rescored_baseline``   δ = 0 on the same fresh rollouts
``rescore``               the re-score in full (null, and the fitness's rescored_* too, when the run was
                          interrupted before it ended):
  ``num_rollouts``        its rollouts per candidate
  ``attacked``, ``baseline``  :func:`mjx_attack.evaluate.summarize` of each: mean_return, std_return,
                          fall_rate, mean_time_to_fall_steps (null if none fell), mean_episode_length,
                          mean_forward_speed_m_per_s (null if the env reports no x_velocity),
                          num_diverged, reward_terms {term: mean sum}, returns [M], lengths [M]
``rescore.paired_test``   :func:`mjx_attack.stats.paired_t_test` of the attacked vs δ = 0 fresh returns (same
                          initial states): test (its name), num_rollouts, baseline_mean (R0), attacked_mean (Rδ),
                          mean_drop (R0 − Rδ: positive when the attack lowered the return), relative_drop
                          (mean_drop / |R0|, null when R0 = 0), direction ('fell', 'rose' or 'unchanged'; null
                          with a non-finite return), t, df, p_value (two-sided)
``history``               per generation (lists of equal length G): generation, best_fitness (best so far),
                          generation_best, num_diverged, evaluations, rollouts, env_steps (cumulative),
                          elapsed_s (search seconds), living_fraction (of the stepped env steps, the share
                          inside a living episode; NaN if the objective does not say), compacted (with
                          automatic compaction: whether that generation ran the compacted evaluator)
``final_population``      [NP, N_a] DE's last population ([0, N_a] for random search and FD)
``timing``                ``compile_s`` (this run's compiles), ``search_s`` (search seconds after compilation, every
                          run of the folder together), ``total_s`` (wall seconds of every run of the folder
                          together: compile, search, re-score, video, writing; a run killed before it wrote a
                          result.json counts with its search seconds), ``this_run_s`` (this run's wall seconds)
``video``                 null unless ``--video``; then what :func:`mjx_attack.video.write_attack_video`
                          returns (path, format, frames, fps, size, steps_per_frame, horizon, env, physics,
                          seed, delta, fall_step, fall_torso_height_m, diverged_step, gl_backend, fallback),
                          or {``error``: why it failed} or {``skipped``: why it was not made}; a resumed run
                          that makes no video keeps the one the folder has, marked ``from_earlier_run``: true (its
                          ``delta`` says which δ it shows)
``confirmation``          ``gymnasium:<id>`` robots only (:func:`mjx_attack.confirm.confirm`): the best δ and δ = 0
                          re-scored in Gymnasium's own env (MuJoCo C): env_id, kwargs, episodes, horizon, seeds,
                          gymnasium_drop and mjx_drop (each a paired t-test plus drop_ci95), drop_intervals_overlap,
                          same_starts (MJX from Gymnasium's own starts: mjx_drop, drop_difference (MJX − Gymnasium per start: mean,
                          ci95), falls_agree of episodes_compared,
                          max_abs_return_difference),
                          attacked, baseline (mean_return, return_ci95, fall_rate, reward_terms, returns)
``versions``, ``device``, ``commit``, ``host``, ``cpu``, ``created``   provenance (:func:`mjx_attack.provenance.provenance`);
                          ``cpu`` (model, cores, simd) is absent from files written before 2026-12-18
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mjx_attack import provenance

SCHEMA_VERSION = 5
TOP_LEVEL_KEYS = ("schema_version", "status", "stopped_by", "spec", "physics", "policy", "actuators", "best_delta",
                  "divergence", "fitness", "rescore", "history", "final_population", "timing", "video", "versions",
                  "device", "commit", "host", "cpu", "created")
OPTIONAL_KEYS = ("confirmation",)  # only some robots' results have them


def attack_result(spec, victim, search, rescored: dict | None, timing: dict, *, complete: bool) -> dict:
  """The ``result.json`` payload (see the module docstring), ``video`` still null.

  Args:
    spec: the :class:`~mjx_attack.spec.AttackSpec`.
    victim: the :class:`~mjx_attack.job.Victim` (its env's physics setting is recorded).
    search: the :class:`~mjx_attack.search.SearchResult`.
    rescored: :func:`mjx_attack.job.paired_summary` of the best δ's re-score (None: stopped before it ended).
    timing: ``compile_s``, ``search_s``, ``total_s``, ``this_run_s`` (see the module docstring).
    complete: whether every phase the spec asks for ended (False: interrupted, ``--resume`` finishes it).
  """
  names = victim.actuators
  loaded, metadata = victim.loaded, victim.loaded.metadata
  trained = metadata.get("policy_physics", metadata.get("physics"))
  return {
      "schema_version": SCHEMA_VERSION,
      "status": "complete" if complete else "interrupted",
      "stopped_by": search.stopped_by,
      "spec": spec.to_json(),
      "physics": physics.to_json() if (physics := getattr(victim.env, "physics", None)) is not None else None,
      "policy": {"path": loaded.path, "algorithm": loaded.algorithm, "trained_physics": trained,
                 "metadata": {k: metadata.get(k) for k in ("env", "seed", "commit")}},
      "actuators": names,
      "best_delta": dict(zip(names, np.asarray(search.best_params).tolist())),
      "divergence": {  # the rule: a candidate with any diverged rollout scores NaN and is never selected
          "rule": "non-finite fitness counts as +inf",
          "diverged_rollouts_in_search": int(np.sum(search.history["num_diverged"])),
          "found_finite_candidate": bool(np.isfinite(search.best_fitness)),
      },
      "fitness": {
          "search_best": search.best_fitness,
          "rescored_attacked": None if rescored is None else rescored["attacked"]["mean_return"],
          "rescored_baseline": None if rescored is None else rescored["baseline"]["mean_return"],
      },
      "rescore": rescored,
      "history": search.history,
      "final_population": np.asarray(getattr(search.state, "population", np.zeros((0, len(names))))),
      "timing": timing,
      "video": None,
      **provenance.provenance(),
  }


def plot_history(path: Path, history: dict, baseline: float | None, spec) -> None:
  """``history.png``: the search's best-so-far against search time and rollouts, δ = 0's fresh return beside
  (None: not re-scored yet)."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  figure, axes = plt.subplots(1, 2, figsize=(9, 3.2))
  for axis, x, label in ((axes[0], history["elapsed_s"], "search time (s)"),
                         (axes[1], history["rollouts"], "rollouts")):
    axis.plot(x, history["best_fitness"], marker=".", label=f"{spec.method} best")
    if baseline is not None:
      axis.axhline(baseline, color="gray", linestyle="--", label="δ = 0 (fresh rollouts)")
    axis.set_xlabel(label)
    axis.set_ylabel("mean cumulative reward")
  axes[0].legend()
  figure.suptitle(f"{spec.victim.env}, ε = {spec.epsilon:g}, M = {spec.evaluator.rollouts}, "
                  f"T = {spec.evaluator.horizon}")
  figure.tight_layout()
  temp = path.with_name(f".{path.name}.tmp.png")
  figure.savefig(temp, dpi=110, bbox_inches="tight", pad_inches=0.1)  # the title fits
  plt.close(figure)
  temp.replace(path)
