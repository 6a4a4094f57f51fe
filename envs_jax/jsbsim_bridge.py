"""Host side of the ACM game: pairs of JSBSim F-15s in worker processes, and the
pool that the jitted env (:mod:`envs_jax.acm`) reaches through one host callback
per vectorised step.

This module needs only the standard library, numpy and jsbsim (never JAX): a
worker is this file run as a script (``python jsbsim_bridge.py --worker FD``), so
it imports neither the ``envs_jax`` package nor JAX, and starts in a fraction of a
second.

Pieces
------
:class:`Game`
    The simulation core of one process: a dict ``slot -> _Slot`` (two
    ``FGFDMExec`` instances, one per aircraft, plus the slot's episode number,
    step count, scenario, last observation and a one-entry reply cache), the
    scenario -> initial condition mapping, and the rules (observation, reward,
    win/tie/loss), vectorised in numpy over the slots of a request. It runs in a
    worker process, or in the main process when ``workers == 0``.
:class:`StepBatch`
    A step's inputs and replies for the whole batch, as numpy arrays over one
    buffer in shared memory (a file in ``/dev/shm`` that every worker maps): the
    main process writes the batch once, each worker reads and answers only its
    own rows, and the messages that start and end a step are a few bytes.
:class:`Bridge`
    The main-process pool: hands out slot ids to call sites, routes every request
    to the workers (slot ``s`` lives in worker ``s % workers``; requests to all
    workers go out before any reply is read, so they simulate in parallel), turns
    a dead worker into crashed episodes, restarts it and says so on stderr.

Determinism
-----------
Each slot's trajectory depends only on its scenario and actions, never on the
worker it lives in or on what its two ``FGFDMExec`` simulated before:
``FGFDMExec.run_ic`` alone does not reset everything (fuel burnt, actuator
positions and rounding residues of the previous initial condition survive it), so
a restart loads a version-2 initialisation file that sets position (ECEF),
orientation (local Euler angles) and body velocity in one go, from no earlier
state, and calls ``reset_to_initial_conditions(0)``, which re-initialises every
model (tanks, FCS, integrators) before ``run_ic``. A reused instance then flies
bit for bit like a freshly loaded one (tested against a plain JSBSim loop).

Slot bookkeeping (why a step is never simulated twice)
------------------------------------------------------
A request names, for each env, ``(slot, episode, t)`` from the JAX state. The
game advances a slot only when its own ``(episode, t)`` equal the request's. A
request equal to the last one served for that slot (same ``episode, t``, action
and mode) is answered from the cache without simulating (so a duplicated
callback is harmless); a request for ``t == 0`` of an episode the slot is no
longer at restarts it from the scenario carried in the request (a reset that XLA
hoisted or replayed is harmless too); anything else is a stale state (a JAX
program stepping an old copy of an env state) and raises ``RuntimeError``,
since a host simulator cannot branch.
"""

from __future__ import annotations

import atexit
import contextlib
import math
import mmap
import os
import pickle
import socket
import subprocess
import sys
import tempfile
import threading
import time
import traceback
import weakref

import numpy as np

# -- simulation and rules (paper B.3, spec/ENVIRONMENTS.md "ACM air combat") ----
MODEL = "f15"  # JSBSim's F-15, shipped with the jsbsim package (2 F100 engines)
SIM_HZ = 60  # JSBSim rate (LAG and gym-jsbsim practice)
STEPS_PER_ACTION = 12  # JSBSim steps per agent step: the agent acts every 0.2 s
HARD_DECK_FT = 500.0  # below it an aircraft counts as crashed (paper B.3)
NOSE_ANGLE_DEG = 5.0  # nose within 5 degrees of the line of sight ...
NOSE_RANGE_FT = 2000.0  # ... within 2,000 ft wins (paper B.3)
R_CRASH = -300.0  # own crash (paper B.3)
R_NOSE = 150.0  # nose on target (paper B.3)
R_OPP_CRASH = 100.0  # opponent crash (paper B.3)
DIVERGED_SPEED_FPS = 1.0e5  # |velocity| beyond this is a diverged simulation

# WGS84 in feet, JSBSim's default planet (FGInertial: semimajor 20925646.32546 ft,
# semiminor 20855486.5951 ft).
WGS84_A_FT = 20925646.32546
WGS84_B_FT = 20855486.5951
_E2 = 1.0 - (WGS84_B_FT / WGS84_A_FT) ** 2

# Scenario genes: (name, low, high, unit), the physical range that psi's [-1, 1]
# maps onto, linearly. Positions are from the arena centre (latitude 0, longitude
# 0, sea level); the ego aircraft takes genes 0-6, its opponent 7-13; gene 14 says
# which aircraft (0 or 1) the ego flies.
AIRCRAFT_GENES = (
    ("x", -10_000.0, 10_000.0, "ft north of the arena centre"),
    ("y", -10_000.0, 10_000.0, "ft east of the arena centre"),
    ("z", 5_000.0, 25_000.0, "ft altitude above sea level"),
    ("heading", -180.0, 180.0, "deg true heading"),
    ("pitch", -30.0, 30.0, "deg pitch angle"),
    ("roll", -60.0, 60.0, "deg roll angle"),
    ("speed", 500.0, 1_100.0, "ft/s true airspeed along the nose (alpha = beta = 0)"),
)
PSI_DIM = 2 * len(AIRCRAFT_GENES) + 1
ROLE_GENE = PSI_DIM - 1

# State read from each aircraft after every agent step (float64).
RAW_PROPERTIES = (
    "position/lat-geod-rad",
    "position/long-gc-rad",
    "position/h-sl-ft",
    "attitude/phi-rad",
    "attitude/theta-rad",
    "attitude/psi-rad",
    "velocities/v-north-fps",
    "velocities/v-east-fps",
    "velocities/v-down-fps",
    "velocities/vt-fps",
    "aero/alpha-rad",
    "aero/beta-rad",
    "velocities/p-rad_sec",
    "velocities/q-rad_sec",
    "velocities/r-rad_sec",
)
NRAW = len(RAW_PROPERTIES)
(LAT, LON, ALT, PHI, THETA, PSI, VN, VE, VD, VT, ALPHA, BETA, P, Q, R) = range(NRAW)
# Action -> JSBSim commands: elevator, aileron, rudder in [-1, 1] as they are,
# throttle (action in [-1, 1] -> [0, 1]) to both engines.
CONTROL_PROPERTIES = (
    "fcs/elevator-cmd-norm",
    "fcs/aileron-cmd-norm",
    "fcs/rudder-cmd-norm",
    "fcs/throttle-cmd-norm[0]",
    "fcs/throttle-cmd-norm[1]",
)

