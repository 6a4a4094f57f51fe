"""PSRO's evaluation games: one generation's payoff row against a filled library.

After every generation PSRO plays its newest checkpoint against every filled
library slot, ``match_times`` games each (paper Table 9: 30 for Pong), in calls
of ``eval_chunk * 2**i`` slots up to ``eval_max_chunk`` (the curriculum's
options, ``gemsjax.curricula.psro``). At the paper's schedule a 7e6-step Pong
run fills 701 slots, so the row's cost, summed over the run's generations,
decides PSRO's wall time. This times the row (``PSRO.payoff_row``, vmapped over
seeds as training runs it) at several library sizes for several call plans, with
the run's actor (the game's network, or ``--hidden``), on whatever device JAX
has. Each plan compiles once (the library size is data); the times are the
median of ``--repeats`` calls after one warm-up call. Prints a table, then one
flat JSON object on its last line (``psro_eval_pong_s10_l700_c64_m64_s``...).

    python benchmarks/psro_eval.py                       # Pong, 10 seeds, the defaults
    python benchmarks/psro_eval.py --plans 16 16:64 --sizes 16 64 --seeds 2   # a CPU check
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import jax
import jax.numpy as jnp

from gemsjax import library, trainer
from gemsjax.cli import configure_runtime
from gemsjax.config import TrainConfig, resolve
from gemsjax.learners.ppo import PPOConfig


def _plan(text: str) -> tuple[int, int]:
    lo, _, hi = text.partition(":")
    return int(lo), int(hi or lo)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", default="pong")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--capacity", type=int, default=701, help="library slots (Pong at 7e6: 701)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 256, 700], help="filled slots")
    ap.add_argument(
        "--plans",
        nargs="+",
        default=["64", "64:1024"],
        help="eval_chunk[:eval_max_chunk] of each plan",
    )
    ap.add_argument("--hidden", type=int, default=None, help="hidden width (default: the game's)")
    ap.add_argument("--match-times", type=int, default=None, help="default: the game's (Table 9)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    configure_runtime()
    if any(s < 1 or s > args.capacity for s in args.sizes):
        ap.error(f"--sizes must be within 1..{args.capacity}")
    plans = [_plan(p) for p in args.plans]

    rows, flat = [], {}
    for chunk, widest in plans:
        options = [f"eval_chunk={chunk}", f"eval_max_chunk={widest}"]
        if args.match_times:
            options.append(f"match_times={args.match_times}")
        kw = {"ppo": PPOConfig(hidden=(args.hidden, args.hidden))} if args.hidden else {}
        cfg = resolve(
            TrainConfig(
                env=args.env,
                algo="psro",
                num_seeds=args.seeds,
                library_capacity=args.capacity,
                algo_options=tuple(options),
                **kw,
            )
        )
        learner = trainer.make_learner(cfg)
        cur = learner.curriculum
        keys = jax.random.split(jax.random.PRNGKey(0), args.seeds)
        obs = jnp.zeros((1, learner.env.spec.obs_dim))
        params = jax.vmap(lambda k, obs=obs, learner=learner: learner.actor.init(k, obs))(keys)
        libs = jax.vmap(lambda p: library.init_library(p, args.capacity))(params)
        slot = jnp.zeros((args.seeds,), jnp.int32)
        t0 = time.perf_counter()
        row = jax.jit(jax.vmap(cur.payoff_row)).lower(keys, libs, slot).compile()
        compile_s = time.perf_counter() - t0
        for size in args.sizes:
            count = jnp.full((args.seeds,), size, jnp.int32)
            filled = libs.replace(size=count, added=count)
            row(keys, filled, slot).block_until_ready()
            times = []
            for _ in range(args.repeats):
                t = time.perf_counter()
                row(keys, filled, slot).block_until_ready()
                times.append(time.perf_counter() - t)
            s = statistics.median(times)
            games = args.seeds * size * cur.match_times
            steps = games * learner.env.spec.max_steps
            n = len(cur.calls(size, args.capacity))
            rows.append((chunk, widest, size, n, games, s, steps / s, compile_s))
            key = f"psro_eval_{args.env}_s{args.seeds}_l{size}_c{chunk}_m{widest}"
            flat[f"{key}_s"] = round(s, 5)
            flat[f"{key}_calls"] = n

    device = jax.devices()[0].device_kind
    print(f"device: {device}; {args.env}, {args.seeds} seeds, capacity {args.capacity}")
    print("| eval_chunk | eval_max_chunk | filled slots | calls | games | row s | game-steps/s "
          "| compile s |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for chunk, widest, size, n, games, s, rate, comp in rows:
        print(f"| {chunk} | {widest} | {size} | {n} | {games:,} | {s:.4f} | {rate / 1e6:.1f}M "
              f"| {comp:.1f} |")  # fmt: skip
    print(json.dumps(flat))
    return flat


if __name__ == "__main__":
    main()
