"""The trainer end to end: learning on a small budget, exact resume, the run
folder, bad input before compilation, the NaN guard, load_agent."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tyro
from helpers import tiny_config
from hypothesis import given, settings
from hypothesis import strategies as st

import envs_jax
import train as train_cli
from gemsjax import acting, checkpoint, evaluation, genome, load_agent, trainer
from gemsjax.checkpoint import CHECKPOINT, RunError, atomic_write
from gemsjax.config import PPOConfig, TrainConfig, default_chunk, resolve
from gemsjax.curricula import Curriculum
from gemsjax.evaluation.runs import load_runs
from gemsjax.run import TrainingDiverged, train

SMALL = TrainConfig(
    env="pong",
    scenarios=16,
    rollout_len=75,
    epoch_steps=0,  # whole-episode epochs: the tests below count them
    steps=16 * 300 * 4,
    epochs_per_chunk=2,
    quiet=True,
    final_games=0,
    tensorboard=False,  # tests/test_reporting.py checks the logs
    curves=False,
    ppo=PPOConfig(hidden=(32, 32), num_minibatches=2, update_epochs=2),
)


def test_seats_pad_sides():
    mask = jnp.array([[True, False, False], [False, True, True]])
    ego_idx, ego_valid, opp_idx, opp_valid, *_ = acting.Seats.of(mask, 2)
    np.testing.assert_array_equal(ego_idx, [[0, 1], [1, 2]])
    np.testing.assert_array_equal(ego_valid, [[True, False], [True, True]])
    np.testing.assert_array_equal(opp_idx, [[1, 2], [0, 1]])
    np.testing.assert_array_equal(opp_valid, [[True, True], [True, False]])


@settings(max_examples=30, deadline=None)
@given(st.lists(st.lists(st.booleans(), min_size=1, max_size=6), min_size=1, max_size=5), st.data())
def test_seats_match_a_stable_argsort(rows, data):
    """Seats.of against NumPy's stable argsort of the mask (the order it documents)."""
    n = min(len(r) for r in rows)
    mask = np.array([r[:n] for r in rows])
    team = data.draw(st.integers(1, n))
    seats = acting.Seats.of(jnp.asarray(mask), team)
    for side, mine in (("ego", mask), ("opp", ~mask)):
        want = np.argsort(~mine, axis=-1, kind="stable")[:, :team]
        valid = np.take_along_axis(mine, want, -1)
        onehot = np.eye(n)[want] * valid[..., None]
        np.testing.assert_array_equal(getattr(seats, f"{side}_idx"), want)
        np.testing.assert_array_equal(getattr(seats, f"{side}_valid"), valid)
        np.testing.assert_array_equal(getattr(seats, f"{side}_onehot"), onehot)


@pytest.mark.slow
def test_learns_to_beat_random_paddle(tmp_path):
    cfg = dataclasses.replace(
        SMALL,
        scenarios=64,
        envs_per_scenario=2,
        rollout_len=100,
        steps=400_000,
        epochs_per_chunk=100,
        out=str(tmp_path / "run"),
        ppo=PPOConfig(hidden=(64, 64)),
    )
    run_dir = train(cfg)
    agent = load_agent(run_dir)
    untrained = trainer.init_state(trainer.make_learner(resolve(cfg)), jax.random.PRNGKey(0))
    rand = evaluation.random_policy(1)
    before = evaluation.evaluate_against(
        "pong", agent.actor, untrained.params["actor"], rand, 400
    ).wtl()
    after = evaluation.evaluate_against("pong", agent.actor, agent.params, rand, 400).wtl()
    assert after[0] >= 0.8, (before, after)
    assert after[0] >= before[0] + 0.25, (before, after)
    rows = [json.loads(line) for line in open(run_dir / "metrics.jsonl")]
    assert rows[-1]["env_steps"] >= 400_000 and rows[-1]["library_size"] == len(rows) + 1


