"""The paper's three black-box searches behind one pure ``init / ask / tell`` interface.

Nothing here knows the problem: a method sees candidates and fitness values, and
:func:`run_search` sees an objective ``(key, candidates [B, D]) -> fitness [B]``
(or an object with ``mean_return``), with its sizes on the objective itself
(see :mod:`mjx_attack.search.driver`). No module of this package imports an
env, the evaluator or brax.
"""

from mjx_attack.search.base import BestSoFar, SearchMethod, sanitize_fitness
from mjx_attack.search.de import PAPER_POPULATION_SIZE, DEConfig, DEState, make_de
from mjx_attack.search.driver import (Budget, Objective, ObjectiveChoice, SearchResult, lane_history, make_chunk,
                                     objective_sizes, run_search)
from mjx_attack.search.fd import FDConfig, FDState, make_fd
from mjx_attack.search.lanes import LanesState, make_lanes
from mjx_attack.search.random_search import RandomSearchConfig, RandomSearchState, make_random_search
from mjx_attack.search.sweep import SweepState, make_sweep

METHODS = ("random", "de", "fd")


def make_method(name: str, dimension: int, epsilon: float, *, population_size: int = 120,
                batch_size: int | None = None, fd_step: float = 0.05, fd_learning_rate: float = 0.05) -> SearchMethod:
  """Builds a method by name with the paper's defaults.

  ``batch_size`` for random search defaults to 2·NP, the candidates one DE
  generation scores, so the methods advance at the same cost per generation.
  """
  if name == "de":
    return make_de(dimension, DEConfig(epsilon, population_size))
  if name == "random":
    return make_random_search(dimension, RandomSearchConfig(epsilon, batch_size or 2 * population_size))
  if name == "fd":
    return make_fd(dimension, FDConfig(epsilon, fd_step, fd_learning_rate))
  raise ValueError(f"unknown method {name!r}; choose one of {', '.join(METHODS)}")


__all__ = [
    "METHODS", "PAPER_POPULATION_SIZE", "BestSoFar", "Budget", "LanesState", "lane_history", "make_lanes", "DEConfig", "DEState", "FDConfig", "FDState",
    "Objective", "ObjectiveChoice", "RandomSearchConfig", "RandomSearchState", "SearchMethod", "SearchResult", "make_chunk", "make_de",
    "make_fd", "make_method", "make_random_search", "make_sweep", "objective_sizes", "run_search", "sanitize_fitness",
    "SweepState",
]
