"""SimpleAdversary: step-for-step agreement with MPE2 and the contract.

``python tests/test_simple_adversary.py`` prints the throughput of a jitted,
vmapped random-action rollout.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_jax
from envs_jax import AutoReset
from envs_jax.simple_adversary import SimpleAdversary, SimpleAdversaryState

mpe_adv = pytest.importorskip("mpe2.simple_adversary_v3")

# MPE2 computes in float64, we in float32; over 25 steps the largest difference
# seen is ~2.5e-7 (positions stay O(1), nothing amplifies errors), so 1e-5 is a
# comfortable yet honest bound.
TOL = 1e-5
T = 25


@pytest.fixture(scope="module")
def env():
    return SimpleAdversary()


@pytest.fixture(scope="module")
def fns(env):
    return jax.jit(env.reset), jax.jit(env.step)


@pytest.fixture(scope="module")
def mpe():
    m = mpe_adv.parallel_env(continuous_actions=True, max_cycles=25)
    yield m
    m.close()


def _to_mpe_action(a: np.ndarray) -> np.ndarray:
    """Our 2-D action as MPE's 5-D continuous [noop, -x, +x, -y, +y]."""
    return np.array(
        [0.0, max(-a[0], 0.0), max(a[0], 0.0), max(-a[1], 0.0), max(a[1], 0.0)],
        np.float32,
    )


def _mpe_obs_padded(o: dict, names: list[str]) -> np.ndarray:
    """MPE's observations in our 10-D aligned layout (adversary padded in front)."""
    return np.stack(
        [np.concatenate([np.zeros(2, np.float32), o[names[0]]])] + [o[n] for n in names[1:]]
    )


def _set_mpe_start(m, psi: np.ndarray, goal_slot: int) -> dict:
    """Put the MPE2 world in the start state of ``psi``; return its observations."""
    w = m.unwrapped.world
    xy = psi[:10].reshape(5, 2).astype(np.float64)
    for agent, row in zip(w.agents, (2, 0, 1), strict=True):
        agent.state.p_pos = xy[row].copy()
        agent.state.p_vel = np.zeros(2)
    w.landmarks[goal_slot].state.p_pos = xy[3].copy()
    w.landmarks[1 - goal_slot].state.p_pos = xy[4].copy()
    for lm in w.landmarks:
        lm.state.p_vel = np.zeros(2)
    for agent in w.agents:
        agent.goal_a = w.landmarks[goal_slot]
    return {n: m.unwrapped.observe(n) for n in m.agents}


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_matches_mpe2_step_for_step(env, fns, mpe, seed):
    reset, step = fns
    rng = np.random.default_rng(seed)
    psi = np.concatenate([rng.uniform(-1, 1, 10), [seed % 2]]).astype(np.float32)
    # Seed 5 also sends actions past [-1, 1]: both sides clip them the same way.
    amp = 1.5 if seed == 5 else 1.0
    state, obs = reset(jax.random.key(seed), jnp.asarray(psi))
    mpe.reset(seed=seed)
    names = list(mpe.agents)
    assert names == ["adversary_0", "agent_0", "agent_1"]
    mo = _set_mpe_start(mpe, psi, int(state.goal))
    np.testing.assert_allclose(obs[:, :10], _mpe_obs_padded(mo, names), atol=TOL)
    w = mpe.unwrapped.world
    for t in range(T):
        assert mpe.agents, f"MPE2 ended early, at step {t}"
        a = rng.uniform(-amp, amp, (3, 2)).astype(np.float32)
        mo, mr, mterm, mtrunc, _ = mpe.step(
            {n: _to_mpe_action(np.clip(a[i], -1, 1)) for i, n in enumerate(names)}
        )
        state, obs, r, done, info = step(jax.random.key(0), state, jnp.asarray(a))
        pos = np.stack([ag.state.p_pos for ag in w.agents])
        vel = np.stack([ag.state.p_vel for ag in w.agents])
        np.testing.assert_allclose(state.pos, pos, atol=TOL)
        np.testing.assert_allclose(state.vel, vel, atol=TOL)
        np.testing.assert_allclose(r, [mr[n] for n in names], atol=TOL)
        np.testing.assert_allclose(obs[:, :10], _mpe_obs_padded(mo, names), atol=TOL)
        np.testing.assert_array_equal(obs[:, 10], [1.0, 0.0, 0.0])
        # MPE2 truncates at its 25th step and never terminates; we end on the same
        # step and carry it as "terminated" (see the module docstring).
        assert not any(mterm.values())
        assert all(v == (t == T - 1) for v in mtrunc.values())
        assert bool(done) == bool(info["terminated"]) == (t == T - 1)
        assert not bool(info["truncated"])
    assert not mpe.agents  # MPE2's episode is over too: same length


def _end_state(good0, good1, adv, ego_side, t=T - 1):
    return SimpleAdversaryState(
        pos=jnp.array([adv, good0, good1], jnp.float32),
        vel=jnp.zeros((3, 2), jnp.float32),
        landmarks=jnp.array([[0.0, 0.0], [0.9, 0.9]], jnp.float32),
        goal=jnp.zeros((), jnp.int32),
        t=jnp.asarray(t, jnp.int32),
        ego_side=jnp.asarray(ego_side, jnp.int32),
    )


