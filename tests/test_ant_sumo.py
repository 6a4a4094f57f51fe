"""Ant sumo (MJX): the MJX step against CPU MuJoCo on the same MJCF, the rules (ring-out,
fall, ties), the side swap, the model's facts, jit/vmap/grad through a short rollout."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs_jax
from envs_jax.ant_sumo import ASSET, AntSumo, AntSumoState, stance_action

KEY = jax.random.PRNGKey(0)
PSI0, PSI1 = jnp.zeros(1), jnp.ones(1)
TORSO = np.r_[0:3, 15:18]  # torso xyz of both ants in qpos
HINGES = np.r_[7:15, 22:30]
# Written out again on purpose (not imported from the module under test).
RING, FALL = 2.5, 0.3


@pytest.fixture(scope="module")
def env():
    return envs_jax.make("ant_sumo", reset_noise=0.0)


@pytest.fixture(scope="module")
def step(env):
    """The one compiled agent step of the default physics, shared by the tests."""
    return jax.jit(env.step)


def _start(env, qpos=None, qvel=None, psi=PSI0):
    state, _ = env.reset(KEY, psi)
    if qpos is not None:
        state = state.replace(qpos=jnp.asarray(qpos, jnp.float32))
    if qvel is not None:
        state = state.replace(qvel=jnp.asarray(qvel, jnp.float32))
    return state


def _smooth_controls(steps, amp, seed):
    rng = np.random.default_rng(seed)
    phase, freq = rng.uniform(0, 2 * np.pi, 16), rng.uniform(0.5, 2.0, 16)
    t = np.arange(steps)[:, None] * 0.015
    return (amp * np.sin(2 * np.pi * freq * t + phase)).astype(np.float32)


def _cpu_rollout(model, qpos, qvel, controls, substeps):
    """CPU MuJoCo (float64): ``substeps`` ``mj_step`` per agent step; qpos after each."""
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:] = qpos, qvel
    out = []
    for c in controls:
        d.ctrl[:] = c
        for _ in range(substeps):
            mujoco.mj_step(model, d)
        out.append(d.qpos.copy())
    return np.array(out)


def _approach(x0, v0):
    """Both ants at x = -x0 and +x0, sliding toward each other at v0 (m/s)."""
    m = mujoco.MjModel.from_xml_path(ASSET)
    qpos = m.key_qpos[0].copy()
    qpos[0], qpos[15] = -x0, x0
    qvel = np.zeros(m.nv)
    qvel[0], qvel[14] = v0, -v0
    return qpos, qvel


# -- the model -------------------------------------------------------------------------


def test_model_facts(env):
    m = env.mj_model
    assert (m.nq, m.nv, m.nu) == (30, 28, 16)
    np.testing.assert_allclose(m.actuator_gear[:, 0], 150.0)
    np.testing.assert_allclose(m.actuator_ctrlrange, np.tile([-1.0, 1.0], (16, 1)))
    names = [m.joint(int(j)).name for j in m.actuator_trnid[:8, 0]]
    assert names == [f"ant0/{j}_{k}" for k in (4, 1, 2, 3) for j in ("hip", "ankle")]
    for i in range(m.njnt):
        name = m.joint(i).name
        rng = np.degrees(m.jnt_range[i])
        if "hip" in name:
            np.testing.assert_allclose(rng, [-30, 30], atol=1e-4)
        elif "ankle" in name:
            np.testing.assert_allclose(sorted(np.abs(rng)), [30, 70], atol=1e-4)
    # MJX settings: Newton, few iterations, Euler, a contact budget.
    assert m.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON and m.opt.iterations == 1
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert env.timestep * env.substeps == pytest.approx(0.015)  # reference: 0.003 s x 5
    assert env.max_contact_points < 20 and env.max_geom_pairs <= 8
    # Spawns: x = -1 facing +x and x = +1 facing -x, standing (above the fall height).
    state = _start(env)
    q = np.asarray(state.qpos)
    np.testing.assert_allclose(q[TORSO[[0, 1, 3, 4]]], [-1, 0, 1, 0])
    assert min(q[2], q[17]) > FALL + 0.2
    obs = np.asarray(env._obs(state))
    np.testing.assert_allclose(obs[:, 30:33], [[2, 0, 0], [2, 0, 0]], atol=1e-6)  # ahead


def test_contacts_only_ant_floor_and_ant_ant(env):
    from mujoco.mjx._src.collision_driver import geom_pairs

    m = env.mj_model
    owner = [m.geom(i).name.split("/")[0] for i in range(m.ngeom)]
    kinds = set()
    for g1, g2, _ in geom_pairs(m):
        a, b = sorted((owner[g1], owner[g2]))
        assert a != b, f"self-collision {m.geom(g1).name} {m.geom(g2).name}"
        kinds.add((a, b))
    assert kinds == {("ant0", "ant1"), ("ant0", "floor"), ("ant1", "floor")}


# -- MJX against CPU MuJoCo ------------------------------------------------------------


def test_mjx_matches_cpu_mujoco_converged_solver():
    """Same MJCF, same settings, solver run to convergence (so that both compute the
    same constraint forces): 200 physics steps, apart and colliding, within 1 cm."""
    env = envs_jax.make("ant_sumo", reset_noise=0.0, solver_iterations=30)
    step = jax.jit(env.step)
    cases = [(_approach(1.0, 0.0), 1.0), (_approach(0.72, 0.5), 0.3)]
    for (qpos, qvel), amp in cases:
        controls = _smooth_controls(100, amp, 1)
        state = _start(env, qpos, qvel)
        got = []
        for c in controls:
            state, *_ = step(KEY, state, jnp.asarray(c.reshape(2, 8)))
            got.append(np.asarray(state.qpos))
        want = _cpu_rollout(env.mj_model, qpos, qvel, controls, env.substeps)
        got = np.array(got)
        np.testing.assert_allclose(got[:, TORSO], want[:, TORSO], atol=1e-2)
        np.testing.assert_allclose(got[:, HINGES], want[:, HINGES], atol=5e-2)
        assert np.ptp(want[:, 0]) > 0.05  # the ants moved


def test_mjx_default_solver_one_step_matches_cpu(env, step):
    """The default 1-iteration solver: from each state of a CPU trajectory (100 agent
    steps, the ants colliding), one MJX agent step lands near CPU MuJoCo's."""
    m = env.mj_model
    qpos, qvel = _approach(0.7, 2.0)
    controls = _smooth_controls(100, 1.0, 1)
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = qpos, qvel
    err = []
    base = _start(env)
    for c in controls:
        state = base.replace(
            qpos=jnp.asarray(d.qpos, jnp.float32),
            qvel=jnp.asarray(d.qvel, jnp.float32),
            warmstart=jnp.asarray(d.qacc_warmstart, jnp.float32),
        )
        state, *_ = step(KEY, state, jnp.asarray(c.reshape(2, 8)))
        d.ctrl[:] = c
        for _ in range(env.substeps):
            mujoco.mj_step(m, d)
        err.append(np.abs(np.asarray(state.qpos)[TORSO] - d.qpos[TORSO]).max())
    err = np.array(err)
    assert np.median(err) < 1e-3 and np.percentile(err, 95) < 6e-3 and err.max() < 2e-2, err


