"""Networks (paper C.2) and the Gaussian policies on top of them.

Every actor module maps observations to ``(mean, log_std)`` of a diagonal
Gaussian and says by its ``squash`` attribute how a sample becomes an action:
PPO's :class:`Actor` bounds its mean with tanh and leaves the clipping to [-1, 1]
to the game; SAC's :class:`SquashedActor` passes the sample through tanh (Haarnoja
et al. 2018, appendix C). :func:`policy_action` is the one place that turns either
into an action, so the library, the opponents, evaluation and rendering play any
learner's checkpoints the same way.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

_ACTIVATIONS = {"relu": nn.relu, "tanh": jnp.tanh}
# log(2 pi) rounded to float32, the precision the policy computes in (no JAX call at
# import: the command line sets JAX's runtime flags before JAX starts).
LOG_2PI = float(np.float32(math.log(2.0 * math.pi)))


class MLP(nn.Module):
    hidden: Sequence[int]
    out: int
    activation: str = "relu"
    out_scale: float = 1.0

    @nn.compact
    def __call__(self, x):
        act = _ACTIVATIONS[self.activation]
        for width in self.hidden:
            x = act(nn.Dense(width, kernel_init=nn.initializers.orthogonal(jnp.sqrt(2.0)))(x))
        return nn.Dense(self.out, kernel_init=nn.initializers.orthogonal(self.out_scale))(x)


class Actor(nn.Module):
    """PPO's policy: MLP with a tanh-bounded action mean (paper C.2) and a learned,
    state-independent log standard deviation."""

    squash = False  # a sample is the action (the game clips it to [-1, 1])

    act_dim: int
    hidden: Sequence[int] = (256, 256)
    activation: str = "relu"
    init_log_std: float = -0.5

    @nn.compact
    def __call__(self, obs):
        mean = jnp.tanh(MLP(self.hidden, self.act_dim, self.activation, 0.01)(obs))
        log_std = self.param(
            "log_std", nn.initializers.constant(self.init_log_std), (self.act_dim,)
        )
        return mean, jnp.broadcast_to(log_std, mean.shape)


LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
"""SAC's log standard deviation range (OpenAI Spinning Up's and SB3's)."""


class SquashedActor(nn.Module):
    """SAC's policy: an MLP giving a state-dependent Gaussian whose sample is
    squashed by tanh into [-1, 1] (the paper's tanh output layer, C.2)."""

    act_dim: int
    hidden: Sequence[int] = (256, 256)
    activation: str = "relu"

    squash = True

    @nn.compact
    def __call__(self, obs):
        out = MLP(self.hidden, 2 * self.act_dim, self.activation, 0.01)(obs)
        mean, log_std = jnp.split(out, 2, axis=-1)
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


class DoubleQ(nn.Module):
    """SAC's twin Q networks (Fujimoto et al. 2018's clipped double Q): two MLPs
    over ``[obs, action]``, returning both estimates ``[2, ...]``. The two are one
    module vmapped over a leading parameter axis, so each layer of both is one
    batched matrix product (half the kernels of two separate MLPs, which matters
    where an update is latency-bound, as SAC's are on a GPU)."""

    hidden: Sequence[int] = (256, 256)
    activation: str = "relu"

    @nn.compact
    def __call__(self, obs, action):
        x = jnp.concatenate([obs, action], axis=-1)
        twins = nn.vmap(
            MLP,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=None,
            out_axes=0,
            axis_size=2,
        )
        return twins(self.hidden, 1, self.activation, 1.0)(x)[..., 0]


class Critic(nn.Module):
    hidden: Sequence[int] = (256, 256)
    activation: str = "relu"

    @nn.compact
    def __call__(self, obs):
        return MLP(self.hidden, 1, self.activation, 1.0)(obs)[..., 0]


def gaussian_log_prob(x, mean, log_std):
    """Log density of a diagonal Gaussian, summed over the last axis."""
    z = (x - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z * z - log_std - 0.5 * LOG_2PI, axis=-1)


def gaussian_entropy(log_std):
    return jnp.sum(log_std + 0.5 * (1.0 + LOG_2PI), axis=-1)


def sample_action(key, mean, log_std):
    """Pre-squash Gaussian sample and its log-probability; the environment clips
    actions to [-1, 1] (the log-probability is of the unclipped sample)."""
    raw = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    return raw, gaussian_log_prob(raw, mean, log_std)


def policy_action(actor, mean, log_std, key=None):
    """The action of ``actor`` (its ``squash`` decides) from its output: the
    deterministic action without a key, a sample with one."""
    x = mean if key is None else mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    return jnp.tanh(x) if actor.squash else x


def squashed_sample(key, mean, log_std):
    """A tanh-squashed Gaussian sample and its log-probability, with the change
    of variables written stably (Spinning Up's SAC:
    ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))``)."""
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    log_prob = gaussian_log_prob(u, mean, log_std)
    log_prob = log_prob - jnp.sum(2.0 * (math.log(2.0) - u - jax.nn.softplus(-2.0 * u)), -1)
    return jnp.tanh(u), log_prob
