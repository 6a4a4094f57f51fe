"""What a round robin costs: every ordered pair played, against each deterministic
pair played once with its mirror filled in (games whose role swap is a mirror,
``Env.role_swap_is_mirror``: all but ACM).

    python benchmarks/round_robin.py fsp=runs/pong-fsp gems=runs/pong-gems
    python benchmarks/round_robin.py runs/reproduce-pong/{fsp,gems} --games 100 --repeats 2

Run folders as ``train.py eval`` takes them (``label=path``); the game's
scripted, random and zero-action players are added. The two cases are timed
``--repeats`` times in alternation, the best of each reported (a case's first
call compiles); both must give the same tables. Prints a table, then one flat
JSON object on the last line.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from gemsjax.cli import configure_runtime
from gemsjax.evaluation import tournament
from gemsjax.evaluation.runs import load_runs


def parse_run(text: str) -> tuple[str | None, str]:
    label, sep, path = text.partition("=")
    return (label, path) if sep else (None, text)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="run folders, label=path or path")
    ap.add_argument("--games", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args(argv)
    configure_runtime()
    runs = load_runs([parse_run(r) for r in args.runs])
    seconds = {True: [], False: []}
    results = {}
    for _ in range(args.repeats):
        for mirror in (False, True):
            rr = tournament.round_robin(
                runs, games=args.games, include_scripted=True, mirror=mirror
            )
            seconds[mirror].append(rr.seconds)
            results[mirror] = rr
    both, once = results[False], results[True]
    if not (
        np.array_equal(both.outcome, once.outcome) and np.array_equal(both.played, once.played)
    ):
        raise SystemExit("the mirrored round robin differs from playing every pair")
    A, env = len(once.agents), runs[0].env
    print(f"{env}: {A} agents ({len(runs)} runs + 3 references), {args.games} games a pair")
    print("| case | pairs played | seconds (best) | every repeat |")
    print("|---|---|---|---|")
    out = {f"round_robin_{env}_agents": A, f"round_robin_{env}_games_per_pair": args.games}
    for mirror, case, name in (
        (False, "every ordered pair", "every_pair"),
        (True, "mirrored", "mirrored"),
    ):
        best = min(seconds[mirror])
        each = ", ".join(f"{s:.1f}" for s in seconds[mirror])
        print(f"| {case} | {results[mirror].pairs_played} | {best:.1f} | {each} |")
        out[f"round_robin_{env}_{name}_pairs"] = results[mirror].pairs_played
        out[f"round_robin_{env}_{name}_s"] = round(best, 2)
    out[f"round_robin_{env}_speedup"] = round(min(seconds[False]) / min(seconds[True]), 2)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
