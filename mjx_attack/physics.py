"""Named physics settings: the constraint solver's options are part of a robot's definition.

Brax runs its MJX robots on Newton with one iteration and four line-search
iterations: fast, but the constraint solve is not converged, and a gait can come
to depend on that (the first shipped Ant fell in about 40 % of its episodes
under a converged solve in MuJoCo C). Every env, policy and result therefore
names the setting it was made in, and the same setting applies to an MJX model
and to a MuJoCo C ``MjModel``, so the CPU reference runs the engine's physics.
"""

from __future__ import annotations

import copy
import dataclasses

import mujoco


@dataclasses.dataclass(frozen=True)
class PhysicsSetting:
  """Constraint-solver options applied on top of a robot's MJCF.

  Attributes:
    name: how results and policy metadata refer to it.
    iterations: Newton iterations of the constraint solve (MJX stops earlier
      only when every rollout of a batch has met ``tolerance``).
    ls_iterations: line-search iterations (MJX runs all of them in a vmapped
      batch; MuJoCo C stops at its line-search tolerance).
    tolerance: solver tolerance; None keeps the MJCF's (MuJoCo's default 1e-8).
    euler_damping: whether joint damping is integrated implicitly (MuJoCo's
      default); Brax disables it for its MJX robots.
    description: one line for reports.
  """

  name: str
  iterations: int
  ls_iterations: int
  tolerance: float | None = None
  euler_damping: bool = False
  description: str = ""

  def __post_init__(self):
    if self.iterations < 1 or self.ls_iterations < 1:
      raise ValueError(f"physics setting {self.name!r} needs iterations and ls_iterations >= 1")

  def _disableflags(self, flags: int) -> int:
    bit = int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    return (int(flags) & ~bit) if self.euler_damping else (int(flags) | bit)

  def apply_mjx(self, sys):
    """``sys`` (a Brax/MJX system) with this setting's solver options."""
    replace = {
        "opt.solver": mujoco.mjtSolver.mjSOL_NEWTON,
        "opt.iterations": self.iterations,
        "opt.ls_iterations": self.ls_iterations,
        "opt.disableflags": self._disableflags(sys.opt.disableflags),
    }
    if self.tolerance is not None:
      replace["opt.tolerance"] = self.tolerance
    return sys.tree_replace(replace)

  def apply_mujoco(self, model: mujoco.MjModel) -> mujoco.MjModel:
    """A copy of a MuJoCo C model with this setting's solver options (``model`` is untouched)."""
    model = copy.deepcopy(model)
    model.opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    model.opt.iterations = self.iterations
    model.opt.ls_iterations = self.ls_iterations
    model.opt.disableflags = self._disableflags(model.opt.disableflags)
    if self.tolerance is not None:
      model.opt.tolerance = self.tolerance
    return model

  def to_json(self) -> dict:
    return dataclasses.asdict(self)


SETTINGS: dict[str, PhysicsSetting] = {
    setting.name: setting
    for setting in (
        PhysicsSetting("brax", 1, 4, description="Brax's MJX robots: Newton, 1 iteration, 4 line-search "
                       "iterations, Euler damping off (fast, not converged)"),
        PhysicsSetting("newton4", 4, 8, description="Newton, 4 iterations, 8 line-search iterations, Euler "
                       "damping off (close to converged in MuJoCo C)"),
        PhysicsSetting("converged", 100, 50, description="Newton, 100 iterations, 50 line-search iterations, "
                       "tolerance 1e-8, Euler damping off (the reference solve)"),
    )
}
PHYSICS_NAMES: tuple[str, ...] = tuple(SETTINGS)
DEFAULT_PHYSICS = "brax"


def get_physics(name_or_setting: str | PhysicsSetting) -> PhysicsSetting:
  """A setting by name ('brax', 'newton4', 'converged'), or the setting itself."""
  if isinstance(name_or_setting, PhysicsSetting):
    return name_or_setting
  if name_or_setting not in SETTINGS:
    raise ValueError(f"unknown physics setting {name_or_setting!r}; choose one of {', '.join(PHYSICS_NAMES)}")
  return SETTINGS[name_or_setting]
