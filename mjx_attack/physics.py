"""Named physics settings: the constraint solver's options are part of a robot's definition.

Brax runs its MJX robots on Newton with one iteration and four line-search
iterations: fast, but the constraint solve is not converged, and a gait can come
to depend on that (the first shipped Ant fell in about 40 % of its episodes
under a converged solve in MuJoCo C). Every env, policy and result therefore
names the setting it was made in, and the same setting applies to an MJX model
and to a MuJoCo C ``MjModel``, so the CPU reference runs the engine's physics.

A setting also names the MJX implementation that steps it (``impl``: JAX or
MuJoCo Warp, :mod:`mjx_attack.envs.pipeline`): the same equations, solved to the
same options, by different kernels.

``converged`` changes the solve only (iterations, line search, tolerance): each
robot keeps the integrator and joint damping its model or Brax's env gives it.
``brax`` and ``newton4`` are Brax's Ant and Humanoid options, implicit joint
damping off included, on any robot.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib.util

import jax
import mujoco

IMPLS: tuple[str, ...] = ("jax", "warp")  # MJX's implementations (mjx_attack.envs.pipeline steps both)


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
      default; Brax's Ant and Humanoid turn it off); None keeps what the model
      has (an env records the value it found: :meth:`for_model`).
    description: one line for reports.
    impl: the MJX implementation that steps it: 'jax' (XLA; under ``vmap`` every rollout of a batch
      runs every iteration) or 'warp' (MuJoCo Warp: each rollout stops at its own tolerance).
  """

  name: str
  iterations: int
  ls_iterations: int
  tolerance: float | None = None
  euler_damping: bool | None = False
  description: str = ""
  impl: str = "jax"

  def __post_init__(self):
    if self.iterations < 1 or self.ls_iterations < 1:
      raise ValueError(f"physics setting {self.name!r} needs iterations and ls_iterations >= 1")
    if self.impl not in IMPLS:
      raise ValueError(f"physics setting {self.name!r}: unknown implementation {self.impl!r}; choose one of "
                       f"{', '.join(IMPLS)}")

  def with_impl(self, impl: str) -> "PhysicsSetting":
    """This setting stepped by ``impl`` ('jax' or 'warp')."""
    return dataclasses.replace(self, impl=impl)

  def for_model(self, disableflags: int) -> "PhysicsSetting":
    """This setting with ``euler_damping`` read from a model's ``opt.disableflags`` where it keeps the model's."""
    if self.euler_damping is not None:
      return self
    return dataclasses.replace(self, euler_damping=not (int(disableflags) & int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)))

  def _disableflags(self, flags: int) -> int:
    bit = int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    if self.euler_damping is None:
      return int(flags)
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
        PhysicsSetting("converged", 100, 50, euler_damping=None, description="Newton, 100 iterations, 50 "
                       "line-search iterations, tolerance 1e-8; integrator and damping as the robot's model has "
                       "them (the reference solve)"),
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


WARP_INSTALL = "pip install -e '.[warp]' (or: pip install 'mujoco-mjx[warp]')"


def warp_installed() -> bool:
  """Whether warp-lang is importable (without importing it)."""
  return importlib.util.find_spec("warp") is not None


def _cuda_backend() -> bool:
  try:
    return any(device.platform == "gpu" and "cuda" in device.client.platform_version.lower()
               for device in jax.devices())
  except RuntimeError:
    return False


def default_impl() -> str:
  """'warp' on an NVIDIA (CUDA) GPU when warp-lang is installed, else 'jax'."""
  return "warp" if jax.default_backend() == "gpu" and _cuda_backend() and warp_installed() else "jax"


def resolve_impl(impl: str | None) -> str:
  """``impl`` checked ('jax' or 'warp'; None: :func:`default_impl`).

  Raises:
    ValueError: an unknown implementation, 'warp' without warp-lang, or 'warp' on a device
      MuJoCo Warp does not run on (it runs on CUDA GPUs and on the CPU).
  """
  if impl is None:
    return default_impl()
  if impl not in IMPLS:
    raise ValueError(f"unknown physics implementation {impl!r}; choose one of {', '.join(IMPLS)}")
  if impl == "warp":
    if not warp_installed():
      raise ValueError(f"impl 'warp' needs warp-lang, which is not installed: {WARP_INSTALL}")
    backend = jax.default_backend()
    if backend not in ("cpu", "gpu") or (backend == "gpu" and not _cuda_backend()):
      raise ValueError(f"impl 'warp' runs on a CUDA GPU or the CPU, not on JAX's {backend!r} backend; use impl 'jax'")
  return impl
