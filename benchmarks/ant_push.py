"""Can Ant sumo's push be found at all? A search over open-loop scripts for one ant
against a fixed opponent, with no learner in the loop.

    python benchmarks/ant_push.py                          # against the zero-action ant
    python benchmarks/ant_push.py --opponent scripted      # against the stance holder
    python benchmarks/ant_push.py --population 512 --iterations 30 --noise 0.1

Trained egos tie 85-95% of their Ant games and never beat an ant that stands
still (docs/games/ant_sumo.md). Whether that is the learner's failure or the
game's (contacts too weak, a ring too wide, 300 steps too short for a push) is
told by a search that needs no gradient: the cross-entropy method over a gait of
eight sinusoids (per motor an amplitude, a phase and an offset; one shared
frequency; 25 numbers), each candidate played for a whole game from the spawn
against the fixed opponent. The fitness is the game's own outcome first (a win
+100, a loss -100, both ants out on one step a tie, 0), then how far the opponent's torso got
from the centre (its largest radius over the game, x 10): a push that falls
short still ranks above standing still.

Prints, per iteration, the elite's mean fitness, the share of the population that
wins, ties and loses, and the best candidate's game; then the best script's
record over ``--eval-games`` games with the start noise of the game
(``reset_noise``, 0.1: the sides' hinge angles and velocities randomised), and one
flat JSON object on the last line. ``--out`` keeps the best script (.npy) and the
per-iteration rows (.csv).
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import envs_jax
from gemsjax.cli import configure_runtime

NU = 8
N_PARAMS = 3 * NU + 1  # amplitude, phase, offset per motor; one frequency
FREQ_RANGE = (0.5, 4.0)  # Hz: a gait cycle of 2 s to 0.25 s (an agent step is 0.015 s)


def script_actions(params: jax.Array, steps: int, dt: float) -> jax.Array:
    """``[steps, 8]`` controls in [-1, 1] of one candidate ``[25]``."""
    amp = jnp.abs(params[:NU])
    phase = params[NU : 2 * NU] * jnp.pi
    offset = params[2 * NU : 3 * NU]
    lo, hi = FREQ_RANGE
    freq = lo + (hi - lo) * jax.nn.sigmoid(params[-1])
    t = jnp.arange(steps, dtype=jnp.float32)[:, None] * dt
    return jnp.clip(amp * jnp.sin(2 * jnp.pi * freq * t + phase) + offset, -1.0, 1.0)


def make_play(env, opponent: str, steps: int):
    """``play(key, params) -> (outcome, opp_max_radius, own_max_radius)``: one game of
    the script (ant 0) against the fixed opponent (ant 1), stopping at the first loss.
    ``outcome``: +1 the opponent lost alone, -1 the script's ant lost alone, 0 else."""
    dt = env.timestep * env.substeps  # one agent step

    def opp_action(obs):
        if opponent == "zero":
            return jnp.zeros(NU)
        return env.scripted_action(obs)

    def play(key, params):
        acts = script_actions(params, steps, dt)
        psi = jnp.zeros(1)  # the script controls ant 0
        state, obs = env.reset(key, psi)

        def radii(qpos):  # each torso's distance from the ring's centre
            return jnp.sqrt(jnp.sum(qpos.reshape(2, -1)[:, :2] ** 2, axis=-1))

        def body(carry, a):
            state, obs, done, outcome, r_opp, r_own = carry
            action = jnp.stack([a, opp_action(obs[1])])
            new, obs2, _, end, info = env.step(key, state, action)  # the key is unused
            radius = radii(new.qpos)
            live = ~done
            outcome = jnp.where(live & info["terminated"], info["outcome"], outcome)
            r_opp = jnp.where(live, jnp.maximum(r_opp, radius[1]), r_opp)
            r_own = jnp.where(live, jnp.maximum(r_own, radius[0]), r_own)
            keep = lambda x, y: jnp.where(done, x, y)  # noqa: E731  freeze after the end
            state = jax.tree.map(keep, state, new)
            obs = keep(obs, obs2)
            return (state, obs, done | end, outcome, r_opp, r_own), None

        r0 = radii(state.qpos)
        init = (state, obs, jnp.array(False), jnp.array(0.0), r0[1], r0[0])
        (_, _, _, outcome, r_opp, r_own), _ = jax.lax.scan(body, init, acts)
        return outcome, r_opp, r_own

    return play


