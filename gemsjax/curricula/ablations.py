"""The GEMS ablation of paper 5.3 that is not GEMS with a switch (those are
registered in :mod:`gemsjax.curricula.gems`).

``gems_nogenetic`` replaces the genetic step by MAESTRO's level replay
(:class:`~gemsjax.curricula.maestro.LevelReplay`): one regret-prioritised buffer of
whole scenarios (opponent gene, GenOpt table and ``psi``), replayed by PLR's rank
and staleness distribution once half full, and new scenarios by random search over
the full genome (:func:`~gemsjax.genome.random_scenarios`, GenOpt opponent
allowed). The opponent is a gene of the level, as in GEMS, so there is no separate
co-player step and no per-co-player buffer (GenOpt, gene 0, has no library slot);
as in MAESTRO, only replayed scenarios train the learner. Buffer size, replay
probability, temperature and staleness are MAESTRO's.
"""

from __future__ import annotations

from gemsjax.curricula.base import Context, register
from gemsjax.curricula.maestro import LevelReplay, LevelReplayConfig, level_replay


@register(
    "gems_nogenetic",
    LevelReplayConfig,
    summary="GEMS ablation: level replay of whole scenarios instead of the genetic step",
)
def build(config: LevelReplayConfig, ctx: Context) -> LevelReplay:
    return level_replay(config, ctx, coplayer=False)
