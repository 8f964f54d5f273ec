"""Search checkpoints: the method state, generation count and history, saved with orbax.

A checkpoint folder holds ``state/`` (orbax PyTree) and ``search.json`` (the run
config it belongs to). Orbax finalizes its folder atomically; the JSON is written
by rename; a resume refuses a checkpoint whose config differs from the run's.

In a multi-host run (``jax.distributed``) only process 0 writes; every process
reads the same folder on resume, so it must be on a shared file system. The
state is saved as host arrays, so a run may resume on another device count.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp

from mjx_attack import provenance, sharding


def _writer() -> ocp.Checkpointer:
  if jax.process_count() == 1:
    return ocp.PyTreeCheckpointer()
  # Only process 0 saves: orbax must not wait for the others at its barriers.
  only_main = ocp.options.MultiprocessingOptions(primary_host=0, active_processes={0})
  return ocp.Checkpointer(ocp.PyTreeCheckpointHandler(), multiprocessing_options=only_main)


def save(folder: Path, snapshot: dict, config: dict) -> None:
  """Writes ``snapshot`` (from :func:`mjx_attack.search.run_search`) under ``folder`` (process 0 only)."""
  if not sharding.is_main_process():
    return
  folder.mkdir(parents=True, exist_ok=True)
  leaves = jax.tree.leaves(jax.device_get(snapshot["state"]))
  tree = {
      "leaves": {str(i): np.asarray(leaf) for i, leaf in enumerate(leaves)},
      "generation": np.int64(snapshot["generation"]),
      "elapsed_s": np.float64(snapshot["elapsed_s"]),
      "logs": {name: np.asarray(values, np.float64) for name, values in snapshot["logs"].items()},
  }
  staging = folder / "state.partial"
  shutil.rmtree(staging, ignore_errors=True)
  _writer().save(staging.resolve(), tree)
  final = folder / "state"
  old = folder / "state.old"
  if final.exists():
    shutil.rmtree(old, ignore_errors=True)
    final.rename(old)
  staging.rename(final)
  shutil.rmtree(old, ignore_errors=True)
  provenance.write_json(folder / "search.json", {"config": config, "generation": int(snapshot["generation"])})


def load(folder: Path, template_state, config: dict) -> dict:
  """Restores a snapshot; ``template_state`` (e.g. ``method.init(key)``) gives its structure.

  Raises:
    FileNotFoundError: no checkpoint in ``folder``.
    ValueError: the checkpoint is corrupt or was made by a run with another config.
  """
  state_folder = folder / "state"
  if not state_folder.is_dir() and (folder / "state.old").is_dir():
    state_folder = folder / "state.old"  # a save died between its two renames: the previous one is whole
  if not (folder / "search.json").is_file() or not state_folder.is_dir():
    raise FileNotFoundError(f"no search checkpoint in {folder}")
  try:
    saved = json.loads((folder / "search.json").read_text())
  except json.JSONDecodeError as error:
    raise ValueError(f"corrupt search checkpoint {folder}: search.json is not JSON ({error})") from None
  if saved.get("config") != provenance.to_jsonable(config):
    raise ValueError(f"checkpoint in {folder} belongs to a run with another config; "
                     "use a new --out folder or the same arguments")
  try:
    tree = ocp.PyTreeCheckpointer().restore(state_folder.resolve())
    template_leaves, treedef = jax.tree.flatten(template_state)
    leaves = [np.asarray(tree["leaves"][str(i)]).astype(np.asarray(t).dtype).reshape(np.shape(t))
              for i, t in enumerate(template_leaves)]
  except Exception as error:  # orbax raises many types on damaged files
    raise ValueError(f"corrupt search checkpoint {folder}: {type(error).__name__}: {error}") from None
  logs = {name: np.asarray(values).tolist() for name, values in tree["logs"].items()}
  logs["num_diverged"] = np.asarray(logs.get("num_diverged", []), np.int64).tolist()
  return {
      "state": jax.tree.unflatten(treedef, [jax.numpy.asarray(leaf) for leaf in leaves]),
      "generation": int(tree["generation"]),
      "elapsed_s": float(tree["elapsed_s"]),
      "logs": logs,
  }
