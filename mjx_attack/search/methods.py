"""The one place that turns a method name and its options into a config, and a config into a method.

    config = method_config("de", epsilon=0.5, population=120, options={"crossover_rate": 0.9})
    method = build_method(config, dimension=8)                # a SearchMethod
    method_config("evosax:CMA_ES", 0.5, 120, {"std_init": 0.3})
    method_config("de-race", 0.5, 120, {"error_rate": 0.01})

A config is a frozen dataclass that holds ε and every constant of its method
(:class:`~mjx_attack.search.DEConfig`, :class:`~mjx_attack.search.FDConfig`,
:class:`~mjx_attack.search.RandomSearchConfig`,
:class:`~mjx_attack.search.de_race.DERaceConfig`,
:class:`~mjx_attack.search.evosax_method.EvosaxConfig`). A new method plugs in
here once: its config class, its name and its factory in :data:`_REGISTRY`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

from mjx_attack.search.base import SearchMethod
from mjx_attack.search.de import BASES, DEConfig, make_de
from mjx_attack.search.de_race import DERaceConfig, make_de_race
from mjx_attack.search.evosax_method import EVOSAX_PREFIX, EvosaxConfig, make_evosax
from mjx_attack.search.fd import FDConfig, make_fd
from mjx_attack.search.random_search import RandomSearchConfig, make_random_search

METHODS = ("random", "de", "fd", "de-race")  # besides evosax:<strategy> (evosax_method.strategy_names())
METHOD_NAMES_HELP = f"{', '.join(METHODS)} or {EVOSAX_PREFIX}<strategy>"


class _Entry(NamedTuple):
  config_class: type
  factory: Callable[[int, Any], SearchMethod]


_REGISTRY: dict[str, _Entry] = {
    "random": _Entry(RandomSearchConfig, make_random_search),
    "de": _Entry(DEConfig, make_de),
    "fd": _Entry(FDConfig, make_fd),
    "de-race": _Entry(DERaceConfig, make_de_race),
}
# Option keys that are no field of their config, or fields the builder sets itself.
_SET_BY_BUILDER = ("epsilon", "population_size", "batch_size", "strategy", "options")


def _entry(name: str) -> _Entry:
  if name.startswith(EVOSAX_PREFIX):
    return _Entry(EvosaxConfig, make_evosax)
  if name not in _REGISTRY:
    raise ValueError(f"unknown method {name!r}; choose one of {METHOD_NAMES_HELP}")
  return _REGISTRY[name]


def method_options(name: str) -> tuple[str, ...]:
  """The option keys of method ``name`` (an evosax strategy's: :func:`evosax_method.strategy_options`)."""
  if name.startswith(EVOSAX_PREFIX):
    from mjx_attack.search.evosax_method import strategy_options

    return strategy_options(name.removeprefix(EVOSAX_PREFIX))
  return tuple(f.name for f in dataclasses.fields(_entry(name).config_class) if f.name not in _SET_BY_BUILDER)


def method_config(name: str, epsilon: float, population: int, options: dict | None = None):
  """The config of method ``name`` at ε = ``epsilon``, its other constants from ``options``.

  Args:
    name: 'random', 'de', 'fd', 'de-race' or 'evosax:<strategy>'.
    epsilon: the box half-width ε.
    population: NP for DE and de-race; an evosax strategy's population size; random search scores 2·NP
      candidates a generation (the candidates one DE generation scores); FD has none.
    options: the method's other constants by name (:func:`method_options`); those not given keep their
      defaults.

  Raises:
    ValueError: an unknown method, an option the method does not have (one line naming it and the method's
      options), or a value out of range.
  """
  entry = _entry(name)
  options = dict(options or {})
  if not all(isinstance(key, str) for key in options):
    raise ValueError(f"method options: keys must be strings, got {sorted(map(repr, options))}")
  if entry.config_class is EvosaxConfig:
    return EvosaxConfig(epsilon, name.removeprefix(EVOSAX_PREFIX), population, options)
  allowed = method_options(name)
  unknown = sorted(set(options) - set(allowed))
  if unknown:
    raise ValueError(f"method options: {', '.join(map(repr, unknown))} not among {name}'s options "
                     f"({', '.join(allowed) or 'none'})")
  if "base" in options and options["base"] not in BASES:
    raise ValueError(f"DEConfig.base must be {' or '.join(BASES)}, got {options['base']!r}")
  sized = {"de": {"population_size": population}, "de-race": {"population_size": population},
           "random": {"batch_size": 2 * population}, "fd": {}}[name]
  return entry.config_class(epsilon, **sized, **options)


def config_name(config) -> str:
  """The method name of a config ('de', 'evosax:CMA_ES', ...)."""
  if isinstance(config, EvosaxConfig):
    return EVOSAX_PREFIX + config.strategy
  for name, entry in _REGISTRY.items():
    if type(config) is entry.config_class:
      return name
  raise ValueError(f"not a search method config: {type(config).__name__}")


def config_options(config) -> dict:
  """The options of ``config`` that :func:`method_config` takes back (``config_to_json`` without ε and sizes)."""
  if isinstance(config, EvosaxConfig):
    return dict(config.options)
  return {name: value for name, value in dataclasses.asdict(config).items() if name not in _SET_BY_BUILDER}


def config_to_json(config) -> dict:
  """``config`` as JSON: its method name and fields; :func:`config_from_json` reads it back."""
  data = {"method": config_name(config), **dataclasses.asdict(config)}
  for name, value in data.items():
    if isinstance(value, tuple):
      data[name] = list(value)
  return data


def config_from_json(data: dict):
  """The config of :func:`config_to_json`'s dict."""
  fields = dict(data)
  entry = _entry(fields.pop("method"))
  if entry.config_class is EvosaxConfig:
    fields.pop("strategy", None)
    return EvosaxConfig(strategy=data["method"].removeprefix(EVOSAX_PREFIX), **fields)
  tuples = {f.name for f in dataclasses.fields(entry.config_class) if "tuple" in str(f.type)}
  return entry.config_class(**{name: tuple(value) if name in tuples else value for name, value in fields.items()})


def build_method(config, dimension: int) -> SearchMethod:
  """The search method of ``config`` over δ ∈ [−ε, ε]^dimension."""
  if isinstance(config, EvosaxConfig):
    return make_evosax(dimension, config)
  return _REGISTRY[config_name(config)].factory(dimension, config)


def make_method(name: str, dimension: int, epsilon: float, *, population_size: int = 120,
                batch_size: int | None = None, options: dict | None = None, fd_step: float | None = None,
                fd_learning_rate: float | None = None) -> SearchMethod:
  """A method by name with its defaults: :func:`method_config` then :func:`build_method`.

  ``batch_size`` (random search) replaces its 2·NP; ``fd_step`` / ``fd_learning_rate`` are FD's ``step`` /
  ``learning_rate`` options.
  """
  options = dict(options or {})
  for key, value in (("step", fd_step), ("learning_rate", fd_learning_rate)):
    if value is not None:
      options[key] = value
  config = method_config(name, epsilon, population_size, options)
  if batch_size is not None and isinstance(config, RandomSearchConfig):
    config = RandomSearchConfig(epsilon, batch_size)
  return build_method(config, dimension)


SEARCH_CONFIGS = (DEConfig, FDConfig, RandomSearchConfig, DERaceConfig, EvosaxConfig)

__all__ = ["METHODS", "METHOD_NAMES_HELP", "SEARCH_CONFIGS", "build_method", "config_from_json", "config_name",
           "config_options", "config_to_json", "make_method", "method_config", "method_options"]
