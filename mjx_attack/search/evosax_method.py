"""evosax's strategies as search methods: ``evosax:<strategy>`` (``evosax:CMA_ES``, ``evosax:SNES``, ...).

Every evosax 0.3 strategy that asks for and is told a flat vector runs behind the
same ``init / ask / tell`` as random search, DE and FD, so the driver's budgets,
checkpoints, history and re-scores apply unchanged (:func:`strategy_names` lists
them; :data:`EXCLUDED` says which are left out and why).

The box rule (a reparametrization): a strategy searches u ∈ R^D in units of ε and
the objective scores δ = ε · clip(u, −1, 1); the strategy is told its own sample u
with that fitness. It thus minimizes g(u) = f(ε · clip(u, −1, 1)), a well-defined
function on all of R^D, so the strategy's own update rules (a natural gradient
from its samples, an evolution path, a particle's velocity) stay exact, every δ
scored lies in the box, and the box's faces and corners, where the strongest
faults often lie, are reached exactly (tanh would reach them only in the limit;
clipping what the strategy is told would bias its sample statistics). A NaN
sample (a strategy's numerical breakdown) is scored at δ = 0. Units of ε make the strategies' default
step sizes (``std_init`` = 1 and the like) a fraction of the box, whatever ε.
Distribution-based strategies start from the mean u = 0 (δ = 0, no fault);
population-based ones from a population uniform in [−1, 1]^D, scored in the first
generation. A fitness that is not finite (a diverged simulation) is told to the
strategy as the generation's worst finite fitness (as +inf it would turn the
gradient-based strategies' updates into NaN) and never becomes the best.

Options (``--method-options '{"std_init": 0.5}'``, :func:`strategy_options`): the
fields of the strategy's ``default_params``, its constructor's plain-valued
arguments (``use_antithetic_sampling``, ``subspace_dims``, ...), ``std`` (a
constant ``std_schedule``), ``optimizer`` with ``learning_rate`` (optax's 'sgd' or
'adam' in place of the strategy's optimizer) and ``fitness_shaping`` (one of
:data:`FITNESS_SHAPINGS`).
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import math
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from mjx_attack.perturb import sample_uniform
from mjx_attack.search.base import BestSoFar, SearchMethod, sanitize_fitness, validate_dimension, validate_epsilon

EVOSAX_PREFIX = "evosax:"
EXCLUDED = {
    "RandomSearch": "needs a user sampling function; --method random is the paper's random search",
    "SV_CMA_ES": "Stein-variational: several interacting sub-populations, its own ask shape (num_populations)",
    "SV_Open_ES": "Stein-variational: several interacting sub-populations, its own ask shape (num_populations)",
}
FITNESS_SHAPINGS = ("identity", "centered_rank", "standardize", "normalize", "weights")
OPTIMIZERS = ("sgd", "adam")
_SPECIAL = ("std", "optimizer", "learning_rate", "fitness_shaping")
_OWN_ARGUMENTS = ("self", "population_size", "solution", "fitness_shaping_fn", "metrics_fn", "optimizer",
                  "std_schedule", "params", "params_path")


def _algorithms() -> dict:
  try:
    from evosax.algorithms import algorithms
  except ImportError as error:  # an optional dependency: say which install brings it
    raise ValueError(f"evosax methods need evosax 0.3 ({error}): pip install -e '.[bench]'") from None
  return algorithms


def strategy_names() -> tuple[str, ...]:
  """The evosax strategies usable as ``evosax:<name>`` (every one but :data:`EXCLUDED`)."""
  return tuple(name for name in _algorithms() if name not in EXCLUDED)


def _strategy_class(name: str):
  algorithms = _algorithms()
  if name in EXCLUDED:
    raise ValueError(f"method {EVOSAX_PREFIX}{name} is not offered: {EXCLUDED[name]}")
  if name not in algorithms:
    raise ValueError(f"unknown evosax strategy {name!r}; choose one of {', '.join(strategy_names())}")
  return algorithms[name]


def _constructor_options(cls) -> dict[str, Any]:
  """The constructor's plain-valued (bool, int, float, str) keyword arguments and their defaults."""
  parameters = inspect.signature(cls.__init__).parameters.values()
  return {p.name: p.default for p in parameters if p.name not in _OWN_ARGUMENTS
          and isinstance(p.default, (bool, int, float, str)) and p.default is not inspect.Parameter.empty}


@functools.lru_cache(maxsize=None)
def _param_fields(name: str) -> dict[str, tuple]:
  """The strategy's ``default_params`` fields and their shapes (built at a small size)."""
  cls = _strategy_class(name)
  strategy = cls(population_size=4, solution=jnp.zeros(2), **_required(cls))
  params = strategy.default_params
  def shape(value):  # None: not an array (a learned strategy's network weights)
    return jnp.shape(value) if isinstance(value, (jax.Array, float, int)) else None

  return {f.name: shape(getattr(params, f.name)) for f in dataclasses.fields(params)}


