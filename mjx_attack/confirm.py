"""The MJX attack confirmed in Gymnasium's own env (MuJoCo C): the best δ and δ = 0 re-scored there.

For a ``gymnasium:<id>`` robot the search's best δ is replayed through
:class:`~mjx_attack.gymnasium_wrapper.JointTorqueAttack` on ``gymnasium.make(<id>, **kwargs)``, with
the same policy function the search attacked (equal to SB3's predict: ``tests/test_external_policies.py``),
on N episodes of seeds ``seed … seed+N−1`` for both δ and δ = 0 (paired), each cut at the search's
horizon T. ``result.json`` gets ``confirmation``: both drops, MJX's on its fresh rollouts and
Gymnasium's, each with its paired t-test and 95 % interval, and whether the intervals overlap, and
``same_starts``: MJX's drop from the very states Gymnasium's episodes started in (``reset_to``), with how many
of those episodes fall alike in both worlds. The two worlds' own starts differ, so their drops differ by the
sampling of starts too; from the same starts what remains is the physics.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjx_attack.stats import mean_ci, paired_t_test

DEFAULT_EPISODES = 200
CONFIRM_STREAM = 2**30 + 7  # the episodes' seeds start here (plus the attack's seed)


def applies(env_name: str) -> bool:
  """Whether an env's attacks are confirmed in Gymnasium (``gymnasium:<id>`` robots)."""
  return env_name.startswith("gymnasium:")


def run_episodes(source, policy, delta, episodes: int, horizon: int, seed: int) -> dict:
  """``episodes`` episodes of Gymnasium's env under ``delta``, stepped together, the policy batched.

  Returns the per-episode ``returns``, ``lengths``, ``terminated`` (fell), the summed ``info`` terms, and the
  ``qpos`` [E, nq] / ``qvel`` [E, nv] each episode started from (seed ``seed + i``).
  """
  from mjx_attack.gymnasium_wrapper import JointTorqueAttack

  envs = [JointTorqueAttack(source.make(), delta) for _ in range(episodes)]
  obs = np.stack([env.reset(seed=seed + i)[0] for i, env in enumerate(envs)])
  qpos = np.stack([env.unwrapped.data.qpos.copy() for env in envs])
  qvel = np.stack([env.unwrapped.data.qvel.copy() for env in envs])
  batched = jax.jit(jax.vmap(policy))
  returns, lengths = np.zeros(episodes), np.zeros(episodes, int)
  fell, alive = np.zeros(episodes, bool), np.ones(episodes, bool)
  terms: dict[str, np.ndarray] = {}
  for _ in range(horizon):
    actions = np.asarray(batched(obs.astype(np.float32)))
    for i in np.flatnonzero(alive):
      obs[i], reward, terminated, truncated, info = envs[i].step(actions[i])
      returns[i] += reward
      lengths[i] += 1
      for name, value in info.items():
        if name.startswith("reward_"):
          terms.setdefault(name, np.zeros(episodes))[i] += value
      fell[i] |= terminated
      alive[i] = not (terminated or truncated)
    if not alive.any():
      break
  for env in envs:
    env.close()
  return {"returns": returns, "lengths": lengths, "fell": fell, "terms": terms, "qpos": qpos, "qvel": qvel}


def mjx_from_starts(env, policy, deltas: np.ndarray, qpos: np.ndarray, qvel: np.ndarray, horizon: int) -> dict:
  """MJX episodes from the given starts under each row of ``deltas`` [D, N_a] (a' = a + δ⊙a), stepped to the
  first termination or the horizon by a plain scan: per-episode ``returns``, ``lengths``, ``fell``, each [D, E]."""

  def episode(q, qd, delta):
    def step(carry, _):
      state, alive, total, length, fell = carry
      action = policy(state.obs)
      state = env.step(state, action + delta * action)
      total = total + jnp.where(alive, state.reward, 0.0)
      length = length + alive.astype(jnp.int32)
      fell = fell | (alive & (state.done != 0))
      return (state, alive & (state.done == 0), total, length, fell), None

    first = env.reset_to(q, qd)
    carry = (first, jnp.bool_(True), jnp.float32(0), jnp.int32(0), jnp.bool_(False))
    (_, _, total, length, fell), _ = jax.lax.scan(step, carry, None, length=horizon)
    return total, length, fell

  over_starts = jax.vmap(episode, in_axes=(0, 0, None))
  total, length, fell = jax.jit(jax.vmap(over_starts, in_axes=(None, None, 0)))(
      jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32), jnp.asarray(deltas, jnp.float32))
  return {"returns": np.asarray(total, np.float64), "lengths": np.asarray(length), "fell": np.asarray(fell)}