def test_run_folder_metrics_and_agent(tmp_path):
    run_dir = train(dataclasses.replace(SMALL, out=str(tmp_path / "r"), num_seeds=2))
    for name in ("config.json", "metrics.jsonl", "checkpoint.msgpack", "agent.msgpack"):
        assert (run_dir / name).is_file()
    rows = [json.loads(line) for line in open(run_dir / "metrics.jsonl")]
    assert len(rows) == 2 * 4 and {r["seed"] for r in rows} == {0, 1}
    keys = {
        "env_steps",
        "steps_per_s",
        "win_rate",
        "tie_rate",
        "loss_rate",
        "mean_regret",
        "policy_loss",
        "value_loss",
        "entropy",
        "library_size",
        "genopt_share",
    }
    assert keys <= set(rows[0])
    for r in rows:
        assert abs(r["win_rate"] + r["tie_rate"] + r["loss_rate"] - 1) < 1e-5
        assert r["mean_regret"] >= 0 and 0 <= r["genopt_share"] <= 1
    a0, a1 = load_agent(run_dir, 0), load_agent(run_dir, 1)
    obs = jax.random.normal(jax.random.PRNGKey(0), (5, 7, 6))
    act = a0.act(obs)
    assert act.shape == (5, 7, 1) and np.all(np.abs(np.asarray(act)) <= 1)
    np.testing.assert_array_equal(act, a0.act(obs))  # deterministic without a key
    assert not np.allclose(act, a1.act(obs))  # seeds differ
    sampled = a0.act(obs, jax.random.PRNGKey(1))
    assert sampled.shape == act.shape and not np.allclose(sampled, act)
    with pytest.raises(ValueError, match="observations end in 6"):
        a0.act(np.zeros((3, 5)))


def _params(run_dir):
    learner = trainer.make_learner(
        resolve(TrainConfig.from_dict(json.loads((run_dir / "config.json").read_text())))
    )
    cfg = checkpoint.load_config(run_dir)
    states = trainer.init_states(learner, range(cfg.num_seeds))
    return checkpoint.load_checkpoint(run_dir, resolve(cfg), states)


@pytest.mark.optimized
def test_resume_matches_uninterrupted_run(tmp_path):
    # The bit-for-bit comparison is of the programs a user's runs compile. One
    # library capacity for both runs (the full run's 5 slots), so that the part run
    # and its resume compile the full run's programs (the suite's compile cache,
    # tests/conftest.py); tests/test_library.py resumes into a grown library.
    both = dataclasses.replace(SMALL, library_capacity=5)
    full = train(dataclasses.replace(both, out=str(tmp_path / "full")))
    part_cfg = dataclasses.replace(both, out=str(tmp_path / "part"), steps=16 * 300 * 1)
    part = train(part_cfg)
    # a crash mid-write leaves a stray temporary file and the last good checkpoint
    (part / f".{CHECKPOINT}.tmp-999").write_bytes(b"half a checkpoint")
    train(dataclasses.replace(both, resume=str(part), steps=SMALL.steps))
    a, b = _params(full), _params(part)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    rows_a = [json.loads(s) for s in open(full / "metrics.jsonl")]
    rows_b = [json.loads(s) for s in open(part / "metrics.jsonl")]
    assert len(rows_a) == len(rows_b) == 4
    for ra, rb in zip(rows_a, rows_b, strict=True):
        ra.pop("steps_per_s"), rb.pop("steps_per_s")
        assert ra == rb


def test_unrolled_scans_compute_the_same_run(tmp_path):
    # --scan-unroll changes how XLA loops, not what it computes: one epoch (6
    # rollouts of 50 steps, so an unroll of 4 leaves a remainder of 2; 2
    # minibatches, fewer than the unroll) gives the same parameters within float
    # tolerance (fusion may reorder sums).
    one = dict(steps=16 * 300, rollout_len=50)
    plain = train(dataclasses.replace(SMALL, out=str(tmp_path / "plain"), **one))
    unrolled = train(
        dataclasses.replace(SMALL, out=str(tmp_path / "unrolled"), scan_unroll=4, **one)
    )
    a, b = _params(plain), _params(unrolled)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(env="tennis"), "unknown game 'tennis'"),
        (dict(algo="magic"), "unknown algorithm 'magic'"),
        (dict(scenarios=0), "curriculum size"),
        (dict(mutation_rate=1.5), "mutation-rate must be in"),
        (dict(rollout_len=10, rollouts_per_epoch=2), "shorter than"),
        (dict(ppo=PPOConfig(gamma=2.0)), "gamma"),
        (dict(env_options=("speed=3",)), "unknown option"),
        (dict(env_options=("max_steps",)), "env-options: items are KEY=VALUE"),
        (dict(scan_unroll=0), "scan-unroll must be >= 1"),
    ],
)
def test_bad_settings_fail_before_compiling(tmp_path, change, message):
    with pytest.raises(ValueError, match=message):
        train(dataclasses.replace(SMALL, out=str(tmp_path / "x"), **change))
    assert not (tmp_path / "x").exists()


