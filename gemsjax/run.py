"""The host loop around the compiled trainer: run folder and its lock, progress,
metrics, checkpoints, resume, NaN guard, watchdog. Thin on purpose: all the work
is in :func:`gemsjax.trainer.make_chunk`."""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import faulthandler
import functools
import json
import os
import secrets
import sys
import threading
import time
from collections.abc import Callable, Collection
from pathlib import Path

import jax
import numpy as np

from gemsjax import checkpoint as ckpt
from gemsjax import parallel, trainer
from gemsjax.config import (
    RESUME_OVERRIDES,
    TrainConfig,
    epoch_layout,
    field_paths,
    flag_name,
    get_field,
    library_overwrites,
    library_slots,
    replace_field,
    resolve,
)
from gemsjax.evaluation.train_logs import TrainLogs, check_available, compile_notice

WATCHDOG_ENV = "GEMSJAX_WATCHDOG_S"
"""Seconds one compiled call (init, compile, chunk) may take at least before the
watchdog stops the run, if the process is idle then (the bound is this or 20
times the longest call so far, whichever is larger); 0 turns it off."""
WATCHDOG_DEFAULT_S = 600.0
WATCHDOG_BUSY = 0.25
"""Share of one core of CPU time the process must use while a call is past its
bound for the watchdog to take it for work, not a wedge."""
WATCHDOG_EXIT = 75
"""Exit code of a run the watchdog stopped (EX_TEMPFAIL: try again, with --resume)."""


class TrainingDiverged(RuntimeError):
    """A loss became NaN or infinite; the last good checkpoint is kept."""


class SaveFailed(RuntimeError):
    """Writing the run folder failed (a full disk, say); the last good checkpoint
    is kept."""


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C; the message says which checkpoint is kept and how to go on."""


@dataclasses.dataclass(frozen=True)
class Plan:
    """What :func:`train` will do, decided before anything compiles."""

    config: TrainConfig
    """The resolved configuration (``out`` None: a new folder of a fresh name)."""
    run_dir: Path | None
    """The run folder; None until a new run's folder of a fresh name is made."""
    resuming: bool
    """Continuing a folder (from its checkpoint, or from the start when it has none)."""
    head: dict | None = None
    """The head of the checkpoint resumed from (None: start at epoch 0)."""
    finished: bool = False
    """Trained to its budget and its agent written: nothing to do."""
    config_changed: bool = False
    """The resume overrides change config.json."""

    @property
    def epoch(self) -> int:
        return int(self.head["epoch"]) if self.head else 0


# -- checking a run before it starts -------------------------------------------------------


def given_fields(config: TrainConfig) -> set[str]:
    """The settings of ``config`` that differ from the defaults (what a caller of
    :func:`train` that does not say which it gave is taken to have given)."""
    default = TrainConfig()
    return {p for p in field_paths() if get_field(config, p) != get_field(default, p)}


def _same(a, b) -> bool:
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def _cannot_change(path: str, run: TrainConfig) -> str:
    value = get_field(run, path)
    now = f"the run is {value}" if path in ("env", "algo") else f"the run has {value!r}"
    allowed = ", ".join(flag_name(p) for p in RESUME_OVERRIDES)
    return f"{flag_name(path)} cannot change on resume; {now} (--resume takes only {allowed})"


