"""Watching a match: a recorded episode of a trained agent against an opponent,
painted into frames and written as an animated GIF (or MP4).

- :func:`record` plays the games in one jitted :func:`gemsjax.acting.trajectory`
  scan and keeps every state; a 3-D game whose positions live outside JAX (ACM:
  JSBSim on the host) is stepped one jitted step at a time instead, its
  positions read after each step.
- :func:`paint` turns a game's :class:`envs_jax.base.Frame` (shapes in world
  coordinates, from ``env.frame(state)``) into an RGB image with Pillow.
- :func:`images` gives one picture per recorded step, under a header naming
  the players in their colours, the game and step, and, on an episode's last
  frame, its outcome and the score so far. Ant sumo may use MuJoCo's own
  renderer (``view="mujoco"``, needs an OpenGL context: EGL or OSMesa); its
  top-down :meth:`~envs_jax.ant_sumo.AntSumo.frame` is the fallback. A 3-D game
  gets a trajectory plot (matplotlib's 3-D axes), growing frame by frame.
- :func:`write` writes ``.gif`` (Pillow) or ``.mp4`` (imageio-ffmpeg, when
  installed).

``gemsjax render`` (:mod:`gemsjax.render_cli`) is the command line over these.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from PIL import Image, ImageDraw, ImageFont

import envs_jax
from envs_jax.base import SIDE_COLORS, Circle, Color, Frame, Line, Rect, Text
from gemsjax import acting

HEADER = 36
"""Pixels above the field: the players, the step, the outcome."""
END_HOLD_MS = 1500
"""How long an episode's last frame stays on screen."""
VIEWS = ("auto", "shapes", "mujoco")


class RenderError(ValueError):
    """A match that cannot be drawn or written as asked."""


@dataclasses.dataclass(frozen=True)
class Recording:
    """Games of one env, time first: ``states`` ``[H + 1, G, ...]`` (host arrays;
    None for a game drawn from ``positions`` only), ``positions`` ``[H + 1, G, N,
    3]`` for a 3-D game; per game its ``steps``, ego ``outcome`` and whether it
    ``ended`` within the horizon."""

    env: envs_jax.Env
    psi: np.ndarray  # [G, psi_dim]
    states: Any
    steps: np.ndarray  # int [G]
    outcome: np.ndarray  # [G] +1, 0, -1
    ended: np.ndarray  # bool [G]
    positions: np.ndarray | None = None

    @property
    def games(self) -> int:
        return len(self.steps)

    def state(self, t: int, game: int) -> Any:
        """One env's state after ``t`` steps of game ``game``."""
        return jax.tree.map(lambda x: x[t, game], self.states)

    def ego_side(self, game: int) -> int:
        """The side (0 or 1) the ego plays in game ``game`` (its role gene)."""
        spec = self.env.spec
        low, high = spec.psi_low[spec.role_gene], spec.psi_high[spec.role_gene]
        return int(np.round(np.clip(self.psi[game, spec.role_gene], low, high)) - low)


def record(
    env: envs_jax.Env,
    ego: acting.Policy,
    opponent: acting.Policy,
    psi,
    key: jax.Array,
    horizon: int | None = None,
) -> Recording:
    """One episode per row of ``psi`` ``[G, psi_dim]`` between ``ego`` and
    ``opponent`` (policies of :mod:`gemsjax.acting`), up to ``horizon`` steps
    (default: the game's ``max_steps``)."""
    psi = jnp.atleast_2d(env.check_psi(psi))
    horizon = env.spec.max_steps if horizon is None else horizon
    if env.has_frame():
        run = jax.jit(functools.partial(_trajectory, env, ego, opponent, horizon=horizon))
        tr = jax.device_get(run(psi, key))
        ended = np.asarray((tr.live & tr.done).any(0))
        steps, outcome = np.asarray(tr.steps), np.asarray(tr.first_outcome)
        return Recording(env, np.asarray(psi), tr.state, steps, outcome, ended)
    if env.has_positions():
        return _record_stepwise(env, ego, opponent, psi, key, horizon)
    raise RenderError(
        f"{env.spec.name} has neither a 2-D frame (Env.frame) nor 3-D positions "
        "(Env.positions): nothing to draw"
    )


