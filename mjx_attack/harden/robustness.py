"""Evaluation that cannot flatter a defense: a fresh attack on every policy, scored on fresh rollouts.

For each policy (the original one and every hardened one):

1. **Fresh attack.** DE at every ε of the sweep (0.1, …, 0.5) as lanes of one
   search, from a key no training round used (its own stream), the same key
   for every policy: the same attack on the original and the hardened ones.
2. **Re-score** on rollouts none of the searches saw: δ = 0 (return and speed,
   the price of robustness), the policy's own best δ at each ε, and the
   original policy's best δ at each ε transferred to it.
3. **Converged physics**: unattacked quality in MuJoCo C with the converged
   solve (:func:`mjx_attack.quality.score_in_mujoco`), where a gait that leans
   on MJX's unconverged constraint solve falls.

Each step of each policy is a unit of work whose result is kept in the work
folder; a call with an unfinished folder continues (a paused search from its
checkpoint), so the paper-sized attack runs in pieces of GPU time.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Mapping
from pathlib import Path

import jax
import numpy as np

from mjx_attack import job, provenance, quality
from mjx_attack.experiments.sizes import EPSILONS
from mjx_attack.harden.attacks import attack_sweep, load_victim, rescore, retained_fraction
from mjx_attack.harden.pacing import Pacer
from mjx_attack.perturb import validate_epsilon
from mjx_attack.physics import DEFAULT_PHYSICS, resolve_impl
from mjx_attack.policies import resolve_policy_path
from mjx_attack.presets import AttackSizes, harden_sizes

EVAL_STREAM = 0xE7A1  # the fresh attack's key: fold_in(PRNGKey(seed), EVAL_STREAM)
EVAL_RESCORE_STREAM = 0xE7A2  # the fresh re-score rollouts
CONFIG_FILE = "evaluation.json"
SWEEP_FIELDS = ("best_delta", "in_search_fitness", "history", "compile_s", "search_s")  # kept in sweep.json


@dataclasses.dataclass(frozen=True)
class RobustnessConfig:
  """Sizes and goal of the evaluation.

  Attributes:
    attack: the fresh DE attack (NP resolved, M, T, generations) and the re-score's rollouts.
    epsilons: the attack strengths, one search lane each (default: the experiments' sweep,
      :data:`mjx_attack.experiments.sizes.EPSILONS`).
    rollout_chunk: at most this many rollouts stepped at once in the attack and the re-score (device
      memory; None: all).
    seed: the evaluation's seed (its streams are apart from every training stream).
    goal_epsilon / goal_retained / goal_max_return_drop: the goal: at ε the
      hardened policy keeps ≥ ``goal_retained`` of its unattacked return under
      the fresh attack, and its unattacked return is at most
      ``goal_max_return_drop`` below the original's.
    mujoco_episodes / mujoco_horizon / mujoco_workers: the MuJoCo C scoring
      under converged physics (0 episodes skips it).
    physics: the MJX physics of attack and re-score (the policies' training physics).
  """

  attack: AttackSizes
  epsilons: tuple[float, ...] = EPSILONS
  rollout_chunk: int | None = None
  seed: int = 2027
  goal_epsilon: float = 0.3
  goal_retained: float = 0.8
  goal_max_return_drop: float = 0.10
  mujoco_episodes: int = 100
  mujoco_horizon: int = 1000
  mujoco_workers: int = 1
  physics: str = DEFAULT_PHYSICS

  def __post_init__(self):
    if self.attack.population is None:
      raise ValueError("RobustnessConfig.attack needs a resolved population (AttackSizes.for_robot)")
    if self.rollout_chunk is not None and (not isinstance(self.rollout_chunk, int) or self.rollout_chunk < 1):
      raise ValueError(f"rollout_chunk must be an integer >= 1 or None, got {self.rollout_chunk!r}")
    epsilons = tuple(validate_epsilon(e) for e in self.epsilons)
    if not epsilons or any(e <= 0 for e in epsilons):
      raise ValueError(f"epsilons must be one or more numbers > 0, got {self.epsilons!r}")
    if validate_epsilon(self.goal_epsilon) not in epsilons:
      raise ValueError(f"goal_epsilon {self.goal_epsilon} must be one of the epsilons {epsilons}")
    if self.mujoco_episodes < 0 or self.mujoco_horizon < 1 or self.mujoco_workers < 1:
      raise ValueError("mujoco_episodes must be >= 0, mujoco_horizon and mujoco_workers >= 1")

  def to_json(self) -> dict:
    return provenance.to_jsonable(dataclasses.asdict(self))


def robustness_preset(name: str, env_name: str) -> RobustnessConfig:
  """The evaluation of preset ``name`` for robot ``env_name`` (:data:`mjx_attack.presets.PRESETS`' ``harden``):
  'paper': the paper's DE at full size (its NP, M = 100, T = 1000, 30 generations, 1000 fresh rollouts; a
  GPU); 'cpu': toy sizes that run the whole path."""
  sizes = harden_sizes(name, env_name)
  return RobustnessConfig(sizes.evaluation, mujoco_episodes=sizes.mujoco_episodes,
                          mujoco_horizon=sizes.mujoco_horizon, mujoco_workers=sizes.mujoco_workers)


def _check_work_dir(work_dir: Path, identity: dict) -> None:
  path = work_dir / CONFIG_FILE
  if path.is_file():
    saved = json.loads(path.read_text())
    if {k: saved.get(k) for k in identity} != identity:
      raise ValueError(f"{work_dir} holds an evaluation with another config or policies; use a new folder")
  else:
    work_dir.mkdir(parents=True, exist_ok=True)
    provenance.write_json(path, identity)


def evaluate_robustness(env_name: str, policies: Mapping[str, str | Path], config: RobustnessConfig,
                        work_dir: Path, *, reference: str = "original", pacer: Pacer | None = None,
                        log: Callable[[str], None] = lambda line: None) -> dict:
  """Attacks, re-scores and MuJoCo-scores every policy; returns the robustness result.

  Args:
    env_name: the robot.
    policies: label -> policy (shipped name or checkpoint folder); ``reference``
      is the original policy, the others are compared with it.
    config: sizes and goal.
    work_dir: where each unit's result (and a paused search's checkpoint) is kept.
    pacer: decides which units this call may start (default: all).
    log: progress lines.

  Returns:
    ``{"status": "paused", ...}`` if the pacer ended the call first (call again
    with the same arguments), else the result (see :func:`assemble`).
  """
  if reference not in policies:
    raise ValueError(f"the reference policy {reference!r} must be one of the policies {list(policies)}")
  policies = {label: str(path) for label, path in policies.items()}
  impl = resolve_impl(None)  # the platform's: a resume on the other implementation is refused
  _check_work_dir(work_dir, {"env": env_name, "policies": policies, "reference": reference,
                             "config": config.to_json(), "impl": impl})
  pacer = pacer or Pacer()
  order = [reference] + [label for label in policies if label != reference]
  units = _units(env_name, policies, config, work_dir, reference, impl, pacer)
  for kind, unit in units.items():
    for label in order:
      path = work_dir / label / f"{kind}.json"
      if path.is_file():
        continue
      if not pacer.may_start(kind):
        return {"status": "paused", "next": f"{kind} {label}"}
      with pacer.unit(kind):
        result = unit(label)
      if result is None:
        return {"status": "paused", "next": f"{kind} {label} (search checkpointed)"}
      path.parent.mkdir(parents=True, exist_ok=True)
      provenance.write_json(path, {**result, **provenance.provenance()})
      log(f"[robustness] {kind} {label} done")

  parts = {label: {kind: _read(work_dir / label / f"{kind}.json") for kind in ("sweep", "rescore", "mujoco")}
           for label in order}
  metadata = {label: _metadata(policies[label]) for label in order}
  return assemble(env_name, policies, parts, metadata, config, reference)


def _units(env_name: str, policies: Mapping[str, str], config: RobustnessConfig, work_dir: Path, reference: str,
           impl: str, pacer: Pacer) -> dict[str, Callable[[str], dict | None]]:
  """The evaluation's units in order, by kind: each takes a policy's label and returns its result (None: the
  search paused, checkpointed)."""
  attack_key = jax.random.fold_in(jax.random.PRNGKey(config.seed), EVAL_STREAM)
  rescore_key = jax.random.fold_in(jax.random.PRNGKey(config.seed), EVAL_RESCORE_STREAM)
  victims: dict[str, job.Victim] = {}

  def victim(label: str) -> job.Victim:
    if label not in victims:
      victims[label] = load_victim(env_name, policies[label], config.physics, impl)
    return victims[label]

  def sweep(label):
    outcome = attack_sweep(attack_key, victim(label), config.epsilons, config.attack,
                           checkpoint_dir=work_dir / label / "checkpoint", identity={"seed": config.seed},
                           rollout_chunk=config.rollout_chunk, should_stop=pacer.search_should_stop())
    if not outcome.finished:
      return None
    return {"complete": True, **{name: getattr(outcome, name) for name in SWEEP_FIELDS}}

  def rescored(label):
    own = np.asarray(_read(work_dir / label / "sweep.json")["best_delta"])
    transferred = np.asarray(_read(work_dir / reference / "sweep.json")["best_delta"])
    target = victim(label)
    deltas = np.concatenate([np.zeros((1, target.env.action_size)), own, transferred])
    summaries, timing = rescore(target, deltas, num_rollouts=config.attack.rescore_rollouts,
                                horizon=config.attack.horizon, key=rescore_key, rollout_chunk=config.rollout_chunk)
    count = len(config.epsilons)
    return {"unattacked": summaries[0], "attacked": summaries[1:1 + count], "transferred": summaries[1 + count:],
            **timing}

  def mujoco(label):
    if config.mujoco_episodes == 0:
      return {"skipped": True}
    return quality.score_in_mujoco(env_name, str(resolve_policy_path(policies[label])), "converged",
                                   episodes=config.mujoco_episodes, horizon=config.mujoco_horizon,
                                   workers=config.mujoco_workers)

  return {"sweep": sweep, "rescore": rescored, "mujoco": mujoco}


def _read(path: Path) -> dict:
  return json.loads(path.read_text())


def _metadata(policy: str) -> dict:
  path = resolve_policy_path(policy) / "metadata.json"
  return json.loads(path.read_text()) if path.is_file() else {}


def assemble(env_name: str, policies: Mapping[str, str], parts: Mapping[str, dict], metadata: Mapping[str, dict],
             config: RobustnessConfig, reference: str) -> dict:
  """The robustness result from each policy's units.

  Args:
    parts: label -> {"sweep": the sweep.json of :data:`SWEEP_FIELDS`, "rescore": {unattacked, attacked [K], transferred [K]},
      "mujoco": score_in_mujoco's dict}.
    metadata: label -> the policy's metadata.json (its defense and training curve are kept).

  Returns:
    A JSON-able dict: per policy the unattacked score, the fresh attack and the
    transferred δ at each ε (each with ``retained_fraction``), the price of
    robustness against the reference, the MuJoCo C converged score, and the goal verdict.
  """
  epsilons = [float(e) for e in config.epsilons]
  reference_unattacked = parts[reference]["rescore"]["unattacked"]
  results = {}
  for label, part in parts.items():
    unattacked = part["rescore"]["unattacked"]

    def per_epsilon(summaries, in_search=None):  # called in this iteration only, so the loop's names are current
      out = {}
      for k, (eps, s) in enumerate(zip(epsilons, summaries)):
        entry = {**s, "retained_fraction": retained_fraction(_num(s["mean_return"]), _num(unattacked["mean_return"]))}  # noqa: B023
        if in_search is not None:
          entry["in_search_fitness"] = in_search[k]
          entry["best_delta"] = part["sweep"]["best_delta"][k]  # noqa: B023
        out[f"{eps:g}"] = entry
      return out

    results[label] = {
        "path": policies[label],
        "defense": metadata[label].get("defense"),
        "adversarial": metadata[label].get("adversarial"),
        "training_evaluations": metadata[label].get("evaluations", []),
        "unattacked": unattacked,
        "attacked": per_epsilon(part["rescore"]["attacked"], part["sweep"]["in_search_fitness"]),
        "transferred_from_reference": per_epsilon(part["rescore"]["transferred"]),
        "price_of_robustness": _price(unattacked, reference_unattacked),
        "mujoco_c_converged": part["mujoco"],
        "search": {k: part["sweep"][k] for k in ("history", "compile_s", "search_s")},
    }
    results[label]["goal"] = _goal(results[label], config)
  return {
      "env": env_name,
      "epsilons": epsilons,
      "reference": reference,
      "config": config.to_json(),
      "streams": {"attack": EVAL_STREAM, "rescore": EVAL_RESCORE_STREAM},
      "protocol": ("a fresh DE attack (its own key, the same for every policy) at every ε as lanes of one search; "
                   "every δ re-scored on fresh rollouts with common random numbers; the reference's best δ "
                   "transferred; unattacked quality also in MuJoCo C under converged physics"),
      "policies": results,
      **provenance.provenance(),
  }


def _num(value) -> float:
  return float("nan") if value is None else float(value)


def _price(unattacked: dict, reference: dict) -> dict:
  """Unattacked return and speed against the reference policy's (the price of robustness)."""
  def drop(key):
    ours, theirs = _num(unattacked[key]), _num(reference[key])
    return None if not theirs > 0 else float(1 - ours / theirs)
  return {"return_drop_fraction": drop("mean_return"), "speed_drop_fraction": drop("mean_forward_speed_m_per_s"),
          "reference_return": reference["mean_return"],
          "reference_speed_m_per_s": reference["mean_forward_speed_m_per_s"]}


def _goal(result: dict, config: RobustnessConfig) -> dict:
  retained = result["attacked"][f"{config.goal_epsilon:g}"]["retained_fraction"]
  drop = result["price_of_robustness"]["return_drop_fraction"]
  return {
      "epsilon": config.goal_epsilon,
      "retained_fraction": retained,
      "required_retained": config.goal_retained,
      "return_drop_fraction": drop,
      "allowed_return_drop": config.goal_max_return_drop,
      "met": bool(retained is not None and retained >= config.goal_retained and drop is not None
                  and drop <= config.goal_max_return_drop),
  }
