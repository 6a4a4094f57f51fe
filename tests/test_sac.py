"""SAC against references: its losses and target against a NumPy computation on a
fixed batch, the temperature's direction, the targets' Polyak step, the replay
ring (properties), the soft-value regret; every method trains with SAC end to
end, resumes exactly, and SAC GEMS learns Pong on a small budget."""

import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import tiny_config
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from gemsjax import evaluation, load_agent
from gemsjax.config import TrainConfig, resolve
from gemsjax.learners import SAC, SACConfig, replay
from gemsjax.learners.base import Rollout
from gemsjax.networks import squashed_sample
from gemsjax.run import train

OBS, ACT = 3, 2
CFG = SACConfig(hidden=(8, 8), activation="relu", batch_size=16, replay_size=64, tau=0.1)


def _mlp_np(params, x):
    """A flax MLP's forward pass in NumPy (Dense layers in order, ReLU between)."""
    layers = params["params"]
    names = sorted(layers, key=lambda n: int(n.split("_")[-1]))
    for i, name in enumerate(names):
        x = x @ np.asarray(layers[name]["kernel"]) + np.asarray(layers[name]["bias"])
        if i < len(names) - 1:
            x = np.maximum(x, 0.0)
    return x


def _actor_np(p, obs):
    out = _mlp_np({"params": p["params"]["MLP_0"]}, obs)
    mean, log_std = out[:, :ACT], np.clip(out[:, ACT:], -20, 2)
    return mean, log_std


def _q_np(p, obs, act):
    """Both Q networks: one MLP's parameters stacked on a leading axis of 2."""
    x = np.concatenate([obs, act], -1)
    (twins,) = p["params"].values()
    member = lambda i: jax.tree.map(lambda w: np.asarray(w)[i], twins)  # noqa: E731
    assert all(np.shape(w)[0] == 2 for w in jax.tree.leaves(twins))
    return np.stack([_mlp_np({"params": member(i)}, x)[:, 0] for i in (0, 1)])


def _fixed_batch(n=16, seed=0):
    rng = np.random.default_rng(seed)
    return {
        "obs": rng.standard_normal((n, OBS)).astype(np.float32),
        "action": rng.uniform(-1, 1, (n, ACT)).astype(np.float32),
        "reward": rng.standard_normal(n).astype(np.float32),
        "next_obs": rng.standard_normal((n, OBS)).astype(np.float32),
        "terminated": (rng.random(n) < 0.3).astype(np.float32),
    }


def test_squashed_log_prob_matches_change_of_variables():
    key = jax.random.PRNGKey(3)
    mean, log_std = jnp.array([[0.3, -1.2]] * 500), jnp.array([[-0.5, 0.4]] * 500)
    a, logp = squashed_sample(key, mean, log_std)
    u = np.arctanh(np.clip(np.asarray(a, np.float64), -1 + 1e-7, 1 - 1e-7))
    ref = stats.norm(np.asarray(mean), np.exp(np.asarray(log_std))).logpdf(u).sum(-1)
    ref -= np.log(1.0 - np.tanh(u) ** 2).sum(-1)
    ok = np.abs(u).max(-1) < 4  # where tanh saturates in float32 the inverse is lost
    np.testing.assert_allclose(np.asarray(logp)[ok], ref[ok], rtol=1e-3, atol=1e-3)
    assert np.all(np.abs(np.asarray(a)) <= 1)