def _start(env, psi, key):
    k_reset, k_run = jax.random.split(key)
    state, obs = jax.vmap(env.reset)(jax.random.split(k_reset, psi.shape[0]), psi)
    seats = acting.Seats.of(jax.vmap(env.ego_mask)(psi), env.spec.team_size)
    return seats, state, obs, k_run


def _trajectory(env, ego, opponent, psi, key, horizon):
    seats, state, obs, k_run = _start(env, psi, key)
    return acting.trajectory(env, seats, ego, opponent, state, obs, k_run, horizon)


def _record_stepwise(env, ego, opponent, psi, key, horizon) -> Recording:
    """A host loop of jitted steps, reading ``env.positions`` after each (the
    positions of ACM's aircraft are only on the host, and only the newest). Keys
    and step counters are :func:`acting.trajectory`'s."""
    seats, state, obs, k_run = jax.jit(functools.partial(_start, env))(psi, key)

    @jax.jit
    def step(state, obs, t, k):
        k_e, k_o, k_s = jax.random.split(k, 3)
        a_e = ego(seats.ego(obs), t, k_e)
        a_o = opponent(seats.opp(obs), t, k_o)
        st = acting.joint_step(env, seats, state, a_e, a_o, k_s)
        return st.state, st.obs, st.done, st.info["outcome"]

    games = psi.shape[0]
    live, t = np.ones(games, bool), np.zeros(games, np.int32)
    outcome = np.zeros(games, np.float32)
    positions = [env.positions(jax.block_until_ready(state))]
    for k in jax.random.split(k_run, horizon):
        state, obs, done, out = jax.block_until_ready(step(state, obs, jnp.asarray(t), k))
        positions.append(env.positions(state))
        done = np.asarray(done)
        outcome = np.where(live & done, np.asarray(out), outcome)
        t = t + live
        live = live & ~done
        if not live.any():
            break
    return Recording(env, np.asarray(psi), None, t, outcome, ~live, np.stack(positions))


# -- painting ---------------------------------------------------------------------------


@functools.lru_cache(maxsize=8)
def _font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError):  # a Pillow without FreeType: the fixed bitmap font
        return ImageFont.load_default()


def union_bounds(frames: Sequence[Frame]) -> tuple[float, float, float, float]:
    """The smallest view holding every frame's: one scale for a whole animation."""
    b = np.array([f.bounds for f in frames], np.float64)
    return (b[:, 0].min(), b[:, 1].min(), b[:, 2].max(), b[:, 3].max())


def paint(frame: Frame, width: int = 320, bounds=None) -> Image.Image:
    """The frame's shapes painted into an RGB image ``width`` pixels wide (the
    height follows the view's aspect), over ``bounds`` (default: the frame's)."""
    x0, y0, x1, y1 = frame.bounds if bounds is None else bounds
    scale = width / (x1 - x0)
    height = max(1, round((y1 - y0) * scale))
    img = Image.new("RGB", (width, height), frame.background)
    draw = ImageDraw.Draw(img)

    def px(x, y):
        return (x - x0) * scale, (y1 - y) * scale

    for s in frame.shapes:
        if isinstance(s, Circle):
            (cx, cy), r = px(s.x, s.y), max(s.radius * scale, 1.0)
            box = [cx - r, cy - r, cx + r, cy + r]
            if s.width:
                draw.ellipse(box, outline=s.color, width=s.width)
            else:
                draw.ellipse(box, fill=s.color)
        elif isinstance(s, Rect):
            (ax, ay), (bx, by) = px(s.x0, s.y0), px(s.x1, s.y1)
            draw.rectangle([min(ax, bx), min(ay, by), max(ax, bx), max(ay, by)], fill=s.color)
        elif isinstance(s, Line):
            draw.line([px(s.x0, s.y0), px(s.x1, s.y1)], fill=s.color, width=s.width)
        elif isinstance(s, Text):
            draw.text(px(s.x, s.y), s.text, fill=s.color, font=_font(s.size), anchor="mm")
        else:
            raise TypeError(f"not a shape of envs_jax.base: {s!r}")
    return img


