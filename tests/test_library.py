"""The opponent library of every checkpoint: its capacity follows the budget (and
grows when --resume extends it), a smaller ring says so; checkpoints write only
the entries a chunk added, and files of the library are checked; --genopt-prob
decides GenOpt's share of random scenarios."""

import dataclasses
import functools
import json
import math
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct
from helpers import tiny_config
from hypothesis import given, settings
from hypothesis import strategies as st
from test_safety import Killed, Killer, assert_same_run

import envs_jax
from gemsjax import checkpoint as ckpt
from gemsjax import genome, library, run, trainer
from gemsjax.checkpoint import RunError
from gemsjax.config import PPOConfig, TrainConfig, library_overwrites, library_slots, resolve

EPOCHS = 4
CFG = tiny_config(epochs=EPOCHS, epochs_per_chunk=1, library_capacity=None)
SPEC = genome.GenomeSpec.from_env_spec(envs_jax.make("pong").spec)


# -- the capacity ------------------------------------------------------------------------------


def test_capacity_follows_the_budget():
    cfg = resolve(CFG)
    assert cfg.library_capacity == library_slots(cfg) == EPOCHS + 1
    assert resolve(cfg) == cfg  # resolved once, kept in config.json as a number
    assert json.loads(cfg.to_json())["library_capacity"] == EPOCHS + 1
    assert library_overwrites(cfg) is None
    assert resolve(dataclasses.replace(CFG, library_capacity=9)).library_capacity == 9
    small = resolve(dataclasses.replace(CFG, library_capacity=2))
    assert library_overwrites(small).startswith(
        "library capacity 2 < 5 checkpoints this run writes: from epoch 2 on, new checkpoints "
        "replace old ones and inherited opponent genes point at other checkpoints"
    )
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="--library-capacity must be an integer >= 1"):
            resolve(dataclasses.replace(CFG, library_capacity=bad))


@pytest.fixture(scope="module")
def reference(quick, tmp_path_factory):
    """CFG trained without interruption, a snapshot of every seed's actor each
    epoch."""
    out = tmp_path_factory.mktemp("ref") / "run"
    cfg = resolve(CFG)
    return run.train(dataclasses.replace(CFG, out=str(out), snapshot_every=cfg.steps_per_epoch))


def _state(run_dir):
    cfg = ckpt.load_config(run_dir)
    learner = trainer.make_learner(cfg)
    return learner, ckpt.load_checkpoint(run_dir, cfg, trainer.state_shapes(learner, [cfg.seed]))


def test_a_library_of_every_checkpoint_never_overwrites(reference):
    learner, state = _state(reference)
    cfg = learner.config
    assert cfg.library_capacity == EPOCHS + 1
    lib = jax.tree.map(lambda x: np.asarray(x)[0], state.library)
    assert int(lib.size) == int(lib.added) == EPOCHS + 1
    # Slot 0: the initial policy; slot k: the ego actor after epoch k.
    first = jax.device_get(trainer.init_states(learner, [cfg.seed]).params["actor"])
    want = [jax.tree.map(lambda x: x[0], first)]
    template = trainer.state_shapes(learner, [0]).params["actor"]
    for mark in ckpt.list_snapshots(reference):
        params, _ = ckpt.load_snapshot(reference, cfg, mark, template)
        want.append(jax.tree.map(lambda x: np.asarray(x)[0], params))
    assert len(want) == EPOCHS + 1
    for k, actor in enumerate(want):
        got = jax.tree.map(lambda b, k=k: b[k], lib.params)
        for x, y in zip(jax.tree.leaves(got), jax.tree.leaves(actor), strict=True):
            np.testing.assert_array_equal(x, y)
    flat = [np.concatenate([np.ravel(x) for x in jax.tree.leaves(a)]) for a in want]
    assert all(not np.array_equal(flat[i], flat[j]) for i in range(len(flat)) for j in range(i))
    rows = [json.loads(s) for s in (reference / ckpt.METRICS).read_text().splitlines()]
    assert [r["library_size"] for r in rows] == [2, 3, 4, 5]


