"""Run folders, their lock and atomic, checked checkpoints.

A run folder holds ``config.json`` (the resolved configuration), ``metrics.jsonl``
(one line per seed per epoch), ``checkpoint.msgpack`` (everything needed to resume
exactly: parameters, optimizer state, library counters, curriculum, keys,
counters), ``library/`` (the opponent library's checkpoints, see below) and, at
the end, ``agent.msgpack`` (the final actor parameters of every seed). Runs with
``snapshot_every`` also keep ``snapshots/step_<N>.msgpack``: every seed's actor
when the run passed ``N`` env steps per seed (interim evaluation). While a
process trains it, ``run.lock`` holds that process's id (see :class:`RunLock`).

Files are written to a temporary name in the same folder, flushed and fsync-ed,
then renamed over the old one (``os.replace`` is atomic on POSIX), so a run killed
mid-write keeps its last good checkpoint. A chunk commits in one order: its
metrics rows are appended (and fsync-ed), then the library file of the entries
the chunk added, then the checkpoint that records how many bytes of
``metrics.jsonl`` it covers and which library files it uses replaces the old one;
only then are library files no checkpoint uses (entries a full ring has
overwritten) deleted. Resuming cuts ``metrics.jsonl`` back to the bytes the
checkpoint covers and deletes the library files it does not name, so rows and
entries of a chunk whose checkpoint never landed are written again, once.

**The library on disk.** The library grows by one entry an epoch and may hold
hundreds, so a checkpoint does not carry it: each commit writes only the entries
added since the last one, every seed's, into a file of its own,
``library/<first>-<stop>-<hash>.msgpack`` (entries ``first .. stop - 1`` in the
order they were added; ``hash``: of its contents, so a file, once written, is
never replaced by different bytes). The checkpoint's head lists the files it
uses (name, first entry, count, checksum), so what a checkpoint writes stays
flat as the library grows; loading reads every listed file, checks it, and
rebuilds the ring. A library whose capacity holds every checkpoint of the run
grows when the budget is extended: a checkpoint of a smaller capacity loads into
the larger one (the empty slots hold the initial policy, as a new library's do;
arrays of a curriculum's state over library slots are padded with zeros).

Every file's head carries the run's :func:`~gemsjax.config.identity` (the
settings that make it that run: seeds, networks, library, game, method); a file
is compared with the run's configuration, and its arrays' shapes with the ones
the configuration makes, before it is used.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import fcntl
import hashlib
import json
import os
import socket
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np
from flax import serialization

from gemsjax.config import TrainConfig, identity, library_slots

FORMAT = 3
READABLE = (1, 2, 3)
"""Formats this version reads (format 1 files carry no identity nor metrics
coverage: they are checked by their arrays' shapes only; checkpoints of formats
1 and 2 carry the library in their body)."""
CONFIG = "config.json"
CHECKPOINT = "checkpoint.msgpack"
AGENT = "agent.msgpack"
METRICS = "metrics.jsonl"
SNAPSHOTS = "snapshots"
LIBRARY = "library"
"""The folder of the library's entry files."""
LOCK = "run.lock"
_TMP = ".tmp-"


class RunError(ValueError):
    """A folder that is not a usable run (missing, foreign, corrupt, in use)."""


# -- atomic files --------------------------------------------------------------------------


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}{_TMP}{os.getpid()}")


def _fsync_dir(folder: Path) -> None:
    try:  # make a rename or a new file durable
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:  # some filesystems cannot fsync a directory; the rename stands
        return