def _prepare_resume(config: TrainConfig, given: Collection[str] | None) -> Plan:
    run_dir = Path(config.resume)
    stored = ckpt.load_config(run_dir)
    run = resolve(stored)
    given = given_fields(config) if given is None else set(given)
    if config.out is not None and os.path.realpath(config.out) != os.path.realpath(run_dir):
        raise ckpt.RunError(f"--out cannot be given with --resume; the run stays in {run_dir}")
    cfg = run
    for path in sorted(given - {"resume", "out"}):
        value = get_field(config, path)
        if path in RESUME_OVERRIDES:
            cfg = replace_field(cfg, path, value)
            continue
        if _same(get_field(run, path), value):
            continue
        try:  # a value that resolves to the run's own (e.g. a method option spelt out)
            same = resolve(replace_field(stored, path, value)) == run
        except ValueError:
            same = False
        if not same:
            raise ckpt.RunError(_cannot_change(path, run))
    if run.library_capacity == library_slots(run):
        # A library of every checkpoint goes on holding every checkpoint of an
        # extended budget (the checkpoint's smaller ring loads into the new one).
        grown = max(run.library_capacity, library_slots(cfg))
        cfg = dataclasses.replace(cfg, library_capacity=grown)
    cfg = resolve(dataclasses.replace(cfg, resume=str(run_dir), out=str(run_dir)))
    head = ckpt.checkpoint_head(run_dir, cfg)
    done = int(head["epoch"]) if head else 0
    if done > cfg.num_epochs:
        trained = done * cfg.steps_per_epoch
        if "steps" in given:
            raise ckpt.RunError(
                f"--steps {cfg.steps:,} is less than this run has trained: {done} epochs, "
                f"{trained:,} env steps per seed; give at least that"
            )
        raise ckpt.RunError(
            f"{run_dir}: its checkpoint is at epoch {done} ({trained:,} env steps per seed), "
            f"past the budget of {ckpt.CONFIG} ({cfg.num_epochs} epochs, --steps {cfg.steps:,}); "
            "give --steps to set the budget"
        )
    finished = (
        head is not None and done == cfg.num_epochs and ckpt.agent_epoch(run_dir, cfg) == done
    )

    def comparable(c):
        return dataclasses.replace(c, out=None, resume=None).to_json()

    return Plan(cfg, run_dir, True, head, finished, comparable(cfg) != comparable(stored))


def prepare(config: TrainConfig, given: Collection[str] | None = None) -> Plan:
    """Check everything about a run before anything is made or compiled.

    ``given``: the settings the user gave (dotted names of
    :func:`gemsjax.config.field_paths`; the command line passes the flags it
    saw); None: those that differ from the defaults. With ``resume`` only
    :data:`gemsjax.config.RESUME_OVERRIDES` may differ from the run's own."""
    if config.resume:
        return _prepare_resume(config, given)
    cfg = resolve(config)
    if cfg.out is None:
        if cfg.distributed:
            raise ValueError("--distributed needs --out: every host must name the same folder")
        return Plan(cfg, None, False)
    run_dir = Path(cfg.out)
    if run_dir.exists() and not run_dir.is_dir():
        raise ckpt.RunError(f"--out {run_dir} is a file, not a folder")
    return Plan(cfg, run_dir, False)


# -- the run folder --------------------------------------------------------------------------


def _make_folder(plan: Plan) -> tuple[Path, bool]:
    """The folder of a new run, made now (``True``: by us)."""
    cfg = plan.config
    try:
        if plan.run_dir is not None:
            made = not plan.run_dir.exists()
            plan.run_dir.mkdir(parents=True, exist_ok=True)
            return plan.run_dir, made
        # A time stamp for people, a random suffix against collisions, and an atomic
        # mkdir: two runs started in the same second get two folders.
        stamp = time.strftime("%Y%m%d-%H%M%S")
        for _ in range(100):
            run_dir = Path("runs") / f"{cfg.env}-{cfg.algo}-{stamp}-{secrets.token_hex(3)}"
            try:
                run_dir.mkdir(parents=True)
                return run_dir, True
            except FileExistsError:
                continue
        raise ckpt.RunError("could not find a free run folder name under runs/")
    except FileExistsError:
        raise ckpt.RunError(f"--out {plan.run_dir} is a file, not a folder") from None
    except OSError as e:
        where = plan.run_dir or "runs"
        raise ckpt.RunError(f"--out {where}: cannot make this folder ({e.strerror or e})") from None


