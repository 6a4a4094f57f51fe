"""Reports of a round robin: the paper's tables (Tables 1 and 3-6) as rows, in
Markdown and in CSV, ``results.json``, and the interim round robins' table."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

from gemsjax.evaluation.tournament import METRICS, RoundRobin

# -- tables ----------------------------------------------------------------------


def _pct(x: float) -> str:
    return "–" if math.isnan(x) else f"{x:.0f}"


def _wtl(e: dict, spread: bool = False) -> str:
    if math.isnan(e["win"]):
        return "–"
    if spread:
        return " : ".join(f"{_pct(e[k])}±{_pct(e[k + '_std'])}" for k in ("win", "tie", "loss"))
    return " : ".join(_pct(e[k]) for k in ("win", "tie", "loss"))


def _ret(mean: float, std: float) -> str:
    return "–" if math.isnan(mean) else f"{mean:.3f} ± {std:.3f}"


def _pair_entry(rr: RoundRobin, i: int, j: int) -> dict:
    return {k: float(v[i, j]) for k, v in rr.pair.items()}


def _md(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def table1_rows(rr: RoundRobin) -> tuple[list[str], list[list[str]]]:
    """Paper Table 1: each method's mean Win:Tie:Lose (%) against the other
    methods, also including itself, and against each reference player."""
    header = ["Method", f"{rr.env} W:T:L vs others", "W:T:L vs all (incl. itself)"]
    header += [f"vs {r}" for r in rr.reference]
    rows = []
    for i, m in enumerate(rr.methods):
        row = [m + (" (reference)" if m in rr.reference else "")]
        row += [_wtl(rr.overall[m]["vs_others"]), _wtl(rr.overall[m]["vs_all"])]
        row += [_wtl(_pair_entry(rr, i, rr.methods.index(r))) for r in rr.reference]
        rows.append(row)
    return header, rows


def table3_rows(rr: RoundRobin) -> tuple[list[str], list[list[str]]]:
    """Paper Tables 3/4: each method's mean return ± spread over its seeds, against
    the other methods (and including itself)."""
    header = ["Method", f"{rr.env} return vs others", "return vs all (incl. itself)"]
    rows = []
    for m in rr.methods:
        o, a = rr.overall[m]["vs_others"], rr.overall[m]["vs_all"]
        rows.append(
            [
                m + (" (reference)" if m in rr.reference else ""),
                _ret(o["return"], o["return_std"]),
                _ret(a["return"], a["return_std"]),
            ]
        )
    return header, rows


def table5_rows(rr: RoundRobin) -> tuple[list[str], list[list[str]]]:
    """Paper Tables 5/6: Win:Tie:Lose (%) of each method (row) against each
    (column), mean ± standard deviation over seed pairs."""
    header = ["Agent"] + [f"vs {m}" for m in rr.methods]
    rows = [
        [mi] + [_wtl(_pair_entry(rr, i, j), spread=True) for j in range(len(rr.methods))]
        for i, mi in enumerate(rr.methods)
    ]
    return header, rows


def return_matrix_rows(rr: RoundRobin) -> tuple[list[str], list[list[str]]]:
    """Mean return of each method (row) against each (column) ± spread over seed pairs."""
    header = ["Agent"] + [f"vs {m}" for m in rr.methods]
    rows = [
        [mi]
        + [
            _ret(rr.pair["return"][i, j], rr.pair["return_std"][i, j])
            for j in range(len(rr.methods))
        ]
        for i, mi in enumerate(rr.methods)
    ]
    return header, rows


def markdown_table1(rr: RoundRobin) -> str:
    return _md(*table1_rows(rr))


def markdown_report(rr: RoundRobin) -> str:
    """All tables, with what was played."""
    seeds = ", ".join(f"{r.label} {len(r.seeds)}" for r in rr.runs)
    unfinished = [r.label for r in rr.runs if r.source != "agent"]
    lines = [
        f"# Round robin: {rr.env}",
        "",
        f"{len(rr.agents)} agents (seeds: {seeds}), {int(rr.played.sum())} ordered pairs x "
        f"{rr.games} games ({rr.games // 2} random scenarios, each from both sides), "
        f"{'deterministic (mean)' if rr.deterministic else 'stochastic'} policies, "
        f"seed {rr.seed}, self matches {'on' if rr.self_matches else 'off'}; "
        f"{rr.seconds:.1f}s.",
        "Percentages are the row method's; ± is the standard deviation over seed pairs "
        "(Tables 1 and 3: over the method's seeds).",
    ]
    if rr.challengers:
        lines.append(
            f"Challengers {', '.join(rr.challengers)} played only the other runs and the "
            "references (both orders), not each other: their figures against others are "
            "against that field, the field's against the challengers."
        )
    if unfinished:
        lines.append(f"Unfinished runs (last checkpoint used): {', '.join(unfinished)}.")
    for title, rows in (
        ("Table 1: mean Win:Tie:Lose (%)", table1_rows(rr)),
        ("Table 3: mean return", table3_rows(rr)),
        ("Table 5: Win:Tie:Lose (%) of each method against each", table5_rows(rr)),
        ("Mean return of each method against each", return_matrix_rows(rr)),
    ):
        lines += ["", f"## {title}", "", _md(*rows)]
    return "\n".join(lines) + "\n"


# -- writers ---------------------------------------------------------------------


def _write_csv(path: Path, header: list[str], rows: list[list]) -> Path:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    return path


def _num(x) -> str:
    return "" if isinstance(x, float) and math.isnan(x) else f"{x:.6g}"


def write_markdown(rr: RoundRobin, out: str | Path) -> Path:
    path = Path(out) / "roundrobin.md"
    path.write_text(markdown_report(rr))
    return path


def write_csv(rr: RoundRobin, out: str | Path) -> list[Path]:
    """The paper-layout tables (table1.csv, table3.csv, table5.csv,
    return_matrix.csv: the Markdown cells) and numbers in long form (pairs.csv per
    method pair, overall.csv per method, agents.csv per agent pair)."""
    out = Path(out)
    paths = [
        _write_csv(out / "table1.csv", *table1_rows(rr)),
        _write_csv(out / "table3.csv", *table3_rows(rr)),
        _write_csv(out / "table5.csv", *table5_rows(rr)),
        _write_csv(out / "return_matrix.csv", *return_matrix_rows(rr)),
    ]
    cols = [k + s for k in METRICS for s in ("", "_std")]
    rows = [
        [mi, mj, int(rr.pair["n"][i, j])] + [_num(float(rr.pair[c][i, j])) for c in cols]
        for i, mi in enumerate(rr.methods)
        for j, mj in enumerate(rr.methods)
    ]
    paths.append(_write_csv(out / "pairs.csv", ["method", "opponent", "seed_pairs"] + cols, rows))
    rows = [
        [m, name] + [_num(rr.overall[m][name][c]) for c in cols]
        for m in rr.methods
        for name in ("vs_others", "vs_all")
    ]
    paths.append(_write_csv(out / "overall.csv", ["method", "opponents"] + cols, rows))
    stats = rr.agent_stats()
    rows = [
        [
            x.method,
            x.seed if x.seed is not None else "",
            y.method,
            y.seed if y.seed is not None else "",
        ]
        + [_num(float(stats[k][a, b])) for k in METRICS]
        for a, x in enumerate(rr.agents)
        for b, y in enumerate(rr.agents)
        if rr.played[a, b]
    ]
    header = ["method", "seed", "opponent", "opponent_seed", "win", "tie", "loss", "return"]
    paths.append(_write_csv(out / "agents.csv", header, rows))
    return paths


def write_tables(rr: RoundRobin, out: str | Path) -> list[Path]:
    """Write roundrobin.md, the CSV tables and results.json into ``out``; returns
    the paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [write_markdown(rr, out)]
    paths += write_csv(rr, out)
    js = out / "results.json"
    js.write_text(json.dumps(rr.to_dict(), indent=1))
    paths.append(js)
    return paths


