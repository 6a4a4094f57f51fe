"""The core install (``pip install -e .``, no extras) trains the pure-JAX games:
no core module imports MuJoCo, JSBSim or brax, and the games that need them say
which extra to install. Runs in a subprocess where those packages cannot be
imported, so it holds in a full install too. CI also runs it in a virtual
environment with the core alone, and trains Pong there."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXTRAS = ("mujoco", "jsbsim", "brax")
BLOCK = f"import sys; sys.modules.update({{m: None for m in {EXTRAS!r}}}); "


def _run(code: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    return subprocess.run(
        [sys.executable, "-c", BLOCK + code],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


def _core_modules() -> list[str]:
    out = []
    for top in ("gemsjax", "envs_jax"):
        for path in sorted((ROOT / top).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            name = ".".join(parts)
            if name not in ("envs_jax.ant_sumo", "envs_jax.acm"):  # the extras' games
                out.append(name)
    return out


def test_core_modules_import_without_the_extras(tmp_path):
    code = f"import importlib\nfor m in {_core_modules()!r}:\n    importlib.import_module(m)\n"
    done = _run(code + "print('ok')", tmp_path)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]


def test_games_of_the_extras_name_their_extra(tmp_path):
    code = (
        "import envs_jax\n"
        "for name, extra in (('ant_sumo', 'ant'), ('acm', 'acm')):\n"
        "    try:\n"
        "        envs_jax.make(name)\n"
        "    except ImportError as e:\n"
        '        assert f"gemsjax[{extra}]" in str(e), e\n'
        "    else:\n"
        "        raise AssertionError(name + ' made without its backend')\n"
        "print('ok')"
    )
    done = _run(code, tmp_path)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]
