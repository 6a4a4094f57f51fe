"""Vectorised, jittable two-sided games for GEMS (see :mod:`envs_jax.base`)."""

from __future__ import annotations

import dataclasses

from envs_jax.base import Env, EnvSpec, Gene
from envs_jax.wrappers import AutoReset, AutoResetState

_REGISTRY: dict[str, str] = {
    # name -> "module:Class"; imported lazily so that a game's heavy dependencies
    # (MuJoCo, JSBSim) load only when that game is made.
    "pong": "envs_jax.pong:Pong",
    "volley": "envs_jax.volley:Volley",
    "simple_adversary": "envs_jax.simple_adversary:SimpleAdversary",
    "ant_sumo": "envs_jax.ant_sumo:AntSumo",
    "acm": "envs_jax.acm:ACM",
}


def registered() -> list[str]:
    """Names of every game :func:`make` knows."""
    return sorted(_REGISTRY)


def env_class(name: str) -> type[Env]:
    if name not in _REGISTRY:
        raise ValueError(f"unknown game {name!r}; known games: {', '.join(registered())}")
    import importlib

    module, cls = _REGISTRY[name].split(":")
    return getattr(importlib.import_module(module), cls)


def make(name: str, **overrides) -> Env:
    """Make game ``name``; ``overrides`` set its configuration fields."""
    cls = env_class(name)
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(
            f"{name}: unknown option(s) {unknown}; options: {sorted(fields) or 'none'}"
        )
    return cls(**overrides)


__all__ = ["AutoReset", "AutoResetState", "Env", "EnvSpec", "Gene", "make", "registered"]