def _summary(run: dict) -> dict:
  mean, low, high = mean_ci(run["returns"])
  return {"mean_return": mean, "return_ci95": [low, high], "fall_rate": float(np.mean(run["fell"])),
          "mean_episode_length": float(np.mean(run["lengths"])),
          "reward_terms": {name: float(np.mean(total)) for name, total in sorted(run["terms"].items())},
          "returns": run["returns"]}


def drop(baseline_returns, attacked_returns) -> dict:
  """The paired t-test of R0 − Rδ and its 95 % interval (``drop_ci95``)."""
  test = paired_t_test(baseline_returns, attacked_returns)
  _, low, high = mean_ci(np.asarray(baseline_returns, np.float64) - np.asarray(attacked_returns, np.float64))
  return {**test, "drop_ci95": [low, high]}


def _difference_of_drops(twin_returns, baseline_returns, attacked_returns) -> dict:
  """MJX's drop minus Gymnasium's, start by start (``twin_returns`` [2, E]: MJX's δ = 0 and δ rows from Gymnasium's
  starts): its mean and 95 % interval."""
  twin = np.asarray(twin_returns, np.float64)
  gym = np.asarray(baseline_returns, np.float64) - np.asarray(attacked_returns, np.float64)
  mean, low, high = mean_ci((twin[0] - twin[1]) - gym)
  return {"mean": mean, "ci95": [low, high]}


def check(env, episodes: int, horizon: int) -> None:
  """ValueError unless ``episodes`` (>= 2) episodes of ``horizon`` steps can confirm an attack on ``env``."""
  if episodes < 2:
    raise ValueError(f"--confirm-episodes must be 0 (none) or >= 2 (a paired interval), got {episodes}")
  limit = env.source.max_episode_steps
  if limit is not None and horizon > limit:
    raise ValueError(f"--horizon {horizon} exceeds gymnasium:{env.source.env_id}'s time limit ({limit} steps), "
                     "so Gymnasium cannot confirm it; give --horizon <= the limit or --confirm-episodes 0")


def episodes_for(env_name: str, env, requested: int | None, horizon: int) -> int:
  """How many Gymnasium episodes confirm an attack on ``env_name`` (``env``, stepped ``horizon`` steps):
  ``requested`` (None: :data:`DEFAULT_EPISODES` for a ``gymnasium:<id>`` robot), 0 for other robots.

  Raises:
    ValueError: episodes asked for a robot that is not Gymnasium's, fewer than 2, or a horizon past the time
      limit (:func:`check`).
  """
  if not applies(env_name):
    if requested is not None:
      raise ValueError("--confirm-episodes applies with --env gymnasium:<id> only")
    return 0
  episodes = DEFAULT_EPISODES if requested is None else requested
  if episodes:
    check(env, episodes, horizon)
  return episodes


def add_episodes_flag(parser) -> None:
  """``--confirm-episodes`` on an argparse parser (or group), as :func:`episodes_for` reads it."""
  parser.add_argument("--confirm-episodes", type=int, help="episodes of Gymnasium's own env (MuJoCo C) the best δ "
                      f"and δ = 0 are re-scored on, 0: none (default {DEFAULT_EPISODES} for gymnasium:<id> robots)")