def test_a_small_ring_warns_and_keeps_only_live_entries(quick, tmp_path, capsys):
    out = tmp_path / "run"
    run.train(dataclasses.replace(CFG, out=str(out), library_capacity=2))
    err = capsys.readouterr().err
    assert (
        "warning: library capacity 2 < 5 checkpoints this run writes: from epoch 2 on, new "
        "checkpoints replace old ones and inherited opponent genes point at other checkpoints"
    ) in err
    rows = [json.loads(s) for s in (out / ckpt.METRICS).read_text().splitlines()]
    assert [r["library_size"] for r in rows] == [2, 2, 2, 2]
    # The ring holds checkpoints 3 and 4; the files of the overwritten ones are gone.
    kept = sorted(p.name[:17] for p in (out / ckpt.LIBRARY).iterdir())
    assert kept == ["00000003-00000004", "00000004-00000005"]
    _, state = _state(out)
    assert int(np.asarray(state.library.added)[0]) == 5


def test_an_extended_run_grows_its_library(quick, reference, tmp_path):
    """Trained to half the budget (a library of 3), then extended with --resume
    --steps: the library grows to 5 and the run is the one trained at once, to
    rounding: its first half ran a program with other library shapes, and XLA
    may order a sum differently there (last-bit differences in the metrics)."""
    out = tmp_path / "run"
    run.train(dataclasses.replace(CFG, out=str(out), steps=CFG.steps // 2))
    assert ckpt.load_config(out).library_capacity == 3
    run.train(dataclasses.replace(CFG, resume=str(out), steps=CFG.steps), given={"steps"})
    assert ckpt.load_config(out).library_capacity == EPOCHS + 1
    assert_same_run(reference, out, rtol=1e-5)


def test_an_explicit_capacity_does_not_grow(quick, tmp_path):
    out = tmp_path / "run"
    run.train(dataclasses.replace(CFG, out=str(out), steps=CFG.steps // 2, library_capacity=4))
    plan = run.prepare(dataclasses.replace(CFG, resume=str(out), steps=CFG.steps), {"steps"})
    assert plan.config.library_capacity == 4


# -- incremental checkpoints -------------------------------------------------------------------


@struct.dataclass
class _State:
    """A training state's library and counter, and an array over library slots
    (PSRO's payoff matrix)."""

    library: library.Library
    payoff: jax.Array
    epoch: jax.Array


def _ring(capacity: int, seeds: int = 2):
    actor = {"w": jnp.zeros((seeds, 3, 2)), "b": jnp.zeros((seeds, 2))}
    lib = jax.vmap(lambda a: library.init_library(a, capacity))(actor)
    zero = jnp.zeros((seeds,), jnp.int32)
    return _State(lib, jnp.zeros((seeds, capacity, capacity)), zero)


def _added(state: _State, count: int) -> _State:
    """``state`` after ``count`` more checkpoints, entry ``i`` all ``i`` (seed ``s``:
    ``i + 1000 s``)."""
    lib = state.library
    for _ in range(count):
        i = int(lib.added[0])
        seeds = lib.size.shape[0]
        entry = {
            "w": jnp.full((seeds, 3, 2), float(i)) + 1000.0 * jnp.arange(seeds)[:, None, None],
            "b": jnp.full((seeds, 2), float(i)),
        }
        lib = jax.vmap(library.add)(lib, entry)
    payoff = state.payoff + 1.0
    return _State(lib, payoff, state.epoch + count)


def _assert_equal(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@settings(max_examples=12, deadline=None)
@given(capacity=st.integers(1, 6), chunks=st.lists(st.integers(1, 5), min_size=1, max_size=6))
def test_incremental_checkpoints_rebuild_the_ring(tmp_path_factory, capacity, chunks):
    """Commits of chunks of any size, on a ring of any capacity (wrapping within
    a chunk, or a chunk longer than the ring): each checkpoint loads back to the
    state, and the folder keeps only the files the checkpoint uses."""
    folder = tmp_path_factory.mktemp("ring")
    cfg = resolve(tiny_config(library_capacity=capacity))
    state = _ring(capacity)
    head = ckpt.save_checkpoint(folder, cfg, state)
    for n in chunks:
        state = _added(state, n)
        head = ckpt.save_checkpoint(folder, cfg, state, 0, head)
        _assert_equal(ckpt.load_checkpoint(folder, cfg, state), state)
        files = sorted(p.name for p in (folder / ckpt.LIBRARY).iterdir())
        assert files == sorted(f[0] for f in head["library"]["files"])
        written = sum(f[2] for f in head["library"]["files"])
        assert written <= capacity + max(chunks)  # never more than the ring and a chunk


def test_a_staged_checkpoint_outlives_the_buffers_it_was_taken_from(tmp_path):
    """The run commits a chunk's stage copy while the next chunk trains on (and
    donates) the arrays it was taken from: what it writes is the state at staging,
    with only the entries added since ``base``."""
    cfg = resolve(tiny_config(library_capacity=4))
    state = _added(_ring(4), 1)
    head = ckpt.save_checkpoint(tmp_path, cfg, state)
    state = _added(state, 2)
    want = jax.device_get(state)
    staged = ckpt.stage(state, head)
    # init_library holds the initial actor: 2 entries at the base, 4 now
    assert (staged.first, staged.added, staged.size) == (2, 4, 4)
    assert jax.tree.leaves(staged.entries)[0].shape[:2] == (2, 2)  # seeds x the two new

    @functools.partial(jax.jit, donate_argnums=0)
    def overwrite(s):
        return jax.tree.map(lambda x: x * 0 - 7, s)

    state = overwrite(state)  # the buffers staged from are donated and rewritten
    assert float(np.asarray(state.payoff).flat[0]) == -7
    head = ckpt.save_checkpoint(tmp_path, cfg, staged, 0, head)
    _assert_equal(ckpt.load_checkpoint(tmp_path, cfg, want), want)
    assert [f[1:3] for f in head["library"]["files"]] == [[0, 2], [2, 2]]


def test_checkpoint_bytes_stay_flat_as_the_library_grows(tmp_path):
    net = PPOConfig(hidden=(64, 64), num_minibatches=1, update_epochs=1)
    cfg = resolve(tiny_config(epochs=40, ppo=net, library_capacity=None))  # 41 entries
    learner = trainer.make_learner(cfg)
    states = jax.device_get(trainer.init_states(learner, [0]))
    head = ckpt.save_checkpoint(tmp_path, cfg, states)
    entry = sum(x.nbytes for x in jax.tree.leaves(states.params["actor"]))  # every seed's
    main, new = [], []
    for _ in range(cfg.library_capacity - 1):
        lib = states.library
        lib = jax.vmap(library.add)(lib, jax.tree.map(lambda x: x + 1.0, states.params["actor"]))
        states = dataclasses.replace(states, library=lib, epoch=states.epoch + 1)
        head = ckpt.save_checkpoint(tmp_path, cfg, states, 0, head)
        main.append((tmp_path / ckpt.CHECKPOINT).stat().st_size)
        new.append((tmp_path / ckpt.LIBRARY / head["library"]["files"][-1][0]).stat().st_size)
    assert max(new) - min(new) <= 8  # one entry each time, whatever the library holds
    # The checkpoint grows only by its list of files (a name and a checksum each),
    # far less than the entries it no longer carries.
    assert max(b - a for a, b in zip(main, main[1:], strict=False)) <= 200 < entry
    whole = len(ckpt._pack("checkpoint", cfg, states, epoch=0, metrics_bytes=0))
    assert whole > main[-1] + 40 * entry  # what the whole state would have written


def test_a_grown_library_loads_into_the_larger_ring(tmp_path):
    small = resolve(tiny_config(epochs=2, library_capacity=None))  # 3 slots, every checkpoint
    large = resolve(tiny_config(epochs=4, library_capacity=None))  # 5 slots
    state = _added(_ring(3), 2)
    ckpt.save_checkpoint(tmp_path, small, state)
    grown = ckpt.load_checkpoint(tmp_path, large, _ring(5))
    params, want = grown.library.params, state.library.params
    for x, y in zip(jax.tree.leaves(params), jax.tree.leaves(want), strict=True):
        np.testing.assert_array_equal(x[:, :3], y)
        np.testing.assert_array_equal(x[:, 3:], np.repeat(y[:, :1], 2, axis=1))  # as init_library
    np.testing.assert_array_equal(grown.payoff[:, :3, :3], state.payoff)
    assert not np.any(grown.payoff[:, 3:]) and not np.any(grown.payoff[:, :, 3:])
    # A run of an explicit capacity does not grow: its file is another run's.
    explicit = dataclasses.replace(large, library_capacity=6)
    with pytest.raises(RunError, match="library of 3 slots, config.json 6"):
        ckpt.load_checkpoint(tmp_path, explicit, _ring(6))


def test_missing_or_corrupt_library_files_are_refused(quick, reference, tmp_path):
    learner, _ = _state(reference)
    cfg, template = learner.config, trainer.state_shapes(learner, [0])
    files = ckpt.checkpoint_head(reference, cfg)["library"]["files"]
    out = tmp_path / "run"

    def fresh():
        shutil.rmtree(out, ignore_errors=True)
        shutil.copytree(reference, out)
        return out / ckpt.LIBRARY / files[2][0]

    fresh().unlink()
    with pytest.raises(RunError, match=f"{files[2][0]}: no library file here"):
        run.train(dataclasses.replace(CFG, resume=str(out), steps=2 * CFG.steps), given={"steps"})
    path = fresh()
    data = bytearray(path.read_bytes())
    data[40] ^= 0xFF  # in the entries
    path.write_bytes(bytes(data))
    with pytest.raises(RunError, match="corrupt library file"):
        ckpt.load_checkpoint(out, cfg, template)
    fresh().write_bytes((out / ckpt.LIBRARY / files[1][0]).read_bytes())  # another entry's
    with pytest.raises(RunError, match="not the library file the checkpoint wrote"):
        ckpt.load_checkpoint(out, cfg, template)
    head = ckpt.checkpoint_head(out, cfg)
    short = dict(head["library"], files=head["library"]["files"][:-1])
    with pytest.raises(RunError, match="library files do not hold checkpoints 0..4"):
        ckpt._load_library(out, cfg, dict(head, library=short), template.library.params)


@pytest.mark.parametrize("at", [3, 5, 7])
def test_a_kill_between_library_and_checkpoint_loses_nothing(
    quick, reference, tmp_path, monkeypatch, at
):
    """Killed in the second chunk's commit at its library file's rename (3), once
    that file is durable but the checkpoint is not (5: the old checkpoint stands,
    the new file is no checkpoint's), or after the new checkpoint's rename (7),
    then resumed: the uninterrupted run."""
    out = tmp_path / "run"
    cfg = dataclasses.replace(CFG, out=str(out), snapshot_every=resolve(CFG).steps_per_epoch)
    real, commits = ckpt.commit_chunk, []
    killer = Killer(monkeypatch, out)

    def commit(*args):
        commits.append(1)
        if len(commits) == 2:
            killer.arm(at)
        return real(*args)

    monkeypatch.setattr(ckpt, "commit_chunk", commit)
    with pytest.raises(Killed):
        run.train(cfg)
    monkeypatch.setattr(ckpt, "commit_chunk", real)
    # What a commit of another chunking (--epochs-per-chunk is a resume override)
    # would have left: entries no checkpoint names.
    (out / ckpt.LIBRARY / "00000002-00000004-0123456789abcdef.msgpack").write_bytes(b"x")
    run.train(dataclasses.replace(CFG, resume=str(out)))
    assert_same_run(reference, out)


# -- GenOpt's share ----------------------------------------------------------------------------


def _opponents(p, library_size, n=20_000, seed=0, allow=True):
    spec = dataclasses.replace(SPEC, genopt_prob=p)
    sc = genome.random_scenarios(jax.random.PRNGKey(seed), spec, n, library_size, allow)
    return np.asarray(sc.opponent)


@pytest.mark.parametrize("p", [0.05, 0.3, 0.5, 0.9])
def test_genopt_share_matches_the_probability(p):
    n, lib = 20_000, 37
    opp = _opponents(p, lib, n)
    bound = 5 * math.sqrt(p * (1 - p) / n)  # five standard deviations of the binomial share
    assert abs((opp == 0).mean() - p) <= bound
    counts = np.bincount(opp[opp > 0], minlength=lib + 1)[1:]
    each = (opp > 0).sum() / lib  # the checkpoints: uniform, each within its own bound
    assert np.all(np.abs(counts - each) <= 5 * math.sqrt(each)) and opp.max() <= lib


def test_genopt_probability_extremes_and_the_old_law():
    assert np.all(_opponents(1.0, 12) == 0)
    zero = _opponents(0.0, 12)
    assert zero.min() == 1 and zero.max() == 12
    assert np.all(_opponents(0.0, 0) == 0)  # no checkpoint: GenOpt, the only valid gene
    assert np.all(_opponents(1.0, 12, allow=False) >= 1)  # NoGenOpt keeps it out regardless
    old = _opponents(None, 9)  # uniform over GenOpt and the 9 checkpoints
    assert abs((old == 0).mean() - 0.1) <= 5 * math.sqrt(0.09 / old.size)
    # 0.5 draws what the old law drew from a library of the initial policy alone.
    np.testing.assert_array_equal(_opponents(0.5, 1, seed=3), _opponents(None, 1, seed=3))


@settings(max_examples=25, deadline=None)
@given(p=st.floats(0.0, 1.0), lib=st.integers(0, 40), seed=st.integers(0, 2**31 - 1))
def test_random_opponents_are_valid_for_any_probability(p, lib, seed):
    spec = dataclasses.replace(SPEC, genopt_prob=p)
    sc = genome.random_scenarios(jax.random.PRNGKey(seed), spec, 64, lib)
    assert bool(jnp.all(genome.is_valid(sc, spec, lib)))
    opp = np.asarray(sc.opponent)
    if p == 1.0 or lib == 0:
        assert np.all(opp == 0)
    elif p == 0.0:
        assert np.all(opp >= 1)


@pytest.mark.parametrize("algo", ["gems", "gems_nogenetic", "gems_nogenopt"])
def test_the_probability_reaches_the_curricula(algo):
    for p, share in ((1.0, 1.0), (0.0, 0.0)):
        cfg = resolve(tiny_config(algo=algo, scenarios=32, genopt_prob=p))
        learner = trainer.make_learner(cfg)
        assert learner.curriculum.spec.genopt_prob == p
        states = trainer.init_states(learner, [0])
        first = jax.tree.map(lambda x: x[0], states.curriculum)
        opp = np.asarray(learner.curriculum.scenarios(first).opponent)
        assert (opp == 0).mean() == (0.0 if algo == "gems_nogenopt" else share)


def test_genopt_probability_is_checked_before_compiling():
    for bad in (-0.1, 1.5, float("nan"), True, "half"):
        with pytest.raises(ValueError, match=r"--genopt-prob must be a probability in \[0, 1\]"):
            resolve(tiny_config(genopt_prob=bad))
    with pytest.raises(ValueError, match="genopt_prob must be in"):
        dataclasses.replace(SPEC, genopt_prob=2.0)
    assert resolve(tiny_config(genopt_prob=None)).genopt_prob is None
    assert TrainConfig().genopt_prob == 0.5
    # A run made before the option existed resumes with the law it was made with.
    old = json.loads(TrainConfig().to_json())
    del old["genopt_prob"]
    assert TrainConfig.from_dict(old).genopt_prob is None


@settings(max_examples=25, deadline=None)
@given(
    capacity=st.integers(1, 5),
    dues=st.lists(st.booleans(), min_size=1, max_size=9),
)
def test_add_if_is_add_when_due_and_nothing_otherwise(capacity, dues):
    # A ring of `capacity` one-number checkpoints, written by a sequence of due
    # flags: against a NumPy ring that appends only the due ones.
    lib = library.init_library({"w": jnp.zeros((2,))}, capacity)
    ring, added = np.zeros((capacity, 2)), 1
    add_if = jax.jit(library.add_if)
    for i, due in enumerate(dues, start=1):
        lib = add_if(lib, {"w": jnp.full((2,), float(i))}, jnp.asarray(due))
        if due:
            ring[added % capacity] = i
            added += 1
    np.testing.assert_array_equal(np.asarray(lib.params["w"]), ring)
    assert int(lib.added) == added and int(lib.size) == min(added, capacity)


@settings(max_examples=60, deadline=None)
@given(capacity=st.integers(1, 6), since=st.integers(0, 14), new=st.integers(0, 14))
def test_written_since_names_the_slots_of_the_new_checkpoints(capacity, since, new):
    # Against a NumPy ring that writes checkpoints since .. since + new - 1 in turn:
    # a slot is written if one went there, replaced if one of those overwrote an
    # older checkpoint (its number was at least the capacity).
    added = since + new
    lib = library.Library(
        jnp.zeros((capacity, 1)), jnp.int32(min(added, capacity)), jnp.int32(added)
    )
    written, replaced = jax.jit(library.written_since)(lib, jnp.int32(since))
    want_w, want_r = np.zeros(capacity, bool), np.zeros(capacity, bool)
    for t in range(since, added):
        want_w[t % capacity] = True
        want_r[t % capacity] |= t >= capacity
    np.testing.assert_array_equal(np.asarray(written), want_w)
    np.testing.assert_array_equal(np.asarray(replaced), want_r)