OBS_NAMES = (
    "altitude / 1e4 ft",
    "climb rate / 1e3 ft/s",
    "sin roll",
    "cos roll",
    "sin pitch",
    "cos pitch",
    "true airspeed / 1e3 ft/s",
    "angle of attack (rad)",
    "sideslip (rad)",
    "roll rate p (rad/s)",
    "pitch rate q (rad/s)",
    "yaw rate r (rad/s)",
    "opponent position, body x (forward) / 1e4 ft",
    "opponent position, body y (right) / 1e4 ft",
    "opponent position, body z (down) / 1e4 ft",
    "range / 1e4 ft",
    "opponent velocity - own, body x / 1e3 ft/s",
    "opponent velocity - own, body y / 1e3 ft/s",
    "opponent velocity - own, body z / 1e3 ft/s",
    "own nose angle to the opponent / pi",
    "opponent's nose angle to me / pi",
    "opponent altitude / 1e4 ft",
    "opponent true airspeed / 1e3 ft/s",
    "opponent nose direction, body x",
    "opponent nose direction, body y",
    "opponent nose direction, body z",
)
OBS_DIM = len(OBS_NAMES)

# winner codes of a step: no decision, side 0, side 1, both at once (a tie)
NO_WINNER, TIE = -1, 2
_OK, _STALE = 0, 1
# what a step does with each env of a request
_ADVANCE, _CACHED, _FROZEN, _FINISHED_AUTO, _STALE_KIND = range(5)


# -- scenario -> initial conditions ------------------------------------------------
def scenario_to_ic(psi) -> np.ndarray:
    """``psi`` ``[..., 15]`` (genes in [-1, 1], role gene in {0, 1}) -> physical
    initial conditions ``[..., 2, 7]`` per aircraft index: (x ft north, y ft east,
    altitude ft, heading deg, pitch deg, roll deg, airspeed ft/s). The ego's genes
    go to the aircraft the role gene names."""
    psi = np.asarray(psi, np.float64)
    g = np.clip(psi[..., : 2 * len(AIRCRAFT_GENES)], -1.0, 1.0)
    g = g.reshape(psi.shape[:-1] + (2, len(AIRCRAFT_GENES)))
    low = np.array([r[1] for r in AIRCRAFT_GENES])
    high = np.array([r[2] for r in AIRCRAFT_GENES])
    ic = low + 0.5 * (g + 1.0) * (high - low)  # [..., (ego, opp), 7]
    ego_second = np.round(np.clip(psi[..., ROLE_GENE], 0.0, 1.0)) > 0.5
    return np.where(ego_second[..., None, None], ic[..., ::-1, :], ic)


def ecef(lat, lon, h):
    """Geodetic latitude, longitude (rad), altitude (ft) -> WGS84 ECEF ``[..., 3]`` ft."""
    s, c = np.sin(lat), np.cos(lat)
    n = WGS84_A_FT / np.sqrt(1.0 - _E2 * s * s)
    return np.stack(
        [(n + h) * c * np.cos(lon), (n + h) * c * np.sin(lon), (n * (1.0 - _E2) + h) * s], -1
    )


def ic_file_text(ic) -> str:
    """A JSBSim version-2 initialisation file for one aircraft's ``ic`` (7 values of
    :func:`scenario_to_ic`). Every quantity is set absolutely (ECEF position, local
    Euler angles, body velocity and rates), so the result does not depend on what
    the instance held before."""
    x, y, h, heading, pitch, roll, speed = (float(v) for v in ic)
    lat = x / (WGS84_A_FT * (1.0 - _E2))  # meridian radius at latitude 0
    lon = y / WGS84_A_FT  # normal radius at latitude 0
    px, py, pz = (float(v) for v in ecef(lat, lon, h))
    r = math.radians
    return (
        '<?xml version="1.0"?>\n<initialize name="acm" version="2.0">\n'
        f' <position frame="ECEF"><x unit="FT">{px!r}</x><y unit="FT">{py!r}</y>'
        f'<z unit="FT">{pz!r}</z></position>\n'
        f' <orientation unit="RAD" frame="LOCAL"><roll>{r(roll)!r}</roll>'
        f"<pitch>{r(pitch)!r}</pitch><yaw>{r(heading)!r}</yaw></orientation>\n"
        f' <velocity unit="FT/SEC" frame="BODY"><x>{speed!r}</x><y>0.0</y><z>0.0</z>'
        "</velocity>\n"
        ' <attitude_rate unit="RAD/SEC" frame="BODY"><roll>0.0</roll><pitch>0.0</pitch>'
        "<yaw>0.0</yaw></attitude_rate>\n</initialize>\n"
    )


def jsbsim_root() -> str:
    """JSBSim's data folder (aircraft, engine, systems). ``get_default_root_dir``
    fails for a package installed with ``pip --target``; the wheel keeps the data
    beside the module, so fall back to that."""
    import os

    import jsbsim

    try:
        return jsbsim.get_default_root_dir()
    except OSError:
        here = os.path.dirname(jsbsim.__file__)
        if os.path.isdir(os.path.join(here, "aircraft")):
            return here
        raise


def new_fdm(root: str | None = None):
    """A loaded F-15 (debug output off)."""
    import jsbsim

    jsbsim.FGJSBBase().debug_lvl = 0  # no banner
    fdm = jsbsim.FGFDMExec(root or jsbsim_root())
    fdm.set_debug_level(0)
    if not fdm.load_model(MODEL):
        raise RuntimeError(f"JSBSim could not load model {MODEL!r}")
    return fdm


def start_fdm(fdm, ic, ic_path: str, dt: float) -> None:
    """Put ``fdm`` at initial condition ``ic`` (7 values), engines running, gear up:
    the documented procedure a plain JSBSim loop reproduces exactly."""
    with open(ic_path, "w") as f:
        f.write(ic_file_text(ic))
    fdm.set_dt(dt)
    fdm.load_ic(ic_path, False)
    fdm.reset_to_initial_conditions(0)  # every model re-initialised, then run_ic
    fdm["propulsion/set-running"] = -1  # both engines
    fdm["gear/gear-cmd-norm"] = 0.0
    fdm["gear/gear-pos-norm"] = 0.0


def apply_controls(fdm, action) -> None:
    """Set one aircraft's 4-D action (elevator, aileron, rudder, throttle in [-1, 1])."""
    a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
    thr = 0.5 * (float(a[3]) + 1.0)
    for name, v in zip(CONTROL_PROPERTIES, (a[0], a[1], a[2], thr, thr), strict=True):
        fdm[name] = float(v)


def read_raw(fdm) -> np.ndarray:
    return np.array([fdm[p] for p in RAW_PROPERTIES], np.float64)


# -- geometry, observation and rules (vectorised) --------------------------------
def _ecef_to_ned(lat, lon):
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    z = np.zeros_like(lat)
    return np.stack(
        [
            np.stack([-sl * co, -sl * so, cl], -1),
            np.stack([-so, co, z], -1),
            np.stack([-cl * co, -cl * so, -sl], -1),
        ],
        -2,
    )


