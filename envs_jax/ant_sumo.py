"""Ant sumo in MuJoCo MJX (paper 4.1 and B.4).

Two 8-joint ants on a round ring of radius 2.5; an ant loses when its torso falls
or leaves the ring, and the other wins. The model is ``assets/ant_sumo.xml``: the
ants of openai/multiagent-competition's ``sumo-ants-v0`` (``ant_body.xml``: torso
sphere r 0.25, legs of capsules r 0.08, hips +-30 deg, ankles 30 to 70 deg, 8
motors per ant with gear 150 and controls in [-1, 1]), stepped with
``mujoco.mjx``. Ant 0 spawns at x = -1 facing +x, ant 1 at x = +1 facing -x (paper
B.4: fixed spawns, a smaller ring than OpenAI's 2.5 to 4.5); 300 agent steps
without a loser is a tie.

Rules (the reference's ``SumoEnv``, ``gym_compete/new_envs/sumo.py``):

- *fall*: torso height above the ring's top <= ``fall_height`` = 0.3 (the
  reference's limit for ants; its ring top is at z = 0.5, ours at z = 0);
- *ring-out*: torso xy distance from the centre > ``ring_radius`` (2.5);
- one ant lost: the other wins (outcome +-1); both on the same step: a tie.
  Unlike the reference, a win needs no earlier contact between the ants (the
  issue's rule: the ant that falls or leaves loses).

Rewards (paper B.4): ``win_reward`` (+100) to an ant whose opponent lost while it
did not, ``-loss_penalty`` (-20) to an ant that fell or left the ring (both, in a
tie of two losers), 0 at the time limit; plus the small dense terms, potential
based (their sum over an episode depends only on its first and last state, so
they do not change which policy is best): ``approach_weight`` per metre that the
torsos' horizontal distance shrinks and ``centre_weight`` per metre that the own
torso comes nearer the ring's centre.

Physics (MJX constraints, spec/ENVIRONMENTS.md). One agent step is 0.015 s of
simulated time, as in the reference (timestep 0.003 s, RK4, frame skip 5), made
of ``substeps`` MJX steps of ``timestep`` (default 2 x 0.0075 s; Euler, no
implicit damping, Newton with 1 iteration and 4 line-search steps, as brax's MJX
ant). Contacts: ant-floor (torsos and a foot sphere at each shin's tip) and
ant-ant (torso and leg capsules), no self-collisions, at most
``max_contact_points`` contact points (the most penetrating) from the
``max_geom_pairs`` nearest pairs of each kind. The ring's top is a plane (MJX
does not collide cylinders with spheres) and leaving the ring is tested from the
torso position. ``tests/test_ant_sumo.py`` compares the MJX step with CPU MuJoCo
(``mujoco.mj_step``) on the same model; README "Ant sumo" gives the statistics of
this timestep against the reference's.

The game state keeps only what carries over between steps (``qpos``, ``qvel``,
the solver's warm start); each step rebuilds an ``mjx.Data`` from one constant
template, so a reset is a few array writes (no physics, no recompilation), reset
and stepped states have one pytree structure and ``AutoReset``'s default restart
by ``where`` is cheap.

``psi`` (paper Table 7): one discrete gene, ``ego_right``: the ego controls ant
0 (x = -1, value 0) or ant 1 (x = +1, value 1).

Action of each agent: its 8 motor controls in [-1, 1], in the reference's
actuator order (hip_4, ankle_4, hip_1, ankle_1, hip_2, ankle_2, hip_3, ankle_3).

Observation of each agent (``OBS_DIM`` = 55), everything in its own torso frame
(the rotation ``R`` of its torso; ``R^T v`` is a world vector ``v`` seen from the
torso), so that the two ants see the game the same way (the world turned by 180
degrees about z swaps them exactly):

  0      own torso height above the ring's top
  1:4    world up (+z) in the own frame: the torso's tilt
  4:12   own joint angles (hip_1, ankle_1, ..., hip_4, ankle_4; rad)
  12:20  own joint velocities x 0.1 (rad/s)
  20:23  own torso velocity, own frame (m/s)
  23:26  own torso angular velocity, own frame, x 0.1 (rad/s)
  26:29  the centre of the ring's top relative to the torso, own frame
  29     own distance to the ring's edge (``ring_radius`` - torso xy radius)
  30:33  opponent torso position relative to the own, own frame
  33:42  opponent torso orientation relative to the own (``R^T R_opp``, rows)
  42:45  opponent torso velocity, own frame
  45:53  opponent joint angles
  53     opponent distance to the ring's edge
  54     fraction of the time limit left

Left out of the reference's observation (``AntFighter._get_obs``): the external
contact forces ``cfrc_ext`` of every body (clipped to [-1, 1] there, 6 per body).
MJX's step does not fill ``cfrc_ext``; an extra pass after the solve does
(``mujoco.mjx._src.smooth.rne_postconstraint``, private, as is the field, read
through ``Data._impl``; measured 1% slower per agent step at batch 256, so speed is
not the reason). They would add 78 values per ant (13 bodies x 6: the observation
would grow from 55 to 133), and the torso poses and velocities show what a contact
does one step later. Also left out are the world-frame poses (the reference gives
both ants' raw ``qpos``): every position here is relative (own frame, ring centre)
so that one policy plays either side. The reference's radius and remaining-steps
entries are kept as the ring-edge distances and the time fraction.

The hand-written player (``scripted_action``) holds the spawn stance with a PD
controller on its own joints: the "stationary agent that does not move" the
paper tuned Ant's hyperparameters against (C.1).
"""

