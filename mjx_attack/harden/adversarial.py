"""Defense 2, adversarial training: rounds of (DE attack on the current policy) → (PPO against it).

Round r attacks policy_r (round 0: the start policy) with DE at ε and
re-scores the attack's best δ and δ = 0 on the same rollouts (one fixed set for
every round, so rounds compare). Unless the loop stops there, PPO then
continues from policy_r into policy_{r+1} with each training episode's δ drawn
from the final DE populations of rounds 0..r (share ``attack_fraction``) or
uniformly from [−ε, ε]^N_a (the rest).

The loop stops when the attack stopped getting weaker: round r's attacked
return did not beat the best earlier round's by ``min_gain`` × |the start's
unattacked return| (another PPO round did not make the attack less harmful),
or after ``max_rounds`` PPO rounds. The hardened policy is then the round with
the highest attacked return among those whose unattacked return is at most
``max_return_drop`` below the start's (round 0, the start policy itself, if
no trained round is both). These are in-loop numbers: the verdict belongs to a
fresh attack (:mod:`mjx_attack.harden.robustness`).

Everything lives in one folder, ``rounds.json`` (config and one entry per
round, written atomically after every unit: an attack or a PPO round),
``policy_XX/`` (each round's Brax checkpoint with ``metadata.json`` and
``quality.json``), ``attack_XX/`` (the running attack's search checkpoint) and
at the end ``policy/`` (a copy of the chosen round, its ``metadata.json``
extended with the rounds). A call with the folder of an unfinished run resumes
after its last finished unit.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np

from mjx_attack import job, provenance
from mjx_attack.envs import make_env
from mjx_attack.harden.attacks import attack_sweep, load_victim, rescore, retained_fraction
from mjx_attack.harden.defenses import TrainingConfig, gain_defense, train_with_gains
from mjx_attack.harden.pacing import Pacer
from mjx_attack.harden.wrapper import GainDistribution
from mjx_attack.perturb import validate_epsilon
from mjx_attack.physics import resolve_impl
from mjx_attack.policies import resolve_policy_path
from mjx_attack.presets import AttackSizes

LOG_FILE = "rounds.json"
FINAL_POLICY = "policy"
LOOP_STREAM = 0xAD7E  # attack keys: fold_in(fold_in(PRNGKey(seed), LOOP_STREAM), round)
LOOP_RESCORE_STREAM = 0xAD7F  # the re-score rollouts, the same in every round


@dataclasses.dataclass(frozen=True)
class AdversarialConfig:
  """The attack → train rounds.

  Attributes:
    epsilon: ε of the attacks and of the uniform training δ.
    max_rounds: PPO rounds at most (attacks: at most one more).
    training: one round's PPO (``ppo.num_timesteps`` per round) and scoring.
    attack: sizes of each round's DE attack (NP resolved).
    attack_fraction: share of training episodes whose δ comes from the attack
      populations (the rest uniform).
    min_gain: the attacked return must rise by this fraction of |the start's
      unattacked return| over the best earlier round, or the loop stops;
      None never stops early.
    max_return_drop: a round whose unattacked return fell by more than this
      fraction of the start's is not chosen.
    seed: PPO seed of round r is ``seed + r + 1``; the attacks' keys come from it.
  """

  epsilon: float
  max_rounds: int
  training: TrainingConfig
  attack: AttackSizes
  attack_fraction: float = 0.5
  min_gain: float | None = 0.02
  max_return_drop: float = 0.10
  seed: int = 0

  def __post_init__(self):
    validate_epsilon(self.epsilon)
    if self.attack.population is None:
      raise ValueError("AdversarialConfig.attack needs a resolved population (AttackSizes.for_robot)")
    if not isinstance(self.max_rounds, int) or self.max_rounds < 1:
      raise ValueError(f"max_rounds must be an integer >= 1, got {self.max_rounds!r}")
    GainDistribution(self.epsilon, self.attack_fraction)  # checks attack_fraction
    if self.min_gain is not None and not math.isfinite(self.min_gain):
      raise ValueError(f"min_gain must be a finite number or None, got {self.min_gain!r}")
    if not 0.0 <= self.max_return_drop < 1.0:
      raise ValueError(f"max_return_drop must be in [0, 1), got {self.max_return_drop!r}")

  def to_json(self) -> dict:
    return provenance.to_jsonable(dataclasses.asdict(self))


def _value(x) -> float:
  """A return for comparisons: None/NaN (a diverged candidate) counts as -inf."""
  return -math.inf if x is None or not math.isfinite(x) else float(x)


def decide(rounds: list[dict], config: AdversarialConfig) -> tuple[str, str]:
  """After the last round's attack: ('train', why) or ('stop', why)."""
  r = len(rounds) - 1
  attacked = [_value(x["attack"]["attacked"]["mean_return"]) for x in rounds]
  reference = _value(rounds[0]["attack"]["unattacked"]["mean_return"])
  if r >= 1 and config.min_gain is not None:
    needed = max(attacked[:-1]) + config.min_gain * abs(reference)
    if not attacked[-1] >= needed:
      return "stop", (f"plateau: round {r}'s attacked return {attacked[-1]:.1f} did not reach {needed:.1f} "
                      f"(best earlier + {config.min_gain:g} × the start's absolute unattacked return)")
  if r >= config.max_rounds:
    return "stop", f"budget: {config.max_rounds} PPO rounds done"
  return "train", f"round {r}'s attacked return {attacked[-1]:.1f}"