def _ned_to_body(phi, theta, psi):
    sf, cf, st, ct, sp, cp = (np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta),
                              np.sin(psi), np.cos(psi))  # fmt: skip
    return np.stack(
        [
            np.stack([ct * cp, ct * sp, -st], -1),
            np.stack([sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct], -1),
            np.stack([cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct], -1),
        ],
        -2,
    )


def geometry(raw):
    """Relative geometry of the two aircraft of each env. ``raw`` ``[..., 2, NRAW]``
    (:data:`RAW_PROPERTIES` of aircraft 0 and 1). Returns a dict of arrays, each
    with axis ``-1`` (or ``-2`` for vectors) over the two aircraft, every quantity
    from that aircraft's own point of view:

    - ``los``: the opponent's position in own body axes (x forward, y right,
      z down), ft; ``range``: their distance, ft;
    - ``ata``: own nose angle to the opponent, rad in [0, pi] (the angle between
      the body x-axis and the line of sight);
    - ``rel_vel``: opponent velocity minus own, in own body axes, ft/s;
    - ``opp_nose``: the opponent's body x-axis in own body axes (unit vector).
    """
    raw = np.asarray(raw, np.float64)
    pos = ecef(raw[..., LAT], raw[..., LON], raw[..., ALT])  # [..., 2, 3]
    rot = _ecef_to_ned(raw[..., LAT], raw[..., LON])  # [..., 2, 3, 3]
    dcm = _ned_to_body(raw[..., PHI], raw[..., THETA], raw[..., PSI])
    m = dcm @ rot  # ECEF -> own body
    v_ned = raw[..., [VN, VE, VD]]
    v_ecef = np.einsum("...ji,...j->...i", rot, v_ned)
    opp = (slice(None),) * (raw.ndim - 2) + (slice(None, None, -1),)
    d = pos[opp] - pos
    los = np.einsum("...ij,...j->...i", m, d)
    dist = np.sqrt(np.sum(d * d, -1))
    ata = np.arctan2(np.hypot(los[..., 1], los[..., 2]), los[..., 0])
    rel_vel = np.einsum("...ij,...j->...i", m, v_ecef[opp] - v_ecef)
    nose_ecef = m[..., 0, :]  # body x-axis in ECEF
    opp_nose = np.einsum("...ij,...j->...i", m, nose_ecef[opp])
    return {"los": los, "range": dist, "ata": ata, "rel_vel": rel_vel, "opp_nose": opp_nose}


def observe(raw, geo=None) -> np.ndarray:
    """Observation ``[..., 2, OBS_DIM]`` float64 of each aircraft, from its own
    point of view (layout :data:`OBS_NAMES`)."""
    raw = np.asarray(raw, np.float64)
    geo = geometry(raw) if geo is None else geo
    opp = (slice(None),) * (raw.ndim - 2) + (slice(None, None, -1),)
    own = [
        raw[..., ALT] / 1e4,
        -raw[..., VD] / 1e3,
        np.sin(raw[..., PHI]),
        np.cos(raw[..., PHI]),
        np.sin(raw[..., THETA]),
        np.cos(raw[..., THETA]),
        raw[..., VT] / 1e3,
        raw[..., ALPHA],
        raw[..., BETA],
        raw[..., P],
        raw[..., Q],
        raw[..., R],
    ]
    rel = [geo["los"][..., i] / 1e4 for i in range(3)] + [geo["range"] / 1e4]
    rel += [geo["rel_vel"][..., i] / 1e3 for i in range(3)]
    rel += [geo["ata"] / np.pi, geo["ata"][opp] / np.pi]
    rel += [raw[opp][..., ALT] / 1e4, raw[opp][..., VT] / 1e3]
    rel += [geo["opp_nose"][..., i] for i in range(3)]
    return np.stack(own + rel, -1)


def judge(raw, diverged, ata_prev, t_next, max_steps, dense_weight, geo=None):
    """The rules of one agent step (paper B.3), vectorised over envs.

    ``raw`` ``[n, 2, NRAW]``, ``diverged`` ``[n, 2]`` (a simulation that failed),
    ``ata_prev`` ``[n, 2]`` (nose angles before the step), ``t_next`` ``[n]``
    (agent steps taken including this one). An aircraft *crashes* below the
    ``HARD_DECK_FT`` or when its simulation diverged; it is *nose on* when its
    nose angle is under ``NOSE_ANGLE_DEG`` at under ``NOSE_RANGE_FT``. A side wins
    when it is nose on or its opponent crashed; both at once is a tie; ``max_steps``
    undecided is a tie (truncated). Reward of each aircraft: ``R_CRASH`` own crash
    + ``R_NOSE`` nose on + ``R_OPP_CRASH`` opponent crash + ``dense_weight`` x the
    decrease of its nose angle / pi.
    """
    geo = geometry(raw) if geo is None else geo
    ata = geo["ata"]
    crash = (raw[..., ALT] < HARD_DECK_FT) | np.asarray(diverged, bool)
    nose = (ata < math.radians(NOSE_ANGLE_DEG)) & (geo["range"] < NOSE_RANGE_FT)
    opp_crash = crash[..., ::-1]
    win = nose | opp_crash
    reward = R_CRASH * crash + R_NOSE * nose + R_OPP_CRASH * opp_crash
    reward = reward + dense_weight * (np.asarray(ata_prev) - ata) / np.pi
    both = win[..., 0] & win[..., 1]
    winner = np.where(both, TIE, np.where(win[..., 0], 0, np.where(win[..., 1], 1, NO_WINNER)))
    terminated = win[..., 0] | win[..., 1]
    truncated = (np.asarray(t_next) >= max_steps) & ~terminated
    return {
        "reward": reward,
        "winner": winner.astype(np.int32),
        "terminated": terminated,
        "truncated": truncated,
        "crashed": crash,
        "nose": nose,
        "ata": ata,
    }


# -- the simulation core of one process --------------------------------------------
class _Slot:
    __slots__ = (
        "fdms", "ep", "t", "psi", "finished", "trunc", "ata", "raw", "obs", "key", "row",
    )  # fmt: skip

    def __init__(self, fdms):
        self.fdms = fdms
        self.ep = -1
        self.t = 0
        self.psi = None
        self.finished = False
        self.trunc = False
        self.ata = np.zeros(2)
        self.raw = np.zeros((2, NRAW))
        self.obs = np.zeros((2, OBS_DIM), np.float32)
        self.key = None  # the last request served ...
        self.row = None  # ... and its reply


