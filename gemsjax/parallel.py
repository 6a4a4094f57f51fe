"""Spreading training over several devices (and hosts) with ``jax.sharding``.

Two placements, chosen by :func:`placement`:

- ``"seeds"``: when the number of seeds divides evenly over the devices, every
  leaf of the stacked ``TrainState`` is split along its leading seed axis. Each
  device trains its own seeds; nothing crosses devices (perfect data
  independence, the cheapest placement).
- ``"batch"``: otherwise (typically one seed on several devices) the curriculum's
  scenario axis ``M`` of every per-env array is split over the devices, the train
  state (parameters, optimizer, library, curriculum) is replicated, and XLA's
  SPMD partitioner turns the PPO loss's means over the batch into all-reduces, so
  the gradients are averaged over devices and every device applies the same
  update. The genetic step sees the gathered per-scenario results, so the
  curriculum stays identical on every device.

On one device there is no mesh and the program is exactly the single-device one.

Several hosts: start the same command on every host with
``--distributed`` (see :func:`initialize_distributed`); ``jax.devices()`` then
lists every host's devices and the placements above span them.
"""

from __future__ import annotations

import os

import jax
import numpy as np
from jax._src import xla_bridge  # the one place JAX says whether its backends exist
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "devices"


def initialize_distributed() -> None:
    """``jax.distributed.initialize()`` from the standard variables
    ``JAX_COORDINATOR_ADDRESS`` (host:port of process 0), ``JAX_NUM_PROCESSES``
    and ``JAX_PROCESS_ID``; on managed clusters (SLURM, TPU pods) JAX finds them
    itself when they are unset."""
    kwargs = {}
    if "JAX_COORDINATOR_ADDRESS" in os.environ:
        kwargs = dict(
            coordinator_address=os.environ["JAX_COORDINATOR_ADDRESS"],
            num_processes=int(os.environ["JAX_NUM_PROCESSES"]),
            process_id=int(os.environ["JAX_PROCESS_ID"]),
        )
    jax.distributed.initialize(**kwargs)


DETERMINISTIC_FLAG = "--xla_gpu_deterministic_ops=true"


def use_deterministic_ops() -> None:
    """XLA's deterministic GPU kernels (``--xla_gpu_deterministic_ops``): reductions
    and scatters in a fixed order, so two runs of one program and seed give the same
    bytes. XLA reads the flag when JAX makes its backends (its first computation);
    a flag added after that would change nothing, so that is an error. A no-op
    where XLA_FLAGS already has it; CPU programs are deterministic either way."""
    flags = os.environ.get("XLA_FLAGS", "")
    if DETERMINISTIC_FLAG in flags:
        return
    if "--xla_gpu_deterministic_ops" in flags:
        raise ValueError(f"--deterministic: XLA_FLAGS={flags!r} sets the flag otherwise")
    if xla_bridge.backends_are_initialized():
        raise ValueError(
            "--deterministic: JAX has already computed something in this process, so "
            "XLA would ignore the flag; start a fresh process, or set "
            f"XLA_FLAGS={DETERMINISTIC_FLAG} before it starts"
        )
    os.environ["XLA_FLAGS"] = f"{flags} {DETERMINISTIC_FLAG}".strip()


def make_mesh(num_devices: int | None) -> Mesh | None:
    """A 1-D mesh over the first ``num_devices`` devices (None or 0: all); None for
    a single device."""
    devices = jax.devices()
    n = len(devices) if not num_devices else num_devices
    if n > len(devices):
        raise ValueError(f"--devices {n}: only {len(devices)} device(s) visible ({devices})")
    if n == 1:
        return None
    return Mesh(np.array(devices[:n]), (AXIS,))


def placement(mesh: Mesh | None, num_seeds: int, num_scenarios: int) -> str | None:
    if mesh is None:
        return None
    n = mesh.size
    if num_seeds % n == 0:
        return "seeds"
    if num_scenarios % n == 0:
        return "batch"
    raise ValueError(
        f"cannot spread {num_seeds} seed(s) x {num_scenarios} scenarios over {n} devices: "
        "make --num-seeds or --scenarios a multiple of the device count, or set --devices"
    )


def state_sharding(mesh: Mesh | None, how: str | None):
    """Sharding of the stacked train state (and of the chunk's metrics)."""
    if mesh is None:
        return None
    spec = PartitionSpec(AXIS) if how == "seeds" else PartitionSpec()
    return NamedSharding(mesh, spec)


def shard_scenarios(x, mesh: Mesh | None, how: str | None):
    """Constrain every leaf of ``x`` (leading axis ``M``) to be split over devices
    when the batch is the placement; identity otherwise."""
    if how != "batch":
        return x
    sharding = NamedSharding(mesh, PartitionSpec(AXIS))
    return jax.tree.map(lambda a: jax.lax.with_sharding_constraint(a, sharding), x)


def to_host(tree):
    """NumPy copies of (possibly sharded, possibly multi-host) arrays."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.tree.map(np.asarray, tree)


def is_writer() -> bool:
    """Only process 0 writes the run folder."""
    return jax.process_index() == 0
