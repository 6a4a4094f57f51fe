"""Shared pieces of the tests: the tiny run configuration and compiled calls."""

import os
import subprocess
import sys

import jax

import envs_jax
from gemsjax.config import PPOConfig, TrainConfig

FULL_COMPILE = os.environ.get("GEMSJAX_TEST_FULL_COMPILE", "") == "1"
"""GEMSJAX_TEST_FULL_COMPILE=1 compiles every test's programs as a user's run does
(XLA's optimisations on, today's CPU fusion emitters): the check that the fast
settings of tests/conftest.py hide nothing (docs/install.md, "The tests")."""

FAST_XLA_FLAG = "--xla_cpu_use_fusion_emitters=false"
"""XLA CPU's older fusion emitters: the MLIR fusion emitters take most of a small
CPU's compile time (numerics within the tests' tolerances)."""


def xla_takes(flag: str) -> bool:
    """Whether this XLA takes ``flag`` in XLA_FLAGS (an unknown one aborts the
    process): asked once, in a subprocess, by the first process; xdist's workers
    and the tests' subprocesses inherit the answer through the environment."""
    answer = os.environ.get("GEMSJAX_TEST_XLA_TAKES_FLAG")
    if answer is None:
        flags = f"{os.environ.get('XLA_FLAGS', '')} {flag}".strip()
        probe = subprocess.run(
            [sys.executable, "-c", "import jax; jax.devices()"],
            env=dict(os.environ, XLA_FLAGS=flags),
            capture_output=True,
        )
        answer = os.environ["GEMSJAX_TEST_XLA_TAKES_FLAG"] = str(int(probe.returncode == 0))
    return answer == "1"


def tiny_config(env="pong", epochs=2, **kw) -> TrainConfig:
    """As small a run as the trainer allows: 4 scenarios, one rollout of a whole
    episode per epoch (``epoch_steps=0``: every scenario from its start, so an
    epoch's sizes and counts are known), one PPO pass of one minibatch, a 2x8
    network; no final report, TensorBoard files or curves.png (a few seconds a
    run; tests/test_reporting.py turns them on)."""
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
        tensorboard=False,
        curves=False,
        ppo=PPOConfig(hidden=(8, 8), num_minibatches=1, update_epochs=1),
    )
    args.update(kw)
    return TrainConfig(**args)


def compiled(fn, *args):
    """``fn`` jitted and compiled ahead of time for ``args``."""
    return jax.jit(fn).lower(*args).compile()


def fast_compile_env(env: dict) -> dict:
    """``env`` for a subprocess that compiles as the tests do (tests/conftest.py):
    XLA's optimisations off and the CPU's older fusion emitters (unchanged under
    GEMSJAX_TEST_FULL_COMPILE=1)."""
    if FULL_COMPILE:
        return env
    env = dict(env, JAX_DISABLE_MOST_OPTIMIZATIONS="1")
    if xla_takes(FAST_XLA_FLAG):
        env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {FAST_XLA_FLAG}".strip()
    return env