@pytest.mark.parametrize(
    "good0, good1, adv, good_wins",
    [
        ([0.1, 0.0], [-0.8, 0.5], [0.5, 0.0], True),  # good 0 nearer
        ([0.9, -0.9], [0.0, -0.2], [0.3, 0.0], True),  # good 1 nearer
        ([0.5, 0.0], [-0.6, 0.0], [0.1, 0.1], False),  # adversary nearer
        ([0.3, 0.0], [0.9, 0.0], [0.0, 0.3], False),  # equal: the adversary wins
    ],
)
def test_outcome_rule(fns, good0, good1, adv, good_wins):
    _, step = fns
    zero = jnp.zeros((3, 2), jnp.float32)
    for ego_side in (0, 1):
        *_, done, info = step(jax.random.key(0), _end_state(good0, good1, adv, ego_side), zero)
        assert bool(done) and bool(info["terminated"]) and not bool(info["truncated"])
        ego_won = good_wins == (ego_side == 0)
        assert float(info["outcome"]) == (1.0 if ego_won else -1.0)
        # One step earlier the same positions decide nothing.
        *_, done, info = step(
            jax.random.key(0), _end_state(good0, good1, adv, ego_side, t=T - 3), zero
        )
        assert not bool(done) and float(info["outcome"]) == 0.0


def test_ego_mask_role_flag_and_goal_privacy(env, fns):
    reset, step = fns
    psi = np.zeros(11, np.float32)
    for role, want in (
        (0.0, [False, True, True]),
        (0.4, [False, True, True]),
        (0.6, [True, False, False]),
        (1.0, [True, False, False]),
    ):
        psi[10] = role
        np.testing.assert_array_equal(env.ego_mask(jnp.asarray(psi)), want)
        state, obs = reset(jax.random.key(0), jnp.asarray(psi))
        *_, info = step(jax.random.key(0), state, jnp.zeros((3, 2)))
        np.testing.assert_array_equal(info["ego"], want)
        np.testing.assert_array_equal(obs[:, 10], [1.0, 0.0, 0.0])
    batch = env.spec.sample_psi(jax.random.key(1), (64,))
    mask = env.ego_mask(batch)
    assert mask.shape == (64, 3)
    np.testing.assert_array_equal(mask[:, 0], batch[:, 10] > 0.5)
    np.testing.assert_array_equal(mask[:, 1:], ~mask[:, :1].repeat(2, 1))
    assert env.spec.role_gene == 10 and env.spec.team_size == 2
    assert env.spec.psi_dim == 11 and env.spec.obs_dim == 11 and env.spec.act_dim == 2


def test_start_state_and_landmark_slots(env):
    psi = jnp.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, -0.7, -0.8, 0.9, -0.1, 0.0])
    slots = set()
    for k in range(16):
        state, obs = env.reset(jax.random.key(k), psi)
        slots.add(int(state.goal))
        np.testing.assert_allclose(state.pos, [[0.5, 0.6], [0.1, 0.2], [0.3, 0.4]])
        np.testing.assert_array_equal(state.vel, 0.0)
        np.testing.assert_allclose(state.landmarks[state.goal], [-0.7, -0.8])
        np.testing.assert_allclose(state.landmarks[1 - state.goal], [0.9, -0.1])
        # Good agents see the goal; the adversary's goal slot is zero.
        np.testing.assert_allclose(obs[1, 0:2], [-0.8, -1.0], atol=1e-6)
        np.testing.assert_array_equal(obs[0, 0:2], 0.0)
    assert slots == {0, 1}  # the goal's slot is not a give-away
    fixed = SimpleAdversary(shuffle_landmarks=False)
    assert all(int(fixed.reset(jax.random.key(k), psi)[0].goal) == 0 for k in range(8))


def test_psi_clipping(env):
    wild = jnp.array([3.0, -2.0, 0.5, -9.0, 1.5, -1.5, 7.0, 0.2, -4.0, 1.01, 2.7])
    state, obs = env.reset(jax.random.key(0), wild)
    ref, ref_obs = env.reset(jax.random.key(0), env.spec.clip_psi(wild))
    np.testing.assert_allclose(state.pos, [[1.0, -1.0], [1.0, -1.0], [0.5, -1.0]])
    np.testing.assert_allclose(state.pos, ref.pos)
    np.testing.assert_allclose(state.landmarks, ref.landmarks)
    np.testing.assert_allclose(obs, ref_obs)
    assert int(state.ego_side) == 1
    np.testing.assert_array_equal(env.ego_mask(wild), [True, False, False])


