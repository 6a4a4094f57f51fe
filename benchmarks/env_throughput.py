"""Env-steps/s of every pure-JAX game with random actions, after compilation.

    python benchmarks/env_throughput.py                 # batches 1024 and 4096
    python benchmarks/env_throughput.py --batches 256 1024 --games pong

Each measurement: jitted, vmapped auto-reset envs stepped with ``lax.scan`` for
``--steps`` steps with uniform random actions drawn inside the scan; the best of
``--repeats`` timed calls after one compile call. Compare side by side with
../shared/anchors/bench_pong.py and bench_jaxmarl_mpe.py on the same machine.
Prints a table, then one flat JSON object on the last line.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp

import envs_jax

DEFAULT_GAMES = ("pong", "volley", "simple_adversary")


def make_rollout(env, batch: int, steps: int):
    spec = env.spec
    wrapped = envs_jax.AutoReset(env)
    step = jax.vmap(wrapped.step)

    def run(key):
        k_psi, k_reset, key = jax.random.split(key, 3)
        psi = spec.sample_psi(k_psi, (batch,))
        state, obs = jax.vmap(wrapped.reset)(jax.random.split(k_reset, batch), psi)

        def body(carry, k):
            state, acc = carry
            k_a, k_s = jax.random.split(k)
            act = jax.random.uniform(
                k_a, (batch, spec.num_agents, spec.act_dim), minval=-1.0, maxval=1.0
            )
            state, obs, r, d, info = step(jax.random.split(k_s, batch), state, act)
            return (state, acc + r.sum() + d.sum()), None

        (state, acc), _ = jax.lax.scan(body, (state, jnp.zeros(())), jax.random.split(key, steps))
        return acc

    return jax.jit(run)


def measure(env, batch: int, steps: int, repeats: int) -> tuple[float, float]:
    fn = make_rollout(env, batch, steps)
    t0 = time.perf_counter()
    jax.block_until_ready(fn(jax.random.PRNGKey(0)))
    compile_s = time.perf_counter() - t0
    best = float("inf")
    for i in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(jax.random.PRNGKey(i + 1)))
        best = min(best, time.perf_counter() - t0)
    return batch * steps / best, compile_s


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--games", nargs="+", default=list(DEFAULT_GAMES))
    ap.add_argument("--batches", nargs="+", type=int, default=[1024, 4096])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    results = {}
    print(f"device: {jax.devices()[0].device_kind} x{jax.device_count()}")
    print(f"{'game':<18}{'batch':>8}{'env-steps/s':>16}{'compile s':>12}")
    for game in args.games:
        env = envs_jax.make(game)
        for b in args.batches:
            rate, comp = measure(env, b, args.steps, args.repeats)
            results[f"{game}_b{b}_env_steps_per_s"] = round(rate)
            print(f"{game:<18}{b:>8}{rate:>16,.0f}{comp:>12.1f}", flush=True)
    print(json.dumps(results))


if __name__ == "__main__":
    main()
