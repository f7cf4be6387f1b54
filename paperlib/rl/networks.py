"""The networks every agent shares: actor, twin-Q critic, DIAYN's discriminator, and method B's psi and phi."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

ACTION_LIMIT = 1.0 - 1e-6


def orthogonal_init(module: nn.Module) -> None:
    if isinstance(module, nn.Linear):
        nn.init.orthogonal_(module.weight)
        nn.init.zeros_(module.bias)


class Actor(nn.Module):
    """(obs ‖ z) -> hidden -> LayerNorm -> tanh -> hidden -> ReLU -> action -> tanh: the mean action."""

    def __init__(self, obs_dim: int, skill_dim: int, action_dim: int, hidden: int):
        super().__init__()
        self.trunk = nn.Sequential(nn.Linear(obs_dim + skill_dim, hidden), nn.LayerNorm(hidden), nn.Tanh())
        self.policy = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, action_dim))
        self.apply(orthogonal_init)

    def forward(self, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.policy(self.trunk(torch.cat([obs, z], -1))))


class TwinQHeads(nn.Module):
    """Two Q heads hidden -> hidden -> ReLU -> 1 on the same input, computed as two matmuls, not four.

    Head i is  q_i(h) = out_weight[i] · relu(W_i h + b_i) + out_bias[i]  with W_i, b_i its block
    of `hidden` (rows i·hidden .. (i+1)·hidden). The hidden layers are one Linear(hidden, 2·hidden):
    one wide matmul instead of two (fewer operations, and closer to the matmul peak under bf16);
    the output layers one matmul with a block-diagonal (2, 2·hidden) weight, so that the backward
    pass needs no slicing. Initialised as two separate heads would be: each block orthogonal.
    """

    def __init__(self, hidden: int):
        super().__init__()
        self.hidden = nn.Linear(hidden, 2 * hidden)
        self.out_weight = nn.Parameter(torch.empty(2, hidden))
        self.out_bias = nn.Parameter(torch.zeros(2))
        with torch.no_grad():
            for head in range(2):
                nn.init.orthogonal_(self.hidden.weight[head * hidden : (head + 1) * hidden])
                nn.init.orthogonal_(self.out_weight[head : head + 1])
            nn.init.zeros_(self.hidden.bias)

    def forward(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = torch.block_diag(self.out_weight[:1], self.out_weight[1:])  # (2, 2·hidden)
        q = F.linear(F.relu(self.hidden(h)), out, self.out_bias)  # (B, 2)
        return q[:, :1], q[:, 1:]


class Critic(nn.Module):
    """Twin Q: a shared trunk (obs ‖ z ‖ a) -> hidden -> LayerNorm -> tanh, two heads hidden -> ReLU -> 1."""

    def __init__(self, obs_dim: int, skill_dim: int, action_dim: int, hidden: int):
        super().__init__()
        self.trunk = nn.Sequential(nn.Linear(obs_dim + skill_dim + action_dim, hidden), nn.LayerNorm(hidden), nn.Tanh())
        self.trunk.apply(orthogonal_init)
        self.heads = TwinQHeads(hidden)

    def forward(self, obs, z, action):
        return self.heads(self.trunk(torch.cat([obs, z, action], -1)))


class Discriminator(nn.Module):
    """DIAYN's q(z | s): obs -> hidden -> ReLU -> hidden -> ReLU -> skill logits."""

    def __init__(self, obs_dim: int, skill_dim: int, hidden: int):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(obs_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, skill_dim)
        )
        self.apply(orthogonal_init)

    def forward(self, obs):
        return self.net(obs)


def clipped_noise_action(mean: torch.Tensor, std: float, clip: float | None) -> torch.Tensor:
    """mean + N(0, std) noise (clipped to ±clip when given), clamped inside the action box.

    The gradient flows through `mean` (as URLB's truncated normal does).
    """
    noise = torch.randn_like(mean) * std
    if clip is not None:
        noise = noise.clamp(-clip, clip)
    return (mean + noise).clamp(-ACTION_LIMIT, ACTION_LIMIT)


def sphere_normalise(x: torch.Tensor) -> torch.Tensor:
    """Rows scaled to the sphere of radius sqrt(d), where the skill schedule draws z (zero rows stay zero)."""
    return x * (math.sqrt(x.shape[-1]) / x.norm(dim=-1, keepdim=True).clamp_min(1e-12))


class ForwardNet(nn.Module):
    """psi(s, a, z) ∈ R^{heads×d}: (obs ‖ a ‖ z) -> hidden -> LayerNorm -> tanh -> hidden -> ReLU -> heads·d."""

    def __init__(self, obs_dim: int, action_dim: int, z_dim: int, hidden: int, heads: int):
        super().__init__()
        self.heads, self.z_dim = heads, z_dim
        self.net = nn.Sequential(
            nn.Linear(obs_dim + action_dim + z_dim, hidden),
            nn.LayerNorm(hidden),
            nn.Tanh(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, heads * z_dim),
        )
        self.apply(orthogonal_init)

    def forward(self, obs, action, z) -> torch.Tensor:
        out = self.net(torch.cat([obs, action, z], -1))
        return out.unflatten(-1, (self.heads, self.z_dim)).movedim(-2, 0)  # [heads, N, d]


class BackwardNet(nn.Module):
    """phi(s') ∈ R^d: obs -> hidden -> LayerNorm -> tanh -> hidden -> ReLU -> d (FB: scaled to radius sqrt(d))."""

    def __init__(self, obs_dim: int, z_dim: int, hidden: int, normalise: bool):
        super().__init__()
        self.normalise = normalise
        self.net = nn.Sequential(
            nn.Linear(obs_dim, hidden),
            nn.LayerNorm(hidden),
            nn.Tanh(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, z_dim),
        )
        self.apply(orthogonal_init)

    def forward(self, obs) -> torch.Tensor:
        out = self.net(obs)
        return sphere_normalise(out.float()) if self.normalise else out
