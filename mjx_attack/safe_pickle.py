"""A restricted unpickler: Stable-Baselines3's pickled entries read as data, never as code.

SB3 stores an agent's spaces and ``policy_kwargs`` (inside ``model.zip``'s ``data``) and its
VecNormalize statistics (``vecnormalize.pkl``) as pickles, which ``pickle.load`` would turn into any
call the file names. :func:`loads` builds only:

* plain types (the pickle opcodes themselves: numbers, strings, bytes, lists, tuples, dicts, sets);
* numpy arrays, dtypes and scalars, through numpy's own reconstructors;
* :class:`Record` (class name + state dict) for the named SB3 and Gymnasium classes whose state is
  data: ``Box``, ``VecNormalize``, ``RunningMeanStd``;
* :class:`Reference` (a name, never called) for the classes ``policy_kwargs`` names: torch activation
  functions (:data:`ACTIVATIONS` maps them to JAX), optimizers, SB3's policy and feature-extractor
  classes;
* :class:`Reference` for a space's random generator state too, which is dropped.

Any other global (``builtins.open``, ``os.system``, ``subprocess.Popen``, …) is refused with a
ValueError naming it, before anything is called.
"""

from __future__ import annotations

import io
import pickle
from typing import Any

import jax
import numpy as np

# torch.nn activation classes -> their JAX functions (as torch defines them, default arguments)
ACTIVATIONS = {
    "ReLU": jax.nn.relu, "Tanh": jax.numpy.tanh, "Sigmoid": jax.nn.sigmoid, "ELU": jax.nn.elu,
    "LeakyReLU": lambda x: jax.nn.leaky_relu(x, 0.01), "SiLU": jax.nn.silu,
    "GELU": lambda x: jax.nn.gelu(x, approximate=False), "Softplus": jax.nn.softplus,
    "Identity": lambda x: x, "ReLU6": jax.nn.relu6, "Mish": lambda x: x * jax.numpy.tanh(jax.nn.softplus(x)),
}
RECORD_CLASSES = {
    ("gymnasium.spaces.box", "Box"),
    ("stable_baselines3.common.vec_env.vec_normalize", "VecNormalize"),
    ("stable_baselines3.common.running_mean_std", "RunningMeanStd"),
}
_REFERENCE_MODULES = (
    "torch.nn.modules.activation", "torch.optim.", "stable_baselines3.common.policies",
    "stable_baselines3.common.torch_layers", "stable_baselines3.sac.policies", "stable_baselines3.td3.policies",
    "stable_baselines3.ppo.policies", "stable_baselines3.a2c.policies",
)
_RANDOM_STATE = {
    ("numpy.random._pickle", "__generator_ctor"), ("numpy.random._pickle", "__bit_generator_ctor"),
    ("numpy.random._pcg64", "PCG64"), ("numpy.random.bit_generator", "__pyx_unpickle_SeedSequence"),
    ("numpy.random.bit_generator", "SeedSequence"), ("numpy.random._mt19937", "MT19937"),
    ("numpy.random._pickle", "__randomstate_ctor"),
}


class Record:
  """An allowlisted object read as data: ``class_name`` and the ``state`` dict pickle gave it."""

  class_name = "Record"

  def __init__(self, *args, **kwargs):
    self.state: dict = {}

  def __setstate__(self, state) -> None:
    self.state = state if isinstance(state, dict) else {"state": state}

  def __getitem__(self, name: str) -> Any:
    return self.state[name]

  def get(self, name: str, default: Any = None) -> Any:
    return self.state.get(name, default)


class Reference:
  """A class or function a pickle names, kept as its name and never called for real."""

  def __init__(self, module: str, name: str):
    self.module, self.name = module, name

  def __call__(self, *args, **kwargs) -> "Reference":  # a random generator's constructor: dropped
    return self

  def __setstate__(self, state) -> None:
    pass

  def __repr__(self) -> str:
    return f"<{self.module}.{self.name}>"


def _frombuffer(buffer, dtype, shape, order):
  return np.frombuffer(buffer, dtype=dtype).reshape(shape, order=order).copy()


def _reconstruct(cls, shape, dtype):
  if cls is not np.ndarray:
    raise ValueError(f"refusing to unpickle an array of class {cls!r}: only numpy.ndarray is read")
  try:
    from numpy._core.multiarray import _reconstruct as reconstruct
  except ImportError:  # numpy 1.x
    from numpy.core.multiarray import _reconstruct as reconstruct
  return reconstruct(np.ndarray, shape, dtype)


def _scalar(dtype, data=None):
  return np.frombuffer(data, dtype=dtype)[0] if data is not None else dtype.type()


_NUMPY = {"_frombuffer": _frombuffer, "_reconstruct": _reconstruct, "scalar": _scalar, "ndarray": np.ndarray,
          "dtype": np.dtype}
_NUMPY_MODULES = ("numpy", "numpy.core.numeric", "numpy._core.numeric", "numpy.core.multiarray",
                  "numpy._core.multiarray")


class _RestrictedUnpickler(pickle.Unpickler):
  def find_class(self, module: str, name: str):
    if module in _NUMPY_MODULES and name in _NUMPY:
      return _NUMPY[name]
    if module.startswith("numpy.dtypes") and name.endswith("DType"):
      return np.dtype
    if (module, name) in RECORD_CLASSES:
      return type(name, (Record,), {"class_name": name})
    if (module, name) in _RANDOM_STATE or any(module == m or module.startswith(m) for m in _REFERENCE_MODULES):
      return Reference(module, name)
    raise ValueError(f"refusing to unpickle {module}.{name}: only numpy arrays, plain types and SB3's data "
                     "classes are read (no loader here runs code from a file)")


def loads(data: bytes, what: str = "pickle") -> Any:
  """``data`` unpickled with only the allowlisted classes above.

  Raises:
    ValueError: the pickle names anything else, or is damaged; ``what`` names it in the message.
  """
  try:
    return _RestrictedUnpickler(io.BytesIO(data)).load()
  except ValueError as error:
    raise ValueError(f"{what}: {error}") from None
  except Exception as error:  # noqa: BLE001 (a damaged pickle raises many types)
    raise ValueError(f"{what}: not a readable pickle ({type(error).__name__}: {error})") from None
