"""One attack job, as a typed, nested spec: the victim, the search, the evaluator, the budget, the re-score.

    from mjx_attack.spec import attack_spec
    spec = attack_spec("ant", preset="cpu")                    # the robot's defaults at a preset's sizes
    spec = attack_spec("hopper", method="fd", epsilon=0.3, generations=20)

Every workflow (``python -m mjx_attack.run``, the audit, the reproduction, the
hardening) builds its jobs from an :class:`AttackSpec` and :mod:`mjx_attack.job`
runs them; a CLI only maps its flags onto these fields and turns the
``ValueError`` of a field into its flag's name (:mod:`mjx_attack.cli`). A spec
checks itself when it is made, so a job never starts from a bad one;
``result.json`` stores it (:meth:`AttackSpec.to_json`).

Presets are the sizes a spec starts from (each preset's ``attack`` of
:data:`mjx_attack.presets.PRESETS`): ``cpu`` (minutes on a 2-core CPU), ``paper``
(the paper's: NP per robot, M = 100, T = 1000, 1000 fresh rollouts) and ``auto``
(``cpu`` on a CPU backend, else ``paper``). Per-robot values (the paper's NP,
the shipped victim) come from the robot's record, :mod:`mjx_attack.robots`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from mjx_attack.compaction import Compaction, CompactionPolicy
from mjx_attack.presets import AUTO, PRESETS, resolve_preset
from mjx_attack.search import DEConfig, DERaceConfig, EvosaxConfig, FDConfig, RandomSearchConfig
from mjx_attack.search.methods import SEARCH_CONFIGS, config_from_json, config_name, config_to_json, method_config

SearchConfig = DEConfig | FDConfig | RandomSearchConfig | DERaceConfig | EvosaxConfig


def _positive_int(owner: str, name: str, value: Any, minimum: int = 1) -> None:
  if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
    raise ValueError(f"{owner}.{name} must be >= {minimum}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class VictimSpec:
  """The policy under attack, the robot it drives and the physics it is stepped in.

  Attributes:
    env: robot name (:func:`mjx_attack.envs.env_names`).
    policy: a shipped policy name or a checkpoint folder.
    physics: solver setting name ('brax', 'newton4', 'converged') or 'native'.
    impl: MJX implementation, 'jax' or 'warp'.
  """

  env: str
  policy: str
  physics: str
  impl: str = "jax"

  def __post_init__(self):
    from mjx_attack.envs import ENV_PHYSICS_NAMES
    from mjx_attack.physics import IMPLS

    for name in ("env", "policy"):
      if not isinstance(getattr(self, name), str) or not getattr(self, name):
        raise ValueError(f"VictimSpec.{name} must be a non-empty string, got {getattr(self, name)!r}")
    if self.physics not in ENV_PHYSICS_NAMES:
      raise ValueError(f"VictimSpec.physics: unknown physics setting {self.physics!r}; choose one of "
                       f"{', '.join(ENV_PHYSICS_NAMES)}")
    if self.impl not in IMPLS:
      raise ValueError(f"VictimSpec.impl: unknown implementation {self.impl!r}; choose one of {', '.join(IMPLS)}")


@dataclasses.dataclass(frozen=True)
class EvaluatorSpec:
  """How candidates are scored.

  Attributes:
    rollouts: M, rollouts per candidate.
    horizon: T, steps per rollout.
    rollout_chunk: at most this many rollouts stepped at once (None: all of a generation).
    compaction: skip fallen robots' physics (None: off).
    compaction_threshold: with ``compaction``, compact a chunk only while the last generation's
      living-step fraction is at or below this (None: always).
  """

  rollouts: int
  horizon: int
  rollout_chunk: int | None = None
  compaction: Compaction | None = None
  compaction_threshold: float | None = None

  def __post_init__(self):
    _positive_int("EvaluatorSpec", "rollouts", self.rollouts)
    _positive_int("EvaluatorSpec", "horizon", self.horizon)
    if self.rollout_chunk is not None:
      _positive_int("EvaluatorSpec", "rollout_chunk", self.rollout_chunk)
    if self.compaction_threshold is not None:
      if self.compaction is None:
        raise ValueError("EvaluatorSpec.compaction_threshold applies with compaction only")
      CompactionPolicy(self.compaction, self.compaction_threshold)  # checks the threshold

  @property
  def compaction_setting(self) -> Compaction | CompactionPolicy | None:
    """None (off), a :class:`Compaction` (always) or a :class:`CompactionPolicy` (automatic)."""
    if self.compaction is None or self.compaction_threshold is None:
      return self.compaction
    return CompactionPolicy(self.compaction, self.compaction_threshold)


@dataclasses.dataclass(frozen=True)
class VideoSpec:
  """The attack video: ``horizon`` env steps from the reset key ``seed`` (δ = 0 beside the attack)."""

  horizon: int = 300
  seed: int = 0

  def __post_init__(self):
    _positive_int("VideoSpec", "horizon", self.horizon)
    _positive_int("VideoSpec", "seed", self.seed, minimum=0)


@dataclasses.dataclass(frozen=True)
class AttackSpec:
  """One attack job.

  Attributes:
    victim: what is attacked (:class:`VictimSpec`).
    search: the search method's config (each holds ε): :class:`~mjx_attack.search.DEConfig`,
      :class:`~mjx_attack.search.FDConfig`, :class:`~mjx_attack.search.RandomSearchConfig`,
      :class:`~mjx_attack.search.DERaceConfig` or :class:`~mjx_attack.search.EvosaxConfig`
      (:mod:`mjx_attack.search.methods`).
    evaluator: M, T and how they are stepped (:class:`EvaluatorSpec`).
    generations / seconds: the budget (at least one; seconds count search time after compilation).
    chunk: generations per jitted call (progress and checkpoint granularity).
    rescore_rollouts: fresh rollouts the best δ and δ = 0 are re-scored on.
    seed: the search's PRNG seed.
    video: the video to make (None: none).
    preset: the preset the sizes came from, for the record (None: not from one).
  """

  victim: VictimSpec
  search: SearchConfig
  evaluator: EvaluatorSpec
  generations: int | None = None
  seconds: float | None = None
  chunk: int = 2
  rescore_rollouts: int = 64
  seed: int = 0
  video: VideoSpec | None = None
  preset: str | None = None

  def __post_init__(self):
    if type(self.search) not in SEARCH_CONFIGS:
      raise ValueError(f"AttackSpec.search must be one of {', '.join(c.__name__ for c in SEARCH_CONFIGS)}, got "
                       f"{type(self.search).__name__}")
    if self.generations is None and self.seconds is None:
      raise ValueError("AttackSpec needs a budget: generations, seconds or both")
    if self.generations is not None:
      _positive_int("AttackSpec", "generations", self.generations)
    if self.seconds is not None and not (isinstance(self.seconds, (int, float)) and math.isfinite(self.seconds)
                                         and self.seconds > 0):
      raise ValueError(f"AttackSpec.seconds must be > 0, got {self.seconds!r}")
    _positive_int("AttackSpec", "chunk", self.chunk)
    _positive_int("AttackSpec", "rescore_rollouts", self.rescore_rollouts)
    _positive_int("AttackSpec", "seed", self.seed, minimum=0)

  @property
  def method(self) -> str:
    """'de', 'fd', 'random', 'de-race' or 'evosax:<strategy>'."""
    return config_name(self.search)

  @property
  def epsilon(self) -> float:
    return float(self.search.epsilon)

  def to_json(self) -> dict:
    """The spec as nested JSON (``search`` gains its ``method``); :func:`from_json` reads it back."""
    data = dataclasses.asdict(self)
    data["search"] = config_to_json(self.search)
    return data

  def search_identity(self) -> dict:
    """What a checkpoint belongs to: every field that shapes the search's trajectory.

    The budget, the re-score, the video and the preset may change between a run and its resume. So may
    ``chunk``, except under automatic compaction, which picks its evaluator per chunk.
    """
    data = self.to_json()
    for name in ("generations", "seconds", "rescore_rollouts", "video", "preset"):
      data.pop(name)
    if self.evaluator.compaction_threshold is None:
      data.pop("chunk")
    return data


def from_json(data: dict) -> AttackSpec:
  """The :class:`AttackSpec` of :meth:`AttackSpec.to_json`'s dict."""
  evaluator = dict(data["evaluator"])
  if evaluator.get("compaction") is not None:
    evaluator["compaction"] = Compaction(**evaluator["compaction"])
  return AttackSpec(victim=VictimSpec(**data["victim"]), search=config_from_json(data["search"]),
                    evaluator=EvaluatorSpec(**evaluator),
                    video=VideoSpec(**data["video"]) if data.get("video") is not None else None,
                    **{name: data[name] for name in ("generations", "seconds", "chunk", "rescore_rollouts", "seed",
                                                     "preset")})