def test_timestep_close_to_reference_integration():
    """Our 2 x 0.0075 s Euler steps (1 Newton iteration) against the reference's 5 x
    0.003 s RK4 (converged solver), CPU MuJoCo: one agent step from the same states
    moves the torsos alike, and both settle at the same standing height."""
    ours = AntSumo().mj_model
    ref = mujoco.MjModel.from_xml_path(ASSET)
    ref.opt.timestep, ref.opt.integrator = 0.003, mujoco.mjtIntegrator.mjINT_RK4
    ref.opt.iterations, ref.opt.ls_iterations = 100, 50
    qpos, qvel = _approach(0.75, 1.0)
    d = mujoco.MjData(ours)
    d.qpos[:], d.qvel[:] = qpos, qvel
    err = []
    for c in _smooth_controls(100, 0.5, 2):
        r = mujoco.MjData(ref)
        r.qpos[:], r.qvel[:], r.ctrl[:] = d.qpos, d.qvel, c
        for _ in range(5):
            mujoco.mj_step(ref, r)
        d.ctrl[:] = c
        for _ in range(2):
            mujoco.mj_step(ours, d)
        err.append(np.abs(r.qpos[TORSO] - d.qpos[TORSO]).max())
    assert np.median(err) < 3e-3 and max(err) < 3e-2, np.percentile(err, [50, 95, 100])
    rest = [mujoco.MjData(m) for m in (ours, ref)]
    for m, r, n in zip((ours, ref), rest, (2, 5), strict=True):
        mujoco.mj_resetDataKeyframe(m, r, 0)
        for _ in range(100 * n):
            mujoco.mj_step(m, r)
    assert abs(rest[0].qpos[2] - rest[1].qpos[2]) < 5e-3


