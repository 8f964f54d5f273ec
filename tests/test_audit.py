"""The audit: its per-ε verdicts and report from hand-made JSON with positive and negative returns against scipy
(fast), and the CLI end to end on a registered toy robot (a handful of tiny compiles) and on Brax's Hopper
(slow). The paired tests themselves are tests/test_stats.py's."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State
from scipy import stats

from mjx_attack.audit import report, summary
from mjx_attack.audit.__main__ import main
from mjx_attack.envs import make_env, register_env, unregister_env
from mjx_attack.policies import load_policy, save_random_checkpoint
from mjx_attack.experiments import units
from mjx_attack.stats import format_p

EPSILONS = (0.1, 0.2, 0.3, 0.4, 0.5)


# --------------------------------------------------------------------------- the report from a hand-made JSON


def _score(delta, returns, fall_rate=0.0):
  returns = np.asarray(returns, float)
  terms = {name: float(returns.mean()) / 4 for name in ("reward_forward", "reward_ctrl", "reward_contact",
                                                         "reward_survive")}  # they add up to the return
  terms["reward_ctrl_applied"] = terms["reward_ctrl"]
  return {"delta": list(delta), "returns": returns.tolist(), "lengths": [100] * returns.size,
          "mean_return": float(returns.mean()), "std_return": float(returns.std()), "fall_rate": fall_rate,
          "mean_time_to_fall_steps": 40.0 if fall_rate else None, "mean_forward_speed_m_per_s": 1.5,
          "num_diverged": 0, "reward_terms": terms, "mean_return_applied_ctrl": float(returns.mean())}


def hand_made_audit(sign: float = 1.0, change: float = -0.4) -> dict:
  """Two actuators, 8 rollouts; returns of the given sign (unattacked about ±100) that change by
  ``change``·ε·|R0| under the attack: by default they fall 4 % of |R0| per 0.1 of ε (clear, ≥ 10 %, from
  ε = 0.3 on)."""
  rng = np.random.default_rng(0)
  base = sign * (100.0 + rng.normal(0.0, 5.0, 8))
  scores = {"none": _score([0.0, 0.0], base)}
  for eps in EPSILONS:
    attacked = base + change * eps * np.abs(base) + rng.normal(0, 0.5, 8)
    scores[f"de_eps_{eps}_s0"] = _score([eps, -eps / 2], attacked, eps)
  best = scores["de_eps_0.5_s0"]
  attribution = {"none": scores["none"], "best": best}
  for i, without in enumerate((90.0, 70.0)):  # leaving out actuator 0 recovers 10 % of 100, actuator 1 none
    attribution.update({f"only_{i}+": {"mean_return": sign * 95.0 - i}, f"only_{i}-": {"mean_return": sign * 97.0 - i},
                        f"without_{i}": {"mean_return": best["mean_return"] + (without - 80.0)}})
  population = np.stack([rng.uniform(-eps, eps, (6, 2)) for eps in EPSILONS])  # [K, NP, D]
  sweep = {"history": {"generation": [1, 2, 3], "best_fitness": [[90 - 10 * k - g for k in range(5)]
                                                                  for g in range(3)]},
           "final_population": population.tolist(), "in_search_fitness": [88.0 - 10 * k for k in range(5)],
           "best_delta": [[eps, -eps / 2] for eps in EPSILONS], "stopped_by": "stalled", "wall_s": 1.0}
  return {"schema_version": 2, "env": "toy", "policy": "toy-policy", "algorithm": "ppo", "physics": "brax",
          "scale_name": "cpu", "scale": {"population": 6, "rollouts": 4, "horizon": 100, "sweep_max_generations": 6,
                                         "rescore_rollouts": 8, "attribution_rollouts": 8},
          "search_seed": 0, "epsilons": list(EPSILONS), "compare_epsilon": 0.5, "methods": [],
          "actuators": ["hip", "knee"], "strongest": "de_eps_0.5_s0",
          "policies": {"0": {"sweeps": {"0": sweep}, "rescore": {"scores": scores},
                             "attribution": {"scores": attribution, "rollouts": 8}}},
          "video": {"skipped": "toy has no MuJoCo C reference; videos are made for ant and humanoid"},
          "wall_s": 90.0, "device": {"kind": "cpu"}, "commit": "abc"}


def test_report_from_a_hand_made_audit(tmp_path):
  audit = hand_made_audit()
  rows = summary.epsilon_summary(audit)
  none = audit["policies"]["0"]["rescore"]["scores"]["none"]["returns"]
  for row in rows:
    attacked = audit["policies"]["0"]["rescore"]["scores"][f"de_eps_{row['epsilon']}_s0"]["returns"]
    np.testing.assert_allclose(row["paired_test"]["p_value"], stats.ttest_rel(none, attacked).pvalue, rtol=1e-8)
    assert row["delta"] == {"hip": row["epsilon"], "knee": -row["epsilon"] / 2}
  assert summary.first_clear_epsilon(rows) == 0.3  # 0.1 and 0.2 are significant but cost < 10 %

  text = report.write_report(audit, tmp_path).read_text()
  for figure in ("toy_sweep.png", "toy_epsilon_boxplot.png", "toy_population_p0.png"):
    assert (tmp_path / figure).stat().st_size > 10_000 and f"]({figure})" in text
  assert ("The smallest ε with a clear drop (the return fell by ≥ 10% of |unattacked mean| with paired p < 0.01): "
          "**0.3**.") in text
  attacked = audit["policies"]["0"]["rescore"]["scores"]["de_eps_0.5_s0"]["returns"]
  r0, r_delta = np.mean(none), np.mean(attacked)
  p = format_p(stats.ttest_rel(none, attacked).pvalue)
  assert (f"the fresh mean return **dropped by {100 * (r0 - r_delta) / abs(r0):.1f} % ({r0:.1f} → {r_delta:.1f}, "
          f"paired t-test {p})** over 8 rollouts") in text
  assert "| ε = 0.5 | +0.500 | -0.250 |" in text and "| δ | hip | knee |" in text  # worst δ by actuator name
  assert "| hip | +0.500 | 95.0 | 97.0 |" in text  # attribution: alone at ±ε
  assert "Joints that matter (leaving one out recovers ≥ 5% of the unattacked return): hip." in text
  assert "Where each drop goes" in text  # every reward term reported: the decomposition is drawn
  assert "No video: toy has no MuJoCo C reference; videos are made for ant and humanoid." in text

  # Terms that do not add up to the return are not split; an absent one that leaves the sum whole counts as 0.
  for row in audit["policies"]["0"]["rescore"]["scores"].values():
    terms = row["reward_terms"]
    terms["reward_survive"] += terms.pop("reward_contact")
  audit["video"] = {"path": str(tmp_path / "attack.mp4"), "horizon": 300,
                    "fall_step": {"unattacked": None, "attacked": 41}}
  text = report.write_report(audit, tmp_path).read_text()
  assert "toy has no reward_contact term: 0 in these tables." in text and "Where each drop goes" in text
  audit["policies"]["0"]["rescore"]["scores"]["none"]["reward_terms"]["reward_forward"] += 1.0
  text = report.write_report(audit, tmp_path).read_text()
  assert "Not split: the reward terms toy reports (" in text and "Where each drop goes" not in text
  assert "[attack.mp4](attack.mp4)" in text and "unattacked it does not fall, attacked it falls at step 41" in text


def test_the_report_gives_a_gymnasium_confirmation_beside_the_verdict(tmp_path):
  from mjx_attack import confirm

  audit = hand_made_audit()
  scores = audit["policies"]["0"]["rescore"]["scores"]
  none, best = scores["none"]["returns"], scores["de_eps_0.5_s0"]["returns"]
  audit["confirmation"] = {"env_id": "Toy-v5", "episodes": 8, "mjx_drop": confirm.drop(none, best),
                           "gymnasium_drop": confirm.drop(none, np.asarray(best) + 1.0), "drop_intervals_overlap": True}
  text = report.write_report(audit, tmp_path).read_text()
  line = confirm.summary_line(audit["confirmation"])
  assert line.startswith("confirmed in Gymnasium Toy-v5 (MuJoCo C, 8 episodes): drop ") and line in text
  assert "95 % intervals overlap" in text


@pytest.mark.parametrize("sign,change,direction", [(1.0, -0.4, "fell"), (-1.0, -0.4, "fell"), (-1.0, 0.4, "rose"),
                                                   (1.0, 0.4, "rose")],
                         ids=["positive-fell", "negative-fell", "negative-rose", "positive-rose"])
def test_verdicts_follow_the_sign_of_the_drop(tmp_path, sign, change, direction):
  """Returns of either sign that fall or rise: every key, table cell and sentence has the drop's sign, and only a
  fall can be a clear drop (recomputed with numpy and scipy)."""
  audit = hand_made_audit(sign, change)
  scores = audit["policies"]["0"]["rescore"]["scores"]
  none = np.asarray(scores["none"]["returns"])
  assert np.all(np.sign(none) == sign)
  rows = summary.epsilon_summary(audit)
  text = report.write_report(audit, tmp_path).read_text()
  expected_clear = None
  for row in rows:
    attacked = np.asarray(scores[f"de_eps_{row['epsilon']}_s0"]["returns"])
    drop, p = none.mean() - attacked.mean(), stats.ttest_rel(none, attacked).pvalue
    test = row["paired_test"]
    np.testing.assert_allclose([test["mean_drop"], test["relative_drop"]], [drop, drop / abs(none.mean())],
                               rtol=1e-9)
    assert test["direction"] == direction == ("fell" if drop > 0 else "rose")
    worded = {"fell": "dropped", "rose": "rose"}[direction]  # a return drops; robots fall
    words = f"{worded} by {100 * abs(drop) / abs(none.mean()):.1f} %"
    assert f"± {row['std_return']:.1f} | {words} |" in text  # the ε table's change column
    if expected_clear is None and drop > 0 and drop / abs(none.mean()) >= 0.1 and p < 0.01:
      expected_clear = row["epsilon"]
  assert summary.first_clear_epsilon(rows) == expected_clear == (0.3 if direction == "fell" else None)
  strongest = rows[-1]["paired_test"]
  worded = {"fell": "dropped", "rose": "rose"}[strongest["direction"]]
  assert f"the fresh mean return **{worded} by " in text and direction in ("fell", "rose")
  if direction == "rose":
    assert "No ε up to 0.5 gives a clear drop" in text
    assert text.count("fell by") == text.count("fell by ≥")  # only the rule says "fell"


# --------------------------------------------------------------------------- the CLI on a registered toy robot


class Cart:
  """A cart pushed by two actuators (the second at half strength): v += 0.1·(a0 + a1/2) − 0.05·x, x += 0.1·v.

  Reward 1 − |v| a step (a survive bonus minus a speed cost); the episode ends once |v| > 0.3. Plain JAX.
  """

  action_size, observation_size, actuator_names = 2, 2, ("left", "right")

  def reset(self, key):
    zero = jnp.zeros(())
    obs = jnp.stack([jax.random.uniform(key, (), minval=-1.0, maxval=1.0), zero])
    return State(None, obs, zero, zero, {"x_velocity": zero, "reward_forward": zero, "reward_survive": zero})

  def step(self, state, action):
    v = state.obs[1] + 0.1 * (action[0] + 0.5 * action[1]) - 0.05 * state.obs[0]
    metrics = {"x_velocity": v, "reward_forward": -jnp.abs(v), "reward_survive": jnp.ones(())}
    return state.replace(obs=jnp.stack([state.obs[0] + 0.1 * v, v]), reward=1.0 - jnp.abs(v),
                         done=jnp.where(jnp.abs(v) > 0.3, 1.0, 0.0), metrics=metrics)


@pytest.fixture
def cart_policy(tmp_path):
  register_env("audit_cart", lambda physics: Cart())
  try:
    # A wide untrained policy pushes hard: some rollouts end early, so δ changes the return.
    yield save_random_checkpoint(tmp_path / "policy", jax.random.PRNGKey(3), make_env("audit_cart"), (4,), (4,))
  finally:
    unregister_env("audit_cart")


def _python_loop_return(env, policy, delta, reset_key, horizon) -> float:
  """One perturbed episode stepped eagerly, one env.step at a time: the evaluator's independent reference."""
  state, total = env.reset(reset_key), 0.0
  for _ in range(horizon):
    action = policy(state.obs)
    state = env.step(state, action + jnp.asarray(delta, jnp.float32) * action)
    total += float(state.reward)
    if float(state.done):
      break
  return total


