"""Nothing lost, ever: the run folder's lock, files checked against the run's
configuration, one commit per chunk (kills at random points of the save sequence,
a full disk, Ctrl-C), resume overrides, bad values named before anything is made,
the watchdog of stalled calls."""

import dataclasses
import errno
import importlib.util
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tyro
from helpers import tiny_config

from gemsjax import checkpoint as ckpt
from gemsjax import cli, eval_cli, load_agent, run, trainer
from gemsjax.agent import Agent, make_actor
from gemsjax.checkpoint import RunError
from gemsjax.config import TrainConfig, make_env, resolve

ROOT = Path(__file__).resolve().parents[1]
EPOCHS = 4
CFG = tiny_config(epochs=EPOCHS, epochs_per_chunk=1)
FLAGS = [
    "--scenarios", "4", "--rollout-len", "300", "--rollouts-per-epoch", "1", "--epoch-steps", "0",
    "--steps", str(CFG.steps), "--library-capacity", "4", "--ppo.hidden", "8", "8",
    "--ppo.num-minibatches", "1", "--ppo.update-epochs", "1", "--epochs-per-chunk", "1",
    "--quiet",
]  # fmt: skip
"""CFG on the command line."""


@pytest.fixture(scope="module")
def reference(quick, tmp_path_factory):
    """CFG trained without interruption."""
    return run.train(dataclasses.replace(CFG, out=str(tmp_path_factory.mktemp("ref") / "run")))


def _rows(run_dir):
    rows = [json.loads(line) for line in (Path(run_dir) / ckpt.METRICS).read_text().splitlines()]
    for r in rows:
        r.pop("steps_per_s")
    return rows


def _leaves(run_dir, name):
    tree = ckpt._read(Path(run_dir) / name, name.split(".")[0], None)[1]
    return jax.tree.leaves(ckpt.serialization.msgpack_restore(tree))


def _library_files(run_dir):
    folder = Path(run_dir) / ckpt.LIBRARY
    return sorted(p.name for p in folder.iterdir()) if folder.is_dir() else []


def assert_same_run(a, b, rtol: float = 0.0):
    """``b`` is the run ``a``: bit for bit, or with ``rtol`` > 0 to rounding (runs
    made by programs of other shapes, whose sums XLA may order otherwise)."""
    a, b = Path(a), Path(b)
    if rtol:
        rows_a, rows_b = _rows(a), _rows(b)
        assert [sorted(r) for r in rows_a] == [sorted(r) for r in rows_b]
        for ra, rb in zip(rows_a, rows_b, strict=True):
            np.testing.assert_allclose(
                [ra[k] for k in sorted(ra)], [rb[k] for k in sorted(ra)], rtol=rtol, atol=1e-6
            )
    else:
        assert _rows(a) == _rows(b)
    for name in (ckpt.CHECKPOINT, ckpt.AGENT):
        for x, y in zip(_leaves(a, name), _leaves(b, name), strict=True):
            if rtol and np.issubdtype(np.asarray(x).dtype, np.floating):
                np.testing.assert_allclose(x, y, rtol=rtol, atol=1e-6)
            else:
                np.testing.assert_array_equal(x, y)
    # The library's files: none but those the checkpoint uses; bit for bit, the
    # same entries (their names carry a hash of their contents).
    used = [f[0] for f in ckpt.checkpoint_head(b, ckpt.load_config(b))["library"]["files"]]
    assert sorted(used) == _library_files(b)
    assert len(_library_files(a)) == len(_library_files(b))
    if not rtol:
        assert _library_files(a) == _library_files(b)
        for name in used:
            body_a, body_b = (
                ckpt._read(r / ckpt.LIBRARY / name, "library", None)[1] for r in (a, b)
            )
            assert body_a == body_b
    leftovers = [p.name for p in Path(b).iterdir() if p.name.startswith(".") or p.name == ckpt.LOCK]
    assert not leftovers


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


# -- the run folder's lock -------------------------------------------------------------------


