"""Does the ego learn? Train GEMS on a game, then play the trained ego against a
random player and the game's scripted player (ball tracking for Pong and Volley,
goal seeking for SimpleAdversary) over many random scenarios, sides balanced.

    python benchmarks/learning.py --env pong --steps 2000000
    python benchmarks/learning.py --env volley --steps 2000000 --games 400

Prints a table of Win:Tie:Lose per opponent for the untrained and the trained ego,
then one flat JSON object on the last line. The run folder is kept (``--out``).
"""

from __future__ import annotations

import argparse
import json
import time

import jax

from gemsjax import evaluation, load_agent, trainer
from gemsjax.config import PPOConfig, TrainConfig, resolve
from gemsjax.run import train


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--env", default="pong")
    ap.add_argument("--algo", default="gems")
    ap.add_argument("--steps", type=int, default=2_000_000)
    ap.add_argument("--hidden", type=int, default=256, help="width of the 2 hidden layers")
    ap.add_argument("--scenarios", type=int, default=None)
    ap.add_argument("--envs-per-scenario", type=int, default=1)
    ap.add_argument("--rollout-len", type=int, default=None)
    ap.add_argument("--update-epochs", type=int, default=8)
    ap.add_argument("--ent-coef", type=float, default=0.0)
    ap.add_argument("--games", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="run folder (default runs/learning-<env>-<time>)")
    args = ap.parse_args(argv)
    out = args.out or f"runs/learning-{args.env}-{time.strftime('%Y%m%d-%H%M%S')}"
    cfg = TrainConfig(
        env=args.env,
        algo=args.algo,
        steps=args.steps,
        seed=args.seed,
        scenarios=args.scenarios,
        envs_per_scenario=args.envs_per_scenario,
        rollout_len=args.rollout_len,
        out=out,
        epochs_per_chunk=10,
        ppo=PPOConfig(
            hidden=(args.hidden, args.hidden),
            update_epochs=args.update_epochs,
            ent_coef=args.ent_coef,
        ),
    )
    t0 = time.perf_counter()
    run_dir = train(cfg)
    wall = time.perf_counter() - t0
    agent = load_agent(run_dir)
    learner = trainer.make_learner(resolve(cfg))
    untrained = trainer.init_state(learner, jax.random.PRNGKey(args.seed)).params["actor"]
    spec = learner.env.spec
    opponents = {
        "random": evaluation.random_policy(spec.act_dim),
        "scripted": evaluation.scripted_policy(args.env),
    }
    results = {}
    print(f"\n{args.env}, {args.algo}, {args.steps:,} steps, 2x{args.hidden}, wall {wall:.0f}s")
    print(f"{'opponent':<10}{'untrained W:T:L %':>22}{'trained W:T:L %':>22}{'return':>9}")
    for name, opp in opponents.items():
        before = evaluation.evaluate_against(args.env, agent.actor, untrained, opp, args.games)
        after = evaluation.evaluate_against(args.env, agent.actor, agent.params, opp, args.games)
        b, a = before.wtl(), after.wtl()
        ret = float(after.ego_return.mean())

        def fmt(x):
            return ":".join(f"{100 * v:.0f}" for v in x)

        print(f"{name:<10}{fmt(b):>22}{fmt(a):>22}{ret:>9.3f}")
        tag = f"{args.algo}_{args.env}_{args.steps // 1000}k_vs_{name}"
        for k, v in zip(("win", "tie", "loss"), a, strict=True):
            results[f"{tag}_{k}_rate"] = round(v, 4)
        results[f"{tag}_untrained_win_rate"] = round(b[0], 4)
        results[f"{tag}_mean_return"] = round(ret, 4)
    results[f"{args.algo}_{args.env}_{args.steps // 1000}k_wall_s"] = round(wall, 1)
    print(json.dumps(results))


if __name__ == "__main__":
    main()
