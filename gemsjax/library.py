"""The opponent library: past ego policies in one fixed-capacity stacked buffer.

Only the actor's parameters are stored (an opponent never needs the critic). A
run's capacity is by default every checkpoint it writes
(:func:`gemsjax.config.library_slots`), so slot ``k - 1`` holds the checkpoint
of epoch ``k - 1`` for good. A smaller capacity makes the buffer a ring: once
``capacity`` checkpoints are in, each new one replaces the oldest. A scenario's
opponent gene ``i_pi = k >= 1`` names the k-th *slot* (``k - 1`` in the arrays),
so with a full ring an old gene plays whichever checkpoint now sits in its slot.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Library:
    params: Any  # actor parameters, every leaf with a leading [capacity] axis
    size: jax.Array  # int32: slots filled (<= capacity)
    added: jax.Array  # int32: checkpoints ever added (next slot = added % capacity)

    @property
    def capacity(self) -> int:
        return jax.tree.leaves(self.params)[0].shape[0]


def init_library(actor_params, capacity: int) -> Library:
    """A library holding ``actor_params`` as its first checkpoint."""
    params = jax.tree.map(lambda x: jnp.broadcast_to(x, (capacity,) + x.shape).copy(), actor_params)
    return Library(params, jnp.ones((), jnp.int32), jnp.ones((), jnp.int32))


def add(library: Library, actor_params) -> Library:
    """``library`` with ``actor_params`` in its next slot (the oldest, once full)."""
    return add_if(library, actor_params, jnp.asarray(True))


def add_if(library: Library, actor_params, due: jax.Array) -> Library:
    """:func:`add` where ``due`` (a bool scalar) holds, else ``library``; one slot
    is written either way (the old row back when not due), so under a vmap over
    seeds no select over the whole buffer is made."""
    slot = library.added % library.capacity
    params = jax.tree.map(
        lambda buf, x: buf.at[slot].set(jnp.where(due, x, buf[slot])), library.params, actor_params
    )
    step = jnp.asarray(due).astype(jnp.int32)
    return Library(
        params,
        jnp.minimum(library.size + step, library.capacity),
        library.added + step,
    )


def gather(library: Library, opponent: jax.Array):
    """Parameters for opponent genes ``opponent`` (any shape; 0, GenOpt, maps to slot
    0, whose result the caller discards)."""
    slot = jnp.clip(opponent - 1, 0, library.capacity - 1)
    return jax.tree.map(lambda buf: buf[slot], library.params)


def written_since(library: Library, since) -> tuple[jax.Array, jax.Array]:
    """The slots the checkpoints after the first ``since`` went to: bool
    ``[capacity]`` each, ``(written, replaced)``. ``written``: a checkpoint numbered
    ``since .. added - 1`` (0-based) went there; ``replaced``: one of those
    overwrote an older checkpoint (a ring past its capacity), so whatever was
    learnt about the slot's old occupant is stale. A curriculum that keeps
    per-slot state compares its last ``added`` with the library's now: a
    generation may add several checkpoints (``--checkpoint-steps``) or none."""
    cap = library.capacity
    offset = (jnp.arange(cap) - since) % cap  # first write to each slot is since + offset
    written = offset < library.added - since
    first = since + offset
    last = first + cap * ((library.added - 1 - first) // cap)
    return written, written & (last >= cap)