from __future__ import annotations

import dataclasses
import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs_jax.backends import mujoco_mjx
from envs_jax.base import (
    SIDE_COLORS,
    Circle,
    Env,
    EnvSpec,
    Frame,
    Gene,
    Line,
    Text,
    TrainDefaults,
    side_outcome,
)

mujoco, mjx = mujoco_mjx()  # a clear error when MuJoCo and MJX are missing or mismatched

ASSET = os.path.join(os.path.dirname(os.path.abspath(__file__)), "assets", "ant_sumo.xml")

# Rules and reference values (openai/multiagent-competition sumo.py, paper B.4).
RING_RADIUS = 2.5  # spec; paper B.4 says only "smaller" than the reference's [2.5, 4.5]
FALL_HEIGHT = 0.3  # SumoEnv._is_fallen: limit 0.3 for ants, above the ring's top
WIN_REWARD = 100.0  # paper B.4
LOSS_PENALTY = 20.0  # paper B.4
AGENT_DT = 0.015  # reference: timestep 0.003 s x frame skip 5 (MultiAgentScene)
RESET_NOISE = 0.1  # MultiAgentScene.reset_model: qpos + U(-0.1, 0.1), qvel + 0.1 N(0, 1)
VEL_SCALE = 0.1  # ours: joint and angular velocities (up to ~20 rad/s) to O(1)
SPAWN_X = 1.0  # paper B.4: spawns at x = -1 and x = +1 (keyframe "spawn" of the MJCF)

# The legs' body names in the MJCF, in the order of their foot geoms foot_1..foot_4.
_LEGS = ("front_left", "front_right", "back", "right_back")

# Layout of qpos / qvel (two free joints + 8 hinges each; see the MJCF).
NQ_ANT, NV_ANT, NU_ANT = 15, 14, 8
OBS_DIM = 55


@struct.dataclass
class AntSumoState:
    qpos: jax.Array  # [30] both ants: xyz, quaternion (w, x, y, z), 8 hinge angles
    qvel: jax.Array  # [28] both ants: linear (world), angular (torso frame), 8 hinges
    warmstart: jax.Array  # [28] the constraint solver's warm start (qacc of the last step)
    t: jax.Array  # int32 agent steps taken
    ego_side: jax.Array  # int32, 0: the ego controls ant 0, 1: ant 1


def load_model(
    timestep: float = 0.0075,
    max_geom_pairs: int = 4,
    max_contact_points: int = 14,
    solver_iterations: int = 1,
) -> mujoco.MjModel:
    """The game's MuJoCo model (CPU), with the MJX settings of the configuration."""
    m = mujoco.MjModel.from_xml_path(ASSET)
    m.opt.timestep = timestep
    m.opt.iterations = solver_iterations
    for name, value in (
        ("max_geom_pairs", max_geom_pairs),
        ("max_contact_points", max_contact_points),
    ):
        m.numeric_data[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_NUMERIC, name)] = value
    return m


