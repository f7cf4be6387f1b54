"""DDPG (URLB's state-based variant) with a generic skill input, and DIAYN's discriminator on top."""

from __future__ import annotations

import contextlib
import functools
import math
import os

import torch
import torch.nn.functional as F
from torch import nn

from paperlib.rl.cuda_graph import GraphedStep
from paperlib.rl.fusion import PassThrough, SkillHead
from paperlib.rl.hyperparameters import AgentConfig
from paperlib.rl.networks import ACTION_LIMIT, Actor, Critic, Discriminator, TwinQHeads, clipped_noise_action  # noqa: F401


def resolve_device() -> str:
    """cuda when there is one, else cpu; PAPERLIB_DEVICE overrides."""
    return os.environ.get("PAPERLIB_DEVICE") or ("cuda" if torch.cuda.is_available() else "cpu")


class ActorAgent(nn.Module):
    """What every agent here shares: acting with its actor on (obs, skill input), bf16 autocast of the
    forward passes when its config asks for it, and soft updates of its target networks.

    Subclasses set `cfg` (precision, stddev, tau), `device`, `actor`, and `_target_params` /
    `_online_params` (empty lists: no targets).
    """

    def skill_input(self, obs: torch.Tensor, meta: torch.Tensor) -> torch.Tensor:
        """What the actor sees beside the observation; the meta itself unless a skill head says otherwise."""
        return meta

    def autocast(self):
        """bf16 autocast for the forward passes when the config asks for it, else nothing."""
        if self.cfg.precision == "bf16":
            # no cast cache: each weight is used once per loss, and a CUDA graph cannot hold the cache
            return torch.autocast(self.device.type, dtype=torch.bfloat16, cache_enabled=False)
        return contextlib.nullcontext()

    @torch.no_grad()
    def act(self, obs, meta, explore: bool):
        obs_t = torch.as_tensor(obs, device=self.device).unsqueeze(0)
        meta_t = torch.as_tensor(meta, device=self.device).unsqueeze(0)
        # no autocast: at batch 1 the casts cost more than the matmuls save (3x slower measured)
        mean = self.actor(obs_t, self.skill_input(obs_t, meta_t))
        action = clipped_noise_action(mean, self.cfg.stddev, None) if explore else mean
        return action[0].cpu().numpy()

    @torch.no_grad()
    def soft_update_target(self) -> None:
        # one fused call over all parameters instead of a Python loop per tensor
        if self._target_params:
            torch._foreach_lerp_(self._target_params, self._online_params, self.cfg.tau)