def _required(cls) -> dict:
  """Arguments without defaults that the strategy needs (none for the strategies offered)."""
  parameters = inspect.signature(cls.__init__).parameters.values()
  missing = [p.name for p in parameters if p.name not in ("self", "population_size", "solution")
             and p.default is inspect.Parameter.empty]
  if missing:
    raise ValueError(f"evosax strategy {cls.__name__} needs {', '.join(missing)}; it is not offered")
  return {}


def strategy_options(name: str) -> tuple[str, ...]:
  """The option keys ``evosax:<name>`` takes (see the module docstring)."""
  cls = _strategy_class(name)
  parameters = inspect.signature(cls.__init__).parameters
  special = [key for key, needs in (("std", "std_schedule"), ("optimizer", "optimizer"),
                                    ("learning_rate", "optimizer"), ("fitness_shaping", "fitness_shaping_fn"))
             if needs in parameters]
  return tuple(sorted({*_param_fields(name), *_constructor_options(cls)})) + tuple(special)


def _option_error(strategy: str, message: str) -> ValueError:
  return ValueError(f"method options for {EVOSAX_PREFIX}{strategy}: {message}")


def _check_options(strategy: str, options: dict) -> None:
  """Keys the strategy has, values of the right kind; one-line ValueError otherwise."""
  allowed = strategy_options(strategy)
  unknown = sorted(set(options) - set(allowed))
  if unknown:
    raise _option_error(strategy, f"{', '.join(map(repr, unknown))} unknown; its options: {', '.join(allowed)}")
  shapes, plain = _param_fields(strategy), _constructor_options(_strategy_class(strategy))
  for key, value in options.items():
    if key in shapes and shapes[key] != ():
      raise _option_error(strategy, f"{key!r} is not a scalar (shape {shapes[key]}: it follows from the population "
                          "or is a learned network); only scalar hyperparameters can be set")
    numeric = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if key in shapes and not (numeric or isinstance(value, bool)):
      raise _option_error(strategy, f"{key!r} must be a finite number or a boolean, got {value!r}")
    if key in plain and type(value) is not type(plain[key]) and not (isinstance(plain[key], float) and numeric):
      raise _option_error(strategy, f"{key!r} must be a {type(plain[key]).__name__}, got {value!r}")
  if ("optimizer" in options) != ("learning_rate" in options):
    raise _option_error(strategy, "'optimizer' and 'learning_rate' go together (an optax optimizer replaces the "
                        "strategy's own)")
  if "optimizer" in options and options["optimizer"] not in OPTIMIZERS:
    raise _option_error(strategy, f"'optimizer' must be one of {', '.join(OPTIMIZERS)}, got {options['optimizer']!r}")
  for key in ("std", "learning_rate"):
    value = options.get(key)
    if value is not None and not (isinstance(value, (int, float)) and not isinstance(value, bool)
                                  and math.isfinite(value) and value > 0):
      raise _option_error(strategy, f"{key!r} must be a number > 0, got {value!r}")
  if options.get("fitness_shaping", "identity") not in FITNESS_SHAPINGS:
    raise _option_error(strategy, f"'fitness_shaping' must be one of {', '.join(FITNESS_SHAPINGS)}, got "
                        f"{options['fitness_shaping']!r}")


@dataclasses.dataclass(frozen=True)
class EvosaxConfig:
  """An evosax strategy over δ ∈ [−ε, ε]^D.

  Attributes:
    epsilon: ε.
    strategy: the evosax name ('CMA_ES', 'SNES', 'DifferentialEvolution', ...; :func:`strategy_names`).
    population_size: candidates per generation.
    options: the strategy's hyperparameters by name (:func:`strategy_options`); the rest keep evosax's defaults.
  """

  epsilon: float
  strategy: str
  population_size: int = 120
  options: dict = dataclasses.field(default_factory=dict)

  def __post_init__(self):
    validate_epsilon(self.epsilon)
    if isinstance(self.population_size, bool) or not isinstance(self.population_size, int) \
        or self.population_size < 2:
      raise ValueError(f"population must be an integer >= 2 for an evosax strategy, got {self.population_size!r}")
    if not isinstance(self.options, dict):
      raise _option_error(self.strategy, f"must be a JSON object, got {self.options!r}")
    _check_options(self.strategy, self.options)


def _fitness_shaping(name: str):
  from evosax.core import fitness_shaping

  return getattr(fitness_shaping, f"{name}_fitness_shaping_fn")


