"""Training spread over several devices gives the single-device result.

Runs in a subprocess with two fake CPU devices (XLA reads
``--xla_force_host_platform_device_count`` only at start-up)."""

import json
import os
import subprocess
import sys
import textwrap

import pytest
from helpers import fast_compile_env

SCRIPT = textwrap.dedent(
    """
    import json, sys
    import jax, numpy as np
    from gemsjax import parallel, trainer
    from gemsjax.config import PPOConfig, TrainConfig, resolve

    assert jax.device_count() == 2, jax.devices()
    out = {}
    for seeds in (2, 1):
        # A pool of envs (--epoch-steps): 2 rollouts of 75 steps a generation, the
        # pool's episodes carried from the first generation into the second.
        cfg = resolve(TrainConfig(scenarios=8, rollout_len=75, num_seeds=seeds,
                                  epoch_steps=8 * 75 * 2,
                                  ppo=PPOConfig(hidden=(16, 16), num_minibatches=2,
                                                update_epochs=1)))
        assert cfg.rollouts_per_epoch == 2
        results = []
        for mesh in (None, parallel.make_mesh(2)):
            learner = trainer.make_learner(cfg, mesh=mesh)
            states = trainer.init_states(learner, range(seeds))
            states, metrics = trainer.make_chunk(learner, 2)(states)
            leaf = jax.tree.leaves(states.params)[0]
            loss = np.asarray(metrics.learner["value_loss"])
            results.append((parallel.to_host(states.params), loss,
                            str(learner.placement), len(leaf.sharding.device_set)))
        (p1, m1, _, _), (p2, m2, how, ndev) = results
        diff = max(float(np.abs(a - b).max())
                   for a, b in zip(jax.tree.leaves(p1), jax.tree.leaves(p2)))
        out[str(seeds)] = dict(placement=how, devices=ndev, param_diff=diff,
                               loss_diff=float(np.abs(m1 - m2).max()))
    print("RESULT", json.dumps(out))
    """
)


@pytest.fixture(scope="module")
def two_device_results():
    env = fast_compile_env(dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2"))
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [s for s in proc.stdout.splitlines() if s.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT ") :])


def test_seeds_split_over_devices_match_one_device(two_device_results):
    r = two_device_results["2"]
    assert r["placement"] == "seeds" and r["devices"] == 2
    assert r["param_diff"] < 1e-5 and r["loss_diff"] < 1e-5


def test_batch_split_over_devices_matches_one_device(two_device_results):
    r = two_device_results["1"]
    assert r["placement"] == "batch" and r["devices"] == 2
    assert r["param_diff"] < 1e-4 and r["loss_diff"] < 1e-4


def test_placement_rules():
    from gemsjax import parallel

    class FakeMesh:
        size = 4

    assert parallel.placement(None, 3, 5) is None
    assert parallel.placement(FakeMesh(), 8, 5) == "seeds"
    assert parallel.placement(FakeMesh(), 3, 200) == "batch"
    with pytest.raises(ValueError, match="cannot spread"):
        parallel.placement(FakeMesh(), 3, 5)
    with pytest.raises(ValueError, match="only 1 device"):
        parallel.make_mesh(3)