# -- rules ---------------------------------------------------------------------------


def _run_until_done(step, state, action, limit):
    """Step until done; returns (states before each step, last outputs, steps)."""
    before = []
    for n in range(1, limit + 1):
        before.append(state)
        state, obs, reward, done, info = step(KEY, state, action)
        if bool(done):
            return before, (state, obs, reward, done, info), n
    raise AssertionError(f"not done within {limit} steps")


def test_a_ring_inside_the_spawns_is_refused():
    with pytest.raises(ValueError, match="ring_radius must exceed"):
        envs_jax.make("ant_sumo", ring_radius=1.0)
    assert envs_jax.make("ant_sumo", ring_radius=1.5).ring_radius == 1.5


def test_ring_out_is_a_loss_detected_on_the_crossing_step(env, step):
    qpos, qvel = _approach(1.0, 0.0)
    qpos[15] = 2.0
    qvel[14] = 8.0  # ant 1 thrown toward the edge at 8 m/s (friction and armature slow it)
    zero = jnp.zeros((2, 8))
    for psi, ego_outcome in ((PSI0, 1.0), (PSI1, -1.0)):
        before, (state, _, reward, _, info), n = _run_until_done(
            step, _start(env, qpos, qvel, psi), zero, 100
        )
        r = [np.hypot(*np.asarray(s.qpos)[15:17]) for s in before]
        assert n > 3 and max(r) <= RING  # not decided while inside
        assert np.hypot(*np.asarray(state.qpos)[15:17]) > RING
        assert bool(info["terminated"]) and not bool(info["truncated"])
        assert float(info["outcome"]) == ego_outcome
        # +100 to the winner, -20 to the loser, plus the small dense terms
        assert 90 < float(reward[0]) < 110 and -30 < float(reward[1]) < -10


def test_fall_is_a_loss(env, step):
    qpos, qvel = _approach(1.0, 0.0)
    qpos[2], qpos[3:7] = 0.6, [0.0, 1.0, 0.0, 0.0]  # ant 0 upside down, dropped
    before, (state, _, reward, _, info), n = _run_until_done(
        step, _start(env, qpos, qvel, PSI0), jnp.zeros((2, 8)), 100
    )
    assert all(float(s.qpos[2]) > FALL for s in before) and float(state.qpos[2]) <= FALL
    assert float(info["outcome"]) == -1.0 and bool(info["terminated"])
    assert -30 < float(reward[0]) < -10 and 90 < float(reward[1]) < 110
    assert float(env._obs(state)[0, 3]) < -0.9  # its own frame sees the world's up as down


def test_both_lose_on_one_step_is_a_tie(env, step):
    qpos, _ = _approach(1.0, 0.0)
    qpos[0], qpos[15] = -2.55, 2.55
    state, _, reward, done, info = step(KEY, _start(env, qpos), jnp.zeros((2, 8)))
    assert bool(done) and bool(info["terminated"]) and float(info["outcome"]) == 0.0
    np.testing.assert_allclose(np.asarray(reward), [-20.0, -20.0], atol=1.0)


def test_standing_players_tie_at_the_time_limit(env, step):
    state, obs = env.reset(KEY, PSI1)
    n, done = 0, False
    while not done and n < env.max_steps + 5:
        state, obs, reward, done, info = step(KEY, state, stance_action(obs))
        n, done = n + 1, bool(done)
    assert n == env.max_steps and bool(info["truncated"]) and not bool(info["terminated"])
    assert float(info["outcome"]) == 0.0 and abs(float(reward[0])) < 1.0
    assert float(state.qpos[2]) > 0.4 and float(state.qpos[17]) > 0.4  # still standing