# reply fields of a step: name -> (per-env shape, dtype)
STEP_FIELDS = {
    "ep": ((), np.int32),
    "t": ((), np.int32),
    "obs": ((2, OBS_DIM), np.float32),
    "term_obs": ((2, OBS_DIM), np.float32),
    "reward": ((2,), np.float32),
    "winner": ((), np.int32),
    "done": ((), np.bool_),
    "truncated": ((), np.bool_),
    "crashed": ((2,), np.bool_),
    "nose": ((2,), np.bool_),
}


def _empty(n: int) -> dict:
    return {k: np.zeros((n,) + s, d) for k, (s, d) in STEP_FIELDS.items()}


# -- the step batch, shared between the main process and the workers ---------------
# A step's inputs and replies travel through one buffer in shared memory (a file in
# /dev/shm, mapped by every process), not through pickled messages: the main
# process writes the whole batch once and sends each worker only a few bytes
# (which rows are its own: ``in_owner``); each worker writes its replies into its
# own rows. So the main process's share of a step call does not grow with the
# workers' part of the batch, which is what limits the scaling over many workers.
STEP_INPUTS = {
    "slot": ((), np.int64),
    "ep": ((), np.int32),
    "t": ((), np.int32),
    "action": ((2, 4), np.float32),
    "psi": ((PSI_DIM,), np.float32),
    "owner": ((), np.int32),  # the worker that serves the row; -1: none
}