def fitness(outcome, r_opp):
    return 100.0 * outcome + 10.0 * jnp.minimum(r_opp, 3.0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--opponent", choices=["zero", "scripted"], default="zero")
    ap.add_argument("--population", type=int, default=256)
    ap.add_argument("--elite", type=int, default=32)
    ap.add_argument("--iterations", type=int, default=40)
    ap.add_argument(
        "--noise",
        type=float,
        default=0.0,
        help="the game's reset_noise during the search (0: the fixed spawn)",
    )
    ap.add_argument("--eval-games", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    if not 0 < args.elite <= args.population:
        ap.error("--elite must be in 1..--population")
    if args.iterations < 1 or args.eval_games < 1:
        ap.error("--iterations and --eval-games must be positive")
    configure_runtime()  # the command line's CPU runtime settings, before JAX starts

    search_env = envs_jax.make("ant_sumo", reset_noise=args.noise)
    eval_env = envs_jax.make("ant_sumo")
    steps = search_env.max_steps
    play_pop = jax.jit(jax.vmap(make_play(search_env, args.opponent, steps)))
    play_eval = jax.jit(jax.vmap(make_play(eval_env, args.opponent, steps), in_axes=(0, None)))

    key = jax.random.key(args.seed)
    mean = jnp.zeros(N_PARAMS)
    std = jnp.full(N_PARAMS, 0.6)
    rows, best = [], (-np.inf, None)  # (fitness, parameters) of the best gait so far
    t0 = time.time()
    print(
        f"{'iter':>4} {'elite fit':>9} {'win':>5} {'tie':>5} {'loss':>5} "
        f"{'best opp r':>10} {'best outcome':>12} {'s':>6}"
    )
    for it in range(args.iterations):
        key, k_pop, k_game = jax.random.split(key, 3)
        pop = mean + std * jax.random.normal(k_pop, (args.population, N_PARAMS))
        keys = jax.random.split(k_game, args.population)
        outcome, r_opp, r_own = play_pop(keys, pop)
        fit = fitness(outcome, r_opp)
        order = jnp.argsort(-fit)
        elite = pop[order[: args.elite]]
        mean, std = elite.mean(0), elite.std(0) + 0.02  # a floor keeps the search alive
        out = np.asarray(outcome)
        i = int(order[0])
        row = {
            "iteration": it,
            "elite_fitness": float(fit[order[: args.elite]].mean()),
            "win": float((out > 0).mean()),
            "tie": float((out == 0).mean()),
            "loss": float((out < 0).mean()),
            "best_opp_radius": float(r_opp[i]),
            "best_outcome": float(out[i]),
            "seconds": time.time() - t0,
        }
        rows.append(row)
        if float(fit[i]) > best[0]:
            best = (float(fit[i]), np.asarray(pop[i]))
        print(
            f"{it:4d} {row['elite_fitness']:9.1f} {row['win']:5.2f} {row['tie']:5.2f} "
            f"{row['loss']:5.2f} {row['best_opp_radius']:10.2f} {row['best_outcome']:12.0f} "
            f"{row['seconds']:6.0f}",
            flush=True,
        )

    params = jnp.asarray(best[1])
    keys = jax.random.split(jax.random.key(args.seed + 1), args.eval_games)
    outcome, r_opp, _ = play_eval(keys, params)
    out = np.asarray(outcome)
    record = {
        k: float(v)
        for k, v in (
            ("win", (out > 0).mean()),
            ("tie", (out == 0).mean()),
            ("loss", (out < 0).mean()),
        )
    }
    print(
        f"\nbest script against the {args.opponent} ant, {args.eval_games} games with the "
        f"game's start noise: W:T:L {100 * record['win']:.0f} : {100 * record['tie']:.0f} : "
        f"{100 * record['loss']:.0f}, opponent's largest radius median "
        f"{float(np.median(np.asarray(r_opp))):.2f} (ring {eval_env.ring_radius})"
    )
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        np.save(args.out / "best_script.npy", best[1])
        with open(args.out / "search.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    summary = {
        "ant_push_opponent": args.opponent,
        "ant_push_population": args.population,
        "ant_push_iterations": args.iterations,
        "ant_push_search_noise": args.noise,
        "ant_push_search_best_win_share": max(r["win"] for r in rows),
        "ant_push_search_best_opp_radius": max(r["best_opp_radius"] for r in rows),
        "ant_push_eval_win": record["win"],
        "ant_push_eval_tie": record["tie"],
        "ant_push_eval_loss": record["loss"],
        "ant_push_seconds": time.time() - t0,
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
