"""Intervals over seeds (gemsjax.evaluation.stats) against direct computations, and
benchmarks/compare_reproductions.py over a small made-up reproduce folder."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gemsjax.evaluation import stats


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-100, 100), min_size=2, max_size=12))
def test_bootstrap_interval_brackets_the_resampled_means(x):
    lo, hi = stats.bootstrap_interval(x, reps=2000)
    assert min(x) - 1e-9 <= lo <= hi <= max(x) + 1e-9
    # the percentiles of the same resampling done here
    means = np.random.default_rng(0).choice(np.asarray(x), (2000, len(x))).mean(1)
    assert lo == pytest.approx(np.percentile(means, 2.5))
    assert hi == pytest.approx(np.percentile(means, 97.5))


def test_bootstrap_interval_of_one_value_and_of_none():
    assert stats.bootstrap_interval([3.0]) == (3.0, 3.0)
    with pytest.raises(ValueError):
        stats.bootstrap_interval([])


def test_seed_scores_average_each_seed_over_the_other_methods():
    def row(m, s, o, os, win, loss):
        return dict(
            method=m,
            seed=s,
            opponent=o,
            opponent_seed=os,
            win=win,
            tie=100 - win - loss,
            loss=loss,
            **{"return": 0},
        )

    rows = [
        row("a", "0", "b", "0", 60, 20),
        row("a", "0", "b", "1", 40, 40),
        row("a", "1", "b", "0", 10, 80),
        row("a", "1", "b", "1", 30, 50),
        row("a", "0", "a", "1", 99, 0),  # its own seeds: left out
        row("a", "0", "scripted", "", 0, 100),  # a reference player: left out
        row("b", "0", "a", "0", 20, 60),
        row("b", "1", "a", "1", 50, 30),
        row("scripted", "", "a", "0", 100, 0),
    ]
    got = stats.seed_scores(rows, ["a", "b"])
    np.testing.assert_allclose(got["a"], [50.0, 20.0])
    np.testing.assert_allclose(got["b"], [20.0, 50.0])
    margin = stats.seed_scores(rows, ["a", "b"], metric="margin")
    np.testing.assert_allclose(margin["a"], [20.0, -45.0])
    # with a third method of one seed, each opponent method weighs a half,
    # whatever its number of seeds
    rows += [row("a", "0", "c", "0", 100, 0), row("a", "1", "c", "0", 0, 0)]
    got = stats.seed_scores(rows, ["a", "b", "c"])
    np.testing.assert_allclose(got["a"], [(50.0 + 100.0) / 2, (20.0 + 0.0) / 2])


def test_compare_reproductions_reads_the_folders_reproduce_writes(tmp_path, capsys):
    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location(
        "compare_reproductions", root / "benchmarks/compare_reproductions.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    run = tmp_path / "variant"
    (run / "gems").mkdir(parents=True)
    head = "method,seed,opponent,opponent_seed,win,tie,loss,return\n"
    rows = [
        "gems,0,fsp,0,60,0,40,0", "gems,0,fsp,1,40,0,60,0",
        "gems,1,fsp,0,80,0,20,0", "gems,1,fsp,1,80,0,20,0",
        "fsp,0,gems,0,40,0,60,0", "fsp,1,gems,1,20,0,80,0",
        "gems,0,scripted,,30,0,70,0", "gems,1,scripted,,50,0,50,0",
        "scripted,,gems,0,70,0,30,0",
    ]  # fmt: skip
    (run / "agents.csv").write_text(head + "\n".join(rows) + "\n")
    metrics = "epoch,seed,env_steps,genopt_share,scored_share\n"
    metrics += "1,0,100,0.5,1\n1,1,100,0.3,0.5\n2,0,200,0.2,0.1\n2,1,200,0.4,0.3\n"
    (run / "gems" / "metrics.csv").write_text(metrics)
    mod.main([f"v1={run}", "--marks", "2"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["v1_gems_win_pct"] == 65.0 and out["v1_gems_rank"] == 1
    assert out["v1_fsp_win_pct"] == 30.0 and out["v1_fsp_rank"] == 2
    assert out["v1_gems_scripted_margin_pct"] == -20.0
    # margin against the others, per seed: gems (20 - 20) / 2 = 0 and +60; fsp -20 and -60
    assert out["v1_gems_margin_pct"] == 30.0 and out["v1_fsp_margin_pct"] == -40.0
    assert out["v1_gems_margin_lo"] <= 30.0 <= out["v1_gems_margin_hi"]
    assert out["v1_gems_tie_pct"] == 0.0
    assert out["v1_gems_final_genopt_share"] == 0.3 and out["v1_gems_final_scored_share"] == 0.2
    assert out["v1_gems_win_lo"] <= 65.0 <= out["v1_gems_win_hi"]
    # head to head: GEMS's own four records with FSP's seeds (not FSP's rows of them)
    assert (out["v1_gems_vs_fsp_win_pct"], out["v1_gems_vs_fsp_loss_pct"]) == (65.0, 35.0)
    # --methods scores a subset, each method against the others of the list only
    psro = ["psro,0,gems,0,100,0,0,0", "gems,0,psro,0,0,0,100,0", "gems,1,psro,0,0,0,100,0"]
    (run / "agents.csv").write_text(head + "\n".join(rows + psro) + "\n")
    mod.main([f"v1={run}", "--marks", "2"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    # psro in: each seed half against fsp (50, 80), half against psro (0)
    assert out["v1_gems_win_pct"] == pytest.approx((25 + 40) / 2, abs=0.01)
    mod.main([f"v1={run}", "--methods", "fsp,gems"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["v1_gems_win_pct"] == 65.0 and "v1_psro_win_pct" not in out
    with pytest.raises(SystemExit):
        mod.main([f"v1={run}", "--methods", "fsp,maestro"])
    # A+B pools two folders: B's further GEMS seed against the same fsp agents
    # (their game against each other recorded in both, counted once)
    more = tmp_path / "more"
    (more / "gems").mkdir(parents=True)
    shared = ["fsp,0,fsp,1,50,0,50,0"]
    (run / "agents.csv").write_text(head + "\n".join(rows + shared) + "\n")
    extra = ["gems,2,fsp,0,20,0,80,0", "gems,2,fsp,1,20,0,80,0", "fsp,0,gems,2,80,0,20,0"]
    (more / "agents.csv").write_text(head + "\n".join(extra + shared) + "\n")
    (more / "gems" / "metrics.csv").write_text(metrics.replace(",1,", ",2,"))
    mod.main([f"v1={run}+{more}", "--marks", "2"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["v1_gems_win_pct"] == pytest.approx((50 + 80 + 20) / 3, abs=0.01)
    assert out["v1_gems_margin_pct"] == pytest.approx((0 + 60 - 60) / 3, abs=0.01)
    # fsp 0 against gems seeds 0 and 2 (40, 80); fsp 1 against gems 1 (20)
    assert out["v1_fsp_win_pct"] == pytest.approx((60 + 20) / 2, abs=0.01)
    # the same seed's game recorded with different results is refused
    clash = ["gems,0,fsp,0,10,0,90,0"]
    (more / "agents.csv").write_text(head + "\n".join(extra + clash) + "\n")
    with pytest.raises(SystemExit):
        mod.main([f"v1={run}+{more}"])