def _claim(plan: Plan, log) -> tuple[Plan, ckpt.RunLock, bool]:
    """Lock the run folder (made now for a new run); returns the plan as it stands
    under the lock, the lock and whether the folder was made here."""
    if not plan.resuming:
        run_dir, made = _make_folder(plan)
        try:
            lock = ckpt.RunLock.acquire(run_dir)
        except BaseException:
            if made:
                _discard_folder(run_dir)
            raise
        # What killed writers leave (a stale lock, temporary files) is no run.
        ckpt.remove_temporaries(run_dir)
        others = sorted(p.name for p in run_dir.iterdir() if p.name != ckpt.LOCK)
        if others:
            lock.release()
            raise ckpt.RunError(
                f"{run_dir}: folder exists and is not empty ({', '.join(others[:4])}"
                f"{', ...' if len(others) > 4 else ''}); choose another --out, "
                f"or continue it with --resume {run_dir}"
            )
        plan = dataclasses.replace(
            plan, run_dir=run_dir, config=dataclasses.replace(plan.config, out=str(run_dir))
        )
    else:
        made = False
        lock = ckpt.RunLock.acquire(plan.run_dir)
    if lock.stale:
        log(f"{plan.run_dir}: took over the lock of {lock.stale}, which is not running")
    return plan, lock, made


def _discard_folder(run_dir: Path) -> None:
    """Remove a folder this process made and wrote nothing into."""
    try:
        if not any(run_dir.iterdir()):
            run_dir.rmdir()
    except OSError:  # best effort: an empty folder left behind loses nothing
        return


# -- the watchdog ------------------------------------------------------------------------------


def watchdog_floor() -> float:
    """The watchdog's least bound in seconds, from ``GEMSJAX_WATCHDOG_S`` (0: off)."""
    text = os.environ.get(WATCHDOG_ENV, "").strip()
    if not text:
        return WATCHDOG_DEFAULT_S
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not value >= 0 or value == float("inf"):
        raise ValueError(f"{WATCHDOG_ENV} must be seconds >= 0 (0: off), got {text!r}")
    return value


class Watchdog:
    """Stops the process when one compiled call hangs.

    XLA's CPU client has been seen to wedge for good inside a compiled call (every
    thread idle), where no Python code runs again, so nothing in the main thread
    can notice. This thread does: when a call takes longer than
    ``max(floor, 20 x the longest call so far)`` it watches the process's CPU
    time for a probe of a tenth of that bound (1-30 s); a call that used less
    than :data:`WATCHDOG_BUSY` of a core over it is wedged: every thread's stack
    is printed with a message from ``describe`` and the process exits with
    :data:`WATCHDOG_EXIT` (the run folder stays resumable). A busy call (a
    long chunk on a slow CPU) is left to finish, probed again each period."""

    def __init__(self, floor: float, describe: Callable[[], str]):
        self.floor, self.describe = floor, describe
        self.longest = 0.0
        self._cond = threading.Condition()
        self._current: tuple[str, float, float] | None = None
        self._stop = False
        self._thread = None
        if floor > 0:
            self._thread = threading.Thread(target=self._watch, name="gemsjax-watchdog")
            self._thread.daemon = True
            self._thread.start()

    def call(self, what: str, fn: Callable, *args):
        """``fn(*args)``, watched."""
        if self._thread is None:
            return fn(*args)
        start = time.monotonic()
        with self._cond:
            self._current = (what, start, max(self.floor, 20.0 * self.longest))
            self._cond.notify()
        try:
            return fn(*args)
        finally:
            with self._cond:
                self._current = None
                self.longest = max(self.longest, time.monotonic() - start)

    def stop(self) -> None:
        if self._thread is None:
            return
        with self._cond:
            self._stop = True
            self._cond.notify()
        self._thread.join()

    def _watch(self) -> None:
        with self._cond:
            while not self._stop:
                if self._current is None:
                    self._cond.wait()
                    continue
                what, start, bound = self._current
                left = start + bound - time.monotonic()
                if left > 0:
                    self._cond.wait(left)
                    continue
                probe = min(30.0, max(1.0, bound / 10))
                cpu, t = time.process_time(), time.monotonic()
                self._cond.wait(probe)
                if self._current is None or self._current[1] != start or self._stop:
                    continue  # the call ended during the probe
                used = (time.process_time() - cpu) / max(time.monotonic() - t, 1e-9)
                if used < WATCHDOG_BUSY:
                    self._fire(what, time.monotonic() - start, bound)

    def _fire(self, what: str, took: float, bound: float) -> None:
        err = sys.stderr
        print(
            f"\nwatchdog: {what} has run for {took:.0f}s, past its bound of {bound:.0f}s "
            f"({WATCHDOG_ENV}={self.floor:g}, or 20x the longest call before), with the "
            "process idle; every thread's stack:",
            file=err,
            flush=True,
        )
        faulthandler.dump_traceback(file=err, all_threads=True)
        print(f"error: stalled in {what}; {self.describe()}", file=err, flush=True)
        os._exit(WATCHDOG_EXIT)


