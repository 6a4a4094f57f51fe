"""ACM air combat (paper B.3): two F-15s dogfight in JSBSim, reached from jitted,
vmapped code through one host callback per vectorised step.

Game (paper B.3; spec/ENVIRONMENTS.md "ACM air combat")
-------------------------------------------------------
Two JSBSim ``f15`` models (2 engines each) fly over sea-level ground. JSBSim runs
at ``sim_hz`` = 60 Hz and an agent acts every ``steps_per_action`` = 12 JSBSim
steps (0.2 s), the common practice of LAG and gym-jsbsim. Action of each agent,
4 values in [-1, 1]: ``fcs/elevator-cmd-norm`` (negative pulls the nose up),
``fcs/aileron-cmd-norm`` (positive rolls right), ``fcs/rudder-cmd-norm``, and
the throttle (mapped to [0, 1]) of both engines.

An aircraft *crashes* when it is under the 500 ft hard deck (checked after each
agent step) or its simulation diverged (an exception, a non-finite or runaway
state); it is *nose on* when its nose (body x-axis) is within 5 degrees of the
line of sight to the opponent at a range under 2,000 ft. A side wins when it is
nose on or its opponent crashed; both sides at once is a tie, and 300 s
(``max_time``; 1,500 agent steps) with neither is a tie (``truncated``). Rewards
of each agent per step: -300 own crash, +150 nose on, +100 opponent crash, plus
``dense_weight`` x (the decrease of its nose angle over the step) / pi, a small
dense term for closing the nose angle (potential-based: it sums to at most
``dense_weight`` over an episode).

``psi``: 15 genes. The 14 continuous ones of the paper's Table 7, in [-1, 1],
each mapped linearly onto a physical range: the ego aircraft's x, y, z, heading,
pitch, roll, airspeed (genes 0-6) and the opponent's (7-13), see
:data:`envs_jax.jsbsim.rules.AIRCRAFT_GENES`:

======== ======================= ==============================================
gene     range                   meaning
======== ======================= ==============================================
x        -10,000 .. 10,000 ft    north of the arena centre (latitude 0, long. 0)
y        -10,000 .. 10,000 ft    east of the arena centre
z        5,000 .. 25,000 ft      altitude above sea level
heading  -180 .. 180 deg         true heading
pitch    -30 .. 30 deg           pitch angle
roll     -60 .. 60 deg           roll angle
speed    500 .. 1,100 ft/s       true airspeed along the nose (alpha = beta = 0)
======== ======================= ==============================================

plus gene 14, ``ego_side`` in {0, 1}: which aircraft (agent index) the ego flies,
the contract's role gene (the game is symmetric, so it only picks the seat; the
ego's genes always describe the ego's aircraft).

Observation of each agent (26 values, :data:`envs_jax.jsbsim.rules.OBS_NAMES`),
from its own point of view: own altitude, climb rate, sin/cos of roll and pitch,
airspeed, angle of attack, sideslip, body rates p, q, r (0-11); the opponent's
position in own body axes and the range (12-15), its velocity relative to own in
own body axes (16-18), own nose angle to the opponent and the opponent's nose
angle to me, each / pi (19, 20), the opponent's altitude and airspeed (21, 22)
and its nose direction in own body axes (23-25). Distances / 1e4 ft, speeds /
1e3 ft/s, angles in radians. The geometry is exact (WGS84 ECEF positions rotated
into each aircraft's local NED frame, then its body frame).

The bridge (see :mod:`envs_jax.jsbsim` for the host side)
---------------------------------------------------------
JAX state is a pytree, so the env state (:class:`ACMState`) is a *handle* to
host simulators plus a small mirror: ``slot`` (which pair of JSBSim instances on
the host), ``episode`` and ``t`` (checked by the host on every step), the
scenario ``psi`` and the last observation.

- *Slots.* Each call of ``reset`` in a traced program is a *site*, created at
  trace time. When it runs, the callback sees the whole batch (nested vmaps give
  ``jax.pure_callback(..., vmap_method="broadcast_all")`` every env at once) and
  the env at flattened batch position ``i`` gets slot ``base + i``, ``base``
  allocated at the site's first run and reused by every later run (each epoch of
  the trainer re-runs its one reset site on the same slots). Steps need no site:
  they find their slots in the state, so the trainer's two call sites (reset at
  the start of an epoch, step in the scan) meet on the same simulators, and so
  does any other program (an evaluation's own reset site gets its own slots). A
  retraced program has new sites, hence new slots; a site's slots are freed when
  its program is garbage collected.
- *One callback per step.* ``step_autoreset`` (what :class:`envs_jax.AutoReset`
  calls) is overridden: one callback advances every env and, in the same call,
  restarts the finished ones from ``psi``, returning the new first observation
  and the terminal one. The base class's step-then-reset would be a second host
  call per step.
- *Ordering.* ``pure_callback`` may be reordered, duplicated or dropped by XLA
  where data dependence allows; ``io_callback(ordered=True)`` cannot be vmapped,
  and an unordered ``io_callback`` is vmapped one env at a time. So order comes
  from data: every step consumes the previous step's ``(episode, t)``, a reset
  has no inputs from another site's simulators, and the host makes the calls
  idempotent: it advances a slot only when the request's ``(episode, t)`` equal
  its own, answers a repeated request from a cache, replays a ``t == 0`` state
  from its scenario, and raises on a stale state (an old copy of a state stepped
  again: a host simulator cannot branch).
- *Workers.* ``workers`` processes (default one per core; 0 runs JSBSim in this
  process); env slot ``s`` lives in worker ``s % workers``. A worker that dies is
  restarted (a line on stderr says so): its running episodes end as crashes of
  both aircraft (a tie, -200 each), restarting at once under ``step_autoreset``;
  nothing else changes. A diverged simulation ends its episode the same way
  (that aircraft crashed).
- *Deterministic.* The same ``psi`` and actions give the same trajectory whatever
  the number of workers or what a reused JSBSim instance flew before (restarts
  set every initial quantity absolutely and re-initialise every model; tested bit
  for bit against a plain JSBSim loop). ``key`` is unused.

Host-side JSBSim is not differentiable: ``jax.grad`` through ``step`` raises
(``pure_callback`` has no JVP). A JSBSim state cannot be copied, so stepping the
same env state twice (branching) is an error.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from envs_jax import jsbsim as host
from envs_jax.backends import jsbsim
from envs_jax.base import Env, EnvSpec, Gene, TrainDefaults, side_outcome

SIM_HZ = host.SIM_HZ
STEPS_PER_ACTION = host.STEPS_PER_ACTION
HARD_DECK_FT = host.HARD_DECK_FT
NOSE_ANGLE_DEG = host.NOSE_ANGLE_DEG
NOSE_RANGE_FT = host.NOSE_RANGE_FT
OBS_DIM = host.OBS_DIM
PSI_DIM = host.PSI_DIM


class ACMState(NamedTuple):
    """A handle to one env's two JSBSim aircraft on the host, plus a mirror."""

    slot: jax.Array  # int32: the host slot (pair of JSBSim instances)
    episode: jax.Array  # int32: the slot's episode number (checked by the host)
    t: jax.Array  # int32: agent steps into the episode (checked by the host)
    psi: jax.Array  # [15] the scenario (restarts, replays of t = 0)
    obs: jax.Array  # [2, 26] the last observation