def choose_round(rounds: list[dict], max_return_drop: float) -> int:
  """The round with the highest attacked return among those within ``max_return_drop`` of the
  start's unattacked return (ties: the later round); round 0 always qualifies."""
  unattacked = [_value(x["attack"]["unattacked"]["mean_return"]) for x in rounds]
  floor = unattacked[0] - max_return_drop * abs(unattacked[0])
  eligible = [r for r, value in enumerate(unattacked) if value >= floor] or [0]
  return max(eligible, key=lambda r: (_value(rounds[r]["attack"]["attacked"]["mean_return"]), r))


def _policy_dir(out: Path, r: int) -> Path:
  return out / f"policy_{r:02d}"


def _load_or_start(out: Path, env_name: str, start_policy: str, config: AdversarialConfig) -> dict:
  identity = {"env": env_name, "start_policy": start_policy, "config": config.to_json()}
  path = out / LOG_FILE
  if not path.is_file():
    return {**identity, "status": "running", "rounds": []}
  try:
    record = json.loads(path.read_text())
  except json.JSONDecodeError as error:
    raise ValueError(f"corrupt round log {path}: {error}") from None
  mismatched = [k for k, v in identity.items() if record.get(k) != v]
  if mismatched:
    raise ValueError(f"{path} belongs to a run with another {', '.join(mismatched)}; "
                     "use a new folder or the same arguments")
  return record


def _save(out: Path, record: dict) -> None:
  provenance.write_json(out / LOG_FILE, {**record, **provenance.provenance()})


def _next_unit(record: dict) -> tuple[str, int]:
  rounds = record["rounds"]
  if record["status"] == "complete":
    return "done", len(rounds) - 1
  if not rounds:
    return "attack", 0
  last = rounds[-1]
  if last["decision"] == "stop":
    return "finish", len(rounds) - 1
  if last["training"] is None:
    return "train", len(rounds) - 1
  return "attack", len(rounds)


def run_adversarial(env_name: str, start_policy: str | Path, config: AdversarialConfig, out: Path, *,
                    pacer: Pacer | None = None, log: Callable[[str], None] = lambda line: None) -> dict:
  """Runs or resumes the rounds in ``out``; returns the round log (``status`` 'running' if the
  pacer ended this piece first: call again with the same arguments to continue)."""
  start_policy = str(start_policy)
  out.mkdir(parents=True, exist_ok=True)
  record = _load_or_start(out, env_name, start_policy, config)
  pacer = pacer or Pacer()
  env = make_env(env_name, physics=config.training.physics, impl=resolve_impl(None))
  while True:
    kind, r = _next_unit(record)
    if kind == "done":
      return record
    if kind == "finish":
      _finish(out, record, config)
      _save(out, record)
      log(f"[adversarial] chose round {record['chosen_round']}: {record['stop_reason']}")
      return record
    if not pacer.may_start(kind):
      return record
    with pacer.unit(kind):
      if kind == "attack":
        entry = _attack_round(env_name, record, r, config, out, pacer)
        if entry is None:  # paused inside the search: its checkpoint holds the progress
          return record
        record["rounds"].append(entry)
        attack = entry["attack"]
        log(f"[adversarial] round {r} attack: return {attack['unattacked']['mean_return']:.1f} -> "
            f"{attack['attacked']['mean_return']:.1f} under DE at ε = {config.epsilon:g}; {entry['decision']}: "
            f"{entry['why']}")
      else:
        record["rounds"][r]["training"] = _train_round(env_name, env.action_size, record, r, config, out, log)
    _save(out, record)
    if kind == "attack":  # saved in the log now: the search checkpoint has served
      shutil.rmtree(out / f"attack_{r:02d}", ignore_errors=True)