OUTCOME_WORDS = {1: "ego wins", 0: "tie", -1: "ego loses"}


def _header(
    field: Image.Image,
    names: tuple[str, str],
    colors: tuple[Color, Color],
    status: str,
    result: str | None,
) -> Image.Image:
    """``field`` under a header: both players in their colours, then ``status``
    (game, step) and, on an episode's last frame, ``result``."""
    img = Image.new("RGB", (field.width, field.height + HEADER), (255, 255, 255))
    img.paste(field, (0, HEADER))
    draw = ImageDraw.Draw(img)
    font = _font(12)
    x = 6
    for name, color in zip(names, colors, strict=True):
        draw.ellipse([x, 5, x + 10, 15], fill=color)
        draw.text((x + 14, 10), name, fill=(20, 20, 20), font=font, anchor="lm")
        x += 24 + int(draw.textlength(name, font=font))
    draw.text((6, 27), status, fill=(80, 80, 80), font=font, anchor="lm")
    if result is not None:
        draw.text((field.width - 6, 27), result, fill=(0, 0, 0), font=_font(13), anchor="rm")
    return img


def frame_steps(steps: int, every: int = 1) -> list[int]:
    """The state indices one game's animation shows: every ``every``-th, the
    start and the last always."""
    idx = list(range(0, int(steps) + 1, max(1, every)))
    return idx if idx[-1] == steps else idx + [int(steps)]


TRACK_FRAMES = 60
"""Pictures per game of a 3-D path animation by default (each is a matplotlib
drawing: about as many as the path needs to be seen growing)."""


