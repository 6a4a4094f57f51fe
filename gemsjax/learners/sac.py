"""Soft Actor-Critic (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and
Applications"), the paper's explorer for Pong, Volley, ACM and SimpleAdversary
(section 4.2, Table 8), inside the jitted training program.

The pieces, as in OpenAI Spinning Up's SAC and SB3's automatic temperature:

- twin Q networks with Polyak-averaged target networks; the target
  ``y = r + gamma (1 - terminated) (min_i Q'_i(s', a') - alpha log pi(a'|s'))``
  with ``a' ~ pi(s')``; Q loss ``sum_i mean((Q_i(s, a) - y)^2)``;
- a tanh-squashed Gaussian actor, loss ``mean(alpha log pi(a|s) - min_i Q_i(s, a))``
  with ``a ~ pi(s)`` reparameterised, against the just-updated Q;
- the temperature ``alpha = exp(log_alpha)``, loss
  ``-mean(log_alpha * (log pi(a|s) + target_entropy))``, target entropy
  ``-act_dim``;
- a uniform replay buffer on the device (:mod:`gemsjax.learners.replay`);
- ``start_steps`` of uniform random actions, updates from ``update_after`` env
  steps on.

**Update ratio.** The trainer steps ``B`` envs at once and calls :meth:`SAC.learn`
every ``rollout_len`` vector steps, that is every ``rollout_len * B`` env steps;
``learn`` then makes ``round(updates_per_step * rollout_len * B)`` sequential
gradient steps of ``batch_size`` samples each. Spinning Up's "update every n"
makes n gradient steps every n env steps, so ``updates_per_step = 1`` is the
paper's ratio (Table 8: update every 1) at any interleaving; ``--rollout-len 1``
interleaves most finely (``B`` gradient steps after every vector step).

**Regret under SAC.** Curricula rank scenarios by positive value loss (PLR, Jiang
et al. 2021): the mean over a scenario's steps of ``max(A_t, 0)``, with ``A_t`` the
GAE(lambda) sum of TD errors. SAC's TD error of the step actually taken is its
soft Bellman error ``delta_t = r_t + gamma (1 - d_t) V(s_{t+1}) - min_i Q_i(s_t,
a_t)`` with the soft value ``V(s) = E_{a~pi}[min_i Q_i(s, a) - alpha log pi(a|s)]``
(Haarnoja et al. 2018, eq. 3), estimated with one policy sample. Since ``Q(s, a) =
r + gamma E[V(s')]`` under the soft Bellman equation, ``E[delta_t] = 0`` for a
well-fitted critic and ``delta_t > 0`` where the returns beat what the critic
expects: the same reading as PPO's positive GAE advantage. (Using ``V(s_t)`` in
place of ``Q(s_t, a_t)`` would add ``alpha`` times the policy's entropy to every
TD error.) ``d_t`` is any episode end, as in PPO's GAE.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import optax

from gemsjax.learners import replay
from gemsjax.learners.base import Learner, LearnerState, Rollout, gae
from gemsjax.networks import DoubleQ, SquashedActor, squashed_sample


@dataclasses.dataclass(frozen=True)
class SACConfig:
    """The strategy explorer of paper section 4.2 for every game but Ant."""

    lr: float = 3e-4
    """Adam learning rate of actor, critics and temperature (paper Table 8)."""
    gamma: float = 0.98
    """Discount factor (paper Table 8)."""
    tau: float = 0.005
    """Polyak step of the target networks (Spinning Up's polyak 0.995, SB3's tau)."""
    batch_size: int | None = None
    """Samples per gradient step; None: the game's (paper Table 8: 256; ACM 512)."""
    replay_size: int = 1_000_000
    """Transitions the replay buffer holds per seed (paper Table 8: 1e6)."""
    start_steps: int = 10_000
    """Env steps per seed of uniform random actions before the policy acts (paper
    Table 8: 1e4), counted in whole rollouts."""
    update_after: int = 1_000
    """Env steps per seed before the first gradient step (Spinning Up's default;
    the paper gives none)."""
    updates_per_step: float = 1.0
    """Gradient steps per trained env step (paper Table 8, "update every 1": one
    per env step). Each rollout of rollout_len x B env steps is followed by
    round(updates_per_step x rollout_len x B) of them; lower it on a CPU."""
    init_alpha: float = 1.0
    """Starting temperature of the automatic tuning (SB3's "auto")."""
    target_entropy: float | None = None
    """Entropy the temperature steers to; None: -act_dim (Haarnoja et al. 2018)."""
    gae_lambda: float = 0.95
    """Lambda of the soft TD errors' GAE that makes the regret (curricula only; as
    PPO's)."""
    hidden: tuple[int, ...] | None = None
    """Hidden widths of actor and both Q networks; None: the game's (paper C.2:
    256x256, Ant 128x128)."""
    activation: str | None = None
    """'relu' or 'tanh'; None: the game's (paper C.2: ReLU, Ant tanh)."""


