"""gemsjax: GEMS (Genetic Multi-agent Self-play) and its baselines, jitted in JAX."""

import os

import jax

# The CPU client's asynchronous dispatch can lose a wake-up and leave a program
# waiting for good on an array that is never computed (jax-ml/jax#25861; seen
# here twice, in the host copy of a freshly initialised TrainState on the 2-core
# machine). The trainer dispatches a few large compiled chunks, so running them
# inline costs nothing measurable. Set before JAX's CPU client exists (it reads
# the flag once); JAX_CPU_ENABLE_ASYNC_DISPATCH=1 in the environment keeps it on.
_async = os.environ.get("JAX_CPU_ENABLE_ASYNC_DISPATCH", "0").strip().lower()
jax.config.update("jax_cpu_enable_async_dispatch", _async in ("1", "true", "yes", "on"))

from gemsjax.agent import Agent, load_agent  # noqa: E402
from gemsjax.config import PPOConfig, TrainConfig  # noqa: E402

__all__ = ["Agent", "PPOConfig", "TrainConfig", "load_agent"]
