"""Search checkpoints: the method state, generation count and history, saved with orbax and checksummed.

A checkpoint folder holds ``state/`` (an orbax ``CheckpointManager`` whose
numbered steps are PyTrees of host arrays) and ``search.json``, the index that
says which step is current and what it must contain::

    checkpoint_version  2
    config              the run config it belongs to (a resume with another is refused)
    generation, step    the search's generation count; the ``state/<step>`` it was saved in
    arrays              {leaf: {dtype, shape, sha256}}, the sha256 over dtype, shape and bytes
    files               {path in state/<step>: {size, sha256}}, every file orbax wrote

A save writes a new step (orbax finalizes it atomically), then ``search.json``
by rename, then deletes the older steps, so a save killed at any point leaves
the step the index names whole. A load checks every file and every array
against the index before anything uses them; any damage is a ValueError of one
line naming the bad file or folder.

In a multi-host run (``jax.distributed``) only process 0 writes; every process
reads the same folder on resume, so it must be on a shared file system. The
state is saved as host arrays, so a run may resume on another device count.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp

from mjx_attack import provenance, sharding
from mjx_attack.provenance import array_digest, named_leaves
from mjx_attack._orbax import quiet_orbax

CHECKPOINT_VERSION = 2
INDEX = "search.json"
STATE = "state"
ITEM = "default"  # the folder of a step that holds the manager's one item, the PyTree


def _file_digests(step_folder: Path) -> dict[str, dict]:
  return {path.relative_to(step_folder).as_posix(): {"size": path.stat().st_size,
                                                       "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}
          for path in sorted(step_folder.rglob("*")) if path.is_file()}


def _manager(root: Path) -> ocp.CheckpointManager:
  """Orbax's manager of the numbered steps under ``root``; it clears what killed saves left behind."""
  only_main = {} if jax.process_count() == 1 else {  # only process 0 saves: orbax must not wait for the others
      "multiprocessing_options": ocp.options.MultiprocessingOptions(primary_host=0, active_processes={0})}
  options = ocp.CheckpointManagerOptions(create=True, cleanup_tmp_directories=True, enable_async_checkpointing=False,
                                         **only_main)
  return ocp.CheckpointManager(root.resolve(), options=options)


def save(folder: Path, snapshot: dict, config: dict) -> None:
  """Writes ``snapshot`` (from :func:`mjx_attack.search.run_search`) under ``folder`` (process 0 only).

  A new step, then ``search.json`` naming it, then the older steps go: a save killed at any point
  leaves the checkpoint ``search.json`` names whole.
  """
  if not sharding.is_main_process():
    return
  folder = Path(folder)
  folder.mkdir(parents=True, exist_ok=True)
  leaves = jax.tree.leaves(jax.device_get(snapshot["state"]))
  tree = {
      "leaves": {str(i): np.asarray(leaf) for i, leaf in enumerate(leaves)},
      "generation": np.int64(snapshot["generation"]),
      "elapsed_s": np.float64(snapshot["elapsed_s"]),
      "logs": {name: np.asarray(values, np.float64) for name, values in snapshot["logs"].items()},
  }
  arrays = {name: {"dtype": leaf.dtype.str, "shape": list(leaf.shape), "sha256": array_digest(leaf)}
            for name, leaf in named_leaves(tree).items()}
  with quiet_orbax():
    manager = _manager(folder / STATE)
    try:
      step = max(manager.all_steps(), default=-1) + 1
      manager.save(step, args=ocp.args.PyTreeSave(tree))
      manager.wait_until_finished()
      provenance.write_json(folder / INDEX, {
          "checkpoint_version": CHECKPOINT_VERSION, "config": config, "generation": int(snapshot["generation"]),
          "step": step, "arrays": arrays, "files": _file_digests(folder / STATE / str(step))})
      for older in manager.all_steps():
        if older != step:
          manager.delete(older)
    finally:
      manager.close()


def _corrupt(path: Path, what: str) -> ValueError:
  return ValueError(f"corrupt search checkpoint: {path} {what}")


def _differences(there, here, prefix: str = "") -> str:
  """'field: <there> there, <here> here' for each leaf that differs between two JSON-able dicts."""
  if not (isinstance(there, dict) and isinstance(here, dict)):
    return f"{prefix or 'config'}: {there!r} there, {here!r} here"
  parts = [_differences(there.get(name), here.get(name), f"{prefix}.{name}" if prefix else name)
           for name in sorted(set(there) | set(here)) if there.get(name) != here.get(name)]
  return ", ".join(parts)