def num_updates(cfg: SACConfig, env_steps_per_rollout: int) -> int:
    """Gradient steps after each rollout of ``env_steps_per_rollout`` env steps."""
    return int(round(cfg.updates_per_step * env_steps_per_rollout))


def q_target(actor, q_net, params, batch, key, alpha, gamma):
    """The soft Bellman target ``y`` of a batch (no gradient flows through it)."""
    mean, log_std = actor.apply(params["actor"], batch["next_obs"])
    a2, logp2 = squashed_sample(key, mean, log_std)
    tq = q_net.apply(params["q_target"], batch["next_obs"], a2).min(0)
    y = batch["reward"] + gamma * (1.0 - batch["terminated"]) * (tq - alpha * logp2)
    return jax.lax.stop_gradient(y)


def q_loss(q_params, q_net, batch, y):
    q = q_net.apply(q_params, batch["obs"], batch["action"])  # [2, N]
    return ((q - y) ** 2).mean(-1).sum(), q.mean()


def policy_loss(actor_params, actor, q_net, q_params, obs, key, alpha):
    mean, log_std = actor.apply(actor_params, obs)
    a, logp = squashed_sample(key, mean, log_std)
    q = q_net.apply(q_params, obs, a).min(0)
    return (alpha * logp - q).mean(), logp


def alpha_loss(log_alpha, logp, target_entropy):
    return -(log_alpha * jax.lax.stop_gradient(logp + target_entropy)).mean()


def polyak(target, online, tau: float):
    return jax.tree.map(lambda t, p: (1.0 - tau) * t + tau * p, target, online)


