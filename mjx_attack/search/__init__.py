"""Black-box searches behind one pure ``init / ask / tell`` interface: the paper's three (random, DE, FD),
racing DE (``de-race``) and evosax's strategies (``evosax:<strategy>``), built by name in one place
(:mod:`mjx_attack.search.methods`).

Nothing here knows the problem: a method sees candidates and fitness values, and
:func:`run_search` sees an objective ``(key, candidates [B, D]) -> fitness [B]``
(or an object with ``mean_return``), with its sizes on the objective itself
(see :mod:`mjx_attack.search.objective`). No module of this package imports an
env, the evaluator or brax.
"""

from mjx_attack.search.base import BestSoFar, SearchMethod, sanitize_fitness
from mjx_attack.search.de import DEConfig, DEState, make_de
from mjx_attack.search.de_race import DERaceConfig, make_de_race
from mjx_attack.search.budget import Budget
from mjx_attack.search.driver import initial_state, make_chunk, run_search
from mjx_attack.search.evosax_method import EvosaxConfig, make_evosax
from mjx_attack.search.fd import FDConfig, FDState, make_fd
from mjx_attack.search.history import SearchResult, lane_history
from mjx_attack.search.lanes import LanesState, make_lanes
from mjx_attack.search.methods import (METHODS, build_method, config_from_json, config_name, config_to_json,
                                      make_method, method_config, method_options)
from mjx_attack.search.objective import Objective, ObjectiveChoice, objective_sizes
from mjx_attack.search.random_search import RandomSearchConfig, RandomSearchState, make_random_search
from mjx_attack.search.sweep import SweepState, make_sweep

__all__ = [
    "BestSoFar", "Budget", "DEConfig", "DERaceConfig", "DEState", "EvosaxConfig", "FDConfig", "FDState",
    "LanesState", "METHODS", "Objective", "ObjectiveChoice", "RandomSearchConfig", "RandomSearchState",
    "SearchMethod", "SearchResult", "SweepState", "build_method", "config_from_json", "config_name",
    "config_to_json", "initial_state", "lane_history", "make_chunk", "make_de", "make_de_race", "make_evosax",
    "make_fd", "make_lanes", "make_method", "make_random_search", "make_sweep", "method_config", "method_options",
    "objective_sizes", "run_search", "sanitize_fitness",
]
