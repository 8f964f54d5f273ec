"""GPU seconds of the reproduction's units from the units already run: the queue's estimates.

A unit's search rate (env steps over search seconds) depends on its batch: an accelerator is idle below a
few thousand rollouts a generation, saturated above some ten thousand. So per robot and device kind the
measured search units (sweeps and compares, their batch = candidates a generation × M) are fitted with

    rate(batch) = top · batch / (batch + half)          (env steps per second)

(least squares in log-rate; one batch size measured: its rate at every batch). A unit still to run costs its
robot's median compile seconds plus its env steps at the rate of the batch it runs in: a lanes group's
(:func:`mjx_attack.reproduce.plan.lane_groups`) is the sum of its members'. :func:`leave_one_out` scores
the model on the measured units themselves, each predicted from the others.

On a machine whose kernel cache is empty, MuJoCo Warp builds its CUDA kernels at the first *execution* of a
jitted generation, not at XLA's compile: those seconds land in a unit's search seconds, in the first chunk
a call runs (a unit's first, or the one a resume in a fresh call starts with). :func:`launch_excess`
separates them, so a rate is the steady one and the launch a cost of its own (:func:`launch_estimate`).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import NamedTuple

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
  launch_s: float = 0.0  # first-launch seconds inside search_s (:func:`launch_excess`)
  launches: int = 0  # chunks that paid one


@dataclasses.dataclass(frozen=True)
class RateModel:
  """rate(batch) = top · batch / (batch + half); ``half`` 0: a constant rate. ``launch_s``: the median
  first-launch seconds of its units that paid one (0 where none did), the cost a fresh machine pays once."""

  top: float
  half: float
  compile_s: float
  units: int
  launch_s: float = 0.0

  def rate(self, batch: int) -> float:
    return self.top * batch / (batch + self.half)

  def seconds(self, env_steps: float, batch: int) -> float:
    """The steady cost of a unit: its compile and its env steps at the rate of its batch (no launch)."""
    return self.compile_s + env_steps / self.rate(batch)


class Prediction(NamedTuple):
  """A unit's leave-one-out check: ``predicted`` is the steady cost of the model fitted without it plus,
  if it paid first launches, that many of ``launch_s`` (from ``launch_from``); ``actual`` search + compile."""

  name: str
  predicted: float
  actual: float
  launch_s: float
  launch_from: str


def measured_units(folders: list[Path]) -> list[MeasuredUnit]:
  """The search units (and lanes batches, once each) of ``folders`` (``<reproduction>/<env>/``). A lanes
  batch's first launch is read from the history of its lane found first (its elapsed_s is the batch's, up
  to that lane's last generation): where that lane ran too few generations to tell, its launch is 0."""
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
  launch_s, launches = launch_excess(history.get("elapsed_s", ()))
  if lanes is not None:  # its elapsed_s is the batch's, up to this lane's last generation: the batch's launch
    batch *= lanes["env_steps"] / own_steps
    return MeasuredUnit(env, unit["device"]["kind"], unit["unit"], round(batch), lanes["env_steps"], lanes["search_s"],
                        lanes["compile_s"], "+".join(lanes["units"]), launch_s, launches)
  return MeasuredUnit(env, unit["device"]["kind"], unit["unit"], round(batch), own_steps, unit["search_s"],
                      unit["compile_s"], name, launch_s, launches)


def launch_excess(elapsed_s) -> tuple[float, int]:
  """(first-launch seconds, chunks that paid one) in a search's ``history.elapsed_s``.

  The driver times chunks of generations and interpolates inside one, so a chunk is a run of generations of
  equal duration. ``steady`` is the median generation duration after the first chunk; with fewer than 2
  generations there (a unit of < 3 one-generation chunks, or of one chunk) nothing is separated: (0, 0).
  A chunk pays a launch when it took more than its generations at ``steady`` by over half a full chunk's
  steady seconds (its longest chunk's generations × ``steady``): for one-generation chunks, a generation
  over 1.5 × ``steady``. Its excess over ``steady`` is the launch. A last, shorter chunk's fixed overhead and
  the chunk-to-chunk spread of a steady search stay well below that threshold.
  """
  durations = np.diff(np.concatenate([[0.0], np.asarray(elapsed_s, np.float64)]))
  chunks, start = [], 0  # (first generation, generations)
  for i in range(1, len(durations) + 1):
    if i == len(durations) or not math.isclose(durations[i], durations[start], rel_tol=1e-6):
      chunks.append((start, i - start))
      start = i
  after = durations[chunks[0][1]:] if chunks else durations
  if len(after) < 2:
    return 0.0, 0
  steady = float(np.median(after))
  threshold = 0.5 * max(count for _, count in chunks) * steady
  excesses = [float(np.sum(durations[first:first + count])) - count * steady for first, count in chunks]
  paid = [excess for excess in excesses if excess > threshold]
  return float(sum(paid)), len(paid)