def confirm(env, policy, delta, rescore: dict, *, episodes: int, horizon: int, seed: int) -> dict:
  """The ``confirmation`` entry of result.json: Gymnasium's drop of ``delta`` beside MJX's (``rescore``, the
  job's paired re-score).

  Raises:
    ValueError: fewer than 2 episodes, or a horizon past the env's time limit.
  """
  check(env, episodes, horizon)
  source = env.source
  first = CONFIRM_STREAM + seed
  attacked = run_episodes(source, policy, delta, episodes, horizon, first)
  baseline = run_episodes(source, policy, np.zeros_like(np.asarray(delta)), episodes, horizon, first)
  gymnasium_drop = drop(baseline["returns"], attacked["returns"])
  mjx_drop = drop(rescore["baseline"]["returns"], rescore["attacked"]["returns"])
  twin = mjx_from_starts(env, policy, np.stack([np.zeros_like(np.asarray(delta)), delta]), baseline["qpos"],
                         baseline["qvel"], horizon)
  same_starts = {
      "what": "MJX from the very states Gymnasium's episodes started in (reset_to), the same δ and δ = 0",
      "mjx_drop": drop(twin["returns"][0], twin["returns"][1]),
      "drop_difference": _difference_of_drops(twin["returns"], baseline["returns"], attacked["returns"]),
      "falls_agree": int(np.sum(twin["fell"][1] == attacked["fell"]) + np.sum(twin["fell"][0] == baseline["fell"])),
      "episodes_compared": 2 * episodes,
      "max_abs_return_difference": float(max(np.max(np.abs(twin["returns"][1] - attacked["returns"])),
                                             np.max(np.abs(twin["returns"][0] - baseline["returns"]))))}
  intervals = [mjx_drop["drop_ci95"], gymnasium_drop["drop_ci95"]]
  overlap = None if None in intervals[0] + intervals[1] else bool(
      max(intervals[0][0], intervals[1][0]) <= min(intervals[0][1], intervals[1][1]))
  import gymnasium
  import mujoco

  return {"where": "Gymnasium's own env (MuJoCo C) through mjx_attack.gymnasium_wrapper.JointTorqueAttack",
          "env_id": source.env_id, "kwargs": {k: v for k, v in source.kwargs.items() if k != "default_camera_config"},
          "gymnasium": gymnasium.__version__, "mujoco": mujoco.__version__, "episodes": episodes,
          "horizon": horizon, "seeds": [first, first + episodes - 1],
          "gymnasium_drop": gymnasium_drop, "mjx_drop": mjx_drop, "drop_intervals_overlap": overlap,
          "same_starts": same_starts,
          "attacked": _summary(attacked), "baseline": _summary(baseline)}


def summary_line(confirmation: dict) -> str:
  """One line: MJX's drop and Gymnasium's, each with its 95 % interval."""
  def words(test: dict) -> str:
    low, high = test["drop_ci95"]
    interval = "" if low is None else f" [{low:.1f}, {high:.1f}]"
    return f"{test['mean_drop']:.1f}{interval} ({test['baseline_mean']:.1f} -> {test['attacked_mean']:.1f})"

  same = confirmation.get("same_starts")
  twin = ""
  if same is not None:
    difference = same["drop_difference"]
    interval = "" if difference["ci95"][0] is None else " [{:.1f}, {:.1f}]".format(*difference["ci95"])
    twin = (f"; from Gymnasium's own starts MJX drops {same['mjx_drop']['mean_drop']:.1f} "
            f"(MJX − Gymnasium {difference['mean']:.1f}{interval}), falls alike in {same['falls_agree']} of "
            f"{same['episodes_compared']} episodes")
  return (f"confirmed in Gymnasium {confirmation['env_id']} (MuJoCo C, {confirmation['episodes']} episodes): "
          f"drop {words(confirmation['gymnasium_drop'])}; in MJX {words(confirmation['mjx_drop'])}; 95 % intervals "
          f"{'overlap' if confirmation['drop_intervals_overlap'] else 'do not overlap'}{twin}")


def confirm_into(out, result: dict, victim, spec, episodes: int) -> dict:
  """``result`` (the job's result.json dict) with its ``confirmation``, written back to ``out/result.json``."""
  from mjx_attack import provenance

  delta = np.asarray([result["best_delta"][name] for name in result["actuators"]], np.float64)
  result = {**result, "confirmation": confirm(victim.env, victim.loaded.policy, delta, result["rescore"],
                                              episodes=episodes, horizon=spec.evaluator.horizon, seed=spec.seed)}
  provenance.write_json(out / "result.json", result)
  return provenance.to_jsonable(result)