@functools.lru_cache(maxsize=8)
def _physics(
    timestep: float,
    substeps: int,
    max_geom_pairs: int,
    max_contact_points: int,
    solver_iterations: int,
):
    """(CPU model, spawn qpos, jitted ``advance(qpos, qvel, warmstart, ctrl)``), one per
    physics configuration (cached: every env with these settings shares one compile)."""
    m = load_model(timestep, max_geom_pairs, max_contact_points, solver_iterations)
    with jax.ensure_compile_time_eval():  # concrete arrays, even when first built inside a jit
        mx = mjx.put_model(m)
        template = mjx.make_data(mx)

    def advance(qpos, qvel, warmstart, ctrl):
        d = template.replace(qpos=qpos, qvel=qvel, qacc_warmstart=warmstart, ctrl=ctrl)
        if substeps == 1:
            d = mjx.step(mx, d)
        else:
            d, _ = jax.lax.scan(lambda d, _: (mjx.step(mx, d), None), d, None, substeps)
        return d.qpos, d.qvel, d.qacc_warmstart

    spawn = np.asarray(m.key_qpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "spawn")])
    return m, spawn.astype(np.float32), jax.jit(advance)


@dataclasses.dataclass(frozen=True)
class AntSumo(Env):
    """Ant sumo. Fields are the configuration (``envs_jax.make("ant_sumo", ...)``)."""

    max_steps: int = 300
    """Agent steps without a loser before the game is a tie (paper B.4)."""
    ring_radius: float = RING_RADIUS
    """Radius of the ring (m), > 1; the spawns stay at x = +-1 whatever it is, so it
    sets how far an ant must be pushed (docs/games/ant_sumo.md measures what
    learners find on 1.5, 2 and 2.5)."""
    fall_height: float = FALL_HEIGHT
    """Torso height above the ring's top at or below which an ant has fallen."""
    win_reward: float = WIN_REWARD
    loss_penalty: float = LOSS_PENALTY
    approach_weight: float = 5.0
    """Dense reward per metre the torsos' horizontal distance shrinks (ours; paper
    B.4 names the term, not its size: at most ~8 over a game, against 100 a win)."""
    centre_weight: float = 5.0
    """Dense reward per metre the own torso comes nearer the ring's centre (ours)."""
    reset_noise: float = RESET_NOISE
    """Start noise: hinge angles + U(-n, n), every velocity + n N(0, 1) (the
    reference's reset_model; the torsos' spawn poses stay fixed). 0: a fixed start."""
    timestep: float = 0.0075
    """MJX timestep (s); ``timestep * substeps`` is one agent step (0.015 s)."""
    substeps: int = 2
    max_geom_pairs: int = 4
    """Contact budget: pairs of each geometry kind kept by MJX's broad phase."""
    max_contact_points: int = 14
    """Contact budget: contact points kept (the most penetrating; 8 are the feet)."""
    solver_iterations: int = 1
    """Newton iterations per MJX step (1: brax's setting, and reverse-mode
    differentiable; more run in a ``while_loop``, about 1.7 times slower)."""

    name = "ant_sumo"
    # Paper Table 9 (M_train 300, PSRO 10 games, SPDL zeta 0.1), C.2 (128x128 tanh).
    defaults = TrainDefaults(
        scenarios=300,
        hidden=(128, 128),
        activation="tanh",
        # Table 8's PPO: 36,864 samples per update (300 envs x 123 steps = 36,900,
        # the nearest the curriculum's 300 envs reach), 20 passes of one batch.
        rollout_len=123,
        paper_learner="ppo",
        ppo_update_epochs=20,
        ppo_minibatches=1,
        psro_match_times=10,
        spdl_penalty=0.1,
        # Table 9: a generation every 5e4 steps. Generations are whole rollouts,
        # and Table 8's rollout of 36,900 steps is kept, so the interval comes out
        # at the nearest whole number of them: one, 36,900 steps.
        epoch_steps=50_000,
    )

    def __post_init__(self):
        self.need_int("max_steps")
        self.need_number("ring_radius", positive=True)
        if self.ring_radius <= SPAWN_X:
            raise ValueError(
                f"ant_sumo option ring_radius must exceed the spawns' distance from the "
                f"centre ({SPAWN_X}): both ants would start out of the ring; "
                f"got {self.ring_radius!r}"
            )
        for field in ("fall_height", "win_reward", "loss_penalty"):
            self.need_number(field)
        for field in ("approach_weight", "centre_weight"):
            self.need_number(field)
        self.need_number("reset_noise", low=0.0)
        self.need_number("timestep", positive=True)
        for field in ("substeps", "max_geom_pairs", "max_contact_points", "solver_iterations"):
            self.need_int(field)

    def scripted_action(self, obs):
        return stance_action(obs)

    def frame(self, state: AntSumoState) -> Frame:
        """Top down: the ring, each ant's torso (side colour) and legs (hip, knee
        and foot from CPU MuJoCo's kinematics of ``qpos``), and both torso heights
        (a fall is a low torso, which a view from above does not show)."""
        m = self.mj_model
        d = mujoco.MjData(m)
        d.qpos[:] = np.asarray(state.qpos, np.float64)
        mujoco.mj_kinematics(m, d)
        r = self.ring_radius
        lim = r + 0.8  # an ant whose torso just left the ring, legs and all
        shapes = [Circle(0.0, 0.0, r, (236, 226, 200)), Circle(0.0, 0.0, r, (150, 130, 100), 2)]
        body = lambda name: d.xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)]  # noqa: E731
        geom = lambda name: d.geom_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)]  # noqa: E731
        for i in range(2):
            color = SIDE_COLORS[i]
            leg_color = tuple(int(0.6 * c) for c in color)
            torso = body(f"ant{i}/torso")
            for k, leg in enumerate(_LEGS, start=1):
                hip, shin = body(f"ant{i}/{leg}_hip"), body(f"ant{i}/{leg}_shin")
                chain = [torso, hip, shin, geom(f"ant{i}/foot_{k}")]
                shapes += [
                    Line(float(a[0]), float(a[1]), float(b[0]), float(b[1]), leg_color, 3)
                    for a, b in zip(chain[:-1], chain[1:], strict=True)
                ]
            shapes.append(Circle(float(torso[0]), float(torso[1]), 0.25, color))
            x = -lim / 2 if i == 0 else lim / 2
            shapes.append(Text(x, lim - 0.25, f"ant {i}: height {torso[2]:.2f}", color, 11))
        return Frame((-lim, -lim, lim, lim), tuple(shapes))

    @property
    def spec(self) -> EnvSpec:
        return EnvSpec(
            name="ant_sumo",
            num_agents=2,
            obs_dim=OBS_DIM,
            act_dim=NU_ANT,
            max_steps=self.max_steps,
            genes=(Gene("ego_right", 0.0, 1.0, True),),
            team_size=1,
            role_gene=0,
        )

    @property
    def physics(self):
        """(``mujoco.MjModel``, spawn qpos, jitted physics ``advance``) of this config."""
        return _physics(
            float(self.timestep),
            int(self.substeps),
            int(self.max_geom_pairs),
            int(self.max_contact_points),
            int(self.solver_iterations),
        )

    @property
    def mj_model(self) -> mujoco.MjModel:
        return self.physics[0]

    def reset(self, key, psi):
        psi = self.spec.clip_psi(jnp.asarray(psi, jnp.float32))
        _, spawn, _ = self.physics
        k_q, k_v = jax.random.split(key)
        hinge = np.zeros(2 * NQ_ANT, np.float32)
        hinge[7:NQ_ANT] = hinge[NQ_ANT + 7 :] = 1.0
        noise = self.reset_noise
        qpos = jnp.asarray(spawn) + noise * jnp.asarray(hinge) * jax.random.uniform(
            k_q, (2 * NQ_ANT,), minval=-1.0, maxval=1.0
        )
        qvel = noise * jax.random.normal(k_v, (2 * NV_ANT,))
        state = AntSumoState(
            qpos=qpos.astype(jnp.float32),
            qvel=qvel.astype(jnp.float32),
            warmstart=jnp.zeros(2 * NV_ANT, jnp.float32),
            t=jnp.zeros((), jnp.int32),
            ego_side=psi[0].astype(jnp.int32),
        )
        return state, self._obs(state)

    def step(self, key, state, action):
        del key  # deterministic physics
        _, _, advance = self.physics
        ctrl = jnp.clip(action, -1.0, 1.0).reshape(2 * NU_ANT).astype(jnp.float32)
        qpos, qvel, warm = advance(state.qpos, state.qvel, state.warmstart, ctrl)
        t = state.t + 1
        new = AntSumoState(qpos=qpos, qvel=qvel, warmstart=warm, t=t, ego_side=state.ego_side)

        lost = self.lost(qpos)
        terminated = lost[0] | lost[1]
        winner = jnp.where(lost[1] & ~lost[0], 0, jnp.where(lost[0] & ~lost[1], 1, -1))
        truncated = (t >= self.max_steps) & ~terminated
        won = lost[::-1] & ~lost
        reward = self.win_reward * won - self.loss_penalty * lost
        reward = reward + self._potential(qpos) - self._potential(state.qpos)
        info = {
            "outcome": side_outcome(state.ego_side, winner),
            "ego": jnp.stack([state.ego_side == 0, state.ego_side == 1]),
            "terminated": terminated,
            "truncated": truncated,
        }
        return new, self._obs(new), reward.astype(jnp.float32), terminated | truncated, info

    # -- rules --------------------------------------------------------------------
    def lost(self, qpos: jax.Array) -> jax.Array:
        """bool ``[2]``: each ant's torso has fallen or left the ring."""
        pos = _torso_pos(qpos)
        fallen = pos[:, 2] <= self.fall_height
        out = jnp.sum(pos[:, :2] ** 2, axis=-1) > self.ring_radius**2
        return fallen | out

    def _potential(self, qpos: jax.Array) -> jax.Array:
        """``[2]``: minus the weighted opponent and centre distances (dense shaping)."""
        xy = _torso_pos(qpos)[:, :2]
        apart = _norm(xy[0] - xy[1])
        return -(self.approach_weight * apart + self.centre_weight * _norm(xy))

    def _obs(self, state: AntSumoState) -> jax.Array:
        pos = _torso_pos(state.qpos)  # [2, 3]
        rot = _rotation(state.qpos.reshape(2, NQ_ANT)[:, 3:7])  # [2, 3, 3] torso -> world
        q = state.qpos.reshape(2, NQ_ANT)
        v = state.qvel.reshape(2, NV_ANT)
        lin, ang = v[:, 0:3], v[:, 3:6]
        edge = self.ring_radius - _norm(pos[:, :2])
        time_left = 1.0 - state.t.astype(jnp.float32) / self.max_steps

        def view(i, j):
            rt = rot[i].T  # world -> own frame
            centre = jnp.stack([-pos[i, 0], -pos[i, 1], -pos[i, 2]])
            return jnp.concatenate(
                [
                    pos[i, 2:3],
                    rt[:, 2],
                    q[i, 7:],
                    VEL_SCALE * v[i, 6:],
                    rt @ lin[i],
                    VEL_SCALE * ang[i],
                    rt @ centre,
                    edge[i : i + 1],
                    rt @ (pos[j] - pos[i]),
                    (rt @ rot[j]).reshape(9),
                    rt @ lin[j],
                    q[j, 7:],
                    edge[j : j + 1],
                    time_left[None],
                ]
            )

        return jnp.stack([view(0, 1), view(1, 0)]).astype(jnp.float32)


