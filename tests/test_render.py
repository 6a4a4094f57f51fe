"""Watching a match: the recorded trajectory against the episode scan, each game's
frames (moving, both players in their colours), the GIF file, Ant sumo's top-down
fallback without OpenGL, ACM's 3-D paths, and ``gemsjax render`` on a trained run."""

from __future__ import annotations

import importlib.util

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import tiny_config
from PIL import Image

import envs_jax
import train as train_cli
from envs_jax.base import SIDE_COLORS, Circle, Frame, Line, Rect, Text
from gemsjax import acting, render
from gemsjax.run import train

KEY = jax.random.PRNGKey(3)
GAMES_2D = ("pong", "volley", "simple_adversary")


def _has(img: Image.Image, color) -> int:
    """Pixels of exactly ``color`` in ``img``."""
    return int((np.asarray(img.convert("RGB")) == np.array(color, np.uint8)).all(-1).sum())


def _field(pic: Image.Image) -> Image.Image:
    """A picture without its header (which shows both colours in any case)."""
    return pic.crop((0, render.HEADER, pic.width, pic.height))


def test_paint_maps_world_to_pixels_y_up():
    frame = Frame(
        (0.0, 0.0, 2.0, 1.0),
        (
            Rect(0.0, 0.0, 1.0, 0.5, (255, 0, 0)),  # lower left quarter
            Circle(1.5, 0.75, 0.1, (0, 0, 255)),  # upper right
            Line(0.0, 1.0, 2.0, 1.0, (0, 255, 0), 3),
            Text(1.5, 0.25, "hi", (0, 0, 0), 10),
        ),
    )
    img = np.asarray(render.paint(frame, width=200))
    assert img.shape == (100, 200, 3)
    assert (img[90, 10] == (255, 0, 0)).all() and (img[10, 10] != (255, 0, 0)).any()
    assert (img[25, 150] == (0, 0, 255)).all()
    assert (img[0, 100] == (0, 255, 0)).all()
    assert (img[70:80, 140:160] < 128).all(-1).any()  # some dark text pixels


def test_games_own_their_pictures():
    for game in GAMES_2D:
        assert envs_jax.make(game).has_frame(), game
    if importlib.util.find_spec("mujoco") is not None:
        assert envs_jax.make("ant_sumo").has_frame()
    if importlib.util.find_spec("jsbsim") is not None:
        acm = envs_jax.make("acm", workers=0)
        assert acm.has_positions() and not acm.has_frame()


def test_trajectory_is_the_episode():
    """Same keys, same steps: the trajectory's first episode is episode()'s."""
    env = envs_jax.make("pong", max_steps=80)
    psi = acting.balanced_psi(env.spec, KEY, 4)
    ego, opp = acting.scripted_policy(env), acting.random_policy(1)

    @jax.jit
    def both(psi, key):
        state, obs = jax.vmap(env.reset)(jax.random.split(key, 4), psi)
        seats = acting.Seats.of(jax.vmap(env.ego_mask)(psi), 1)
        ep = acting.episode(env, seats, ego, opp, state, obs, key, 80)
        tr = acting.trajectory(env, seats, ego, opp, state, obs, key, 80)
        ret = jnp.where(tr.live, jax.vmap(seats.ego_mean)(tr.reward), 0.0).sum(0)
        return ep, tr, ret, state

    ep, tr, ret, state = both(psi, KEY)
    np.testing.assert_array_equal(tr.first_outcome, ep.outcome)
    np.testing.assert_array_equal(tr.steps, ep.steps)
    np.testing.assert_allclose(ret, ep.ego_return, atol=1e-6)
    np.testing.assert_array_equal(tr.state.ball[0], state.ball)
    assert tr.obs.shape == (81, 4, 2, 6) and tr.reward.shape == (80, 4, 2)
    assert (ep.outcome != 0).all()  # random paddles lose: every episode ended