def images(
    rec: Recording,
    names: tuple[str, str] = ("ego", "opponent"),
    width: int = 320,
    every: int | None = None,
    fps: float = 30.0,
    view: str = "shapes",
) -> tuple[list[Image.Image], list[int]]:
    """The animation of a recording: ``(pictures, durations in ms)``, games one
    after the other, each last frame held ``END_HOLD_MS``. ``names``: the ego's
    and the opponent's labels. ``every``: show every ``every``-th step (default
    1; for a 3-D game about ``TRACK_FRAMES`` pictures a game). ``view``:
    ``"shapes"`` (the game's frames), ``"mujoco"`` (MuJoCo's renderer, Ant sumo;
    raises ``RenderError`` where it cannot start) or ``"auto"`` (MuJoCo where
    ``MUJOCO_GL`` names a headless backend, shapes elsewhere or if it fails)."""
    if view not in VIEWS:
        raise RenderError(f"view must be one of {VIEWS}, got {view!r}")
    env = rec.env
    if rec.states is None:
        if every is None:
            every = max(1, -(-int(rec.steps.max()) // TRACK_FRAMES))
        return _trajectory_images(rec, names, width, every, fps)
    every = 1 if every is None else every
    picks = [(g, t) for g in range(rec.games) for t in frame_steps(rec.steps[g], every)]
    fields = None
    if view != "shapes" and hasattr(env, "mj_model"):
        headless = os.environ.get("MUJOCO_GL", "").lower() in ("egl", "osmesa")
        if view == "mujoco" or headless:
            try:
                fields = _mujoco_fields(rec, picks, width)
            except RenderError as e:
                if view == "mujoco":
                    raise
                warnings.warn(f"{e}; drawing the game's frames instead", stacklevel=2)
    if fields is None:
        if not env.has_frame():
            raise RenderError(f"{env.spec.name} has no 2-D frame (Env.frame)")
        frames = [env.frame(rec.state(t, g)) for g, t in picks]
        bounds = union_bounds(frames)
        fields = [paint(f, width, bounds) for f in frames]
    return _annotate(rec, picks, fields, names, fps)


def _annotate(rec, picks, fields, names, fps):
    """Headers on the fields of ``picks`` ((game, step) pairs), and durations."""
    out, durations = [], []
    score = {1: 0, 0: 0, -1: 0}
    step_ms = round(1000.0 / fps)
    for (g, t), field in zip(picks, fields, strict=True):
        side = rec.ego_side(g)
        colors = (SIDE_COLORS[side], SIDE_COLORS[1 - side])
        last = t == rec.steps[g]
        result = None
        if last and rec.ended[g]:
            o = int(np.sign(rec.outcome[g]))
            score[o] += 1
            result = f"{OUTCOME_WORDS[o]}  W:T:L {score[1]}:{score[0]}:{score[-1]}"
        elif last:
            result = "undecided (horizon)"
        status = f"game {g + 1}/{rec.games}   step {t}/{rec.env.spec.max_steps}"
        out.append(_header(field, names, colors, status, result))
        durations.append(END_HOLD_MS if last else step_ms)
    return out, durations


def _mujoco_fields(rec, picks, width) -> list[Image.Image]:
    """MuJoCo's own pictures of Ant sumo's states (CPU MuJoCo, offscreen)."""
    import mujoco  # only here: a game's optional backend

    m = rec.env.mj_model
    height = round(0.75 * width)
    try:
        renderer = mujoco.Renderer(m, height, width)
    except Exception as e:  # no OpenGL context here (mujoco.FatalError and others)
        raise RenderError(
            f"MuJoCo's renderer did not start ({e}); set MUJOCO_GL=egl or osmesa where "
            "that library is installed"
        ) from None
    cam = mujoco.MjvCamera()
    cam.lookat[:] = (0.0, 0.0, 0.3)
    # From -y, so +x points right, as in the top-down drawing (ant 0 on the left).
    cam.distance, cam.elevation, cam.azimuth = 7.0, -35.0, -90.0
    d = mujoco.MjData(m)
    out = []
    try:
        for g, t in picks:
            d.qpos[:] = np.asarray(rec.state(t, g).qpos, np.float64)
            mujoco.mj_forward(m, d)
            renderer.update_scene(d, camera=cam)
            out.append(Image.fromarray(renderer.render()))
    finally:
        renderer.close()
    return out


# -- 3-D trajectories ---------------------------------------------------------------------


def _figure(width: int, height: int):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width / 100, height / 100), dpi=100)
    FigureCanvasAgg(fig)  # Agg, without touching pyplot's global backend
    return fig


def _draw_track(ax, pos: np.ndarray, upto: int, names, colors, lims) -> None:
    """Both agents' paths ``pos`` ``[T, N, 3]`` up to index ``upto`` on a 3-D axes."""
    for i in range(pos.shape[1]):
        p = pos[: upto + 1, i]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=np.array(colors[i]) / 255, lw=1.5, label=names[i])
        ax.scatter(*p[0], color=np.array(colors[i]) / 255, s=12, marker="o")
        ax.scatter(*p[-1], color=np.array(colors[i]) / 255, s=24, marker="^")
    ax.set_xlim(*lims[0])
    ax.set_ylim(*lims[1])
    ax.set_zlim(*lims[2])
    ax.set_xlabel("north (ft)", fontsize=7)
    ax.set_ylabel("east (ft)", fontsize=7)
    ax.set_zlabel("altitude (ft)", fontsize=7)
    ax.tick_params(labelsize=6)


def _track_of(rec: Recording, game: int):
    """Game ``game``'s positions ``[steps + 1, N, 3]``, per-agent labels and colours
    (an agent's colour is its side's; the ego's agents are named ego)."""
    pos = rec.positions[: rec.steps[game] + 1, game]
    ego = np.asarray(rec.env.ego_mask(rec.psi[game]))
    sides = rec.env.spec.agent_sides
    lo, hi = pos.reshape(-1, 3).min(0), pos.reshape(-1, 3).max(0)
    pad = np.maximum(0.05 * (hi - lo), 500.0)
    lims = list(zip(lo - pad, hi + pad, strict=True))
    return pos, ego, [SIDE_COLORS[s] for s in sides], lims