# -- interim evaluation (paper 4.3, Figure 6) --------------------------------------


def interim_rows(rrs: dict[int, RoundRobin], final: RoundRobin | None = None, final_mark=None):
    """Rows ``[step, method, win, win_std, tie, loss, return]`` (vs the other
    methods, mean and spread over seeds) of each interim round robin, and of the
    final one at ``final_mark`` when given."""
    items = sorted(rrs.items())
    if final is not None and final_mark is not None and final_mark not in rrs:
        # A mark whose snapshots were saved at the very end holds the final agents:
        # the final round robin (its full games) stands for it.
        same = [m for m, rr in items if {r.source for r in rr.runs} == {f"snapshot@{final_mark}"}]
        items = [(m, rr) for m, rr in items if m not in same]
        items.append((same[0] if same else final_mark, final))
    rows = []
    for mark, rr in items:
        for m in rr.methods:
            o = rr.overall[m]["vs_others"]
            rows.append([mark, m, o["win"], o["win_std"], o["tie"], o["loss"], o["return"]])
    return rows


INTERIM_HEADER = ["env_steps", "method", "win", "win_std", "tie", "loss", "return"]


def write_interim_tables(rows, env: str, out: str | Path) -> list[Path]:
    """``interim.csv`` and ``interim.md`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [_write_csv(out / "interim.csv", INTERIM_HEADER, rows)]
    methods = list(dict.fromkeys(r[1] for r in rows))
    marks = sorted({r[0] for r in rows})
    table = {(r[0], r[1]): r for r in rows}
    body = []
    for mark in marks:
        cells = [f"{mark:,}"]
        for m in methods:
            r = table.get((mark, m))
            cells.append("–" if r is None else f"{r[2]:.0f}±{_pct(r[3])}")
        body.append(cells)
    md = out / "interim.md"
    md.write_text(
        f"# {env}: interim round robins\n\nWin % against the other methods (± sd over "
        "seeds) at each interim mark.\n\n" + _md(["env steps"] + methods, body) + "\n"
    )
    paths.append(md)
    return paths
