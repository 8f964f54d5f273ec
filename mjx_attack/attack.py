"""One attack job, end to end: load the victim, search δ, re-score it, write the result.

Used by ``python -m mjx_attack.run``; importable for notebooks and scripts.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mjx_attack import checkpoint, provenance
from mjx_attack.envs import actuator_names, make_env
from mjx_attack.evaluate import make_fitness, summarize
from mjx_attack.policies import load_policy
from mjx_attack.search import Budget, make_method, run_search

RESCORE_KEY = 2**31 - 1  # folded into the seed: rollouts the search never sees


def run_attack(config, out: Path, *, resume: bool = False, should_stop: Callable[[], bool] | None = None,
               on_progress: Callable[[dict], None] | None = None) -> dict:
  """Runs the search described by ``config`` (a :class:`mjx_attack.run.RunConfig`).

  Writes ``out/result.json`` (atomically) at the end, and after an interruption
  a partial one with ``status: 'interrupted'``; checkpoints go to ``out/checkpoint``
  after every chunk. Returns the result dict.
  """
  env = make_env(config.env)
  victim = load_policy(config.policy, env)
  names = actuator_names(env)
  method = make_method(config.method, env.action_size, config.epsilon, population_size=config.population)
  fitness = make_fitness(env, victim.policy, num_rollouts=config.rollouts, horizon=config.horizon)
  budget = Budget(max_generations=config.generations, max_seconds=config.seconds)
  key = jax.random.PRNGKey(config.seed)
  config_dict = dataclasses.asdict(config)

  initial = None
  if resume:
    template = method.init(jax.random.split(key)[0])
    initial = checkpoint.load(out / "checkpoint", template, config_dict)

  def on_chunk(snapshot):
    checkpoint.save(out / "checkpoint", snapshot, config_dict)
    if on_progress is not None:
      on_progress(snapshot)

  started = time.perf_counter()
  result = run_search(method, fitness, key, budget, generations_per_chunk=config.chunk,
                      rollouts_per_candidate=config.rollouts, steps_per_rollout=config.horizon,
                      initial=initial, on_chunk=on_chunk, should_stop=should_stop)
  interrupted = result.stopped_by == "interrupted"

  # Re-score on fresh rollouts and compare with δ = 0 on the same fresh rollouts.
  rescore = jax.jit(make_fitness(env, victim.policy, num_rollouts=config.rescore_rollouts, horizon=config.horizon))
  rescore_key = jax.random.fold_in(key, RESCORE_KEY)
  best = jnp.asarray(result.best_params)[None]
  both = rescore(rescore_key, jnp.concatenate([best, jnp.zeros_like(best)]))  # one call, same rollouts
  attacked, baseline = summarize(both, 0), summarize(both, 1)

  payload = {
      "status": "interrupted" if interrupted else "complete",
      "stopped_by": result.stopped_by,
      "config": config_dict,
      "seed": config.seed,
      "policy": {"path": victim.path, "metadata": {k: victim.metadata.get(k) for k in ("env", "seed", "commit")}},
      "actuators": list(names),
      "best_delta": dict(zip(names, np.asarray(result.best_params).tolist())),
      "divergence": {  # the rule: a candidate with any diverged rollout scores NaN and is never selected
          "rule": "non-finite fitness counts as +inf",
          "diverged_rollouts_in_search": int(np.sum(result.history["num_diverged"])),
          "found_finite_candidate": bool(np.isfinite(result.best_fitness)),
      },
      "fitness": {
          "search_best": result.best_fitness,
          "rescored_attacked": attacked["mean_return"],
          "rescored_baseline": baseline["mean_return"],
      },
      "rescore": {"num_rollouts": config.rescore_rollouts, "attacked": attacked, "baseline": baseline},
      "history": result.history,
      "final_population": np.asarray(getattr(result.state, "population", np.zeros((0, env.action_size)))),
      "timing": {"compile_s": result.compile_seconds, "search_s": result.search_seconds,
                 "total_s": time.perf_counter() - started},
      **provenance.provenance(),
  }
  provenance.write_json(out / "result.json", payload)
  _plot_history(out / "history.png", result.history, baseline["mean_return"], config)
  return provenance.to_jsonable(payload)


def _plot_history(path: Path, history: dict, baseline: float, config) -> None:
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  figure, axes = plt.subplots(1, 2, figsize=(9, 3.2))
  for axis, x, label in ((axes[0], history["elapsed_s"], "search time (s)"),
                         (axes[1], history["rollouts"], "rollouts")):
    axis.plot(x, history["best_fitness"], marker=".", label=f"{config.method} best")
    axis.axhline(baseline, color="gray", linestyle="--", label="δ = 0 (fresh rollouts)")
    axis.set_xlabel(label)
    axis.set_ylabel("mean cumulative reward")
  axes[0].legend()
  figure.suptitle(f"{config.env}, ε = {config.epsilon:g}, M = {config.rollouts}, T = {config.horizon}")
  figure.tight_layout()
  temp = path.with_name(f".{path.name}.tmp.png")
  figure.savefig(temp, dpi=110)
  plt.close(figure)
  temp.replace(path)