def test_dense_terms_reward_approach_and_centre():
    env = AntSumo(reset_noise=0.0, approach_weight=1.0, centre_weight=0.0)
    state = _start(env)
    near = state.replace(qpos=state.qpos.at[0].set(-0.5))  # ant 0 0.5 m nearer
    np.testing.assert_allclose(env._potential(near.qpos) - env._potential(state.qpos), [0.5] * 2)
    env = AntSumo(reset_noise=0.0, approach_weight=0.0, centre_weight=2.0)
    np.testing.assert_allclose(env._potential(near.qpos) - env._potential(state.qpos), [1.0, 0])


# -- side swap -------------------------------------------------------------------------


def _mirror(state: AntSumoState) -> AntSumoState:
    """The world turned 180 degrees about z, and the two ants' slots swapped."""

    def qpos(q):
        q = q.reshape(2, 15)
        w, x, y, z = (q[:, 3 + i] for i in range(4))
        q = q.at[:, 0:2].multiply(-1).at[:, 3:7].set(jnp.stack([-z, -y, x, w], -1))
        return q[::-1].reshape(30)

    def vel(v):  # world linear part turns, torso-frame angular part and hinges do not
        return v.reshape(2, 14).at[:, 0:2].multiply(-1)[::-1].reshape(28)

    return state.replace(
        qpos=qpos(state.qpos), qvel=vel(state.qvel), warmstart=vel(state.warmstart)
    )


def test_side_swap_mirrors_observation(env, step):
    # The start is symmetric: both ants see the same thing; the role gene moves the ego.
    s0, o0 = env.reset(KEY, PSI0)
    s1, o1 = env.reset(KEY, PSI1)
    np.testing.assert_array_equal(np.asarray(o0[0]), np.asarray(o0[1]))
    np.testing.assert_array_equal(np.asarray(o0), np.asarray(o1))
    assert env.ego_mask(PSI0).tolist() == [True, False]
    assert env.ego_mask(PSI1).tolist() == [False, True]
    # Any state: the mirrored state's observations are the swapped observations, and
    # stepping it with swapped actions stays the mirror image.
    noisy = envs_jax.make("ant_sumo")
    state, _ = noisy.reset(jax.random.PRNGKey(3), PSI0)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (40, 2, 8)).astype(np.float32)
    for a in acts[:30]:
        state, *_ = step(KEY, state, jnp.asarray(a))
    mirror = _mirror(state)
    np.testing.assert_allclose(env._obs(mirror), env._obs(state)[::-1], atol=2e-5)
    for a in acts[30:33]:
        state, obs, r, _, info = step(KEY, state, jnp.asarray(a))
        mirror, obs_m, r_m, _, info_m = step(KEY, mirror, jnp.asarray(a[::-1]))
        np.testing.assert_allclose(obs_m, obs[::-1], atol=2e-3)
        np.testing.assert_allclose(r_m, r[::-1], atol=2e-3)


# -- compilation, jit / vmap / grad --------------------------------------------------