# -- training ----------------------------------------------------------------------------------


def _fmt_time(s: float) -> str:
    s = int(max(s, 0))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class _Where:
    """Where a run stands, for the messages of a stop: its folder and its last
    durable checkpoint."""

    def __init__(self, run_dir: Path | None):
        self.run_dir: Path | None = run_dir
        self.epoch: int | None = None

    def kept(self) -> str:
        if self.run_dir is None or not (self.run_dir / ckpt.CONFIG).is_file():
            return "nothing was written"
        if self.epoch is None:
            return (
                f"{self.run_dir} has no checkpoint yet; start it again with --resume {self.run_dir}"
            )
        return (
            f"the last good checkpoint (epoch {self.epoch}) is intact in {self.run_dir}; "
            f"continue with --resume {self.run_dir}"
        )


@contextlib.contextmanager
def _saving(what: str, where: _Where):
    """An OSError while writing ``what`` as a :class:`SaveFailed` that says what is
    kept (the writes are atomic: the files before it are whole)."""
    try:
        yield
    except OSError as e:
        cause = e.strerror or str(e)
        if e.filename:
            cause += f": {e.filename}"
        raise SaveFailed(f"could not write {what} ({cause}); {where.kept()}") from None


def _untidy(plan: Plan) -> bool:
    """A finished run that a kill after its agent file left untidy: temporary files,
    metrics past what the checkpoint covers, or metrics.csv or curves.png missing
    (made again; a final report cut short is not replayed)."""
    run_dir, cfg = plan.run_dir, plan.config
    covered = plan.head.get("metrics_bytes")
    metrics = run_dir / ckpt.METRICS
    size = metrics.stat().st_size if metrics.exists() else 0
    return bool(
        ckpt.temporaries(run_dir)
        or (covered is not None and size != covered)
        or _missing_logs(cfg, run_dir)
    )


def _missing_logs(cfg: TrainConfig, run_dir: Path) -> bool:
    return not (run_dir / "metrics.csv").is_file() or (
        cfg.curves and not (run_dir / "curves.png").is_file()
    )


def _finished(plan: Plan, log) -> Path:
    c = plan.config
    log(
        f"{plan.run_dir} is finished: {plan.epoch} epochs, "
        f"{plan.epoch * c.steps_per_epoch:,} env steps per seed; nothing to do "
        "(give a larger --steps to train on)"
    )
    return plan.run_dir


def train(config: TrainConfig, log=print, given: Collection[str] | None = None) -> Path:
    """Train, writing the run folder; returns its path. ``given``: see :func:`prepare`.

    Raises ``ValueError``/:class:`~gemsjax.checkpoint.RunError` (bad settings or
    folder, before anything is made or compiled), :class:`TrainingDiverged`,
    :class:`SaveFailed` and :class:`TrainingInterrupted` (Ctrl-C)."""
    # Before prepare(): resolving a configuration asks JAX for its backend, and
    # XLA reads the flag only when it makes one. A resumed run keeps its own.
    stored = ckpt.load_config(Path(config.resume)) if config.resume else config
    if config.deterministic or stored.deterministic:
        parallel.use_deterministic_ops()
    plan = prepare(config, given)
    check_available(plan.config)
    floor = watchdog_floor()
    if plan.finished and not _untidy(plan):
        return _finished(plan, log)
    overwrites = library_overwrites(plan.config)
    if overwrites and parallel.is_writer():  # loud: on stderr, --quiet or not
        print(f"warning: {overwrites}", file=sys.stderr, flush=True)
    where = _Where(plan.run_dir)
    watchdog = Watchdog(floor, where.kept)
    lock, made = None, False
    try:
        if plan.config.distributed:
            parallel.initialize_distributed()
        writer = parallel.is_writer()
        if writer:
            plan, lock, made = _claim(plan, log)
            where.run_dir = plan.run_dir
            if plan.resuming:
                plan = prepare(config, given)  # again, now that nobody else can write it
            where.epoch = plan.epoch if plan.head else None
            _set_up(plan, log, where)
            if plan.finished and _missing_logs(plan.config, plan.run_dir):
                with _saving("the logs", where):  # a kill cut the end of the run short
                    TrainLogs(plan.config, plan.run_dir, log).finish(None, final_report=False)
        if plan.finished:
            return _finished(plan, log)
        return _loop(plan, log, watchdog, where, writer)
    except KeyboardInterrupt:
        raise TrainingInterrupted(f"interrupted; {where.kept()}") from None
    finally:
        watchdog.stop()
        if lock is not None:
            lock.release()
        if made:
            _discard_folder(plan.run_dir)