def batch_layout(capacity: int) -> tuple[dict, int]:
    """Fields of a step batch of ``capacity`` envs: ``name -> (offset, shape,
    dtype)`` (``in_*`` from :data:`STEP_INPUTS`, ``out_*`` from
    :data:`STEP_FIELDS` and ``out_status``), and the buffer size in bytes."""
    fields = {"in_" + k: v for k, v in STEP_INPUTS.items()}
    fields |= {"out_" + k: v for k, v in STEP_FIELDS.items()} | {"out_status": ((), np.int8)}
    layout, offset = {}, 0
    for name, (shape, dtype) in fields.items():
        dtype = np.dtype(dtype)
        layout[name] = (offset, (capacity,) + shape, dtype)
        size = capacity * math.prod(shape) * dtype.itemsize
        offset += -(-size // 64) * 64  # each field on its own cache lines
    return layout, offset


def batch_views(buf, capacity: int) -> dict[str, np.ndarray]:
    layout, _ = batch_layout(capacity)
    return {
        name: np.ndarray(shape, dtype, buffer=buf, offset=off)
        for name, (off, shape, dtype) in layout.items()
    }


def _unlink_quietly(path: str) -> None:
    with contextlib.suppress(OSError):
        os.unlink(path)


class StepBatch:
    """The main process's step batch: numpy arrays over a buffer in shared memory
    (``shared``: a file mapped by the workers, named in their requests as ``ref``)
    or over this process's memory (the in-process game reads the arrays)."""

    _count = 0

    def __init__(self, capacity: int, shared: bool):
        self.capacity = capacity
        _, size = batch_layout(capacity)
        self.path = None
        if shared:
            StepBatch._count += 1
            self.path = os.path.join(_tmp_dir(), f"acm_batch_{os.getpid()}_{StepBatch._count}.bin")
            with open(self.path, "w+b") as f:
                f.truncate(size)
                self._buf = mmap.mmap(f.fileno(), size)
            # removed at close, or when dropped, or at exit (a bridge never closed)
            self._unlink = weakref.finalize(self, _unlink_quietly, self.path)
        else:
            self._buf = bytearray(size)
        self.arrays = batch_views(self._buf, capacity)
        self.ref = (self.path, capacity) if shared else self.arrays

    def close(self) -> None:
        self.arrays = self.ref = None
        if self.path is not None:
            self._unlink()
            with contextlib.suppress(BufferError):  # views still held: freed with them
                self._buf.close()


class Game:
    """The JSBSim pairs of one process, keyed by slot (see the module docstring).

    ``cfg`` of a request: ``(max_steps, steps_per_action, dt, dense_weight)``.
    """

    def __init__(self, root: str | None = None, spares: int = 256):
        self.slots: dict[int, _Slot] = {}
        self.root = root
        self.spares: list = []  # freed FGFDMExec pairs, reused by new slots
        self.max_spares = spares
        _sweep_stale_files()
        fd, self.ic_path = tempfile.mkstemp(
            prefix=f"acm_ic_{os.getpid()}_", suffix=".xml", dir=_tmp_dir()
        )
        os.close(fd)
        self.fault_after = None  # test hook: os._exit after this many steps
        self._batch = (None, None, None)  # (ref, mmap, arrays) of the mapped step batch

    def close(self):
        self.slots.clear()
        self.spares.clear()
        self._batch = (None, None, None)
        with contextlib.suppress(OSError):  # already swept by another pool
            os.unlink(self.ic_path)

    # -- ops ---------------------------------------------------------------------
    def reset(self, cfg, slots, eps, psi):
        """Start episode ``eps[i]`` of ``slots[i]`` from ``psi[i]``; returns obs."""
        self._restart(cfg, slots, eps, psi)
        return np.stack([self.slots[int(s)].obs for s in slots]) if len(slots) else _empty(0)["obs"]

    def free(self, slots):
        for s in slots:
            slot = self.slots.pop(int(s), None)
            if slot is not None and len(self.spares) < self.max_spares:
                self.spares.append(slot.fdms)

    def step(self, cfg, slots, eps, ts, actions, psi, autoreset: bool):
        """One agent step of every slot; returns ``(status [n], fields)`` (see
        :data:`STEP_FIELDS`). ``autoreset``: finished episodes restart from ``psi``
        in this same call (``obs`` is then the new episode's first observation and
        ``term_obs`` the one that ended it)."""
        max_steps, spa, _, dense = cfg
        slots = np.asarray(slots, np.int64)
        n = len(slots)
        out = _empty(n)
        status = np.zeros(n, np.int8)
        actions = np.asarray(actions, np.float32)
        ctrl = np.clip(actions, -1.0, 1.0).astype(np.float64)
        ctrl[..., 3] = 0.5 * (ctrl[..., 3] + 1.0)  # throttle in [0, 1]
        ctrl = ctrl.tolist()
        keys = [None] * n
        kind = np.full(n, _ADVANCE, np.int8)
        replay = []
        get = self.slots.get
        for i, (slot, ep, t) in enumerate(
            zip(slots.tolist(), eps.tolist(), ts.tolist(), strict=True)
        ):
            keys[i] = (ep, t, actions[i].tobytes(), autoreset)
            s = get(slot)
            if s is not None and s.key == keys[i]:
                kind[i] = _CACHED  # a duplicated request: answered from the cache
            elif s is None or s.ep != ep or s.t != t:
                if t == 0:
                    replay.append(i)  # a t = 0 state is replayed from its scenario
                else:
                    kind[i] = _STALE_KIND
                    status[i] = _STALE
        if replay:
            idx = np.array(replay)
            self._restart(cfg, slots[idx], eps[idx], psi[idx])
        objs = [get(slot) for slot in slots.tolist()]
        for i in np.flatnonzero(kind == _ADVANCE):
            if objs[i].finished:
                kind[i] = _FINISHED_AUTO if autoreset else _FROZEN

        # Simulate (the JSBSim work), then judge every advanced env at once.
        adv = np.flatnonzero(kind == _ADVANCE)
        m = len(adv)
        rows, prev, nxt = [], [], []
        failed = [math.nan] * NRAW  # JSBSim raised: a divergence, caught below
        advance = self._advance
        for i in adv.tolist():
            s = objs[i]
            prev.append(s.ata)
            nxt.append(s.t + 1)
            c = ctrl[i]
            rows.append(
                (advance(s.fdms[0], c[0], spa) or failed, advance(s.fdms[1], c[1], spa) or failed)
            )
        raws = np.array(rows, np.float64).reshape(m, 2, NRAW)
        ata_prev = np.array(prev, np.float64).reshape(m, 2)
        t_next = np.array(nxt, np.int64)
        # A diverged aircraft (exception, non-finite or runaway state) counts as
        # crashed; its last good state stands in for it in the observations.
        div = ~np.isfinite(raws).all(-1) | (np.abs(raws[..., VT]) > DIVERGED_SPEED_FPS)
        for j, k in zip(*np.nonzero(div), strict=True):
            raws[j, k] = objs[adv[j]].raw[k]
        if self.fault_after is not None:
            self.fault_after -= m
            if self.fault_after <= 0:
                os._exit(17)  # a test's simulated worker crash
        geo = geometry(raws)
        res = judge(raws, div, ata_prev, t_next, max_steps, dense, geo)
        obs = observe(raws, geo).astype(np.float32)
        done = res["terminated"] | res["truncated"]
        for f in ("reward", "winner", "truncated", "crashed", "nose"):
            out[f][adv] = res[f]
        out["obs"][adv] = out["term_obs"][adv] = obs
        out["done"][adv] = done
        out["ep"][adv], out["t"][adv] = eps[adv], t_next
        ata = res["ata"]
        for j, (i, t, d, tr) in enumerate(
            zip(adv.tolist(), nxt, done.tolist(), res["truncated"].tolist(), strict=True)
        ):
            s = objs[i]
            s.raw, s.obs, s.ata, s.t, s.finished, s.trunc = raws[j], obs[j], ata[j], t, d, tr

        # Episodes already finished: frozen (plain step) or restarted (autoreset).
        for i in np.flatnonzero((kind == _FROZEN) | (kind == _FINISHED_AUTO)).tolist():
            s = objs[i]
            out["obs"][i] = out["term_obs"][i] = s.obs
            out["done"][i], out["truncated"][i] = True, s.trunc
            out["winner"][i] = NO_WINNER
            out["ep"][i], out["t"][i] = s.ep, s.t
        if autoreset:
            restart = np.concatenate([adv[done], np.flatnonzero(kind == _FINISHED_AUTO)])
            if len(restart):
                new_eps = out["ep"][restart] + 1
                self._restart(cfg, slots[restart], new_eps, psi[restart])
                out["obs"][restart] = [objs[i].obs for i in restart.tolist()]
                out["ep"][restart], out["t"][restart] = new_eps, 0
        for i in np.flatnonzero((kind != _CACHED) & (kind != _STALE_KIND)).tolist():
            objs[i].key, objs[i].row = keys[i], (out, i)
        for i in np.flatnonzero(kind == _CACHED).tolist():
            row_out, r = objs[i].row
            for f, v in row_out.items():
                out[f][i] = v[r]
        return status, out

    def step_rows(self, batch, cfg, n: int, autoreset: bool, worker: int) -> int:
        """:meth:`step` of the rows of the step batch (:class:`StepBatch`) that
        ``in_owner`` gives to ``worker``, replies written into the same rows.
        ``batch``: the batch's arrays, or ``(path, capacity)`` of its shared file
        (mapped at first sight, kept while it stays the batch). Returns the rows."""
        arrays = self._attach(batch)
        idx = np.flatnonzero(arrays["in_owner"][:n] == worker)
        status, out = self.step(
            cfg,
            arrays["in_slot"][idx],
            arrays["in_ep"][idx],
            arrays["in_t"][idx],
            arrays["in_action"][idx],
            arrays["in_psi"][idx],
            autoreset,
        )
        arrays["out_status"][idx] = status
        for f, v in out.items():
            arrays["out_" + f][idx] = v
        return len(idx)

    def _attach(self, batch) -> dict:
        if isinstance(batch, dict):
            return batch
        if self._batch[0] != batch:
            path, capacity = batch
            _, size = batch_layout(capacity)
            self._batch = (None, None, None)  # the old mapping goes with its views
            with open(path, "r+b") as f:
                buf = mmap.mmap(f.fileno(), size)
            self._batch = (tuple(batch), buf, batch_views(buf, capacity))
        return self._batch[2]

    def raw_state(self, slot: int) -> np.ndarray:
        """The last raw state ``[2, NRAW]`` of ``slot`` (tests and debugging)."""
        return self.slots[int(slot)].raw.copy()

    # -- internals ------------------------------------------------------------------
    def _restart(self, cfg, slots, eps, psi):
        _, _, dt, _ = cfg
        ics = scenario_to_ic(psi)
        raws = np.zeros((len(slots), 2, NRAW))
        for j, slot in enumerate(slots):
            s = self.slots.get(int(slot))
            if s is None:
                fdms = (
                    self.spares.pop() if self.spares else (new_fdm(self.root), new_fdm(self.root))
                )
                s = self.slots[int(slot)] = _Slot(fdms)
            for k in range(2):
                start_fdm(s.fdms[k], ics[j, k], self.ic_path, dt)
                raws[j, k] = read_raw(s.fdms[k])
            s.ep, s.t, s.psi = int(eps[j]), 0, np.array(psi[j], np.float32)
            s.finished = s.trunc = False
            s.key = s.row = None
        geo = geometry(raws)
        obs = observe(raws, geo).astype(np.float32)
        for j, slot in enumerate(slots):
            s = self.slots[int(slot)]
            s.raw, s.obs, s.ata = raws[j], obs[j], geo["ata"][j]

    @staticmethod
    def _advance(fdm, ctrl, steps: int):
        """Set the commands ``ctrl`` (elevator, aileron, rudder, throttle in [0, 1])
        and run ``steps`` JSBSim steps; returns the raw state (a list), or None when
        JSBSim raised (a divergence, like a non-finite or runaway state; see
        :meth:`step`)."""
        try:
            fdm["fcs/elevator-cmd-norm"] = ctrl[0]
            fdm["fcs/aileron-cmd-norm"] = ctrl[1]
            fdm["fcs/rudder-cmd-norm"] = ctrl[2]
            fdm["fcs/throttle-cmd-norm[0]"] = ctrl[3]
            fdm["fcs/throttle-cmd-norm[1]"] = ctrl[3]
            run = fdm.run
            for _ in range(steps):
                run()
            return [fdm[p] for p in RAW_PROPERTIES]
        except Exception:  # noqa: BLE001 - any simulator failure ends the episode
            return None


def _tmp_dir() -> str:
    shm = "/dev/shm"
    return shm if os.path.isdir(shm) and os.access(shm, os.W_OK) else tempfile.gettempdir()


def _sweep_stale_files() -> None:
    """Remove initial-condition and step-batch files left by processes that died
    (killed workers, a killed main process)."""
    d = _tmp_dir()
    try:
        names = os.listdir(d)
    except OSError:
        return
    for name in names:
        parts = name.split("_")
        prefix_ok = name.startswith(("acm_ic_", "acm_batch_"))
        if len(parts) < 4 or not prefix_ok or not parts[2].isdigit():
            continue
        try:
            os.kill(int(parts[2]), 0)
        except ProcessLookupError:  # its process is gone: the file is stale
            with contextlib.suppress(OSError):
                os.unlink(os.path.join(d, name))
        except OSError:  # alive but not ours (EPERM): leave it
            continue


# -- worker process ------------------------------------------------------------------
def _worker_main(fd: int) -> None:
    from multiprocessing.connection import Connection

    conn = Connection(fd)
    game = Game()
    try:
        while True:
            try:
                msg = pickle.loads(conn.recv_bytes())
            except (EOFError, OSError):
                return  # the main process went away
            op, args = msg[0], msg[1:]
            if op == "quit":
                return
            t0 = time.perf_counter()
            try:
                if op == "ping":
                    result = os.getpid()
                elif op == "fault":
                    game.fault_after = int(args[0])
                    result = None
                else:
                    result = getattr(game, op)(*args)
                reply = ("ok", result, time.perf_counter() - t0)  # busy time (profiling)
            except Exception:  # noqa: BLE001 - reported to the main process
                reply = ("error", traceback.format_exc(), 0.0)
            conn.send_bytes(pickle.dumps(reply, protocol=pickle.HIGHEST_PROTOCOL))
    finally:
        game.close()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)  # no interpreter teardown (see _LocalGame on JSBSim's thread-locals)