def attack_spec(env: str = "ant", *, policy: str | None = None, physics: str | None = None, impl: str | None = None,
                method: str = "de", epsilon: float = 0.5, preset: str = AUTO, population: int | None = None,
                rollouts: int | None = None, horizon: int | None = None, generations: int | None = None,
                seconds: float | None = None, chunk: int | None = None, rescore_rollouts: int | None = None,
                seed: int = 0, search: dict | None = None, evaluator: dict | None = None,
                video: VideoSpec | None = None) -> AttackSpec:
  """An :class:`AttackSpec` from a robot's defaults and a preset's sizes, any size given replacing the preset's.

  Args:
    env: the robot.
    policy: a shipped name or checkpoint folder (default: the robot's shipped victim).
    physics: the solver setting (default: the policy's training physics).
    impl: 'jax' or 'warp' (default: Warp on a CUDA GPU with warp-lang installed, else JAX).
    method, epsilon: the search and its ‖δ‖∞ bound.
    preset: 'cpu', 'paper' or 'auto'; the sizes not given come from it.
    population, rollouts, horizon, generations, seconds, chunk, rescore_rollouts, seed: as
      :class:`AttackSpec` (population: DE's NP; random search scores 2·NP a generation).
      Without ``generations`` the preset's apply unless ``seconds`` is given. Without
      ``rescore_rollouts`` the preset's apply, or M when ``rollouts`` is given.
    search: the method's other constants by name (:func:`~mjx_attack.search.methods.method_config`'s options).
    evaluator: :class:`EvaluatorSpec`'s other fields (rollout_chunk, compaction, compaction_threshold).
    video: the video, or None.

  Raises:
    ValueError: one line naming the field that is wrong.
  """
  from mjx_attack.physics import resolve_impl
  from mjx_attack.policies import policy_argument, policy_physics
  from mjx_attack.robots import shipped_policy

  preset = resolve_preset(preset)
  sizes = PRESETS[preset].attack
  policy = policy_argument(policy if policy is not None else shipped_policy(env))
  if population is None:
    population = sizes.for_robot(env).population
  if generations is None and seconds is None:
    generations = sizes.generations
  if rescore_rollouts is None:
    rescore_rollouts = sizes.rescore_rollouts if rollouts is None else rollouts
  if method == "random" and isinstance(population, int) and population < 1:  # DE checks its own NP
    raise ValueError(f"population must be >= 1, got {population}")
  return AttackSpec(
      victim=VictimSpec(env, policy, physics if physics is not None else policy_physics(policy), resolve_impl(impl)),
      search=method_config(method, epsilon, population, search),
      evaluator=EvaluatorSpec(rollouts if rollouts is not None else sizes.rollouts,
                              horizon if horizon is not None else sizes.horizon, **(evaluator or {})),
      generations=generations, seconds=seconds, chunk=chunk if chunk is not None else sizes.chunk,
      rescore_rollouts=rescore_rollouts, seed=seed, video=video, preset=preset)
