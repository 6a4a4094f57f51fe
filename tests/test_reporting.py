"""What a run writes for people: the final report against the reference players,
curves.png, metrics.csv, TensorBoard event files and W&B logs, each checked
against metrics.jsonl or a direct evaluation; the flags that turn them off."""

import csv
import dataclasses
import json
import shutil
import struct
import sys
import types

import jax
import numpy as np
import pytest
from helpers import tiny_config

import envs_jax
import train as train_cli
from gemsjax import acting, checkpoint, load_agent, trainer
from gemsjax.config import resolve
from gemsjax.evaluation import final, runs, train_logs
from gemsjax.run import train

GAMES = 20


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """Two seeds, four epochs in two chunks of one compiled size."""
    out = tmp_path_factory.mktemp("reporting") / "run"
    cfg = tiny_config(out=str(out), num_seeds=2, epochs=4, epochs_per_chunk=2, final_games=GAMES)
    cfg = dataclasses.replace(cfg, tensorboard=True, curves=True)
    return train(cfg)


def _jsonl(run_dir):
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def read_scalars(folder):
    """``{(tag, step): value}`` of the event files in ``folder``: TFRecord frames
    (length, its CRC, the Event proto, its CRC) read with tensorboardX's protos."""
    from tensorboardX.proto import event_pb2

    out = {}
    for path in sorted(folder.glob("events.out.tfevents.*")):
        data, i = path.read_bytes(), 0
        while i < len(data):
            (n,) = struct.unpack("<Q", data[i : i + 8])
            event = event_pb2.Event.FromString(data[i + 12 : i + 12 + n])
            i += 12 + n + 4
            for v in event.summary.value:
                out[(v.tag, event.step)] = v.simple_value
    return out


def test_the_run_folder_holds_the_reports(run):
    for name in ("final.md", "final.json", "metrics.csv"):
        assert (run / name).stat().st_size > 0
    assert (run / "curves.png").read_bytes()[:4] == b"\x89PNG"
    for seed in (0, 1):
        assert list((run / "tb" / f"seed_{seed}").glob("events.out.tfevents.*"))


