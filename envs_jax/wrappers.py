"""Wrappers over the environment contract of :mod:`envs_jax.base`."""

from __future__ import annotations

from typing import Any

import jax
from flax import struct

from envs_jax.base import Env, EnvSpec


@struct.dataclass
class AutoResetState:
    env_state: Any
    psi: jax.Array  # the scenario every restart of this env slot uses


class AutoReset:
    """Restart a finished episode from the *same* ``psi`` (a curriculum keeps one
    scenario for a whole rollout).

    ``step`` returns the first observation of the new episode when ``done``; the
    observation that ended the episode is kept in ``info["terminal_obs"]``. Rewards,
    ``done``, ``info["outcome"]``, ``info["terminated"]`` (decided by the game's
    rules) and ``info["truncated"]`` (the time limit) are those of the finished
    step, so a learner can bootstrap on truncation and not on termination.
    """

    def __init__(self, env: Env):
        self.env = env

    @property
    def spec(self) -> EnvSpec:
        return self.env.spec

    def ego_mask(self, psi):
        return self.env.ego_mask(psi)

    def reset(self, key, psi):
        psi = self.env.spec.clip_psi(psi)
        state, obs = self.env.reset(key, psi)
        return AutoResetState(state, psi), obs

    def step(self, key, state: AutoResetState, action):
        env_state, obs, reward, done, info, terminal_obs = self.env.step_autoreset(
            key, state.env_state, action, state.psi
        )
        info = dict(info)
        info["terminal_obs"] = terminal_obs
        return AutoResetState(env_state, state.psi), obs, reward, done, info
