"""The ASRL multi-head actor-critic (paper section "Adaptive Safe Reinforcement Learning").

::

    o_{t-k:t} (frame-stacked, normalised)  --phi-->  z_t            representation model
    z_t --policy head-->  mean of a_t      (n_a dims, "action")     policy model  pi(a | z)
    z_t --safety head-->  mean of gamma_t  (n_g dims, "gamma")      safety model  gamma(. | z)
    o_{t-k:t} --MLP--> V_R(o)      reward critic
    o_{t-k:t} --MLP--> V_C(o)      cost critic

Heads are an ordered mapping ``{"action": n_a, "gamma": n_g}`` (either may be 0); the env's
action vector is the concatenation of the head outputs in that order, every dim in [-1, 1]
(the env clips; so does ``LoadedPolicy``). Each head has its own state-independent log-std.
The joint distribution is a diagonal Gaussian over all dims; its log-prob is the sum over
dims, so the PPO ratio couples the heads exactly as one policy pi_theta(a, gamma | z).

The critics are separate MLPs on the same input rather than heads on z: sharing phi would let
the two value losses shape the policy's representation (CleanRL / the authors' crpo keep them
separate too). "Perturbed Gaussian" (RPO, Rahman & Xue 2022) adds U(-alpha, alpha) noise to
the mean when stored actions are re-evaluated during the update (``perturb=True``); rollouts
and evaluation use the unperturbed mean.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

if TYPE_CHECKING:
    from asrl_cli.rl.config import TrainConfig

_ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}


_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def gaussian_log_prob(x: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """log N(x | mean, diag(exp(log_std))^2), summed over the last dim: (B, A) -> (B,).

    Written out rather than through ``torch.distributions`` (sample + log-prob: 21 vs 60 us).
    """
    z = (x - mean) * torch.exp(-log_std)
    return (-0.5 * z.pow(2) - log_std - _LOG_SQRT_2PI).sum(-1)


INITS = ("orthogonal", "torch")
"""Weight initialisations: ``orthogonal`` (CleanRL's: orthogonal weights with a per-layer gain,
zero bias; ASRL) or ``torch`` (nn.Linear's own: kaiming_uniform(a=sqrt(5)) weights and uniform
bias, which is OmniSafe's ``kaiming_uniform`` mode; the baselines)."""


def _linear(in_dim: int, out_dim: int, gain: float, init: str = "orthogonal") -> nn.Linear:
    """Linear layer: orthogonal weights (given gain) and zero bias, or torch's default."""
    layer = nn.Linear(in_dim, out_dim)
    if init == "orthogonal":
        nn.init.orthogonal_(layer.weight, gain)
        nn.init.zeros_(layer.bias)
    return layer


def mlp(
    in_dim: int, hidden: Sequence[int], activation: str, init: str = "orthogonal"
) -> nn.Sequential:
    """Hidden layers only (orthogonal init, gain sqrt(2)), each followed by the activation."""
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [_linear(in_dim, width, math.sqrt(2.0), init), _ACTIVATIONS[activation]()]
        in_dim = width
    return nn.Sequential(*layers)


def _hidden_out(in_dim: int, hidden: Sequence[int]) -> int:
    return hidden[-1] if len(hidden) > 0 else in_dim


class ActorCritic(nn.Module):
    """Multi-head Gaussian actor with reward and cost critics.

    :param obs_dim: size of the frame-stacked observation.
    :param action_heads: ordered ``{head name: dims}``; zero-size heads are allowed and skipped.
    :param actor_hidden: widths of the representation model phi.
    :param critic_hidden: widths of each critic MLP.
    :param activation: ``"tanh"`` or ``"relu"``.
    :param distribution: ``"gaussian"`` or ``"perturbed_gaussian"`` (RPO).
    :param rpo_alpha: half-width of the RPO mean perturbation.
    :param init_log_std: initial log-std of every head.
    :param init: weight initialisation, one of ``INITS``.
    """

    def __init__(
        self,
        obs_dim: int,
        action_heads: Mapping[str, int],
        actor_hidden: Sequence[int] = (64, 64),
        critic_hidden: Sequence[int] = (64, 64),
        activation: str = "tanh",
        distribution: str = "gaussian",
        rpo_alpha: float = 0.5,
        init_log_std: float = 0.0,
        init: str = "orthogonal",
    ) -> None:
        super().__init__()
        if init not in INITS:
            raise ValueError(f"unknown init {init!r}; use one of {INITS}")
        if activation not in _ACTIVATIONS:
            raise ValueError(f"unknown activation {activation!r}; use one of {list(_ACTIVATIONS)}")
        if distribution not in ("gaussian", "perturbed_gaussian"):
            raise ValueError(f"unknown distribution {distribution!r}")
        self.action_heads: dict[str, int] = {k: int(v) for k, v in action_heads.items()}
        if any(v < 0 for v in self.action_heads.values()) or self.action_dim == 0:
            raise ValueError(f"action heads need >= 1 dim in total, got {self.action_heads}")
        self.obs_dim = int(obs_dim)
        self.activation = activation
        self.distribution = distribution
        self.rpo_alpha = float(rpo_alpha)

        # representation model phi(o_{t-k:t}) -> z
        self.representation = mlp(obs_dim, actor_hidden, activation, init)
        z_dim = _hidden_out(obs_dim, actor_hidden)
        # one linear head and one log-std vector per non-empty action head (small init gain:
        # the initial policy is a near-zero mean, as in CleanRL)
        self.heads = nn.ModuleDict()
        self.log_stds = nn.ParameterDict()
        for name, dims in self.action_heads.items():
            if dims > 0:
                self.heads[name] = _linear(z_dim, dims, 0.01, init)
                self.log_stds[name] = nn.Parameter(torch.full((dims,), float(init_log_std)))
        # critics
        self.reward_critic = nn.Sequential(
            mlp(obs_dim, critic_hidden, activation, init),
            _linear(_hidden_out(obs_dim, critic_hidden), 1, 1.0, init),
        )
        self.cost_critic = nn.Sequential(
            mlp(obs_dim, critic_hidden, activation, init),
            _linear(_hidden_out(obs_dim, critic_hidden), 1, 1.0, init),
        )

    @classmethod
    def from_config(
        cls, obs_dim: int, action_heads: Mapping[str, int], config: TrainConfig
    ) -> ActorCritic:
        """The network an ASRL ``TrainConfig`` describes, for the given spaces."""
        algo = config.algorithm
        return cls(
            obs_dim,
            action_heads,
            actor_hidden=algo.actor_hidden,
            critic_hidden=algo.critic_hidden,
            activation=algo.activation,
            distribution=algo.distribution,
            rpo_alpha=algo.rpo_alpha,
            init_log_std=algo.init_log_std,
        )

    @property
    def action_dim(self) -> int:
        """Total action dims (sum over heads)."""
        return sum(self.action_heads.values())

    def head_slices(self) -> dict[str, slice]:
        """Where each head lives in the concatenated action vector."""
        out, start = {}, 0
        for name, dims in self.action_heads.items():
            out[name] = slice(start, start + dims)
            start += dims
        return out

    # --- actor ---
    def mean_action(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic action (B, A): the concatenated head means for obs (B, obs_dim)."""
        z = self.representation(obs)  # (B, z_dim)
        return torch.cat([self.heads[n](z) for n in self.heads], dim=-1)  # (B, A)

    def log_std(self) -> torch.Tensor:
        """(A,) concatenated per-head log-stds."""
        return torch.cat([self.log_stds[n] for n in self.heads], dim=-1)

    def policy(self, obs: torch.Tensor, perturb: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Parameters of the diagonal Gaussian for obs (B, obs_dim): ``(mean (B, A),
        log_std (A,))``.

        :param perturb: add U(-rpo_alpha, rpo_alpha) to the mean (only with
            ``distribution="perturbed_gaussian"``; used when re-evaluating stored actions).
        """
        mean = self.mean_action(obs)  # (B, A)
        if perturb and self.distribution == "perturbed_gaussian":
            mean = mean + torch.empty_like(mean).uniform_(-self.rpo_alpha, self.rpo_alpha)
        return mean, self.log_std()

    def sample(self, obs: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """A sampled (unclipped) action (B, A)."""
        mean, log_std = self.policy(obs)
        noise = torch.randn(mean.shape, dtype=mean.dtype, generator=generator)
        return mean + log_std.exp() * noise

    # --- critics ---
    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """Reward value V_R (B,)."""
        return self.reward_critic(obs).squeeze(-1)

    def cost_value(self, obs: torch.Tensor) -> torch.Tensor:
        """Cost value V_C (B,)."""
        return self.cost_critic(obs).squeeze(-1)

    # --- rollout and update entry points ---
    def act(
        self, obs: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Sample for a rollout step.

        :param obs: (N, obs_dim) normalised observations of all envs.
        :param generator: source of the action noise (default: torch's global RNG).
        :return: ``(action (N, A) unclipped, log_prob (N,), value (N,), cost_value (N,))``.
        """
        mean, log_std = self.policy(obs)
        noise = torch.randn(mean.shape, dtype=mean.dtype, generator=generator)
        action = mean + log_std.exp() * noise  # (N, A)
        log_prob = gaussian_log_prob(action, mean, log_std)
        return action, log_prob, self.value(obs), self.cost_value(obs)

    def evaluate_actions(
        self, obs: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Re-evaluate stored actions in the update (perturbed mean for RPO).

        :param obs: (B, obs_dim).
        :param actions: (B, A) the unclipped sampled actions of the rollout.
        :return: ``(log_prob (B,), entropy (B,), value (B,), cost_value (B,))``.
        """
        mean, log_std = self.policy(obs, perturb=True)
        entropy = (0.5 + _LOG_SQRT_2PI + log_std).sum().expand(mean.shape[0])
        return (
            gaussian_log_prob(actions, mean, log_std),
            entropy,
            self.value(obs),
            self.cost_value(obs),
        )


class RolloutPolicy:
    """The rollout's forward pass of an ``ActorCritic`` in float32 numpy: sample, log-prob and
    both critics for a batch of a few envs, with the weights copied at construction.

    Rollouts act on 1-4 observations at a time, where torch's per-op overhead dominates: on
    navigation (obs 230, [64, 64] MLPs) ``ActorCritic.act`` costs ~120 us per step alone and
    ~400 us between env steps (cold caches), this ~30 us. The three MLPs run fused when they
    have the same depth: one matmul for all first layers, block-diagonal matmuls after. The
    numbers equal torch's up to float32 rounding (``tests/test_rl_components.py``); log-probs
    are recomputed by torch in the update, so the PPO ratio starts at 1 up to that rounding.
    Picklable: the trainer sends one to every rollout worker per update.

    :param agent: the actor-critic whose current weights to copy.
    """

    def __init__(self, agent: ActorCritic) -> None:
        def linears(module: nn.Module) -> list[tuple[np.ndarray, np.ndarray]]:
            return [
                (m.weight.detach().numpy(), m.bias.detach().numpy())
                for m in module.modules()
                if isinstance(m, nn.Linear)
            ]

        head_w = torch.cat([agent.heads[n].weight for n in agent.heads]).detach().numpy()
        head_b = torch.cat([agent.heads[n].bias for n in agent.heads]).detach().numpy()
        chains = [
            linears(agent.representation) + [(head_w, head_b)],
            linears(agent.reward_critic),
            linears(agent.cost_critic),
        ]
        self.action_dim = head_w.shape[0]
        self.tanh = agent.activation == "tanh"
        self.log_std = agent.log_std().detach().numpy().astype(np.float32).copy()  # (A,)
        self.std = np.exp(self.log_std)
        self.log_prob_const = np.float32(-(self.log_std.sum() + self.action_dim * _LOG_SQRT_2PI))
        if len({len(c) for c in chains}) == 1:  # fuse: (W^T, b) per layer for all chains
            layers = list(zip(*chains, strict=True))
            self.layers = [_fuse(layer, first=i == 0) for i, layer in enumerate(layers)]
            self.chains = None
        else:
            self.layers = None
            self.chains = [[(w.T.copy(), b.astype(np.float32)) for w, b in c] for c in chains]

    def _activation(self, h: np.ndarray) -> np.ndarray:
        return np.tanh(h, out=h) if self.tanh else np.maximum(h, 0.0, out=h)

    def forward(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(mean (B, A), V_R (B,), V_C (B,))`` for normalised float32 obs (B, obs_dim)."""
        if self.layers is not None:
            h = obs
            for i, (w, b) in enumerate(self.layers):
                h = h @ w
                h += b
                if i < len(self.layers) - 1:
                    h = self._activation(h)
            a = self.action_dim
            return h[:, :a], h[:, a], h[:, a + 1]
        outs = []
        assert self.chains is not None
        for chain in self.chains:
            h = obs
            for i, (w, b) in enumerate(chain):
                h = h @ w
                h += b
                if i < len(chain) - 1:
                    h = self._activation(h)
            outs.append(h)
        return outs[0], outs[1][:, 0], outs[2][:, 0]

    def act(
        self, obs: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Sample for a rollout step, like ``ActorCritic.act``.

        :param obs: (N, obs_dim) normalised float32 observations.
        :param rng: source of the action noise.
        :return: ``(action (N, A) unclipped, log_prob (N,), value (N,), cost_value (N,))``.
        """
        mean, value, cost_value = self.forward(obs)
        noise = rng.standard_normal(mean.shape, dtype=np.float32)
        action = mean + self.std * noise
        log_prob = self.log_prob_const - 0.5 * np.einsum("ij,ij->i", noise, noise)
        return action, log_prob, value, cost_value

    def values(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(V_R (B,), V_C (B,))``."""
        _, value, cost_value = self.forward(obs)
        return value, cost_value


def _fuse(
    layer: Sequence[tuple[np.ndarray, np.ndarray]], first: bool
) -> tuple[np.ndarray, np.ndarray]:
    """One layer of several chains as one ``(W^T, b)``: side by side for the first layer (all
    chains read the observation), block-diagonal after (each reads its own hidden units)."""
    bias = np.concatenate([b for _, b in layer]).astype(np.float32)
    if first:
        return np.concatenate([w.T for w, _ in layer], axis=1).astype(np.float32), bias
    wt = np.zeros((sum(w.shape[1] for w, _ in layer), bias.shape[0]), dtype=np.float32)
    r = c = 0
    for w, _ in layer:
        o, i = w.shape
        wt[r : r + i, c : c + o] = w.T
        r, c = r + i, c + o
    return wt, bias