def _trajectory_images(rec, names, width, every, fps):
    """A 3-D game's animation: the paths growing, one picture per shown step."""
    picks, fields = [], []
    height = round(0.8 * width)
    for g in range(rec.games):
        pos, ego, colors, lims = _track_of(rec, g)
        labels = [names[0] if e else names[1] for e in ego]
        for t in frame_steps(rec.steps[g], every):
            fig = _figure(width, height)
            ax = fig.add_subplot(projection="3d")
            _draw_track(ax, pos, t, labels, colors, lims)
            fig.subplots_adjust(left=0, right=1, bottom=0, top=1)
            fig.canvas.draw()
            fields.append(Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3]))
            picks.append((g, t))
    return _annotate(rec, picks, fields, names, fps)


def trajectory_plot(rec: Recording, path, names=("ego", "opponent"), width: int = 480) -> Path:
    """A PNG of every game's whole 3-D paths, one panel a game."""
    if rec.positions is None:
        raise RenderError(f"{rec.env.spec.name} recorded no 3-D positions")
    cols = min(rec.games, 3)
    rows = -(-rec.games // cols)
    fig = _figure(width * cols, round(0.85 * width) * rows)
    for g in range(rec.games):
        pos, ego, colors, lims = _track_of(rec, g)
        labels = [f"{names[0] if e else names[1]} (aircraft {i})" for i, e in enumerate(ego)]
        ax = fig.add_subplot(rows, cols, g + 1, projection="3d")
        _draw_track(ax, pos, len(pos) - 1, labels, colors, lims)
        o = OUTCOME_WORDS[int(np.sign(rec.outcome[g]))]
        ax.set_title(f"game {g + 1}: {o}, {rec.steps[g]} steps", fontsize=9)
        ax.legend(fontsize=7, loc="upper left")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


# -- files -------------------------------------------------------------------------------


MP4_NEEDS = "writing MP4 needs imageio-ffmpeg (pip install imageio-ffmpeg, or the [video] extra)"


def mp4_available() -> bool:
    return importlib.util.find_spec("imageio_ffmpeg") is not None


def write(pictures: Sequence[Image.Image], durations: Sequence[int], path, fps=30.0) -> Path:
    """An animation to ``path``: ``.gif`` (Pillow, per-frame durations in ms) or
    ``.mp4`` (imageio-ffmpeg, each picture repeated for its duration)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise RenderError(f"{path}: write a .gif or an .mp4")
    if suffix == ".mp4" and not mp4_available():
        raise RenderError(f"{path}: {MP4_NEEDS}; a .gif needs nothing more")
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gif":
        first, *rest = pictures
        first.save(path, save_all=True, append_images=rest, duration=list(durations), loop=0)
        return path
    import imageio_ffmpeg  # only here: an optional writer

    w, h = pictures[0].size
    w2, h2 = w + w % 2, h + h % 2  # H.264 wants even sides
    writer = imageio_ffmpeg.write_frames(str(path), (w2, h2), fps=fps, macro_block_size=1)
    writer.send(None)
    for pic, ms in zip(pictures, durations, strict=True):
        canvas = Image.new("RGB", (w2, h2), (255, 255, 255))
        canvas.paste(pic, (0, 0))
        data = np.ascontiguousarray(np.asarray(canvas))
        for _ in range(max(1, round(ms * fps / 1000.0))):
            writer.send(data)
    writer.close()
    return path


__all__ = [
    "Recording",
    "RenderError",
    "frame_steps",
    "images",
    "mp4_available",
    "paint",
    "record",
    "trajectory_plot",
    "union_bounds",
    "write",
]
