"""Curriculum methods selectable with ``--algo``."""

from __future__ import annotations

from collections.abc import Callable

from gemsjax.curricula.base import Curriculum

_BUILDERS: dict[str, Callable] = {}


def register(name: str):
    def deco(fn):
        _BUILDERS[name] = fn
        return fn

    return deco


def registered() -> list[str]:
    return sorted(_BUILDERS)


def make(name: str, config, env_spec) -> Curriculum:
    if name not in _BUILDERS:
        raise ValueError(f"unknown algorithm {name!r}; known: {', '.join(registered())}")
    return _BUILDERS[name](config, env_spec)


def _genome_spec(config, env_spec):
    from gemsjax import genome

    return genome.GenomeSpec.from_env_spec(env_spec, l_max=config.genopt_rows)


def _genetic_config(config, **switches):
    from gemsjax import genetic

    return genetic.GeneticConfig(
        m_train=config.scenarios, mutation_rate=config.mutation_rate, **switches
    )


@register("gems")
def _gems(config, env_spec):
    from gemsjax.curricula.gems import GEMS

    return GEMS(_genome_spec(config, env_spec), _genetic_config(config))


__all__ = ["Curriculum", "make", "register", "registered"]
