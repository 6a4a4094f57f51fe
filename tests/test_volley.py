"""Volley (Slime Volleyball physics): the JAX step against a plain scalar reference,
scoring, ties, serve ranges, side symmetry, the net and walls, jit/vmap and grad."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_jax
from envs_jax.volley import Volley, VolleyState, tracking_action

KEY = jax.random.PRNGKey(0)
B, T = 128, 300  # the shared rollout's batch and length (compiled once)

# -- an independent scalar reference of one frame (hardmaru/slimevolleygym) ----------
# Constants written out again on purpose, not imported from the module under test.
W, H, U = 48.0, 48.0, 1.5
WALL_W, WALL_H = 1.0, 3.5
P_R, B_R, STUB_R = 1.5, 0.5, 0.5
SPEED_X, SPEED_Y, MAX_SPEED = 17.5, 13.5, 22.5
G, STEP, NUDGE = -29.4, 1.0 / 30.0, 0.1


def _clip(v, lo, hi):
    return min(max(v, lo), hi)


def ref_step(ball, players, action):
    """One frame in float64 scalars. ``ball`` [x, y, vx, vy], ``players`` 2 x [x, y,
    vx, vy] (left, right), ``action`` 2 x [move, jump]. Returns (ball, players,
    winner, events): winner 0 left, 1 right, -1 none; events names the contacts."""
    events = set()
    new_players = []
    for (x, y, vx, vy), (a_move, a_jump), d in zip(players, action, (-1.0, 1.0), strict=True):
        a_move, a_jump = _clip(a_move, -1.0, 1.0), _clip(a_jump, -1.0, 1.0)
        want_vx = -SPEED_X * a_move  # the reference's "forward" is -speed, times dir
        want_vy = SPEED_Y * max(a_jump, 0.0)
        vy += G * STEP
        if y <= U + NUDGE * STEP:
            vy = want_vy
        vx = want_vx * d
        x += vx * STEP
        y += vy * STEP
        if y <= U:
            y, vy = U, 0.0
        if x * d <= WALL_W / 2 + P_R:
            vx, x = 0.0, d * (WALL_W / 2 + P_R)
        if x * d >= W / 2 - P_R:
            vx, x = 0.0, d * (W / 2 - P_R)
        new_players.append([x, y, vx, vy])

    bx, by, bvx, bvy = ball
    bvy += G * STEP
    mag = math.sqrt(bvx * bvx + bvy * bvy)
    if mag > MAX_SPEED:
        bvx, bvy = bvx / mag * MAX_SPEED, bvy / mag * MAX_SPEED
    prev_x = bx
    bx += bvx * STEP
    by += bvy * STEP

    bodies = [(p[0], p[1], p[2], p[3], P_R, f"player{i}") for i, p in enumerate(new_players)]
    bodies.append((0.0, WALL_H, 0.0, 0.0, STUB_R, "stub"))
    for qx, qy, qvx, qvy, qr, name in bodies:
        reach = qr + B_R
        if reach * reach > (bx - qx) ** 2 + (by - qy) ** 2:
            events.add(name)
            dist = math.hypot(bx - qx, by - qy)
            nx, ny = (bx - qx) / dist, (by - qy) / dist
            for _ in range(1000):  # the reference's while loop
                if not reach * reach > (bx - qx) ** 2 + (by - qy) ** 2:
                    break
                bx += nx * NUDGE
                by += ny * NUDGE
            ux, uy = bvx - qvx, bvy - qvy
            un = ux * nx + uy * ny
            ux, uy = ux - 2.0 * un * nx, uy - 2.0 * un * ny
            bvx, bvy = ux + qvx, uy + qvy

    winner = -1
    if bx <= B_R - W / 2:
        events.add("wall")
        bvx, bx = -bvx, B_R - W / 2 + NUDGE * STEP
    if bx >= W / 2 - B_R:
        events.add("wall")
        bvx, bx = -bvx, W / 2 - B_R - NUDGE * STEP
    if by <= B_R + U:
        events.add("ground")
        bvy, by = -bvy, B_R + U + NUDGE * STEP
        winner = 1 if bx <= 0 else 0
    else:
        if by >= H - B_R:
            events.add("ceiling")
            bvy, by = -bvy, H - B_R - NUDGE * STEP
        f = WALL_W / 2 + B_R
        if bx <= f and prev_x > f and by <= WALL_H:
            events.add("fence")
            bvx, bx = -bvx, f + NUDGE * STEP
        if bx >= -f and prev_x < -f and by <= WALL_H:
            events.add("fence")
            bvx, bx = -bvx, -f - NUDGE * STEP
    return [bx, by, bvx, bvy], new_players, winner, events


def random_case(rng: np.random.Generator):
    """A state and action drawn to hit every branch: free flight, contacts with
    either player and the net stub, the net wall, side walls, ceiling, ground."""
    players = []
    for d in (-1.0, 1.0):
        x = d * rng.uniform(1.5, 23.0)  # may start out of range: the step clamps it
        y = U if rng.random() < 0.5 else rng.uniform(U, 6.0)
        players.append([x, y, rng.uniform(-17.5, 17.5), rng.uniform(-14.0, 14.0)])
    v = rng.uniform(-25.0, 25.0, 2)
    mode = rng.integers(6)
    if mode == 0:  # free flight anywhere
        pos = [rng.uniform(-23.4, 23.4), rng.uniform(2.1, 47.4)]
    elif mode in (1, 2):  # next to a player (after its move)
        i = mode - 1
        ang, r = rng.uniform(0.0, math.pi), rng.uniform(1.0, 2.6)
        pos = [players[i][0] + r * math.cos(ang), players[i][1] + r * math.sin(ang)]
    elif mode == 3:  # next to the net stub
        ang, r = rng.uniform(0.0, math.pi), rng.uniform(0.5, 1.6)
        pos = [r * math.cos(ang), WALL_H + r * math.sin(ang)]
    elif mode == 4:  # low, heading at the net wall
        s = rng.choice([-1.0, 1.0])
        pos = [s * rng.uniform(1.0, 1.8), rng.uniform(2.1, 3.4)]
        v[0] = -s * rng.uniform(5.0, 25.0)
    else:  # at a side wall, the ceiling or the ground
        pos = [rng.choice([-1.0, 1.0]) * rng.uniform(22.8, 23.6), rng.uniform(2.0, 47.6)]
        if rng.random() < 0.5:
            pos = [
                rng.uniform(-23.0, 23.0),
                rng.choice([rng.uniform(1.9, 2.6), rng.uniform(47, 48)]),
            ]
    ball = [pos[0], max(pos[1], 1.6), v[0], v[1]]
    action = rng.uniform(-1.3, 1.3, (2, 2))
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    return f32(ball), f32(players), f32(action)


# -- fixtures: every jitted function compiles once per module ------------------------
@pytest.fixture(scope="module")
def env():
    return Volley()


@pytest.fixture(scope="module")
def vstep(env):
    return jax.jit(jax.vmap(env.step, in_axes=(None, 0, 0)))


@pytest.fixture(scope="module")
def vreset(env):
    return jax.jit(jax.vmap(env.reset, in_axes=(None, 0)))


def _state(ball, players, t=0, ego_side=0, dtype=np.float32):
    ball, players = np.asarray(ball, dtype), np.asarray(players, dtype)
    n = ball.shape[0]
    return VolleyState(
        ball=jnp.asarray(ball),
        players=jnp.asarray(players),
        t=jnp.full((n,), t, jnp.int32),
        ego_side=jnp.broadcast_to(jnp.asarray(ego_side, jnp.int32), (n,)),
    )


@pytest.fixture(scope="module")
def rollout(env):
    """``(psi [B, 3], track [B, 2], noise [T, B, 2, 2])`` -> numpy arrays: ball
    [B, T+1, 4], players [B, T+1, 2, 4], obs [B, T+1, 2, 12] (from the reset on),
    reward [B, T, 2], done, the info keys, and ``live`` (the step began before the
    episode ended). No auto-reset. Actions: ``track * tracking_action(obs) + noise``
    (``track`` per agent)."""

    def one(psi, track, noise):
        s, o = env.reset(KEY, psi)

        def body(carry, n):
            s, o, over = carry
            a = jnp.clip(track[:, None] * tracking_action(o) + n, -1.0, 1.0)
            s, o2, r, d, info = env.step(KEY, s, a)
            return (s, o2, over | d), (s.ball, s.players, o2, r, d, info, ~over)

        s0 = (s.ball, s.players, o)
        _, (ball, players, obs, r, d, info, live) = jax.lax.scan(body, (s, o, False), noise)
        cat = lambda a, b: jnp.concatenate([a[None], b])  # noqa: E731
        return {
            "ball": cat(s0[0], ball),
            "players": cat(s0[1], players),
            "obs": cat(s0[2], obs),
            "reward": r,
            "done": d,
            "live": live,
            **info,
        }

    f = jax.jit(jax.vmap(one, in_axes=(0, 0, 1)))
    return lambda psi, track, noise: jax.tree.map(np.asarray, f(psi, track, noise))


@pytest.fixture(scope="module")
def tracked_games(env, rollout):
    """B games of tracking players with some action noise: long rallies."""
    psi = env.spec.sample_psi(jax.random.PRNGKey(1), (B,))
    noise = 0.3 * jax.random.normal(jax.random.PRNGKey(2), (T, B, 2, 2))
    return np.asarray(psi), np.asarray(noise), rollout(psi, jnp.ones((B, 2)), noise)


@pytest.fixture(scope="module")
def reference_cases():
    rng = np.random.default_rng(0)
    cases = [random_case(rng) for _ in range(600)]
    ball, players, action = (np.stack(c) for c in zip(*cases, strict=True))
    refs = [
        ref_step(b.astype(float).tolist(), p.astype(float).tolist(), a.astype(float).tolist())
        for b, p, a in zip(ball, players, action, strict=True)
    ]
    return ball, players, action, refs


# -- tests --------------------------------------------------------------------------
def _check_against_reference(step, cases, dtype, tol):
    ball, players, action, refs = cases
    state = _state(ball.astype(dtype), players.astype(dtype), dtype=dtype)
    new, _, reward, done, info = step(KEY, state, action.astype(dtype))
    new_ball, new_players = np.asarray(new.ball), np.asarray(new.players)
    seen = set()
    for i, (rb, rp, rw, ev) in enumerate(refs):
        seen |= ev
        np.testing.assert_allclose(new_ball[i], rb, rtol=tol, atol=tol, err_msg=f"case {i}")
        np.testing.assert_allclose(new_players[i], rp, rtol=tol, atol=tol, err_msg=f"case {i}")
        want = {0: 1.0, 1: -1.0, -1: 0.0}[rw]
        assert float(reward[i, 0]) == want and float(reward[i, 1]) == -want, f"case {i}"
        assert bool(info["terminated"][i]) == (rw >= 0) == bool(done[i]), f"case {i}"
    # every branch of the physics was exercised
    assert seen >= {"player0", "player1", "stub", "wall", "ground", "ceiling", "fence"}


def test_step_matches_scalar_reference(env, reference_cases):
    # The same jitted, vmapped step run in float64 agrees with the scalar reference
    # to 1e-5 on every state (logic check, free of float32 rounding).
    with jax.enable_x64(True):
        step = jax.jit(jax.vmap(env.step, in_axes=(None, 0, 0)))
        _check_against_reference(step, reference_cases, np.float64, 1e-5)


def test_float32_step_near_scalar_reference(vstep, reference_cases):
    # The default float32 step: a contact's normal is a difference of coordinates
    # of size ~20 over a distance ~2, so rounding grows to ~1e-5 relative in the
    # bounced velocity; the logic itself is checked in float64 above.
    _check_against_reference(vstep, reference_cases, np.float32, 1e-3)


def test_scoring_each_side(vstep):
    # Ball just above the ground, falling, players far off: it lands on that side.
    ball = [[-6.0, 2.1, 0.0, -10.0], [6.0, 2.1, 0.0, -10.0]] * 2
    far = [[-22.0, U, 0.0, 0.0], [22.0, U, 0.0, 0.0]]
    ego = jnp.array([0, 0, 1, 1])
    _, _, reward, done, info = vstep(
        KEY, _state(ball, [far] * 4, ego_side=ego), jnp.zeros((4, 2, 2))
    )
    # lands left -> right wins; lands right -> left wins
    np.testing.assert_array_equal(reward, [[-1, 1], [1, -1], [-1, 1], [1, -1]])
    np.testing.assert_array_equal(info["outcome"], [-1, 1, 1, -1])
    assert done.all() and info["terminated"].all() and not info["truncated"].any()
    np.testing.assert_array_equal(info["ego"], [[1, 0], [1, 0], [0, 1], [0, 1]])


def test_serve_lands_for_idle_players(env, rollout):
    # Serves far to one side past an idle receiver: the server's side wins.
    psi = np.zeros((B, 3), np.float32)
    psi[: B // 2] = [1.0, -1.0, 0.0]  # fast flat serve to the right; ego left
    psi[B // 2 :] = [-1.0, -1.0, 0.0]  # mirrored; ego left
    out = rollout(psi, jnp.zeros((B, 2)), jnp.zeros((T, B, 2, 2)))
    first = out["done"].argmax(axis=1)
    assert out["done"].any(axis=1).all()
    outcome = out["outcome"][np.arange(B), first]
    np.testing.assert_array_equal(outcome[: B // 2], 1.0)
    np.testing.assert_array_equal(outcome[B // 2 :], -1.0)
    assert out["terminated"][np.arange(B), first].all()


def test_tie_at_time_limit(vstep, tracked_games):
    # One step before the limit with the ball in the air: a tie, truncated.
    ball = [[3.0, 10.0, 1.0, 0.0]]
    players = [[[-12.0, U, 0.0, 0.0], [12.0, U, 0.0, 0.0]]]
    _, _, reward, done, info = vstep(KEY, _state(ball, players, t=299), jnp.zeros((1, 2, 2)))
    assert bool(done[0]) and bool(info["truncated"][0]) and not bool(info["terminated"][0])
    assert float(info["outcome"][0]) == 0.0 and not np.asarray(reward).any()
    # In full games: undecided games end exactly at step 300, truncated, as ties.
    _, _, out = tracked_games
    undecided = ~out["terminated"].any(axis=1)
    assert undecided.any()
    assert not out["done"][undecided, : T - 1].any()
    assert out["truncated"][undecided, T - 1].all()
    np.testing.assert_array_equal(out["outcome"][undecided], 0.0)
    # and decided games are never truncated
    assert not (out["truncated"] & out["terminated"]).any()


def test_time_limit_is_configurable():
    env = envs_jax.make("volley", max_steps=3)
    assert env.spec.max_steps == 3
    step = jax.jit(env.step)
    s, _ = env.reset(KEY, jnp.array([0.0, 0.0, 0.0]))
    dones = []
    for _ in range(3):
        s, _, _, d, info = step(KEY, s, jnp.zeros((2, 2)))
        dones.append(bool(d))
    assert dones == [False, False, True] and bool(info["truncated"])
    with pytest.raises(ValueError):
        envs_jax.make("volley", no_such_option=1)


def test_serve_ranges(vreset):
    psi = jnp.array(
        [
            [-1.0, -1.0, 0.0],
            [1.0, 1.0, 1.0],
            [0.0, 0.0, 0.0],
            [0.5, -0.5, 1.0],
            [3.0, -7.0, 5.0],  # out of range: clipped
        ]
    )
    state, obs = vreset(KEY, psi)
    want_v = [[-20.0, 10.0], [20.0, 25.0], [0.0, 17.5], [10.0, 13.75], [20.0, 10.0]]
    np.testing.assert_allclose(state.ball[:, 2:], want_v, atol=1e-5)
    np.testing.assert_allclose(state.ball[:, :2], np.tile([0.0, 12.0], (5, 1)))
    np.testing.assert_allclose(
        state.players, np.tile([[-12.0, U, 0.0, 0.0], [12.0, U, 0.0, 0.0]], (5, 1, 1))
    )
    np.testing.assert_array_equal(state.ego_side, [0, 1, 0, 1, 1])
    # Each agent sees itself on the left at x = -1.2, the opponent at +1.2.
    vx, vy = np.asarray(state.ball[:, 2]), np.asarray(state.ball[:, 3])
    for i in range(5):
        v = [vx[i] / 10, vy[i] / 10]
        np.testing.assert_allclose(
            obs[i, 0], [-1.2, 0.15, 0, 0, 0, 1.2, v[0], v[1], 1.2, 0.15, 0, 0], atol=1e-6
        )
        np.testing.assert_allclose(
            obs[i, 1], [-1.2, 0.15, 0, 0, 0, 1.2, -v[0], v[1], 1.2, 0.15, 0, 0], atol=1e-6
        )


def test_side_symmetry(env, rollout):
    # The mirrored scenario (serve vx negated, ego side swapped) with the agents'
    # actions swapped is the same game seen from the other side.
    h = B // 2
    psi = np.asarray(env.spec.sample_psi(jax.random.PRNGKey(5), (h,)))
    mirrored = psi * [-1.0, 1.0, 0.0] + [0.0, 0.0, 1.0] * (1.0 - psi)
    noise = 0.3 * np.asarray(jax.random.normal(jax.random.PRNGKey(6), (T, h, 2, 2)))
    out = rollout(
        np.concatenate([psi, mirrored]),
        jnp.ones((B, 2)),
        np.concatenate([noise, noise[:, :, ::-1]], axis=1),
    )
    a = jax.tree.map(lambda x: x[:h], out)
    m = jax.tree.map(lambda x: x[h:], out)
    live = a["live"] & m["live"]
    assert live.sum() > h * 30  # the games last a while
    np.testing.assert_allclose(a["obs"], m["obs"][..., ::-1, :], atol=1e-4)
    np.testing.assert_array_equal(
        np.where(live[..., None], a["reward"], 0),
        np.where(live[..., None], m["reward"][..., ::-1], 0),
    )
    np.testing.assert_array_equal(np.where(live, a["outcome"], 0), np.where(live, m["outcome"], 0))
    np.testing.assert_array_equal(a["ego"], m["ego"][..., ::-1])
    np.testing.assert_allclose(a["ball"] * [-1, 1, -1, 1], m["ball"], atol=1e-4)


def test_net_walls_and_halves(tracked_games):
    _, _, out = tracked_games
    ball, players = out["ball"], out["players"]
    x, y = ball[..., 0], ball[..., 1]
    live = out["live"]
    assert live.sum() > B * 50  # long rallies: many chances to break through
    # The ball stays in the field.
    assert (np.abs(x) <= W / 2 - B_R).all() and (y <= H - B_R).all() and (y >= U).all()
    # It crosses x = 0 only above the net (the stub keeps it even higher).
    cross = (x[:, 1:] * x[:, :-1] < 0) & live
    assert cross.sum() > B  # the players do return the ball
    assert (np.maximum(y[:, 1:], y[:, :-1])[cross] > WALL_H).all()
    # Players stay on the ground or above, in their own halves.
    px = players[..., 0]
    assert (px[..., 0] <= -(WALL_W / 2 + P_R)).all() and (px[..., 0] >= -(W / 2 - P_R)).all()
    assert (px[..., 1] >= WALL_W / 2 + P_R).all() and (px[..., 1] <= W / 2 - P_R).all()
    assert (players[..., 1] >= U).all()


def test_low_shots_bounce_off_the_net(env):
    # Hard low shots at the net from both sides never get through.
    rng = np.random.default_rng(1)
    n = 64
    s = np.where(np.arange(n) < n // 2, -1.0, 1.0)
    ball = np.stack(
        [
            s * rng.uniform(1.5, 4.0, n),
            rng.uniform(2.5, 3.3, n),
            -s * rng.uniform(10.0, 22.5, n),
            rng.uniform(-2.0, 2.0, n),
        ],
        axis=1,
    )
    far = np.tile([[-22.0, U, 0.0, 0.0], [22.0, U, 0.0, 0.0]], (n, 1, 1))

    def run(state):
        def body(st, _):
            st, _, _, d, info = jax.vmap(env.step, (None, 0, 0))(KEY, st, jnp.zeros((n, 2, 2)))
            return st, (st.ball[:, 0], d, info["outcome"])

        return jax.lax.scan(body, state, None, 40)[1]

    xs, done, outcome = (np.asarray(v) for v in jax.jit(run)(_state(ball, far)))
    first = done.argmax(axis=0)
    assert done.any(axis=0).all()
    for i in range(n):
        assert (xs[: first[i] + 1, i] * s[i] > 0).all()  # stayed on the shooter's side
    # ego is left: the left shooter loses, the right one wins
    np.testing.assert_array_equal(outcome[first, np.arange(n)], s)


def test_jit_vmap_batch(env, vreset, vstep):
    psi = env.spec.sample_psi(jax.random.PRNGKey(7), (B,))
    state, obs = vreset(KEY, psi)
    assert obs.shape == (B, 2, 12) and obs.dtype == jnp.float32
    assert state.ball.shape == (B, 4) and state.players.shape == (B, 2, 4)
    np.testing.assert_array_equal(env.ego_mask(psi)[:, 1], np.asarray(psi[:, 2]) > 0.5)
    np.testing.assert_array_equal(env.ego_mask(psi), jax.vmap(env.ego_mask)(psi))
    action = jax.random.uniform(KEY, (B, 2, 2), minval=-1, maxval=1)
    state, obs, reward, done, info = vstep(KEY, state, action)
    assert obs.shape == (B, 2, 12) and reward.shape == (B, 2) and done.shape == (B,)
    assert set(info) == {"outcome", "ego", "terminated", "truncated"}
    assert info["ego"].shape == (B, 2) and info["outcome"].dtype == jnp.float32
    np.testing.assert_array_equal(info["ego"], env.ego_mask(psi))
    assert np.isfinite(np.asarray(obs)).all()
    assert env.spec.psi_dim == 3 and env.spec.role_gene == 2 and env.spec.team_size == 1


def test_auto_reset(env):
    wrapped = envs_jax.AutoReset(env)
    psi = jnp.array([1.0, -1.0, 0.0])
    step = jax.jit(wrapped.step)
    s, obs0 = wrapped.reset(KEY, psi)
    for _ in range(T):
        s, obs, _, done, info = step(KEY, s, jnp.zeros((2, 2)))
        if done:
            break
    assert bool(done) and float(info["outcome"]) == 1.0
    np.testing.assert_allclose(obs, obs0)
    assert not np.allclose(info["terminal_obs"], obs0)


def test_grad_of_short_rollout():
    # d(return)/d(actions, continuous psi) with the dense surrogate on, through a
    # 120-step rollout that includes a player-ball contact.
    env = Volley(dense_weight=1.0)
    steps = 120

    def ret(pert, cont_psi):
        psi = jnp.concatenate([cont_psi, jnp.zeros(1)])
        s, o = env.reset(KEY, psi)

        def body(carry, p):
            s, o = carry
            s, o, r, _, _ = env.step(KEY, s, tracking_action(o) * 0.5 + p)
            return (s, o), (r.sum(), s.ball[2])

        rewards, ball_vx = jax.lax.scan(body, (s, o), pert)[1]
        return rewards.sum(), ball_vx

    pert = 0.1 * jax.random.normal(KEY, (steps, 2, 2))
    # a fast serve (speed-capped, so its x depends on both psi values) to the left
    grad = jax.jit(jax.grad(ret, argnums=(0, 1), has_aux=True))
    (g_a, g_psi), ball_vx = grad(pert, jnp.array([-0.5, 0.9]))
    g_a, g_psi, ball_vx = np.asarray(g_a), np.asarray(g_psi), np.asarray(ball_vx)
    assert (np.diff(np.sign(ball_vx)) != 0).any()  # the ball was hit back
    assert np.isfinite(g_a).all() and np.isfinite(g_psi).all()
    assert np.abs(g_a[..., 0]).sum() > 0 and np.abs(g_psi).min() > 0


def test_tracking_beats_idle(tracked_games, rollout):
    # The scripted player is a usable opponent: it beats a player standing still,
    # from either side, and two of them play long, mostly undecided games.
    psi, _, both = tracked_games
    psi = psi.copy()
    psi[:, 2] = 0.0  # ego left
    track = np.tile([1.0, 0.0], (B, 1))
    track[B // 2 :] = [0.0, 1.0]
    out = rollout(psi, track, np.zeros((T, B, 2, 2), np.float32))
    first = out["done"].argmax(axis=1)
    outcome = out["outcome"][np.arange(B), first]
    assert (outcome[: B // 2] == 1).mean() > 0.9 and (outcome[B // 2 :] == -1).mean() > 0.9
    assert (~both["terminated"].any(axis=1)).mean() > 0.3