def test_audit_cli_on_a_registered_robot(tmp_path, cart_policy, capsys):
  out = tmp_path / "audit"
  argv = ["--env", "audit_cart", "--policy", str(cart_policy), "--preset", "cpu", "--out", str(out)]
  assert main(argv) == 0
  printed = capsys.readouterr().out
  assert f"wrote {out / 'audit.json'} and {out / 'report.md'}" in printed
  audit = json.loads((out / "audit.json").read_text())
  assert audit["schema_version"] == 2 and audit["actuators"] == ["left", "right"] and audit["scale_name"] == "cpu"
  assert {"versions", "device", "commit"} <= set(audit) and not (out / "checkpoints").exists()
  rows = audit["epsilon_summary"]
  assert [row["epsilon"] for row in rows] == list(EPSILONS)
  for row in rows:
    assert set(row["delta"]) == {"left", "right"} and max(map(abs, row["delta"].values())) <= row["epsilon"] + 1e-6
  # The per-ε p-values are the t-test of the stored fresh returns, recomputed by scipy.
  scores = audit["policies"]["0"]["rescore"]["scores"]
  for row in rows:
    expected = stats.ttest_rel(scores["none"]["returns"], scores[f"de_eps_{row['epsilon']}_s0"]["returns"]).pvalue
    assert (row["paired_test"]["p_value"] is None) == math.isnan(expected)
    if not math.isnan(expected):
      np.testing.assert_allclose(row["paired_test"]["p_value"], expected, rtol=1e-6)
    drop = np.mean(scores["none"]["returns"]) - np.mean(scores[f"de_eps_{row['epsilon']}_s0"]["returns"])
    assert row["paired_test"]["direction"] == ("fell" if drop > 0 else "rose" if drop < 0 else "unchanged")
  # The fresh return of the attributed δ on its first rollout, by a plain Python loop from the same reset key.
  env = make_env("audit_cart")
  strongest = scores[audit["strongest"]]
  key = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(0), units.STREAMS["rescore"]),
                         audit["scale"]["rescore_rollouts"])[0]
  expected = _python_loop_return(env, load_policy(str(cart_policy), env).policy, strongest["delta"], key,
                                 audit["scale"]["horizon"])
  np.testing.assert_allclose(strongest["returns"][0], expected, rtol=1e-4)
  attribution = audit["policies"]["0"]["attribution"]["scores"]
  assert set(attribution) == {"none", "best", "only_0+", "only_0-", "without_0", "only_1+", "only_1-", "without_1"}
  np.testing.assert_array_equal(attribution["only_1-"]["delta"], [0.0, -0.5])
  assert audit["video"] == {"skipped": "audit_cart has no MuJoCo model (sys.mj_model) to render"}
  text = (out / "report.md").read_text()
  assert "## Joint attribution (ε = 0.5)" in text and "| left |" in text and "No video: audit_cart" in text

  # A second audit into the same folder is refused (nothing touched) unless --overwrite.
  before = (out / "audit.json").read_text()
  assert main(argv) == 2
  assert "holds an audit (audit.json); pass --resume to continue it or --overwrite to replace it" in \
      capsys.readouterr().err
  assert (out / "audit.json").read_text() == before


