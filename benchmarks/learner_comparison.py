"""The learner's effect: the same curriculum method trained with PPO and with SAC at
equal trained env steps, then every seed's final agent against the game's
reference players (random, zero-action, scripted), sides balanced.

    python benchmarks/learner_comparison.py --envs pong volley --steps 1000000 --seeds 5
    python benchmarks/learner_comparison.py --envs pong --steps 60000 --seeds 2 \\
        --scenarios 32 --sac-ratio 0.1 --hidden 64        # a CPU-sized check

Each (game, learner) is one run folder under ``--out`` (``<env>-<learner>``),
trained with every seed vmapped in one program and finished by the run's own
final report (final.json: ``--games`` games per reference player and seed). A
folder that already holds final.json is read, not retrained, so the command
resumes where a cut-off call stopped. Prints per game and learner the mean
win/tie/loss percentages over seeds, the spread of the win-minus-loss margin
(its standard deviation and a bootstrap 95% interval over seeds) and the wall
time; then one flat JSON object on the last line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from gemsjax.cli import configure_runtime
from gemsjax.config import PPOConfig, SACConfig, TrainConfig
from gemsjax.evaluation.stats import bootstrap_interval
from gemsjax.run import train


def run_one(args, env: str, learner: str) -> tuple[dict, float | None]:
    out = Path(args.out) / f"{env}-{learner}"
    final = out / "final.json"
    if final.is_file():
        return json.loads(final.read_text()), None
    hidden = None if args.hidden is None else (args.hidden, args.hidden)
    cfg = TrainConfig(
        env=env,
        algo=args.algo,
        learner=learner,
        steps=args.steps,
        num_seeds=args.seeds,
        scenarios=args.scenarios,
        final_games=args.games,
        epochs_per_chunk=args.epochs_per_chunk,
        snapshot_every=0,
        out=str(out),
        quiet=args.quiet,
        ppo=PPOConfig(hidden=hidden),
        sac=SACConfig(hidden=hidden, updates_per_step=args.sac_ratio),
    )
    if out.exists() and (out / "checkpoint.msgpack").exists():
        cfg = dataclasses.replace(cfg, out=None, resume=str(out))
    t0 = time.perf_counter()
    train(cfg)
    return json.loads(final.read_text()), time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--envs", nargs="+", default=["pong", "volley"])
    ap.add_argument("--learners", nargs="+", default=["ppo", "sac"])
    ap.add_argument("--algo", default="gems")
    ap.add_argument("--steps", type=int, default=1_000_000, help="trained env steps per seed")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--scenarios", type=int, default=None, help="default: the game's (200)")
    ap.add_argument("--hidden", type=int, default=None, help="default: the game's (256)")
    ap.add_argument("--sac-ratio", type=float, default=1.0, help="SAC updates per env step")
    ap.add_argument("--games", type=int, default=200, help="final games per player and seed")
    ap.add_argument("--epochs-per-chunk", type=int, default=10)
    ap.add_argument("--out", default="runs/learner-comparison")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    rows, out = [], {}
    for env in args.envs:
        for learner in args.learners:
            final, wall = run_one(args, env, learner)
            rows.append((env, learner, final, wall))
    print(
        f"\n{args.algo}, {args.steps:,} trained env steps per seed, {args.seeds} seeds, "
        f"SAC at {args.sac_ratio:g} updates per env step, {args.games} games per player and seed"
    )
    head = f"{'game':<9}{'learner':<8}{'opponent':<10}{'W:T:L % (mean)':>16}"
    print(head + f"{'W-L sd':>8}{'W-L 95% CI':>16}{'wall s':>8}")
    for env, learner, final, wall in rows:
        for opp in final["opponents"]:
            t = final["trained"][opp]
            margin = [s["win"] - s["loss"] for s in t["per_seed"]]
            lo, hi = bootstrap_interval(margin)
            wtl = f"{t['win']:.0f}:{t['tie']:.0f}:{t['loss']:.0f}"
            took = "-" if wall is None else f"{wall:.0f}"
            print(
                f"{env:<9}{learner:<8}{opp:<10}{wtl:>16}{np.std(margin):>8.1f}"
                f"{f'[{lo:.0f}, {hi:.0f}]':>16}{took:>8}"
            )
            tag = f"{args.algo}_{env}_{learner}_{args.steps // 1000}k_vs_{opp}"
            out[f"{tag}_win_pct"] = round(t["win"], 2)
            out[f"{tag}_loss_pct"] = round(t["loss"], 2)
            out[f"{tag}_margin_ci_low"] = round(lo, 2)
            out[f"{tag}_margin_ci_high"] = round(hi, 2)
    print(json.dumps(out))


if __name__ == "__main__":
    configure_runtime()  # the command line's CPU runtime settings, before JAX starts
    main()