def test_one_compiled_step_for_reset_and_stepped_states(env):
    # Traces counted, not dispatch-cache entries: newer JAX keeps one entry per
    # committed/uncommitted argument set for the same compiled program.
    traces = {"reset": 0, "step": 0}

    def counted(name, fn):
        def run(*args):
            traces[name] += 1
            return fn(*args)

        return jax.jit(run)

    reset, step = counted("reset", env.reset), counted("step", env.step)
    s, _ = reset(KEY, PSI0)
    s, *_ = step(KEY, s, jnp.zeros((2, 8)))
    s2, _ = reset(jax.random.PRNGKey(5), PSI1)
    step(KEY, s2, jnp.ones((2, 8)))
    assert traces == {"reset": 1, "step": 1}
    assert jax.tree.structure(s) == jax.tree.structure(s2)
    for a, b in zip(jax.tree.leaves(s), jax.tree.leaves(s2), strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape


@pytest.mark.slow
def test_jit_vmap_and_grad_through_a_short_rollout():
    # One physics substep an agent step and XLA's optimisations off: the same
    # MJX step differentiated, in a fraction of the default physics' compile time.
    env = envs_jax.make("ant_sumo", reset_noise=0.0, substeps=1)
    step = jax.jit(env.step)
    n = 3

    def rollout(actions, qvel0):
        state = _start(env).replace(qvel=qvel0)

        def body(state, a):
            state, _, reward, _, _ = env.step(KEY, state, a)
            return state, reward

        state, rewards = jax.lax.scan(body, state, actions)
        return rewards[:, 0].sum() + state.qpos[0]  # dense rewards and ant 0's advance

    rng = np.random.default_rng(1)
    actions = jnp.asarray(rng.uniform(-1, 1, (4, n, 2, 8)), jnp.float32)
    qvel0 = jnp.zeros((4, 28)).at[:, 0].set(jnp.array([0.0, 0.5, 1.0, 1.5]))
    # one compiled program: the rollout's value and gradient, vmapped over 4 envs
    value_and_grad = jax.jit(jax.vmap(jax.value_and_grad(rollout, argnums=(0, 1))))
    batched, (ga, gv) = value_and_grad(actions, qvel0)
    for i in range(4):  # the vmapped rollout is the unbatched step, one env at a time
        state = _start(env).replace(qvel=qvel0[i])
        total = 0.0
        for a in actions[i]:
            state, _, reward, _, _ = step(KEY, state, a)
            total += float(reward[0])
        np.testing.assert_allclose(batched[i], total + float(state.qpos[0]), rtol=1e-4, atol=1e-4)
    # gradients through the physics, checked against central differences of ant 0's
    # start velocity (the same program on perturbed starts)
    assert np.all(np.isfinite(ga)) and np.all(np.isfinite(gv)) and float(jnp.abs(ga).sum()) > 0
    eps = jnp.array([1e-2, -1e-2, 5e-3, -5e-3])
    probe = qvel0[1] + eps[:, None] * jnp.eye(28)[0]
    f, _ = value_and_grad(jnp.broadcast_to(actions[1], actions.shape), probe)
    fd = np.array([(f[0] - f[1]) / 2e-2, (f[2] - f[3]) / 1e-2])
    np.testing.assert_allclose(fd, float(gv[1, 0]), rtol=0.1, atol=2e-3)
    assert abs(float(gv[1, 0])) > 1e-2


def _ant_push():
    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("ant_push", root / "benchmarks/ant_push.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_push_search_scripts_and_games_match_a_plain_loop():
    """benchmarks/ant_push.py: the gait formula against NumPy, and its scanned,
    frozen-after-the-end game against a Python loop over the env's steps."""
    mod = _ant_push()
    rng = np.random.default_rng(3)
    params = rng.normal(0.0, 0.8, (3, 25)).astype(np.float32)
    steps = 12
    t = np.arange(steps)[:, None] * 0.015
    for p in params:
        freq = 0.5 + 3.5 / (1.0 + np.exp(-p[-1]))
        want = np.clip(
            np.abs(p[:8]) * np.sin(2 * np.pi * freq * t + np.pi * p[8:16]) + p[16:24], -1, 1
        )
        np.testing.assert_allclose(
            mod.script_actions(jnp.asarray(p), steps, 0.015), want, atol=1e-5
        )

    # a ring just wider than the spawn radius: most scripts push their own ant out
    # within the 12 steps, so the games end and the frozen tail is exercised
    env = envs_jax.make("ant_sumo", reset_noise=0.0, ring_radius=1.02, max_steps=steps)
    play = jax.jit(jax.vmap(mod.make_play(env, "zero", steps)))
    keys = jax.random.split(KEY, len(params))
    outcome, r_opp, r_own = play(keys, jnp.asarray(params))
    ended = 0
    step = jax.jit(env.step)
    for i, p in enumerate(params):
        acts = np.asarray(mod.script_actions(jnp.asarray(p), steps, 0.015))
        state, _ = env.reset(keys[i], PSI0)
        want_outcome, want_opp, want_own = 0.0, 1.0, 1.0
        for a in acts:
            state, _, _, done, info = step(
                keys[i], state, jnp.stack([jnp.asarray(a), jnp.zeros(8)])
            )
            radius = np.hypot(*np.asarray(state.qpos).reshape(2, -1)[:, :2].T)
            want_opp, want_own = max(want_opp, radius[1]), max(want_own, radius[0])
            if bool(done):
                want_outcome = float(info["outcome"]) if bool(info["terminated"]) else 0.0
                ended += bool(info["terminated"])
                break
        assert float(outcome[i]) == want_outcome
        np.testing.assert_allclose([r_opp[i], r_own[i]], [want_opp, want_own], atol=1e-5)
    assert ended >= 1