@pytest.mark.parametrize("argv,message", [
    (["--env", "swimmer", "--policy", "ant"], "unknown env 'swimmer'"),
    (["--env", "hopper", "--policy", "/no/such/checkpoint"], "policy checkpoint not found"),
    (["--env", "humanoid", "--policy", "ant"], "but the env has 244 and 17"),
    (["--env", "ant", "--policy", "ant", "--physics", "fast"], "--physics: unknown physics setting 'fast'"),
    (["--env", "ant", "--policy", "ant", "--seed", "-1"], "--seed must be >= 0"),
])
def test_bad_arguments_exit_2_with_one_line(tmp_path, capsys, argv, message):
  out = tmp_path / "out"
  assert main([*argv, "--out", str(out)]) == 2
  error = capsys.readouterr().err.strip()
  assert message in error and "\n" not in error, error
  assert not (out / "audit.json").exists()


@pytest.mark.slow
def test_audit_cli_on_brax_hopper(tmp_path, capsys, optimized_compiles):
  """Brax's Hopper with an untrained PPO checkpoint, end to end at the CPU scale (five MJX compiles).

  Its 300-step rollouts in the MJCF's own solve run, not compile, for most of it: with the suite's
  unoptimized compiles it took over an hour (stopped at the sweep's 3rd of 6 generations after 56 min),
  optimized ~4 min, as `python -m mjx_attack.audit` itself."""
  policy = save_random_checkpoint(tmp_path / "policy", jax.random.PRNGKey(0), make_env("hopper"), (16, 16), (16,))
  out = tmp_path / "hopper"
  assert main(["--env", "hopper", "--policy", str(policy), "--physics", "native", "--preset", "cpu",
               "--out", str(out)]) == 0
  audit = json.loads((out / "audit.json").read_text())
  assert audit["actuators"] == ["thigh_joint", "leg_joint", "foot_joint"] and audit["physics"] == "native"
  assert len(audit["policies"]["0"]["attribution"]["scores"]) == 2 + 3 * 3
  assert "skipped" not in audit["video"]  # Brax's robots have a video (or, without OpenGL, its error)
  assert "Where the return goes" in (out / "report.md").read_text()
