"""What the paper states, in one record: each value or claim with where the paper gives it.

*Adversarial joint attacks on legged robots* (Otomo, Kera, Kawamoto), read from its LaTeX source. Its
figures are images whose data the source does not hold (``\\includegraphics`` with no file, and no
values in the text or captions), so the paper gives **no return under attack as a number**: its claims
about returns are words (``quote``) pointing at a figure. Only the setup and Table 1 are numbers. A value
read off a figure would carry ``approximate=True``; none is, since no figure's values are stated.

Sections as the paper numbers them: III-A the threat model, III-B the searches, IV-A the setup, IV-B the
comparison of methods (Figs. 3–4), IV-C DE's attack (Figs. 5–8, Table I).
"""

from __future__ import annotations

import dataclasses
from typing import Any


@dataclasses.dataclass(frozen=True)
class PaperValue:
  """One thing the paper states.

  Attributes:
    value: the number(s) as the paper gives them, or None for a claim in words only.
    location: where: section, table, figure.
    quote: the paper's words (shortened), for a claim.
    approximate: read off a figure rather than stated.
  """

  value: Any
  location: str
  quote: str = ""
  approximate: bool = False


# Table I, "Adversarial best torque perturbation for Ant-v2 (ε = 0.5)", by the paper's body-part names.
_TABLE_1 = {"hip1": -0.01, "ankle1": 0.09, "hip2": 0.44, "ankle2": 0.35, "hip3": 0.33, "ankle3": 0.45,
            "hip4": 0.49, "ankle4": 0.47}

# Stated once for both robots.
_BOTH = {
    "training": PaperValue(None, "§IV-A", "trained to walk sufficiently using proximal policy optimization (PPO) "
                           "... in advance"),
    "rollouts": PaperValue(100, "§III-B", "In the experiments, we set M = 100"),
    "epsilons": PaperValue((0.0, 0.1, 0.2, 0.3, 0.4, 0.5), "§IV-C, Figs. 5–6", "ε = 0.0 means no attack"),
    "boxplot_simulations": PaperValue(1000, "§IV-C, Figs. 5–6", "box plots of the cumulative rewards by 1000 "
                                      "simulations"),
}
_JOINTS = "Ant-v2 and Humanoid-v2 have eight and seventeen joints"

PAPER: dict[str, dict[str, PaperValue]] = {
    "ant": {
        **_BOTH,
        "robot": PaperValue("Ant-v2", "§IV-A", "the quadruped robot Ant-v2 ... from OpenAI Gym ... MuJoCo"),
        "joints": PaperValue(8, "§IV-A", _JOINTS),
        "population": PaperValue(120, "§IV-C", "NP = 120 for Ant-v2"),
        "search_minutes": PaperValue(1250, "§IV-B", "the search time is set to 1250 min for Ant-v2"),
        "methods": PaperValue(None, "§IV-B, Fig. 3", "the differential evolution method (green line) can find the "
                              "strongest attack parameters than the other two methods for Ant-v2 ... stably "
                              "converges ... highest convergence speed"),
        "vulnerability": PaperValue(None, "§IV-C, Fig. 5", "the attacks to Ant-v2 with ε = 0.3 and greater "
                                    "significantly reduce the cumulative rewards"),
        "table_1": PaperValue(_TABLE_1, "Table I", "Adversarial best torque perturbation for Ant-v2 (ε = 0.5)"),
        "spared_leg": PaperValue("1", "§IV-C, Table I", "strongly perturbs the three legs (hip2, ankle2, hip3, "
                                 "ankle3, hip4, and ankle4), and does not do the other leg (hip1 and ankle1)"),
        "most_attacked": PaperValue(("hip4", "ankle4"), "§IV-C, Fig. 7", "the individuals mostly attack the "
                                    "actuators at hip4 and ankle4"),
        "falls": PaperValue(None, "§IV-C, Fig. 8", "increase the magnitude of the torque signals and add an "
                            "excessive vertical force. Consequently, Ant-v2 tends to fall"),
        "reward": PaperValue({"forward": 1.0, "ctrl": 0.5, "contact": 0.5e-3, "healthy": 1.0}, "§IV-A, Ant reward "
                             "equation", "R = v_fwd − 0.5‖a‖² − 0.5·10⁻³‖f‖² + 1"),
    },
    "humanoid": {
        **_BOTH,
        "robot": PaperValue("Humanoid-v2", "§IV-A", "the bipedal robot Humanoid-v2 ... from OpenAI Gym"),
        "joints": PaperValue(17, "§IV-A", _JOINTS),
        "population": PaperValue(255, "§IV-C", "NP = 255 for Humanoid-v2"),
        "search_minutes": PaperValue(2250, "§IV-B", "2250 min for Humanoid-v2"),
        "methods": PaperValue(None, "§IV-B, Fig. 4", "the differential method are comparable to the random search "
                              "for Humanoid-v2"),
        "vulnerability": PaperValue(None, "§IV-C, Fig. 6", "the attacks on Humanoid-v2 do not change the "
                                    "cumulative rewards regardless of the attack strengths"),
        "why_robust": PaperValue(None, "§IV-C", "Humanoid-v2 has experienced many falls during learning and has "
                                 "learned how not to fall ... the feet in contact with the ground are fewer"),
        "reward": PaperValue({"forward": 3.0, "ctrl": 0.1, "contact": 0.5e-6, "healthy": 5.0}, "§IV-A, Humanoid "
                             "reward equation", "R = 3v_fwd − 0.1‖a‖² − 0.5·10⁻⁶‖f‖² + 5"),
    },
}

NOT_STATED = ("the episode length T, the PPO recipe, the victims' unattacked returns or any return under attack "
              "(Figs. 3–6 are images whose values the text does not state)")


def paper_value(env_name: str, key: str) -> PaperValue:
  """One entry of :data:`PAPER`.

  Raises:
    ValueError: the paper gives no such value for the robot.
  """
  if env_name not in PAPER or key not in PAPER[env_name]:
    known = ", ".join(PAPER.get(env_name, {})) or "none (robots: " + ", ".join(PAPER) + ")"
    raise ValueError(f"the paper record has no {key!r} for {env_name!r}; it has {known}")
  return PAPER[env_name][key]


def table_1_by_actuator(actuators: list[str]) -> dict[str, float]:
  """Table I's δ keyed by our actuator names ('hip_1' ← the paper's 'hip1'; same MJCF names, Ant's
  ``hip_1`` … ``ankle_4``), in the order of ``actuators``."""
  return {name: _TABLE_1[name.replace("_", "")] for name in actuators}
