"""What one env step of training is made of, per epoch layout.

Traces one seed's training chunk (``gemsjax.trainer.make_chunk``) at a game's
defaults and counts the primitives of its innermost scan, the env step that runs
``rollout_len`` times a rollout: all of them, and those that become separate
memory passes on an accelerator (gathers, scatters, cumulative sums, matrix
products). The pool layout (a generation every ``--epoch-steps``, the default)
against whole-episode epochs (``--epoch-steps 0``). No timing: the counts are
the same on every device, and on a GPU each step's kernels are launched once per
env step (35,000 times in a 7e6-step Pong run with 200 envs). Prints a table,
then one flat JSON object on its last line (``pong_pool_step_primitives``...).

    python benchmarks/step_ops.py [--env pong]
"""

from __future__ import annotations

import argparse
import collections
import json

import jax

from gemsjax import trainer
from gemsjax.cli import configure_runtime
from gemsjax.config import TrainConfig, resolve

KINDS = ("gather", "scatter-add", "scatter", "cumsum", "dot_general")
LAYOUTS = {"pool": None, "whole": 0}  # --epoch-steps: the game's interval, or whole episodes


def _subjaxprs(eqn):
    for p in eqn.params.values():
        for q in p if isinstance(p, (tuple, list)) else (p,):  # cond's branches: a tuple
            sub = getattr(q, "jaxpr", q)
            if hasattr(sub, "eqns"):
                yield sub


def _scans(jaxpr):
    for e in jaxpr.eqns:
        if e.primitive.name == "scan":
            yield e
        for sub in _subjaxprs(e):
            yield from _scans(sub)


def _count(jaxpr, counts):
    for e in jaxpr.eqns:
        counts[e.primitive.name] += 1
        for sub in _subjaxprs(e):
            _count(sub, counts)
    return counts


def step_primitives(cfg: TrainConfig) -> collections.Counter:
    """Primitive counts of one env step of the one-seed training chunk of the
    resolved run configuration ``cfg``."""
    learner = trainer.make_learner(cfg)
    chunk = trainer.make_chunk(learner, 1)
    jaxpr = jax.make_jaxpr(chunk)(trainer.state_shapes(learner, range(1))).jaxpr
    steps = [e for e in _scans(jaxpr) if e.params["length"] == cfg.rollout_len]
    if not steps:
        raise SystemExit(f"no scan of length rollout_len={cfg.rollout_len} in the chunk")
    return _count(steps[0].params["jaxpr"].jaxpr, collections.Counter())


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="pong")
    args = ap.parse_args()
    configure_runtime()
    rows, flat = [], {}
    for name, epoch_steps in LAYOUTS.items():
        c = step_primitives(resolve(TrainConfig(env=args.env, quiet=True, epoch_steps=epoch_steps)))
        total = sum(c.values())
        rows.append((name, total, [c[k] for k in KINDS]))
        flat[f"{args.env}_{name}_step_primitives"] = total
        for k in KINDS:
            flat[f"{args.env}_{name}_step_{k.replace('-', '_')}"] = c[k]
    print(f"| {args.env} layout | primitives an env step | " + " | ".join(KINDS) + " |")
    print("|---|---|" + "---|" * len(KINDS))
    for name, total, kinds in rows:
        print(f"| {name} | {total} | " + " | ".join(map(str, kinds)) + " |")
    print(json.dumps(flat))


if __name__ == "__main__":
    main()
