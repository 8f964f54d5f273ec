"""Hardening a victim against joint-torque attacks, and proving it with a fresh attack.

Data flows left to right: wrapper (randomized torque gains in training) → defenses
(PPO under them) → adversarial (DE attack → PPO rounds) → robustness (a fresh
attack, re-scored) → report; plan holds the sizes, pacing the GPU pieces, pipeline
runs it all in one folder (``python -m mjx_attack.harden``).
"""

from mjx_attack.harden.adversarial import AdversarialConfig, choose_round, decide, run_adversarial
from mjx_attack.harden.attacks import attack_sweep, rescore
from mjx_attack.harden.defenses import TrainingConfig, gain_defense, train_randomized_gains, train_with_gains
from mjx_attack.harden.pacing import Pacer
from mjx_attack.harden.pipeline import run_pipeline
from mjx_attack.harden.plan import HardenPlan, make_plan
from mjx_attack.harden.report import write_report
from mjx_attack.harden.robustness import RobustnessConfig, evaluate_robustness, robustness_preset
from mjx_attack.harden.wrapper import GainDistribution, TorqueGainWrapper, make_sampler

__all__ = [
    "AdversarialConfig", "GainDistribution", "HardenPlan", "Pacer", "RobustnessConfig",
    "TorqueGainWrapper", "TrainingConfig", "attack_sweep", "choose_round", "decide", "evaluate_robustness",
    "gain_defense", "make_plan", "make_sampler", "rescore", "robustness_preset", "run_adversarial",
    "run_pipeline", "train_randomized_gains", "train_with_gains", "write_report",
]
