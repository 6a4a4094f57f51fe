"""The round robin (paper 4.3): the vectorised tournament against a plain loop of
evaluation.play, W:T:L bookkeeping, mirror symmetry, side balance, reference
players, the tables and plots, `train.py eval`, and matplotlib kept to the plots."""

import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import envs_jax
import train as train_cli
from gemsjax import checkpoint as ckpt
from gemsjax import evaluation, load_agent
from gemsjax.checkpoint import RunError
from gemsjax.config import PPOConfig, TrainConfig
from gemsjax.evaluation import output, report, tournament
from gemsjax.evaluation import runs as runs_mod
from gemsjax.run import train

GAMES = 20
TINY = dict(
    env="pong",
    scenarios=8,
    rollout_len=75,
    epoch_steps=0,
    steps=8 * 300 * 2,
    num_seeds=2,
    quiet=True,
    library_capacity=8,
    epochs_per_chunk=1,
    snapshot_every=8 * 300,  # one epoch: interim snapshots after epochs 1 and 2
    final_games=0,
    tensorboard=False,  # tests/test_reporting.py checks the run's own logs
    curves=False,
    ppo=PPOConfig(hidden=(16, 16), num_minibatches=2, update_epochs=1),
)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    return [
        train(TrainConfig(algo=algo, out=str(root / algo), **TINY))
        for algo in ("gems", "fsp", "selfplay")
    ]


@pytest.fixture(scope="module")
def rr(runs):
    return tournament.round_robin(runs, games=GAMES, include_scripted=True)


def _reference(agent_ref):
    if agent_ref.kind == tournament.SCRIPTED:
        return evaluation.scripted_policy("pong")
    if agent_ref.kind == tournament.ZERO:
        return evaluation.zero_policy(1)
    return evaluation.random_policy(1)


def test_vectorised_matches_a_loop_over_pairs(rr, runs):
    assert [a.method for a in rr.agents] == ["gems"] * 2 + ["fsp"] * 2 + ["selfplay"] * 2 + [
        "scripted",
        "random",
        "zero",
    ]
    env = envs_jax.make("pong")
    loaded = {(r, s): load_agent(path, s) for r, path in enumerate(runs) for s in range(2)}
    actor = loaded[0, 0].actor

    def params(a):
        return loaded[rr.agents[a].run, rr.agents[a].seed_index].params

    @jax.jit
    def nn_vs_nn(pe, po, psi, key):
        e, o = evaluation.actor_policy(actor, pe), evaluation.actor_policy(actor, po)
        return evaluation.play(env, e, o, psi, key)

    def check(a, b, res):
        np.testing.assert_array_equal(np.asarray(res.outcome), rr.outcome[a, b], err_msg=(a, b))
        np.testing.assert_allclose(np.asarray(res.ego_return), rr.ego_return[a, b], atol=1e-6)

    assert rr.played.all()  # every ordered pair, self matches included
    nn = [a for a, ag in enumerate(rr.agents) if ag.kind == tournament.ACTOR]
    for a in nn:
        for b in nn:
            check(a, b, nn_vs_nn(params(a), params(b), rr.psi_for(a, b), rr.key))
    # Reference players: the scripted tracker (6), the random player (7), zeros (8).
    for a, b in [(6, 0), (3, 6), (7, 6), (6, 7), (7, 7), (8, 0), (2, 8), (8, 6), (7, 8)]:
        e = _reference(rr.agents[a]) if a >= 6 else evaluation.actor_policy(actor, params(a))
        o = _reference(rr.agents[b]) if b >= 6 else evaluation.actor_policy(actor, params(b))
        check(
            a,
            b,
            jax.jit(lambda psi, key, e=e, o=o: evaluation.play(env, e, o, psi, key))(
                rr.psi_for(a, b), rr.key
            ),
        )


def test_chunked_calls_give_the_same_games(rr, runs):
    chunked = tournament.round_robin(
        rr.runs, games=GAMES, include_scripted=True, max_games_per_call=5 * GAMES + 3
    )
    np.testing.assert_array_equal(chunked.outcome, rr.outcome)
    np.testing.assert_array_equal(chunked.played, rr.played)
    np.testing.assert_allclose(chunked.ego_return, rr.ego_return)


