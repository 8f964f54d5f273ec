"""GPU seconds of the reproduction's units from the units already run: the queue's estimates.

A unit's search rate (env steps over search seconds) depends on its batch: an accelerator is idle below a
few thousand rollouts a generation, saturated above some ten thousand. So per robot and device kind the
measured search units (sweeps and compares, their batch = candidates a generation × M) are fitted with

    rate(batch) = top · batch / (batch + half)          (env steps per second)

(least squares in log-rate; one batch size measured: its rate at every batch). A unit still to run costs its
robot's median compile seconds plus its env steps at the rate of the batch it runs in: a lanes group's
(:func:`mjx_attack.reproduce.plan.lane_groups`) is the sum of its members'. :func:`leave_one_out` scores
the model on the measured units themselves, each predicted from the others.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np


@dataclasses.dataclass(frozen=True)
class MeasuredUnit:
  env: str
  device: str
  kind: str  # 'sweep' or 'compare'
  batch: int  # rollouts a generation (all lanes of its batch)
  env_steps: int  # of its whole batch
  search_s: float
  compile_s: float
  name: str


@dataclasses.dataclass(frozen=True)
class RateModel:
  """rate(batch) = top · batch / (batch + half); ``half`` 0: a constant rate."""

  top: float
  half: float
  compile_s: float
  units: int

  def rate(self, batch: int) -> float:
    return self.top * batch / (batch + self.half)

  def seconds(self, env_steps: float, batch: int) -> float:
    return self.compile_s + env_steps / self.rate(batch)


def measured_units(folders: list[Path]) -> list[MeasuredUnit]:
  """The search units (and lanes batches, once each) of ``folders`` (``<reproduction>/<env>/``)."""
  found, batches = [], set()
  for folder in folders:
    for path in sorted(folder.glob("*.json")):
      unit = json.loads(path.read_text())
      if unit.get("unit") not in ("sweep", "compare") or not unit.get("search_s"):
        continue
      lanes = unit.get("lanes")
      if lanes is not None:  # a lanes batch counts once, as itself
        if tuple(lanes["units"]) in batches:
          continue
        batches.add(tuple(lanes["units"]))
      found.append(_measured(folder.name, path.stem, unit, lanes))
  return found


def _measured(env: str, name: str, unit: dict, lanes: dict | None) -> MeasuredUnit:
  history = unit["history"]
  steps, generations = np.asarray(history["env_steps"]), np.asarray(history["generation"])
  own_steps = int(np.max(steps))
  per_generation = own_steps / int(generations[-1])  # env steps: candidates (every ε lane) × M × T
  horizon = _horizon(unit)
  batch = per_generation / horizon
  if lanes is not None:
    batch *= lanes["env_steps"] / own_steps
    return MeasuredUnit(env, unit["device"]["kind"], unit["unit"], round(batch), lanes["env_steps"], lanes["search_s"],
                        lanes["compile_s"], "+".join(lanes["units"]))
  return MeasuredUnit(env, unit["device"]["kind"], unit["unit"], round(batch), own_steps, unit["search_s"],
                      unit["compile_s"], name)


def _horizon(unit: dict) -> int:
  history = unit["history"]
  rollouts = np.max(np.asarray(history["rollouts"]))
  return max(1, round(np.max(np.asarray(history["env_steps"])) / rollouts))


def fit(units: list[MeasuredUnit]) -> RateModel:
  """The rate model of ``units`` (one robot, one device kind); ValueError for none."""
  if not units:
    raise ValueError("no measured search units to estimate from")
  batch = np.asarray([u.batch for u in units], np.float64)
  rate = np.asarray([u.env_steps / u.search_s for u in units], np.float64)
  compile_s = float(np.median([u.compile_s for u in units]))
  if len(set(batch)) < 2:
    return RateModel(float(np.median(rate)), 0.0, compile_s, len(units))
  best = None
  for half in np.geomspace(10.0, 1e6, 400):  # log-rate is linear in log(top) for a fixed half
    shape = batch / (batch + half)
    log_top = float(np.mean(np.log(rate) - np.log(shape)))
    error = float(np.sum((np.log(rate) - log_top - np.log(shape)) ** 2))
    if best is None or error < best[0]:
      best = (error, math.exp(log_top), float(half))
  return RateModel(best[1], best[2], compile_s, len(units))


def models(units: list[MeasuredUnit]) -> dict[tuple[str, str], RateModel]:
  """(robot, device kind) -> its rate model."""
  keys = sorted({(u.env, u.device) for u in units})
  return {key: fit([u for u in units if (u.env, u.device) == key]) for key in keys}


def pick_model(fitted: dict[tuple[str, str], RateModel], env: str, device: str | None) -> RateModel | None:
  """The model of ``env`` on ``device``, else on the device kind with the most units of that robot."""
  if device is not None and (env, device) in fitted:
    return fitted[(env, device)]
  own = [model for (robot, _), model in fitted.items() if robot == env]
  return max(own, key=lambda model: model.units) if own else None


def leave_one_out(units: list[MeasuredUnit]) -> list[tuple[str, float, float]]:
  """Each measured unit's (name, predicted, actual) search + compile seconds, the model fitted without it
  (only where its robot and device kind keep another unit)."""
  out = []
  for i, unit in enumerate(units):
    others = [u for j, u in enumerate(units) if j != i and (u.env, u.device) == (unit.env, unit.device)]
    if not others:
      continue
    predicted = fit(others).seconds(unit.env_steps, unit.batch)
    out.append((f"{unit.env}/{unit.name}", predicted, unit.search_s + unit.compile_s))
  return out