def _rollout(env, key, psi, steps=T):
    """Random-action episode from ``psi``: per-step rewards, dones and outcomes."""
    k_reset, k_act = jax.random.split(key)
    state, _ = env.reset(k_reset, psi)

    def body(state, k):
        a = jax.random.uniform(k, (3, 2), minval=-1.0, maxval=1.0)
        state, _, r, done, info = env.step(k, state, a)
        return state, (r, done, info["outcome"], info["terminated"], info["truncated"])

    return jax.lax.scan(body, state, jax.random.split(k_act, steps))[1]


def test_jit_vmap_batch(env):
    n = 32
    psi = env.spec.sample_psi(jax.random.key(2), (n,))
    keys = jax.random.split(jax.random.key(3), n)
    r, done, outcome, term, trunc = jax.jit(jax.vmap(lambda k, p: _rollout(env, k, p)))(keys, psi)
    assert r.shape == (n, T, 3) and bool(jnp.all(jnp.isfinite(r)))
    np.testing.assert_array_equal(r[..., 1], r[..., 2])  # shared good reward
    assert bool(jnp.all(done[:, -1])) and not bool(jnp.any(done[:, :-1]))
    assert bool(jnp.all(term == done)) and not bool(jnp.any(trunc))
    assert bool(jnp.all(jnp.abs(outcome[:, -1]) == 1.0))
    assert not bool(jnp.any(outcome[:, :-1]))
    # Batched equals unbatched.
    r0 = _rollout(env, keys[0], psi[0])[0]
    np.testing.assert_allclose(r[0], r0, atol=1e-6)


def test_grad_of_return(env):
    psi = jnp.array([0.3, -0.2, -0.5, 0.6, 0.1, 0.8, -0.4, -0.3, 0.7, 0.2, 0.0])
    actions = 0.5 * jax.random.uniform(jax.random.key(4), (T, 3, 2), minval=-1.0)

    def ret(psi, actions, who):
        state, _ = env.reset(jax.random.key(0), psi)

        def body(state, a):
            state, _, r, _, _ = env.step(jax.random.key(0), state, a)
            return state, r[who]

        return jnp.sum(jax.lax.scan(body, state, actions)[1])

    grad = jax.jit(jax.grad(ret, argnums=(0, 1)), static_argnums=2)
    for who in (0, 1):
        g_psi, g_act = grad(psi, actions, who)
        assert bool(jnp.all(jnp.isfinite(g_psi))) and bool(jnp.all(jnp.isfinite(g_act)))
        assert float(jnp.abs(g_psi[:10]).sum()) > 0.0
        assert float(jnp.abs(g_act).sum()) > 0.0
        assert float(g_psi[10]) == 0.0  # the discrete role gene
    # The adversary's return depends on its own actions, except the last one: an
    # action changes the velocity, which moves the agent only on the next step.
    g_act = grad(psi, actions, 0)[1]
    assert float(jnp.abs(g_act[:-1, 0]).sum()) > 0.0
    np.testing.assert_array_equal(g_act[-1], 0.0)


def test_registry_and_autoreset():
    env = envs_jax.make("simple_adversary", max_steps=5)
    assert isinstance(env, SimpleAdversary) and env.spec.max_steps == 5
    ar = AutoReset(env)
    psi = jnp.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, -0.7, -0.8, 0.9, -0.1, 1.0])
    state, obs = ar.reset(jax.random.key(0), psi)
    step = jax.jit(ar.step)
    dones = []
    for t in range(11):
        state, obs, r, done, info = step(jax.random.key(t), state, jnp.zeros((3, 2)))
        dones.append(bool(done))
    assert dones == [False] * 4 + [True] + [False] * 4 + [True, False]
    np.testing.assert_allclose(state.env_state.pos[0], [0.5, 0.6])  # restarted


def _bench(batch=4096, reps=5):
    """Env-steps/s of jitted, vmapped random-action rollouts (after compile):
    one 25-step episode from reset, and 100 steps through ``AutoReset``."""
    import time

    env = SimpleAdversary()

    def make(game, steps):
        @jax.jit
        def run(key):
            k_psi, k_reset, k_act = jax.random.split(key, 3)
            psi = env.spec.sample_psi(k_psi, (batch,))
            state, _ = jax.vmap(game.reset)(jax.random.split(k_reset, batch), psi)

            def body(state, k):
                a = jax.random.uniform(k, (batch, 3, 2), minval=-1.0, maxval=1.0)
                keys = jax.random.split(k, batch)
                state, _, r, done, _ = jax.vmap(game.step)(keys, state, a)
                return state, r.sum() + done.sum()

            return jax.lax.scan(body, state, jax.random.split(k_act, steps))[1].sum()

        return run

    for label, game, steps in (("episode", env, T), ("AutoReset", AutoReset(env), 100)):
        run = make(game, steps)
        run(jax.random.key(0)).block_until_ready()
        t0 = time.perf_counter()
        for i in range(reps):
            run(jax.random.key(i + 1)).block_until_ready()
        dt = (time.perf_counter() - t0) / reps
        print(
            f"{label}: batch {batch} x {steps} steps: {batch * steps / dt / 1e6:.2f}M env-steps/s"
        )


if __name__ == "__main__":
    _bench()