def _torso_pos(qpos: jax.Array) -> jax.Array:
    return qpos.reshape(2, NQ_ANT)[:, 0:3]


def _rotation(quat: jax.Array) -> jax.Array:
    """Rotation matrices ``[..., 3, 3]`` (body to world) of unit quaternions (w, x, y, z)."""
    quat = quat / _norm(quat)[..., None]
    w, x, y, z = (quat[..., i] for i in range(4))
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def _norm(v: jax.Array) -> jax.Array:
    """Euclidean norm over the last axis with a finite (zero) gradient at 0."""
    sq = jnp.sum(v * v, axis=-1)
    pos = sq > 0.0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


# The spawn stance's hinge angles (keyframe "spawn": hips 0, ankles +-1 rad, brax's
# ant init_qpos), in qpos order, and the actuators' joints (reference actuator order:
# hip_4, ankle_4, hip_1, ankle_1, ..., as qpos indices 0..7 of one ant's hinges).
STANCE = np.array([0.0, 1.0, 0.0, -1.0, 0.0, -1.0, 0.0, 1.0], np.float32)
ACTUATOR_JOINT = np.array([6, 7, 0, 1, 2, 3, 4, 5])


def stance_action(obs: jax.Array, kp: float = 2.0, kd: float = 1.0) -> jax.Array:
    """Scripted player: hold the spawn stance (PD on the own joints, from the own
    observation ``[..., 55]``); returns ``[..., 8]`` in [-1, 1], actuator order."""
    angle, speed = obs[..., 4:12], obs[..., 12:20] / VEL_SCALE
    torque = kp * (jnp.asarray(STANCE) - angle) - kd * VEL_SCALE * speed
    return jnp.clip(torque[..., ACTUATOR_JOINT], -1.0, 1.0)