def test_a_games_call_limit_chunks_the_round_robin(rr, runs, monkeypatch):
    # A game that caps its calls (ACM: host simulators) is played in chunks of its
    # cap when the caller gives none, the same games; a caller's value wins.
    monkeypatch.setattr(type(envs_jax.make("pong")), "max_games_per_call", 5 * GAMES + 3)
    capped, given = [], []
    chunked = tournament.round_robin(rr.runs, games=GAMES, include_scripted=True, log=capped.append)
    tournament.round_robin(
        rr.runs, games=GAMES, include_scripted=True, max_games_per_call=10**6, log=given.append
    )
    played = lambda lines: [line for line in lines if line.startswith("played")]  # noqa: E731
    pairs = int(played(given)[-1].split()[1].split("/")[1])
    assert len(played(given)) == 1
    assert len(played(capped)) == -(-pairs // 5)  # 5 pairs of GAMES games a call
    np.testing.assert_array_equal(chunked.outcome, rr.outcome)
    np.testing.assert_allclose(chunked.ego_return, rr.ego_return)


def test_mirrored_pairs_are_played_once_and_equal_playing_both(rr):
    lines = []
    both = tournament.round_robin(
        rr.runs, games=GAMES, include_scripted=True, mirror=False, log=lines.append
    )
    np.testing.assert_array_equal(both.outcome, rr.outcome)
    np.testing.assert_array_equal(both.ego_return, rr.ego_return)
    np.testing.assert_array_equal(both.played, rr.played)
    # Without the mirror every ordered pair is played; with it, the pairs below the
    # diagonal are filled in, except those with the random player (seat-bound noise).
    A = len(rr.agents)
    assert lines[-1] == f"played {A * A}/{A * A} pairs x {GAMES} games"
    lines.clear()
    tournament.round_robin(rr.runs, games=GAMES, include_scripted=True, log=lines.append)
    noisy = [a for a, ag in enumerate(rr.agents) if ag.kind == tournament.RANDOM]
    n = sum(1 for a in range(A) for b in range(A) if a <= b or {a, b} & set(noisy))
    assert n == A * (A + 1) // 2 + A - 1  # one random player
    assert lines[-1] == f"played {n}/{n} pairs x {GAMES} games"


def test_challengers_play_only_the_field(rr):
    # selfplay challenges the field (gems, fsp): its agents play the field's and the
    # references in both orders, nothing else is played, and each game played is
    # the full round robin's (same agents' order, same scenarios).
    cr = tournament.round_robin(
        rr.runs, games=GAMES, include_scripted=True, challengers=["selfplay"]
    )
    assert [a.name for a in cr.agents] == [a.name for a in rr.agents]
    challenger = np.array([a.method == "selfplay" for a in cr.agents])
    np.testing.assert_array_equal(cr.played, challenger[:, None] != challenger[None, :])
    np.testing.assert_array_equal(cr.outcome[cr.played], rr.outcome[cr.played])
    np.testing.assert_array_equal(cr.ego_return[cr.played], rr.ego_return[cr.played])
    assert not cr.outcome[~cr.played].any()
    # The challenger's figures against others are its figures against the field.
    m = cr.methods.index("selfplay")
    field = [cr.methods.index(f) for f in ("gems", "fsp")]
    assert cr.overall["selfplay"]["vs_others"]["win"] == pytest.approx(
        np.mean([cr.pair["win"][m, j] for j in field])
    )
    assert np.isnan(cr.pair["win"][m, m])
    assert cr.to_dict()["challengers"] == ["selfplay"]
    assert "Challengers selfplay played only" in report.markdown_report(cr)
    with pytest.raises(ckpt.RunError, match="not among the runs' labels"):
        tournament.round_robin(rr.runs, games=GAMES, challengers=["psro"])
    with pytest.raises(ckpt.RunError, match="no field"):
        tournament.round_robin(rr.runs, games=GAMES, challengers=["gems", "fsp", "selfplay"])


def test_win_tie_loss_add_up(rr):
    stats = rr.agent_stats()
    np.testing.assert_allclose(stats["win"] + stats["tie"] + stats["loss"], 100.0)
    p = rr.pair
    np.testing.assert_allclose(p["win"] + p["tie"] + p["loss"], 100.0)
    for entry in rr.overall.values():
        for e in entry.values():
            assert e["win"] + e["tie"] + e["loss"] == pytest.approx(100.0)
    # Seed pairs per entry: 2 x 2 across methods; within a method 2 self + 2 cross.
    assert p["n"][0, 1] == 4 and p["n"][0, 0] == 4 and p["n"][0, 3] == 2 and p["n"][3, 3] == 1
    # Table 1 "vs others" is the mean over the other trained methods.
    assert rr.overall["gems"]["vs_others"]["win"] == pytest.approx(p["win"][0, 1:3].mean())
    assert rr.overall["gems"]["vs_all"]["win"] == pytest.approx(p["win"][0, 0:3].mean())


def test_mirrored_games_are_antisymmetric(rr):
    det = [a for a, ag in enumerate(rr.agents) if ag.kind != tournament.RANDOM]
    for a in det:
        for b in det:
            if a == b:
                continue
            np.testing.assert_array_equal(rr.outcome[a, b], -rr.outcome[b, a])
            # Pong is zero-sum: b's return is -a's.
            np.testing.assert_allclose(rr.ego_return[a, b], -rr.ego_return[b, a])
        # Against itself: game 2k+1 is game 2k with the sides swapped.
        np.testing.assert_array_equal(rr.outcome[a, a, 0::2], -rr.outcome[a, a, 1::2])
    m = [i for i, name in enumerate(rr.methods) if name != "random"]
    sub = np.ix_(m, m)
    np.testing.assert_allclose(rr.pair["win"][sub], rr.pair["loss"][sub].T)
    np.testing.assert_allclose(rr.pair["tie"][sub], rr.pair["tie"][sub].T)


def test_each_agent_plays_each_side_equally_often(rr):
    env = envs_jax.make("pong")
    role = env.spec.role_gene
    keep = np.arange(env.spec.psi_dim) != role
    np.testing.assert_array_equal(rr.psi[0::2, keep], rr.psi[1::2, keep])  # same scenario
    for a in range(len(rr.agents)):
        for b in range(len(rr.agents)):
            psi = rr.psi_for(a, b)
            ego_right = np.asarray(env.ego_mask(psi))[:, 1]
            assert ego_right.sum() == GAMES // 2
            # b's games against a are a's games against b with the sides swapped.
            np.testing.assert_array_equal(rr.psi_for(b, a)[:, keep], psi[:, keep])
            if a != b:
                np.testing.assert_array_equal(
                    np.asarray(env.ego_mask(rr.psi_for(b, a)))[:, 1], ~ego_right
                )


def test_scripted_player_beats_random_and_untrained_agents(rr):
    s, r = rr.methods.index("scripted"), rr.methods.index("random")
    # The tracker wins most games; a random paddle's accidental spin beats it now
    # and then (Pong's paddle is slower than a spun ball).
    assert rr.pair["win"][s, r] >= 75 and rr.pair["win"][s, r] - rr.pair["loss"][s, r] >= 55
    assert rr.pair["win"][r, s] <= 25
    assert rr.pair["return"][s, r] > 0.5
    tracker = rr.overall["scripted"]["vs_others"]
    assert tracker["win"] >= 80 and tracker["loss"] <= 10
    for m in rr.trained:
        assert rr.overall[m]["vs_others"]["win"] < tracker["win"]


def test_tables_and_data(rr, tmp_path):
    md = report.markdown_table1(rr)
    assert md.splitlines()[0].startswith("| Method | pong W:T:L vs others")
    assert len(md.splitlines()) == 2 + len(rr.methods)
    text = report.markdown_report(rr)
    for title in ("Table 1", "Table 3", "Table 5", "Mean return of each method"):
        assert title in text
    d = json.loads(json.dumps(rr.to_dict()))
    assert d["methods"] == rr.methods and len(d["agent_pairs"]) == int(rr.played.sum())
    curves = runs_mod.training_curves(rr.runs[0].path)
    assert curves["win_rate"].shape == (2, len(curves["env_steps"])) == (2, 2)


def test_labels(runs):
    loaded = runs_mod.load_runs([f"A={runs[1]}", ("B", runs[1]), runs[0]])
    assert [r.label for r in loaded] == ["A", "B", "gems"]
    same = runs_mod.load_runs([runs[1], runs[2]])
    assert [r.label for r in same] == ["fsp", "selfplay"]
    copy = runs[1].parent / "fsp-copy"
    shutil.copytree(runs[1], copy, dirs_exist_ok=True)
    assert [r.label for r in runs_mod.load_runs([runs[1], copy])] == ["fsp", "fsp-copy"]
    with pytest.raises(RunError, match="label=path"):
        runs_mod.load_runs([runs[1], runs[1]])


def test_cli_writes_tables_and_plots(runs, tmp_path, capsys):
    out = tmp_path / "eval"
    argv = ["eval", *map(str, runs), "--games", "4", "--include-scripted", "--out", str(out)]
    argv.append("--interim")
    assert train_cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert "| Method | pong W:T:L vs others" in printed and str(out) in printed
    for name in ("roundrobin.md", "table1.csv", "table3.csv", "table5.csv", "pairs.csv"):
        assert (out / name).stat().st_size > 0
    for name in ("heatmap.png", "curves.png", "interim.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    rows = (out / "table1.csv").read_text().splitlines()
    assert rows[0].startswith("Method,") and len(rows) == 1 + 3 + len(tournament.REFERENCES)


def test_interim_snapshots_and_round_robins(runs, rr, tmp_path):
    from gemsjax.agent import load_actor_stack, load_snapshot_stack

    for path in runs:
        assert ckpt.list_snapshots(path) == [2400, 4800]
        final, _ = load_actor_stack(path)
        snap, steps = load_snapshot_stack(path, 4800)
        assert steps == 4800
        jax.tree.map(np.testing.assert_array_equal, snap, final)
        first, _ = load_snapshot_stack(path, 2400)
        diff = jax.tree.map(lambda a, b: float(np.abs(a - b).max()), first, final)
        assert max(jax.tree.leaves(diff)) > 0  # a different policy one epoch earlier
    rrs = tournament.interim_round_robins(rr.runs, games=GAMES)
    assert sorted(rrs) == [2400, 4800]
    # The last snapshot is the final agent: the same games, the same results.
    np.testing.assert_array_equal(rrs[4800].outcome, rr.outcome)
    assert [a.name for a in rrs[2400].agents] == [a.name for a in rr.agents]
    rows = report.interim_rows(rrs, rr, 4800)
    assert len(rows) == 2 * len(rr.methods)
    by = {(r[0], r[1]): r for r in rows}
    assert by[4800, "gems"][2] == pytest.approx(rr.overall["gems"]["vs_others"]["win"])
    paths = output.write_interim(rows, "pong", tmp_path)
    assert {p.name for p in paths} == {"interim.csv", "interim.md", "interim.png"}
    assert (tmp_path / "interim.png").read_bytes()[:4] == b"\x89PNG"
    assert len((tmp_path / "interim.csv").read_text().splitlines()) == 1 + len(rows)
    # A run without snapshots at a mark: no common mark, nothing played.
    assert tournament.common_marks(rr.runs) == [2400, 4800]
    bare = tmp_path / "bare"
    shutil.copytree(runs[0], bare)
    shutil.rmtree(bare / "snapshots")
    assert tournament.common_marks(runs_mod.load_runs([runs[1], f"x={bare}"])) == []


def test_cli_errors(runs, tmp_path, capsys):
    assert train_cli.main(["eval", "--help"]) == 0
    assert "--include-scripted" in capsys.readouterr().out

    def fails(argv, match):
        assert train_cli.main(["eval", *map(str, argv)]) == 2
        err = capsys.readouterr().err
        assert match in err and "Traceback" not in err, err

    empty = tmp_path / "empty"
    empty.mkdir()
    fails([runs[0], empty], "not a gemsjax run")
    fails([runs[0], tmp_path / "missing"], "no such run folder")
    other = tmp_path / "volley-run"
    other.mkdir()
    cfg = json.loads((runs[0] / "config.json").read_text())
    (other / "config.json").write_text(json.dumps(dict(cfg, env="volley")))
    fails([runs[0], other], "runs of one game")
    fails([other], "has neither agent.msgpack nor checkpoint.msgpack")
    fails([runs[0], "--games", "5"], "--games must be even")
    fails([runs[0], runs[1], "--challengers", "psro"], "not among the runs' labels")


def test_only_the_plots_load_matplotlib():
    code = (
        "import sys\n"
        "import gemsjax.evaluation, gemsjax.evaluation.matches, gemsjax.evaluation.runs\n"
        "import gemsjax.evaluation.tournament, gemsjax.evaluation.report\n"
        "assert 'matplotlib' not in sys.modules, 'matplotlib imported'\n"
        "import gemsjax.evaluation.plots\n"
        "assert 'matplotlib' in sys.modules\n"
    )
    root = Path(__file__).resolve().parents[1]  # this checkout's gemsjax, not an install
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300, cwd=root)


def _reproduce_module():
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "reproduce.py"
    spec = importlib.util.spec_from_file_location("reproduce", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_reproduce_plays_challengers_against_a_trained_field(runs, tmp_path, capsys):
    out = tmp_path / "study"
    out.mkdir()
    for path in runs:
        shutil.copytree(path, out / path.name)
    reproduce = _reproduce_module()
    common = ["--env", "pong", "--steps", "4800", "--seeds", "2", "--games", "4"]
    common += ["--interim-marks", "0", "--out", str(out)]
    reproduce.main(["--methods", "selfplay", "--field", "gems", "fsp", *common])
    flat = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert "selfplay_pong_4k_s2_rr_win_pct" in flat
    text = (out / "vs-field" / "report.md").read_text()
    assert "against the field (GEMS, FSP) for selfplay" in text
    assert not (out / "report.md").exists() and not (out / "vs-field" / "interim.csv").exists()
    results = json.loads((out / "vs-field" / "results.json").read_text())
    assert results["challengers"] == ["selfplay"]
    # A second call loads every pair from the study's pair cache and plays none.
    reproduce.main(["--methods", "selfplay", "--field", "gems", "fsp", *common])
    printed = capsys.readouterr().out
    assert f"loaded {results['pairs_played']} pairs from the pair cache" in printed
    assert json.loads((out / "vs-field" / "results.json").read_text())["pairs_played"] == 0
    # The tables name the seeds each run was trained with, not this call's --seeds.
    other = [a if a != "2" else "1" for a in common]
    reproduce.main(["--methods", "selfplay", "--field", "gems", "fsp", *other])
    flat = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert "selfplay_pong_4k_s2_rr_win_pct" in flat and "fsp_pong_4k_s2_train_s" in flat
    assert "2 seed(s) per method" in (out / "vs-field" / "report.md").read_text()
    (out / "fsp" / "agent.msgpack").unlink()
    with pytest.raises(SystemExit):
        reproduce.main(["--methods", "selfplay", "--field", "gems", "fsp", *common])
    assert "--field fsp" in capsys.readouterr().err


def test_the_pair_cache_resumes_and_extends_a_round_robin(rr, runs, tmp_path):
    cache = tmp_path / "pairs"
    # Two runs first, then all three with the same cache: only the pairs with the
    # third run's agents are played, and every game equals the uncached round robin's.
    lines = []
    first = tournament.round_robin(
        rr.runs[:2], games=GAMES, include_scripted=True, cache=cache, max_games_per_call=5 * GAMES
    )
    assert first.pairs_cached == 0  # one file per call of at most 5 pairs
    assert len(list(cache.glob("*.npz"))) == -(-first.pairs_played // 5)
    full = tournament.round_robin(
        rr.runs, games=GAMES, include_scripted=True, cache=cache, log=lines.append
    )
    np.testing.assert_array_equal(full.outcome, rr.outcome)
    np.testing.assert_array_equal(full.ego_return, rr.ego_return)
    np.testing.assert_array_equal(full.played, rr.played)
    assert full.pairs_cached == first.pairs_played
    assert full.pairs_cached + full.pairs_played == rr.pairs_played
    assert any(f"loaded {first.pairs_played} pairs" in line for line in lines)
    # Everything is cached now; other games (another seed) are not.
    again = tournament.round_robin(rr.runs, games=GAMES, include_scripted=True, cache=cache)
    assert (again.pairs_played, again.pairs_cached) == (0, rr.pairs_played)
    np.testing.assert_array_equal(again.outcome, rr.outcome)
    files = sorted(cache.glob("*.npz"))
    other = tournament.round_robin(
        rr.runs[:1], games=GAMES, seed=1, include_scripted=True, cache=cache
    )
    assert other.pairs_cached == 0
    # A damaged file's pairs are played again, not trusted.
    with np.load(files[0]) as z:
        lost = z["keys"].size
    files[0].write_bytes(b"not a pair")
    healed = tournament.round_robin(rr.runs, games=GAMES, include_scripted=True, cache=cache)
    assert healed.pairs_played == lost
    np.testing.assert_array_equal(healed.outcome, rr.outcome)
