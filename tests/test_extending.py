"""A game and a curriculum added from outside the package, each one file of the
user's, registered and trained through the command line, then evaluated: what
docs/extending.md's "Add a game" and "Add a curriculum" promise."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from helpers import fast_compile_env

ROOT = Path(__file__).resolve().parents[1]

PLUGIN = textwrap.dedent(
    '''
    """A toy game and a toy curriculum, registered on import."""
    import dataclasses

    import jax
    import jax.numpy as jnp
    from flax import struct

    import envs_jax
    from envs_jax.base import Env, EnvSpec, Gene, TrainDefaults, side_outcome
    from gemsjax import curricula, genome
    from gemsjax.curricula import Context, Curriculum


    @struct.dataclass
    class RaceState:
        pos: jax.Array  # [2] each runner's distance run, in [0, 1]
        t: jax.Array
        ego_side: jax.Array


    @dataclasses.dataclass(frozen=True)
    class Race(Env):
        """Two runners: the first to reach 1 wins; a tie at the time limit."""

        max_steps: int = 20
        speed: float = 0.1
        name = "race"
        defaults = TrainDefaults(scenarios=4, hidden=(8, 8), rollout_len=20, epoch_steps=80)

        @property
        def spec(self):
            genes = (Gene("head_start", 0.0, 0.5), Gene("ego_side", 0.0, 1.0, True))
            return EnvSpec("race", 2, 3, 1, self.max_steps, genes, role_gene=1)

        def _obs(self, s):
            me, other = s.pos, s.pos[::-1]
            return jnp.stack([me, other, jnp.full(2, s.t / self.max_steps)], -1)

        def reset(self, key, psi):
            psi = self.spec.clip_psi(psi)
            s = RaceState(jnp.array([psi[0], 0.0]), jnp.int32(0), psi[1].astype(jnp.int32))
            return s, self._obs(s)

        def step(self, key, state, action):
            pos = jnp.clip(state.pos + self.speed * jnp.clip(action[:, 0], -1, 1), 0.0, 1.0)
            s = RaceState(pos, state.t + 1, state.ego_side)
            won = pos >= 1.0
            winner = jnp.where(won[0] & ~won[1], 0, jnp.where(won[1] & ~won[0], 1, -1))
            terminated = won.any()
            truncated = ~terminated & (s.t >= self.max_steps)
            reward = jnp.where(winner < 0, 0.0, jnp.where(jnp.arange(2) == winner, 1.0, -1.0))
            info = {
                "outcome": side_outcome(state.ego_side, winner),
                "ego": jnp.arange(2) == state.ego_side,
                "terminated": terminated,
                "truncated": truncated,
            }
            return s, self._obs(s), reward, terminated | truncated, info

        def scripted_action(self, obs):
            return jnp.ones(obs.shape[:-1] + (1,))


    envs_jax.register("race", Race)


    @dataclasses.dataclass(frozen=True)
    class NewestConfig:
        """Options of the newest-opponent curriculum."""

        fixed_start: bool = False
        """Every scenario starts without a head start."""


    @dataclasses.dataclass(frozen=True)
    class Newest(Curriculum):
        spec: genome.GenomeSpec
        num: int
        fixed_start: bool

        def _draw(self, key, library):
            sc = genome.random_scenarios(key, self.spec, self.num, library.size, False)
            newest = (library.added - 1) % library.capacity + 1
            sc = dataclasses.replace(sc, opponent=jnp.full((self.num,), newest, jnp.int32))
            if self.fixed_start:
                sc = sc.replace(psi=sc.psi.at[:, 0].set(0.0))
            return sc

        def init(self, key, library):
            return self._draw(key, library)

        def scenarios(self, state):
            return state

        def update(self, key, state, results):
            return self._draw(key, results.library)


    @curricula.register("newest", NewestConfig)
    def build(config: NewestConfig, ctx: Context) -> Newest:
        return Newest(ctx.genome, ctx.num_scenarios, config.fixed_start)
    '''
)


def _cli(args, tmp_path):
    env = fast_compile_env(dict(os.environ, PYTHONPATH=f"{tmp_path}{os.pathsep}{ROOT}"))
    return subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *args],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


@pytest.mark.slow
def test_a_users_game_and_curriculum_train_and_evaluate_through_the_cli(tmp_path):
    (tmp_path / "my_plugin.py").write_text(PLUGIN)
    run = tmp_path / "run"
    flags = ["--imports", "my_plugin", "--env", "race", "--algo", "newest"]
    flags += ["--algo-options", "fixed_start=True", "--steps", "240", "--library-capacity", "4"]
    flags += ["--ppo.num-minibatches", "1", "--ppo.update-epochs", "1", "--snapshot-every", "0"]
    done = _cli([*flags, "--out", str(run), "--quiet"], tmp_path)
    assert done.returncode == 0, done.stderr
    config = json.loads((run / "config.json").read_text())
    assert config["imports"] == ["my_plugin"] and config["env"] == "race"
    assert config["algo_options"] == ["fixed_start=True"]
    assert config["scenarios"] == 4 and config["ppo"]["hidden"] == [8, 8]  # the game's defaults
    rows = [json.loads(line) for line in open(run / "metrics.jsonl")]
    assert [r["epoch"] for r in rows] == [1, 2, 3] and rows[-1]["env_steps"] == 240
    assert all(r["genopt_share"] == 0 for r in rows) and rows[-1]["library_size"] == 4

    # Evaluation imports the run's modules itself and meets the game's scripted player.
    out = tmp_path / "rr"
    ev_flags = ["eval", str(run), "--include-scripted", "--games", "10", "--out", str(out)]
    ev = _cli(ev_flags, tmp_path)
    assert ev.returncode == 0, ev.stderr
    assert (out / "roundrobin.md").is_file() and "scripted" in ev.stdout

    # The parser lists the registered games and methods as choices, the user's too.
    helped = _cli(["--imports", "my_plugin", "--help"], tmp_path)
    assert helped.returncode == 0 and "race" in helped.stdout and "newest" in helped.stdout
    assert "subcommands" in helped.stdout and "eval" in helped.stdout
    wrong = _cli(["--env", "chess", "--out", str(tmp_path / "y")], tmp_path)
    assert wrong.returncode == 2 and "pong" in wrong.stderr and not (tmp_path / "y").exists()

    # An option the method does not have is refused by name before anything runs.
    bad = _cli([*flags[:6], "--algo-options", "speed=2", "--out", str(tmp_path / "x")], tmp_path)
    assert bad.returncode == 2 and "unknown option 'speed'" in bad.stderr
    assert not (tmp_path / "x").exists()