def _attack_round(env_name: str, record: dict, r: int, config: AdversarialConfig, out: Path,
                  pacer: Pacer) -> dict | None:
  policy_path = record["start_policy"] if r == 0 else str(_policy_dir(out, r))
  victim = load_victim(env_name, policy_path, config.training.physics, resolve_impl(None))
  base = jax.random.fold_in(jax.random.PRNGKey(config.seed), LOOP_STREAM)
  outcome = attack_sweep(jax.random.fold_in(base, r), victim, [config.epsilon], config.attack,
                         checkpoint_dir=out / f"attack_{r:02d}", identity={"round": r},
                         should_stop=pacer.search_should_stop())
  if not outcome.finished:
    return None
  unattacked, attacked = _rescore_round(victim, outcome.best_delta[0], config)
  entry = {
      "round": r,
      "policy": policy_path,
      "attack": {
          "epsilon": config.epsilon,
          "best_delta": outcome.best_delta[0],
          "in_search_fitness": float(outcome.in_search_fitness[0]),
          "unattacked": unattacked,
          "attacked": attacked,
          "retained_fraction": retained_fraction(attacked["mean_return"], unattacked["mean_return"]),
          "final_population": outcome.final_population[0],
          "history": {k: np.asarray(v).reshape(len(v), -1)[:, 0] if np.ndim(v) > 1 else v
                      for k, v in outcome.history.items()},
          "compile_s": outcome.compile_s,
          "search_s": outcome.search_s,
      },
      "training": None,
  }
  entry = provenance.to_jsonable(entry)
  entry["decision"], entry["why"] = decide(record["rounds"] + [entry], config)
  return entry


def _rescore_round(victim: job.Victim, delta, config: AdversarialConfig) -> list[dict]:
  """δ = 0 and ``delta`` on the loop's re-score rollouts (the same in every round), without per-rollout arrays."""
  key = jax.random.fold_in(jax.random.PRNGKey(config.seed), LOOP_RESCORE_STREAM)
  summaries, _ = rescore(victim, np.stack([np.zeros(victim.env.action_size), delta]),
                         num_rollouts=config.attack.rescore_rollouts, horizon=config.attack.horizon, key=key,
                         keep_rollouts=False)
  return summaries


def _train_round(env_name: str, action_size: int, record: dict, r: int, config: AdversarialConfig, out: Path,
                 log: Callable[[str], None]) -> dict:
  population = np.concatenate([np.asarray(x["attack"]["final_population"]) for x in record["rounds"][:r + 1]])
  defense = gain_defense(action_size, GainDistribution(config.epsilon, config.attack_fraction),
                         config.training.ppo.episode_length, population, round=r + 1,
                         populations_of_rounds=list(range(r + 1)), start_policy=record["start_policy"])
  init_from = record["rounds"][r]["policy"]
  metadata = train_with_gains(env_name, _policy_dir(out, r + 1), config.training, defense,
                              seed=config.seed + r + 1, init_from=init_from, log=log)
  return provenance.to_jsonable({
      "policy": str(_policy_dir(out, r + 1)), "init_from": init_from, "chosen_step": metadata["chosen_step"],
      "wall_clock_s": metadata["train_wall_clock_s"], "evaluations": metadata["evaluations"],
      "quality": metadata["quality"]["training_physics"], "population_size": int(population.shape[0])})


def _finish(out: Path, record: dict, config: AdversarialConfig) -> None:
  """Chooses the hardened round and copies it to ``out/policy`` with the rounds in its metadata."""
  rounds = record["rounds"]
  chosen = choose_round(rounds, config.max_return_drop)
  source = resolve_policy_path(rounds[chosen]["policy"])
  staging = out / (FINAL_POLICY + ".partial")
  shutil.rmtree(staging, ignore_errors=True)
  shutil.copytree(source, staging)
  metadata_file = staging / "metadata.json"
  metadata = json.loads(metadata_file.read_text()) if metadata_file.is_file() else {}
  metadata["adversarial"] = {
      "epsilon": config.epsilon,
      "chosen_round": chosen,
      "stop_reason": rounds[-1]["why"],
      "selection_rule": f"highest in-loop attacked return among rounds whose unattacked return is within "
                        f"{config.max_return_drop:.0%} of the start's (round 0 = the start policy)",
      "start_policy": record["start_policy"],
      "rounds": [round_summary(x) for x in rounds],
      "config": record["config"],
  }
  provenance.write_json(metadata_file, metadata)
  final = out / FINAL_POLICY
  if final.exists():
    shutil.rmtree(final)
  staging.rename(final)
  record.update(status="complete", chosen_round=chosen, stop_reason=rounds[-1]["why"], policy=str(final))


def round_summary(entry: dict) -> dict:
  """One round of the log without its arrays: returns before/after the attack, decision, training curve."""
  attack, training = entry["attack"], entry["training"]
  return {"round": entry["round"], "policy": entry["policy"],
          "unattacked_return": attack["unattacked"]["mean_return"], "attacked_return": attack["attacked"]["mean_return"],
          "retained_fraction": attack["retained_fraction"], "decision": entry["decision"], "why": entry["why"],
          "trained_policy": None if training is None else training["policy"],
          "train_wall_clock_s": None if training is None else training["wall_clock_s"],
          "train_evaluations": None if training is None else training["evaluations"]}
