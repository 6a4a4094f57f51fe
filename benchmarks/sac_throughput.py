"""SAC's cost inside the league loop: GEMS+SAC against SAC's updates alone, at the
same network, batch and card.

    python benchmarks/sac_throughput.py                        # the paper's settings
    python benchmarks/sac_throughput.py --seeds 1 10
    python benchmarks/sac_throughput.py --scenarios 8 --ratio 0.05 --updates 200   # a CPU

Three measurements per seed count, each after compilation, best of ``--repeats``:

- **anchor**: the update of ``benchmarks/anchors/bench_sac.py`` (a minimal SAC of
  the same network and batch written without gemsjax: observations 12, actions
  2) in the same scan, in this process (``--skip-anchor`` leaves it out);
- **updates only**: :meth:`gemsjax.learners.SAC.update_step` (twin Q, targets,
  squashed actor, temperature) in one ``lax.scan`` of ``--updates`` steps,
  sampling ``--batch`` transitions from a filled device buffer of ``--replay``,
  vmapped over seeds: the floor our SAC of this network and batch can reach;
- **GEMS+SAC**: one compiled epoch of the trainer (``--scenarios`` envs of
  ``--env``, a rollout of ``--rollout-len`` steps then ``ratio x rollout_len x
  scenarios`` updates, ``ceil(max_steps / rollout_len)`` times, the curriculum step
  and the library write) with ``--ratio`` gradient steps per env step (the paper's
  1).

"updates/s" is sequential gradient steps per second per seed; for GEMS+SAC it is
the epoch's updates over its time, games, opponents and curriculum included, so
its ratio to the updates-only figure ("of ours") says what the league costs on
top, and its ratio to the anchor's ("of anchor") is the share the reach is stated
in. Prints a table, then one flat JSON object on the last line.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

import envs_jax
from gemsjax import trainer
from gemsjax.cli import configure_runtime
from gemsjax.config import SACConfig, TrainConfig, resolve
from gemsjax.learners import SAC, replay


def updates_only(
    env: str, sac_cfg: SACConfig, seeds: int, updates: int, repeats: int, unroll: int = 1
):
    """Sequential updates/s per seed of SAC alone on a filled buffer."""
    spec = envs_jax.make(env).spec
    sac = SAC(sac_cfg, spec.act_dim, env_steps_per_rollout=1)
    n = sac_cfg.replay_size

    def init(key):
        k1, k2, k3 = jax.random.split(key, 3)
        state = sac.init(k1, spec.obs_dim)
        data = {
            "obs": jax.random.normal(k2, (n, spec.obs_dim)),
            "action": jax.random.uniform(k3, (n, spec.act_dim), minval=-1, maxval=1),
            "reward": jax.random.normal(k3, (n,)),
            "next_obs": jax.random.normal(k3, (n, spec.obs_dim)),
            "terminated": jnp.zeros((n,)),
        }
        full = jnp.int32(n)
        return state, replay.Replay(data, jnp.int32(0), full, full)

    def run(state, buf, key):
        def body(carry, k):
            params, opt = carry
            k_s, k_u = jax.random.split(k)
            params, opt, _ = sac.update_step(
                params, opt, replay.sample(buf, k_s, sac_cfg.batch_size), k_u
            )
            return (params, opt), None

        (params, _), _ = jax.lax.scan(
            body, (state.params, state.opt_state), jax.random.split(key, updates), unroll=unroll
        )
        return params

    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    state, buf = jax.jit(jax.vmap(init))(keys)
    return _updates_per_s(run, (state, buf, keys), updates, repeats)


def _updates_per_s(run, args, updates: int, repeats: int):
    """``(updates/s per seed, compile s)`` of ``vmap(run)(*args)``, a scan of
    ``updates`` sequential updates per seed: the best of ``repeats`` calls after
    the compile and a first call."""
    t0 = time.perf_counter()
    fn = jax.jit(jax.vmap(run)).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(fn(*args))
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return updates / best, compile_s


def _load_anchor():
    """benchmarks/anchors/bench_sac.py as a module (it is a script, not a package)."""
    path = Path(__file__).resolve().parent / "anchors" / "bench_sac.py"
    spec = importlib.util.spec_from_file_location("bench_sac", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its flax modules are dataclasses, which look it up
    spec.loader.exec_module(module)
    return module


def anchor_updates(seeds: int, updates: int, batch: int, buffer_size: int, repeats: int):
    """Sequential updates/s per seed of the minimal SAC anchor, timed as
    :func:`updates_only` times ours (in this process, on this card)."""
    anchor = _load_anchor()

    def run(state, buffer, key):
        def body(st, k):
            return anchor.sac_update(st, buffer, k, batch), None

        return jax.lax.scan(body, state, jax.random.split(key, updates))[0]

    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    state, buffer = jax.jit(jax.vmap(lambda k: anchor.init(k, buffer_size)))(keys)
    return _updates_per_s(run, (state, buffer, keys), updates, repeats)[0]


def gems_sac(cfg: TrainConfig, repeats: int):
    """``(updates/s per seed, trained env steps/s per seed, compile s)`` of one epoch."""
    learner = trainer.make_learner(cfg)
    states = trainer.init_states(learner, range(cfg.num_seeds))
    t0 = time.perf_counter()
    fn = trainer.make_chunk(learner, 1).lower(states).compile()
    compile_s = time.perf_counter() - t0
    states, m = fn(states)
    jax.block_until_ready(m)
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        states, m = fn(states)
        jax.block_until_ready(m)
        best = min(best, time.perf_counter() - t0)
    updates = learner.explorer.updates * cfg.rollouts_per_epoch
    return updates / best, cfg.steps_per_epoch / best, compile_s


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--env", default="pong")
    ap.add_argument("--seeds", nargs="+", type=int, default=[1])
    ap.add_argument("--scenarios", type=int, default=200, help="envs (paper Table 9: 200)")
    ap.add_argument("--rollout-len", type=int, default=50, help="vector steps between updates")
    ap.add_argument("--ratio", type=float, default=1.0, help="gradient steps per env step")
    ap.add_argument("--batch", type=int, default=256, help="paper Table 8: 256")
    ap.add_argument("--hidden", type=int, default=256, help="width of 2 layers (paper: 256)")
    ap.add_argument("--replay", type=int, default=1_000_000, help="paper Table 8: 1e6")
    ap.add_argument("--updates", type=int, default=5000, help="updates-only scan length")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument(
        "--scan-unroll", type=int, default=1, help="gradient steps per loop trip (both rows)"
    )
    ap.add_argument("--skip-gems", action="store_true", help="the updates-only row alone")
    ap.add_argument(
        "--skip-anchor", action="store_true", help="leave out benchmarks/anchors/bench_sac.py's row"
    )
    args = ap.parse_args(argv)
    sac_cfg = SACConfig(
        hidden=(args.hidden, args.hidden),
        activation="relu",
        batch_size=args.batch,
        replay_size=args.replay,
        updates_per_step=args.ratio,
    )
    dev = f"{jax.devices()[0].device_kind} x{jax.device_count()}"
    print(
        f"device: {dev}; {args.env}, SAC 2x{args.hidden}, batch {args.batch}, "
        f"replay {args.replay:,}, {args.scan_unroll} update(s) a loop trip"
    )
    print(
        f"{'what':<34}{'seeds':>6}{'updates/s/seed':>16}{'env steps/s/seed':>18}"
        f"{'of ours':>10}{'of anchor':>11}{'compile s':>11}"
    )
    out = {}
    tag = f"{args.env}_sac_2x{args.hidden}_b{args.batch}"
    if args.scan_unroll > 1:
        tag += f"_u{args.scan_unroll}"
    for s in args.seeds:
        floor, comp = updates_only(
            args.env, sac_cfg, s, args.updates, args.repeats, args.scan_unroll
        )
        out[f"sac_updates_only_{tag}_s{s}_updates_per_s_per_seed"] = round(floor)
        anchor = math.nan
        if not args.skip_anchor:
            anchor = anchor_updates(s, args.updates, args.batch, args.replay, args.repeats)
            out[f"anchor_sac_2x256_b{args.batch}_s{s}_updates_per_s_per_seed"] = round(anchor)
            print(
                f"{'anchor SAC (bench_sac.py)':<34}{s:>6}{anchor:>16,.0f}{'-':>18}"
                f"{anchor / floor:>10.2f}{1.0:>11.2f}{'-':>11}",
                flush=True,
            )
        print(
            f"{'SAC updates only (ours)':<34}{s:>6}{floor:>16,.0f}{'-':>18}{1.0:>10.2f}"
            f"{floor / anchor:>11.2f}{comp:>11.1f}",
            flush=True,
        )
        if args.skip_gems:
            continue
        cfg = resolve(
            TrainConfig(
                env=args.env,
                algo="gems",
                learner="sac",
                sac=sac_cfg,
                scenarios=args.scenarios,
                num_seeds=s,
                rollout_len=args.rollout_len,
                epoch_steps=0,  # the epoch of the docstring: every scenario's whole episode
                library_capacity=64,
                scan_unroll=args.scan_unroll,
                quiet=True,
            )
        )
        ups, eps, comp = gems_sac(cfg, args.repeats)
        what = f"GEMS+SAC {args.scenarios} envs, ratio {args.ratio:g}"
        print(
            f"{what:<34}{s:>6}{ups:>16,.0f}{eps:>18,.0f}{ups / floor:>10.2f}"
            f"{ups / anchor:>11.2f}{comp:>11.1f}",
            flush=True,
        )
        out[f"gems_{tag}_r{args.ratio:g}_s{s}_updates_per_s_per_seed"] = round(ups)
        out[f"gems_{tag}_r{args.ratio:g}_s{s}_trained_env_steps_per_s_per_seed"] = round(eps)
        out[f"gems_{tag}_r{args.ratio:g}_s{s}_share_of_updates_only"] = round(ups / floor, 3)
        if not args.skip_anchor:
            out[f"gems_{tag}_r{args.ratio:g}_s{s}_share_of_anchor"] = round(ups / anchor, 3)
    print(json.dumps(out))


if __name__ == "__main__":
    configure_runtime()  # the command line's CPU runtime settings, before JAX starts
    main()
