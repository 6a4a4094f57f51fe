"""gemsjax: GEMS (Genetic Multi-agent Self-play) and its baselines, jitted in JAX."""

import os


def _env_on(name: str) -> bool:
    """Whether the environment variable ``name`` says yes (1, true, yes, on)."""
    return os.environ.get(name, "0").strip().lower() in ("1", "true", "yes", "on")


# XLA's CPU intra-op (Eigen) thread pool can wedge: every worker idle, the caller
# waiting for good on a program that never finishes. Seen here in the trainer's
# init with synchronous dispatch already on (gdb: all Eigen workers parked in
# WaitForWork, the main thread in CpuPjRtRawLoadedExecutable::Execute), and
# reported for vmapped programs with the same stacks (PyAutoLabs/PyAutoFit#1528,
# avoided there by this flag). The trainer's matmuls are small, and the pool
# buys nothing measurable here (benchmarks/train_throughput.py, 2-core CPU: GEMS
# 2x64 at 256x16 161-165k steps/s either way). XLA reads XLA_FLAGS when its CPU
# client is made, so this holds if gemsjax is imported before JAX first runs;
# GEMSJAX_CPU_MULTI_THREAD_EIGEN=1, or the flag given in XLA_FLAGS, overrides it.
_EIGEN_FLAG = "--xla_cpu_multi_thread_eigen"
_xla_flags = os.environ.get("XLA_FLAGS", "")
if _EIGEN_FLAG not in _xla_flags and not _env_on("GEMSJAX_CPU_MULTI_THREAD_EIGEN"):
    os.environ["XLA_FLAGS"] = f"{_xla_flags} {_EIGEN_FLAG}=false".strip()

import jax  # noqa: E402

# The CPU client's asynchronous dispatch can lose a wake-up and leave a program
# waiting for good on an array that is never computed (jax-ml/jax#25861; seen
# here twice, in the host copy of a freshly initialised TrainState on the 2-core
# machine). The trainer dispatches a few large compiled chunks, so running them
# inline costs nothing measurable. Set before JAX's CPU client exists (it reads
# the flag once); JAX_CPU_ENABLE_ASYNC_DISPATCH=1 in the environment keeps it on.
jax.config.update("jax_cpu_enable_async_dispatch", _env_on("JAX_CPU_ENABLE_ASYNC_DISPATCH"))

from gemsjax.agent import Agent, load_agent  # noqa: E402
from gemsjax.config import PPOConfig, TrainConfig  # noqa: E402

__all__ = ["Agent", "PPOConfig", "TrainConfig", "load_agent"]
