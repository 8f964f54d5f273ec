"""Hardening a victim: the randomized-gain wrapper, the adversarial rounds and their resume, the report."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State
from brax.envs.wrappers import training as brax_training

from mjx_attack.harden.wrapper import GainDistribution, TorqueGainWrapper, current_delta, make_sampler
from mjx_attack.perturb import perturb_action


class CountingEnv(Env):
  """A pure-JAX robot that 'falls' after ``fall_after`` steps; it observes the torque it received."""

  def __init__(self, action_size: int = 3, fall_after: int = 3):
    self._action_size = action_size
    self.fall_after = fall_after

  def reset(self, rng: jax.Array) -> State:
    zero = jnp.float32(0)
    return State(pipeline_state=jnp.float32(0), obs=jnp.zeros(self._action_size + 1), reward=zero, done=zero,
                 metrics={}, info={})

  def step(self, state: State, action: jax.Array) -> State:
    count = state.pipeline_state + 1
    done = (count >= self.fall_after).astype(jnp.float32)
    return state.replace(pipeline_state=count, obs=jnp.concatenate([action, count[None]]), reward=jnp.sum(action),
                         done=done)

  @property
  def observation_size(self) -> int:
    return self._action_size + 1

  @property
  def action_size(self) -> int:
    return self._action_size

  @property
  def backend(self) -> str:
    return "toy"


def test_wrapped_step_is_the_env_step_on_the_perturbed_action(ant_env):
  """T = 5 steps of the wrapped Ant against the plain env stepped on perturb_action(a, δ) by hand."""
  horizon, episode_length, epsilon = 5, 2, 0.3
  wrapped = TorqueGainWrapper(ant_env, make_sampler(GainDistribution(epsilon), ant_env.action_size), episode_length)

  @jax.jit
  def both(key):
    reset_key, action_key = jax.random.split(key)
    actions = jax.random.uniform(action_key, (horizon, ant_env.action_size), minval=-1.0, maxval=1.0)

    def body(carry, action):
      wrapped_state, plain_state = carry
      delta = current_delta(wrapped_state)
      wrapped_state = wrapped.step(wrapped_state, action)
      plain_state = ant_env.step(plain_state, perturb_action(action, delta))
      out = (delta, wrapped_state.pipeline_state.ctrl, plain_state.pipeline_state.ctrl, wrapped_state.obs,
             plain_state.obs, wrapped_state.reward, plain_state.reward, wrapped_state.done)
      return (wrapped_state, plain_state), out

    start = (wrapped.reset(reset_key), ant_env.reset(reset_key))
    return actions, start[0].obs, start[1].obs, jax.lax.scan(body, start, actions)[1]

  actions, wrapped_obs0, plain_obs0, outputs = jax.device_get(both(jax.random.PRNGKey(3)))
  deltas, ctrl, plain_ctrl, wrapped_obs, plain_obs, wrapped_reward, plain_reward, done = outputs
  np.testing.assert_array_equal(wrapped_obs0, plain_obs0)  # same initial state: δ's key is folded apart
  np.testing.assert_array_equal(ctrl, plain_ctrl)  # the torque the physics got is perturb_action(a, δ) ...
  np.testing.assert_allclose(ctrl, actions * (1 + deltas), rtol=1e-6)  # ... = (1 + δ)⊙a (XLA may fuse a + δa)
  np.testing.assert_allclose(wrapped_obs, plain_obs, rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(wrapped_reward, plain_reward, rtol=1e-5, atol=1e-5)
  assert not done.any()  # no fall in 5 steps: only the time limit ends episodes here
  assert np.all(np.abs(deltas) <= epsilon) and np.all(np.abs(deltas) > 0)
  # episodes of 2 steps: δ held within one, a new one after steps 2 and 4
  np.testing.assert_array_equal(deltas[0], deltas[1])
  np.testing.assert_array_equal(deltas[2], deltas[3])
  assert not np.allclose(deltas[1], deltas[2]) and not np.allclose(deltas[3], deltas[4])


def test_delta_redrawn_at_every_episode_end_under_brax_training_wrappers():
  """Brax's Vmap + Episode + AutoReset wrappers outside (as PPO trains): a fall (after 3 steps) and
  the time limit (4 steps) both end an episode, and each episode gets its own δ, applied exactly."""
  batch, horizon, episode_length, epsilon = 2, 12, 4, 0.5
  sample = make_sampler(GainDistribution(epsilon), 3)
  actions = jax.random.uniform(jax.random.PRNGKey(1), (horizon, batch, 3), minval=-1.0, maxval=1.0)

  for fall_after, length in ((3, 3), (100, episode_length)):
    env = brax_training.wrap(TorqueGainWrapper(CountingEnv(3, fall_after), sample, episode_length),
                             episode_length=episode_length)

    def body(state, action):  # traced in this iteration only, so the loop's names are current
      delta = current_delta(state)  # [B, N_a]
      state = env.step(state, action)  # noqa: B023
      return state, (delta, state.obs[:, :-1], state.done)

    reset = env.reset(jax.random.split(jax.random.PRNGKey(0), batch))
    deltas, received, done = jax.device_get(jax.jit(lambda: jax.lax.scan(body, reset, actions)[1])())  # noqa: B023
    np.testing.assert_array_equal(np.flatnonzero(done[:, 0]) + 1, np.arange(length, horizon + 1, length))
    for start in range(0, horizon, length):
      episode = deltas[start:start + length]
      np.testing.assert_array_equal(episode, np.broadcast_to(episode[:1], episode.shape))  # held within
      if start > 0:
        assert not np.allclose(deltas[start], deltas[start - 1])  # a new δ for every episode
    assert not np.allclose(deltas[:, 0], deltas[:, 1])  # each env its own
    assert np.all(np.abs(deltas) <= epsilon)
    # CountingEnv observes the torque it got: (1 + δ)⊙a (AutoReset swaps the obs of a done step)
    live = done == 0
    np.testing.assert_allclose(received[live], (actions * (1 + deltas))[live], rtol=1e-6)


def test_sampler_mixes_the_attack_population_with_uniform_draws():
  population = np.array([[0.1, -0.1], [0.2, 0.2]], np.float32)
  sample = jax.jit(jax.vmap(make_sampler(GainDistribution(0.3, attack_fraction=0.5), 2, population)))
  draws = np.asarray(sample(jax.random.split(jax.random.PRNGKey(0), 4000)))
  from_population = np.any(np.all(draws[:, None, :] == population[None], axis=-1), axis=1)
  assert 0.45 < from_population.mean() < 0.55
  assert np.all(np.abs(draws) <= 0.3)
  uniform = draws[~from_population]
  assert uniform.min() < -0.28 and uniform.max() > 0.28


@pytest.mark.parametrize("kwargs, message", [
    ({"distribution": GainDistribution(0.3, attack_fraction=0.5), "population": None}, "needs an attack population"),
    ({"distribution": GainDistribution(0.1), "population": np.full((2, 2), 0.2)}, "epsilon"),
    ({"distribution": GainDistribution(0.3), "population": np.zeros((2, 5))}, "shape"),
])
def test_sampler_rejects_bad_populations(kwargs, message):
  with pytest.raises(ValueError, match=message):
    make_sampler(action_size=2, **kwargs)


def test_gain_distribution_rejects_bad_values():
  with pytest.raises(ValueError, match="epsilon"):
    GainDistribution(-0.1)
  with pytest.raises(ValueError, match="attack_fraction"):
    GainDistribution(0.3, attack_fraction=1.5)
  with pytest.raises(ValueError, match="episode_length"):
    TorqueGainWrapper(CountingEnv(), lambda key: jnp.zeros(3), episode_length=0)


# --- the decisions of the adversarial loop (pure functions) ---------------------------------------------------


def _round(unattacked: float, attacked: float) -> dict:
  return {"attack": {"unattacked": {"mean_return": unattacked}, "attacked": {"mean_return": attacked}}}


def _adversarial_config(**changes):
  from mjx_attack.harden import AdversarialConfig, TrainingConfig
  from mjx_attack.presets import PRESETS, AttackSizes
  from mjx_attack.train import ScoringConfig

  tiny = PRESETS["cpu"].harden
  return AdversarialConfig(**{"epsilon": 0.3, "max_rounds": 3,
                              "training": TrainingConfig(tiny.ppo, ScoringConfig(**tiny.scoring)),
                              "attack": AttackSizes(4, 2, 5, 2, 1, 2), **changes})


def test_loop_trains_while_the_attack_weakens_and_stops_on_a_plateau_or_the_budget():
  from mjx_attack.harden import decide

  config = _adversarial_config(min_gain=0.02)  # needs +20 over the best earlier round (start: 1000)
  assert decide([_round(1000, 300)], config)[0] == "train"
  assert decide([_round(1000, 300), _round(990, 500)], config)[0] == "train"
  decision, why = decide([_round(1000, 300), _round(990, 500), _round(980, 510)], config)
  assert decision == "stop" and why.startswith("plateau")
  assert decide([_round(1000, 300), _round(990, None)], config)[0] == "stop"  # diverged counts as -inf
  decision, why = decide([_round(1000, 300), _round(990, 500), _round(980, 600), _round(970, 700)], config)
  assert decision == "stop" and why.startswith("budget")
  never = _adversarial_config(min_gain=None)
  assert decide([_round(1000, 300), _round(990, 200)], never)[0] == "train"


def test_chosen_round_is_the_most_robust_within_the_allowed_return_drop():
  from mjx_attack.harden import choose_round

  rounds = [_round(1000, 300), _round(950, 700), _round(850, 800), _round(920, 700)]
  assert choose_round(rounds, 0.10) == 3  # round 2 lost 15 %; rounds 1 and 3 tie: the later
  assert choose_round(rounds, 0.20) == 2
  assert choose_round([_round(1000, 300), _round(800, 900)], 0.10) == 0  # no trained round qualifies
  assert choose_round([_round(-10, -50), _round(-10.5, -20)], 0.10) == 1  # a negative start return: |.| bounds


def test_adversarial_config_rejects_bad_values():
  with pytest.raises(ValueError, match="max_rounds"):
    _adversarial_config(max_rounds=0)
  with pytest.raises(ValueError, match="attack_fraction"):
    _adversarial_config(attack_fraction=2.0)
  with pytest.raises(ValueError, match="max_return_drop"):
    _adversarial_config(max_return_drop=1.0)
  from mjx_attack.harden import make_plan
  from mjx_attack.presets import AttackSizes

  with pytest.raises(ValueError, match="NP"):
    AttackSizes(population=2, rollouts=2, horizon=5, generations=2, chunk=1, rescore_rollouts=2)
  with pytest.raises(ValueError, match="resolved population"):
    _adversarial_config(attack=AttackSizes(None, 2, 5, 2, 1, 2))
  with pytest.raises(ValueError, match="keep 'random'"):
    make_plan("cpu", "ant", 0.3, start="scratch", defenses=("adversarial",))
  with pytest.raises(ValueError, match="scale"):
    make_plan("tpu", "ant", 0.3)
  # a robot whose record has no hardening PPO steps (hardening is checked in MuJoCo C on the paper robots)
  with pytest.raises(ValueError, match="unknown env 'hopper'; choose one of ant, humanoid"):
    make_plan("cpu", "hopper", 0.3)


def test_pacer_starts_the_first_unit_always_and_later_ones_only_if_they_fit():
  from mjx_attack.harden import Pacer

  now = [0.0]
  pacer = Pacer(100.0, {"train": 60.0}, clock=lambda: now[0])
  assert pacer.may_start("train")  # the first unit of a piece always runs
  with pacer.unit("train"):
    now[0] += 70.0  # took longer than guessed: the estimate grows to 70 s
  assert not pacer.may_start("train") and pacer.may_start("attack")  # 30 s left; no guess for attacks
  should_stop = pacer.search_should_stop()
  assert not should_stop()  # right after compilation: start
  now[0] += 10.0  # one chunk took 10 s; 20 s left >= 1.25 x 10
  assert not should_stop()
  now[0] += 8.0  # 12 s left < 12.5
  assert should_stop()
  pacer.stop()
  assert not pacer.may_start("attack") and pacer.search_should_stop()()


# --- the attack is the experiments' ε sweep ----------------------------------------------------------------------


def test_the_hardening_attack_is_the_reproductions_sweep_on_the_same_key_and_sizes(tmp_path):
  """harden's attack and the reproduction's sweep unit are one search (experiments.searches.sweep_search): on
  the same victim, key and sizes (a stall window the 3 generations cannot fill) the same δ, fitness, history
  and final populations. Its checkpoint names the policy's weights and the implementation: a resume under
  the other implementation is refused."""
  from mjx_attack.experiments import units
  from mjx_attack.experiments.sizes import EPSILONS
  from mjx_attack.harden import attack_sweep
  from mjx_attack.presets import AttackSizes, reproduction_scale

  scale = dataclasses.replace(reproduction_scale("cpu", "ant"), rollouts=2, horizon=10, chunk_generations=1,
                              sweep_max_generations=3, stall_window=3)
  victim = units.load_victim("ant", 0, impl="jax")
  unit = units.sweep(victim, scale, 0)
  assert unit["stopped_by"] == "generations"
  key = jax.random.fold_in(jax.random.PRNGKey(0), units.STREAMS["sweep"])
  sizes = AttackSizes(scale.population, scale.rollouts, scale.horizon, scale.sweep_max_generations,
                      scale.chunk_generations, rescore_rollouts=2)
  outcome = attack_sweep(key, victim, EPSILONS, sizes, checkpoint_dir=tmp_path / "attack", identity={"seed": 0})
  assert outcome.finished and outcome.best_delta.shape == (len(EPSILONS), victim.env.action_size)
  np.testing.assert_array_equal(outcome.best_delta, unit["best_delta"])
  np.testing.assert_array_equal(outcome.in_search_fitness, unit["in_search_fitness"])
  np.testing.assert_array_equal(outcome.final_population, unit["final_population"])
  for name, values in unit["history"].items():
    if name != "elapsed_s":
      np.testing.assert_array_equal(outcome.history[name], values)
  identity = json.loads((tmp_path / "attack" / "search.json").read_text())["config"]
  assert identity["impl"] == "jax" and identity["policy_sha256"] == victim.loaded.fingerprint
  warp = units.load_victim("ant", 0, impl="warp")
  with pytest.raises(ValueError, match="impl: 'jax' there, 'warp' here"):
    attack_sweep(key, warp, EPSILONS, sizes, checkpoint_dir=tmp_path / "attack", identity={"seed": 0})


# --- the report, from a toy robustness.json ------------------------------------------------------------------------


def _summary(mean_return: float, speed: float = 2.0) -> dict:
  return {"mean_return": mean_return, "std_return": 10.0, "fall_rate": 0.1, "mean_time_to_fall_steps": 12.0,
          "mean_episode_length": 18.0, "mean_forward_speed_m_per_s": speed, "num_diverged": 0, "reward_terms": {},
          "returns": [mean_return - 1, mean_return + 1], "lengths": [20, 16]}


def _parts(unattacked: float, attacked: list[float], transferred: list[float], speed: float = 2.0) -> dict:
  k = len(attacked)
  return {
      "sweep": {"best_delta": [[0.1 * (i + 1)] * 8 for i in range(k)], "in_search_fitness": attacked,
                "history": {"generation": [1, 2], "best_fitness": [attacked, attacked]}, "compile_s": 1.0,
                "search_s": 2.0},
      "rescore": {"unattacked": _summary(unattacked, speed), "attacked": [_summary(a) for a in attacked],
                  "transferred": [_summary(t) for t in transferred]},
      "mujoco": {"num_rollouts": 2, "horizon": 20, "mean_return": unattacked / 2, "fraction_reaching_horizon": 0.5,
                 "engine": "MuJoCo C", "physics": "converged"},
  }


def test_report_from_a_toy_robustness_json(tmp_path):
  from mjx_attack import provenance
  from mjx_attack.harden import RobustnessConfig, write_report
  from mjx_attack.harden.robustness import assemble
  from mjx_attack.presets import AttackSizes

  config = RobustnessConfig(AttackSizes(4, 2, 20, 2, 1, 4), mujoco_episodes=2, mujoco_horizon=20)
  parts = {  # at ε = 0.3: 'steady' keeps 850 / 1000 = 85 % and is 1000 / 1050 -> 4.8 % slower: the goal is met
      "original": _parts(1050.0, [900.0, 600.0, 300.0, 200.0, 100.0], [0.0] * 5),
      "steady": _parts(1000.0, [990.0, 950.0, 850.0, 700.0, 500.0], [995.0, 960.0, 900.0, 800.0, 600.0], 1.9),
      "slow": _parts(800.0, [800.0, 790.0, 780.0, 770.0, 760.0], [800.0] * 5, 1.0),  # 97.5 % kept, 23.8 % slower
  }
  metadata = {"original": {}, "steady": {"defense": {"kind": "randomized_torque_gains"},
                                         "evaluations": [{"step": 0, "eval_episode_reward": 10.0},
                                                         {"step": 400, "eval_episode_reward": 30.0}]},
              "slow": {"defense": {"kind": "attack_population_gains"}, "adversarial": {"chosen_round": 1}}}
  result = assemble("ant", {label: f"/policies/{label}" for label in parts}, parts, metadata, config, "original")
  result["adversarial_rounds"] = [
      {"round": 0, "unattacked_return": 1050.0, "attacked_return": 300.0, "retained_fraction": 0.29,
       "decision": "train", "why": "round 0", "train_evaluations": [{"step": 0, "eval_episode_reward": 5.0},
                                                                    {"step": 400, "eval_episode_reward": 8.0}]},
      {"round": 1, "unattacked_return": 800.0, "attacked_return": None, "retained_fraction": None,
       "decision": "stop", "why": "budget: 1 PPO rounds done | a pipe", "train_evaluations": None}]
  result["adversarial_chosen_round"] = 1
  provenance.write_json(tmp_path / "robustness.json", result)
  robustness = json.loads((tmp_path / "robustness.json").read_text())

  steady, slow = robustness["policies"]["steady"], robustness["policies"]["slow"]
  assert steady["goal"]["met"] and steady["goal"]["retained_fraction"] == pytest.approx(0.85)
  assert steady["price_of_robustness"]["return_drop_fraction"] == pytest.approx(1 - 1000 / 1050)
  assert steady["transferred_from_reference"]["0.3"]["retained_fraction"] == pytest.approx(0.9)
  assert not slow["goal"]["met"] and slow["goal"]["retained_fraction"] == pytest.approx(0.975)

  path = write_report(robustness, tmp_path)
  text = path.read_text()
  assert "**steady**: goal **met**" in text and "keeps 85.0 %" in text and "4.8 % below original's" in text
  assert "**slow**: goal **not met**" in text and "23.8 %" in text  # the price of robustness is counted
  assert "| steady | 990 (99.0 %) | 950 (95.0 %) | 850 (85.0 %) | 700 (70.0 %) | 500 (50.0 %) |" in text
  assert "| 1 | 800 | – | – | stop: budget: 1 PPO rounds done \\| a pipe |" in text  # escaped in a table
  assert "adversarial training (round 1)" in text
  for figure in ("robustness_curves.png", "training_curves.png"):
    assert f"]({figure})" in text and (tmp_path / figure).stat().st_size > 10_000


# --- end to end at toy sizes (slow: each tiny PPO run takes minutes on a CPU) --------------------------------


@pytest.mark.slow
def test_adversarial_rounds_run_pause_and_resume(tmp_path):
  """Attack → PPO → attack → PPO → attack with DE NP 4, M 2, T 5 and PPO on 8 envs; paused after PPO round 1
  and again after the next attack, each time resumed from disk."""
  from mjx_attack.envs import make_env
  from mjx_attack.harden import Pacer, run_adversarial
  from mjx_attack.policies import load_policy

  config, out = _adversarial_config(max_rounds=2, min_gain=None), tmp_path / "adversarial"
  first = run_adversarial("ant", "ant", config, out, pacer=Pacer(max_units=2))  # attack on the start, PPO round 1
  assert first["status"] == "running" and len(first["rounds"]) == 1
  assert first["rounds"][0]["decision"] == "train" and first["rounds"][0]["training"] is not None
  round_1 = json.loads((out / "policy_01" / "metadata.json").read_text())
  assert round_1["init_from"] == "ant" and round_1["chosen_step"] > 0  # trained under the defense, not the start
  defense = round_1["defense"]
  assert defense["kind"] == "attack_population_gains" and defense["epsilon"] == 0.3
  np.testing.assert_allclose(defense["population"], first["rounds"][0]["attack"]["final_population"])
  assert np.max(np.abs(defense["population"])) <= np.float32(0.3)  # clipped in float32

  second = run_adversarial("ant", "ant", config, out, pacer=Pacer(max_units=1))  # only the attack on policy_01
  assert len(second["rounds"]) == 2 and second["rounds"][1]["training"] is None
  assert second["rounds"][0] == first["rounds"][0]  # nothing redone
  assert second["rounds"][1]["policy"] == str(out / "policy_01")

  third = run_adversarial("ant", "ant", config, out)  # PPO round 2, the attack on policy_02, the choice
  assert third["status"] == "complete" and len(third["rounds"]) == 3 and third["stop_reason"].startswith("budget")
  assert third["rounds"][1]["attack"] == second["rounds"][1]["attack"]
  round_2 = json.loads((out / "policy_02" / "metadata.json").read_text())
  assert round_2["init_from"] == str(out / "policy_01") and round_2["defense"]["population_size"] == 8
  final = json.loads((out / "policy" / "metadata.json").read_text())
  assert final["adversarial"]["chosen_round"] == third["chosen_round"]
  assert [r["round"] for r in final["adversarial"]["rounds"]] == [0, 1, 2]
  load_policy(out / "policy", make_env("ant"))
  assert run_adversarial("ant", "ant", config, out)["status"] == "complete"  # a finished run stays finished
  with pytest.raises(ValueError, match="another config"):
    run_adversarial("ant", "ant", _adversarial_config(max_rounds=3, min_gain=None), out)


@pytest.mark.slow
def test_evaluate_robustness_pauses_resumes_and_attacks_every_policy_alike(tmp_path):
  """The shipped Ant under two labels: the same fresh attack (key, rollouts) must give both the same numbers."""
  from mjx_attack.harden import Pacer, evaluate_robustness, robustness_preset

  config = robustness_preset("cpu", "ant")
  policies = {"original": "ant", "copy": "ant"}
  paused = evaluate_robustness("ant", policies, config, tmp_path, pacer=Pacer(max_units=1))
  assert paused == {"status": "paused", "next": "sweep copy"}
  result = evaluate_robustness("ant", policies, config, tmp_path)
  original, copy = result["policies"]["original"], result["policies"]["copy"]
  assert list(copy["attacked"]) == ["0.1", "0.2", "0.3", "0.4", "0.5"]
  for eps in copy["attacked"]:
    assert copy["attacked"][eps]["mean_return"] == original["attacked"][eps]["mean_return"]
    # the same δ, keys and rollouts in another batch shape: equal up to float32 rounding (newton4's solve)
    np.testing.assert_allclose(copy["transferred_from_reference"][eps]["mean_return"],
                               copy["attacked"][eps]["mean_return"], rtol=1e-5)
    assert np.max(np.abs(copy["attacked"][eps]["best_delta"])) <= float(eps) + 1e-6
  assert copy["price_of_robustness"]["return_drop_fraction"] == 0.0
  assert copy["mujoco_c_converged"]["engine"] == "MuJoCo C" and copy["mujoco_c_converged"]["physics"] == "converged"
  assert copy["unattacked"]["mean_return"] > min(s["mean_return"] for s in copy["attacked"].values())
  with pytest.raises(ValueError, match="another config"):
    evaluate_robustness("ant", {"original": "ant"}, config, tmp_path)


def test_cli_refuses_a_used_folder_without_resume_and_another_plan_with_it(tmp_path, capsys):
  from mjx_attack import provenance
  from mjx_attack.harden import make_plan
  from mjx_attack.harden.__main__ import PLAN_FILE, main

  out = tmp_path / "run"
  out.mkdir()
  provenance.write_json(out / PLAN_FILE, {"plan": make_plan("cpu", "ant", 0.3).to_json()})
  for argv, message in ((["--out", str(out)], "pass --resume"),
                        (["--out", str(out), "--resume", "--epsilon", "0.2"], "another plan"),
                        (["--out", str(out), "--max-rounds", "0"], "--max-rounds must be >= 1"),
                        (["--out", str(out), "--start", "scratch", "--defenses", "adversarial"], "keep 'random'")):
    assert main(argv) == 2
    error = capsys.readouterr().err.strip()
    assert message in error and "\n" not in error


def test_cli_writes_its_plan_then_hands_the_run_to_the_pipeline(tmp_path, capsys, monkeypatch):
  """The CLI's own path on a fresh folder: the plan file written once, the pipeline's pause reported (exit 3)."""
  from mjx_attack import cli
  from mjx_attack.harden import make_plan, pipeline
  from mjx_attack.harden.__main__ import PLAN_FILE, main

  calls = []

  def paused(plan, out, pacer, log):
    calls.append((plan, out))
    return {"status": "paused", "next": "train round 1"}

  monkeypatch.setattr(pipeline, "run_pipeline", paused)
  out = tmp_path / "run"
  assert main(["--out", str(out), "--env", "ant", "--epsilon", "0.3", "--preset", "cpu"]) == cli.PAUSED
  assert json.loads((out / PLAN_FILE).read_text())["plan"] == make_plan("cpu", "ant", 0.3).to_json()
  assert calls == [(make_plan("cpu", "ant", 0.3), out)]
  assert "paused before train round 1" in capsys.readouterr().out
  written = (out / PLAN_FILE).read_text()
  assert main(["--out", str(out), "--env", "ant", "--epsilon", "0.3", "--preset", "cpu", "--resume"]) == cli.PAUSED
  assert (out / PLAN_FILE).read_text() == written  # a resumed run keeps the plan file it started with


def test_a_robustness_folder_of_the_other_implementation_is_refused(tmp_path):
  from mjx_attack.harden import robustness

  identity = {"env": "ant", "policies": {"original": "ant"}, "reference": "original", "config": {}, "impl": "jax"}
  robustness._check_work_dir(tmp_path / "eval", identity)
  robustness._check_work_dir(tmp_path / "eval", identity)  # the same: resumes
  with pytest.raises(ValueError, match="another config or policies"):
    robustness._check_work_dir(tmp_path / "eval", {**identity, "impl": "warp"})