def test_bad_resume_folders(tmp_path):
    with pytest.raises(RunError, match="no such run folder"):
        train(dataclasses.replace(SMALL, resume=str(tmp_path / "missing")))
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "notes.txt").write_text("hi")
    with pytest.raises(RunError, match="not a gemsjax run"):
        train(dataclasses.replace(SMALL, resume=str(tmp_path / "foreign")))
    with pytest.raises(RunError, match="not empty"):
        train(dataclasses.replace(SMALL, out=str(tmp_path / "foreign")))
    run = train(dataclasses.replace(SMALL, out=str(tmp_path / "ok"), steps=4800))
    good = (run / CHECKPOINT).read_bytes()
    atomic_write(run / CHECKPOINT, good[: len(good) // 2])
    with pytest.raises(RunError, match="corrupt"):
        train(dataclasses.replace(SMALL, resume=str(run)))
    flipped = bytearray(good)
    flipped[-20] ^= 0xFF
    atomic_write(run / CHECKPOINT, bytes(flipped))
    with pytest.raises(RunError, match="corrupt"):
        train(dataclasses.replace(SMALL, resume=str(run)))


def test_game_options_travel_with_the_run(tmp_path):
    """--env-options sets the game's fields for training and is saved, so what
    loads the run plays the same game; a round robin refuses to mix games."""
    short = dataclasses.replace(
        SMALL, out=str(tmp_path / "short"), env_options=("max_steps=150",), steps=16 * 150
    )
    cfg = resolve(short)
    assert cfg.rollouts_per_epoch == 2 and cfg.steps_per_epoch == 16 * 150  # 150-step games
    run_dir = train(short)
    saved = checkpoint.load_config(run_dir)
    assert saved.env_options == ("max_steps=150",)
    assert trainer.make_learner(resolve(saved)).env.spec.max_steps == 150
    assert load_agent(run_dir).act(np.zeros((2, 6))).shape == (2, 1)
    # The CLI spelling gives the same configuration.
    parsed = tyro.cli(TrainConfig, args=["--env-options", "max_steps=150", "dense_weight=0.1"])
    assert parsed.env_options == ("max_steps=150", "dense_weight=0.1")
    default = train(dataclasses.replace(SMALL, out=str(tmp_path / "default"), steps=16 * 300))
    with pytest.raises(RunError, match="game options"):
        load_runs([run_dir, default])


def test_cli_reports_errors_without_traceback(tmp_path, capsys):
    # An unknown game is refused by the parser, which lists the choices.
    with pytest.raises(SystemExit) as stop:
        train_cli.main(["--env", "tennis", "--out", str(tmp_path / "y")])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "tennis" in err and "simple_adversary" in err
    assert "Traceback" not in err
    assert train_cli.main(["--mutation-rate", "-1", "--out", str(tmp_path / "y")]) == 2
    assert "mutation-rate" in capsys.readouterr().err and not (tmp_path / "y").exists()


def test_nan_stops_and_keeps_last_checkpoint(tmp_path, monkeypatch):
    real = trainer.make_chunk

    def poisoned(learner, n):
        fn = real(learner, n)

        class Wrapped:
            def lower(self, states):
                compiled = fn.lower(states).compile()

                class C:
                    def compile(self):
                        def run(states):
                            s, m = compiled(states)
                            return s, m._replace(
                                learner={
                                    **m.learner,
                                    "value_loss": m.learner["value_loss"] * jnp.nan,
                                }
                            )

                        return run

                return C()

        return Wrapped()

    monkeypatch.setattr(trainer, "make_chunk", poisoned)
    out = tmp_path / "nan"
    with pytest.raises(TrainingDiverged, match="non-finite value_loss"):
        train(dataclasses.replace(SMALL, out=str(out)))
    before = (out / CHECKPOINT).read_bytes()
    monkeypatch.setattr(trainer, "make_chunk", real)
    states = _params(out)
    assert int(np.asarray(states.epoch)[0]) == 0  # the initial checkpoint, untouched
    assert (out / CHECKPOINT).read_bytes() == before


# -- the curriculum contract, through the trainer ------------------------------------------


class _Recorder(Curriculum):
    """A fake curriculum: every scenario the GenOpt opponent with the ego on the
    left, its state a count of updates and a record of the last results."""

    def __init__(self, spec, m):
        self.spec, self.m = spec, m

    def init(self, key, library):
        sc = genome.random_scenarios(key, self.spec, self.m, library.size, True)
        sc = dataclasses.replace(
            sc,
            opponent=jnp.zeros(self.m, jnp.int32),
            psi=sc.psi.at[:, -1].set(0.0),  # Pong's role gene: the ego plays the left
        )
        z = jnp.zeros(self.m)
        return {"sc": sc, "updates": jnp.int32(0), "outcome": z, "episodes": z, "size": 0}

    def scenarios(self, state):
        return state["sc"]

    def update(self, key, state, results):
        return dict(
            state,
            updates=state["updates"] + 1,
            outcome=results.outcome,
            episodes=results.episodes,
            size=results.library.size,
        )

    def extra_steps(self, state):
        return 7 * state["updates"]


def test_the_trainer_keeps_the_curriculum_contract():
    cfg = resolve(tiny_config(scenarios=6, epochs=3, library_capacity=8))
    spec = genome.GenomeSpec.from_env_spec(envs_jax.make("pong").spec, l_max=cfg.genopt_rows)
    learner = trainer.make_learner(cfg, curriculum=_Recorder(spec, cfg.scenarios))
    states = trainer.init_states(learner, [0])
    states, metrics = trainer.make_chunk(learner, 3)(states)
    cur = jax.tree.map(lambda x: np.asarray(x)[0], states.curriculum)
    assert int(cur["updates"]) == 3  # update once per epoch, the state carried over
    assert int(cur["size"]) == 4  # the ego joined the library before the update saw it
    assert cur["outcome"].shape == (6,) and np.all(np.abs(cur["outcome"]) <= 1)
    assert np.all(cur["episodes"] >= 1)  # an epoch finishes every scenario's episode
    np.testing.assert_array_equal(np.asarray(metrics.genopt_share)[0], [1.0, 1.0, 1.0])
    np.testing.assert_array_equal(np.asarray(metrics.extra_steps)[0], [7.0, 14.0, 21.0])
    np.testing.assert_array_equal(np.asarray(metrics.library_size)[0], [2.0, 3.0, 4.0])


def test_default_chunk_spans_a_twentieth_within_a_snapshot_interval():
    """--epochs-per-chunk's default: 5 on a CPU; on an accelerator a twentieth of
    the run, at least 5, and never a chunk that could cross two snapshot marks."""
    pong = resolve(TrainConfig(env="pong", steps=7_000_000, epochs_per_chunk=1))
    assert pong.steps_per_epoch == 10_000 and pong.num_epochs == 700
    assert default_chunk(pong, "cpu") == 5
    assert default_chunk(pong, "gpu") == 35  # 20 calls
    short = dataclasses.replace(pong, steps=300_000)
    assert default_chunk(short, "gpu") == 5
    for snap in (120_000, 10_000, 5_000):
        chunk = default_chunk(dataclasses.replace(pong, snapshot_every=snap), "gpu")
        assert chunk == max(1, snap // 10_000) and chunk * 10_000 <= max(snap, 10_000)
    assert resolve(TrainConfig(env="pong", steps=7_000_000)).epochs_per_chunk == 5  # this CPU
