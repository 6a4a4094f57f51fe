"""Train an agent with GEMS (or a baseline) on one of the games.

    python train.py                       # a short GEMS run on Pong
    python train.py --env volley --steps 7000000 --num-seeds 3
    python train.py --resume runs/pong-gems-20261212-101500
    python train.py --help                # every option, explained
    python train.py eval RUN_DIR [RUN_DIR ...]   # round robin between trained runs

Results go to the run folder (config.json, metrics.jsonl, checkpoint.msgpack,
agent.msgpack); use them with ``gemsjax.load_agent(run_dir)``.
"""

from __future__ import annotations

import sys

import tyro

from gemsjax.checkpoint import RunError
from gemsjax.config import TrainConfig
from gemsjax.run import TrainingDiverged, train


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["eval"]:
        from gemsjax.eval_cli import main as eval_main

        return eval_main(argv[1:])
    config = tyro.cli(TrainConfig, args=argv, description=__doc__)
    try:
        train(config)
    except (ValueError, RunError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except TrainingDiverged as e:
        print(f"error: {e}", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
