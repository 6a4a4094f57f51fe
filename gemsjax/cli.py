"""The command line: ``gemsjax train`` (also plain ``gemsjax`` and ``python
train.py``), ``gemsjax eval`` and ``gemsjax render``.

    gemsjax train                         # a short GEMS run on Pong
    gemsjax train --env volley --steps 7000000 --num-seeds 3
    gemsjax train --resume runs/pong-gems-20261212-101500-3f9a1c
    gemsjax train --resume runs/pong-gems-20261212-101500-3f9a1c --steps 2000000
    gemsjax train --help                  # every option, explained
    gemsjax eval RUN_DIR [RUN_DIR ...]    # round robin between trained runs
    gemsjax render RUN_DIR --out match.gif  # watch a trained agent play

Results go to the run folder (config.json, metrics.jsonl, checkpoint.msgpack,
library/, agent.msgpack; for people: final.md and final.json, the trained agent against the
game's reference players; curves.png; metrics.csv; TensorBoard files in tb/); use
the agent with ``gemsjax.load_agent(run_dir)``. With --resume only --steps (the
budget), --ppo.lr, --sac.lr, --quiet, --log-every-chunks and --epochs-per-chunk may be
given; they are recorded in the run's config.json. Exit codes: 2 bad settings or
folder, 3 a non-finite loss, 74 a failed write, 75 the watchdog
(GEMSJAX_WATCHDOG_S) stopped a stalled call, 130 Ctrl-C; the last good checkpoint
is kept in each case.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import os
import sys
import textwrap
import typing
from typing import Annotated, Literal

import jax
import tyro

import envs_jax
from gemsjax import curricula, eval_cli, render_cli
from gemsjax.checkpoint import RunError
from gemsjax.config import TrainConfig, field_paths, import_plugins
from gemsjax.learners import LEARNERS, PPOConfig, SACConfig
from gemsjax.run import SaveFailed, TrainingDiverged, TrainingInterrupted, train

SUBCOMMANDS = """\
usage: gemsjax [train] [OPTIONS] | gemsjax eval RUN_DIR ... | gemsjax render RUN ...

subcommands:
  train   train an agent (the default: `gemsjax` alone is `gemsjax train`)
  eval    round robin between trained runs: the paper's tables (gemsjax eval --help)
  render  watch a match: a trained run against a player, as a GIF (gemsjax render --help)

`python train.py ...` is the same command. The options of train follow.
"""

EIGEN_FLAG = "--xla_cpu_multi_thread_eigen"
SCHEDULER_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler"
CPU_FLAGS = (
    (EIGEN_FLAG, "GEMSJAX_CPU_MULTI_THREAD_EIGEN"),
    (SCHEDULER_FLAG, "GEMSJAX_CPU_CONCURRENT_SCHEDULER"),
)
"""XLA CPU flags that :func:`configure_runtime` turns off, each with the variable
that keeps XLA's default."""


def _env_on(name: str) -> bool:
    """Whether the environment variable ``name`` says yes (1, true, yes, on)."""
    return os.environ.get(name, "0").strip().lower() in ("1", "true", "yes", "on")


def configure_runtime() -> None:
    """Three settings for JAX's CPU client, which the command line applies before
    JAX computes anything (call it first to get them in a program of your own).
    Each guards against a wedge: every worker idle and the main thread waiting
    for good in CpuPjRtRawLoadedExecutable::Execute (gdb) on a program that never
    finishes.

    - XLA's concurrency-optimized scheduler off: it orders a program's thunks to
      run side by side; with it on, making ten seeds' GEMS Pong states wedged in 6
      of 10 fresh processes, with it off in none of 14 (docs/architecture.md).
      GEMSJAX_CPU_CONCURRENT_SCHEDULER=1, or the flag given in XLA_FLAGS, keeps it.
    - XLA's CPU intra-op (Eigen) thread pool off: the same stacks are reported for
      vmapped programs in PyAutoLabs/PyAutoFit#1528, avoided there by this flag.
      The trainer's matmuls are small; the pool buys nothing measurable here
      (docs/performance.md). GEMSJAX_CPU_MULTI_THREAD_EIGEN=1, or the flag given
      in XLA_FLAGS, keeps it on.
    - Synchronous CPU dispatch: the asynchronous dispatch can lose a wake-up and
      leave a program waiting for an array that is never computed
      (jax-ml/jax#25861). The trainer dispatches a few large compiled chunks, so
      running them inline costs nothing measurable.
      JAX_CPU_ENABLE_ASYNC_DISPATCH=1 keeps it asynchronous.

    XLA reads XLA_FLAGS when its CPU client is made (JAX's first computation), and
    the dispatch setting is read then too; after that, neither changes anything.
    The XLA flags name CPU passes only: GPU programs compile as before.
    """
    for flag, keep in CPU_FLAGS:
        flags = os.environ.get("XLA_FLAGS", "")
        if flag not in flags and not _env_on(keep):
            os.environ["XLA_FLAGS"] = f"{flags} {flag}=false".strip()
    jax.config.update("jax_cpu_enable_async_dispatch", _env_on("JAX_CPU_ENABLE_ASYNC_DISPATCH"))