def _set_up(plan: Plan, log, where: _Where) -> None:
    """The folder made ready under its lock: a new run's config.json; for a resume,
    no stray temporary files, metrics cut to what the checkpoint covers, and the
    overrides recorded."""
    run_dir, cfg = plan.run_dir, plan.config
    saved = dataclasses.replace(cfg, resume=None)
    if not plan.resuming:
        with _saving(ckpt.CONFIG, where):
            ckpt.save_config(run_dir, saved)
        return
    covered = plan.head.get("metrics_bytes") if plan.head else 0
    with _saving(ckpt.METRICS, where):
        ckpt.remove_temporaries(run_dir)
        ckpt.remove_unreferenced(run_dir, plan.head)  # entries of a chunk never committed
        dropped = ckpt.truncate_metrics(run_dir, covered) if covered is not None else 0
    if dropped:
        log(f"{run_dir}: dropped {dropped} bytes of metrics written after the last checkpoint")
    if plan.config_changed:
        with _saving(ckpt.CONFIG, where):
            ckpt.save_config(run_dir, saved)


def _for_saving(states):
    """The states as the checkpoint writer takes them: on one process the device
    arrays themselves (it fetches what it writes, a chunk's new library entries
    rather than the whole library); on several, gathered onto every host."""
    return parallel.to_host(states) if jax.process_count() > 1 else states


class _Committer:
    """Commits each chunk on a thread of its own while the next chunk trains: a
    SAC run's checkpoint holds its replay buffers (about 1 GB at 10 seeds), whose
    packing, hashing and fsync take about as long as a chunk on a GPU. One commit
    at a time, in order, each of a :func:`gemsjax.checkpoint.stage` copy taken
    before the next chunk starts (the chunk donates the device arrays it reads).
    :meth:`head` waits for the commit in flight and raises its error, so every
    error still stops the run, one chunk later at most."""

    def __init__(self, head: dict | None):
        self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="gemsjax-save")
        self._done: dict | None = head
        self._future: concurrent.futures.Future | None = None
        self._then: Callable[[], None] | None = None

    def head(self) -> dict | None:
        """The head of the last commit, once it stands."""
        if self._future is not None:
            future, self._future = self._future, None
            self._done = future.result()
            then, self._then = self._then, None
            if then is not None:
                then()
        return self._done

    def submit(self, commit: Callable[[dict | None], dict], then: Callable[[], None]) -> None:
        """Run ``commit(head)``, which returns the new head, once the commit before
        it stands; ``then()`` runs on the calling thread once this one stands (the
        logs' sinks, W&B's among them, stay on the loop's thread)."""
        base = self.head()
        self._future, self._then = self._pool.submit(commit, base), then

    def settle(self) -> None:
        """Let a commit in flight finish (a stop's own error is the one raised; a
        commit that fails now leaves the checkpoint before it, as any failed
        write does)."""
        with contextlib.suppress(BaseException):
            self.head()
        self._pool.shutdown(wait=True)