@pytest.mark.slow
def test_two_processes_one_folder_one_trains(tmp_path):
    """The issue's reproduction: two real processes started at once on one --out."""
    out = tmp_path / "R"
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_DISABLE_MOST_OPTIMIZATIONS="1")
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "gemsjax.cli", *FLAGS, "--seed", seed, "--out", str(out)],
            cwd=ROOT,
            env=env,
            stderr=subprocess.PIPE,
            text=True,
        )
        for seed in ("0", "7")
    ]
    errs = [p.communicate(timeout=600)[1] for p in procs]
    codes = [p.returncode for p in procs]
    assert sorted(codes) == [0, 2], (codes, errs)
    won, lost = codes.index(0), codes.index(2)
    assert f"in use: process {procs[won].pid} is training it" in errs[lost], errs[lost]
    seeds = {r["seed"] for r in _rows(out)}
    assert seeds == {int(("0", "7")[won])} and len(_rows(out)) == EPOCHS
    assert not (out / ckpt.LOCK).exists()


def test_a_held_lock_is_refused_and_a_stale_one_taken_over(quick, tmp_path):
    held = ckpt.RunLock.acquire(tmp_path)
    with pytest.raises(RunError, match=f"in use: process {os.getpid()} is training it"):
        ckpt.RunLock.acquire(tmp_path)  # another open file of this process: refused too
    held.release()
    assert not (tmp_path / ckpt.LOCK).exists()
    out = tmp_path / "R"
    out.mkdir()
    dead = _dead_pid()
    (out / ckpt.LOCK).write_text(json.dumps({"pid": dead, "host": "x"}))
    lines = []
    run.train(dataclasses.replace(CFG, out=str(out), steps=CFG.steps // EPOCHS), log=lines.append)
    assert any(f"took over the lock of process {dead}" in s for s in lines), lines
    assert (out / ckpt.AGENT).is_file() and not (out / ckpt.LOCK).exists()


def test_default_names_do_not_collide(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    plan = run.Plan(resolve(CFG), None, False)
    made = [run._make_folder(plan)[0] for _ in range(30)]  # well within one second
    assert len(set(made)) == 30 and all(p.is_dir() for p in made)


# -- files of another shape ------------------------------------------------------------------


def test_files_of_another_shape_are_refused(quick, tmp_path):
    one = resolve(dataclasses.replace(CFG, out=str(tmp_path)))
    ckpt.save_config(tmp_path, one)
    learner = trainer.make_learner(one)
    state = jax.device_get(trainer.init_states(learner, [0]))
    two = jax.tree.map(lambda x: np.concatenate([x, x]), state)
    # The head says 2 seeds: refused before anything is built.
    ckpt.save_checkpoint(tmp_path, dataclasses.replace(one, num_seeds=2), two)
    with pytest.raises(RunError, match="checkpoint has 2 seeds, config.json 1"):
        run.train(dataclasses.replace(CFG, resume=str(tmp_path)))
    # A head that agrees but arrays that do not: their shapes say it.
    ckpt.save_checkpoint(tmp_path, one, two)
    with pytest.raises(RunError, match="checkpoint has 2 seeds, config.json 1"):
        run.train(dataclasses.replace(CFG, resume=str(tmp_path)))
    ckpt.save_checkpoint(tmp_path, dataclasses.replace(one, library_capacity=16), state)
    with pytest.raises(RunError, match="library of 16 slots, config.json 4"):
        run.train(dataclasses.replace(CFG, resume=str(tmp_path)))
    # An agent of a 32-wide network in a run of 8-wide ones, by head and by shapes.
    wide = resolve(dataclasses.replace(CFG, ppo=dataclasses.replace(CFG.ppo, hidden=(32, 32))))
    obs = jnp.zeros((1, make_env(one).spec.obs_dim))
    params = jax.tree.map(lambda x: x[None], make_actor(wide).init(jax.random.PRNGKey(0), obs))
    ckpt.save_agent(tmp_path, wide, params)
    with pytest.raises(RunError, match=r"agent has hidden layers \[32, 32\], config.json \[8, 8\]"):
        load_agent(tmp_path)
    ckpt.save_agent(tmp_path, one, params)
    with pytest.raises(RunError, match="actor layer Dense_0 is 32 wide in the file, 8 in the"):
        load_agent(tmp_path)


def test_a_file_saved_before_a_method_option_existed_loads(tmp_path):
    """A method option added since a file was saved is not a difference (its
    default keeps the behaviour the file ran with); an option both name with
    different values is."""
    one = resolve(dataclasses.replace(CFG, out=str(tmp_path)))
    ckpt.save_config(tmp_path, one)
    obs = jnp.zeros((1, make_env(one).spec.obs_dim))
    params = jax.tree.map(lambda x: x[None], make_actor(one).init(jax.random.PRNGKey(0), obs))
    *before, newest = one.algo_options
    assert newest == "evolve_opponent=True"
    ckpt.save_agent(tmp_path, dataclasses.replace(one, algo_options=tuple(before)), params)
    assert isinstance(load_agent(tmp_path), Agent)
    other = (*before[:-1], "evolve_psi=False")
    ckpt.save_agent(tmp_path, dataclasses.replace(one, algo_options=other), params)
    with pytest.raises(RunError, match="evolve_psi=False"):
        load_agent(tmp_path)


# -- one commit per chunk --------------------------------------------------------------------


class Killed(BaseException):
    """A kill: nothing in the trainer catches it."""


class Killer:
    """Raises :class:`Killed` at the ``at``-th step of the save sequence (every
    ``os.fsync`` and ``os.replace``: file contents made durable, a rename), then
    leaves what a real kill could leave: a torn row after the metrics, a
    temporary file, a lock naming a dead process."""

    def __init__(self, monkeypatch, run_dir: Path):
        self.run_dir, self.at, self.count = run_dir, None, 0
        self.fsync, self.replace = os.fsync, os.replace
        monkeypatch.setattr(os, "fsync", lambda fd: self._step(self.fsync, fd))
        monkeypatch.setattr(os, "replace", lambda a, b: self._step(self.replace, a, b))

    def _step(self, fn, *args):
        self.count += 1
        if self.at is not None and self.count >= self.at:
            self.at = None
            raise Killed
        return fn(*args)

    def arm(self, at):
        self.at, self.count = at, 0

    def debris(self, rng):
        metrics = self.run_dir / ckpt.METRICS
        if metrics.exists() and rng.random() < 0.5:
            with open(metrics, "a") as f:
                f.write('{"epoch": 99, "se')
        if self.run_dir.is_dir():
            (self.run_dir / f".{ckpt.CHECKPOINT}.tmp-12345").write_bytes(b"half")
            (self.run_dir / ckpt.LOCK).write_text(json.dumps({"pid": _dead_pid()}))
        library = self.run_dir / ckpt.LIBRARY
        if library.is_dir():  # half a library file, and one no checkpoint names
            (library / ".00000009-00000010-x.msgpack.tmp-12345").write_bytes(b"half")
            if rng.random() < 0.5:
                (library / "00000009-00000010-0123456789abcdef.msgpack").write_bytes(b"orphan")


def test_a_finished_run_killed_before_its_logs_is_tidied(reference, tmp_path):
    """Killed after its agent file, while writing metrics.csv: started again, the
    run is finished, and the folder is tidied as a resume tidies it."""
    out = tmp_path / "run"
    shutil.copytree(reference, out)
    (out / "metrics.csv").unlink()
    with open(out / ckpt.METRICS, "a") as f:
        f.write('{"epoch": 99, "se')
    (out / ".metrics.csv.tmp-12345").write_bytes(b"half")
    (out / ckpt.LOCK).write_text(json.dumps({"pid": _dead_pid()}))
    lines = []
    run.train(dataclasses.replace(CFG, resume=str(out)), log=lines.append)
    assert any("is finished" in s for s in lines), lines
    assert_same_run(reference, out)
    assert (out / "metrics.csv").read_text() == (reference / "metrics.csv").read_text()
    lines = []  # tidy now: nothing to do, and the folder is not touched
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    run.train(dataclasses.replace(CFG, resume=str(out)), log=lines.append)
    assert len(lines) == 1 and "is finished" in lines[0]
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before


@pytest.mark.parametrize("seed", [0, 1])
def test_kills_at_random_points_lose_nothing(quick, reference, tmp_path, monkeypatch, seed):
    """Killed again and again, each time at a random step of the save sequence, and
    started again each time the way a user would (--resume once config.json
    exists): the metrics and the final state are the uninterrupted run's."""
    rng = random.Random(seed)
    out = tmp_path / "run"
    killer = Killer(monkeypatch, out)
    # The first kill lands in config.json's write (nothing to resume: the same
    # command again), the second in the first checkpoint's (config.json, no
    # checkpoint yet: --resume starts it again); the others anywhere.
    plan = [2, 5] + [rng.randint(1, 12) for _ in range(40)]
    kills = 0
    for at in plan:
        killer.arm(at)
        resume = (out / ckpt.CONFIG).is_file()
        cfg = dataclasses.replace(CFG, **({"resume": str(out)} if resume else {"out": str(out)}))
        try:
            run.train(cfg)
            break
        except Killed:
            kills += 1
            killer.debris(rng)
        if kills == 1:
            assert not (out / ckpt.CONFIG).exists()
        if kills == 2:
            assert not (out / ckpt.CHECKPOINT).exists()
            with pytest.raises(RunError, match=f"continue it with --resume {out}"):
                run.train(dataclasses.replace(CFG, out=str(out)))
    else:
        pytest.fail("never finished")
    assert kills >= 3
    assert_same_run(reference, out)


def test_a_full_disk_ends_with_a_message(quick, reference, tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    real, hit = os.fsync, []

    def fsync(fd):
        # The disk fills while epoch 2's metrics rows are made durable.
        metrics = out / ckpt.METRICS
        if not hit and metrics.exists() and len(metrics.read_text().splitlines()) == 2:
            hit.append(fd)
            raise OSError(errno.ENOSPC, "No space left on device", str(metrics))
        return real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    assert cli.main([*FLAGS, "--out", str(out)]) == cli.EXIT_SAVE
    err = capsys.readouterr().err
    err = "".join(s for s in err.splitlines(True) if not s.startswith("warning: library"))
    assert err.startswith("error: could not write epoch 2 (No space left on device"), err
    assert f"the last good checkpoint (epoch 1) is intact in {out}" in err
    assert "Traceback" not in err
    assert len(_rows(out)) == 1  # cut back to what the checkpoint covers
    assert not [p for p in out.iterdir() if p.name.startswith(".")]
    monkeypatch.setattr(os, "fsync", real)
    assert cli.main(["--resume", str(out)]) == 0
    assert_same_run(reference, out)


def test_ctrl_c_says_what_is_kept(quick, tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    real = ckpt.commit_chunk

    def commit(run_dir, config, state, rows, base):
        if base["metrics_bytes"]:  # the second chunk
            raise KeyboardInterrupt
        return real(run_dir, config, state, rows, base)

    monkeypatch.setattr(ckpt, "commit_chunk", commit)
    assert cli.main([*FLAGS, "--out", str(out)]) == cli.EXIT_INTERRUPTED
    err = capsys.readouterr().err
    assert f"the last good checkpoint (epoch 1) is intact in {out}" in err, err
    assert f"--resume {out}" in err and "Traceback" not in err


# -- resume and its overrides ----------------------------------------------------------------


def test_resume_takes_only_the_documented_overrides(quick, reference, tmp_path, monkeypatch):
    out = tmp_path / "run"
    short = dataclasses.replace(CFG, out=str(out), steps=CFG.steps // 2)
    run.train(short)
    before = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.iterdir() if p.is_file()}
    lines = []
    run.train(dataclasses.replace(CFG, resume=str(out), steps=short.steps), log=lines.append)
    assert "is finished" in lines[0]
    after = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.iterdir() if p.is_file()}
    assert after == before

    def plan(*argv):
        argv = ["--resume", str(out), *argv]
        return run.prepare(tyro.cli(TrainConfig, args=argv), cli.given_fields(argv))

    assert plan("--steps", "1000000").config.steps == 1_000_000  # the default, given
    assert plan("--ppo.lr=0.001").config.ppo.lr == 0.001 and plan("--ppo.lr=0.001").config_changed
    assert not plan("--scenarios", "4", "--algo-options", "use_regret=True").config_changed
    for argv, message in [
        (("--env", "volley"), "--env cannot change on resume; the run is pong"),
        (("--num-seeds", "2"), "--num-seeds cannot change on resume; the run has 1"),
        (("--ppo.hidden", "16", "16"), "--ppo.hidden cannot change"),
        (("--steps", "100"), "--steps 100 is less than this run has trained: 2 epochs"),
    ]:
        with pytest.raises(RunError, match=message):
            plan(*argv)
    # An extension, killed after epoch 3, then resumed plainly: config.json kept the
    # budget, and the run is the uninterrupted one.
    real = ckpt.commit_chunk

    def commit(run_dir, config, state, rows, base):
        if json.loads(rows.splitlines()[0])["epoch"] == 4:
            raise Killed
        return real(run_dir, config, state, rows, base)

    monkeypatch.setattr(ckpt, "commit_chunk", commit)
    with pytest.raises(Killed):
        cli.main(["--resume", str(out), "--steps", str(CFG.steps)])
    assert ckpt.load_config(out).steps == CFG.steps
    monkeypatch.setattr(ckpt, "commit_chunk", real)
    assert cli.main(["--resume", str(out)]) == 0
    assert [r["epoch"] for r in _rows(out)] == [1, 2, 3, 4]
    assert_same_run(reference, out)


def test_given_flags_are_read_from_the_command_line():
    argv = ["--ppo.lr=0.1", "--no-quiet", "--num_seeds", "2", "--env-options", "max_steps=3"]
    assert cli.given_fields(argv) == {"ppo.lr", "quiet", "num_seeds", "env_options"}


# -- bad values, named before anything is made ------------------------------------------------


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--env-options", "max_steps=abc"], "pong option max_steps: expected an integer"),
        (["--env-options", "max_steps=1.5"], "pong option max_steps: expected an integer, got 1.5"),
        (["--env-options", "dense_weight=abc"], "pong option dense_weight: expected a number"),
        (["--env-options", "max_steps=-1"], "pong option max_steps must be an integer >= 1"),
        (["--env", "acm", "--env-options", "workers=abc"], "acm option workers: expected"),
        (["--env", "acm", "--env-options", "max_time=-5"], "acm option max_time must be a finite"),
        (["--seed", str(2**64)], r"--seed must be in \[0, 2\*\*32 - num_seeds\]"),
        (["--steps", str(10**20)], "over the trainer's int32 step counter"),
        (["--rollout-len", "0"], "--rollout-len must be >= 1, got 0"),
        (["--rollouts-per-epoch", "0"], "--rollouts-per-epoch must be >= 1, got 0"),
        (["--out", "{file}"], "is a file, not a folder"),
        (["--out", "{file}/sub"], "cannot make this folder"),
        (["--out", "/proc/gemsjax/x"], "cannot make this folder"),
    ],
)  # fmt: skip
def test_bad_values_are_named_before_anything_is_made(tmp_path, capsys, flags, message):
    if "acm" in flags:
        pytest.importorskip("jsbsim")
    if "/proc/gemsjax/x" in flags and not Path("/proc/self").is_dir():
        pytest.skip("no /proc here")
    (tmp_path / "f").write_text("")
    flags = [f.replace("{file}", str(tmp_path / "f")) for f in flags]
    out = ["--out", str(tmp_path / "x")] if "--out" not in flags else []
    assert cli.main(["--steps", "1200", *out, *flags]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err
    assert re.search(message, err), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]


def test_other_poor_inputs_get_clear_errors(tmp_path, capsys, monkeypatch):
    (tmp_path / "f").write_text("")
    assert eval_cli.main([str(tmp_path / "no_run"), "--out", str(tmp_path / "f")]) == 2
    assert f"error: --out {tmp_path / 'f'}: is a file" in capsys.readouterr().err
    monkeypatch.setenv(run.WATCHDOG_ENV, "soon")
    assert cli.main([*FLAGS, "--out", str(tmp_path / "x")]) == 2
    assert "GEMSJAX_WATCHDOG_S must be seconds" in capsys.readouterr().err
    cfg = resolve(CFG)
    actor = make_actor(cfg)
    params = actor.init(jax.random.PRNGKey(0), jnp.zeros((1, 6)))
    with pytest.raises(ValueError, match=r"observations end in 6 values \(shape \[\.\.\., 6\]\)"):
        Agent(make_env(cfg), actor, params, 0).act(1.0)


# -- the watchdog ------------------------------------------------------------------------------


def test_the_watchdog_stops_a_stalled_call(tmp_path):
    out = tmp_path / "run"
    code = textwrap.dedent(
        f"""
        import sys, time
        from gemsjax import cli, trainer
        def stalled(*args):  # a wedged XLA call: never returns
            time.sleep(300)
        trainer.init_states = stalled
        sys.exit(cli.main({FLAGS + ["--out", str(out)]!r}))
        """
    )
    env = dict(os.environ, JAX_PLATFORMS="cpu", **{run.WATCHDOG_ENV: "1"})
    t0 = time.time()
    p = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
    )
    assert p.returncode == run.WATCHDOG_EXIT, p.stderr
    assert time.time() - t0 < 60
    assert "watchdog: the first call (initial state) has run for" in p.stderr
    assert "in stalled" in p.stderr  # every thread's stack, the stalled call's included
    assert f"start it again with --resume {out}" in p.stderr.splitlines()[-1]
    assert (out / ckpt.CONFIG).is_file()


class _Recorder(run.Watchdog):
    """A watchdog that records what it would stop instead of exiting."""

    def __init__(self, floor):
        self.fired = []
        super().__init__(floor, lambda: "")

    def _fire(self, what, took, bound):
        self.fired.append((what, took))
        self._current = None  # the lock is held: no second report of this call


def _burn(seconds):
    end, x = time.monotonic() + seconds, 0
    while time.monotonic() < end:
        x += 1
    return x


def test_the_watchdog_leaves_a_busy_call_and_stops_an_idle_one():
    # Past its 0.5 s bound, a call that keeps a core busy (a long chunk on a slow
    # CPU) runs on to its end; one that sleeps (the wedge: every thread idle) is
    # stopped after one probe.
    dog = _Recorder(0.5)
    try:
        assert dog.call("busy", _burn, 3.5) > 0
        assert dog.fired == []
        dog.longest = 0.0  # the bound back to the floor
        dog.call("idle", time.sleep, 3.5)
        assert [w for w, _ in dog.fired] == ["idle"]
        assert 1.4 <= dog.fired[0][1] < 3.5  # the bound (0.5 s) and one 1 s probe
    finally:
        dog.stop()


def test_reproduce_retries_a_method_the_watchdog_stopped(tmp_path, monkeypatch):
    spec = importlib.util.spec_from_file_location("reproduce", ROOT / "benchmarks/reproduce.py")
    reproduce = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(reproduce)
    args = reproduce.argparse.Namespace(
        env="pong", steps=1200, seed=0, seeds=1, envs_per_scenario=1, epochs_per_chunk=8,
        scenarios=None, library_capacity=None, hidden=8, quiet=True, learner="ppo", train_args="",
        jobs=1,
    )  # fmt: skip
    calls = []

    def launch(argv, codes):
        calls.append(argv)
        (tmp_path / ckpt.CONFIG).write_text("{}")
        return codes[len(calls) - 1]

    monkeypatch.setattr(reproduce, "launch", lambda argv, *_: launch(argv, [run.WATCHDOG_EXIT, 0]))
    assert reproduce.train_method(args, "fsp", tmp_path, print) == 0.0
    assert calls[0][:2] == ["--env", "pong"] and calls[1][:2] == ["--resume", str(tmp_path)]
    calls.clear()
    monkeypatch.setattr(reproduce, "launch", lambda argv, *_: launch(argv, [75, 75]))
    with pytest.raises(SystemExit, match="exit code 75"):
        reproduce.train_method(args, "fsp", tmp_path, print)
    assert len(calls) == 2


def test_reproduce_shares_the_accelerator_between_jobs(monkeypatch):
    spec = importlib.util.spec_from_file_location("reproduce", ROOT / "benchmarks/reproduce.py")
    reproduce = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(reproduce)
    monkeypatch.delenv("XLA_PYTHON_CLIENT_MEM_FRACTION", raising=False)
    assert reproduce.child_env(1) is None  # one process: JAX's own default
    assert reproduce.child_env(3)["XLA_PYTHON_CLIENT_MEM_FRACTION"] == "0.300"
    monkeypatch.setenv("XLA_PYTHON_CLIENT_MEM_FRACTION", "0.2")
    assert reproduce.child_env(3) is None  # the user's fraction is kept (inherited)


def reproduce_preamble(path: str) -> str:
    """A script's start that loads benchmarks/reproduce.py and installs its SIGTERM
    handler, as its main() does."""
    return textwrap.dedent(
        f"""
        import importlib.util, signal, sys, threading
        spec = importlib.util.spec_from_file_location("reproduce", {path!r})
        reproduce = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(reproduce)
        signal.signal(signal.SIGTERM, reproduce.stop_children)
        """
    )


@pytest.mark.parametrize("label", [None, "fsp"])
def test_a_stopped_reproduce_stops_its_training_processes(tmp_path, label):
    """SIGTERM to reproduce.py ends the training processes it started (in a
    worker thread, as with --jobs), so none goes on writing a run folder that the
    next call resumes."""
    pid_file = tmp_path / "child.pid"
    path = str(ROOT / "benchmarks/reproduce.py")
    sleeper = (
        f"import os, time; open({str(pid_file)!r}, 'w').write(str(os.getpid())); time.sleep(120)"
    )
    script = reproduce_preamble(path) + textwrap.dedent(
        f"""
        child = [sys.executable, "-c", {sleeper!r}]
        worker = threading.Thread(target=reproduce.run_child, args=(child, {label!r}), daemon=True)
        worker.start()
        worker.join()
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script])
    deadline = time.monotonic() + 60
    while not (pid_file.is_file() and pid_file.read_text()) and time.monotonic() < deadline:
        time.sleep(0.1)
    child_pid = int(pid_file.read_text())
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 128 + signal.SIGTERM
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            os.kill(child_pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        os.kill(child_pid, signal.SIGKILL)
        pytest.fail("the training process outlived reproduce.py")


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_stopped_reproduce_starts_no_queued_method(tmp_path, jobs):
    """SIGTERM while some methods train and others wait for a free job ends the
    command at once: the waiting methods are never started (the thread pool's
    plain exit would start each and wait for it to train to its end)."""
    path = str(ROOT / "benchmarks/reproduce.py")
    script = reproduce_preamble(path) + textwrap.dedent(
        f"""
        def train_one(method):
            sleeper = (
                f"import time; open({str(tmp_path)!r} + '/{{method}}', 'w').write('x'); "
                "time.sleep(120)"
            )
            reproduce.run_child([sys.executable, "-c", sleeper])

        reproduce.train_all(["a", "b", "c"], {jobs}, train_one)
        """
    )
    started = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-c", script])
    first = sorted("abc")[:jobs]
    deadline = time.monotonic() + 60
    while not all((tmp_path / m).is_file() for m in first) and time.monotonic() < deadline:
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    try:
        code = proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("reproduce.py went on after SIGTERM (a queued method was started)")
    assert code == 128 + signal.SIGTERM
    assert sorted(p.name for p in tmp_path.iterdir()) == first
    assert time.monotonic() - started < 90
