"""What a training run writes for people to read besides its checkpoints, through
one object the host loop (:mod:`gemsjax.run`) calls at three points:

- while training: TensorBoard event files (``tb/seed_<s>/``, a scalar per metric,
  step = env steps per seed) and, with ``--wandb``, a Weights & Biases run, both fed
  from the rows the loop has appended to metrics.jsonl, so all three show the same
  numbers;
- at the end: ``metrics.csv``, ``curves.png`` and the final report (``final.md``,
  ``final.json``, its W:T:L table printed; :mod:`gemsjax.evaluation.final`).

tensorboardX and wandb are optional imports: without tensorboardX a run warns once
and goes on; ``--wandb`` without wandb is an error before anything compiles.
"""

from __future__ import annotations

import json
import os
import uuid
import warnings
from pathlib import Path

import jax
import numpy as np

from gemsjax import checkpoint as ckpt
from gemsjax.agent import make_actor
from gemsjax.config import TrainConfig, make_env
from gemsjax.evaluation import final
from gemsjax.evaluation.plots import plot_run
from gemsjax.evaluation.runs import metrics_rows, write_metrics_csv
from gemsjax.parallel import to_host

TB_DIR = "tb"
WANDB_ID = "wandb_id"
NOT_SCALARS = ("seed", "env_steps")
"""metrics.jsonl keys that are no scalar of their own (the run and the step)."""

# Compile times of a training chunk at the paper's settings on a 2-core CPU.
CPU_COMPILE = {
    "pong": "~20-40 s",
    "volley": "~30-40 s",
    "simple_adversary": "~30-40 s",
    "ant_sumo": "~1.5 min",
}


def compile_notice(cfg: TrainConfig) -> str:
    """The line printed before the first compilation: an estimate where one was
    measured (the built-in games on a CPU), none elsewhere."""
    estimate = CPU_COMPILE.get(cfg.env) if jax.default_backend() == "cpu" else None
    more = f" (this takes {estimate} on a CPU)" if estimate else ""
    return f"compiling the training program{more} ..."


def _scalars(row: dict):
    for k, v in row.items():
        if k not in NOT_SCALARS and isinstance(v, int | float) and not isinstance(v, bool):
            yield k, float(v)


class _TensorBoard:
    """A SummaryWriter per seed; ``purge_step``: a resumed run's first new step,
    so TensorBoard drops what an interrupted process logged past the checkpoint."""

    def __init__(self, summary_writer, folder: Path, seeds, purge_step):
        self.writers = {
            s: summary_writer(str(folder / f"seed_{s}"), purge_step=purge_step) for s in seeds
        }

    def write(self, rows):
        for r in rows:
            w = self.writers[int(r["seed"])]
            for k, v in _scalars(r):
                w.add_scalar(k, v, int(r["env_steps"]))
        for w in self.writers.values():
            w.flush()  # a running TensorBoard sees each chunk

    def close(self):
        for w in self.writers.values():
            w.close()


class _WandB:
    """One W&B run per run folder (its id kept in the folder, so a resumed run
    continues it); per epoch one log call of every seed's metrics."""

    def __init__(self, wandb, cfg: TrainConfig, run_dir: Path):
        id_file = run_dir / WANDB_ID
        run_id = id_file.read_text().strip() if id_file.is_file() else uuid.uuid4().hex[:12]
        id_file.write_text(run_id + "\n")
        self.run = wandb.init(
            project=os.environ.get("WANDB_PROJECT", "gemsjax"),
            name=run_dir.resolve().name,
            id=run_id,
            resume="allow",
            dir=str(run_dir),
            config=json.loads(cfg.to_json()),
        )

    def write(self, rows):
        by_epoch: dict[int, list[dict]] = {}
        for r in rows:
            by_epoch.setdefault(int(r["epoch"]), []).append(r)
        for _, group in sorted(by_epoch.items()):
            data = {f"seed_{int(r['seed'])}/{k}": v for r in group for k, v in _scalars(r)}
            self.run.log(data, step=max(int(r["env_steps"]) for r in group))

    def close(self):
        self.run.finish()


def _import_wandb():
    try:
        import wandb
    except ImportError:
        raise ValueError(
            "--wandb: the wandb package is not installed (pip install wandb); "
            "TensorBoard files are written without it (tb/ in the run folder)"
        ) from None
    return wandb


def check_available(cfg: TrainConfig) -> None:
    """Fail now, before a run folder is made, when --wandb is given without wandb."""
    if cfg.wandb:
        _import_wandb()


