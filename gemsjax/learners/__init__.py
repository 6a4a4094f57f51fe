"""The strategy explorers behind one interface (:class:`Learner`): PPO and SAC.

``build(name, config, act_dim, env_steps_per_rollout, unroll)`` makes the learner
a run names with ``--learner``; each learner's options are its config dataclass
(``--ppo.*``, ``--sac.*``).
"""

from __future__ import annotations

from gemsjax.learners.base import Learner, LearnerState, Rollout, gae
from gemsjax.learners.ppo import PPO, PPOConfig
from gemsjax.learners.sac import SAC, SACConfig
from gemsjax.networks import Actor, SquashedActor

LEARNERS = ("ppo", "sac")
"""Registered learner names (``--learner``)."""


def build(name: str, config, act_dim: int, env_steps_per_rollout: int, unroll: int = 1) -> Learner:
    """The learner ``name`` with its (resolved) ``config``."""
    if name == "ppo":
        return PPO(config, act_dim, unroll)
    if name == "sac":
        return SAC(config, act_dim, env_steps_per_rollout, unroll)
    raise ValueError(f"unknown learner {name!r}; known: {', '.join(LEARNERS)}")


def actor_module(name: str, config, act_dim: int):
    """The policy network of learner ``name`` (what its checkpoints hold)."""
    if name == "sac":
        return SquashedActor(act_dim, tuple(config.hidden), config.activation)
    return Actor(act_dim, tuple(config.hidden), config.activation, config.init_log_std)


def arch(name: str, config) -> tuple:
    """What decides the shape and meaning of an actor's parameters: checkpoints of
    one arch stack into one batch (round robins)."""
    return (
        name,
        tuple(config.hidden),
        config.activation,
        float(getattr(config, "init_log_std", 0.0)),
    )


def actor_of_arch(arch: tuple, act_dim: int):
    """The actor module of an :func:`arch` tuple."""
    name, hidden, activation, init_log_std = arch
    if name == "sac":
        return SquashedActor(act_dim, hidden, activation)
    return Actor(act_dim, hidden, activation, init_log_std)


__all__ = [
    "actor_module",
    "actor_of_arch",
    "arch",
    "LEARNERS",
    "Learner",
    "LearnerState",
    "PPO",
    "PPOConfig",
    "Rollout",
    "SAC",
    "SACConfig",
    "build",
    "gae",
]