def atomic_write(path: Path, data: bytes) -> None:
    """``path`` holds ``data`` or, if this fails at any point, what it held before;
    the temporary file is removed either way."""
    path = Path(path)
    tmp = _tmp_name(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
    _fsync_dir(path.parent)


def temporaries(run_dir: Path) -> list[Path]:
    """The temporary files that writers killed mid-write left in the run folder."""
    run_dir = Path(run_dir)
    folders = (run_dir, run_dir / SNAPSHOTS, run_dir / LIBRARY)
    return [p for f in folders if f.is_dir() for p in f.glob(f".*{_TMP}*")]


def remove_temporaries(run_dir: Path) -> list[Path]:
    """Delete :func:`temporaries` (call only while holding the folder's lock:
    nobody else writes then)."""
    gone = []
    for p in temporaries(run_dir):
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
            gone.append(p)
    return gone


# -- the lock --------------------------------------------------------------------------------


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


class RunLock:
    """``run.lock``: one process trains a run folder at a time.

    The file holds the owner's process id and host. The lock itself is an
    ``flock`` on the file, which the kernel drops when the process ends however
    it ends, so a lock left by a killed process is stale and taken over at once
    (its pid is reported). On filesystems without ``flock`` the pid decides: a
    lock whose pid runs on this host is held, any other is taken over."""

    def __init__(self, path: Path, fd: int, stale: str | None):
        self.path, self._fd, self.stale = path, fd, stale

    @staticmethod
    def read(path: Path) -> dict[str, Any]:
        try:
            info = json.loads(Path(path).read_text() or "{}")
            return info if isinstance(info, dict) else {}
        except (OSError, ValueError):
            return {}

    @classmethod
    def acquire(cls, run_dir: Path) -> RunLock:
        path = Path(run_dir) / LOCK
        for _ in range(10):
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as e:
                raise RunError(f"{run_dir}: cannot create {LOCK} ({e.strerror})") from None
            try:
                lock = cls._take(path, fd, run_dir)
            except BaseException:
                os.close(fd)
                raise
            if lock is not None:
                return lock
            os.close(fd)  # the file was replaced while we locked it: try the new one
        raise RunError(f"{run_dir}: could not lock {LOCK}")

    @classmethod
    def _take(cls, path: Path, fd: int, run_dir: Path) -> RunLock | None:
        old = cls.read(path)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            for _ in range(20):  # the holder may be writing its pid this moment
                if old.get("pid") is not None:
                    break
                time.sleep(0.05)
                old = cls.read(path)
            raise RunError(cls._held_message(run_dir, old)) from None
        except OSError as e:
            if e.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
                raise
            # No flock here: the recorded process decides.
            pid = old.get("pid")
            if (
                isinstance(pid, int)
                and pid != os.getpid()
                and old.get("host") == socket.gethostname()
                and _pid_alive(pid)
            ):
                raise RunError(cls._held_message(run_dir, old)) from None
        try:
            if os.stat(path).st_ino != os.fstat(fd).st_ino:
                return None
        except FileNotFoundError:
            return None
        old = cls.read(path)  # what the last holder left, read under the lock
        stale = None
        if old.get("pid") not in (None, os.getpid()):
            stale = f"process {old.get('pid')} on {old.get('host', '?')}"
        mine = json.dumps({"pid": os.getpid(), "host": socket.gethostname()}).encode()
        os.ftruncate(fd, 0)
        os.pwrite(fd, mine, 0)
        os.fsync(fd)
        return cls(path, fd, stale)

    @staticmethod
    def _held_message(run_dir: Path, info: dict[str, Any]) -> str:
        who = f"process {info.get('pid', '?')}"
        if info.get("host") and info.get("host") != socket.gethostname():
            who += f" on {info['host']}"
        return (
            f"{run_dir} is in use: {who} is training it ({Path(run_dir) / LOCK}); "
            "wait for it to finish or stop it first"
        )

    def release(self) -> None:
        if self._fd is None:
            return
        with contextlib.suppress(OSError):
            self.path.unlink()  # before unlocking: a waiter then locks a new file
        os.close(self._fd)
        self._fd = None


# -- packed files ----------------------------------------------------------------------------


def _pack(kind: str, config: TrainConfig, payload: Any, **extra) -> bytes:
    return _pack_head(kind, config, payload, **extra)[1]


def _pack_head(kind: str, config: TrainConfig, payload: Any, **extra) -> tuple[dict, bytes]:
    body = serialization.msgpack_serialize(serialization.to_state_dict(payload))
    ident = json.dumps(identity(config), sort_keys=True)
    head = {
        "format": FORMAT,
        "kind": kind,
        "env": config.env,
        "algo": config.algo,
        "num_seeds": config.num_seeds,
        "learner": config.learner,
        "hidden": list(config.hidden),
        "library_capacity": config.library_capacity,
        "config": ident,
        "fingerprint": hashlib.sha256(ident.encode()).hexdigest()[:16],
        "sha256": hashlib.sha256(body).hexdigest(),
        **extra,
    }
    return head, serialization.msgpack_serialize({"head": head, "body": body})


def _describe(field: str, file_value: Any, config_value: Any, kind: str) -> str:
    if field == "num_seeds":
        return f"{kind} has {file_value} seeds, {CONFIG} {config_value}"
    if field in ("ppo.hidden", "sac.hidden"):
        return f"{kind} has hidden layers {file_value}, {CONFIG} {config_value}"
    if field == "library_capacity":
        return f"{kind} has a library of {file_value} slots, {CONFIG} {config_value}"
    return f"{kind} has {field}={file_value!r}, {CONFIG} {config_value!r}"


def _compare_identity(path: Path, kind: str, head: dict, config: TrainConfig) -> None:
    if "config" not in head:  # format 1: shapes are checked later
        return
    try:
        theirs = json.loads(head["config"])
    except (TypeError, ValueError):
        raise RunError(f"{path}: corrupt {kind} file (unreadable head)") from None
    ours = identity(config)
    if isinstance(theirs.get("algo_options"), list) and isinstance(ours.get("algo_options"), list):
        theirs["algo_options"] = _options_as_saved(theirs["algo_options"], ours["algo_options"])
    diff = [
        _describe(k, theirs[k], ours[k], kind)
        for k in sorted(set(theirs) & set(ours))
        if theirs[k] != ours[k] and not (k == "library_capacity" and _grown(theirs[k], config))
    ]
    if diff:
        raise RunError(f"{path}: {'; '.join(diff)} (a file of another run?)")


def _options_as_saved(theirs: list, ours: list) -> list:
    """A file's method options with the ones it does not name (options added to
    the method since it was saved, whose defaults keep the behaviour it ran
    with) taken from ``ours``, in ``ours``'s order; what the file names is kept
    as saved. As with the run's own settings, only what both name is compared."""
    named = dict(item.split("=", 1) for item in theirs if "=" in item)
    filled = []
    for item in ours:
        key = item.split("=", 1)[0]
        filled.append(f"{key}={named.pop(key)}" if key in named else item)
    return filled + [f"{k}={v}" for k, v in named.items()]


def _grown(file_capacity: Any, config: TrainConfig) -> bool:
    """Whether a file of a library of ``file_capacity`` slots is one of this run
    before its budget was extended: the run's library holds every checkpoint and
    the file's held fewer."""
    cap = config.library_capacity
    if not (isinstance(file_capacity, int) and isinstance(cap, int)):
        return False
    return file_capacity < cap == library_slots(config)


def _read(path: Path, kind: str, config: TrainConfig | None) -> tuple[dict, bytes]:
    """The checked head and the raw body of a packed file."""
    try:
        outer = serialization.msgpack_restore(Path(path).read_bytes())
        head, body = outer["head"], outer["body"]
    except FileNotFoundError:
        raise RunError(f"{path}: no {kind} file here") from None
    except Exception as e:  # msgpack raises assorted errors on damaged bytes
        raise RunError(f"{path}: corrupt {kind} file ({type(e).__name__}: {e})") from None
    if not isinstance(head, dict) or head.get("format") not in READABLE or head.get("kind") != kind:
        raise RunError(f"{path}: not a gemsjax {kind} file (head {head})")
    if hashlib.sha256(body).hexdigest() != head.get("sha256"):
        raise RunError(f"{path}: corrupt {kind} file (checksum mismatch)")
    if config is not None:
        if (head["env"], head["algo"]) != (config.env, config.algo):
            raise RunError(
                f"{path}: belongs to a {head['env']}/{head['algo']} run, "
                f"not {config.env}/{config.algo}"
            )
        _compare_identity(path, kind, head, config)
    return head, body


def _shape(x) -> tuple[int, ...]:
    shape = getattr(x, "shape", None)
    return tuple(shape) if shape is not None else np.shape(x)


def _mismatches(want, got, path=()) -> list[tuple[tuple[str, ...], Any, Any]]:
    """(path, shape in the file, shape wanted) of every leaf that differs; a missing
    or extra key has the shape None on the side that lacks it."""
    if isinstance(want, dict):
        if not isinstance(got, dict):
            return [(path, "a leaf", "a subtree")]
        out = []
        for k in sorted(set(want) | set(got), key=str):
            if k not in got:
                out.append((path + (str(k),), None, "present"))
            elif k not in want:
                out.append((path + (str(k),), "present", None))
            else:
                out += _mismatches(want[k], got[k], path + (str(k),))
        return out
    if isinstance(got, dict):
        return [(path, "a subtree", "a leaf")]
    a, b = _shape(got), _shape(want)
    return [] if a == b else [(path, a, b)]


def check_shapes(where: Path, kind: str, template: Any, restored: Any) -> None:
    """A RunError naming the first way ``restored`` (a state dict read from a file)
    differs from ``template``'s structure and shapes (arrays stacked over seeds)."""
    bad = _mismatches(serialization.to_state_dict(template), restored)
    if not bad:
        return
    shapes = [(a, b) for _, a, b in bad if isinstance(a, tuple) and isinstance(b, tuple)]
    if len(shapes) == len(bad) and all(len(a) == len(b) >= 1 and a[1:] == b[1:] for a, b in shapes):
        raise RunError(f"{where}: {kind} has {shapes[0][0][0]} seeds, {CONFIG} {shapes[0][1][0]}")
    for path, a, b in bad:
        if len(path) >= 2 and path[-1] == "kernel" and path[-2].startswith("Dense_"):
            owner = "critic" if "critic" in path else "library" if "library" in path else "actor"
            if a[-1] != b[-1]:
                raise RunError(
                    f"{where}: {owner} layer {path[-2]} is {a[-1]} wide in the file, "
                    f"{b[-1]} in the config"
                )
            raise RunError(
                f"{where}: {owner} layer {path[-2]} takes {a[-2]} inputs in the file, "
                f"{b[-2]} in the config"
            )
    path, a, b = bad[0]
    name = "/".join(path) or "(root)"
    if a is None or b is None:
        side = "lacks" if a is None else "has an extra"
        raise RunError(f"{where}: {kind} {side} {name} (another method or network?)")
    raise RunError(f"{where}: {kind} entry {name} is {a} in the file, {b} for the config")


def _restore(path: Path, kind: str, body: bytes, template: Any, sub=()):
    try:
        restored = serialization.msgpack_restore(body)
        for key in sub:
            restored = restored[key]
    except (KeyError, TypeError):
        raise RunError(f"{path}: {kind} has no {'/'.join(sub)}") from None
    except Exception as e:
        raise RunError(f"{path}: corrupt {kind} file ({type(e).__name__}: {e})") from None
    if template is None:
        return restored
    check_shapes(path, kind, template, restored)
    try:
        return serialization.from_state_dict(template, restored)
    except Exception as e:
        raise RunError(f"{path}: {kind} does not match this configuration ({e})") from None


def _unpack(path: Path, kind: str, template: Any, config: TrainConfig | None):
    _, body = _read(path, kind, config)
    return _restore(path, kind, body, template)


# -- the library's entry files -------------------------------------------------------------


def _uniform(x, what: str) -> int:
    """The one value every seed has for a library counter."""
    values = np.unique(np.asarray(x))
    if values.size != 1:
        raise ValueError(f"the seeds' libraries differ in {what} ({values.tolist()})")
    return int(values[0])


def _library(state_dict: dict) -> dict:
    lib = state_dict.get("library") if isinstance(state_dict, dict) else None
    if not isinstance(lib, dict) or not {"params", "added", "size"} <= set(lib):
        raise ValueError("the training state has no library (params, size, added)")
    return lib


def _capacity(params) -> int:
    return _shape(jax.tree_util.tree_leaves(params)[0])[1]  # [seeds, capacity, ...]


def _take_entries(params, first: int, stop: int, capacity: int):
    """NumPy copies of the entries added ``first .. stop - 1`` (every seed's), from
    their ring slots; device arrays are cut on the device, so only what is
    written travels."""
    if first // capacity == (stop - 1) // capacity:  # one run of slots
        a = first % capacity
        cut = slice(a, a + stop - first)
    else:
        cut = np.arange(first, stop) % capacity
    return jax.tree_util.tree_map(lambda buf: np.array(buf[:, cut]), params)


def _host_copy(x):
    # A copy, not a view: np.asarray of a CPU array shares its buffer, which the
    # next chunk could then not donate (XLA would copy the whole state instead).
    return np.array(x) if isinstance(x, (jax.Array, np.ndarray)) else x


@dataclasses.dataclass(frozen=True)
class Staged:
    """A training state as a checkpoint writes it, copied to the host: everything
    but the library's parameters, and the library entries added since the
    checkpoint it follows. Taking one is quick (a device-to-host copy of what is
    written); writing it (:func:`save_checkpoint`) can then run while the device
    goes on, since nothing in it aliases the device's arrays."""

    rest: dict
    """The state dict, the library's ``params`` left out."""
    entries: Any
    """The entries ``first .. added - 1`` (every seed's), or None when none is new."""
    first: int
    """The first entry ``entries`` holds."""
    added: int
    """Checkpoints the library has taken in all."""
    size: int
    """Entries the library holds now (the ring keeps the last ``size``)."""
    capacity: int
    """The library's slots."""
    epoch: int
    """Epochs trained."""


def stage(state: Any, base: dict | None = None) -> Staged:
    """The host copy :func:`save_checkpoint` writes for ``state`` (NumPy or fully
    addressable device arrays) after the checkpoint whose head is ``base`` (None:
    every entry the library holds)."""
    sd = serialization.to_state_dict(state)
    lib = _library(sd)
    added, size = _uniform(lib["added"], "added"), _uniform(lib["size"], "size")
    live = added - size  # the first entry the ring still holds
    old = (base or {}).get("library")
    if isinstance(old, dict) and int(old["added"]) > added:
        raise ValueError(
            f"save_checkpoint: the state's library has {added} checkpoints, fewer than the "
            f"{old['added']} of the checkpoint it follows"
        )
    first = max(int(old["added"]), live) if isinstance(old, dict) else live
    capacity = _capacity(lib["params"])
    entries = _take_entries(lib["params"], first, added, capacity) if first < added else None
    rest = jax.tree_util.tree_map(_host_copy, dict(sd, library=dict(lib, params={})))
    return Staged(rest, entries, first, added, size, capacity, _epoch_of(state))


def _write_entries(run_dir: Path, config: TrainConfig, entries, first: int, stop: int) -> list:
    """Write the entries ``first .. stop - 1`` (``entries``, as :func:`stage` takes
    them); their record in a checkpoint's head: ``[name, first, count, sha256]``."""
    head, data = _pack_head("library", config, {"params": entries}, first=first, count=stop - first)
    folder = Path(run_dir) / LIBRARY
    if not folder.is_dir():
        folder.mkdir(exist_ok=True)
        _fsync_dir(folder.parent)
    # Named by its contents too: a name, once written, never holds other bytes.
    name = f"{first:08d}-{stop:08d}-{head['sha256'][:16]}.msgpack"
    atomic_write(folder / name, data)
    return [name, first, stop - first, head["sha256"]]


def _library_files(head: dict | None) -> list:
    index = (head or {}).get("library")
    return list(index["files"]) if isinstance(index, dict) else []


def remove_unreferenced(run_dir: Path, head: dict | None) -> list[Path]:
    """Delete the library files the checkpoint of ``head`` does not use (what a
    commit killed before its checkpoint landed, or a full ring overwrote, left);
    call only while holding the folder's lock."""
    folder = Path(run_dir) / LIBRARY
    keep = {f[0] for f in _library_files(head)}
    gone = []
    for p in sorted(folder.glob("*.msgpack")) if folder.is_dir() else ():
        if p.name not in keep:
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
                gone.append(p)
    return gone


def _grow(restored, want, old: int, new: int, fill_first: bool):
    """``restored`` with every leaf that is ``old`` long where ``want`` is ``new``
    long on an axis padded to ``new``: with zeros (empty slots), or with copies of
    slot 0 along axis 1 (``fill_first``: a library's params, whose empty slots
    hold the initial policy)."""
    if isinstance(restored, dict):
        if not isinstance(want, dict):
            return restored
        return {
            k: _grow(v, want[k], old, new, fill_first) if k in want else v
            for k, v in restored.items()
        }
    have, need = _shape(restored), _shape(want)
    if (
        have == need
        or len(have) != len(need)
        or any(a != b and (a, b) != (old, new) for a, b in zip(have, need, strict=True))
    ):
        return restored  # not a slot axis: the shape check names it
    x = np.asarray(restored)
    if fill_first:
        pad = np.repeat(x[:, :1], new - old, axis=1)
        return np.concatenate([x, pad], axis=1)
    return np.pad(x, [(0, b - a) for a, b in zip(have, need, strict=True)])


def _load_library(run_dir: Path, config: TrainConfig, head: dict, want) -> Any:
    """The library params of the checkpoint of ``head``, read from its entry files
    and laid out in ``want``'s ring (a template's params, ``[seeds, capacity, ...]``)."""
    index = head["library"]
    added, size, cap = int(index["added"]), int(index["size"]), int(index["capacity"])
    target = _capacity(want)
    where = Path(run_dir) / CHECKPOINT
    if target != cap and added > cap:
        raise RunError(
            f"{where}: its library ring of {cap} slots has wrapped ({added} checkpoints): "
            f"it cannot grow to {target} slots"
        )
    live = added - size
    files = sorted(index["files"], key=lambda f: f[1])
    reach = files[0][1] if files else live
    for _, first, count, _ in files:
        if first != reach:
            break
        reach = first + count
    if not files or files[0][1] > live or reach != added:
        raise RunError(
            f"{where}: its library files do not hold checkpoints {live}..{added - 1} "
            f"(files {[f[0] for f in files]})"
        )
    out = None
    for name, first, count, sha in files:
        path = Path(run_dir) / LIBRARY / name
        file_head, body = _read(path, "library", config)
        if file_head.get("sha256") != sha or (file_head.get("first"), file_head.get("count")) != (
            first,
            count,
        ):
            raise RunError(f"{path}: not the library file the checkpoint wrote (replaced?)")
        part = jax.tree_util.tree_map(
            lambda t, n=count: jax.ShapeDtypeStruct((t.shape[0], n) + tuple(t.shape[2:]), t.dtype),
            want,
        )
        entries = _restore(path, "library file", body, None, ("params",))
        check_shapes(path, "library file", part, entries)
        skip = max(0, live - first)  # entries a full ring has overwritten since
        slots = np.arange(first + skip, first + count) % cap
        if out is None:
            seeds = _shape(jax.tree_util.tree_leaves(entries)[0])[0]
            out = jax.tree_util.tree_map(
                lambda t, e: np.empty((seeds, target) + tuple(t.shape[2:]), np.asarray(e).dtype),
                want,
                entries,
            )

        def put(buf, e, slots=slots, skip=skip):
            buf[:, slots] = np.asarray(e)[:, skip:]
            return buf

        out = jax.tree_util.tree_map(put, out, entries)
    if size < target:  # empty slots hold the initial policy (entry 0), as init_library's do
        out = jax.tree_util.tree_map(lambda b: _fill_empty(b, size), out)
    return serialization.to_state_dict(out)


def _fill_empty(buf: np.ndarray, size: int) -> np.ndarray:
    buf[:, size:] = buf[:, :1]
    return buf


# -- checkpoints and metrics ---------------------------------------------------------------


def _epoch_of(state: Any) -> int:
    return int(np.asarray(state.epoch).reshape(-1)[0])


def save_checkpoint(
    run_dir: Path,
    config: TrainConfig,
    state: Any,
    metrics_bytes: int = 0,
    base: dict | None = None,
) -> dict:
    """The training state (NumPy or fully addressable device arrays, or its
    :func:`stage` copy taken after ``base``), recording that it covers the first
    ``metrics_bytes`` bytes of ``metrics.jsonl``; returns the head written.
    ``base``: the head of the checkpoint it follows (what this returned last
    time, or :func:`checkpoint_head`): only the library entries added since are
    written, the library files ``base`` uses are used again, and those no longer
    needed deleted once this checkpoint stands. None: every entry the library
    holds is written."""
    run_dir = Path(run_dir)
    st = state if isinstance(state, Staged) else stage(state, base)
    live = st.added - st.size
    files = [f for f in _library_files(base) if f[1] + f[2] > live]
    if st.entries is not None:
        files.append(_write_entries(run_dir, config, st.entries, st.first, st.added))
    index = {"added": st.added, "size": st.size, "capacity": st.capacity, "files": files}
    head, data = _pack_head(
        "checkpoint",
        config,
        st.rest,
        epoch=st.epoch,
        metrics_bytes=int(metrics_bytes),
        library=index,
    )
    atomic_write(run_dir / CHECKPOINT, data)
    used = {f[0] for f in files}
    for name, *_ in _library_files(base):
        if name not in used:  # overwritten in the ring; the new checkpoint stands
            with contextlib.suppress(OSError):
                (run_dir / LIBRARY / name).unlink()
    return head


def checkpoint_head(run_dir: Path, config: TrainConfig) -> dict | None:
    """The checked head of the run's checkpoint (``epoch``, ``metrics_bytes``, the
    ``library`` files, ...); None when there is none."""
    path = Path(run_dir) / CHECKPOINT
    if not path.exists():
        return None
    head, body = _read(path, "checkpoint", config)
    if "epoch" not in head:  # format 1: the counter is in the body
        epoch = _restore(path, "checkpoint", body, None, ("epoch",))
        head = dict(head, epoch=int(np.asarray(epoch).reshape(-1)[0]))
    return head


def load_checkpoint(run_dir: Path, config: TrainConfig, template: Any):
    """The training state, into ``template`` (arrays or ``jax.ShapeDtypeStruct``s of
    the state's structure), its shapes checked against it; the library is read
    from its entry files."""
    run_dir = Path(run_dir)
    path = run_dir / CHECKPOINT
    head, body = _read(path, "checkpoint", config)
    restored = _restore(path, "checkpoint", body, None)
    want = serialization.to_state_dict(template)
    restored = _with_curriculum_added(restored, want)
    old, new = head.get("library_capacity"), config.library_capacity
    grow = isinstance(old, int) and isinstance(new, int) and old < new
    if "library" in head:
        if not isinstance(restored, dict) or not isinstance(restored.get("library"), dict):
            raise RunError(f"{path}: checkpoint lacks library (another method or network?)")
        if grow:
            restored = _grow(restored, want, old, new, fill_first=False)
        # The rest first, so that a file of another shape is named as a checkpoint.
        check_shapes(path, "checkpoint", _without_library(want), _without_library(restored))
        params = _load_library(run_dir, config, head, _library(want)["params"])
        restored = dict(restored, library=dict(restored["library"], params=params))
    elif grow and isinstance(restored, dict) and isinstance(restored.get("library"), dict):
        lib = restored["library"]
        params = _grow(lib["params"], _library(want)["params"], old, new, fill_first=True)
        restored = _grow(dict(restored, library=dict(lib, params={})), want, old, new, False)
        restored["library"]["params"] = params
    check_shapes(path, "checkpoint", template, restored)
    try:
        return serialization.from_state_dict(template, restored)
    except Exception as e:
        raise RunError(f"{path}: checkpoint does not match this configuration ({e})") from None


def _with_curriculum_added(restored, want):
    """A PSRO or level-replay state saved before it counted the checkpoints it
    has seen (``added``): at every save that count was the library's, as those
    states were brought up to date with each checkpoint, so the library's fills it."""
    cur, lib = (
        restored.get(k) if isinstance(restored, dict) else None for k in ("curriculum", "library")
    )
    wanted = want.get("curriculum") if isinstance(want, dict) else None
    if not (isinstance(cur, dict) and isinstance(lib, dict) and isinstance(wanted, dict)):
        return restored
    if "added" in wanted and "added" not in cur and "added" in lib:
        return dict(restored, curriculum=dict(cur, added=lib["added"]))
    return restored


def _without_library(sd):
    if not isinstance(sd, dict) or not isinstance(sd.get("library"), dict):
        return sd
    return dict(sd, library=dict(sd["library"], params={}))


def load_checkpoint_part(run_dir: Path, config: TrainConfig, path: tuple[str, ...], template):
    """One subtree of a checkpoint (e.g. ``("params", "actor")``: every seed's ego
    actor), restored into ``template`` without building the whole training state
    (the library's params are not in the checkpoint: :func:`load_checkpoint`)."""
    file = Path(run_dir) / CHECKPOINT
    _, body = _read(file, "checkpoint", config)
    return _restore(file, "checkpoint", body, template, tuple(path))


def truncate_metrics(run_dir: Path, covered: int) -> int:
    """Cut ``metrics.jsonl`` back to the ``covered`` bytes the checkpoint records;
    returns how many bytes were dropped (rows of a chunk that was not committed)."""
    path = Path(run_dir) / METRICS
    size = path.stat().st_size if path.exists() else 0
    if size < covered:
        raise RunError(
            f"{path} has {size} bytes, fewer than the {covered} the checkpoint covers: "
            "it was cut or replaced outside the trainer; restore it to resume"
        )
    if size > covered:
        with open(path, "r+b") as f:
            f.truncate(covered)
            f.flush()
            os.fsync(f.fileno())
    return size - covered


def commit_chunk(
    run_dir: Path, config: TrainConfig, state: Any, rows: bytes, base: dict | None
) -> dict:
    """Make a chunk durable: append its metrics ``rows`` to the bytes of
    ``metrics.jsonl`` that ``base`` (the head of the checkpoint in place, as
    :func:`save_checkpoint` returns it) covers, write the library entries the
    chunk added, then the checkpoint that covers them. Returns the new head. On
    failure the metrics file is cut back (a kill instead leaves that to the next
    resume) and the error raised; the old checkpoint stands."""
    path = Path(run_dir) / METRICS
    covered = int((base or {}).get("metrics_bytes") or 0)
    try:
        with open(path, "ab") as f:
            f.write(rows)
            f.flush()
            os.fsync(f.fileno())
        if covered == 0:
            _fsync_dir(path.parent)
        return save_checkpoint(run_dir, config, state, covered + len(rows), base)
    except Exception:  # a kill cannot clean up: resuming does (truncate_metrics)
        with contextlib.suppress(OSError), open(path, "r+b") as f:
            f.truncate(covered)
        raise


# -- agents, config, snapshots -------------------------------------------------------------


def save_agent(run_dir: Path, config: TrainConfig, actor_params: Any, epoch: int | None = None):
    extra = {} if epoch is None else {"epoch": int(epoch)}
    atomic_write(Path(run_dir) / AGENT, _pack("agent", config, actor_params, **extra))


def agent_epoch(run_dir: Path, config: TrainConfig) -> int | None:
    """The epoch the run's agent file was written at (None: no usable agent file)."""
    path = Path(run_dir) / AGENT
    if not path.is_file():
        return None
    try:
        return _read(path, "agent", config)[0].get("epoch")
    except RunError:
        return None


def load_agent_params(run_dir: Path, config: TrainConfig, template: Any):
    return _unpack(Path(run_dir) / AGENT, "agent", template, config)


def save_config(run_dir: Path, config: TrainConfig) -> None:
    atomic_write(Path(run_dir) / CONFIG, config.to_json().encode())


def load_config(run_dir: Path) -> TrainConfig:
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunError(f"{run_dir}: no such run folder")
    path = run_dir / CONFIG
    if not path.is_file():
        raise RunError(f"{run_dir}: not a gemsjax run (no {CONFIG})")
    try:
        return TrainConfig.from_dict(json.loads(path.read_text()))
    except (json.JSONDecodeError, TypeError, ValueError) as e:
        raise RunError(f"{path}: corrupt or foreign run configuration ({e})") from None


def snapshot_path(run_dir: Path, mark: int) -> Path:
    return Path(run_dir) / SNAPSHOTS / f"step_{int(mark):010d}.msgpack"


def save_snapshot(
    run_dir: Path, config: TrainConfig, mark: int, env_steps: int, actor_params: Any
) -> Path:
    """Every seed's actor at the interim mark ``mark`` (reached at ``env_steps``)."""
    path = snapshot_path(run_dir, mark)
    path.parent.mkdir(exist_ok=True)
    payload = {"params": actor_params, "env_steps": int(env_steps)}
    atomic_write(path, _pack("snapshot", config, payload))
    return path


def list_snapshots(run_dir: Path) -> list[int]:
    """The interim marks (env steps per seed) a run has snapshots for, sorted."""
    folder = Path(run_dir) / SNAPSHOTS
    marks = []
    for p in folder.glob("step_*.msgpack") if folder.is_dir() else ():
        try:
            marks.append(int(p.stem.split("_", 1)[1]))
        except ValueError:
            continue  # not ours
    return sorted(marks)


def load_snapshot(run_dir: Path, config: TrainConfig, mark: int, template: Any):
    """``(actor_params, env_steps)`` of the snapshot at ``mark``."""
    out = _unpack(
        snapshot_path(run_dir, mark),
        "snapshot",
        {"params": template, "env_steps": 0},
        config,
    )
    return out["params"], int(out["env_steps"])