class TrainLogs:
    """The logs of one run (only the process that writes the run folder uses one)."""

    def __init__(self, cfg: TrainConfig, run_dir: str | Path, log=print):
        self.cfg, self.run_dir, self.log = cfg, Path(run_dir), log
        self._wandb = _import_wandb() if cfg.wandb else None
        self._summary_writer = None
        if cfg.tensorboard:
            try:
                from tensorboardX import SummaryWriter
            except ImportError:
                log(
                    "warning: tensorboardX is not installed, so no TensorBoard files "
                    "(pip install tensorboardX; --no-tensorboard silences this)"
                )
            else:
                self._summary_writer = SummaryWriter
        self._untrained = None
        self._sinks: list | None = None
        self._offset = 0  # bytes of metrics.jsonl already read
        self._later: list[dict] = []  # rows read ahead of the epochs logged so far

    @property
    def seeds(self) -> list[int]:
        return [self.cfg.seed + i for i in range(self.cfg.num_seeds)]

    def keep_untrained(self, actor_params) -> None:
        """Keep seed 0's initial actor (``actor_params`` stacked over seeds) for the
        final report, as a host copy: the compiled chunks donate the state. Every
        process calls it (the copy gathers sharded seeds)."""
        if self.cfg.final_games:
            self._untrained = jax.tree.map(lambda x: np.array(x[0]), to_host(actor_params))

    def _new_rows(self) -> list[dict]:
        path = self.run_dir / ckpt.METRICS
        if not path.is_file():
            return []
        with open(path, "rb") as f:
            f.seek(self._offset)
            data = f.read()
        data = data[: data.rfind(b"\n") + 1]  # whole lines only
        self._offset += len(data)
        return [json.loads(line) for line in data.splitlines() if line.strip()]

    def _open(self, rows: list[dict], resumed: bool) -> list:
        sinks = []
        if self._summary_writer is not None:
            purge = min(int(r["env_steps"]) for r in rows) if resumed and rows else None
            tb = _TensorBoard(self._summary_writer, self.run_dir / TB_DIR, self.seeds, purge)
            sinks.append(tb)
        if self._wandb is not None:
            sinks.append(_WandB(self._wandb, self.cfg, self.run_dir))
        return sinks

    def chunk_done(self, first_epoch: int, last_epoch: int) -> None:
        """Log the metrics.jsonl rows of epochs ``first_epoch..last_epoch`` (1-based),
        which the loop has just appended."""
        rows, self._later = self._later + self._new_rows(), []
        self._later = [r for r in rows if r["epoch"] > last_epoch]
        rows = [r for r in rows if first_epoch <= r["epoch"] <= last_epoch]
        if self._sinks is None:
            self._sinks = self._open(rows, resumed=first_epoch > 1)
        for sink in self._sinks:
            sink.write(rows)

    def finish(self, actor_params, final_report: bool = True) -> list[str]:
        """After training (``actor_params``: every seed's final actor): close the
        logs, write metrics.csv, curves.png and (``final_report``) the final report, print
        its table. Returns the names written in the run folder."""
        for sink in self._sinks or ():
            sink.close()
        self._sinks = None
        names = [write_metrics_csv(self.run_dir).name]
        shares = [r["trained_share"] for r in metrics_rows(self.run_dir) if "trained_share" in r]
        if shares and max(shares) == 0:
            warnings.warn(
                f"{self.run_dir}: the learner trained on no scenario in this run: "
                f"{self.cfg.algo} trains only on replayed levels (robust PLR), and no "
                "level buffer held min_fill x buffer levels, so none was replayed. Give "
                "it more generations or scenarios, or --algo-options buffer=N, min_fill=F "
                "or train_new_levels=true",
                stacklevel=2,
            )
        if self.cfg.tensorboard and (self.run_dir / TB_DIR).is_dir():
            names.append(f"{TB_DIR}/")
        curves = plot_run(self.run_dir) if self.cfg.curves else None
        if curves is not None:
            names.append(curves.name)
        if self.cfg.final_games and final_report:
            if not self.cfg.quiet:
                self.log(f"playing the final report ({self.cfg.final_games} games a player) ...")
            report = final.evaluate(
                make_env(self.cfg),
                make_actor(self.cfg),
                actor_params,
                self.seeds,
                self.cfg.final_games,
                untrained=self._untrained,
                algo=self.cfg.algo,
            )
            names += [p.name for p in final.write(report, self.run_dir)]
            if not self.cfg.quiet:
                self.log(final.summary(report))
                self.log(final.table(report))
        return names
