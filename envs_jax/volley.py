"""Two-player Slime Volleyball (paper B.2).

Physics and constants follow hardmaru/slimevolleygym (``slimevolley.py``; the
numbers are also in ``spec/ENVIRONMENTS.md``). Units are the reference's: the field
is 48 wide (x in [-24, 24]) and 48 high, the ground line is at y = ``REF_U``, the
net is a wall at x = 0, ``WALL_WIDTH`` wide, from the ground to ``WALL_HEIGHT``,
topped by a round stub of radius ``STUB_RADIUS`` at (0, ``WALL_HEIGHT``). Each
player is a half circle standing on the ground in its own half (agent 0 on the
left, agent 1 on the right). The ball bounces off the players, the net, the side
walls and the ceiling; it landing on the ground (``y <= BALL_RADIUS + REF_U``) on
one side is a point for the other side, and one point decides the game. 300 steps
without a point is a tie (``truncated``).

One agent step is one reference frame (``DT`` = 1/30 s), in the reference's order:
both players move, then the ball gets gravity, its speed is capped at
``MAX_BALL_SPEED`` and it moves; then it bounces off the left player, the right
player and the net stub (elastic reflection of the relative velocity, the ball
first pushed out of the overlap in steps of ``NUDGE`` along the line of centres;
the reference's ``while`` loop is done in closed form, the step count being
``ceil(overlap / NUDGE)``); last the walls, ceiling, ground and net wall reflect
it with no loss. Players count as full circles in contacts, as in the reference.
Differences from the reference: the ball is not held still for 30 frames at the
start (the reference's ``DelayScreen``), since an episode is one point and the
scenario sets the serve; a contact with the ball exactly at a centre pushes it
straight up (the reference divides by zero).

``psi`` (paper B.2, in this order):
  0 ``ball_vx`` in [-1, 1]: the serve's horizontal speed, mapped linearly onto the
    reference's serve range [-20, 20];
  1 ``ball_vy`` in [-1, 1]: the serve's vertical speed, mapped linearly onto the
    reference's range [10, 25];
  2 ``ego_right``: the ego plays the left (0) or right (1) player.
The serve starts at (0, 12), the players on the ground at x = -12 and +12 (the
reference's ``Game.reset``, with psi in place of its uniform draws).

Action of each agent, ``[move, jump]`` in [-1, 1], in the agent's own mirrored
frame: ``move`` > 0 runs toward the net for both players (world vx = +17.5 *
move for the left player, -17.5 * move for the right one), as the reference's
"forward" button does; ``jump`` sets the take-off speed ``PLAYER_SPEED_Y *
clip(jump, 0, 1)`` (continuous, so gradients see it; <= 0 is no jump), used only
when the player is on the ground, as in the reference.

Observation of each agent (12 values, divided by 10 like the reference): own (x,
y, vx, vy), ball (x, y, vx, vy), opponent (x, y, vx, vy), all in the agent's own
frame: x and vx are negated for the right player, so every agent sees itself on
the left (x < 0) with the net at x = 0 ahead of it. (The reference mirrors the
left player instead and gives the opponent's x in the opponent's own frame; one
consistent frame per agent is the same information.)

Smooth surrogate (for gradients, the paper's rewards are +-1 only): with
``dense_weight > 0`` each agent also gets ``-dense_weight * |ball x - own x| / 24``
on the steps the ball is over its own half. Off (0) by default.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from envs_jax.base import (
    SIDE_COLORS,
    Circle,
    Env,
    EnvSpec,
    Frame,
    Gene,
    Rect,
    Surrogate,
    TrainDefaults,
    side_outcome,
    zero_sum,
)

# Constants of hardmaru/slimevolleygym (slimevolley.py), in its units.
REF_W = 48.0  # field width: x in [-24, 24]
REF_H = 48.0  # field height (ceiling)
REF_U = 1.5  # ground line
WALL_WIDTH = 1.0  # the net wall, centred on x = 0
WALL_HEIGHT = 3.5  # top of the net wall, centre of the stub
STUB_RADIUS = 0.5  # round stub on top of the net (WALL_WIDTH / 2)
PLAYER_RADIUS = 1.5
PLAYER_SPEED_X = 17.5
PLAYER_SPEED_Y = 13.5
BALL_RADIUS = 0.5
MAX_BALL_SPEED = 22.5
GRAVITY = -29.4
DT = 1.0 / 30.0
NUDGE = 0.1  # contact push-out step; NUDGE * DT is the margin after a wall bounce
# Serve (reference Game.reset): ball at (0, REF_W / 4), vx ~ U(-20, 20), vy ~ U(10, 25).
BALL_START_Y = 12.0
SERVE_VX = 20.0
SERVE_VY_LOW, SERVE_VY_HIGH = 10.0, 25.0
PLAYER_START_X = 12.0  # REF_W / 4
OBS_SCALE = 10.0
FRAME_TOP = 26.0  # top of a frame's view: the highest serve peaks at 22.6

_SIDE = (-1.0, 1.0)  # world sign of each agent's half (the reference's ``dir``)


@struct.dataclass
class VolleyState:
    ball: jax.Array  # [4] x, y, vx, vy in the world frame
    players: jax.Array  # [2, 4] x, y, vx, vy of the left and right player
    t: jax.Array  # int32 steps taken
    ego_side: jax.Array  # int32, 0 left, 1 right


@dataclasses.dataclass(frozen=True)
class Volley(Env):
    """Slime Volleyball. Fields are the configuration (``envs_jax.make("volley", ...)``)."""

    max_steps: int = 300
    """Steps without a point before the game is a tie (paper B.2)."""
    dense_weight: float = 0.0
    """Weight of the smooth ball-tracking surrogate (0: the paper's sparse +-1 only)."""

    name = "volley"
    defaults = TrainDefaults(rollout_len=50)  # paper Tables 8, 9 and C.2; rollout ours

    def __post_init__(self):
        self.need_int("max_steps")
        self.need_number("dense_weight")

    def scripted_action(self, obs):
        return tracking_action(obs)

    def surrogate(self, dense_weight=None):
        return volley_surrogate(SURROGATE_DENSE_WEIGHT if dense_weight is None else dense_weight)

    def frame(self, state: VolleyState) -> Frame:
        """Both players (side colours), the ball, the net and the ground, up to
        ``FRAME_TOP`` (a serve peaks below it). The ground is painted after the
        players, so that each shows as the half circle it is."""
        shapes = [
            Circle(float(p[0]), float(p[1]), PLAYER_RADIUS, SIDE_COLORS[i])
            for i, p in enumerate(state.players)
        ]
        shapes += [
            Rect(-REF_W / 2, 0.0, REF_W / 2, REF_U, (150, 130, 100)),
            Rect(-WALL_WIDTH / 2, REF_U, WALL_WIDTH / 2, WALL_HEIGHT, (90, 90, 90)),
            Circle(0.0, WALL_HEIGHT, STUB_RADIUS, (90, 90, 90)),
            Circle(float(state.ball[0]), float(state.ball[1]), BALL_RADIUS, (30, 30, 30)),
        ]
        return Frame((-REF_W / 2, 0.0, REF_W / 2, FRAME_TOP), tuple(shapes), (230, 238, 248))

    @property
    def spec(self) -> EnvSpec:
        return EnvSpec(
            name="volley",
            num_agents=2,
            obs_dim=12,
            act_dim=2,
            max_steps=self.max_steps,
            genes=(
                Gene("ball_vx", -1.0, 1.0),
                Gene("ball_vy", -1.0, 1.0),
                Gene("ego_right", 0.0, 1.0, True),
            ),
            team_size=1,
            role_gene=2,
        )

    def reset(self, key, psi):
        del key  # psi decides the start completely
        psi = self.spec.clip_psi(jnp.asarray(psi, jnp.float32))
        vx = SERVE_VX * psi[0]
        vy = SERVE_VY_LOW + (SERVE_VY_HIGH - SERVE_VY_LOW) * 0.5 * (psi[1] + 1.0)
        zero = jnp.zeros((), jnp.float32)
        state = VolleyState(
            ball=jnp.stack([zero, zero + BALL_START_Y, vx, vy]),
            players=jnp.array(
                [[-PLAYER_START_X, REF_U, 0.0, 0.0], [PLAYER_START_X, REF_U, 0.0, 0.0]],
                jnp.float32,
            ),
            t=jnp.zeros((), jnp.int32),
            ego_side=psi[2].astype(jnp.int32),
        )
        return state, self._obs(state)

    def step(self, key, state, action):
        del key  # deterministic game
        action = jnp.clip(action, -1.0, 1.0)
        side = jnp.asarray(_SIDE, jnp.float32)

        # Players (reference Agent.update): take-off only from the ground, then
        # move, land, and stay in the own half.
        px, py, pvx, pvy = (state.players[:, i] for i in range(4))
        pvx = -side * PLAYER_SPEED_X * action[:, 0]
        pvy = pvy + GRAVITY * DT
        pvy = jnp.where(
            py <= REF_U + NUDGE * DT, PLAYER_SPEED_Y * jnp.clip(action[:, 1], 0, 1), pvy
        )
        px = px + pvx * DT
        py = py + pvy * DT
        landed = py <= REF_U
        py = jnp.where(landed, REF_U, py)
        pvy = jnp.where(landed, 0.0, pvy)
        near, far = WALL_WIDTH / 2 + PLAYER_RADIUS, REF_W / 2 - PLAYER_RADIUS
        u = side * px  # distance from the net, into the own half
        pvx = jnp.where((u <= near) | (u >= far), 0.0, pvx)
        px = side * jnp.clip(u, near, far)

        # Ball: gravity, speed cap, move.
        bx, by, bvx, bvy = state.ball[0], state.ball[1], state.ball[2], state.ball[3]
        bvy = bvy + GRAVITY * DT
        mag2 = bvx * bvx + bvy * bvy
        cap = MAX_BALL_SPEED * MAX_BALL_SPEED
        scale = jnp.where(mag2 > cap, MAX_BALL_SPEED * jax.lax.rsqrt(jnp.maximum(mag2, cap)), 1.0)
        bvx, bvy = bvx * scale, bvy * scale
        prev_x = bx
        bx = bx + bvx * DT
        by = by + bvy * DT

        # Contacts. A player reaches the ball only in its own half (players keep
        # |x| >= 2 and the contact reach is 2), so the left-then-right bounces of the
        # reference are one bounce off the player on the ball's side.
        left = bx < 0.0
        ball = (bx, by, bvx, bvy)
        ball = _bounce(
            ball,
            jnp.where(left, px[0], px[1]),
            jnp.where(left, py[0], py[1]),
            jnp.where(left, pvx[0], pvx[1]),
            jnp.where(left, pvy[0], pvy[1]),
            PLAYER_RADIUS + BALL_RADIUS,
        )
        bx, by, bvx, bvy = _bounce(ball, 0.0, WALL_HEIGHT, 0.0, 0.0, STUB_RADIUS + BALL_RADIUS)

        # Edges (reference Particle.checkEdges): side walls, ground (a point, and
        # nothing else is checked), ceiling, net wall (crossed since the last move).
        lo = BALL_RADIUS - REF_W / 2
        hit = bx <= lo
        bvx, bx = jnp.where(hit, -bvx, bvx), jnp.where(hit, lo + NUDGE * DT, bx)
        hit = bx >= -lo
        bvx, bx = jnp.where(hit, -bvx, bvx), jnp.where(hit, -lo - NUDGE * DT, bx)
        ground = by <= BALL_RADIUS + REF_U
        winner = jnp.where(ground, jnp.where(bx <= 0.0, 1, 0), -1)
        bvy = jnp.where(ground, -bvy, bvy)
        by = jnp.where(ground, BALL_RADIUS + REF_U + NUDGE * DT, by)
        top = REF_H - BALL_RADIUS
        hit = ~ground & (by >= top)
        bvy, by = jnp.where(hit, -bvy, bvy), jnp.where(hit, top - NUDGE * DT, by)
        f = WALL_WIDTH / 2 + BALL_RADIUS
        low = ~ground & (by <= WALL_HEIGHT)
        from_right = low & (bx <= f) & (prev_x > f)
        from_left = low & (bx >= -f) & (prev_x < -f)
        bvx = jnp.where(from_right | from_left, -bvx, bvx)
        bx = jnp.where(from_right, f + NUDGE * DT, jnp.where(from_left, -f - NUDGE * DT, bx))

        t = state.t + 1
        terminated = winner >= 0
        truncated = (t >= self.max_steps) & ~terminated
        new = VolleyState(
            ball=jnp.stack([bx, by, bvx, bvy]),
            players=jnp.stack([px, py, pvx, pvy], axis=1),
            t=t,
            ego_side=state.ego_side,
        )
        point = jnp.where(winner == 0, 1.0, jnp.where(winner == 1, -1.0, 0.0))
        reward = jnp.stack([point, -point])
        if self.dense_weight:
            own_half = (side * bx > 0.0).astype(jnp.float32)
            reward = reward - self.dense_weight * own_half * jnp.abs(bx - px) / (REF_W / 2)
        info = {
            "outcome": side_outcome(state.ego_side, winner),
            "ego": jnp.stack([state.ego_side == 0, state.ego_side == 1]),
            "terminated": terminated,
            "truncated": truncated,
        }
        return new, self._obs(new), reward, terminated | truncated, info

    @staticmethod
    def _obs(state: VolleyState) -> jax.Array:
        # Per agent: its own frame negates x and vx for the right player.
        sign = jnp.array([[1.0, 1.0, 1.0, 1.0], [-1.0, 1.0, -1.0, 1.0]], jnp.float32)
        p = state.players
        obs = jnp.concatenate([p * sign, state.ball[None, :] * sign, p[::-1] * sign], axis=1)
        return obs / OBS_SCALE


def _bounce(ball, qx, qy, qvx, qvy, reach):
    """Elastic bounce of the ball off a circle at (qx, qy) moving at (qvx, qvy),
    when their centres are closer than ``reach`` (reference Particle.bounce): push
    the ball out along the line of centres in steps of NUDGE, then reflect the
    relative velocity about that line."""
    bx, by, bvx, bvy = ball
    dx, dy = bx - qx, by - qy
    d2 = dx * dx + dy * dy
    hit = d2 < reach * reach
    ok = d2 > 1e-12
    inv = jax.lax.rsqrt(jnp.where(ok, d2, 1.0))
    nx = jnp.where(ok, dx * inv, 0.0)
    ny = jnp.where(ok, dy * inv, 1.0)
    d = d2 * inv
    push = NUDGE * jnp.ceil((reach - d) / NUDGE)  # the reference's loop count x NUDGE
    un = 2.0 * ((bvx - qvx) * nx + (bvy - qvy) * ny)
    return (
        jnp.where(hit, bx + push * nx, bx),
        jnp.where(hit, by + push * ny, by),
        jnp.where(hit, bvx - un * nx, bvx),
        jnp.where(hit, bvy - un * ny, bvy),
    )


def tracking_action(
    obs: jax.Array, gain: float = 30.0, behind: float = 0.05, reach: float = 0.35
) -> jax.Array:
    """Scripted player: run to just behind the ball (``behind`` x 10 units on the
    own back side, so a contact sends it toward the net) and jump when the ball is
    over the own half, within ``reach`` x 10 horizontally and low. ``obs``:
    ``[..., 12]`` (any agent's own view); returns ``[..., 2]`` in [-1, 1]."""
    own_x, ball_x, ball_y = obs[..., 0], obs[..., 4], obs[..., 5]
    move = jnp.clip(gain * (ball_x - behind - own_x), -1.0, 1.0)
    near = (ball_x < 0.0) & (jnp.abs(ball_x - own_x) < reach) & (ball_y < 0.6)
    jump = jnp.where(near, 1.0, -1.0)
    return jnp.stack([move, jump], axis=-1)


SURROGATE_DENSE_WEIGHT = 0.01
"""The surrogate's default tracking weight: over a 300-step episode the smooth
part is then of the order of the +-1 point."""


def volley_surrogate(w: float) -> Surrogate:
    """Half the difference of the two sides' rewards in the game with
    ``dense_weight = w``: the point, plus ``(w/2)`` times the opponent's minus the
    ego's tracking error ``|ball x - own x| / 24``, counted on the steps the ball
    is over each one's own half. Smooth: flight under gravity, the speed cap, the
    players' runs and jumps, a bounce's reflection as a function of the contact
    normal (the push-out is a whole number of ``NUDGE`` steps: zero gradient)."""
    side = jnp.asarray(_SIDE, jnp.float32)

    def step_value(prev, state, reward, ego):
        del prev
        bx, px = state.ball[0], state.players[:, 0]
        own_half = (side * bx > 0.0).astype(jnp.float32)  # the game's dense_weight term
        track = -w * own_half * jnp.abs(bx - px) / (REF_W / 2)
        return zero_sum(reward + track, ego)

    return Surrogate(step_value)
