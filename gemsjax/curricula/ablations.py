"""GEMS ablations of paper 5.3 that are not just GEMS with a switch.

The switch ablations are registry entries building
:class:`~gemsjax.curricula.gems.GEMS` with one :class:`~gemsjax.genetic.GeneticConfig`
switch off (``gems_noregret``, ``gems_novic``, ``gems_nocrossover``,
``gems_nogenopt``) or with ``genopt_zero_action=True`` (``gems_noop``: the open-loop
opponent plays the zero action; its table still evolves but is never played).

``gems_nogenetic`` replaces the genetic step by MAESTRO-style level replay
(:class:`~gemsjax.curricula.maestro.LevelReplay`): one regret-prioritised buffer
of whole scenarios (opponent gene, GenOpt table and ``psi``), replayed by PLR's
rank and staleness distribution, and new scenarios by random search over the full
genome (:func:`~gemsjax.genome.random_scenarios`, GenOpt opponent allowed). The
opponent is a gene of the level, as in GEMS, so there is no separate co-player
step; buffer size, replay probability, temperature and staleness are MAESTRO's
(``BaselineConfig.maestro_buffer``, ``plr_*``).
"""

from __future__ import annotations

from gemsjax.curricula.maestro import LevelReplay


def no_genetic(spec, config) -> LevelReplay:
    b = config.baselines
    return LevelReplay(
        spec=spec,
        num_scenarios=config.scenarios,
        buffer_size=b.maestro_buffer,
        exploration=0.0,
        replay_prob=b.plr_replay_prob,
        temperature=b.plr_temperature,
        staleness=b.plr_staleness,
        coplayer=False,
        allow_genopt=True,
    )