def test_losses_and_update_match_numpy_reference():
    sac = SAC(CFG, ACT, env_steps_per_rollout=4)
    state = sac.init(jax.random.PRNGKey(0), OBS)
    params = jax.tree.map(np.asarray, state.params)
    batch = _fixed_batch()
    key = jax.random.PRNGKey(7)
    new_p, _, got = sac.update_step(state.params, state.opt_state, batch, key)

    # The reference draws the same noise: the update splits its key into the
    # target's and the policy's samples, and each sample is mean + std * N(0, 1).
    k_target, k_pi = jax.random.split(key)
    alpha = math.exp(float(params["log_alpha"]))
    m2, ls2 = _actor_np(params["actor"], batch["next_obs"])
    u2 = m2 + np.exp(ls2) * np.asarray(jax.random.normal(k_target, m2.shape))
    logp2 = stats.norm(m2, np.exp(ls2)).logpdf(u2).sum(-1) - np.log(1 - np.tanh(u2) ** 2).sum(-1)
    tq = _q_np(params["q_target"], batch["next_obs"], np.tanh(u2)).min(0)
    y = batch["reward"] + CFG.gamma * (1 - batch["terminated"]) * (tq - alpha * logp2)
    q = _q_np(params["q"], batch["obs"], batch["action"])
    ref_q_loss = ((q - y) ** 2).mean(-1).sum()
    np.testing.assert_allclose(got["q_loss"], ref_q_loss, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(got["q_mean"], q.mean(), rtol=1e-4, atol=1e-6)

    # The policy loss is taken against the just-updated Q networks.
    q_new = jax.tree.map(np.asarray, new_p["q"])
    m, ls = _actor_np(params["actor"], batch["obs"])
    u = m + np.exp(ls) * np.asarray(jax.random.normal(k_pi, m.shape))
    logp = stats.norm(m, np.exp(ls)).logpdf(u).sum(-1) - np.log(1 - np.tanh(u) ** 2).sum(-1)
    ref_pi = (alpha * logp - _q_np(q_new, batch["obs"], np.tanh(u)).min(0)).mean()
    np.testing.assert_allclose(got["policy_loss"], ref_pi, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(got["entropy"], -logp.mean(), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(got["alpha"], alpha, rtol=1e-6)


def test_target_networks_take_a_polyak_step():
    sac = SAC(CFG, ACT, env_steps_per_rollout=4)
    state = sac.init(jax.random.PRNGKey(1), OBS)
    # targets apart from the online networks, so the step is visible
    params = {**state.params, "q_target": jax.tree.map(lambda x: x + 1.0, state.params["q"])}
    new, _, _ = sac.update_step(params, state.opt_state, _fixed_batch(), jax.random.PRNGKey(2))
    for t_old, q_new, t_new in zip(
        jax.tree.leaves(params["q_target"]),
        jax.tree.leaves(new["q"]),
        jax.tree.leaves(new["q_target"]),
        strict=True,
    ):
        np.testing.assert_allclose(t_new, 0.9 * t_old + 0.1 * q_new, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("target, direction", [(-10.0, -1), (10.0, +1)])
def test_temperature_moves_toward_target_entropy(target, direction):
    # A policy more random than the target lowers alpha; a less random one raises it.
    sac = SAC(dataclasses.replace(CFG, target_entropy=target), ACT, env_steps_per_rollout=4)
    state = sac.init(jax.random.PRNGKey(4), OBS)
    params, opt = state.params, state.opt_state
    step = jax.jit(sac.update_step)
    for i in range(20):
        params, opt, s = step(params, opt, _fixed_batch(seed=i), jax.random.PRNGKey(i))
    change = float(params["log_alpha"]) - float(state.params["log_alpha"])
    assert np.sign(change) == direction and abs(change) > 20 * CFG.lr * 0.5


def _ring_reference(capacity, batches):
    """The buffer's slots after ``batches`` of (values, keep), in plain Python."""
    slots, pos, size = [None] * capacity, 0, 0
    for values, keep in batches:
        for v, k in zip(values, keep, strict=True):
            if k:
                slots[pos] = v
                pos = (pos + 1) % capacity
                size = min(size + 1, capacity)
    return slots, pos, size


ADD = jax.jit(replay.add)  # one program per capacity: the batches have one size


@settings(max_examples=40, deadline=None)
@given(
    capacity=st.integers(1, 12),
    # batches of 16 (larger than some buffers), each kept transition in order
    batches=st.lists(
        st.lists(st.tuples(st.integers(0, 10**6), st.booleans()), min_size=16, max_size=16),
        min_size=1,
        max_size=6,
    ),
)
def test_replay_ring_wraps_around_like_a_reference(capacity, batches):
    buf = replay.init({"x": jnp.zeros((), jnp.int32)}, capacity)
    pairs = []
    for batch in batches:
        values = np.array([v for v, _ in batch], np.int32)
        keep = np.array([k for _, k in batch])
        pairs.append((values, keep))
        buf = ADD(buf, {"x": jnp.asarray(values)}, jnp.asarray(keep))
    slots, pos, size = _ring_reference(capacity, pairs)
    assert int(buf.pos) == pos and int(buf.size) == size
    assert int(buf.added) == sum(int(k.sum()) for _, k in pairs)
    got = np.asarray(buf.data["x"])
    for i, v in enumerate(slots):
        if v is not None:
            assert got[i] == v


def test_replay_samples_uniformly_from_filled_slots():
    buf = replay.init({"x": jnp.zeros((), jnp.int32)}, 50)
    buf = replay.add(buf, {"x": jnp.arange(20, dtype=jnp.int32)}, jnp.ones(20, bool))
    draws = np.asarray(replay.sample(buf, jax.random.PRNGKey(0), 40_000)["x"])
    assert draws.min() == 0 and draws.max() == 19  # never an empty slot
    counts = np.bincount(draws, minlength=20)
    chi2 = ((counts - 2000) ** 2 / 2000).sum()
    assert chi2 < stats.chi2(19).ppf(0.999), counts


def test_soft_value_regret_is_the_soft_bellman_error():
    # One step, one env: the advantage is r + gamma V(s') - Q(s, a) when the
    # episode goes on, r - Q(s, a) when it ends.
    sac = SAC(dataclasses.replace(CFG, gae_lambda=0.0), ACT, env_steps_per_rollout=1)
    state = sac.init(jax.random.PRNGKey(5), OBS)
    obs = jnp.ones((1, 1, OBS))
    q_taken, v = jnp.array([[0.7]]), jnp.array([[0.2]])
    key = jax.random.PRNGKey(9)
    for done in (0.0, 1.0):
        roll = Rollout(
            obs=obs,
            action=jnp.zeros((1, 1, ACT)),
            reward=jnp.array([[0.5]]),
            done=jnp.array([[done]]),
            terminated=jnp.array([[done]]),
            next_obs=obs,
            weight=jnp.ones((1, 1)),
            extras=(q_taken, v),
        )
        _, adv, _ = sac.learn(key, state, roll, obs[0], jnp.int32(0))
        last_v = sac.value(state, obs[0], jax.random.split(key)[0])
        want = 0.5 + (1 - done) * CFG.gamma * float(last_v[0]) - 0.7
        np.testing.assert_allclose(adv[0, 0], want, rtol=1e-5, atol=1e-6)


def _sac_tiny(env="pong", **kw):
    sac = SACConfig(
        hidden=(8, 8),
        batch_size=16,
        replay_size=2000,
        start_steps=200,
        update_after=100,
        updates_per_step=0.02,
    )
    return tiny_config(env, learner="sac", sac=sac, **kw)


# Each way a curriculum touches the learner, once: GEMS's regret from SAC's soft
# value, SPDL's V(c), MAESTRO's learn weights, PSRO's own evaluation games (GC+FSP's
# are played the same way), and plain self-play. The other methods differ from
# these only inside the curriculum, which tests/test_curricula.py trains for each.
SAC_METHODS = ["gems", "spdl_fsp", "maestro", "psro", "selfplay"]


@pytest.mark.parametrize("algo", SAC_METHODS)
def test_methods_train_with_sac(algo, tmp_path):
    run_dir = train(_sac_tiny(algo=algo, out=str(tmp_path / algo)))
    rows = [json.loads(line) for line in open(run_dir / "metrics.jsonl")]
    assert len(rows) == 2 and all(np.isfinite(v) for r in rows for v in r.values())
    assert {"q_loss", "alpha", "entropy"} <= set(rows[0]) and "approx_kl" not in rows[0]
    assert rows[-1]["alpha"] != 1.0  # the temperature was updated
    agent = load_agent(run_dir)
    act = agent.act(jnp.zeros((5, agent.spec.obs_dim)), jax.random.PRNGKey(0))
    assert act.shape == (5, agent.spec.act_dim) and np.all(np.abs(np.asarray(act)) <= 1)


def test_sac_resume_matches_uninterrupted_run(tmp_path):
    cfg = _sac_tiny(epochs=2, epochs_per_chunk=1)
    full = train(dataclasses.replace(cfg, out=str(tmp_path / "full")))
    part = train(dataclasses.replace(cfg, out=str(tmp_path / "part"), steps=cfg.steps // 2))
    train(dataclasses.replace(cfg, resume=str(part)))
    rows = [[json.loads(s) for s in open(d / "metrics.jsonl")] for d in (full, part)]
    assert len(rows[0]) == len(rows[1]) == 2
    for ra, rb in zip(*rows, strict=True):
        ra.pop("steps_per_s"), rb.pop("steps_per_s")
        assert ra == rb
    a, b = (np.asarray(load_agent(d).act(jnp.ones((3, 6)))) for d in (full, part))
    np.testing.assert_array_equal(a, b)


def test_paper_learner_per_game():
    assert resolve(TrainConfig(env="pong", learner="paper")).learner == "sac"
    assert resolve(TrainConfig(env="acm", learner="paper")).sac.batch_size == 512
    ant = resolve(TrainConfig(env="ant_sumo", learner="paper"))
    assert ant.learner == "ppo" and (ant.ppo.update_epochs, ant.ppo.num_minibatches) == (20, 1)
    assert ant.batch_envs * ant.rollout_len == 36_900  # Table 8: 36,864
    with pytest.raises(ValueError, match="at least 1"):
        resolve(TrainConfig(learner="sac", sac=SACConfig(updates_per_step=1e-9)))
    with pytest.raises(ValueError, match="--sac.tau"):
        resolve(TrainConfig(learner="sac", sac=SACConfig(tau=0.0)))


@pytest.mark.slow
@pytest.mark.optimized  # most of its time is training, which the optimisations speed up
def test_sac_gems_learns_pong(tmp_path):
    # A small budget: 16 scenarios, 30k env steps, a gradient step per 2 env steps
    # (it wins 89-94% against both players with seeds 0-2 on a 2-core CPU, 81-87%
    # at 20k steps).
    sac = SACConfig(hidden=(64, 64), batch_size=64, replay_size=100_000, start_steps=2_000)
    sac = dataclasses.replace(sac, updates_per_step=0.5, update_after=1_000)
    cfg = TrainConfig(
        env="pong",
        learner="sac",
        sac=sac,
        scenarios=16,
        rollout_len=50,
        steps=30_000,
        epochs_per_chunk=50,
        quiet=True,
        final_games=0,
        tensorboard=False,
        curves=False,
        out=str(tmp_path / "run"),
    )
    agent = load_agent(train(cfg))
    wtl = {
        name: evaluation.evaluate_against("pong", agent.actor, agent.params, policy, 200).wtl()
        for name, policy in (
            ("random", evaluation.random_policy(1)),
            ("still", evaluation.zero_policy(1)),
        )
    }
    assert wtl["random"][0] > wtl["random"][2] + 0.3, wtl
    assert wtl["still"][0] >= wtl["still"][2], wtl


def test_twin_q_networks_start_apart():
    # The twins share one vmapped module; each must still get its own initial
    # weights, or the clipped double Q would be the minimum of two equal numbers.
    sac = SAC(CFG, ACT, env_steps_per_rollout=4)
    q = sac.init(jax.random.PRNGKey(5), OBS).params["q"]
    kernels = [np.asarray(w) for w in jax.tree.leaves(q) if np.ndim(w) == 3]
    assert kernels and all(not np.allclose(k[0], k[1]) for k in kernels)
    batch = _fixed_batch()
    out = np.asarray(sac.q_net.apply(q, batch["obs"], batch["action"]))
    assert out.shape == (2, 16) and not np.allclose(out[0], out[1])
