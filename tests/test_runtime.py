"""Process-wide settings that importing gemsjax makes: synchronous CPU dispatch
(jax-ml/jax#25861 hangs), unless the user's environment says otherwise."""

import os
import subprocess
import sys

import pytest

PROBE = (
    "import gemsjax, jax.numpy as jnp; from jax._src import xla_bridge as xb; "
    "assert float(jnp.ones(3).sum()) == 3.0; print(xb._CPU_ENABLE_ASYNC_DISPATCH.value)"
)


@pytest.mark.parametrize("env_value, expected", [(None, "False"), ("1", "True"), ("0", "False")])
def test_cpu_dispatch_is_synchronous_unless_the_environment_says(env_value, expected):
    env = {k: v for k, v in os.environ.items() if k != "JAX_CPU_ENABLE_ASYNC_DISPATCH"}
    if env_value is not None:
        env["JAX_CPU_ENABLE_ASYNC_DISPATCH"] = env_value
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip().splitlines()[-1] == expected
