"""What one env step of training is made of, per epoch layout.

Traces one seed's training chunk (``gemsjax.trainer.make_chunk``) at a game's
defaults and counts the primitives of its innermost scan, the env step that runs
``rollout_len`` times a rollout: all of them, and those that become separate
memory passes on an accelerator (gathers, scatters, cumulative sums, matrix
products). The pool layout (a generation every ``--epoch-steps``, the default),
with each env's opponent parameters carried through a rollout or gathered at
every step (``--opponent-rows``), against whole-episode epochs (``--epoch-steps
0``). No timing: the counts are the same on every device, and on a GPU each
step's kernels are launched once per env step (35,000 times in a 7e6-step Pong
run with 200 envs). Prints a table,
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
# --epoch-steps (the game's interval, or whole episodes) and --opponent-rows
LAYOUTS = {"pool": (None, "carry"), "pool_gather": (None, "gather"), "whole": (0, None)}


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


def _count(jaxpr, counts, loops, library_shapes):
    """Primitives of ``jaxpr`` into ``counts`` (those inside while loops, whose
    trips vary a step, into ``loops``), and as "library gather" the gathers
    whose operand is shaped as one of the opponent library's parameters."""
    for e in jaxpr.eqns:
        counts[e.primitive.name] += 1
        if e.primitive.name == "gather" and tuple(e.invars[0].aval.shape) in library_shapes:
            counts["library gather"] += 1
        for sub in _subjaxprs(e):
            _count(sub, loops if e.primitive.name == "while" else counts, loops, library_shapes)
    return counts


def step_primitives(cfg: TrainConfig) -> tuple[collections.Counter, collections.Counter]:
    """Primitive counts of one env step of the one-seed training chunk of the
    resolved run configuration ``cfg``: those run every step, and those of the
    while loops in it (run once a trip)."""
    learner = trainer.make_learner(cfg)
    chunk = trainer.make_chunk(learner, 1)
    shapes = trainer.state_shapes(learner, range(1))
    jaxpr = jax.make_jaxpr(chunk)(shapes).jaxpr
    steps = [e for e in _scans(jaxpr) if e.params["length"] == cfg.rollout_len]
    if not steps:
        raise SystemExit(f"no scan of length rollout_len={cfg.rollout_len} in the chunk")
    library_shapes = {tuple(x.shape) for x in jax.tree.leaves(shapes.library.params)}
    every, loops = collections.Counter(), collections.Counter()
    _count(steps[0].params["jaxpr"].jaxpr, every, loops, library_shapes)
    return every, loops


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="pong")
    args = ap.parse_args()
    configure_runtime()
    rows, flat = [], {}
    kinds = KINDS + ("library gather",)
    for name, (epoch_steps, opponent_rows) in LAYOUTS.items():
        cfg = TrainConfig(
            env=args.env, quiet=True, epoch_steps=epoch_steps, opponent_rows=opponent_rows
        )
        cfg = resolve(cfg)
        for where, c in zip(("a step", "a loop trip"), step_primitives(cfg), strict=True):
            if where == "a loop trip" and not c:
                continue
            key = f"{args.env}_{name}_{'step' if where == 'a step' else 'loop_trip'}"
            rows.append((name, where, sum(c.values()) - c["library gather"], [c[k] for k in kinds]))
            flat[f"{key}_primitives"] = rows[-1][2]
            for k in kinds:
                flat[f"{key}_{k.replace('-', '_').replace(' ', '_')}"] = c[k]
    print(f"| {args.env} layout | run | primitives | " + " | ".join(kinds) + " |")
    print("|---|---|---|" + "---|" * len(kinds))
    for name, where, total, counts in rows:
        print(f"| {name} | {where} | {total} | " + " | ".join(map(str, counts)) + " |")
    print(json.dumps(flat))


if __name__ == "__main__":
    main()
