"""mjx_attack: batched black-box joint-torque attacks on robots' RL policies, on MuJoCo MJX.

The public API, in data-flow order: robots → threat model → evaluator → searches.
Robots: the paper's Ant and Humanoid, Brax's other MJX robots, or your own
(:func:`register_env`, protocol in :mod:`mjx_attack.envs.protocol`); policies:
Brax PPO or SAC checkpoints or any JAX ``obs -> action`` function (:func:`load_policy`).
"""

from mjx_attack import _compat

_compat.silence_third_party_warnings()
_compat.import_mjx_quietly()  # before the modules below import mujoco.mjx, which prints otherwise

from mjx_attack.compaction import Compaction
from mjx_attack.envs import ENV_NAMES, RewardConfig, actuator_names, check_env, env_names, make_env, register_env
from mjx_attack.evaluate import Evaluation, evaluate_perturbations
from mjx_attack.fitness import make_fitness
from mjx_attack.perturb import perturb_action, project, sample_uniform, validate_epsilon
from mjx_attack.policies import LoadedPolicy, load_policy, policy_physics
from mjx_attack.search import (METHODS, Budget, DEConfig, FDConfig, RandomSearchConfig, SearchMethod,
                               SearchResult, make_de, make_fd, make_method, make_random_search, run_search)

__all__ = [
    "ENV_NAMES", "METHODS", "Budget", "Compaction", "DEConfig", "Evaluation", "FDConfig", "LoadedPolicy", "RandomSearchConfig",
    "RewardConfig", "SearchMethod", "SearchResult", "actuator_names", "check_env", "env_names", "evaluate_perturbations",
    "load_policy", "make_de", "make_env", "make_fd", "make_fitness", "make_method", "make_random_search",
    "perturb_action", "policy_physics", "project", "register_env", "run_search", "sample_uniform", "validate_epsilon",
]