def _rows(metrics, first_epoch: int, seeds, rate: float) -> bytes:
    lines = []
    m = metrics.flat()
    for e in range(np.asarray(metrics.env_steps).shape[1]):
        for s_i, seed in enumerate(seeds):
            row = {"epoch": first_epoch + e, "seed": seed}
            row.update({k: float(v[s_i, e]) for k, v in m.items()})
            row["env_steps"] = int(row["env_steps"])
            row["steps_per_s"] = rate
            lines.append(json.dumps(row) + "\n")
    return "".join(lines).encode()


def _loop(plan: Plan, log, watchdog: Watchdog, where: _Where, writer: bool) -> Path:
    cfg, run_dir = plan.config, plan.run_dir
    mesh = parallel.make_mesh(cfg.devices)
    learner = trainer.make_learner(cfg, mesh=mesh)
    seeds = [cfg.seed + i for i in range(cfg.num_seeds)]
    sharding = parallel.state_sharding(mesh, learner.placement)
    logs = TrainLogs(cfg, run_dir, log)  # TensorBoard, W&B, the final report
    if mesh is not None and not cfg.quiet:
        log(f"{mesh.size} devices, placement: {learner.placement}")
    if plan.head is not None:
        # Checked against the configuration's shapes before anything compiles.
        host = ckpt.load_checkpoint(run_dir, cfg, trainer.state_shapes(learner, seeds))
        states = jax.device_put(host, sharding)
        head = plan.head
        if head.get("metrics_bytes") is None:  # format 1: its metrics are taken as they are
            path = run_dir / ckpt.METRICS
            head = dict(head, metrics_bytes=path.stat().st_size if path.exists() else 0)
        log(f"resuming {run_dir} at epoch {plan.epoch}")
        if cfg.final_games and writer:  # the final report's untrained row
            logs.keep_untrained(trainer.initial_actor(learner, cfg.seed))
    else:
        states = watchdog.call(
            "the first call (initial state)", trainer.init_states, learner, seeds
        )
        logs.keep_untrained(states.params["actor"])
        head = None
        saved = _for_saving(states)
        if writer:
            with _saving(ckpt.CHECKPOINT, where):
                head = ckpt.save_checkpoint(run_dir, cfg, saved, 0)
            where.epoch = 0
    total_epochs = cfg.num_epochs
    done_epochs = plan.epoch
    compiled: dict[int, object] = {}
    if not cfg.quiet:
        log(
            f"[{cfg.env}/{cfg.algo}] {cfg.num_seeds} seed(s) x {total_epochs} epochs x "
            f"{cfg.steps_per_epoch:,} env steps ({epoch_layout(cfg)}) -> {run_dir}"
        )

    # Shapes only: a chunk compiled on another thread must not hold the arrays
    # that the running chunk donates.
    shapes = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), states)

    def compile_chunk(n):
        t0 = time.perf_counter()
        return trainer.make_chunk(learner, n).lower(shapes).compile(), time.perf_counter() - t0

    def run_chunk(n, states):
        states, metrics = compiled[n](states)
        return states, parallel.to_host(metrics)  # blocks until the chunk is done

    # The last, shorter chunk (the budget not a multiple of --epochs-per-chunk)
    # compiles on a thread of its own while the others train, off the critical path.
    background = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="gemsjax-compile")
    pending: dict[int, concurrent.futures.Future] = {}
    tail = (total_epochs - done_epochs) % cfg.epochs_per_chunk
    committer = _Committer(head)

    def commit(staged, snapshot, rows, last, base):
        with _saving(f"epoch {last}", where):
            if snapshot is not None:
                ckpt.save_snapshot(run_dir, cfg, *snapshot)
            base = ckpt.commit_chunk(run_dir, cfg, staged, rows, base)
        where.epoch = last
        return base

    try:
        train_time, train_steps, chunk_i = 0.0, 0, 0
        while done_epochs < total_epochs:
            n = min(cfg.epochs_per_chunk, total_epochs - done_epochs)
            if n not in compiled:
                if not compiled and not cfg.quiet:
                    log(compile_notice(cfg))
                what = f"compiling a chunk of {n} epoch(s)"
                if n in pending:
                    compiled[n], took = watchdog.call(what, pending.pop(n).result)
                    how = "on another thread, "
                else:
                    compiled[n], took = watchdog.call(what, compile_chunk, n)
                    how = ""
                if not cfg.quiet:
                    log(f"compiled a chunk of {n} epoch(s) {how}in {took:.1f}s")
                if tail and tail not in compiled and tail not in pending:
                    pending[tail] = background.submit(compile_chunk, tail)
            t0 = time.perf_counter()
            what = f"the chunk of epochs {done_epochs + 1}-{done_epochs + n}"
            states, metrics = watchdog.call(what, run_chunk, n, states)
            dt = time.perf_counter() - t0
            chunk_steps = n * cfg.steps_per_epoch * cfg.num_seeds
            train_time += dt
            train_steps += chunk_steps
            bad = [k for k, v in metrics.flat().items() if not np.all(np.isfinite(v))]
            if bad:
                committer.head()  # the last good checkpoint stands before the stop says so
                raise TrainingDiverged(
                    f"non-finite {', '.join(bad)} after epoch {done_epochs + n}; stopped. "
                    f"The last good checkpoint (epoch {done_epochs}) is kept in {run_dir}"
                )
            rate = chunk_steps / dt
            steps_before = done_epochs * cfg.steps_per_epoch
            done_epochs += n
            host_states = _for_saving(states)
            if not writer:
                continue
            snapshot = None
            if cfg.snapshot_every:
                # The last interim mark this chunk crossed (paper 4.3's evaluation points).
                steps_after = done_epochs * cfg.steps_per_epoch
                mark = steps_after // cfg.snapshot_every * cfg.snapshot_every
                if mark > steps_before // cfg.snapshot_every * cfg.snapshot_every:
                    actor = jax.tree.map(np.array, host_states.params["actor"])
                    snapshot = (mark, steps_after, actor)
            rows = _rows(metrics, done_epochs - n + 1, seeds, rate)
            with _saving(f"epoch {done_epochs}", where):
                staged = ckpt.stage(host_states, committer.head())
            committer.submit(
                functools.partial(commit, staged, snapshot, rows, done_epochs),
                functools.partial(logs.chunk_done, done_epochs - n + 1, done_epochs),
            )
            chunk_i += 1
            if not cfg.quiet and (
                chunk_i % cfg.log_every_chunks == 0 or done_epochs == total_epochs
            ):
                last = {k: float(np.mean(v[:, -1])) for k, v in metrics.flat().items()}
                trained = last["trained_share"]  # shown where the curriculum withholds levels
                withheld = f"trained {trained:.2f} | " if trained < 1 else ""
                eta = (total_epochs - done_epochs) * cfg.steps_per_epoch * cfg.num_seeds / rate
                log(
                    f"epoch {done_epochs}/{total_epochs} | {int(last['env_steps']):,} steps/seed | "
                    f"{rate:,.0f} steps/s | W:T:L {last['win_rate']:.2f}:{last['tie_rate']:.2f}:"
                    f"{last['loss_rate']:.2f} | regret {last['mean_regret']:.3g} | "
                    f"library {int(last['library_size'])} | genopt {last['genopt_share']:.2f} | "
                    f"{withheld}ETA {_fmt_time(eta)}"
                )
                sys.stdout.flush()
        committer.head()
    finally:
        committer.settle()
        background.shutdown(wait=False, cancel_futures=True)
    files = [ckpt.CONFIG, ckpt.METRICS, ckpt.CHECKPOINT, f"{ckpt.LIBRARY}/", ckpt.AGENT]
    if writer:
        with _saving(ckpt.AGENT, where):
            actor = parallel.to_host(states.params["actor"])
            ckpt.save_agent(run_dir, cfg, actor, epoch=done_epochs)
        with _saving("the logs", where):
            files += logs.finish(actor)
    if not cfg.quiet and train_time > 0:
        log(
            f"done: {train_steps:,} trained env steps in {train_time:.1f}s of training "
            f"({train_steps / train_time:,.0f} steps/s). Results in {run_dir}/ "
            f"({', '.join(files)})"
        )
    elif train_time == 0 and writer:
        log(f"{run_dir}: trained to its budget already; wrote {ckpt.AGENT}")
    return run_dir