class _LocalGame:
    """A :class:`Game` on a thread of its own in this process (``workers == 0``).

    JSBSim keeps a Python logger object in thread-local storage of every thread
    that used it, released when that thread ends, after the thread has given up
    Python: a thread that ran JSBSim and then ends aborts the interpreter. XLA
    runs host callbacks on its own threads, which end at exit. So in-process
    JSBSim runs only on this thread, which never ends (a daemon, blocked on its
    queue once the bridge is closed)."""

    def __init__(self):
        import queue

        self._q = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._serve, name="acm-jsbsim", daemon=True)
        self._thread.start()

    def call(self, op: str, *args):
        done = threading.Event()
        box = [None, None]
        self._q.put((op, args, done, box))
        done.wait()
        if box[1] is not None:
            raise box[1]
        return box[0]

    def _serve(self):
        game = Game()
        while True:
            op, args, done, box = self._q.get()
            try:
                box[0] = getattr(game, op)(*args)
            except BaseException as e:  # noqa: BLE001 - re-raised by the caller
                box[1] = e
            done.set()

    def close(self):
        self.call("close")  # frees the simulators; the thread stays, idle


class WorkerDied(Exception):
    """A worker process stopped answering (exited, was killed, or timed out); the
    pool restarts it and ends the episodes it held."""


PIN_ENV = "ACM_PIN_WORKERS"


def _pinned_cpu(index: int) -> set[int] | None:
    """With ``ACM_PIN_WORKERS=1`` in the environment, worker ``index`` runs on one
    CPU of this process's set, the first CPU left to the main process while
    there are more CPUs than workers can use (an experiment against the
    scheduler moving workers around; off by default)."""
    if os.environ.get(PIN_ENV) != "1" or not hasattr(os, "sched_getaffinity"):
        return None
    cpus = sorted(os.sched_getaffinity(0))
    return {cpus[(index + 1) % len(cpus)]}


class _Worker:
    """A worker process and its end of a socket pair."""

    def __init__(self, index: int):
        from multiprocessing.connection import Connection

        self.index = index
        ours, theirs = socket.socketpair()
        self.proc = subprocess.Popen(
            [sys.executable, os.path.abspath(__file__), "--worker", str(theirs.fileno())],
            pass_fds=(theirs.fileno(),),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,  # JSBSim's C++ chatter
            close_fds=True,
        )
        theirs.close()
        self.conn = Connection(ours.detach())
        self.pid = self.proc.pid
        cpus = _pinned_cpu(index)
        if cpus is not None:
            with contextlib.suppress(OSError):  # not allowed here: left unpinned
                os.sched_setaffinity(self.pid, cpus)
        self.busy_s = 0.0  # the worker's time on its last request

    def send(self, *msg) -> None:
        try:
            self.conn.send_bytes(pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL))
        except OSError as e:
            raise WorkerDied(str(e)) from e

    def recv(self, timeout: float):
        try:
            if not self.conn.poll(timeout):
                raise WorkerDied(f"no reply in {timeout:.0f} s")
            kind, result, self.busy_s = pickle.loads(self.conn.recv_bytes())
        except (EOFError, OSError) as e:
            raise WorkerDied(str(e) or type(e).__name__) from e
        if kind == "error":
            raise RuntimeError(f"jsbsim_bridge worker {self.index} failed:\n{result}")
        return result

    def stop(self, kill: bool = False) -> None:
        if not kill:
            with contextlib.suppress(WorkerDied):  # already gone: nothing to ask
                self.send("quit")
        with contextlib.suppress(OSError):
            self.conn.close()
        with contextlib.suppress(subprocess.TimeoutExpired):  # killed just below
            self.proc.wait(timeout=0 if kill else 5)
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


# -- the main-process pool --------------------------------------------------------------
class Site:
    """One call site of ``reset`` in a traced program (created at trace time). Its
    slots, one per env of the batch it sees, are allocated at its first run and
    reused by every later run; they are released when the site is garbage
    collected (its program was dropped)."""

    def __init__(self, bridge: Bridge):
        self.bridge = bridge
        self.ranges: dict[int, int] = {}  # batch size -> first slot
        self._finalizer = weakref.finalize(self, Bridge._release, weakref.ref(bridge), self.ranges)

    def slots(self, n: int) -> np.ndarray:
        if n not in self.ranges:
            self.ranges[n] = self.bridge._allocate(n)
        return self.ranges[n] + np.arange(n, dtype=np.int64)


