"""JAX's persistent compilation cache for the command-line tools (on by default, location configurable).

An MJX step loop takes 20-60 s to compile; with the cache a second launch of the
same search loads it from disk. The library itself never turns the cache on:
only the CLIs call :func:`enable_compilation_cache`.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

ENV_VAR = "MJX_ATTACK_CACHE"  # a folder, or 'off'
DEFAULT_DIR = Path.home() / ".cache" / "mjx_attack" / "jax"


def enable_compilation_cache(path: str | Path | None = None) -> Path | None:
  """Turns JAX's persistent compilation cache on in ``path`` (default: ``$MJX_ATTACK_CACHE`` or
  ``~/.cache/mjx_attack/jax``); ``'off'`` leaves it off. Returns the folder used, or None."""
  chosen = str(path) if path is not None else os.environ.get(ENV_VAR, str(DEFAULT_DIR))
  if chosen.lower() == "off":
    return None
  folder = Path(chosen).expanduser()
  folder.mkdir(parents=True, exist_ok=True)
  jax.config.update("jax_compilation_cache_dir", str(folder))
  jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
  jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
  return folder
