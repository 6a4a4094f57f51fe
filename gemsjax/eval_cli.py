"""``gemsjax eval`` (``python train.py eval``): the round robin between trained runs
(paper 4.3, 5.1)."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from gemsjax.checkpoint import RunError
from gemsjax.evaluation import output, report, tournament
from gemsjax.evaluation.runs import load_runs

DESCRIPTION = """\
Round robin between trained runs of one game (paper 4.3, Tables 1, 3-6).

Every seed of every run plays every other (and itself) over GAMES games:
GAMES/2 random scenarios, each played once from each side, the same for every
pair. Reports Win:Tie:Lose % and mean return per method against each method
(mean ± standard deviation over seed pairs) and overall, and writes
roundrobin.md, table1/3/5.csv, return_matrix.csv, pairs.csv, overall.csv,
agents.csv, results.json, heatmap.png and curves.png into --out.
"""

EPILOG = """\
examples:
  python train.py eval runs/pong-gems-* runs/pong-fsp-*
  python train.py eval GEMS=runs/a FSP=runs/b --games 400 --include-scripted
  python train.py eval runs/a runs/b --stochastic --out results/pong

A run is labelled with its --algo, or with its folder name when two runs share
one; LABEL=RUN_DIR names it. A run that has not finished plays its last
checkpoint. Exit status 2: a folder that is not a run, or runs of several games.
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python train.py eval",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "runs",
        nargs="+",
        metavar="RUN_DIR",
        help="run folders written by train.py (one method over --num-seeds seeds each); "
        "LABEL=RUN_DIR sets the method's name in the tables",
    )
    p.add_argument(
        "--games",
        type=int,
        default=200,
        help="games per pair of agents, even: half the scenarios, each from both sides "
        "(default: 200, the paper's)",
    )
    p.add_argument(
        "--out",
        metavar="DIR",
        help="folder for the tables and plots (default: runs/roundrobin-<game>-<time>)",
    )
    p.add_argument(
        "--stochastic",
        action="store_true",
        help="actors sample from their Gaussian policy (default: they play its mean)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the scenarios and of the games' keys (default: 0)",
    )
    p.add_argument(
        "--include-scripted",
        action="store_true",
        help="add the game's scripted player, a uniform random player and a zero-action "
        "player as reference agents",
    )
    p.add_argument(
        "--no-self-matches",
        action="store_true",
        help="do not play each agent against itself (a method's diagonal then uses only "
        "pairs of different seeds)",
    )
    p.add_argument(
        "--max-games-per-call",
        type=int,
        default=None,
        metavar="N",
        help="most games in one compiled call; lower it if the accelerator runs out of "
        "memory (default: the game's limit, ACM 4096; else 65536)",
    )
    p.add_argument(
        "--interim",
        action="store_true",
        help="also play a round robin at every interim mark all runs have a snapshot of "
        "(--snapshot-every; paper 4.3) and write interim.csv/.md/.png (Figure 6)",
    )
    p.add_argument(
        "--challengers",
        nargs="+",
        default=[],
        metavar="LABEL",
        help="runs (by label) that play only the others and the references, not each "
        "other: ablations against trained baselines (paper 5.3)",
    )
    p.add_argument(
        "--cache",
        metavar="DIR",
        help="keep every pair's games in DIR and load the pairs found there: a stopped "
        "round robin resumes, and adding runs plays only their pairs",
    )
    p.add_argument("--quiet", action="store_true", help="print only the table and the files")
    return p


def _unusable_folder(path: Path) -> str | None:
    """Why the results could not be written into ``path``, checked before playing
    for minutes (a folder that does not exist is made now); None when they can."""
    if path.exists() and not path.is_dir():
        return "is a file, not a folder"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return f"cannot make this folder ({e.strerror or e})"
    if not os.access(path, os.W_OK | os.X_OK):
        return "is not writable"
    return None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help (0) or a usage error (2), already printed
        return int(e.code or 0)
    if args.games < 2 or args.games % 2:
        print(f"error: --games must be even and >= 2, got {args.games}", file=sys.stderr)
        return 2
    if args.max_games_per_call is not None and args.max_games_per_call < 1:
        print("error: --max-games-per-call must be >= 1", file=sys.stderr)
        return 2

    if args.out is not None and (problem := _unusable_folder(Path(args.out))):
        print(f"error: --out {args.out}: {problem}", file=sys.stderr)
        return 2

    log = (lambda s: None) if args.quiet else (lambda s: print(s, flush=True))
    try:
        runs = load_runs(args.runs)
        for r in runs:
            if r.source != "agent":
                print(
                    f"warning: {r.path} has no agent.msgpack (unfinished run); "
                    "using its last checkpoint",
                    file=sys.stderr,
                )
        n_agents = sum(len(r.seeds) for r in runs) + (
            len(tournament.REFERENCES) if args.include_scripted else 0
        )
        log(
            f"[{runs[0].env}] round robin of {n_agents} agents "
            f"({', '.join(f'{r.label} x{len(r.seeds)}' for r in runs)}), {args.games} games a pair"
        )
        rr = tournament.round_robin(
            runs,
            games=args.games,
            seed=args.seed,
            deterministic=not args.stochastic,
            include_scripted=args.include_scripted,
            self_matches=not args.no_self_matches,
            challengers=args.challengers,
            cache=args.cache,
            max_games_per_call=args.max_games_per_call,
            log=log,
        )
        out = Path(
            args.out or Path("runs") / f"roundrobin-{rr.env}-{time.strftime('%Y%m%d-%H%M%S')}"
        )
        paths = output.write_results(rr, out)
        if args.interim:
            rrs = tournament.interim_round_robins(
                runs,
                games=args.games,
                seed=args.seed,
                include_scripted=args.include_scripted,
                challengers=args.challengers,
                cache=args.cache,
                log=log,
            )
            if not rrs:
                print("warning: the runs share no interim snapshot", file=sys.stderr)
            final_mark = min(r.config.num_epochs * r.config.steps_per_epoch for r in runs)
            rows = report.interim_rows(rrs, rr, final_mark)
            paths += output.write_interim(rows, rr.env, out)
    except (RunError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    games = int(rr.played.sum()) * rr.games
    log(f"{games:,} games in {rr.seconds:.1f}s")
    print()
    print(report.markdown_table1(rr))
    print()
    print(f"wrote {len(paths)} files to {out}/: {', '.join(p.name for p in paths)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