class DDPGAgent(ActorAgent):
    """DDPG whose actor and critic take a skill input z̃ produced by a `SkillHead` from (obs, meta).

    The replay buffer stores `meta` (whatever the run fed as skill: a one-hot, or nothing); the
    head turns it into z̃. For plain DDPG and the sequential DIAYN methods the head passes meta
    through; the fusion heads of Table 3.1 replace it (see fusion.py). With `diayn=True` the agent
    also owns DIAYN's discriminator and learns from the intrinsic reward instead of the task's.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        cfg: AgentConfig,
        meta_dim: int,
        head: SkillHead | None = None,
        diayn: bool = False,
        device: str = "cpu",
    ):
        super().__init__()
        self.cfg, self.obs_dim, self.action_dim, self.meta_dim = cfg, obs_dim, action_dim, meta_dim
        self.head = head if head is not None else PassThrough(meta_dim)
        z_dim = self.head.out_dim
        self.actor = Actor(obs_dim, z_dim, action_dim, cfg.hidden_dim)
        self.critic = Critic(obs_dim, z_dim, action_dim, cfg.hidden_dim)
        self.critic_target = Critic(obs_dim, z_dim, action_dim, cfg.hidden_dim)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.requires_grad_(False)
        self.discriminator = Discriminator(obs_dim, cfg.skill_dim, cfg.hidden_dim) if diayn else None
        self.to(device)
        self.device = torch.device(device)
        self.build_optimisers()
        if cfg.compile:
            # each loss graph, forward and backward, compiled once per input shape
            self._disc_loss = torch.compile(self._disc_loss, dynamic=False)
            self._critic_loss = torch.compile(self._critic_loss, dynamic=False)
            self._actor_loss = torch.compile(self._actor_loss, dynamic=False)

    def build_optimisers(self) -> None:
        """(Re)create the optimisers; call after loading pretrained weights or swapping the head."""
        # fused: one kernel for all of an optimiser's tensors instead of a loop over them (same arithmetic);
        # capturable: its step count on the device, so that a CUDA graph can replay the step
        graphed = self.cfg.cuda_graph and self.device.type == "cuda"
        adam = functools.partial(torch.optim.Adam, lr=self.cfg.lr, fused=self.cfg.fused_adam, capturable=graphed)
        self.actor_opt = adam([*self.actor.parameters(), *self.head.parameters()])
        self.critic_opt = adam(self.critic.parameters())
        self.disc_opt = adam(self.discriminator.parameters()) if self.discriminator else None
        self._target_params = list(self.critic_target.parameters())
        self._online_params = list(self.critic.parameters())
        # a captured graph holds the old optimisers' state: capture anew
        self._graphed_update = GraphedStep(self._update) if graphed else None

    def skill_input(self, obs, meta):
        return self.head(obs, meta)

    # ---- learning -----------------------------------------------------------------------------
    @torch.no_grad()
    def intrinsic_reward(self, next_obs: torch.Tensor, skill: torch.Tensor) -> torch.Tensor:
        """DIAYN: log q(z | s') - log p(z), with p(z) uniform over the skills."""
        return self._intrinsic_from_logits(self.discriminator(next_obs).float(), skill)

    def _intrinsic_from_logits(self, logits: torch.Tensor, skill: torch.Tensor) -> torch.Tensor:
        log_q = (F.log_softmax(logits, -1) * skill).sum(-1, keepdim=True)
        return log_q + math.log(self.cfg.skill_dim)

    def learn(self, replay, rng) -> dict:
        """Sample an n-step batch from the replay buffer and update on it (what the training loop calls)."""
        c = self.cfg
        return self.update(replay.sample_tensors(rng, c.batch_size, c.nstep, c.gamma, self.device))

    def update(self, batch: dict) -> dict:
        """One gradient step of every learner on a batch of tensors; returns 0-d metric tensors.

        Metrics stay tensors so that a GPU run does not synchronise at every update.
        """
        if self._graphed_update is not None:
            return self._graphed_update(batch)
        return self._update(batch)

    def _update(self, batch: dict) -> dict:
        obs, action, next_obs = batch["obs"], batch["action"], batch["next_obs"]
        reward = batch["reward"].unsqueeze(-1)
        discount = batch["discount"].unsqueeze(-1)
        meta, next_meta = batch["meta"], batch["next_meta"]
        metrics = {}

        if self.discriminator is not None:
            disc_loss, logits = self._disc_loss(next_obs, meta)
            self.disc_opt.zero_grad(set_to_none=True)
            disc_loss.backward()
            self.disc_opt.step()
            with torch.no_grad():
                reward = self._intrinsic_from_logits(logits.detach(), meta)
                metrics["disc_loss"] = disc_loss.detach()
                metrics["disc_acc"] = (logits.argmax(-1) == meta.argmax(-1)).float().mean()
                metrics["intrinsic_reward"] = reward.mean()

        metrics.update(self.update_critic(obs, action, reward, discount, next_obs, meta, next_meta))
        metrics.update(self.update_actor(obs, meta))
        self.soft_update_target()
        return metrics

    # The three losses are pure functions of the batch (no optimiser inside), so that cfg.compile can
    # hand each one, forward and backward, to torch.compile.
    def _disc_loss(self, next_obs, meta):
        # Following URLB: the discriminator learns q(z_t | s_{t+n}) on the n-step next state, and
        # the intrinsic reward at that state replaces the task reward of the n-step return.
        with self.autocast():
            logits = self.discriminator(next_obs).float()
        return F.cross_entropy(logits, meta.argmax(-1)), logits

    def _critic_loss(self, obs, action, reward, discount, next_obs, meta, next_meta):
        # The critic sees z̃ detached: z̃ is an input the policy chooses, not something the TD loss
        # should reshape (that would let the head chase easy-to-fit values instead of better actions).
        with torch.no_grad(), self.autocast():
            z_next = self.head(next_obs, next_meta)
            # target action from the current actor plus clipped noise (no target actor, as URLB)
            next_action = clipped_noise_action(
                self.actor(next_obs, z_next).float(), self.cfg.stddev, self.cfg.stddev_clip
            )
            tq1, tq2 = self.critic_target(next_obs, z_next, next_action)
            target = reward + discount * torch.min(tq1, tq2).float()
        with self.autocast():
            z = self.head(obs, meta).detach()
            q1, q2 = self.critic(obs, z, action)
        loss = F.mse_loss(q1.float(), target) + F.mse_loss(q2.float(), target)
        return loss, q1.detach().float().mean(), target.mean()

    def _actor_loss(self, obs, meta):
        # The actor loss reaches the actor and the skill head: z̃ is part of the policy, so the
        # head (w of `simple`, g of the controllers) moves z̃ toward mixes the critic values more.
        with self.autocast():
            z = self.head(obs, meta)
            action = clipped_noise_action(self.actor(obs, z).float(), self.cfg.stddev, self.cfg.stddev_clip)
            q1, q2 = self.critic(obs, z, action)
        return -torch.min(q1, q2).float().mean()

    def update_critic(self, obs, action, reward, discount, next_obs, meta, next_meta) -> dict:
        critic_loss, q, target_q = self._critic_loss(obs, action, reward, discount, next_obs, meta, next_meta)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        return {"critic_loss": critic_loss.detach(), "q": q, "target_q": target_q}

    def update_actor(self, obs, meta) -> dict:
        self.critic.requires_grad_(False)  # no weight gradients for the critic from this loss
        try:
            actor_loss = self._actor_loss(obs, meta)
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()
        finally:
            self.critic.requires_grad_(True)
        return {"actor_loss": actor_loss.detach()}
