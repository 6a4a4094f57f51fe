"""The installed package is the whole package: every folder of Python modules
under envs_jax/ and gemsjax/ is listed in pyproject.toml, and the game assets are
shipped as package data (a non-editable install would otherwise lose them)."""

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_subpackage_and_asset_is_installed():
    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(conf["packages"])
    found = {
        ".".join(p.parent.relative_to(ROOT).parts)
        for top in ("envs_jax", "gemsjax")
        for p in (ROOT / top).rglob("__init__.py")
    }
    assert found <= listed, f"not installed: {sorted(found - listed)}"
    data = conf["package-data"]["envs_jax"]
    assets = sorted((ROOT / "envs_jax" / "assets").iterdir())
    assert assets and all(any(a.match(pat) for pat in data) for a in assets)