@pytest.fixture(scope="module", params=GAMES_2D)
def recording(request):
    """Two short games (one from each side) of the scripted player against a random one."""
    game = request.param
    opts = {} if game == "simple_adversary" else {"max_steps": 60}
    env = envs_jax.make(game, **opts)
    psi = acting.balanced_psi(env.spec, KEY, 2)
    opp = acting.random_policy(env.spec.act_dim)
    return render.record(env, acting.scripted_policy(env), opp, psi, KEY)


def test_frames_move_and_show_both_players(recording):
    rec = recording
    pics, durations = render.images(rec, ("scripted", "random"), width=160)
    assert len(pics) == int((rec.steps + 1).sum()) == len(durations)
    assert len({p.size for p in pics}) == 1  # one scale for the whole animation
    start = 0
    for g in range(rec.games):
        first, last = pics[start], pics[start + rec.steps[g]]
        for color in SIDE_COLORS:
            assert _has(_field(first), color) > 10, (rec.env.spec.name, g, color)
        assert not np.array_equal(np.asarray(_field(first)), np.asarray(_field(last)))
        assert durations[start + rec.steps[g]] == render.END_HOLD_MS
        start += rec.steps[g] + 1


def test_gif_opens_with_the_expected_frames(recording, tmp_path):
    rec = recording
    pics, durations = render.images(rec, ("scripted", "random"), width=160, every=4, fps=20)
    expected = sum(len(render.frame_steps(s, 4)) for s in rec.steps)
    path = render.write(pics, durations, tmp_path / "m.gif")
    with Image.open(path) as gif:
        assert gif.n_frames == expected == len(pics)
        gif.seek(1)
        assert gif.info["duration"] == 50
    assert render.frame_steps(9, 4) == [0, 4, 8, 9] and render.frame_steps(8, 4) == [0, 4, 8]
    with pytest.raises(render.RenderError, match="gif or an .mp4"):
        render.write(pics, durations, tmp_path / "m.png")
    if render.mp4_available():  # each picture repeated for its duration, at 20 fps
        import imageio_ffmpeg

        mp4 = render.write(pics, durations, tmp_path / "m.mp4", fps=20)
        frames, _ = imageio_ffmpeg.count_frames_and_secs(str(mp4))
        assert frames == len(pics) - rec.games + rec.games * render.END_HOLD_MS * 20 // 1000
    else:
        with pytest.raises(render.RenderError, match="imageio-ffmpeg"):
            render.write(pics, durations, tmp_path / "m.mp4")


def _ant_recording(env, steps=12):
    """Ant states from CPU MuJoCo under random controls, from the spawn (MJX would
    compile for a minute on a small CPU; the picture needs only qpos)."""
    import mujoco

    from envs_jax.ant_sumo import AntSumoState

    m, spawn, _ = env.physics
    d = mujoco.MjData(m)
    d.qpos[:] = spawn
    rng = np.random.default_rng(0)
    qpos = [d.qpos.copy()]
    for _ in range(steps):
        d.ctrl[:] = rng.uniform(-1, 1, m.nu)
        for _ in range(env.substeps):
            mujoco.mj_step(m, d)
        qpos.append(d.qpos.copy())
    n = steps + 1
    states = AntSumoState(
        qpos=np.asarray(qpos, np.float32)[:, None],
        qvel=np.zeros((n, 1, m.nv), np.float32),
        warmstart=np.zeros((n, 1, m.nv), np.float32),
        t=np.arange(n, dtype=np.int32)[:, None],
        ego_side=np.zeros((n, 1), np.int32),
    )
    done = np.array([False])
    return render.Recording(env, np.zeros((1, 1)), states, np.array([steps]), np.zeros(1), done)