def _horizon(unit: dict) -> int:
  history = unit["history"]
  rollouts = np.max(np.asarray(history["rollouts"]))
  return max(1, round(np.max(np.asarray(history["env_steps"])) / rollouts))


def fit(units: list[MeasuredUnit]) -> RateModel:
  """The rate model of ``units`` (one robot, one device kind); ValueError for none."""
  if not units:
    raise ValueError("no measured search units to estimate from")
  batch = np.asarray([u.batch for u in units], np.float64)
  rate = np.asarray([u.env_steps / (u.search_s - u.launch_s) for u in units], np.float64)
  compile_s = float(np.median([u.compile_s for u in units]))
  launch_s = _median_launch(units)
  if len(set(batch)) < 2:
    return RateModel(float(np.median(rate)), 0.0, compile_s, len(units), launch_s)
  best = None
  for half in np.geomspace(10.0, 1e6, 400):  # log-rate is linear in log(top) for a fixed half
    shape = batch / (batch + half)
    log_top = float(np.mean(np.log(rate) - np.log(shape)))
    error = float(np.sum((np.log(rate) - log_top - np.log(shape)) ** 2))
    if best is None or error < best[0]:
      best = (error, math.exp(log_top), float(half))
  return RateModel(best[1], best[2], compile_s, len(units), launch_s)


def _median_launch(units: list[MeasuredUnit]) -> float:
  """The median seconds of one launch over ``units`` that paid any (0 if none did)."""
  paid = [u.launch_s / u.launches for u in units if u.launches]
  return float(np.median(paid)) if paid else 0.0


def launch_estimate(units: list[MeasuredUnit], env: str, device: str) -> tuple[float, str]:
  """(seconds of one first launch of ``env`` on ``device``, where they come from): the median over the units
  of that robot and device kind that paid one; where none did, over the other robots' on that device kind;
  then over that robot's on other device kinds; (0, 'none measured') where no unit paid one."""
  for label, chosen in (("measured", lambda u: (u.env, u.device) == (env, device)),
                        ("other robots, same device kind", lambda u: u.device == device),
                        ("same robot, other device kinds", lambda u: u.env == env)):
    seconds = _median_launch([u for u in units if chosen(u)])
    if seconds:
      return seconds, label
  return 0.0, "none measured"


def models(units: list[MeasuredUnit]) -> dict[tuple[str, str], RateModel]:
  """(robot, device kind) -> its rate model."""
  keys = sorted({(u.env, u.device) for u in units})
  return {key: fit([u for u in units if (u.env, u.device) == key]) for key in keys}


def pick_key(fitted: dict[tuple[str, str], RateModel], env: str, device: str | None) -> tuple[str, str] | None:
  """The (robot, device kind) of ``env`` on ``device``, else on the device kind with the most units of it."""
  if device is not None and (env, device) in fitted:
    return env, device
  own = [key for key in fitted if key[0] == env]
  return max(own, key=lambda key: fitted[key].units) if own else None


def pick_model(fitted: dict[tuple[str, str], RateModel], env: str, device: str | None) -> RateModel | None:
  """The model of ``env`` on ``device``, else on the device kind with the most units of that robot."""
  key = pick_key(fitted, env, device)
  return None if key is None else fitted[key]


def leave_one_out(units: list[MeasuredUnit]) -> list[Prediction]:
  """Each measured unit predicted from the others (only where its robot and device kind keep another unit):
  the steady cost of the model fitted without it, plus, for a unit that paid first launches, as many of
  :func:`launch_estimate` over the other units; its actual search + compile seconds."""
  out = []
  for i, unit in enumerate(units):
    rest = [u for j, u in enumerate(units) if j != i]
    others = [u for u in rest if (u.env, u.device) == (unit.env, unit.device)]
    if not others:
      continue
    launch_s, launch_from = launch_estimate(rest, unit.env, unit.device) if unit.launches else (0.0, "")
    predicted = fit(others).seconds(unit.env_steps, unit.batch) + unit.launches * launch_s
    out.append(Prediction(f"{unit.env}/{unit.name}", predicted, unit.search_s + unit.compile_s, launch_s,
                          launch_from))
  return out
