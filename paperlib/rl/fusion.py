"""Skill heads: what the actor and critic get as skill input z̃, from the state and the stored meta."""

from __future__ import annotations

import torch
from torch import nn

from paperlib.rl.networks import Discriminator


class SkillHead(nn.Module):
    """Maps (obs, meta) to the skill input z̃ of width `out_dim`.

    Gradient design (the same for every head): the actor loss reaches the head's parameters,
    the critic's TD loss does not (agents.DDPGAgent feeds the critic z̃ detached).
    """

    out_dim: int

    def forward(self, obs: torch.Tensor, meta: torch.Tensor) -> torch.Tensor:  # pragma: no cover
        raise NotImplementedError


class PassThrough(SkillHead):
    """z̃ = meta: the skill the run sampled (DIAYN's one-hot), or nothing at all (DDPG)."""

    def __init__(self, meta_dim: int):
        super().__init__()
        self.out_dim = meta_dim

    def forward(self, obs, meta):
        return meta


class UniformMix(SkillHead):
    """`same`: z̃ = (1/k)·1, fixed — every skill mixed with the same weight."""

    def __init__(self, skill_dim: int):
        super().__init__()
        self.out_dim = skill_dim
        self.register_buffer("z", torch.full((skill_dim,), 1.0 / skill_dim))

    def forward(self, obs, meta):
        return self.z.expand(obs.shape[0], -1)


class LearnedMix(SkillHead):
    """`simple`: z̃ = softmax(w), w trainable and state-agnostic, initialised uniform (w = 0)."""

    def __init__(self, skill_dim: int):
        super().__init__()
        self.out_dim = skill_dim
        self.w = nn.Parameter(torch.zeros(skill_dim))

    def forward(self, obs, meta):
        return torch.softmax(self.w, -1).expand(obs.shape[0], -1)


class Controller(SkillHead):
    """`scratch_ctrl` / `diayn_ctrl`: z̃ = softmax(g(s)), g shaped like DIAYN's discriminator.

    Sharing the discriminator's shape is what lets `diayn_ctrl` start from q(z|s).
    """

    def __init__(self, obs_dim: int, skill_dim: int, hidden: int):
        super().__init__()
        self.out_dim = skill_dim
        self.g = Discriminator(obs_dim, skill_dim, hidden)

    def forward(self, obs, meta):
        return torch.softmax(self.g(obs).float(), -1)