class Bridge:
    """JSBSim pairs keyed by slot, spread over ``workers`` processes (0: this
    process). Thread-safe (one request at a time)."""

    def __init__(self, workers: int, timeout: float = 300.0):
        if workers < 0:
            raise ValueError(f"workers must be >= 0, got {workers}")
        self.n_workers = workers
        self.timeout = timeout
        self._lock = threading.Lock()
        self._next_slot = 0
        self._slot_ep: dict[int, int] = {}  # slot -> its current episode
        self._finished: set[int] = set()  # slots whose episode ended (plain steps)
        self._lost: dict[int, list] = {}  # slot -> [episode lost with a worker, reported]
        self._to_free: list[np.ndarray] = []
        self.events: list[str] = []  # worker deaths and restarts, in order
        # Profile of step calls (benchmarks/acm_bridge.py): calls, seconds in
        # step, and the summed busy time of the busiest worker of each call and
        # of the mean over its workers (their gap: load imbalance, stragglers).
        self.step_profile = {
            "calls": 0, "step_s": 0.0, "busiest_worker_s": 0.0, "mean_worker_s": 0.0
        }  # fmt: skip
        self._local = _LocalGame() if workers == 0 else None
        self._local_busy_s = 0.0
        self._batch: StepBatch | None = None
        self._closed = False
        self._workers = [_Worker(k) for k in range(workers)]
        try:
            for w in self._workers:
                w.send("ping")
            for w in self._workers:
                w.recv(self.timeout)
        except WorkerDied as e:
            self.close()
            raise RuntimeError(
                f"jsbsim_bridge: a worker process did not start ({e}); its error, if any, "
                f"is on stderr above (it runs {sys.executable} {os.path.abspath(__file__)})"
            ) from e

    # -- public ------------------------------------------------------------------
    def new_site(self) -> Site:
        return Site(self)

    def reset(self, site: Site, cfg, psi: np.ndarray):
        """Start one episode per row of ``psi`` ``[n, 15]`` on the site's slots.
        Returns ``(slots, episodes, obs)``."""
        psi = np.asarray(psi, np.float32)
        with self._lock:
            self._free_pending()
            slots = site.slots(len(psi))
            eps = np.array([self._slot_ep.get(int(s), -1) + 1 for s in slots], np.int32)
            obs = np.zeros((len(psi), 2, OBS_DIM), np.float32)
            groups = self._groups(slots)
            replies = self._call_all_retry(
                {k: ("reset", cfg, slots[idx], eps[idx], psi[idx]) for k, idx in groups.items()},
                "reset",
            )
            for k, idx in groups.items():
                obs[idx] = replies[k]
            for s, e in zip(slots, eps, strict=True):
                self._slot_ep[int(s)] = int(e)
                self._lost.pop(int(s), None)
            self._finished.difference_update(slots.tolist())
        return slots.astype(np.int32), eps, obs

    def step(self, cfg, slots, eps, ts, actions, psi, prev_obs, autoreset: bool) -> dict:
        """One agent step of every env (see :meth:`Game.step`); a dead worker's
        envs end as crashes of both aircraft (restarted from ``psi`` when
        ``autoreset``) and the worker is restarted. The batch goes to the workers
        through the shared :class:`StepBatch`."""
        slots = np.asarray(slots, np.int64)
        eps, ts = np.asarray(eps, np.int32), np.asarray(ts, np.int32)
        prev_obs = np.asarray(prev_obs, np.float32)
        n = len(slots)
        if len(np.unique(slots)) != n:
            raise RuntimeError(
                "acm: one env state is stepped several times in one call (an env state "
                "broadcast over a vmap axis); reset every env of the batch"
            )
        with self._lock:
            t_start = time.perf_counter()
            self._free_pending()
            todo = np.ones(n, bool)
            frozen, crash_rows = [], []
            for i in range(n) if self._lost else ():
                lost = self._lost.get(int(slots[i]))
                if lost is not None and lost[0] == eps[i]:
                    todo[i] = False
                    if lost[1] and not autoreset:  # already ended: frozen
                        frozen.append(i)
                    else:
                        crash_rows.append(i)
            batch = self._step_batch(n)
            a = batch.arrays
            a["in_slot"][:n], a["in_ep"][:n], a["in_t"][:n] = slots, eps, ts
            a["in_action"][:n], a["in_psi"][:n] = actions, psi
            owner = np.where(todo, slots % self.n_workers if self.n_workers else 0, -1)
            a["in_owner"][:n] = owner
            workers = np.flatnonzero(np.bincount(owner[todo], minlength=1)).tolist()
            replies, dead = self._call_all(
                {k: ("step_rows", batch.ref, cfg, n, autoreset, k) for k in workers}
            )
            answered = np.zeros(max(self.n_workers, 1) + 1, bool)  # [-1]: no worker
            answered[list(replies)] = True
            served = answered[owner]
            status = a["out_status"][:n]
            stale = np.flatnonzero(served & (status == _STALE))
            if len(stale):
                i = stale[0]
                raise RuntimeError(
                    f"acm: stale env state for slot {slots[i]} (episode {eps[i]}, step "
                    f"{ts[i]}): its simulator has moved on. A host simulator cannot "
                    "branch: step each env state once, in order."
                )
            out = {f: a["out_" + f][:n].copy() for f in STEP_FIELDS}
            if not served.all():
                for v in out.values():
                    v[~served] = 0
            for i in frozen:
                out["obs"][i] = out["term_obs"][i] = prev_obs[i]
                out["done"][i], out["winner"][i] = True, NO_WINNER
                out["ep"][i], out["t"][i] = eps[i], ts[i]
            for k in dead:
                crash_rows.extend(np.flatnonzero(owner == k).tolist())
            if crash_rows:
                rows = np.array(sorted(crash_rows))
                psi = np.asarray(psi, np.float32)
                self._crash(cfg, rows, slots, eps, ts, psi, prev_obs, autoreset, out)
            self._slot_ep.update(zip(slots.tolist(), out["ep"].tolist(), strict=True))
            if autoreset:
                self._finished.difference_update(slots.tolist())
            else:
                self._finished.update(slots[out["done"]].tolist())
                self._finished.difference_update(slots[~out["done"]].tolist())
            prof = self.step_profile
            prof["calls"] += 1
            prof["step_s"] += time.perf_counter() - t_start
            busy = (
                [self._local_busy_s]
                if self._local is not None
                else [self._workers[k].busy_s for k in replies]
            )
            prof["busiest_worker_s"] += max(busy, default=0.0)
            prof["mean_worker_s"] += sum(busy) / max(len(busy), 1)
        return out

    def raw_state(self, slot: int) -> np.ndarray:
        """Last raw state ``[2, NRAW]`` of ``slot``."""
        with self._lock:
            k = self._worker_of(slot)
            if self._local is not None:
                return self._local.call("raw_state", slot)
            self._workers[k].send("raw_state", int(slot))
            return self._workers[k].recv(self.timeout)

    def worker_pids(self) -> list[int]:
        return [w.pid for w in self._workers]

    def inject_fault(self, worker: int, after_steps: int) -> None:
        """Test hook: worker ``worker`` exits abruptly once it has advanced
        ``after_steps`` more envs (a crash in the middle of a request)."""
        with self._lock:
            self._workers[worker].send("fault", after_steps)
            self._workers[worker].recv(self.timeout)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for w in self._workers:
            w.stop()
        if self._local is not None:
            self._local.close()
        if self._batch is not None:
            self._batch.close()

    # -- internals -------------------------------------------------------------------
    def _step_batch(self, n: int) -> StepBatch:
        """The step batch, grown (doubled) to hold ``n`` envs."""
        if self._batch is None or self._batch.capacity < n:
            capacity = max(n, 2 * self._batch.capacity if self._batch else 0)
            if self._batch is not None:
                self._batch.close()
            self._batch = StepBatch(capacity, shared=self._local is None)
        return self._batch

    def _allocate(self, n: int) -> int:
        base = self._next_slot
        self._next_slot += n
        if self._next_slot >= 2**31:
            raise RuntimeError("acm: slot ids exhausted")
        return base

    @staticmethod
    def _release(bridge_ref, ranges):
        bridge = bridge_ref()
        if bridge is not None and not bridge._closed:
            for n, base in ranges.items():
                bridge._to_free.append(base + np.arange(n, dtype=np.int64))

    def _free_pending(self):
        while self._to_free:
            slots = self._to_free.pop()
            for s in slots:
                self._slot_ep.pop(int(s), None)
                self._lost.pop(int(s), None)
            self._finished.difference_update(slots.tolist())
            groups = self._groups(slots)
            self._call_all({k: ("free", slots[idx]) for k, idx in groups.items()}, "freeing slots")

    def _worker_of(self, slot) -> int:
        return int(slot) % self.n_workers if self.n_workers else 0

    def _groups(self, slots) -> dict[int, np.ndarray]:
        """The rows of ``slots`` each worker holds (resets and frees)."""
        if not self.n_workers:
            return {0: np.arange(len(slots))} if len(slots) else {}
        owner = np.asarray(slots, np.int64) % self.n_workers
        return {k: idx for k in range(self.n_workers) if len(idx := np.flatnonzero(owner == k))}

    def _call(self, k: int, op: str, *args):
        if self._local is not None:
            return self._local.call(op, *args)
        w = self._workers[k]
        w.send(op, *args)
        return w.recv(self.timeout)

    def _call_all(self, requests: dict, when: str = "a step"):
        """Send every worker its request, then collect: ``(replies, dead)``. The
        workers serve their parts at the same time; dead ones are restarted."""
        if self._local is not None:
            t0 = time.perf_counter()
            replies = {k: self._local.call(*req) for k, req in requests.items()}
            self._local_busy_s = time.perf_counter() - t0
            return replies, []
        sent, dead = [], []
        for k, req in requests.items():
            try:
                self._workers[k].send(*req)
                sent.append(k)
            except WorkerDied:
                dead.append(k)
        replies = {}
        for k in sent:
            try:
                replies[k] = self._workers[k].recv(self.timeout)
            except WorkerDied:
                dead.append(k)
        for k in dead:
            self._restart_worker(k, f"during {when}")
        return replies, dead

    def _call_all_retry(self, requests: dict, when: str) -> dict:
        """:meth:`_call_all` for requests that do not depend on a worker's state
        (reset): a dead worker is restarted and asked once more."""
        replies, dead = self._call_all(requests, when)
        for k in dead:
            replies[k] = self._call(k, *requests[k])
        return replies

    def _restart_worker(self, k: int, when: str) -> None:
        old = self._workers[k]
        code = old.proc.poll()
        old.stop(kill=True)
        lost = 0
        for s, e in self._slot_ep.items():
            if s % self.n_workers == k:
                ended = s in self._finished  # already over: stays finished, no crash
                self._lost[s] = [e, ended]
                lost += not ended
        new = _Worker(k)
        self._workers[k] = new
        new.send("ping")
        new.recv(self.timeout)
        msg = (
            f"jsbsim_bridge: worker {k} (pid {old.pid}) died {when} (exit code {code}); "
            f"restarted as pid {new.pid}; its {lost} running episode(s) end as crashes"
        )
        self.events.append(msg)
        print(msg, file=sys.stderr, flush=True)

    def _crash(self, cfg, rows, slots, eps, ts, psi, prev_obs, autoreset, out):
        """Episodes lost with a worker end as crashes of both aircraft."""
        max_steps, _, _, _ = cfg
        both = R_CRASH + R_OPP_CRASH
        for i in rows:
            out["obs"][i] = out["term_obs"][i] = prev_obs[i]
            out["reward"][i] = both
            out["winner"][i] = TIE
            out["done"][i] = True
            out["crashed"][i] = True
            out["ep"][i], out["t"][i] = eps[i], ts[i] + 1
            self._lost[int(slots[i])] = [int(eps[i]), True]
        if autoreset:
            groups = {k: rows[idx] for k, idx in self._groups(slots[rows]).items()}
            replies = self._call_all_retry(
                {
                    k: ("reset", cfg, slots[sel], eps[sel] + 1, psi[sel])
                    for k, sel in groups.items()
                },
                "reset",
            )
            for k, sel in groups.items():
                out["obs"][sel] = replies[k]
                out["ep"][sel], out["t"][sel] = eps[sel] + 1, 0
                for s in slots[sel]:
                    self._lost.pop(int(s), None)


_BRIDGES: dict[tuple, Bridge] = {}
_BRIDGES_LOCK = threading.Lock()


def get_bridge(workers: int | None = None, timeout: float = 300.0) -> Bridge:
    """The process-wide bridge with ``workers`` processes (None: one per core;
    0: in this process), started on first use."""
    w = (os.cpu_count() or 1) if workers is None else int(workers)
    key = (w, float(timeout))
    with _BRIDGES_LOCK:
        b = _BRIDGES.get(key)
        if b is None or b._closed:
            b = _BRIDGES[key] = Bridge(w, timeout)
        return b


def shutdown_all() -> None:
    """Stop every bridge's workers (also run at interpreter exit)."""
    with _BRIDGES_LOCK:
        for b in _BRIDGES.values():
            b.close()
        _BRIDGES.clear()


atexit.register(shutdown_all)


if __name__ == "__main__" and len(sys.argv) == 3 and sys.argv[1] == "--worker":
    _worker_main(int(sys.argv[2]))