def _genes() -> tuple[Gene, ...]:
    names = [g[0] for g in host.AIRCRAFT_GENES]
    return (
        tuple(Gene(f"ego_{n}", -1.0, 1.0) for n in names)
        + tuple(Gene(f"opp_{n}", -1.0, 1.0) for n in names)
        + (Gene("ego_side", 0.0, 1.0, True),)
    )


@dataclasses.dataclass(frozen=True)
class ACM(Env):
    """ACM air combat. Fields are the configuration (``envs_jax.make("acm", ...)``)."""

    max_time: float = 300.0
    """Seconds without a decision before the game is a tie (paper B.3)."""
    dense_weight: float = 10.0
    """Weight of the dense nose-angle term (its episode sum is at most this)."""
    workers: int | None = None
    """JSBSim worker processes; None: one per core (os.cpu_count()); 0: in this
    process."""
    sim_hz: int = SIM_HZ
    """JSBSim steps per simulated second."""
    steps_per_action: int = STEPS_PER_ACTION
    """JSBSim steps per agent step (12 at 60 Hz: the agent acts every 0.2 s)."""
    worker_timeout: float = 300.0
    """Seconds to wait for a worker's reply before it counts as dead."""

    name = "acm"
    # Paper Table 9 (M_train 300, PSRO 10 games, SPDL zeta 0.1), C.2 (256x256 ReLU).
    # Table 9's generation interval is 1e4 steps, but a generation shorter than an
    # episode keeps envs playing across generations, so their states would outlive
    # the compiled chunk, and a JSBSim simulator on the host cannot (see
    # persistent_state): ACM keeps epochs of a whole episode limit.
    defaults = TrainDefaults(
        scenarios=300,
        rollout_len=100,
        psro_match_times=10,
        spdl_penalty=0.1,
        sac_batch_size=512,
        epoch_steps=0,
    )
    persistent_state = False
    role_swap_is_mirror = False  # the ego_* and opp_* genes follow the roles
    episode_flags = ("crashed",)
    # A game is a JSBSim simulator in a bridge worker, about 1 MB of host memory:
    # a 33-player round robin of 20 games a pair held 21,780 at once (21 GB).
    max_games_per_call = 4096

    def scripted_action(self, obs):
        return pursuit_action(obs)

    def __post_init__(self):
        self.need_number("max_time", positive=True)
        self.need_number("dense_weight")
        self.need_int("workers", low=0, optional=True)
        self.need_int("sim_hz")
        self.need_int("steps_per_action")
        self.need_number("worker_timeout", positive=True)
        jsbsim()  # a clear error now, not in a worker, when JSBSim is missing

    @property
    def spec(self) -> EnvSpec:
        return EnvSpec(
            name="acm",
            num_agents=2,
            obs_dim=OBS_DIM,
            act_dim=4,
            max_steps=self.max_steps,
            genes=_genes(),
            team_size=1,
            role_gene=host.ROLE_GENE,
        )

    def positions(self, state: ACMState) -> np.ndarray:
        """Both aircraft's (ft north, ft east, ft altitude) ``[..., 2, 3]`` for a batch
        of states, read from the host simulators: right for the newest state of
        each env only (a JSBSim state is not in the JAX state), so call it after
        every step."""
        slots = np.asarray(state.slot)
        raw = np.stack([self.bridge.raw_state(int(s)) for s in slots.reshape(-1)])
        return host.arena_position(raw).reshape(slots.shape + (2, 3))

    @property
    def max_steps(self) -> int:
        return max(1, round(self.max_time * self.sim_hz / self.steps_per_action))

    @property
    def bridge(self) -> host.Bridge:
        """The host pool this env's simulators live in (started on first use)."""
        return host.get_bridge(self.workers, self.worker_timeout)

    def _cfg(self):
        return (
            self.max_steps,
            self.steps_per_action,
            1.0 / self.sim_hz,
            float(self.dense_weight),
        )

    # -- the contract -----------------------------------------------------------
    def reset(self, key, psi):
        psi = self.spec.clip_psi(jnp.asarray(psi, jnp.float32))
        bridge, cfg = self.bridge, self._cfg()
        site = bridge.new_site()  # this call site of reset (trace time)
        kbits = _key_bits(key)

        def host_reset(psi_b, kbits_b):
            del kbits_b  # only there so that a batched key alone batches the call
            batch = psi_b.shape[:-1]
            slots, eps, obs = bridge.reset(site, cfg, np.asarray(psi_b).reshape(-1, PSI_DIM))
            return slots.reshape(batch), eps.reshape(batch), obs.reshape(batch + (2, OBS_DIM))

        shapes = (
            jax.ShapeDtypeStruct((), jnp.int32),
            jax.ShapeDtypeStruct((), jnp.int32),
            jax.ShapeDtypeStruct((2, OBS_DIM), jnp.float32),
        )
        slot, ep, obs = jax.pure_callback(
            host_reset, shapes, psi, kbits, vmap_method="broadcast_all"
        )
        state = ACMState(slot, ep, jnp.zeros((), jnp.int32), psi, obs)
        return state, obs

    def step(self, key, state, action):
        del key  # JSBSim is deterministic
        state, obs, reward, done, info, _ = self._host_step(state, action, state.psi, False)
        return state, obs, reward, done, info

    def step_autoreset(self, key, state, action, psi):
        """One host call that advances every env and restarts the finished ones
        from ``psi`` (see the module docstring)."""
        del key
        return self._host_step(state, action, self.spec.clip_psi(psi), True)

    # -- internals ------------------------------------------------------------------
    def _host_step(self, state: ACMState, action, psi, autoreset: bool):
        action = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
        bridge, cfg = self.bridge, self._cfg()

        def host_step(slot, ep, t, act, psi_b, prev_obs):
            batch = slot.shape
            flat = lambda x, tail: np.asarray(x).reshape((-1,) + tail)  # noqa: E731
            out = bridge.step(
                cfg,
                flat(slot, ()),
                flat(ep, ()),
                flat(t, ()),
                flat(act, (2, 4)),
                flat(psi_b, (PSI_DIM,)),
                flat(prev_obs, (2, OBS_DIM)),
                autoreset,
            )
            return tuple(out[f].reshape(batch + host.STEP_FIELDS[f][0]) for f in host.STEP_FIELDS)

        shapes = tuple(
            jax.ShapeDtypeStruct(shape, dtype) for shape, dtype in host.STEP_FIELDS.values()
        )
        res = dict(
            zip(
                host.STEP_FIELDS,
                jax.pure_callback(
                    host_step,
                    shapes,
                    state.slot,
                    state.episode,
                    state.t,
                    action,
                    psi,
                    state.obs,
                    vmap_method="broadcast_all",
                ),
                strict=True,
            )
        )
        new_state = ACMState(state.slot, res["ep"], res["t"], psi, res["obs"])
        ego_side = psi[host.ROLE_GENE].astype(jnp.int32)
        winner = jnp.where(res["winner"] == host.TIE, -1, res["winner"])
        done = res["done"]
        info = {
            "outcome": jnp.where(done, side_outcome(ego_side, winner), 0.0),
            "ego": jnp.stack([ego_side == 0, ego_side == 1]),
            "terminated": done & ~res["truncated"],
            "truncated": res["truncated"],
            "crashed": res["crashed"],
            "nose_on": res["nose"],
        }
        return new_state, res["obs"], res["reward"], done, info, res["term_obs"]


