"""Intervals over seeds: a method's score per seed in a round robin, and the
percentile bootstrap of its mean (what the result tables in docs/ state beside
a mean). NumPy only, over the rows of ``agents.csv`` (one per ordered agent
pair), so a table can be made again from the files a round robin wrote."""

from __future__ import annotations

import csv
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np


def bootstrap_interval(x, reps: int = 10_000, seed: int = 0) -> tuple[float, float]:
    """95% percentile-bootstrap interval of the mean of ``x`` (one value a seed);
    a single value is its own interval."""
    x = np.asarray(x, np.float64)
    if x.size == 0:
        raise ValueError("bootstrap_interval needs at least one value")
    if len(x) < 2:
        return float(x.mean()), float(x.mean())
    means = np.random.default_rng(seed).choice(x, (reps, len(x))).mean(1)
    return float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def read_agent_rows(path: str | Path) -> list[dict]:
    """The rows of a round robin's ``agents.csv``."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def seed_scores(
    rows: Iterable[Mapping], methods: Iterable[str], metric: str = "win"
) -> dict[str, np.ndarray]:
    """Per method of ``methods``, one score per seed: the mean ``metric`` of that
    seed's agent against each other method of ``methods`` (over that method's
    seeds), averaged over those methods (a method's own seeds and reference
    players left out), the seed-level value that the Table 1 column averages.
    Each opponent method weighs the same, also where methods have different
    numbers of seeds. ``metric`` is ``win``, ``tie``, ``loss``, ``return`` or
    ``margin`` (win - loss)."""
    methods = list(methods)
    per: dict[tuple[str, str], dict[str, list[float]]] = {}
    for r in rows:
        m, o = r["method"], r["opponent"]
        if m not in methods or o not in methods or m == o:
            continue
        v = float(r["win"]) - float(r["loss"]) if metric == "margin" else float(r[metric])
        per.setdefault((m, str(r["seed"])), {}).setdefault(o, []).append(v)
    out = {}
    for m in methods:
        seeds = sorted((s for (mm, s) in per if mm == m), key=lambda s: int(s) if s else -1)
        out[m] = np.array(
            [np.mean([np.mean(v) for v in per[(m, s)].values()]) for s in seeds], np.float64
        )
    return out
