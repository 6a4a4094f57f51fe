"""GenOpt: the evolved open-loop opponent (paper 3.4).

A GenOpt table is ``L_max`` rows of ``(hold duration, action)`` plus a length
``1 <= length <= L_max``. Row ``k`` covers the steps ``[start_k, end_k)`` with
``end_k = hold_0 + ... + hold_k`` and ``start_k = end_{k-1}`` (``start_0 = 0``):
the paper's ``(t_k, a_k)`` list with ``t_k = start_k``. Holds are at least 1, so
the intervals are never empty and any crossover of rows is again a valid table.

``t`` is the 0-based step index within the episode (the env's ``state.t`` before
the step). After the last valid row's interval ends (``t >= end_{length-1}``) the
last valid row's action holds until the episode ends; a negative ``t`` plays row 0.
Padding rows past ``length`` are never played.

The action is ``[action_dim] = [team_size * act_dim]``: slot ``j`` of the opponent
side plays columns ``j*act_dim:(j+1)*act_dim`` (``reshape(team_size, act_dim)``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gemsjax.genome import GenOptTable, Scenarios


def row_at(hold: jax.Array, length, t) -> jax.Array:
    """int32: the row of a table (``hold [L_max]``) played at step ``t``."""
    hold = jnp.asarray(hold, jnp.int32)
    ends = jnp.cumsum(hold)
    done = jnp.sum((ends <= jnp.asarray(t, jnp.int32)).astype(jnp.int32))
    last = jnp.clip(jnp.asarray(length, jnp.int32), 1, hold.shape[-1]) - 1
    return jnp.minimum(done, last)


def action_at(table, length, t) -> jax.Array:
    """The action ``[action_dim]`` a table ``(hold [L_max], action [L_max, A])``
    plays at step ``t`` (scalars ``length`` and ``t``; ``vmap`` for batches)."""
    hold, action = table
    return jnp.take(action, row_at(hold, length, t), axis=0)


def scenario_actions(scenarios: Scenarios, t) -> jax.Array:
    """GenOpt actions ``[M, action_dim]`` of every scenario at its step ``t``
    (an int ``[M]``, or a scalar for all)."""
    t = jnp.broadcast_to(jnp.asarray(t, jnp.int32), scenarios.genopt_length.shape)
    return jax.vmap(action_at)(scenarios.genopt_table, scenarios.genopt_length, t)


def episode_actions(table, length, num_steps: int) -> jax.Array:
    """The whole open-loop plan ``[num_steps, action_dim]`` of one table."""
    return jax.vmap(lambda t: action_at(table, length, t))(jnp.arange(num_steps))


__all__ = ["GenOptTable", "action_at", "episode_actions", "row_at", "scenario_actions"]