def _read_index(folder: Path, config: dict) -> dict:
  """``search.json``, checked for its version, its fields and the run config it belongs to."""
  path = folder / INDEX
  try:
    index = json.loads(path.read_text())
  except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
    raise _corrupt(path, f"is not JSON ({type(error).__name__})") from None
  if not isinstance(index, dict) or "config" not in index:
    raise _corrupt(path, "holds no run config")
  here = provenance.to_jsonable(config)
  if index["config"] != here:
    raise ValueError(f"checkpoint in {folder} belongs to a run with another config "
                     f"({_differences(index['config'], here)}); use a new --out folder or the same arguments")
  if index.get("checkpoint_version") != CHECKPOINT_VERSION:
    raise ValueError(f"search checkpoint {folder} has no checksums (checkpoint version "
                     f"{index.get('checkpoint_version', 1)}; this version reads {CHECKPOINT_VERSION}); "
                     "start the run again in a new --out folder")
  try:
    index["step"] = int(index["step"])
    for spec in index["arrays"].values():
      spec["dtype"], spec["shape"] = np.dtype(spec["dtype"]), tuple(int(n) for n in spec["shape"])
      if not isinstance(spec["sha256"], str):
        raise TypeError
    for spec in index["files"].values():
      if not (isinstance(spec["size"], int) and isinstance(spec["sha256"], str)):
        raise TypeError
    if not {"generation", "elapsed_s"} <= set(index["arrays"]):
      raise KeyError
  except (KeyError, TypeError, ValueError, AttributeError):
    raise _corrupt(path, "lacks a valid step, arrays or files entry") from None
  return index


def _verify_files(step_folder: Path, files: dict) -> None:
  """Every file the save wrote, present with its size and sha256 (before orbax reads any of them)."""
  for name, expected in files.items():
    path = step_folder / name
    if not path.is_file():
      raise _corrupt(path, "is missing")
    if path.stat().st_size != expected["size"]:
      raise _corrupt(path, f"is truncated or grown ({path.stat().st_size} bytes, {INDEX} says {expected['size']})")
    if hashlib.sha256(path.read_bytes()).hexdigest() != expected["sha256"]:
      raise _corrupt(path, f"does not match its sha256 in {INDEX}")


def _restore_arrays(folder: Path, step: int, arrays: dict) -> dict[str, np.ndarray]:
  """The step's leaves by name, as numpy arrays of their saved dtypes, each checked against its sha256."""
  target: dict = {}
  for name, spec in arrays.items():  # the saved tree's nesting, from the leaf names
    *parents, last = name.split("/")
    node = target
    for key in parents:
      node = node.setdefault(key, {})
    node[last] = np.zeros(spec["shape"], spec["dtype"])
  restore_args = jax.tree.map(lambda leaf: ocp.RestoreArgs(restore_type=np.ndarray), target)
  step_folder = folder / STATE / str(step)
  with quiet_orbax():  # a plain checkpointer: every process reads what process 0 alone wrote
    try:
      tree = ocp.PyTreeCheckpointer().restore((step_folder / ITEM).resolve(), item=target, restore_args=restore_args)
    except Exception as error:  # orbax and tensorstore raise many types, with multi-line specs, on damage
      first_line = (str(error).strip().splitlines() or [""])[0][:200]
      raise _corrupt(step_folder, f"cannot be read ({type(error).__name__}: {first_line})") from None
  restored = named_leaves(tree)
  for name, spec in arrays.items():
    leaf = restored.get(name)
    if leaf is None or leaf.dtype != spec["dtype"] or array_digest(leaf) != spec["sha256"]:
      raise _corrupt(step_folder, f"holds an array {name!r} that does not match its sha256 in {INDEX}")
  return restored


def load(folder: Path, template_state, config: dict) -> dict:
  """Restores a snapshot; ``template_state`` (e.g. ``method.init(key)``) gives its structure.

  Every file of the step ``search.json`` names and every restored array are checked against its
  sha256 first.

  Raises:
    FileNotFoundError: no checkpoint in ``folder``.
    ValueError: a file or array is damaged or missing (one line naming it), the checkpoint predates
      checksums, or it was made by a run with another config.
  """
  folder = Path(folder)
  if not (folder / INDEX).is_file():
    if (folder / STATE).is_dir():
      raise _corrupt(folder / INDEX, "is missing")
    raise FileNotFoundError(f"no search checkpoint in {folder}")
  index = _read_index(folder, config)
  step_folder = folder / STATE / str(index["step"])
  if not step_folder.is_dir():
    raise _corrupt(step_folder, f"is missing (the step {INDEX} names)")
  _verify_files(step_folder, index["files"])
  leaves = _restore_arrays(folder, index["step"], index["arrays"])
  template_leaves, treedef = jax.tree.flatten(template_state)
  saved = [leaves[name].shape for name in (f"leaves/{i}" for i in range(len(leaves))) if name in leaves]
  if saved != [np.shape(t) for t in template_leaves]:
    raise ValueError(f"search checkpoint {folder} does not hold this method's state (arrays of shapes {saved} "
                     f"saved, the method's are {[np.shape(t) for t in template_leaves]})")
  state = [jax.numpy.asarray(leaves[f"leaves/{i}"].astype(np.asarray(t).dtype, copy=False))
           for i, t in enumerate(template_leaves)]
  logs = {name.removeprefix("logs/"): leaf.tolist() for name, leaf in leaves.items() if name.startswith("logs/")}
  logs["num_diverged"] = np.asarray(logs.get("num_diverged", []), np.int64).tolist()
  return {
      "state": jax.tree.unflatten(treedef, state),
      "generation": int(leaves["generation"]),
      "elapsed_s": float(leaves["elapsed_s"]),
      "logs": logs,
  }
