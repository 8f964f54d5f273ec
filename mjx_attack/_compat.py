"""Compatibility shims between brax 0.14 and the JAX releases we support (0.10, 0.11).

brax 0.14.2's ``ppo.train`` (and ``brax.training.pmap``) still call
``jax.device_put_replicated``, which JAX removed in 0.10. JAX's pmap migration
guide gives its replacement: stack the value once per device and ``device_put``
it with a sharding that splits the leading axis across those devices.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import numpy as np


def device_put_replicated(value, devices: Sequence[jax.Device]):
  """Drop-in for the removed ``jax.device_put_replicated``: a leading device axis."""
  devices = list(devices)
  mesh = jax.sharding.Mesh(np.array(devices), ("devices",))
  sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("devices"))

  def put(leaf):
    leaf = np.asarray(leaf) if not isinstance(leaf, jax.Array) else leaf
    stacked = jax.numpy.stack([leaf] * len(devices))
    return jax.device_put(stacked, sharding)

  return jax.tree.map(put, value)


def install_brax_compat() -> None:
  """Makes brax's training code run on this JAX. Idempotent; call before ``ppo.train``."""
  if not hasattr(jax, "device_put_replicated"):
    jax.device_put_replicated = device_put_replicated
