"""Two-player continuous Pong (paper B.1).

The field is the unit square, x centred on the net line (x in [-0.5, 0.5], so that
mirroring the sides is an exact negation) and y in [0, 1]. Paddles move vertically
on the left (x = -0.5) and right (x = 0.5) edges; the ball's horizontal speed is
constant (paper B.1), its vertical speed is set by the scenario and changed by where
it meets a paddle ("spin"). A point is scored when the ball passes an edge; 300
steps without one is a tie.

The constants are ours (the paper publishes none); they keep the game winnable and
fair: the paddle is faster than any serve moves vertically, so a paddle that tracks
the ball returns every serve (``tests/test_pong.py`` checks it), while spin from an
off-centre hit can make the ball faster than the paddle, so rallies are won by
aiming, and a player that only follows the ball's height can be beaten.

``psi`` (paper Table 7, in this order):
  0 ``ball_vy``: magnitude of the serve's vertical speed, [0, 1] x ``MAX_BALL_VY``;
  1 ``ball_right``: horizontal serve direction, 0 toward the left paddle, 1 right;
  2 ``ball_up``: vertical serve direction, 0 down, 1 up;
  3 ``ego_right``: the ego plays the left (0) or right (1) paddle.

Observation of each agent, from its own side (own paddle always on the left, x
mirrored for the right paddle): ``[ball x, ball y, ball vx, ball vy, own paddle y,
opponent paddle y]``, positions mapped to [-1, 1] and speeds divided by their
serve maxima (spin may take the vertical speed to 3.3).

Smooth surrogate (for gradients, paper games have +-1 rewards only): with
``dense_weight > 0`` each agent also gets ``-dense_weight * |ball y - own paddle
y|`` on the steps the ball travels toward it. Off (0) by default.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs_jax.base import (
    SIDE_COLORS,
    Circle,
    Env,
    EnvSpec,
    Frame,
    Gene,
    Line,
    Rect,
    Surrogate,
    TrainDefaults,
    side_outcome,
    zero_sum,
)

# Game constants (ours; see module docstring). Units: field widths per agent step.
BALL_VX = 0.02  # constant horizontal speed: 50 steps edge to edge
MAX_BALL_VY = 0.015  # fastest vertical serve
MAX_SPIN_VY = 0.05  # cap on the vertical speed after spin
PADDLE_SPEED = 0.02  # > MAX_BALL_VY: a tracking paddle reaches every serve; < MAX_SPIN_VY:
# a paddle that only follows the ball's height loses to spin, so ties between learned
# players stay rare (a first version with a paddle faster than any ball gave 80% ties)
PADDLE_HALF = 0.1  # half the paddle's height
BALL_RADIUS = 0.01
SPIN = 2.0  # vy gained per unit of (hit offset / PADDLE_HALF), in MAX_BALL_VY


@struct.dataclass
class PongState:
    ball: jax.Array  # [2] x in [-0.5, 0.5], y in [0, 1], absolute frame
    vel: jax.Array  # [2]
    paddles: jax.Array  # [2] y of left and right paddle
    t: jax.Array  # int32 steps taken
    ego_side: jax.Array  # int32, 0 left, 1 right


@dataclasses.dataclass(frozen=True)
class Pong(Env):
    """Pong. Fields are the game's configuration (``envs_jax.make("pong", ...)``)."""

    max_steps: int = 300
    """Steps without a point before the game is a tie (paper B.1)."""
    dense_weight: float = 0.0
    """Weight of the smooth tracking surrogate (0: the paper's sparse +-1 only)."""

    name = "pong"
    defaults = TrainDefaults(rollout_len=50)  # paper Tables 8, 9 and C.2; rollout ours

    def __post_init__(self):
        self.need_int("max_steps")
        self.need_number("dense_weight")

    def scripted_action(self, obs):
        return tracking_action(obs)

    def surrogate(self, dense_weight=None):
        return pong_surrogate(0.0 if dense_weight is None else dense_weight)

    def frame(self, state: PongState) -> Frame:
        """The field, both paddles (side colours) and the ball, drawn larger than
        its collision radius so that it stays visible in a small picture."""
        wall, depth = 0.02, 0.025  # wall and paddle thickness, drawing only
        shapes = [
            Rect(-0.5 - depth, -wall, 0.5 + depth, 0.0, (120, 120, 120)),
            Rect(-0.5 - depth, 1.0, 0.5 + depth, 1.0 + wall, (120, 120, 120)),
        ]
        shapes += [Line(0.0, y, 0.0, y + 0.04, (200, 200, 200), 2) for y in np.arange(0, 1, 0.08)]
        for side, x in ((0, -0.5 - depth), (1, 0.5)):
            y = float(state.paddles[side])
            shapes.append(Rect(x, y - PADDLE_HALF, x + depth, y + PADDLE_HALF, SIDE_COLORS[side]))
        bx, by = (float(v) for v in state.ball)
        shapes.append(Circle(bx, by, max(BALL_RADIUS, 0.015), (30, 30, 30)))
        return Frame((-0.5 - depth, -wall, 0.5 + depth, 1.0 + wall), tuple(shapes))

    @property
    def spec(self) -> EnvSpec:
        return EnvSpec(
            name="pong",
            num_agents=2,
            obs_dim=6,
            act_dim=1,
            max_steps=self.max_steps,
            genes=(
                Gene("ball_vy", 0.0, 1.0),
                Gene("ball_right", 0.0, 1.0, True),
                Gene("ball_up", 0.0, 1.0, True),
                Gene("ego_right", 0.0, 1.0, True),
            ),
            team_size=1,
            role_gene=3,
        )

    def reset(self, key, psi):
        del key  # psi decides the start completely (paper B.1: four RNG calls)
        psi = self.spec.clip_psi(psi)
        vx = jnp.where(psi[1] > 0.5, BALL_VX, -BALL_VX)
        vy = jnp.where(psi[2] > 0.5, 1.0, -1.0) * psi[0] * MAX_BALL_VY
        state = PongState(
            ball=jnp.array([0.0, 0.5], jnp.float32),
            vel=jnp.stack([vx, vy]).astype(jnp.float32),
            paddles=jnp.array([0.5, 0.5], jnp.float32),
            t=jnp.zeros((), jnp.int32),
            ego_side=psi[3].astype(jnp.int32),
        )
        return state, self._obs(state)

    def step(self, key, state, action):
        del key  # deterministic game
        move = jnp.clip(action[:, 0], -1.0, 1.0) * PADDLE_SPEED
        paddles = jnp.clip(state.paddles + move, PADDLE_HALF, 1.0 - PADDLE_HALF)
        ball = state.ball + state.vel
        vx, vy = state.vel[0], state.vel[1]
        # Top and bottom walls reflect.
        y = ball[1]
        y, vy = jnp.where(y < 0.0, -y, y), jnp.where(y < 0.0, -vy, vy)
        y, vy = jnp.where(y > 1.0, 2.0 - y, y), jnp.where(y > 1.0, -vy, vy)
        x = ball[0]
        # A paddle returns the ball when the ball crosses its edge within reach.
        reach = PADDLE_HALF + BALL_RADIUS
        off_l, off_r = y - paddles[0], y - paddles[1]
        hit_l = (x < -0.5) & (vx < 0.0) & (jnp.abs(off_l) <= reach)
        hit_r = (x > 0.5) & (vx > 0.0) & (jnp.abs(off_r) <= reach)
        hit = hit_l | hit_r
        off = jnp.where(hit_l, off_l, off_r)
        x = jnp.where(hit_l, -1.0 - x, jnp.where(hit_r, 1.0 - x, x))
        vy = jnp.where(hit, vy + SPIN * MAX_BALL_VY * off / PADDLE_HALF, vy)
        vy = jnp.clip(vy, -MAX_SPIN_VY, MAX_SPIN_VY)
        vx = jnp.where(hit, -vx, vx)
        t = state.t + 1
        # Side 0 (left) scores when the ball leaves on the right, and vice versa.
        winner = jnp.where(x > 0.5, 0, jnp.where(x < -0.5, 1, -1))
        terminated = winner >= 0
        truncated = (t >= self.max_steps) & ~terminated
        new = PongState(
            ball=jnp.stack([x, y]),
            vel=jnp.stack([vx, vy]),
            paddles=paddles,
            t=t,
            ego_side=state.ego_side,
        )
        point = jnp.where(winner == 0, 1.0, jnp.where(winner == 1, -1.0, 0.0))
        reward = jnp.stack([point, -point])
        if self.dense_weight:
            toward = jnp.stack([vx < 0.0, vx > 0.0]).astype(jnp.float32)
            reward = reward - self.dense_weight * toward * jnp.abs(y - paddles)
        info = {
            "outcome": side_outcome(state.ego_side, winner),
            "ego": jnp.stack([state.ego_side == 0, state.ego_side == 1]),
            "terminated": terminated,
            "truncated": truncated,
        }
        return new, self._obs(new), reward, terminated | truncated, info

    @staticmethod
    def _obs(state: PongState) -> jax.Array:
        bx, by = 2.0 * state.ball[0], 2.0 * state.ball[1] - 1.0
        vx, vy = state.vel[0] / BALL_VX, state.vel[1] / MAX_BALL_VY
        p0, p1 = 2.0 * state.paddles[0] - 1.0, 2.0 * state.paddles[1] - 1.0
        left = jnp.stack([bx, by, vx, vy, p0, p1])
        right = jnp.stack([-bx, by, -vx, vy, p1, p0])
        return jnp.stack([left, right])


