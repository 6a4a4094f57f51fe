"""Trained env-steps/s of GEMS and of plain self-play PPO, same trainer, same
settings, after compilation. PPO defaults here match the anchor
(../shared/anchors/bench_pong_ppo.py: 4 passes x 4 minibatches).

    python benchmarks/train_throughput.py                      # CPU defaults
    python benchmarks/train_throughput.py --sizes 256x16 1024x64 --hidden 64 256

A measurement is one compiled epoch (``scenarios x envs`` envs, ``rollout_len x
rollouts`` steps, a PPO update per rollout, the curriculum step and the library
write) timed over ``--repeats`` calls, best kept. "Trained env steps" count every
env step whose ego transition goes into PPO. ``--full-library`` also times GEMS
with a library filled to capacity (the cost of a growing library). Compare with
../shared/anchors/bench_pong_ppo.py on the same machine. Prints a table, then one
flat JSON object on the last line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp

from gemsjax import trainer
from gemsjax.config import PPOConfig, TrainConfig, resolve


def measure(cfg: TrainConfig, repeats: int, full_library: bool = False):
    learner = trainer.make_learner(cfg)
    states = trainer.init_states(learner, range(cfg.num_seeds))
    if full_library:
        lib = states.library
        cap = lib.capacity
        full = jnp.full_like(lib.size, cap)
        states = dataclasses.replace(
            states, library=dataclasses.replace(lib, size=full, added=full)
        )
        # re-draw the curriculum so that opponents span the whole library
        keys = jax.random.split(jax.random.PRNGKey(1), cfg.num_seeds)
        cur = jax.vmap(learner.curriculum.init)(keys, states.library)
        states = dataclasses.replace(states, curriculum=cur)
        states = jax.tree.map(jnp.copy, states)  # fresh buffers: the chunk donates them
    t0 = time.perf_counter()
    fn = trainer.make_chunk(learner, 1).lower(states).compile()
    compile_s = time.perf_counter() - t0
    states, m = fn(states)
    jax.block_until_ready(m)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        states, m = fn(states)
        jax.block_until_ready(m)
        best = min(best, time.perf_counter() - t0)
    steps = cfg.steps_per_epoch * cfg.num_seeds
    return steps / best, best, compile_s


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--env", default="pong")
    ap.add_argument("--algos", nargs="+", default=["gems", "selfplay"])
    ap.add_argument("--sizes", nargs="+", default=["256x16"], help="SCENARIOSxENVS[xSEEDS]")
    ap.add_argument("--hidden", nargs="+", type=int, default=[64, 256], help="widths of 2 layers")
    ap.add_argument("--rollout-len", type=int, default=100)
    ap.add_argument("--rollouts", type=int, default=3)
    ap.add_argument("--update-epochs", type=int, default=4, help="PPO passes (anchor: 4)")
    ap.add_argument("--minibatches", type=int, default=4, help="PPO minibatches (anchor: 4)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--full-library", action="store_true", help="also time a full library")
    args = ap.parse_args(argv)
    print(f"device: {jax.devices()[0].device_kind} x{jax.device_count()}")
    head = ("method", "net", "batch", "lib", "steps/s", "epoch s", "compile s")
    print("".join(f"{h:>{w}}" for h, w in zip(head, (10, 7, 14, 6, 14, 9, 11), strict=True)))
    out = {}
    for size in args.sizes:
        parts = [int(x) for x in size.split("x")]
        m, e, s = (parts + [1])[:3]
        for h in args.hidden:
            for algo in args.algos:
                libs = [False, True] if (args.full_library and algo == "gems") else [False]
                for full in libs:
                    cfg = resolve(
                        TrainConfig(
                            env=args.env,
                            algo=algo,
                            scenarios=m,
                            envs_per_scenario=e,
                            num_seeds=s,
                            rollout_len=args.rollout_len,
                            rollouts_per_epoch=args.rollouts,
                            quiet=True,
                            ppo=PPOConfig(
                                hidden=(h, h),
                                update_epochs=args.update_epochs,
                                num_minibatches=args.minibatches,
                            ),
                        )
                    )
                    rate, epoch_s, comp = measure(cfg, args.repeats, full)
                    tag = f"{algo}_{args.env}_2x{h}_m{m}e{e}s{s}" + ("_fulllib" if full else "")
                    out[f"{tag}_trained_env_steps_per_s"] = round(rate)
                    lib = cfg.library_capacity if full else 1
                    print(
                        f"{algo:<10}{'2x' + str(h):>7}{f'{m}x{e}x{s}':>14}{lib:>6}"
                        f"{rate:>14,.0f}{epoch_s:>9.2f}{comp:>11.1f}",
                        flush=True,
                    )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