def build_strategy(config: EvosaxConfig, dimension: int):
  """(the evosax strategy, its params) at ``config``'s options; ValueError where evosax refuses them."""
  import optax

  cls = _strategy_class(config.strategy)
  options = dict(config.options)
  fields = _param_fields(config.strategy)
  params_options = {key: options.pop(key) for key in list(options) if key in fields}
  arguments = {key: options.pop(key) for key in list(options) if key not in _SPECIAL}
  if "std" in options:
    arguments["std_schedule"] = optax.constant_schedule(float(options["std"]))
  if "optimizer" in options:
    arguments["optimizer"] = getattr(optax, options["optimizer"])(float(options["learning_rate"]))
  if "fitness_shaping" in options:
    arguments["fitness_shaping_fn"] = _fitness_shaping(options["fitness_shaping"])
  try:
    strategy = cls(population_size=config.population_size, solution=jnp.zeros(dimension, jnp.float32), **arguments)
    defaults = strategy.default_params
    params = defaults.replace(**{key: jnp.asarray(value, jnp.asarray(getattr(defaults, key)).dtype)
                                 for key, value in params_options.items()})
  except (AssertionError, TypeError, ValueError) as error:  # evosax checks its sizes with assert
    message = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
    raise ValueError(f"{EVOSAX_PREFIX}{config.strategy} refuses population {config.population_size} or its "
                     f"options: {message}") from None
  return strategy, params


@struct.dataclass
class EvosaxState:
  strategy: Any  # evosax's state (u space)
  best: BestSoFar  # δ units
  started: jax.Array  # [] population-based: the initial population has been scored
  initial: jax.Array  # [P, D] population-based: the initial population (u); distribution-based: unused
  pending: jax.Array  # [P, D] the u of the last ask (told to the strategy)
  tell_key: jax.Array  # the key the next tell passes to evosax
  num_evaluations: jax.Array  # []


def _strong(tree):
  """Every leaf as a strongly typed array: a scan's carry must keep its types across generations."""
  return jax.tree.map(lambda leaf: jax.lax.convert_element_type(jnp.asarray(leaf), jnp.asarray(leaf).dtype), tree)


def _surrogate(fitness: jax.Array) -> jax.Array:
  """[P] non-finite fitness replaced by the generation's worst finite one (0 when none is finite)."""
  finite = jnp.isfinite(fitness)
  worst = jnp.max(jnp.where(finite, fitness, -jnp.inf))
  return jnp.where(finite, fitness, jnp.where(jnp.isfinite(worst), worst, 0.0))


def make_evosax(dimension: int, config: EvosaxConfig) -> SearchMethod:
  """``evosax:<strategy>`` as a :class:`SearchMethod` (the box rule of the module docstring)."""
  from evosax.algorithms.population_based.base import PopulationBasedAlgorithm

  validate_dimension(dimension)
  strategy, params = build_strategy(config, dimension)
  size = config.population_size
  population_based = isinstance(strategy, PopulationBasedAlgorithm)

  def to_delta(u: jax.Array) -> jax.Array:  # a NaN sample (a strategy's numerical breakdown) is scored at δ = 0
    return config.epsilon * jnp.clip(jnp.nan_to_num(u, nan=0.0), -1.0, 1.0)

  def init(key: jax.Array) -> EvosaxState:
    strategy_key, initial_key, tell_key = jax.random.split(key, 3)
    initial = sample_uniform(initial_key, (size, dimension), 1.0)
    if population_based:  # a placeholder until the initial population is scored (the first tell)
      inner = strategy.init(strategy_key, initial, jnp.full((size,), jnp.inf, jnp.float32), params)
    else:
      inner = strategy.init(strategy_key, jnp.zeros(dimension, jnp.float32), params)
    return _strong(EvosaxState(inner, BestSoFar.empty(dimension), jnp.bool_(not population_based), initial,
                               jnp.zeros((size, dimension), jnp.float32), tell_key, jnp.int32(0)))

  def ask(key: jax.Array, state: EvosaxState):
    ask_key, tell_key = jax.random.split(key)
    asked, inner = strategy.ask(ask_key, state.strategy, params)
    u = jnp.where(state.started, asked.astype(jnp.float32), state.initial)
    inner = jax.tree.map(lambda new, old: jnp.where(state.started, new, old), inner, state.strategy)
    return to_delta(u), _strong(state.replace(strategy=inner, pending=u, tell_key=tell_key))

  def tell(state: EvosaxState, candidates: jax.Array, fitness: jax.Array) -> EvosaxState:
    fitness = sanitize_fitness(fitness)
    told = _surrogate(fitness)
    updated, _ = strategy.tell(state.tell_key, state.pending, told, state.strategy, params)
    if population_based:
      seeded = strategy.init(state.tell_key, state.pending, told, params)
      updated = jax.tree.map(lambda a, b: jnp.where(state.started, a, b), updated, seeded)
    updated = jax.tree.map(lambda new, old: new.astype(jnp.asarray(old).dtype), updated, state.strategy)
    return _strong(state.replace(strategy=updated, best=state.best.update(candidates, fitness),
                                 started=jnp.bool_(True), num_evaluations=state.num_evaluations + size))

  return SearchMethod(EVOSAX_PREFIX + config.strategy, init, ask, tell, size, dimension)


__all__ = ["EVOSAX_PREFIX", "EXCLUDED", "EvosaxConfig", "EvosaxState", "build_strategy", "make_evosax",
           "strategy_names", "strategy_options"]
