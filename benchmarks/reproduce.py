"""Reproduce the paper's round robin (Table 1, Tables 3-6) on one game.

    python benchmarks/reproduce.py --env pong                 # paper budget, 3 seeds
    python benchmarks/reproduce.py --env volley --seeds 5 --ablations
    python benchmarks/reproduce.py --env pong --steps 500000 --out runs/repro-small
    python benchmarks/reproduce.py --env ant_sumo --methods fsp gems --seeds 2 --steps 2500000
    python benchmarks/reproduce.py --env acm --methods gems_noregret gems_novic \
        --field fsp psro gc_fsp spdl_fsp maestro gems      # ablations vs the baselines

Trains every method of the paper (FSP, PSRO, GC+FSP, SPDL+FSP, MAESTRO, GEMS;
``--ablations`` adds GEMS's six ablations) with the same trainer and learner
(``--learner``: PPO by default, SAC, or the paper's per game), the
seeds of a method vmapped in one program, then plays the round robin (every
agent against every other over ``--games`` random scenarios, sides balanced) and
writes the tables, heat map, curves and ``report.md`` with the paper's Table 1
beside ours into ``--out``.

``--field`` compares ``--methods`` against methods trained earlier in ``--out``
(the paper's ablation study, 5.3: "ablated models against fully trained
baselines", its Table 2): each of ``--methods`` plays only the field's agents and
the reference players, not each other, and the tables go to ``<out>/vs-field``,
leaving the field's own round robin in ``--out``.

Resumable: a method whose run folder has its final agent is not trained again; one
with a checkpoint continues from it; the round robins keep every pair they play in
``<out>/pair-cache`` (``<out>/vs-field/pair-cache`` with ``--field``), so a call
stopped during one resumes it, and adding a method plays only its pairs. Each
method trains in a process of its own (``gemsjax train``), ``--jobs`` of them at
once (their lines prefixed by the method); one the watchdog stops (a stalled
call, exit code 75) is resumed once. A call stopped with SIGTERM (``timeout``, ``kill``)
stops its training processes too; the next call resumes each from its last
checkpoint. Progress lines carry the seconds since the
start; the last line printed is one flat JSON object, with each stage's wall
seconds in this call (every method's training process, all training, the round
robin, the interim round robins, the total).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from gemsjax import checkpoint as ckpt
from gemsjax.checkpoint import AGENT, CONFIG
from gemsjax.cli import configure_runtime
from gemsjax.evaluation import output, stats, tournament
from gemsjax.evaluation.report import interim_rows
from gemsjax.run import WATCHDOG_EXIT

PAPER_METHODS = ("fsp", "psro", "gc_fsp", "spdl_fsp", "maestro", "gems")
ABLATIONS = (
    "gems_noregret",
    "gems_nogenetic",
    "gems_nocrossover",
    "gems_nogenopt",
    "gems_novic",
    "gems_noop",
)
PAPER_BUDGET = {"simple_adversary": 3_500_000}  # paper 4.3; 7e6 for the others
# Paper Table 1: mean Win:Tie:Lose % against the other methods.
PAPER_TABLE1 = {
    "pong": {
        "fsp": (59, 1, 39),
        "psro": (56, 1, 42),
        "gc_fsp": (58, 1, 42),
        "spdl_fsp": (31, 0, 69),
        "maestro": (21, 0, 79),
        "gems": (72, 3, 25),
    },
    "volley": {
        "fsp": (40, 5, 55),
        "psro": (40, 5, 55),
        "gc_fsp": (46, 7, 47),
        "spdl_fsp": (47, 24, 28),
        "maestro": (42, 6, 52),
        "gems": (48, 24, 28),
    },
    "acm": {
        "fsp": (37, 49, 14),
        "psro": (35, 51, 14),
        "gc_fsp": (23, 34, 43),
        "spdl_fsp": (28, 43, 29),
        "maestro": (10, 23, 67),
        "gems": (41, 52, 8),
    },
    "ant_sumo": {
        "fsp": (38, 28, 34),
        "psro": (37, 21, 42),
        "gc_fsp": (36, 24, 39),
        "spdl_fsp": (37, 21, 42),
        "maestro": (34, 22, 43),
        "gems": (44, 36, 21),
    },
    "simple_adversary": {
        "fsp": (50, 0, 50),
        "psro": (53, 0, 47),
        "gc_fsp": (49, 0, 51),
        "spdl_fsp": (46, 0, 54),
        "maestro": (49, 0, 51),
        "gems": (53, 0, 47),
    },
}
LABELS = {
    "fsp": "FSP",
    "psro": "PSRO",
    "gc_fsp": "GC+FSP",
    "spdl_fsp": "SPDL+FSP",
    "maestro": "MAESTRO",
    "gems": "GEMS",
    "gems_noregret": "NoRegret",
    "gems_nogenetic": "NoGenetic",
    "gems_nocrossover": "NoCrossover",
    "gems_nogenopt": "NoGenOpt",
    "gems_novic": "NoVic",
    "gems_noop": "No-OP",
}
# Paper Tables 2 and 3: mean return against the baselines and GEMS (ACM's ablations:
# Table 2; the methods: Table 3).
PAPER_RETURN = {
    "pong": {
        "fsp": 0.197,
        "psro": 0.141,
        "gc_fsp": 0.159,
        "spdl_fsp": -0.386,
        "maestro": -0.578,
        "gems": 0.466,
    },
    "volley": {
        "fsp": -0.143,
        "psro": -0.145,
        "gc_fsp": -0.004,
        "spdl_fsp": 0.192,
        "maestro": -0.094,
        "gems": 0.194,
    },
    "acm": {
        "fsp": 94.498,
        "psro": 83.274,
        "gc_fsp": -124.304,
        "spdl_fsp": -97.987,
        "maestro": -226.845,
        "gems": 139.080,
        "gems_noregret": 128.416,
        "gems_nogenetic": -234.64,
        "gems_nocrossover": 75.808,
        "gems_novic": -218.267,
        "gems_nogenopt": -213.751,
        "gems_noop": -243.172,
    },
}


def training_seconds(run_dir: Path) -> float:
    """Seconds of training after compilation over the whole run, resumed parts
    included, from ``metrics.jsonl`` (each row carries its chunk's rate over all
    seeds: an epoch took ``steps x seeds / rate``)."""
    path = run_dir / "metrics.jsonl"
    if not path.is_file():
        return 0.0
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    seeds = sorted({r["seed"] for r in rows})
    total, prev = 0.0, 0
    for r in rows:
        if r["seed"] == seeds[0]:
            total += (r["env_steps"] - prev) * len(seeds) / r["steps_per_s"]
            prev = r["env_steps"]
    return total


def train_argv(args, algo: str, run_dir: Path) -> list[str]:
    """The ``gemsjax train`` flags of one method's run: a new run, or ``--resume``
    of a folder that has a config.json (a run with no checkpoint yet starts again)."""
    if (run_dir / CONFIG).is_file():
        argv = ["--resume", str(run_dir), "--steps", str(args.steps)]
    else:
        argv = ["--env", args.env, "--algo", algo, "--steps", str(args.steps)]
        argv += ["--seed", str(args.seed), "--num-seeds", str(args.seeds)]
        argv += ["--envs-per-scenario", str(args.envs_per_scenario)]
        argv += ["--out", str(run_dir)]
        if args.scenarios is not None:
            argv += ["--scenarios", str(args.scenarios)]
        if args.library_capacity:
            argv += ["--library-capacity", str(args.library_capacity)]
        argv += ["--learner", args.learner]
        if args.hidden:
            prefix = "--sac" if args.learner == "sac" else "--ppo"
            argv += [f"{prefix}.hidden", str(args.hidden), str(args.hidden)]
        argv += args.train_args.split()
    if args.epochs_per_chunk:
        argv += ["--epochs-per-chunk", str(args.epochs_per_chunk)]
    return argv + (["--quiet"] if args.quiet else [])


# The training processes running now (several with --jobs), so that a stopped
# reproduce.py stops them too.
_CHILDREN: set[subprocess.Popen] = set()
_CHILDREN_LOCK = threading.RLock()  # reentrant: the handler may interrupt a holder
# Set by the SIGTERM handler: no training process starts after it.
_STOPPING = threading.Event()


def run_child(cmd: list[str], label: str | None = None, env: dict | None = None) -> int:
    """Run ``cmd`` to its end; its exit code. With ``label`` each line it prints
    is prefixed by it (several processes share the terminal). After a SIGTERM it
    starts nothing and answers 128 + SIGTERM."""
    pipe = {} if label is None else dict(stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    with _CHILDREN_LOCK:  # the check and the start as one step against the handler
        if _STOPPING.is_set():
            return 128 + signal.SIGTERM
        proc = subprocess.Popen(cmd, env=env, text=True, bufsize=1, **pipe)
        _CHILDREN.add(proc)
    with proc:
        try:
            for line in proc.stdout if label is not None else ():
                print(f"{label}: {line}", end="", flush=True)
            proc.wait()
        finally:
            with _CHILDREN_LOCK:
                _CHILDREN.discard(proc)
    return proc.returncode


def stop_children(signum, _frame) -> None:
    """SIGTERM handler: end the training processes, then this one. Each child
    resumes from its last checkpoint on the next call; left running, it would go
    on writing a run folder that the next call resumes too."""
    with _CHILDREN_LOCK:
        _STOPPING.set()
        procs = list(_CHILDREN)
    for proc in procs:
        proc.terminate()
    deadline = time.monotonic() + 30  # one grace period for all, not one each
    for proc in procs:
        try:
            proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
    raise SystemExit(128 + signum)


def train_all(methods: list[str], jobs: int, train_one) -> None:
    """``train_one(method)`` for every method, ``jobs`` at once, in order. A stop
    (SIGTERM, or a method's failure) cancels the methods not started yet; the
    pool's plain exit would start each of them and wait for it to train."""
    pool = ThreadPoolExecutor(max_workers=jobs)
    try:
        for done in [pool.submit(train_one, m) for m in methods]:
            done.result()  # a failed method's SystemExit stops the command here
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def launch(argv: list[str], label: str | None = None, env: dict | None = None) -> int:
    """Run ``gemsjax train ARGV`` in a process of its own (the watchdog ends a
    stalled one, not this script); its exit code. With ``label`` each line it
    prints is prefixed by it."""
    return run_child([sys.executable, "-m", "gemsjax.cli", "train", *argv], label, env)


def child_env(jobs: int) -> dict | None:
    """The training processes' environment: with several at once, each takes its
    share of the accelerator's memory instead of JAX's default 75% (which would
    leave the second none); a fraction the user set is kept."""
    if jobs <= 1 or "XLA_PYTHON_CLIENT_MEM_FRACTION" in os.environ:
        return None
    return {**os.environ, "XLA_PYTHON_CLIENT_MEM_FRACTION": f"{0.9 / jobs:.3f}"}


def train_method(args, algo: str, run_dir: Path, log) -> float:
    """Train (or resume) one method; returns its seconds of training after
    compilation (the whole run's, see :func:`training_seconds`). A training
    process the watchdog stopped (a stalled call) is started once more, from its
    last checkpoint."""
    if (run_dir / AGENT).is_file():
        log(f"{algo}: done already ({run_dir})")
        return training_seconds(run_dir)
    label = algo if args.jobs > 1 else None
    for attempt in (1, 2):
        code = launch(train_argv(args, algo, run_dir), label, child_env(args.jobs))
        if code == 0:
            return training_seconds(run_dir)
        if code == WATCHDOG_EXIT and attempt == 1:
            log(f"{algo}: the watchdog stopped a stalled training call; resuming once")
            continue
        raise SystemExit(f"{algo}: training failed (exit code {code}); {run_dir} is kept")
    raise AssertionError("unreachable")


def run_seeds(rr) -> dict[str, int]:
    """Each method's seeds as its run was trained (a linked --field run may have
    other seeds than this call's --seeds)."""
    return {r.label: r.config.num_seeds for r in rr.runs}


def seeds_text(rr) -> str:
    seeds = run_seeds(rr)
    if len(set(seeds.values())) == 1:
        return f"{next(iter(seeds.values()))} seed(s) per method"
    return "seeds: " + ", ".join(f"{LABELS.get(m, m)} {n}" for m, n in seeds.items())


def report(args, rr, train_seconds: dict[str, float], agent_rows: list[dict]) -> str:
    paper = PAPER_TABLE1.get(args.env, {})
    paper_return = PAPER_RETURN.get(args.env, {})
    wins = stats.seed_scores(agent_rows, rr.trained)
    against = "the other methods"
    if rr.challengers:
        field = [m for m in rr.trained if m not in rr.challengers]
        against = (
            f"the field ({', '.join(LABELS.get(m, m) for m in field)}) for "
            f"{', '.join(LABELS.get(m, m) for m in rr.challengers)}; the field's rows are "
            "against those challengers"
        )
    lines = [
        f"# Reproduction on {args.env}",
        "",
        f"{seeds_text(rr)}, {args.steps:,} trained env steps per seed, "
        f"round robin over {args.games} games per pair (sides balanced, deterministic "
        "policies). Command: `python benchmarks/reproduce.py " + shlex.join(args.argv) + "`.",
        "",
        f"Mean Win:Tie:Lose % and return against {against} (the paper's Table 1 and"
        " Tables 2-3 layouts); ± is the standard deviation over a method's seeds; the"
        " interval is a bootstrap 95% interval of the mean win % over seeds.",
        "",
        "| method | ours W:T:L | win % 95% interval | paper W:T:L | ours return | paper return "
        "| training s after compiling |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in rr.trained:
        o = rr.overall[m]["vs_others"]
        ours = (
            f"{o['win']:.0f}±{o['win_std']:.0f} : {o['tie']:.0f}±{o['tie_std']:.0f} : "
            f"{o['loss']:.0f}±{o['loss_std']:.0f}"
        )
        p = paper.get(m)
        theirs = " : ".join(str(v) for v in p) if p else "–"
        lo, hi = stats.bootstrap_interval(wins[m]) if len(wins[m]) else (np.nan, np.nan)
        ret = f"{o['return']:.3g}±{o['return_std']:.2g}"
        paper_ret = f"{paper_return[m]:.3g}" if m in paper_return else "–"
        lines.append(
            f"| {LABELS.get(m, m)} | {ours} | [{lo:.0f}, {hi:.0f}] | {theirs} | {ret} | "
            f"{paper_ret} | {train_seconds.get(m, 0):.0f} |"
        )
    gems = rr.overall.get("gems", {}).get("vs_others")
    if gems and "gems" not in rr.challengers:
        lines += ["", "GEMS's win rate against each other method's, head to head:", ""]
        lines += ["| vs | GEMS win % | GEMS loss % |", "|---|---|---|"]
        gi = rr.methods.index("gems")
        for j, m in enumerate(rr.methods):
            if m == "gems" or m in rr.reference or np.isnan(rr.pair["win"][gi, j]):
                continue  # a reference, or a field method a field GEMS did not play
            lines.append(
                f"| {LABELS.get(m, m)} | {rr.pair['win'][gi, j]:.0f} | "
                f"{rr.pair['loss'][gi, j]:.0f} |"
            )
    lines += [
        "",
        "Full tables: `roundrobin.md`; heat map `heatmap.png`; curves `curves.png`;"
        " interim round robins (paper Figure 6) `interim.md`, `interim.png` (where"
        " played).",
    ]
    return "\n".join(lines) + "\n"


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--env", default="pong", choices=sorted(PAPER_TABLE1))
    ap.add_argument("--methods", nargs="+", default=list(PAPER_METHODS))
    ap.add_argument("--ablations", action="store_true", help="also train GEMS's ablations")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=None, help="default: the paper's budget")
    ap.add_argument("--scenarios", type=int, default=None)
    ap.add_argument("--envs-per-scenario", type=int, default=1)
    ap.add_argument("--hidden", type=int, default=None, help="width of both hidden layers")
    ap.add_argument("--games", type=int, default=200)
    ap.add_argument(
        "--epochs-per-chunk",
        type=int,
        default=None,
        help="epochs per compiled call (default: the trainer's, which keeps a chunk within "
        "one snapshot interval so that no interim mark is skipped)",
    )
    ap.add_argument(
        "--library-capacity",
        type=int,
        default=None,
        help="opponent library slots (default: every checkpoint)",
    )
    ap.add_argument(
        "--field",
        nargs="+",
        default=[],
        metavar="METHOD",
        help="methods of --out that --methods are compared against instead of among "
        "themselves (paper 5.3); tables in <out>/vs-field",
    )
    ap.add_argument(
        "--interim-games", type=int, default=None, help="games per pair at interim marks"
    )
    ap.add_argument(
        "--interim-marks",
        type=int,
        default=None,
        help="at most this many interim marks, spread (0: no interim round robins)",
    )
    ap.add_argument(
        "--learner", default="ppo", choices=("ppo", "sac", "paper"), help="every method's"
    )
    ap.add_argument(
        "--train-args",
        default="",
        help="more gemsjax train flags for every method, one string, e.g. "
        "'--epoch-steps 0 --genopt-prob 0.5'",
    )
    ap.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="methods trained at once, each in its own process (on a GPU one method's "
        "compiling and checkpoint writes then overlap another's training; each process "
        "takes 0.9/jobs of the accelerator's memory)",
    )
    ap.add_argument(
        "--max-games-per-call",
        type=int,
        default=None,
        help="most games in one compiled round-robin call: the pairs of a call are "
        "cached when it returns, so smaller calls resume a stopped round robin closer "
        "to where it stopped (default: the game's limit, ACM 4096; else 65536)",
    )
    ap.add_argument(
        "--train-only",
        action="store_true",
        help="train (or resume) the methods and stop before the round robin",
    )
    ap.add_argument("--out", default=None, help="default: runs/reproduce-<env>")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    args.argv = argv
    signal.signal(signal.SIGTERM, stop_children)
    args.steps = args.steps or PAPER_BUDGET.get(args.env, 7_000_000)
    if args.jobs < 1:
        ap.error(f"--jobs must be >= 1, got {args.jobs}")
    if args.max_games_per_call is not None and args.max_games_per_call < 1:
        ap.error(f"--max-games-per-call must be >= 1, got {args.max_games_per_call}")
    if args.interim_marks is not None and args.interim_marks < 0:
        ap.error(f"--interim-marks must be >= 0, got {args.interim_marks}")
    out = Path(args.out or f"runs/reproduce-{args.env}")
    out.mkdir(parents=True, exist_ok=True)
    methods = list(args.methods) + (list(ABLATIONS) if args.ablations else [])
    if both := sorted(set(methods) & set(args.field)):
        ap.error(f"{both} given both as --methods and as --field")
    field = list(args.field)
    for m in field:
        if not (out / m / AGENT).is_file():
            ap.error(f"--field {m}: {out / m} has no trained agent ({AGENT}); train it first")
    rr_out = out / "vs-field" if field else out
    rr_out.mkdir(exist_ok=True)

    t_start = time.perf_counter()

    def log(msg):
        print(f"[{time.perf_counter() - t_start:6.0f}s] {msg}", flush=True)

    # Wall seconds of each stage of this call (a resumed stage counts only this
    # call's part): where a reproduction's time goes besides training.
    wall = {}
    seconds = {}

    def train_one(algo):
        t0 = time.perf_counter()
        seconds[algo] = train_method(args, algo, out / algo, log)
        wall[f"{algo}_process"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    train_all(methods, args.jobs, train_one)
    wall = {k: wall[k] for k in (f"{a}_process" for a in methods)}  # methods' order
    seconds.update({m: training_seconds(out / m) for m in field})
    wall["training"] = time.perf_counter() - t0
    if args.train_only:
        log(f"trained {', '.join(methods)} into {out}; --train-only: no round robin")
        print(
            json.dumps({f"reproduce_{args.env}_wall_{k}_s": round(v, 1) for k, v in wall.items()})
        )
        return
    t0 = time.perf_counter()
    rr = tournament.round_robin(
        [(m, out / m) for m in field + methods],
        games=args.games,
        include_scripted=True,
        challengers=methods if field else (),
        cache=rr_out / "pair-cache",
        max_games_per_call=args.max_games_per_call,
        log=log,
    )
    output.write_results(rr, rr_out)
    wall["round_robin"] = time.perf_counter() - t0
    # Interim round robins at every snapshot mark (paper 4.3, Figure 6).
    marks = tournament.common_marks(rr.runs) if args.interim_marks != 0 else []
    if args.interim_marks != 0 and not marks:
        bare = [r.label for r in rr.runs if not ckpt.list_snapshots(r.path)]
        log(
            "no interim round robins: no snapshot mark is common to every run"
            + (f" ({', '.join(bare)} have no snapshots)" if bare else "")
        )
    if args.interim_marks is not None and len(marks) > args.interim_marks:
        pick = np.linspace(0, len(marks) - 1, args.interim_marks).round().astype(int)
        marks = [marks[i] for i in sorted(set(pick))]
    t0 = time.perf_counter()
    rrs = tournament.interim_round_robins(
        rr.runs,
        games=args.interim_games or args.games,
        marks=marks,
        challengers=rr.challengers,
        cache=rr_out / "pair-cache",
        log=log,
    )
    if rrs:
        final_mark = min(r.config.num_epochs * r.config.steps_per_epoch for r in rr.runs)
        output.write_interim(interim_rows(rrs, rr, final_mark), args.env, rr_out)
    wall["interim"] = time.perf_counter() - t0
    wall["total"] = time.perf_counter() - t_start
    log("wall s of this call: " + ", ".join(f"{k} {v:.0f}" for k, v in wall.items()))
    text = report(args, rr, seconds, stats.read_agent_rows(rr_out / "agents.csv"))
    (rr_out / "report.md").write_text(text)
    print(text)
    flat = {}
    seeds = run_seeds(rr)
    for m in rr.trained:
        o = rr.overall[m]["vs_others"]
        key = f"{m}_{args.env}_{args.steps // 1000}k_s{seeds[m]}"
        for k in ("win", "tie", "loss"):
            flat[f"{key}_rr_{k}_pct"] = round(o[k], 2)
        flat[f"{key}_train_s"] = round(seconds.get(m, 0.0), 1)
    for k, v in wall.items():
        flat[f"reproduce_{args.env}_wall_{k}_s"] = round(v, 1)
    print(json.dumps(flat))


if __name__ == "__main__":
    configure_runtime()  # the command line's CPU runtime settings, before JAX starts
    main()