class SAC(Learner):
    """The SAC learner: ``params = {"actor", "q", "q_target", "log_alpha"}``, an
    Adam state for each of actor, Q and temperature, and the replay buffer as its
    memory."""

    stat_names = ("q_loss", "policy_loss", "alpha", "entropy", "q_mean")
    needs_next_obs = True

    def __init__(self, cfg: SACConfig, act_dim: int, env_steps_per_rollout: int, unroll: int = 1):
        self.cfg = cfg
        self.unroll = unroll  # gradient steps per loop trip (TrainConfig.scan_unroll)
        self.act_dim = act_dim
        self.updates = num_updates(cfg, env_steps_per_rollout)
        self.env_steps_per_rollout = env_steps_per_rollout
        self.target_entropy = (
            -float(act_dim) if cfg.target_entropy is None else float(cfg.target_entropy)
        )
        self.actor = SquashedActor(act_dim, cfg.hidden, cfg.activation)
        self.q_net = DoubleQ(cfg.hidden, cfg.activation)
        self.tx = optax.adam(cfg.lr)

    # -- state ---------------------------------------------------------------------
    def init(self, key, obs_dim: int) -> LearnerState:
        k_actor, k_q = jax.random.split(key)
        obs, act = jnp.zeros((1, obs_dim)), jnp.zeros((1, self.act_dim))
        q = self.q_net.init(k_q, obs, act)
        params = {
            "actor": self.actor.init(k_actor, obs),
            "q": q,
            "q_target": q,
            "log_alpha": jnp.asarray(math.log(self.cfg.init_alpha), jnp.float32),
        }
        opt_state = {
            "actor": self.tx.init(params["actor"]),
            "q": self.tx.init(params["q"]),
            "log_alpha": self.tx.init(params["log_alpha"]),
        }
        example = {
            "obs": jnp.zeros((obs_dim,)),
            "action": jnp.zeros((self.act_dim,)),
            "reward": jnp.zeros(()),
            "next_obs": jnp.zeros((obs_dim,)),
            "terminated": jnp.zeros(()),
        }
        return LearnerState(params, opt_state, replay.init(example, self.cfg.replay_size))

    # -- acting ----------------------------------------------------------------------
    def _soft_value(self, params, obs, key):
        mean, log_std = self.actor.apply(params["actor"], obs)
        a, logp = squashed_sample(key, mean, log_std)
        alpha = jnp.exp(params["log_alpha"])
        return a, self.q_net.apply(params["q"], obs, a).min(0) - alpha * logp

    def act(self, state, obs, key, env_steps):
        k_pi, k_rand = jax.random.split(key)
        a, v = self._soft_value(state.params, obs, k_pi)
        uniform = jax.random.uniform(k_rand, a.shape, minval=-1.0, maxval=1.0)
        action = jnp.where(env_steps < self.cfg.start_steps, uniform, a)
        q = self.q_net.apply(state.params["q"], obs, action).min(0)
        return action, (q, v)

    def value(self, state, obs, key):
        return self._soft_value(state.params, obs, key)[1]

    # -- learning --------------------------------------------------------------------
    def update_step(self, params, opt_state, batch, key):
        """One gradient step of Q, actor and temperature, then the targets'
        Polyak step. Returns the new params, optimizer state and statistics."""
        cfg = self.cfg
        k_target, k_pi = jax.random.split(key)
        alpha = jnp.exp(params["log_alpha"])
        y = q_target(self.actor, self.q_net, params, batch, k_target, alpha, cfg.gamma)
        (lq, q_mean), gq = jax.value_and_grad(q_loss, has_aux=True)(
            params["q"], self.q_net, batch, y
        )
        upd, opt_q = self.tx.update(gq, opt_state["q"], params["q"])
        q_params = optax.apply_updates(params["q"], upd)
        (lpi, logp), gpi = jax.value_and_grad(policy_loss, has_aux=True)(
            params["actor"], self.actor, self.q_net, q_params, batch["obs"], k_pi, alpha
        )
        upd, opt_pi = self.tx.update(gpi, opt_state["actor"], params["actor"])
        actor_params = optax.apply_updates(params["actor"], upd)
        ga = jax.grad(alpha_loss)(params["log_alpha"], logp, self.target_entropy)
        upd, opt_a = self.tx.update(ga, opt_state["log_alpha"], params["log_alpha"])
        new = {
            "actor": actor_params,
            "q": q_params,
            "q_target": polyak(params["q_target"], q_params, cfg.tau),
            "log_alpha": optax.apply_updates(params["log_alpha"], upd),
        }
        stats = {
            "q_loss": lq,
            "policy_loss": lpi,
            "alpha": alpha,
            "entropy": -logp.mean(),
            "q_mean": q_mean,
        }
        return new, {"actor": opt_pi, "q": opt_q, "log_alpha": opt_a}, stats

    def learn(self, key, state, rollout: Rollout, last_obs, env_steps):
        cfg = self.cfg
        k_last, k_upd = jax.random.split(key)
        q_taken, v = rollout.extras
        last_v = self.value(state, last_obs, k_last)
        # GAE over soft TD errors against Q of the taken action (module docstring):
        # delta = r + gamma V' - Q = (r + V - Q) + gamma V' - V.
        adv, _ = gae(
            rollout.reward + v - q_taken, v, rollout.done, last_v, cfg.gamma, cfg.gae_lambda
        )
        adv = jax.lax.stop_gradient(adv)
        k = rollout.obs.ndim - 1
        flat = jax.tree.map(
            lambda x: x.reshape((-1,) + x.shape[k:]),
            {
                "obs": rollout.obs,
                "action": rollout.action,
                "reward": rollout.reward,
                "next_obs": rollout.next_obs,
                "terminated": rollout.terminated,
            },
        )
        keep = rollout.weight.reshape(-1) > 0
        memory = replay.add(state.memory, flat, keep)
        active = env_steps + self.env_steps_per_rollout >= cfg.update_after

        def one(carry, k):
            params, opt_state, total = carry
            k_s, k_u = jax.random.split(k)
            batch = replay.sample(memory, k_s, cfg.batch_size)
            params, opt_state, stats = self.update_step(params, opt_state, batch, k_u)
            # The statistics' sums ride in the carry: stacking them as the scan's
            # output writes a slice per statistic and update (kernels on a GPU,
            # where one update is a few dozen of them).
            return (params, opt_state, jax.tree.map(jnp.add, total, stats)), None

        shapes = jax.eval_shape(  # traced only: the statistics' structure
            lambda: self.update_step(
                state.params, state.opt_state, replay.sample(memory, k_upd, cfg.batch_size), k_upd
            )[2]
        )
        zeros = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)
        (params, opt_state, total), _ = jax.lax.scan(
            one,
            (state.params, state.opt_state, zeros),
            jax.random.split(k_upd, self.updates),
            unroll=self.unroll,
        )
        # Before update_after the updates are thrown away (``active`` is a traced
        # per-seed flag, so the scan runs either way): one select after the scan
        # rather than one per leaf and update.
        keep_old = lambda new, old: jnp.where(active, new, old)  # noqa: E731
        params = jax.tree.map(keep_old, params, state.params)
        opt_state = jax.tree.map(keep_old, opt_state, state.opt_state)
        stats = jax.tree.map(lambda x: x / max(self.updates, 1), total)
        return LearnerState(params, opt_state, memory), adv, stats