@pytest.mark.skipif(importlib.util.find_spec("mujoco") is None, reason="needs mujoco")
@pytest.mark.filterwarnings("ignore:.*(DISPLAY|GLFW)")  # GLFW's complaints without a display
def test_ant_top_down_fallback_runs_headless(monkeypatch, tmp_path):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    env = envs_jax.make("ant_sumo")
    rec = _ant_recording(env)
    pics, durations = render.images(rec, ("ego", "stance"), width=160, view="auto")
    assert len(pics) == 13
    first, last = _field(pics[0]), _field(pics[-1])
    a = np.asarray(first)
    for side, color in enumerate(SIDE_COLORS):  # ant 0 spawns left, ant 1 right
        cols = np.nonzero((a == np.array(color, np.uint8)).all(-1))[1]
        assert len(cols) > 10 and (cols.mean() < 80) == (side == 0)
    assert not np.array_equal(np.asarray(first), np.asarray(last))
    with Image.open(render.write(pics, durations, tmp_path / "ant.gif")) as gif:
        assert gif.n_frames == 13
    try:  # MuJoCo's own renderer: pictures where OpenGL works, a clear error elsewhere
        pics, _ = render.images(rec, width=160, view="mujoco")
        assert len(pics) == 13
    except render.RenderError as e:
        assert "MUJOCO_GL" in str(e)


@pytest.mark.skipif(importlib.util.find_spec("jsbsim") is None, reason="needs jsbsim")
def test_acm_paths_in_3d(tmp_path):
    from envs_jax.jsbsim import scenario_to_ic

    env = envs_jax.make("acm", workers=0, max_time=2.0)  # 10 agent steps, in-process JSBSim
    psi = acting.balanced_psi(env.spec, KEY, 2)
    pursuit = acting.scripted_policy(env)
    rec = render.record(env, pursuit, pursuit, psi, KEY)
    assert rec.states is None and rec.positions.shape == (11, 2, 2, 3)
    assert np.isfinite(rec.positions).all() and rec.ended.all()
    start = scenario_to_ic(np.asarray(psi))[..., :3]  # ft north, ft east, altitude
    np.testing.assert_allclose(rec.positions[0], start, atol=5.0)
    assert (np.abs(np.diff(rec.positions, axis=0)) > 0).any()
    pics, durations = render.images(rec, ("ego", "pursuit"), width=160, every=5)
    assert len(pics) == 6
    with Image.open(render.write(pics, durations, tmp_path / "acm.gif")) as gif:
        assert gif.n_frames == 6
    with Image.open(render.trajectory_plot(rec, tmp_path / "acm.png")) as png:
        assert png.width > 100


def test_cli_help(capsys):
    assert train_cli.main(["render", "--help"]) == 0
    out = capsys.readouterr().out
    for flag in ("--vs", "--seed-index", "--psi", "--games", "--out", "--every", "--view"):
        assert flag in out


@pytest.mark.slow
def test_cli_renders_a_trained_run(tmp_path, capsys):
    run = train(tiny_config("pong", epochs=1, out=str(tmp_path / "run")))
    out = tmp_path / "m.gif"
    argv = ["render", str(run), "--games", "2", "--every", "10", "--out", str(out)]
    assert train_cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert f"wrote {out}" in printed and "game 2:" in printed
    n = int(printed.split(f"wrote {out} (")[1].split(" ")[0])
    with Image.open(out) as gif:
        assert gif.n_frames == n
    # Another run as the opponent (itself), a fixed scenario from the right side.
    argv = ["render", str(run), "--vs", str(run), "--psi", "0.5", "1", "0", "1", "--out", str(out)]
    assert train_cli.main(argv) == 0
    assert "ego side 1 (--psi 0.5 1 0 1)" in capsys.readouterr().out
    bad_args = [
        (["--psi", "0.5"], "--psi takes 4 values"),
        (["--out", str(tmp_path / "m.png")], "write a .gif or an .mp4"),
        (["--vs", str(tmp_path / "nowhere")], "no such run folder"),
    ]
    if not render.mp4_available():
        bad_args.append((["--out", str(tmp_path / "m.mp4")], "imageio-ffmpeg"))
    for bad, message in bad_args:
        assert train_cli.main(["render", str(run), *bad]) == 2
        assert message in capsys.readouterr().err
