"""Pong rules: scoring, ties, symmetry, winnability, gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs_jax
from envs_jax.pong import BALL_VX, MAX_BALL_VY, tracking_action

ENV = envs_jax.make("pong")


def play(psi, policy_left, policy_right, env=ENV):
    """Run one episode with two policies of (obs_i) -> action; returns the last
    step's (reward, info, number of steps played)."""

    def body(carry, _):
        state, obs, fin, last_r, last_info, t_end = carry
        a = jnp.stack([policy_left(obs[0]), policy_right(obs[1])])
        state, obs, r, d, info = env.step(jax.random.PRNGKey(0), state, a)
        keep = fin
        last_r = jnp.where(keep, last_r, r)
        last_info = jax.tree.map(lambda o, n: jnp.where(keep, o, n), last_info, info)
        t_end = jnp.where(keep, t_end, state.t)
        return (state, obs, fin | d, last_r, last_info, t_end), None

    state, obs = env.reset(jax.random.PRNGKey(0), psi)
    info0 = {
        "outcome": jnp.float32(0),
        "ego": jnp.zeros(2, bool),
        "terminated": jnp.bool_(False),
        "truncated": jnp.bool_(False),
    }
    init = (state, obs, jnp.bool_(False), jnp.zeros(2), info0, jnp.int32(0))
    (state, *_, r, info, t_end), _ = jax.lax.scan(body, init, None, length=env.max_steps)
    return r, info, t_end


def still(o):
    return jnp.zeros(1)


play_jit = jax.jit(play, static_argnums=(1, 2))


def test_serve_follows_psi():
    state, obs = ENV.reset(jax.random.PRNGKey(0), jnp.array([1.0, 0.0, 1.0, 0.0]))
    np.testing.assert_allclose(state.vel, [-BALL_VX, MAX_BALL_VY], rtol=1e-6)
    state, _ = ENV.reset(jax.random.PRNGKey(0), jnp.array([0.5, 1.0, 0.0, 1.0]))
    np.testing.assert_allclose(state.vel, [BALL_VX, -0.5 * MAX_BALL_VY], rtol=1e-6)
    assert int(state.ego_side) == 1


@jax.jit
def first_return(psi):
    """Both paddles track the ball; the step at which the serve first comes back
    across the centre line (or -1), and whether a point was scored before it."""
    state, obs = ENV.reset(jax.random.PRNGKey(0), psi)

    def body(carry, _):
        state, obs, back, scored = carry
        a = tracking_action(obs)
        state, obs, r, d, info = ENV.step(jax.random.PRNGKey(0), state, a)
        crossed = (back < 0) & (jnp.sign(state.ball[0]) != jnp.sign(state.vel[0]))
        crossed &= jnp.abs(state.ball[0]) < 0.05
        back = jnp.where(crossed, state.t, back)
        scored = scored | ((back < 0) & (r[0] != 0))
        return (state, obs, back, scored), None

    (_, _, back, scored), _ = jax.lax.scan(
        body, (state, obs, jnp.int32(-1), jnp.bool_(False)), None, length=150
    )
    return back, scored


@settings(max_examples=40, deadline=None)
@given(vy=st.floats(0, 1), right=st.integers(0, 1), up=st.integers(0, 1))
def test_tracker_returns_every_serve(vy, right, up):
    back, scored = first_return(jnp.array([vy, right, up, 0.0]))
    assert int(back) > 0 and not bool(scored)


def test_spin_can_beat_a_tracker():
    """An off-centre hit sends the ball faster than a paddle moves: a player that
    only follows the ball's height loses to a well-aimed return."""

    def aim(o):  # track the ball but meet it with the paddle's lower edge
        return jnp.clip(20.0 * (o[1:2] - o[4:5] + 0.19), -1.0, 1.0)

    wins = 0
    for vy in np.linspace(0, 1, 6):
        for up in (0.0, 1.0):
            r, info, t = play_jit(jnp.array([vy, 0.0, up, 0.0]), aim, tracking_action)
            wins += float(r[0]) > 0
    assert wins >= 1


@pytest.mark.parametrize("ego_right", [0.0, 1.0])
def test_tracker_beats_still_paddle(ego_right):
    # left tracks, right stands still: left scores, and the outcome follows the ego side
    psi = jnp.array([0.7, 1.0, 1.0, ego_right])
    r, info, t = play_jit(psi, tracking_action, still)
    assert float(r[0]) == 1.0 and float(r[1]) == -1.0
    assert bool(info["terminated"]) and int(t) < ENV.max_steps
    assert float(info["outcome"]) == (1.0 if ego_right == 0.0 else -1.0)


def test_mirror_symmetry():
    """The mirrored scenario (ball direction and sides swapped) is the same game seen
    from the other side: the observations swap agents exactly."""
    key = jax.random.PRNGKey(3)
    psi = jnp.array([0.4, 1.0, 0.0, 0.0])
    mirrored = jnp.array([0.4, 0.0, 0.0, 1.0])
    s1, o1 = ENV.reset(key, psi)
    s2, o2 = ENV.reset(key, mirrored)
    acts = jax.random.uniform(key, (60, 2, 1), minval=-1, maxval=1)
    for a in acts:
        np.testing.assert_allclose(o1[0], o2[1], atol=1e-6)
        np.testing.assert_allclose(o1[1], o2[0], atol=1e-6)
        s1, o1, r1, d1, i1 = ENV.step(key, s1, a)
        s2, o2, r2, d2, i2 = ENV.step(key, s2, a[::-1])
        np.testing.assert_allclose(r1, r2[::-1])
        assert float(i1["outcome"]) == float(i2["outcome"])
        if d1:
            break


def test_time_limit_is_a_tie():
    env = envs_jax.make("pong", max_steps=20)
    r, info, t = play(jnp.array([0.2, 1.0, 1.0, 0.0]), still, still, env)
    assert int(t) == 20 and bool(info["truncated"]) and not bool(info["terminated"])
    assert float(info["outcome"]) == 0.0 and np.all(np.asarray(r) == 0.0)


def test_grad_through_rollout():
    env = envs_jax.make("pong", dense_weight=0.1)

    def ret(actions, vy):
        psi = jnp.array([0.0, 1.0, 1.0, 0.0]).at[0].set(vy)
        state, obs = env.reset(jax.random.PRNGKey(0), psi)

        def body(state, a):
            state, obs, r, d, info = env.step(jax.random.PRNGKey(0), state, a)
            return state, r[0]

        _, rs = jax.lax.scan(body, state, actions)
        return rs.sum()

    actions = 0.3 * jnp.ones((60, 2, 1))
    ga, gv = jax.grad(ret, argnums=(0, 1))(actions, 0.6)
    assert np.all(np.isfinite(ga)) and np.isfinite(gv)
    assert np.abs(ga).sum() > 0 and abs(float(gv)) > 0