def _key_bits(key) -> jax.Array:
    key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    return key.astype(jnp.uint32).reshape(-1)


def pursuit_action(
    obs: jax.Array,
    roll_gain: float = 2.0,
    pitch_gain: float = 4.0,
    damping: float = 0.5,
    floor: float = 0.3,
) -> jax.Array:
    """Scripted pilot (pure pursuit with a floor, in the spirit of the paper's PID
    autopilot used for tuning, C.2): roll so the opponent is overhead in the
    canopy, pull toward it, full throttle; under ``floor`` x 1e4 ft, roll wings
    level and pull up instead. ``obs``: ``[..., 26]`` (any agent's own view);
    returns ``[..., 4]`` in [-1, 1]."""
    alt, sin_roll, cos_roll = obs[..., 0], obs[..., 2], obs[..., 3]
    p, q = obs[..., 9], obs[..., 10]
    x, y, z = obs[..., 12], obs[..., 13], obs[..., 14]
    # Bank error: angle of the line of sight around the nose, from "up" (-z body).
    bank_err = jnp.arctan2(y, -z)
    # Elevation of the line of sight above the nose, in the plane of symmetry.
    elev_err = jnp.arctan2(-z, jnp.maximum(x, 1e-6) + jnp.abs(y))
    low = alt < floor
    bank_err = jnp.where(low, -jnp.arctan2(sin_roll, cos_roll), bank_err)
    elev_err = jnp.where(low, 0.5, elev_err)
    aileron = jnp.clip(roll_gain * bank_err - damping * p, -1.0, 1.0)
    elevator = jnp.clip(-pitch_gain * elev_err + damping * q, -1.0, 1.0)
    rudder = jnp.zeros_like(aileron)
    throttle = jnp.ones_like(aileron)
    return jnp.stack([elevator, aileron, rudder, throttle], axis=-1)