def field_docs(cls) -> dict[str, str]:
    """A dataclass's field docstrings (the string after each field), one line each."""
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    docs = {}
    for node, after in zip(body, body[1:], strict=False):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def _flags_type(cls, choices: dict[str, tuple[str, ...]], nested: dict[str, type]):
    """``cls`` as the parser sees it: help text as flowing lines (the docstrings are
    wrapped for the source), ``choices`` as Literal types so ``--help`` lists them
    and the parser checks them, ``nested`` dataclass fields replaced by their own
    flag types."""
    hints, docs = typing.get_type_hints(cls), field_docs(cls)
    fields = []
    for f in dataclasses.fields(cls):
        kind = hints[f.name]
        if f.name in nested:
            kind = nested[f.name]
            default = dataclasses.field(default_factory=kind)
        else:
            if f.name in choices:
                kind = Literal[choices[f.name]]
            default = dataclasses.field(default=f.default)
        kind = Annotated[kind, tyro.conf.arg(help=docs.get(f.name, ""))]
        fields.append((f.name, kind, default))
    return dataclasses.make_dataclass(cls.__name__, fields, frozen=True)


def parse_train_flags(argv: list[str]) -> TrainConfig:
    """``gemsjax train``'s flags as a TrainConfig. Modules named by ``--imports`` are
    imported first, so the games and methods they register are choices too."""
    if "--imports" in argv:
        i = argv.index("--imports") + 1
        names = []
        while i < len(argv) and not argv[i].startswith("-"):
            names.append(argv[i])
            i += 1
        import_plugins(names)
    choices = {
        "env": tuple(envs_jax.registered()),
        "algo": tuple(curricula.registered()),
        "learner": LEARNERS + ("paper",),
    }
    nested = {"ppo": _flags_type(PPOConfig, {}, {}), "sac": _flags_type(SACConfig, {}, {})}
    flags_type = _flags_type(TrainConfig, choices, nested)
    description = "Train an agent with GEMS (or a baseline) on one of the games."
    flags = tyro.cli(flags_type, args=argv, description=description, prog="gemsjax train")
    values = {f.name: getattr(flags, f.name) for f in dataclasses.fields(flags)}
    values["ppo"] = PPOConfig(**dataclasses.asdict(values["ppo"]))
    values["sac"] = SACConfig(**dataclasses.asdict(values["sac"]))
    return TrainConfig(**values)


def given_fields(argv: list[str]) -> set[str]:
    """The settings named on a command line (dotted, as in
    :func:`gemsjax.config.field_paths`), whatever their values: ``--resume`` tells
    an override from a default by its presence. Reads ``--flag``, ``--flag=value``,
    underscores or hyphens, and ``--no-flag`` of a boolean."""
    paths = set(field_paths())
    out = set()
    for token in argv:
        if not token.startswith("--") or token == "--":
            continue
        name = token[2:].split("=", 1)[0].replace("-", "_")
        head, dot, last = name.rpartition(".")
        if name in paths:
            out.add(name)
        elif last.startswith("no_") and f"{head}{dot}{last[3:]}" in paths:
            out.add(f"{head}{dot}{last[3:]}")
    return out


EXIT_ERROR, EXIT_DIVERGED, EXIT_SAVE, EXIT_INTERRUPTED = 2, 3, 74, 130
"""Exit codes of ``gemsjax train``: bad settings or folder; a non-finite loss; a
write that failed (a full disk); Ctrl-C. The watchdog exits with
:data:`gemsjax.run.WATCHDOG_EXIT` (75). Each keeps the last good checkpoint."""


def train_main(argv: list[str]) -> int:
    try:
        config = parse_train_flags(argv)
        train(config, given=given_fields(argv))
    except (ValueError, RunError) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_ERROR
    except TrainingDiverged as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_DIVERGED
    except SaveFailed as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_SAVE
    except TrainingInterrupted as e:
        print(f"\nerror: {e}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except KeyboardInterrupt:
        print("\nerror: interrupted; nothing was written", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


def main(argv: list[str] | None = None) -> int:
    """``gemsjax [train] FLAGS``, ``gemsjax eval RUN_DIR ...`` or ``gemsjax render
    RUN_DIR ...``."""
    configure_runtime()
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["eval"]:
        return eval_cli.main(argv[1:])
    if argv[:1] == ["render"]:
        return render_cli.main(argv[1:])
    if argv[:1] != ["train"] and ("-h" in argv or "--help" in argv):
        print(SUBCOMMANDS)
    if argv[:1] == ["train"]:
        argv = argv[1:]
    return train_main(argv)


if __name__ == "__main__":
    sys.exit(main())
