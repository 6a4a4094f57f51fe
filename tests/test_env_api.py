"""Conformance of every registered game to the contract of envs_jax.base."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_jax
from envs_jax.base import EnvSpec
from gemsjax.acting import balanced_psi, play

PURE_JAX = [
    n for n in envs_jax.registered() if n in ("pong", "volley", "simple_adversary", "ant_sumo")
]
# XLA's optimisations off: these tests check shapes, rules and determinism, not speed.

# Shorter episodes for games whose steps are costly (ACM: JSBSim, 20 steps of 0.2 s;
# Ant sumo: MJX, 40 steps of one physics substep).
FAST = {"acm": dict(max_time=4.0), "ant_sumo": dict(max_steps=40, substeps=1)}


@pytest.fixture(scope="module", params=envs_jax.registered())
def game(request):
    env = envs_jax.make(request.param, **FAST.get(request.param, {}))
    spec = env.spec

    def rollout(key, psi, n):
        """Random-action rollout with auto-reset; returns per-step (reward, done, info)."""
        wrapped = envs_jax.AutoReset(env)
        k0, key = jax.random.split(key)
        state, obs = wrapped.reset(k0, psi)

        def body(carry, k):
            state, obs = carry
            # actions uniform in [-1, 1]
            ka, ks = jax.random.split(k)
            act = jax.random.uniform(ka, (spec.num_agents, spec.act_dim), minval=-1, maxval=1)
            state, obs, r, d, info = wrapped.step(ks, state, act)
            return (state, obs), (obs, r, d, info["outcome"], info["ego"])

        _, out = jax.lax.scan(body, (state, obs), jax.random.split(key, n))
        return out

    batched = jax.jit(jax.vmap(rollout, in_axes=(0, 0, None)), static_argnums=2)
    return env, spec, batched


def test_registry_lists_and_rejects():
    names = envs_jax.registered()
    assert {"pong", "volley", "simple_adversary"} <= set(names)
    with pytest.raises(ValueError, match="known games: .*pong"):
        envs_jax.make("tennis")
    with pytest.raises(ValueError, match="unknown option"):
        envs_jax.make("pong", gravity=3.0)


def test_spec_is_static_and_consistent(game):
    env, spec, _ = game
    assert isinstance(spec, EnvSpec)
    hash(spec)
    hash(env)  # static argument of jit
    assert spec.num_agents >= 2 and spec.obs_dim >= 1 and spec.act_dim >= 1
    assert spec.max_steps >= 1 and spec.psi_dim == len(spec.genes) >= 1
    assert 0 <= spec.role_gene < spec.psi_dim and spec.genes[spec.role_gene].discrete
    assert np.all(spec.psi_low <= spec.psi_high)
    psi = np.asarray(spec.sample_psi(jax.random.PRNGKey(0), (512,)))
    assert psi.shape == (512, spec.psi_dim)
    assert np.all(psi >= spec.psi_low) and np.all(psi <= spec.psi_high)
    disc = spec.psi_discrete
    assert np.all(psi[:, disc] == np.round(psi[:, disc]))
    # both values of every discrete gene appear
    for i in np.flatnonzero(disc):
        assert len(np.unique(psi[:, i])) == int(spec.psi_high[i] - spec.psi_low[i]) + 1


def test_reset_step_shapes_and_info(game):
    env, spec, _ = game
    psi = spec.sample_psi(jax.random.PRNGKey(1))
    state, obs = env.reset(jax.random.PRNGKey(2), psi)
    assert obs.shape == (spec.num_agents, spec.obs_dim) and obs.dtype == jnp.float32
    act = jnp.zeros((spec.num_agents, spec.act_dim))
    state, obs, reward, done, info = env.step(jax.random.PRNGKey(3), state, act)
    assert obs.shape == (spec.num_agents, spec.obs_dim)
    assert reward.shape == (spec.num_agents,)
    assert jnp.shape(done) == () and jnp.asarray(done).dtype == jnp.bool_
    for k in ("outcome", "ego", "terminated", "truncated"):
        assert k in info
    assert info["ego"].shape == (spec.num_agents,) and info["ego"].dtype == jnp.bool_
    np.testing.assert_array_equal(info["ego"], env.ego_mask(psi))
    assert 1 <= int(info["ego"].sum()) <= spec.team_size


def test_role_gene_swaps_ego(game):
    env, spec, _ = game
    psi = np.asarray(spec.sample_psi(jax.random.PRNGKey(4)))
    a, b = psi.copy(), psi.copy()
    a[spec.role_gene], b[spec.role_gene] = 0.0, 1.0
    ma, mb = np.asarray(env.ego_mask(a)), np.asarray(env.ego_mask(b))
    assert not np.any(ma & mb) and np.all(ma | mb)


def test_role_swap_is_a_mirror_where_declared(game):
    """Env.role_swap_is_mirror: b vs a on the role-flipped scenarios is a vs b seen
    from the other side, exactly (the round robin plays such pairs once)."""
    env, spec, _ = game
    w = jax.random.normal(jax.random.PRNGKey(7), (2, spec.obs_dim, spec.act_dim))
    a, b = (lambda obs, t, key, w=w[i]: jnp.tanh(3.0 * obs @ w) for i in range(2))
    psi = np.asarray(balanced_psi(spec, jax.random.PRNGKey(8), 8))
    flipped = psi.copy()
    r = spec.role_gene
    flipped[:, r] = spec.psi_low[r] + spec.psi_high[r] - psi[:, r]
    key = jax.random.PRNGKey(9)
    ab = play(env, a, b, jnp.asarray(psi), key)
    ba = play(env, b, a, jnp.asarray(flipped), key)
    same = [
        np.array_equal(ab.outcome, -ba.outcome),
        np.array_equal(ab.ego_return, ba.opp_return),
        np.array_equal(ab.opp_return, ba.ego_return),
    ] + [np.array_equal(ab.flags[k], ba.opp_flags[k]) for k in env.episode_flags]
    # Declared False (ACM): the flipped scenarios are other games.
    assert all(same) == env.role_swap_is_mirror, same


def test_jit_vmap_rollout_determinism_and_outcomes(game):
    env, spec, batched = game
    n_env, n_steps = 64, spec.max_steps + 5
    keys = jax.random.split(jax.random.PRNGKey(5), n_env)
    psi = spec.sample_psi(jax.random.PRNGKey(6), (n_env,))
    obs, r, d, outcome, ego = batched(keys, psi, n_steps)
    obs2, r2, *_ = batched(keys, psi, n_steps)
    np.testing.assert_array_equal(np.asarray(obs), np.asarray(obs2))  # same key, same game
    np.testing.assert_array_equal(np.asarray(r), np.asarray(r2))
    assert np.all(np.isfinite(np.asarray(obs))) and np.all(np.isfinite(np.asarray(r)))
    d, outcome = np.asarray(d), np.asarray(outcome)
    # every env finishes an episode within max_steps (time limit), outcome only when done
    assert np.all(d[:, : spec.max_steps].any(axis=1))
    assert np.all(outcome[~d] == 0)
    assert set(np.unique(outcome[d])) <= {-1.0, 0.0, 1.0}


def test_psi_out_of_range_is_clipped(game):
    env, spec, _ = game
    psi = np.asarray(spec.sample_psi(jax.random.PRNGKey(7)))
    wild = psi + 10.0 * np.sign(np.random.default_rng(0).standard_normal(psi.shape))
    clipped = np.asarray(spec.clip_psi(wild))
    assert np.all(clipped >= spec.psi_low) and np.all(clipped <= spec.psi_high)
    s1, o1 = jax.jit(env.reset)(jax.random.PRNGKey(8), wild)
    s2, o2 = jax.jit(env.reset)(jax.random.PRNGKey(8), clipped)
    np.testing.assert_allclose(np.asarray(o1), np.asarray(o2), atol=1e-6)


def test_host_boundary_errors(game):
    env, spec, _ = game
    with pytest.raises(ValueError, match="psi must end in shape"):
        env.check_psi(np.zeros(spec.psi_dim + 1))
    with pytest.raises(ValueError, match="action must end in shape"):
        env.check_action(np.zeros((spec.num_agents, spec.act_dim + 1)))
    with pytest.raises(TypeError, match="real-valued"):
        env.check_psi(np.array(["a"] * spec.psi_dim))


def test_autoreset_keeps_psi_and_terminal_obs():
    env = envs_jax.make("pong")
    wrapped = envs_jax.AutoReset(env)
    psi = jnp.array([0.0, 1.0, 1.0, 0.0])  # flat serve toward the right paddle
    state, obs0 = wrapped.reset(jax.random.PRNGKey(0), psi)
    act = jnp.zeros((2, 1)).at[1, 0].set(1.0)  # right paddle runs away upward
    step = jax.jit(wrapped.step)
    for _ in range(env.max_steps):
        state, obs, r, done, info = step(jax.random.PRNGKey(1), state, act)
        if done:
            break
    assert bool(done) and bool(info["terminated"]) and not bool(info["truncated"])
    np.testing.assert_allclose(obs, obs0)  # restarted from the same psi
    assert float(info["terminal_obs"][0, 0]) > 0.9  # ball left on the right
    assert float(info["outcome"]) == 1.0  # ego (left) scored


@pytest.mark.parametrize("name", PURE_JAX)
def test_config_fields_are_frozen(name):
    env = envs_jax.make(name)
    assert dataclasses.is_dataclass(env)
    with pytest.raises(dataclasses.FrozenInstanceError):
        env.max_steps = 3
