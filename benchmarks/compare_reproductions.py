"""Several ``reproduce.py`` folders side by side: one row per variant, each
method's mean win % against the variant's other methods with a bootstrap 95%
interval over seeds, its margin (win - loss %) against them with its interval,
its tie %, its margin against the scripted player, GEMS's win and loss % in
its games with each other method (head to head), and
GEMS's GenOpt share and scored share (the share of scenarios with an outcome)
over training, from its metrics.csv.

    python benchmarks/compare_reproductions.py \\
        "whole, uniform prior, ring 128=runs/sched-before" "pool=runs/sched-after"

Each variant's round robin is its own: a win % compares methods within a row,
not across rows; the margin against the scripted player compares across rows.
``--methods fsp,gc_fsp,gems`` scores those methods only, each against the
others of the list (the games between them are the same ones whatever else a
variant trained).
``LABEL=FOLDER+FOLDER`` pools the agents of several folders into one variant (a
method's further seeds trained with ``--seed``, against the same baselines linked
into each): a game two folders both hold counts once, and the same seed's game
recorded with different results is an error.
Prints a Markdown table, then one flat JSON object on its last line.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
from pathlib import Path

import numpy as np

from gemsjax.evaluation.stats import bootstrap_interval, read_agent_rows, seed_scores


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")


def scripted_margin(rows, method: str) -> float:
    v = [
        float(r["win"]) - float(r["loss"])
        for r in rows
        if r["method"] == method and r["opponent"] == "scripted"
    ]
    return float(np.mean(v)) if v else float("nan")


def head_to_head(rows, method: str, opponent: str) -> tuple[float, float]:
    """``method``'s mean win and loss % in its games with ``opponent``'s agents
    (every seed pair's record weighs the same)."""
    pairs = [
        (float(r["win"]), float(r["loss"]))
        for r in rows
        if r["method"] == method and r["opponent"] == opponent and r["seed"] != ""
    ]
    if not pairs:
        return float("nan"), float("nan")
    win, loss = np.mean(pairs, axis=0)
    return float(win), float(loss)


def pooled_rows(runs: list[Path]) -> list[dict]:
    """The ``agents.csv`` rows of ``runs`` together, each game once."""
    seen: dict[tuple, dict] = {}
    for run in runs:
        for r in read_agent_rows(run / "agents.csv"):
            key = (r["method"], r["seed"], r["opponent"], r["opponent_seed"])
            old = seen.setdefault(key, r)
            if old is not r and old != r:
                raise ValueError(
                    f"{run}: {r['method']} seed {r['seed']} against {r['opponent']} "
                    f"{r['opponent_seed']} differs from another folder's (the same seed "
                    "trained twice? give the further seeds --seed)"
                )
    return list(seen.values())


def gems_shares(runs: list[Path], marks: int) -> list[tuple[float, float, float]]:
    """``(env steps, GenOpt share, scored share)`` at ``marks`` points, means over
    the seeds of every run's GEMS."""
    by: dict[int, list[tuple[float, float]]] = {}
    for run in runs:
        path = run / "gems" / "metrics.csv"
        if not path.is_file():
            continue
        with open(path, newline="") as f:
            for r in csv.DictReader(f):
                scored = r.get("scored_share") or "1"  # whole-episode epochs score every scenario
                by.setdefault(int(float(r["env_steps"])), []).append(
                    (float(r["genopt_share"]), float(scored))
                )
    if not by:
        return []
    steps = sorted(by)
    pick = sorted({steps[int(i)] for i in np.linspace(0, len(steps) - 1, marks).round()})
    return [
        (s, float(np.mean([a for a, _ in by[s]])), float(np.mean([b for _, b in by[s]])))
        for s in pick
    ]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument(
        "variants", nargs="+", help="LABEL=FOLDER of a reproduce.py run (FOLDER+FOLDER pools)"
    )
    ap.add_argument("--marks", type=int, default=5, help="points of GEMS's shares over training")
    ap.add_argument(
        "--methods",
        default=None,
        help="comma-separated: score only these methods, each against the others of "
        "the list (default: every method of a variant), so that variants that trained "
        "different sets compare on the same view",
    )
    args = ap.parse_args(argv)
    flat, lines = {}, []
    for item in args.variants:
        label, sep, folder = item.rpartition("=")
        if not sep or not label:
            ap.error(f"{item!r}: give LABEL=FOLDER")
        runs = [Path(f) for f in folder.split("+")]
        for run in runs:
            if not (run / "agents.csv").is_file():
                ap.error(f"{run}: no agents.csv (not a finished reproduce.py folder)")
        try:
            rows = pooled_rows(runs)
        except ValueError as e:
            ap.error(str(e))
        methods = sorted({r["method"] for r in rows if r["seed"] != ""})
        if args.methods:
            wanted = [m.strip() for m in args.methods.split(",") if m.strip()]
            missing = sorted(set(wanted) - set(methods))
            if missing:
                ap.error(f"{folder}: no agents of {', '.join(missing)}")
            methods = [m for m in methods if m in wanted]
        wins = seed_scores(rows, methods)
        margins = seed_scores(rows, methods, metric="margin")
        ties = seed_scores(rows, methods, metric="tie")
        order = sorted(methods, key=lambda m: -wins[m].mean())
        cells = []
        for m in methods:
            lo, hi = bootstrap_interval(wins[m])
            rank = order.index(m) + 1
            margin = scripted_margin(rows, m)
            mlo, mhi = bootstrap_interval(margins[m])
            cells.append(
                f"{m} {wins[m].mean():.1f} [{lo:.1f}, {hi:.1f}] (#{rank}; margin "
                f"{margins[m].mean():+.1f} [{mlo:+.1f}, {mhi:+.1f}]; ties {ties[m].mean():.0f}; "
                f"scripted {margin:+.0f})"
            )
            key = f"{_slug(label)}_{m}"
            flat[f"{key}_win_pct"] = round(float(wins[m].mean()), 2)
            flat[f"{key}_win_lo"], flat[f"{key}_win_hi"] = round(lo, 2), round(hi, 2)
            flat[f"{key}_rank"] = rank
            flat[f"{key}_margin_pct"] = round(float(margins[m].mean()), 2)
            flat[f"{key}_margin_lo"], flat[f"{key}_margin_hi"] = round(mlo, 2), round(mhi, 2)
            flat[f"{key}_tie_pct"] = round(float(ties[m].mean()), 2)
            flat[f"{key}_scripted_margin_pct"] = round(margin, 2)
        h2h = []
        if "gems" in methods:
            for m in methods:
                if m == "gems":
                    continue
                won, lost = head_to_head(rows, "gems", m)
                h2h.append(f"vs {m} {won:.0f} : {lost:.0f}")
                flat[f"{_slug(label)}_gems_vs_{m}_win_pct"] = round(won, 2)
                flat[f"{_slug(label)}_gems_vs_{m}_loss_pct"] = round(lost, 2)
        shares = gems_shares(runs, args.marks)
        share = ", ".join(f"{s / 1e6:.1f}M {g:.2f}/{c:.2f}" for s, g, c in shares) or "–"
        counts = [len(wins[m]) for m in methods]
        seeds = counts[0] if len(set(counts)) == 1 else "/".join(map(str, counts))
        record = ", ".join(h2h) or "–"
        lines.append(f"| {label} | {seeds} | " + " | ".join(cells) + f" | {record} | {share} |")
        if shares:
            flat[f"{_slug(label)}_gems_final_genopt_share"] = round(shares[-1][1], 3)
            flat[f"{_slug(label)}_gems_final_scored_share"] = round(shares[-1][2], 3)
    n = lines[0].count("|") - 5  # the method columns of a row
    head = "method: win % vs the others [95% interval] (rank; margin W-L [interval]; ties; "
    head += "vs scripted)"
    tail = " | GEMS head to head, W : L % | GEMS GenOpt share / scored share |"
    print("| variant | seeds | " + " | ".join([head] * n) + tail)
    print("|---|---|" + "---|" * n + "---|---|")
    print("\n".join(lines))
    print(json.dumps(flat))


if __name__ == "__main__":
    main()
