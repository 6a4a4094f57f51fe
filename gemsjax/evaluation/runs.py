"""Run folders as the methods of a round robin: every seed's actor of a run
(its final agent, else its last checkpoint), its label, and its training metrics
(``metrics.jsonl``, and as ``metrics.csv``)."""

from __future__ import annotations

import csv
import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from gemsjax import checkpoint as ckpt
from gemsjax import learners
from gemsjax.agent import load_actor_stack
from gemsjax.config import TrainConfig, resolve


@dataclasses.dataclass(frozen=True)
class Run:
    """One run folder: a method trained over ``num_seeds`` seeds."""

    label: str
    path: Path
    config: TrainConfig  # resolved
    params: Any = dataclasses.field(repr=False)  # actor parameters, leading [num_seeds]
    source: str = "agent"  # "agent": final agent.msgpack; "checkpoint": an unfinished run

    @property
    def env(self) -> str:
        return self.config.env

    @property
    def env_options(self) -> tuple[str, ...]:
        return tuple(self.config.env_options)

    @property
    def algo(self) -> str:
        return self.config.algo

    @property
    def seeds(self) -> list[int]:
        return [self.config.seed + i for i in range(self.config.num_seeds)]

    @property
    def arch(self) -> tuple:
        return learners.arch(self.config.learner, self.config.learner_config)


def parse_run_arg(arg: str | Path) -> tuple[str | None, Path]:
    """``"label=path"`` or ``"path"`` -> ``(label or None, path)``. A path that
    exists as given wins over the ``label=`` reading."""
    s = str(arg)
    if "=" in s and not Path(s).exists():
        label, path = s.split("=", 1)
        if label and path:
            return label, Path(path)
    return None, Path(s)


def _load_params(run_dir: Path, cfg: TrainConfig) -> tuple[Any, str]:
    stacked, source = load_actor_stack(run_dir, cfg)
    return jax.tree.map(jnp.asarray, stacked), source


def load_runs(
    run_dirs: Sequence[str | Path | tuple[str | None, str | Path]],
) -> list[Run]:
    """Load every seed's actor of each run folder. Items are paths, ``"label=path"``
    strings or ``(label, path)`` pairs. Raises :class:`~gemsjax.checkpoint.RunError`
    for a folder that is not a run, has no agent or checkpoint, or belongs to
    another game than the first. Labels: the given one, else the run's ``algo``,
    else (two runs with one algo) the folder name."""
    if not run_dirs:
        raise ckpt.RunError("no run folders given")
    items = [tuple(r) if isinstance(r, tuple) else parse_run_arg(r) for r in run_dirs]
    loaded = []
    first_env = None
    for label, path in items:
        path = Path(path)
        cfg = ckpt.load_config(path)
        try:
            cfg = resolve(cfg)
        except ValueError as e:
            raise ckpt.RunError(f"{path}: unusable run configuration ({e})") from None
        if first_env is None:
            first_env = (cfg.env, path, cfg.env_options)
        elif cfg.env != first_env[0]:
            raise ckpt.RunError(
                f"{path}: a {cfg.env} run, but {first_env[1]} is a {first_env[0]} run; "
                "a round robin needs runs of one game"
            )
        elif cfg.env_options != first_env[2]:
            raise ckpt.RunError(
                f"{path}: game options {list(cfg.env_options)}, but {first_env[1]} has "
                f"{list(first_env[2])}; a round robin needs runs of one game"
            )
        params, source = _load_params(path, cfg)
        loaded.append((label, path, cfg, params, source))
    algos = [cfg.algo for label, _, cfg, _, _ in loaded if label is None]
    labels = []
    for label, path, cfg, _, _ in loaded:
        if label is None:
            label = cfg.algo if algos.count(cfg.algo) == 1 else path.resolve().name
        labels.append(label)
    check_unique(labels, [p for _, p, *_ in loaded])
    return [Run(lb, p, c, pr, s) for lb, (_, p, c, pr, s) in zip(labels, loaded, strict=True)]


def check_unique(labels: list[str], paths: list[Path]) -> None:
    """Raise :class:`~gemsjax.checkpoint.RunError` if two runs share a label."""
    seen: dict[str, Path] = {}
    for label, path in zip(labels, paths, strict=True):
        if label in seen:
            raise ckpt.RunError(
                f"two runs are labelled {label!r} ({seen[label]} and {path}); "
                "name them with label=path"
            )
        seen[label] = path


METRICS_CSV = "metrics.csv"


def metrics_rows(run_dir: str | Path) -> list[dict]:
    """A run's metrics.jsonl rows in file order ([] if none)."""
    path = Path(run_dir) / ckpt.METRICS
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # a line cut by a crash
    return rows


def csv_cell(value: Any) -> Any:
    """A metric as a CSV cell: a float that is a float32 value (the training's
    metrics are computed in float32) in the fewest digits that read back as that
    float32, about half of Python's 17; every other value as it is."""
    if isinstance(value, float) and np.isfinite(value) and not value.is_integer():
        f32 = np.float32(value)
        if float(f32) == value:
            return str(f32)
    return value


def write_metrics_csv(run_dir: str | Path, path: str | Path | None = None) -> Path:
    """metrics.jsonl as CSV (``path``, default ``run_dir/metrics.csv``): its rows in
    order, a column per key (in order of first appearance; empty where a row lacks
    it), floats through ``csv_cell``. Works on any run folder, finished or not."""
    rows = metrics_rows(run_dir)
    columns = list(dict.fromkeys(k for r in rows for k in r))
    path = Path(path) if path is not None else Path(run_dir) / METRICS_CSV
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, columns, restval="")
        w.writeheader()
        w.writerows({k: csv_cell(v) for k, v in r.items()} for r in rows)
    return path


def read_metrics(run_dir: str | Path) -> dict[int, list[dict]]:
    """A run's metrics.jsonl: rows per seed, sorted by epoch ({} if none)."""
    by_seed: dict[int, list[dict]] = {}
    for row in metrics_rows(run_dir):
        by_seed.setdefault(int(row["seed"]), []).append(row)
    for rows in by_seed.values():
        rows.sort(key=lambda r: r["epoch"])
    return by_seed


def training_curves(run_dir: str | Path, keys=("win_rate", "mean_regret")) -> dict | None:
    """``{"env_steps": [E], key: [S, E]}`` over the epochs every seed reached."""
    by_seed = read_metrics(run_dir)
    if not by_seed:
        return None
    E = min(len(rows) for rows in by_seed.values())
    seeds = sorted(by_seed)
    out = {"env_steps": np.array([r["env_steps"] for r in by_seed[seeds[0]][:E]], np.float64)}
    for k in keys:
        out[k] = np.array([[r.get(k, np.nan) for r in by_seed[s][:E]] for s in seeds], np.float64)
    return out
