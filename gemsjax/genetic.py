"""The GEMS genetic step: fitness, parent sampling, crossover and mutation
(paper 3.3, appendices E and F), stateless and jittable.

Every operator works on a whole :class:`~gemsjax.genome.Scenarios` batch with
fixed shapes (masked selects and gathers, no Python loop over individuals), so
:func:`next_generation` runs inside ``jit`` and ``vmap`` over seeds.

Crossover (appendix E), for parents ``m`` and ``n``:

- The head ``(i_pi, psi_0, ..., psi_{d-1})`` has ``x = 1 + psi_dim`` entries and
  is cut at one shared point ``eta_0`` uniform in ``{0..x}``, counted as a prefix
  length: ``p_head = m_head[:eta_0] + n_head[eta_0:]``,
  ``q_head = n_head[:eta_0] + m_head[eta_0:]``. So ``eta_0 = 0`` gives
  ``p_0 = n_0, q_0 = m_0`` and ``eta_0 = x`` gives ``p_0 = m_0, q_0 = n_0``, the
  appendix's "inherit the segment without dividing it" at both ends (the
  appendix's inclusive indices ``m_{0,0..eta_0}`` contradict its own special
  case at ``eta_0 = 0``; the prefix-length reading satisfies both ends).
- The GenOpt tables are cut at ``eta_1`` uniform in ``{0..len_m}`` (in ``m``) and
  ``eta_2`` uniform in ``{0..len_n}`` (in ``n``); ``p = m[:eta_1] + n[eta_2:]``,
  ``q = n[:eta_2] + m[eta_1:]`` (rows of valid length only). Lengths change
  (``len_p + len_q = len_m + len_n`` before clamping). The appendix writes ``n``'s
  suffix in ``p`` from ``eta_1`` and ends ``q`` with ``n_{1,y}``; we read both as
  typos for the cut-and-splice crossover its text describes (a cut in each
  parent). A cut at 0 or at the full length hands that parent's table over whole
  (undivided) to one child.
- Lengths are clamped into ``[1, L_max]``: rows past ``L_max`` are dropped, and a
  child that would be empty (``eta_1 = 0`` and ``eta_2 = len_n`` for ``p``) keeps
  the first row of its prefix parent (``m[0]`` for ``p``, ``n[0]`` for ``q``).
  Padding rows past a child's length are gathered from the parents too, so they
  stay valid genes.

Mutation: with probability ``rate`` a child is crossed (as above, the child in
the role of ``m``) with a fresh random scenario and one of the two results,
chosen by a fair coin, replaces it.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from gemsjax.genome import (
    GenomeSpec,
    Scenarios,
    check_shapes,
    concat,
    scenario_draws,
    scenarios_from_uniform,
)


@dataclasses.dataclass(frozen=True)
class GeneticConfig:
    """Settings of the GEMS genetic step (hashable: a static ``jit`` argument)."""

    m_train: int = 200
    """Scenarios in each generated curriculum (paper Table 9: 200; 300 for ACM/Ant)."""
    mutation_rate: float = 0.1
    """Probability that a child is mutated (paper Table 9: 0.1)."""
    use_regret: bool = True
    """Weight fitness by regret. False = NoRegret ablation: ``p ∝ (1 - G)``, then
    uniform when that sums to 0."""
    use_outcome: bool = True
    """Weight fitness by ``(1 - G)``. False = NoVic ablation: ``p ∝ regret``, then
    uniform when that sums to 0."""
    use_crossover: bool = True
    """Make children by crossover. False = NoCrossover ablation: children are copies
    of sampled parents, then mutation."""
    allow_genopt: bool = True
    """Allow the GenOpt opponent (index 0). False = NoGenOpt ablation: random
    opponents are drawn from the library only and inherited 0s are moved to 1."""

    def validate(self) -> GeneticConfig:
        """Raise ``ValueError`` on a setting out of range; returns ``self``."""
        m = self.m_train
        if isinstance(m, bool) or not isinstance(m, int) or m < 1:
            raise ValueError(f"GeneticConfig.m_train must be an integer >= 1, got {m!r}")
        r = self.mutation_rate
        if isinstance(r, bool) or not isinstance(r, int | float) or not 0.0 <= r <= 1.0:
            raise ValueError(
                f"GeneticConfig.mutation_rate must be a probability in [0, 1], got {r!r}"
            )
        for name in ("use_regret", "use_outcome", "use_crossover", "allow_genopt"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(
                    f"GeneticConfig.{name} must be a bool, got {getattr(self, name)!r}"
                )
        return self


# -- fitness and parents (appendix F) -------------------------------------------


def parent_probabilities(outcome, regret, use_regret: bool = True, use_outcome: bool = True):
    """Normalised parent probabilities ``[N]`` from the ego's outcome ``G`` in
    [-1, 1] (a mean over episodes is fine) and regret ``delta >= 0``.

    GEMS: ``p ∝ delta (1 - G)``; if that sums to 0 (in particular when the regrets
    sum to 0, the appendix's case) ``p ∝ (1 - G)``; if that sums to 0 too (every
    scenario won), uniform. NoRegret drops the first weight, NoVic the second
    (``p ∝ delta``, then uniform). Negative or non-finite regrets count as 0 and
    ``G`` is clipped into [-1, 1]."""
    outcome = jnp.asarray(outcome, jnp.float32)
    regret = jnp.asarray(regret, jnp.float32)
    outcome = jnp.clip(jnp.where(jnp.isfinite(outcome), outcome, 0.0), -1.0, 1.0)
    delta = jnp.where(jnp.isfinite(regret), jnp.maximum(regret, 0.0), 0.0)
    loss = 1.0 - outcome
    weights = []
    if use_regret and use_outcome:
        weights = [delta * loss, loss]
    elif use_regret:
        weights = [delta]
    elif use_outcome:
        weights = [loss]
    w = jnp.ones_like(loss)
    for cand in reversed(weights):
        w = jnp.where(jnp.sum(cand) > 0.0, cand, w)
    return w / jnp.sum(w)


def sample_parents(key, probs, num: int) -> jax.Array:
    """int32 ``[num]`` indices drawn with replacement from ``probs`` (inverse CDF;
    an index of probability 0 is never drawn)."""
    return _parents_from_uniform(jax.random.uniform(key, (num,)), probs)


def _parents_from_uniform(u, probs) -> jax.Array:
    cdf = jnp.cumsum(probs)
    r = cdf[-1] * (1.0 - u)  # in (0, total]
    idx = jnp.searchsorted(cdf, r, side="left", method="compare_all")
    return jnp.clip(idx, 0, probs.shape[0] - 1).astype(jnp.int32)


# -- crossover (appendix E) -----------------------------------------------------


def sample_cuts(key, m: Scenarios, n: Scenarios, spec: GenomeSpec) -> jax.Array:
    """int32 ``[K, 3]`` cut points ``(eta_0, eta_1, eta_2)``, each uniform:
    ``eta_0`` in ``{0..head_size}``, ``eta_1`` in ``{0..len_m}``, ``eta_2`` in
    ``{0..len_n}``."""
    u = jax.random.uniform(key, (m.opponent.shape[0], 3))
    return _cuts_from_uniform(u, m.genopt_length, n.genopt_length, spec)


def _cuts_from_uniform(u, len_m, len_n, spec: GenomeSpec) -> jax.Array:
    head = jnp.full(len_m.shape, spec.head_size, jnp.int32)
    top = jnp.stack([head, len_m.astype(jnp.int32), len_n.astype(jnp.int32)], axis=-1)
    cuts = jnp.floor(u * (top + 1).astype(jnp.float32)).astype(jnp.int32)
    return jnp.minimum(cuts, top)


def _splice(first: Scenarios, second: Scenarios, a, b, raw_len, l_max: int):
    """Table rows ``first[:a] + second[b:]`` for one pair (``a`` 1 if empty)."""
    a = jnp.where(raw_len == 0, 1, a)
    k = jnp.arange(l_max)
    src = jnp.clip(k - a + b, 0, l_max - 1)
    from_first = k < a
    hold = jnp.where(from_first, first.genopt_hold, second.genopt_hold[src])
    action = jnp.where(from_first[:, None], first.genopt_action, second.genopt_action[src])
    return hold, action, jnp.clip(raw_len, 1, l_max)


def _crossover_one(m: Scenarios, n: Scenarios, cut, spec: GenomeSpec):
    e0, e1, e2 = cut[0], cut[1], cut[2]
    # Head: position 0 is i_pi, positions 1..psi_dim are psi.
    head_from_m = e0 > 0
    psi_from_m = jnp.arange(1, spec.head_size) < e0
    p_opp = jnp.where(head_from_m, m.opponent, n.opponent)
    q_opp = jnp.where(head_from_m, n.opponent, m.opponent)
    p_psi = jnp.where(psi_from_m, m.psi, n.psi)
    q_psi = jnp.where(psi_from_m, n.psi, m.psi)
    len_m, len_n = m.genopt_length, n.genopt_length
    p_hold, p_act, p_len = _splice(m, n, e1, e2, e1 + len_n - e2, spec.l_max)
    q_hold, q_act, q_len = _splice(n, m, e2, e1, e2 + len_m - e1, spec.l_max)
    p = Scenarios(p_opp, p_hold, p_act, p_len, p_psi)
    q = Scenarios(q_opp, q_hold, q_act, q_len, q_psi)
    return p, q


def crossover_at(m: Scenarios, n: Scenarios, cuts, spec: GenomeSpec):
    """Children ``(p, q)`` of parents ``m[i], n[i]`` at the given cut points
    ``cuts [K, 3] = (eta_0, eta_1, eta_2)`` (module docstring for the rule)."""
    cuts = jnp.asarray(cuts, jnp.int32)
    return jax.vmap(functools.partial(_crossover_one, spec=spec))(m, n, cuts)


def crossover(key, m: Scenarios, n: Scenarios, spec: GenomeSpec):
    """Two children batches ``(p, q)`` of the parent batches ``m``, ``n`` (equal
    leading size), with random cut points (:func:`sample_cuts`)."""
    return crossover_at(m, n, sample_cuts(key, m, n, spec), spec)


# -- mutation ---------------------------------------------------------------------


def _select(mask, a: Scenarios, b: Scenarios) -> Scenarios:
    def sel(x, y):
        return jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y)

    return jax.tree_util.tree_map(sel, a, b)


def mutate_at(children, partners, mutated, keep_first, cuts, spec: GenomeSpec):
    """Deterministic mutation: where ``mutated``, child ``i`` becomes the first
    (``keep_first``) or second child of ``crossover_at(children, partners, cuts)``."""
    p, q = crossover_at(children, partners, cuts, spec)
    return _select(mutated, _select(keep_first, p, q), children)


MUTATION_DRAWS = 5
"""Uniforms one mutation takes besides its random partner: mask, coin, 3 cuts."""


def _mutate_from_uniform(u, children, partners, spec: GenomeSpec, rate):
    mutated = u[:, 0] < rate
    keep_first = u[:, 1] < 0.5
    cuts = _cuts_from_uniform(u[:, 2:5], children.genopt_length, partners.genopt_length, spec)
    return mutate_at(children, partners, mutated, keep_first, cuts, spec), mutated


def mutate_with(key, children, partners, spec: GenomeSpec, rate, return_mask: bool = False):
    """Mutate ``children`` with the given random ``partners`` (same size)."""
    u = jax.random.uniform(key, (children.opponent.shape[0], MUTATION_DRAWS))
    out, mutated = _mutate_from_uniform(u, children, partners, spec, rate)
    return (out, mutated) if return_mask else out


def _mutate_full(u, children, spec, rate, library_size, allow_genopt):
    partners = scenarios_from_uniform(u[:, MUTATION_DRAWS:], spec, library_size, allow_genopt)
    return _mutate_from_uniform(u[:, :MUTATION_DRAWS], children, partners, spec, rate)


def mutate(
    key,
    children: Scenarios,
    spec: GenomeSpec,
    rate,
    library_size,
    allow_genopt: bool = True,
    return_mask: bool = False,
):
    """With probability ``rate`` each child is crossed with a fresh random scenario
    (drawn as :func:`~gemsjax.genome.random_scenarios` does) and one of the two
    results, by a fair coin, kept. ``return_mask=True`` also returns the bool
    ``[M]`` of mutated children."""
    num = children.opponent.shape[0]
    u = jax.random.uniform(key, (num, MUTATION_DRAWS + scenario_draws(spec)))
    out, mutated = _mutate_full(u, children, spec, rate, library_size, allow_genopt)
    return (out, mutated) if return_mask else out


# -- one generation ---------------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("config", "spec", "return_info"))
def next_generation(
    key,
    population: Scenarios,
    outcome,
    regret,
    config: GeneticConfig,
    library_size,
    spec: GenomeSpec,
    return_info: bool = False,
):
    """The next curriculum: ``config.m_train`` scenarios bred from ``population``
    (any size ``N``) with its per-scenario ``outcome`` and ``regret`` ``[N]``.

    Parents are drawn with replacement from :func:`parent_probabilities`; with
    crossover ``ceil(M/2)`` pairs ``(m, n)`` are drawn independently (``m = n`` may
    happen) and their children ``p`` then ``q`` fill the curriculum (the last ``q``
    is dropped when ``M`` is odd); without it the children are copies of ``M``
    parents. Then :func:`mutate`. ``library_size`` (checkpoints saved so far; may
    be traced) bounds the random opponents; inherited opponent indices are clipped
    into ``[0, library_size]`` (``[1, library_size]`` without GenOpt, when the
    library is not empty). Jitted (``config``, ``spec`` static); to ``vmap`` over
    seeds close over the static arguments:
    ``jax.vmap(lambda k, p, o, r: next_generation(k, p, o, r, config, lib, spec))``.

    ``return_info=True`` also returns ``{"parents": int32 [2*ceil(M/2)] or [M],
    "probs": [N], "mutated": bool [M]}``."""
    config.validate()
    check_shapes(population, spec)
    num = population.opponent.shape[0]
    if jnp.shape(outcome) != (num,) or jnp.shape(regret) != (num,):
        raise ValueError(
            f"next_generation: outcome and regret must have shape ({num},), got "
            f"{jnp.shape(outcome)} and {jnp.shape(regret)}"
        )
    probs = parent_probabilities(outcome, regret, config.use_regret, config.use_outcome)
    m_train = config.m_train
    pairs = math.ceil(m_train / 2)
    num_parents = 2 * pairs if config.use_crossover else m_train
    mut_draws = MUTATION_DRAWS + scenario_draws(spec) if config.mutation_rate > 0.0 else 0
    # One random draw for the whole generation (small, fast compilation).
    sizes = (num_parents, 3 * pairs if config.use_crossover else 0, m_train * mut_draws)
    u = jax.random.uniform(key, (sum(sizes),))
    u_par, u_cut, u_mut = jnp.split(u, np.cumsum(sizes)[:2])
    parents = _parents_from_uniform(u_par, probs)
    if config.use_crossover:
        m, n = population.take(parents[:pairs]), population.take(parents[pairs:])
        cuts = _cuts_from_uniform(u_cut.reshape(pairs, 3), m.genopt_length, n.genopt_length, spec)
        p, q = crossover_at(m, n, cuts, spec)
        children = jax.tree_util.tree_map(lambda x: x[:m_train], concat(p, q))
    else:
        children = population.take(parents)
    if mut_draws:
        children, mutated = _mutate_full(
            u_mut.reshape(m_train, mut_draws),
            children,
            spec,
            config.mutation_rate,
            library_size,
            config.allow_genopt,
        )
    else:
        mutated = jnp.zeros((m_train,), bool)
    lib = jnp.maximum(jnp.asarray(library_size, jnp.int32), 0)
    low = 0 if config.allow_genopt else jnp.minimum(1, lib)
    children = children.replace(opponent=jnp.clip(children.opponent, low, lib))
    if return_info:
        return children, {"parents": parents, "probs": probs, "mutated": mutated}
    return children
