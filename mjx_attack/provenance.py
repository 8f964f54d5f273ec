"""Self-describing results: versions, device, commit, and atomic writes."""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import platform
import re
import subprocess
import tempfile
from importlib import metadata
from pathlib import Path
from typing import Any

import jax
import numpy as np

_PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "brax", "flax", "optax", "orbax-checkpoint", "numpy")


def versions() -> dict[str, str]:
  """Installed versions of the packages a result depends on."""
  found = {"python": platform.python_version()}
  for name in _PACKAGES:
    try:
      found[name] = metadata.version(name)
    except metadata.PackageNotFoundError:
      found[name] = "not installed"
  return found


def device_info() -> dict[str, Any]:
  """The JAX backend and the first device's kind, e.g. {'backend': 'gpu', 'kind': 'NVIDIA H100 80GB HBM3'}."""
  device = jax.devices()[0]
  return {"backend": jax.default_backend(), "kind": device.device_kind, "count": jax.device_count()}


def host_cpu() -> dict[str, Any]:
  """The host's CPU model, usable cores and vector extensions (Linux; {} where unreadable).

  XLA compiles CPU code for the host's instruction set, so a CPU run's floats, and with them
  a chaotic rollout's digits, can differ from one machine to another at the same commit.
  """
  try:
    text = Path("/proc/cpuinfo").read_text()
  except OSError:
    return {}
  model = re.search(r"^model name\s*:\s*(.+)$", text, re.MULTILINE)
  flags = re.search(r"^flags\s*:\s*(.+)$", text, re.MULTILINE)
  present = set(flags.group(1).split()) if flags else set()
  return {"model": model.group(1).strip() if model else platform.processor(),
          "cores": len(os.sched_getaffinity(0)),
          "simd": [name for name in ("sse4_2", "avx", "avx2", "fma", "avx512f") if name in present]}


def git_commit() -> str:
  """The repository's HEAD commit (with '-dirty' if the tree has changes), or 'unknown'.

  ``MJX_ATTACK_COMMIT`` overrides it: a copy of the tree sent to another machine
  may carry a stale ``.git``. An installed package (no ``pyproject.toml`` beside it)
  is 'unknown', not the commit of whatever repository its environment sits in.
  """
  if os.environ.get("MJX_ATTACK_COMMIT"):
    return os.environ["MJX_ATTACK_COMMIT"]
  root = Path(__file__).resolve().parents[1]
  if not (root / "pyproject.toml").is_file():
    return "unknown"
  try:
    commit = subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
    ).stdout.strip()
    dirty = subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True, text=True
    ).stdout.strip()
    return commit + ("-dirty" if dirty else "")
  except (OSError, subprocess.CalledProcessError):
    return os.environ.get("MJX_ATTACK_COMMIT", "unknown")


def provenance() -> dict[str, Any]:
  """Everything a result needs to say where it came from."""
  return {
      "versions": versions(),
      "device": device_info(),
      "commit": git_commit(),
      "host": platform.node(),
      "cpu": host_cpu(),
      "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
  }


def to_jsonable(value: Any) -> Any:
  """Arrays to lists, NaN/inf to None (JSON has neither), tuples to lists, recursively."""
  if isinstance(value, dict):
    return {str(k): to_jsonable(v) for k, v in value.items()}
  if isinstance(value, (list, tuple)):
    return [to_jsonable(v) for v in value]
  if isinstance(value, (jax.Array, np.ndarray, np.generic)):
    return to_jsonable(np.asarray(value).tolist())
  if isinstance(value, float) and not np.isfinite(value):
    return None
  if isinstance(value, Path):
    return str(value)
  return value


def write_atomic(path: str | Path, text: str) -> None:
  """Writes ``text`` to ``path`` via a temp file in the same folder and a rename."""
  path = Path(path)
  fd, temp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
  try:
    with os.fdopen(fd, "w") as handle:
      handle.write(text)
      handle.flush()
      os.fsync(handle.fileno())
    os.chmod(temp, default_file_mode())  # mkstemp makes it 0600; a result file is as readable as any other
    os.replace(temp, path)
  except BaseException:
    Path(temp).unlink(missing_ok=True)
    raise


def default_file_mode() -> int:
  """The mode ``open()`` would give a new file: 0666 less the process's umask."""
  umask = os.umask(0)
  os.umask(umask)
  return 0o666 & ~umask


def write_json(path: str | Path, payload: dict) -> None:
  """Atomically writes ``payload`` as indented JSON."""
  write_atomic(path, json.dumps(to_jsonable(payload), indent=2, allow_nan=False) + "\n")


def named_leaves(tree) -> dict[str, np.ndarray]:
  """A PyTree's leaves as numpy arrays, by their '/'-joined key path ('lanes/population', 'params/0/bias')."""
  return {"/".join(str(getattr(key, "key", getattr(key, "idx", key))) for key in path): np.asarray(leaf)
          for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]}


def array_digest(array: np.ndarray) -> str:
  """sha256 over an array's dtype, shape and C-order bytes (hex)."""
  array = np.ascontiguousarray(array)
  digest = hashlib.sha256(f"{array.dtype.str}{list(array.shape)}".encode())
  digest.update(array.tobytes())
  return digest.hexdigest()


def tree_digest(tree) -> str:
  """sha256 (hex) over a PyTree's leaves, each by its key path and :func:`array_digest`."""
  digest = hashlib.sha256()
  for name, leaf in named_leaves(tree).items():
    digest.update(f"{name}:{array_digest(leaf)};".encode())
  return digest.hexdigest()
