"""Process-wide settings that the command line makes (``configure_runtime``):
synchronous CPU dispatch (jax-ml/jax#25861 hangs), no multithreaded Eigen pool and
no concurrency-optimized scheduler (their wedges), unless the user's environment
says otherwise; importing gemsjax makes none."""

import os
import subprocess
import sys

import pytest

PROBE = (
    "import gemsjax.cli as c; c.configure_runtime(); import jax.numpy as jnp; "
    "from jax._src import xla_bridge as xb; "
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


EIGEN_PROBE = (
    "import os, gemsjax.cli as c; c.configure_runtime(); import jax, jax.numpy as jnp; "
    "x = jnp.ones((64, 64)); assert float((x @ x).sum()) == 64.0 ** 3; "
    "print(os.environ.get('XLA_FLAGS', ''))"
)


EIGEN_OFF = "--xla_cpu_multi_thread_eigen=false"
SCHED_OFF = "--xla_cpu_enable_concurrency_optimized_scheduler=false"


@pytest.mark.parametrize(
    "xla_flags, keep, expected",
    [
        (None, {}, f"{EIGEN_OFF} {SCHED_OFF}"),
        (
            "--xla_force_host_platform_device_count=2",
            {},
            f"--xla_force_host_platform_device_count=2 {EIGEN_OFF} {SCHED_OFF}",
        ),
        (
            "--xla_cpu_multi_thread_eigen=true",
            {},
            f"--xla_cpu_multi_thread_eigen=true {SCHED_OFF}",
        ),
        (
            "--xla_cpu_enable_concurrency_optimized_scheduler=true",
            {},
            f"--xla_cpu_enable_concurrency_optimized_scheduler=true {EIGEN_OFF}",
        ),
        (None, {"GEMSJAX_CPU_MULTI_THREAD_EIGEN": "1"}, SCHED_OFF),
        (None, {"GEMSJAX_CPU_CONCURRENT_SCHEDULER": "1"}, EIGEN_OFF),
        (
            None,
            {"GEMSJAX_CPU_MULTI_THREAD_EIGEN": "1", "GEMSJAX_CPU_CONCURRENT_SCHEDULER": "yes"},
            "",
        ),
    ],
)
def test_cpu_flags_are_off_unless_the_environment_says(xla_flags, keep, expected):
    env = {
        k: v
        for k, v in os.environ.items()
        if k
        not in ("XLA_FLAGS", "GEMSJAX_CPU_MULTI_THREAD_EIGEN", "GEMSJAX_CPU_CONCURRENT_SCHEDULER")
    }
    if xla_flags is not None:
        env["XLA_FLAGS"] = xla_flags
    env.update(keep)
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run(
        [sys.executable, "-c", EIGEN_PROBE], env=env, capture_output=True, text=True, check=True
    )
    lines = out.stdout.strip().splitlines()
    assert (lines[-1] if lines else "") == expected


def test_importing_gemsjax_changes_nothing_about_jax():
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS",)}
    env["JAX_PLATFORMS"] = "cpu"
    probe = (
        "import os, gemsjax, gemsjax.trainer, gemsjax.evaluation, jax; "
        "from jax._src import xla_bridge as xb; "
        "print(repr(os.environ.get('XLA_FLAGS')), xb._CPU_ENABLE_ASYNC_DISPATCH.value)"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip().splitlines()[-1] == "None True"


def _wedge_probe(env_name, scenarios, steps, seeds):
    return (
        "import gemsjax.cli as c; c.configure_runtime(); import jax; "
        "from gemsjax import trainer; from gemsjax.config import TrainConfig, resolve; "
        f"cfg = resolve(TrainConfig(env={env_name!r}, algo='gems', scenarios={scenarios}, "
        f"steps={steps}, num_seeds={seeds})); "
        f"s = trainer.init_states(trainer.make_learner(cfg), range({seeds})); "
        "jax.block_until_ready(s); print('made')"
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    "env_name,scenarios,steps,seeds,runs",
    [
        # With XLA's concurrency-optimized scheduler on, this program wedged in 6
        # of 10 fresh processes on a 2-core CPU.
        ("pong", 200, 200_000, 10, 3),
        # Vmapped over the seeds, this one wedged in every fresh process whatever
        # the flags; init_states makes each seed's state on its own.
        ("simple_adversary", 50, 500_000, 5, 2),
    ],
)
def test_the_states_that_wedged_the_cpu_client_are_made(env_name, scenarios, steps, seeds, runs):
    """States whose program wedged XLA's CPU client for good (docs/architecture.md):
    each fresh process in a row must finish well inside the bound (about 10 s
    each on a 2-core CPU)."""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS",)}
    env["JAX_PLATFORMS"] = "cpu"
    probe = _wedge_probe(env_name, scenarios, steps, seeds)
    for _ in range(runs):
        try:
            out = subprocess.run(
                [sys.executable, "-c", probe],
                env=env,
                capture_output=True,
                text=True,
                timeout=120,
            )
        except subprocess.TimeoutExpired:
            pytest.fail("making the states wedged the CPU client (no result in 120 s)")
        assert out.returncode == 0, out.stderr[-2000:]
        assert out.stdout.strip().splitlines()[-1] == "made"


DETERMINISTIC_PROBE = """
import os, sys
import gemsjax.cli as c
from gemsjax import run
from gemsjax.config import TrainConfig
c.configure_runtime()

class Stop(Exception):
    pass

def stop(cfg):  # the first step after the flag: nothing has computed yet
    raise Stop(os.environ.get("XLA_FLAGS", ""))

run.check_available = stop
config = TrainConfig(env="pong", steps=10_000, deterministic=sys.argv[1] != "0")
if sys.argv[1] == "resume":  # a deterministic run resumed without the flag
    os.makedirs(sys.argv[2] + "/run")
    with open(sys.argv[2] + "/run/config.json", "w") as f:
        f.write(config.to_json())
    config = TrainConfig(resume=sys.argv[2] + "/run")
try:
    run.train(config)
except Stop as e:
    print("flags:", e)
except Exception:  # the resume finds no checkpoint; the flag came before that
    print("flags:", os.environ.get("XLA_FLAGS", ""))
import jax.numpy as jnp
assert float(jnp.ones(3).sum()) == 3.0
from gemsjax import parallel
try:
    parallel.use_deterministic_ops()
    print("late: accepted")
except ValueError as e:
    print("late:", "already computed" in str(e))
"""


@pytest.mark.parametrize("mode", ["1", "0", "resume"])
def test_deterministic_sets_xlas_flag_before_jax_starts_and_refuses_after(mode, tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run(
        [sys.executable, "-c", DETERMINISTIC_PROBE, mode, str(tmp_path)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.splitlines()
    on = mode != "0"
    flags = next(line for line in out if line.startswith("flags:"))
    assert ("--xla_gpu_deterministic_ops=true" in flags) == on
    # After JAX has computed, the flag would be ignored: an error, unless it is
    # already in XLA_FLAGS (then nothing to do).
    assert out[-1] == ("late: accepted" if on else "late: True")


def test_deterministic_refuses_a_contrary_xla_flag(monkeypatch):
    from gemsjax import parallel

    monkeypatch.setenv("XLA_FLAGS", "--xla_gpu_deterministic_ops=false")
    with pytest.raises(ValueError, match="sets the flag otherwise"):
        parallel.use_deterministic_ops()
    monkeypatch.setenv("XLA_FLAGS", parallel.DETERMINISTIC_FLAG)
    parallel.use_deterministic_ops()  # already on: nothing to do, even after JAX started