def tracking_action(obs: jax.Array, gain: float = 20.0) -> jax.Array:
    """Scripted player: move the own paddle toward the ball's height. ``obs``:
    ``[..., 6]`` (any agent's own view); returns ``[..., 1]`` in [-1, 1]."""
    return jnp.clip(gain * (obs[..., 1:2] - obs[..., 4:5]), -1.0, 1.0)


SURROGATE_MARGIN_WEIGHT = 0.5
"""Weight of each paddle crossing's miss margin in the surrogate."""
SURROGATE_MARGIN_SCALE = 0.1
"""Miss margins pass through ``tanh(margin / SURROGATE_MARGIN_SCALE)`` (a paddle
half-height), so a far miss saturates and a near one has the steepest slope."""


def pong_surrogate(w: float) -> Surrogate:
    """The point (+1 a win, -1 a loss; zero gradient), plus at every step where the
    ball reaches a paddle's edge the squashed miss margin of that paddle, ``0.5
    tanh((|ball y - paddle y| - reach) / 0.1)`` (> 0 a miss), for the ego when it
    is the opponent's paddle and against it when it is the ego's: the quantity
    that decides the point. With ``w > 0`` also the tracking term ``-w |ball y -
    own paddle y|`` on the steps the ball travels toward an agent, zero-sum. Off
    by default: the crossing margins are sharper (they beat the tracking term in
    gradient search against a trained ego)."""
    reach = PADDLE_HALF + BALL_RADIUS

    def step_value(prev, state, reward, ego):
        # The crossings: where the ball went this step before any return.
        x_next = prev.ball[0] + prev.vel[0]
        cross = jnp.stack([(x_next < -0.5) & (prev.vel[0] < 0), (x_next > 0.5) & (prev.vel[0] > 0)])
        miss = jnp.tanh((jnp.abs(state.ball[1] - state.paddles) - reach) / SURROGATE_MARGIN_SCALE)
        margin = -SURROGATE_MARGIN_WEIGHT * cross.astype(jnp.float32) * miss  # [2] per paddle
        if w:  # the game's dense_weight term, -w |ball y - own y| toward each paddle
            toward = jnp.stack([state.vel[0] < 0.0, state.vel[0] > 0.0]).astype(jnp.float32)
            reward = reward - w * toward * jnp.abs(state.ball[1] - state.paddles)
        return zero_sum(reward, ego) + zero_sum(2.0 * margin, ego)

    return Surrogate(step_value)