def test_metrics_csv_matches_the_jsonl(run, tmp_path):
    rows = _jsonl(run)
    with open(run / "metrics.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert len(table) == len(rows) == 2 * 4
    assert list(table[0]) == list(rows[0])
    for r, t in zip(rows, table, strict=True):
        # float32 metrics read back as the same float32, the rest exactly
        assert {k: np.float32(t[k]) for k in r} == {k: np.float32(v) for k, v in r.items()}
        exact = {k for k, v in r.items() if not isinstance(v, float) or np.float32(v) != v}
        assert {k: float(t[k]) for k in exact} == {k: float(r[k]) for k in exact}
    # fewer digits than Python's repr where a float is a float32
    loss = [float(row["policy_loss"]) for row in table]
    assert all(len(row["policy_loss"]) <= 15 for row in table) and any(loss)
    # the function works on any run folder, into any file
    other = runs.write_metrics_csv(run, tmp_path / "m.csv")
    assert other.read_text() == (run / "metrics.csv").read_text()


def test_tensorboard_scalars_match_the_jsonl(run):
    pytest.importorskip("tensorboardX")
    rows = _jsonl(run)
    for seed in (0, 1):
        scalars = read_scalars(run / "tb" / f"seed_{seed}")
        mine = [r for r in rows if r["seed"] == seed]
        keys = [k for k in mine[0] if k not in ("seed", "env_steps")]
        assert len(scalars) == len(mine) * len(keys)
        for r in mine:
            for k in keys:  # event files keep float32
                assert scalars[(k, r["env_steps"])] == pytest.approx(r[k], rel=1e-6, abs=1e-30)


def test_final_report_matches_a_direct_evaluation(run):
    report = final.read(run)
    cfg = resolve(tiny_config(num_seeds=2))
    env = envs_jax.make("pong")
    assert report["opponents"] == ["random", "zero", "scripted"] and report["games"] == GAMES
    key = jax.random.PRNGKey(0)
    psi = acting.balanced_psi(env.spec, key, GAMES)
    players = {
        "random": acting.random_policy(1),
        "zero": acting.zero_policy(1),
        "scripted": acting.scripted_policy(env),
    }

    agents = [load_agent(run, i) for i in (0, 1)]
    actor = agents[0].actor

    def stats(res):
        o = np.asarray(res.outcome)
        wtl = [100 * (o > 0).mean(), 100 * (o == 0).mean(), 100 * (o < 0).mean()]
        return wtl, float(np.asarray(res.ego_return).mean())

    untrained = trainer.init_states(trainer.make_learner(cfg), [0]).params["actor"]
    untrained = jax.tree.map(lambda x: x[0], untrained)
    md = (run / "final.md").read_text()
    for name, opponent in players.items():
        direct = jax.jit(
            lambda p, opponent=opponent: acting.play(
                env, acting.actor_policy(actor, p), opponent, psi, jax.random.fold_in(key, 1)
            )
        )
        entry = report["trained"][name]
        for i, agent in enumerate(agents):
            wtl, ret = stats(direct(agent.params))
            row = entry["per_seed"][i]
            assert row["seed"] == agent.seed
            assert [row["win"], row["tie"], row["loss"]] == pytest.approx(wtl)
            assert row["return"] == pytest.approx(ret, abs=1e-5)
        wins = [r["win"] for r in entry["per_seed"]]
        assert entry["win"] == pytest.approx(np.mean(wins))
        assert entry["win_std"] == pytest.approx(np.std(wins, ddof=1))
        assert f"| trained (2 seeds) | {name} | {entry['win']:.0f} ± {entry['win_std']:.0f} |" in md
        wtl, ret = stats(direct(untrained))
        row = report["untrained"][name]
        assert [row["win"], row["tie"], row["loss"]] == pytest.approx(wtl)
        assert f"| untrained (seed 0) | {name} | {row['win']:.0f} | {row['tie']:.0f} |" in md


def test_a_resumed_run_reports_as_the_uninterrupted_one(run, tmp_path):
    # The untrained row is seed 0's initial actor, made again on resume.
    cfg = checkpoint.load_config(run)
    part = train(dataclasses.replace(cfg, out=str(tmp_path / "part"), steps=cfg.steps // 2))
    train(dataclasses.replace(cfg, out=None, resume=str(part), steps=cfg.steps))
    a, b = (json.loads((d / "final.json").read_text()) for d in (run, part))
    a.pop("seconds"), b.pop("seconds")
    assert a["untrained"] and a == b


def test_flags_turn_the_logs_off(tmp_path, capsys):
    out = tmp_path / "off"
    argv = ["--scenarios", "4", "--rollout-len", "300", "--rollouts-per-epoch", "1"]
    argv += ["--epoch-steps", "0"]
    argv += ["--steps", "1200", "--library-capacity", "4", "--ppo.hidden", "8", "8"]
    argv += ["--ppo.num-minibatches", "1", "--ppo.update-epochs", "1", "--out", str(out)]
    assert train_cli.main([*argv, "--no-tensorboard", "--final-games", "0"]) == 0
    printed = capsys.readouterr().out
    notice = printed.index("compiling the training program")
    assert notice < printed.index("compiled a chunk of 1 epoch(s) in")
    assert "final report" not in printed and "metrics.csv, curves.png)" in printed
    assert not (out / "tb").exists()
    assert not (out / "final.md").exists() and not (out / "final.json").exists()
    assert (out / "metrics.csv").is_file() and (out / "curves.png").is_file()
    config = json.loads((out / "config.json").read_text())
    assert config["tensorboard"] is False and config["final_games"] == 0
    no_curves = tmp_path / "no-curves"
    argv[argv.index("--out") + 1] = str(no_curves)
    assert train_cli.main([*argv, "--no-curves", "--final-games", "0"]) == 0
    assert not (no_curves / "curves.png").exists() and (no_curves / "tb").is_dir()
    assert "metrics.csv, tb/)" in capsys.readouterr().out


def _copy(run, tmp_path, **changes):
    """The run folder without its logs, and its configuration with ``changes``."""
    copy = tmp_path / "copy"
    shutil.copytree(run, copy, ignore=shutil.ignore_patterns("tb", "final.*", "metrics.csv"))
    changes = {"tensorboard": True, "curves": True, **changes}
    cfg = resolve(tiny_config(num_seeds=2, epochs=4, out=str(copy), **changes))
    return copy, cfg


def test_wandb_gets_the_metrics(run, tmp_path, monkeypatch):
    calls = []

    class FakeRun:
        def log(self, data, step):
            calls.append((step, data))

        def finish(self):
            calls.append("finish")

    fake = types.SimpleNamespace(init=lambda **kw: calls.append(kw) or FakeRun())
    monkeypatch.setitem(sys.modules, "wandb", fake)
    copy, cfg = _copy(run, tmp_path, wandb=True, tensorboard=False, final_games=0)
    logs = train_logs.TrainLogs(cfg, copy, log=lambda *a: None)
    logs.chunk_done(1, 2)
    logs.chunk_done(3, 4)
    logs.finish(None)
    init, *logged, done = calls
    assert init["id"] == (copy / "wandb_id").read_text().strip() and init["resume"] == "allow"
    assert init["config"]["num_seeds"] == 2 and done == "finish"
    rows = _jsonl(run)
    assert [step for step, _ in logged] == sorted({r["env_steps"] for r in rows})
    for step, data in logged:
        for r in (r for r in rows if r["env_steps"] == step):
            assert data[f"seed_{r['seed']}/win_rate"] == r["win_rate"]
            assert data[f"seed_{r['seed']}/mean_regret"] == r["mean_regret"]


def test_missing_optional_packages(run, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "wandb", None)  # import wandb now fails
    with pytest.raises(ValueError, match="pip install wandb"):
        train(tiny_config(out=str(tmp_path / "w"), wandb=True))
    assert not (tmp_path / "w").exists()
    monkeypatch.setitem(sys.modules, "tensorboardX", None)
    copy, cfg = _copy(run, tmp_path, final_games=0)
    printed = []
    logs = train_logs.TrainLogs(cfg, copy, log=printed.append)
    logs.chunk_done(1, 4)
    assert logs.finish(None) == ["metrics.csv", "curves.png"]
    assert len(printed) == 1 and "tensorboardX is not installed" in printed[0]
    assert not (copy / "tb").exists()
