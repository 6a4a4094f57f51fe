"""Shared pieces of the tests: the tiny run configuration and compiled calls."""

import jax

import envs_jax
from gemsjax.config import PPOConfig, TrainConfig


def tiny_config(env="pong", epochs=2, **kw) -> TrainConfig:
    """As small a run as the trainer allows: 4 scenarios, one rollout of a whole
    episode per epoch (``epoch_steps=0``: every scenario from its start, so an
    epoch's sizes and counts are known), one PPO pass of one minibatch, a 2x8
    network; no final report (a few seconds a run; tests/test_reporting.py turns
    it on)."""
    max_steps = envs_jax.make(env).spec.max_steps
    args = dict(
        env=env,
        scenarios=4,
        rollout_len=max_steps,
        rollouts_per_epoch=1,
        epoch_steps=0,
        steps=4 * max_steps * epochs,
        quiet=True,
        library_capacity=4,
        final_games=0,
        ppo=PPOConfig(hidden=(8, 8), num_minibatches=1, update_epochs=1),
    )
    args.update(kw)
    return TrainConfig(**args)


def compiled(fn, *args):
    """``fn`` jitted and compiled for ``args`` through ``Lowered.compile`` (so with
    the ``fast_compile`` fixture's CPU options)."""
    return jax.jit(fn).lower(*args).compile()


def fast_compile_env(env: dict) -> dict:
    """``env`` for a subprocess that compiles as the ``fast_compile`` fixture does:
    XLA's optimisations off and the CPU's older fusion emitters (through XLA_FLAGS,
    since the subprocess calls the jitted functions directly)."""
    flags = f"{env.get('XLA_FLAGS', '')} --xla_cpu_use_fusion_emitters=false".strip()
    return dict(env, JAX_DISABLE_MOST_OPTIMIZATIONS="1", XLA_FLAGS=flags)
