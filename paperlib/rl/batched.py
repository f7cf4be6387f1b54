"""N independent DDPG (+ DIAYN) agents as one: networks with a leading member axis, updated and acting in one call each."""

from __future__ import annotations

import copy
import functools
import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from paperlib.rl.agents import DDPGAgent
from paperlib.rl.fusion import LearnedMix, UniformMix
from paperlib.rl.networks import ACTION_LIMIT, TwinQHeads

# Shapes: every tensor of a batched agent has the member axis first. A batch is (N, B, ...), a network's
# input (N, B, features) and its output (N, B, out); member k's slice is what member k's single agent computes.
# Members never mix: each member's loss is its own mean over its batch, and the update minimises their sum,
# whose gradient with respect to member k's weights is the gradient of member k's loss alone.


class MemberLinear(nn.Module):
    """N nn.Linear layers of one shape, applied to (N, B, in) in one baddbmm."""

    def __init__(self, layers: list[nn.Linear]):
        super().__init__()
        self.weight = nn.Parameter(torch.stack([layer.weight.detach() for layer in layers]).clone())  # (N, out, in)
        self.bias = nn.Parameter(torch.stack([layer.bias.detach() for layer in layers]).unsqueeze(1).clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight.transpose(1, 2))

    def member_state(self, k: int) -> dict:
        return {"weight": self.weight[k], "bias": self.bias[k, 0]}


class MemberLayerNorm(nn.Module):
    """N nn.LayerNorm layers: the normalisation over features, then each member's own scale and shift."""

    def __init__(self, layers: list[nn.LayerNorm]):
        super().__init__()
        self.normalized_shape, self.eps = layers[0].normalized_shape, layers[0].eps
        self.weight = nn.Parameter(torch.stack([layer.weight.detach() for layer in layers]).unsqueeze(1).clone())
        self.bias = nn.Parameter(torch.stack([layer.bias.detach() for layer in layers]).unsqueeze(1).clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.addcmul(self.bias, F.layer_norm(x, self.normalized_shape, eps=self.eps), self.weight)

    def member_state(self, k: int) -> dict:
        return {"weight": self.weight[k, 0], "bias": self.bias[k, 0]}


class MemberTwinQHeads(nn.Module):
    """N `TwinQHeads`: the wide hidden layer batched, the block-diagonal output layer built per member."""

    def __init__(self, heads: list[TwinQHeads]):
        super().__init__()
        self.hidden = MemberLinear([h.hidden for h in heads])
        self.out_weight = nn.Parameter(torch.stack([h.out_weight.detach() for h in heads]).clone())  # (N, 2, H)
        self.out_bias = nn.Parameter(torch.stack([h.out_bias.detach() for h in heads]).unsqueeze(1).clone())

    def forward(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        zeros = torch.zeros_like(self.out_weight[:, :1])
        out = torch.cat(  # (N, 2, 2H): row 0 reads the first head's block, row 1 the second's
            [torch.cat([self.out_weight[:, :1], zeros], -1), torch.cat([zeros, self.out_weight[:, 1:]], -1)], 1
        )
        q = torch.baddbmm(self.out_bias, F.relu(self.hidden(h)), out.transpose(1, 2))  # (N, B, 2)
        return q[..., :1], q[..., 1:]

    def member_state(self, k: int) -> dict:
        return {
            **{f"hidden.{key}": v for key, v in self.hidden.member_state(k).items()},
            "out_weight": self.out_weight[k],
            "out_bias": self.out_bias[k, 0],
        }


class MemberUniformMix(nn.Module):
    """N `same` heads: z̃ = (1/k)·1 for every member and row."""

    def __init__(self, heads: list[UniformMix]):
        super().__init__()
        self.out_dim = heads[0].out_dim
        self.register_buffer("z", torch.stack([h.z for h in heads]).unsqueeze(1).clone())  # (N, 1, K)

    def forward(self, obs, meta):
        return self.z.expand(-1, obs.shape[1], -1)

    def member_state(self, k: int) -> dict:
        return {"z": self.z[k, 0]}


class MemberLearnedMix(nn.Module):
    """N `simple` heads: member k's z̃ = softmax(w_k) on each of its rows."""

    def __init__(self, heads: list[LearnedMix]):
        super().__init__()
        self.out_dim = heads[0].out_dim
        self.w = nn.Parameter(torch.stack([h.w.detach() for h in heads]).unsqueeze(1).clone())  # (N, 1, K)

    def forward(self, obs, meta):
        return torch.softmax(self.w, -1).expand(-1, obs.shape[1], -1)

    def member_state(self, k: int) -> dict:
        return {"w": self.w[k, 0]}


# The layers whose parameters a member version stacks. Any other module (Sequential, Actor, Critic,
# Discriminator, Controller, PassThrough, activations) is kept as it is with its children stacked: its
# forward is shape-agnostic over leading axes (torch.cat on the last axis, elementwise functions).
MEMBER_VERSIONS: dict[type, type] = {
    nn.Linear: MemberLinear,
    nn.LayerNorm: MemberLayerNorm,
    TwinQHeads: MemberTwinQHeads,
    UniformMix: MemberUniformMix,
    LearnedMix: MemberLearnedMix,
}


def stack_members(modules: list[nn.Module]) -> nn.Module:
    """One module computing all of `modules` (same class and shapes) over a leading member axis."""
    kinds = {type(m) for m in modules}
    if len(kinds) != 1:
        raise TypeError(f"members must be modules of one class, got {sorted(k.__name__ for k in kinds)}")
    first = modules[0]
    if type(first) in MEMBER_VERSIONS:
        return MEMBER_VERSIONS[type(first)](modules)
    if any(True for _ in first.named_parameters(recurse=False)) or any(
        True for _ in first.named_buffers(recurse=False)
    ):
        raise TypeError(
            f"{type(first).__name__} holds parameters of its own and has no member version; "
            f"modules with one: {', '.join(k.__name__ for k in MEMBER_VERSIONS)}"
        )
    batched = copy.copy(first)  # the module's other attributes, shared; its own dicts of children and tensors new
    batched._parameters, batched._buffers, batched._modules = {}, {}, {}
    for name, _ in first.named_children():
        batched._modules[name] = stack_members([m.get_submodule(name) for m in modules])
    return batched


def member_state_dict(module: nn.Module, k: int) -> dict:
    """Member k's weights as the state dict of the single module it was stacked from (keys and shapes)."""
    if hasattr(module, "member_state"):
        return {key: v.detach().clone() for key, v in module.member_state(k).items()}
    out = {}
    for name, child in module.named_children():
        out.update({f"{name}.{key}": v for key, v in member_state_dict(child, k).items()})
    return out


NETWORKS = ("head", "actor", "critic", "critic_target", "discriminator")  # a DDPGAgent's, by attribute
OPTIMISERS = ("actor_opt", "critic_opt", "disc_opt")


def stack_optimiser_state(batched: torch.optim.Optimizer, singles: list[torch.optim.Optimizer]) -> None:
    """Give `batched` (over stacked parameters) the state of the members' optimisers, parameter by parameter in
    the same order; members with no state yet (a fresh start) leave it empty."""
    states = [o.state_dict()["state"] for o in singles]
    if not any(states):
        return
    if not all(len(s) == len(states[0]) for s in states):
        raise ValueError("the members' optimisers hold state for different parameters: they were not made alike")
    for i, param in enumerate(p for group in batched.param_groups for p in group["params"]):
        state = {}
        for key, value in states[0][i].items():
            values = [s[i][key] for s in states]
            if torch.is_tensor(value) and value.shape == ():  # Adam's step count: the members' must agree
                if any(not torch.equal(v, value) for v in values):
                    raise ValueError(f"the members' optimisers are at different steps ({key}): they cannot move as one")
                state[key] = value.clone()
            else:
                state[key] = torch.stack(values).reshape(param.shape).clone()
        batched.state[param] = state


def member_optimiser_state(batched: torch.optim.Optimizer, single: torch.optim.Optimizer, k: int) -> dict:
    """Member k's slice of `batched`'s state, as the state dict of `single`, its single agent's optimiser."""
    params = [p for group in single.param_groups for p in group["params"]]
    state = {}
    for i, param in enumerate(p for group in batched.param_groups for p in group["params"]):
        if param in batched.state:
            state[i] = {
                key: value.clone() if value.shape == () else value[k].reshape(params[i].shape).clone()
                for key, value in batched.state[param].items()
            }
    return {"state": state, "param_groups": single.state_dict()["param_groups"]}


class BatchedDDPGAgent(nn.Module):
    """N `DDPGAgent`s of one config, method and shape trained as one: each member keeps its own weights, Adam
    state, target network and noise generator, so that member k behaves as a single run of its seed would.

    Built from the single agents themselves (`members`), each made as its single run makes it, so that each
    starts from the weights its single run starts from; `generators[k]` is the torch generator member k draws
    its exploration and target noise from, in the order a single run draws them from the global one.
    """

    def __init__(self, members: list[DDPGAgent], generators: list[torch.Generator]):
        super().__init__()
        if not members or len(generators) != len(members):
            raise ValueError(f"a batched agent needs one generator per member: {len(members)} members, "
                             f"{len(generators)} generators")  # fmt: skip
        cfg = members[0].cfg
        if any(m.cfg != cfg for m in members):
            raise ValueError("the members of a batched agent share one AgentConfig")
        if cfg.precision != "fp32" or cfg.compile:
            raise ValueError(
                f"a batched agent computes in plain fp32 (precision={cfg.precision!r}, compile={cfg.compile}); "
                "run these settings as single runs"
            )
        self.cfg, self.member_count, self.generators = cfg, len(members), generators
        self.obs_dim, self.action_dim, self.meta_dim = members[0].obs_dim, members[0].action_dim, members[0].meta_dim
        self.device = members[0].device
        self.head = stack_members([m.head for m in members])
        self.actor = stack_members([m.actor for m in members])
        self.critic = stack_members([m.critic for m in members])
        self.critic_target = stack_members([m.critic_target for m in members])
        self.critic_target.requires_grad_(False)
        diayn = members[0].discriminator is not None
        self.discriminator = stack_members([m.discriminator for m in members]) if diayn else None
        adam = functools.partial(torch.optim.Adam, lr=cfg.lr, fused=cfg.fused_adam)
        # Adam is elementwise: over stacked tensors it is each member's own Adam (their step counts move together)
        self.actor_opt = adam([*self.actor.parameters(), *self.head.parameters()])
        self.critic_opt = adam(self.critic.parameters())
        self.disc_opt = adam(self.discriminator.parameters()) if diayn else None
        self._target_params = list(self.critic_target.parameters())
        self._online_params = list(self.critic.parameters())
        for name in OPTIMISERS:
            if getattr(self, name) is not None:
                stack_optimiser_state(getattr(self, name), [getattr(m, name) for m in members])

    # ---- the members, one at a time ------------------------------------------------------------
    def write_member(self, k: int, agent: DDPGAgent) -> DDPGAgent:
        """Member k into `agent`, a single agent of the same shape: its weights and its Adam state, so that
        `agent` is where member k's single run would be (its checkpoints and snapshots are written from it)."""
        for name in NETWORKS:
            batched = getattr(self, name)
            if batched is not None:
                getattr(agent, name).load_state_dict(member_state_dict(batched, k))
        for name in OPTIMISERS:
            if getattr(self, name) is not None:
                getattr(agent, name).load_state_dict(
                    member_optimiser_state(getattr(self, name), getattr(agent, name), k)
                )
        return agent

    def noise(self, shape: tuple[int, ...], std: float, clip: float | None) -> torch.Tensor:
        """(N, *shape) Gaussian noise of scale std, member k's slice drawn from generator k (then clipped)."""
        eps = torch.stack([torch.randn(shape, generator=g, device=self.device) for g in self.generators])
        eps = eps * std
        return eps.clamp(-clip, clip) if clip is not None else eps

    def noisy(self, mean: torch.Tensor, clip: float | None) -> torch.Tensor:
        """The members' means plus their own clipped noise, clamped inside the action box (networks.clipped_noise_action)."""
        return (mean + self.noise(tuple(mean.shape[1:]), self.cfg.stddev, clip)).clamp(-ACTION_LIMIT, ACTION_LIMIT)

    # ---- acting --------------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: np.ndarray, meta: np.ndarray, explore: bool) -> np.ndarray:
        """Actions (N, action_dim) for the members' observations (N, obs_dim) and metas (N, meta_dim)."""
        obs_t = torch.as_tensor(np.asarray(obs, np.float32), device=self.device).unsqueeze(1)
        meta_t = torch.as_tensor(np.asarray(meta, np.float32), device=self.device).reshape(self.member_count, 1, -1)
        mean = self.actor(obs_t, self.head(obs_t, meta_t))
        action = self.noisy(mean, None) if explore else mean
        return action[:, 0].cpu().numpy()

    # ---- learning -----------------------------------------------------------------------------
    def learn(self, replays, rngs) -> dict:
        """Each member samples its batch from its own replay buffer with its own generator; one update on all."""
        c = self.cfg
        batches = [r.sample_tensors(g, c.batch_size, c.nstep, c.gamma, self.device) for r, g in zip(replays, rngs)]
        return self.update({key: torch.stack([b[key] for b in batches]) for key in batches[0]})

    def update(self, batch: dict) -> dict:
        """One gradient step of every learner of every member on a stacked batch; metrics are (N,) tensors."""
        obs, action, next_obs = batch["obs"], batch["action"], batch["next_obs"]
        reward, discount = batch["reward"].unsqueeze(-1), batch["discount"].unsqueeze(-1)
        meta, next_meta = batch["meta"], batch["next_meta"]
        metrics = {}
        if self.discriminator is not None:
            # URLB's DIAYN: q(z_t | s_{t+n}); its reward replaces the task's in the n-step return
            logits = self.discriminator(next_obs)
            per_member = F.cross_entropy(logits.transpose(1, 2), meta.argmax(-1), reduction="none").mean(1)
            self.disc_opt.zero_grad(set_to_none=True)
            per_member.sum().backward()
            self.disc_opt.step()
            with torch.no_grad():
                log_q = (F.log_softmax(logits, -1) * meta).sum(-1, keepdim=True)
                reward = log_q + math.log(self.cfg.skill_dim)
                metrics["disc_loss"] = per_member.detach()
                metrics["disc_acc"] = (logits.argmax(-1) == meta.argmax(-1)).float().mean(1)
                metrics["intrinsic_reward"] = reward.mean((1, 2))
        metrics.update(self._update_critic(obs, action, reward, discount, next_obs, meta, next_meta))
        metrics.update(self._update_actor(obs, meta))
        with torch.no_grad():
            torch._foreach_lerp_(self._target_params, self._online_params, self.cfg.tau)
        return metrics

    def _update_critic(self, obs, action, reward, discount, next_obs, meta, next_meta) -> dict:
        with torch.no_grad():
            z_next = self.head(next_obs, next_meta)
            next_action = self.noisy(self.actor(next_obs, z_next), self.cfg.stddev_clip)
            tq1, tq2 = self.critic_target(next_obs, z_next, next_action)
            target = reward + discount * torch.min(tq1, tq2)
        q1, q2 = self.critic(obs, self.head(obs, meta).detach(), action)
        per_member = ((q1 - target) ** 2).mean((1, 2)) + ((q2 - target) ** 2).mean((1, 2))
        self.critic_opt.zero_grad(set_to_none=True)
        per_member.sum().backward()
        self.critic_opt.step()
        return {"critic_loss": per_member.detach(), "q": q1.detach().mean((1, 2)), "target_q": target.mean((1, 2))}

    def _update_actor(self, obs, meta) -> dict:
        self.critic.requires_grad_(False)  # no weight gradients for the critic from this loss
        try:
            z = self.head(obs, meta)
            q1, q2 = self.critic(obs, z, self.noisy(self.actor(obs, z), self.cfg.stddev_clip))
            per_member = -torch.min(q1, q2).mean((1, 2))
            self.actor_opt.zero_grad(set_to_none=True)
            per_member.sum().backward()
            self.actor_opt.step()
        finally:
            self.critic.requires_grad_(True)
        return {"actor_loss": per_member.detach()}


def member_metrics(metrics: dict, k: int) -> dict:
    """Member k's metrics out of a batched update's (N,) tensors, as a single agent's 0-d ones."""
    return {key: v[k] for key, v in metrics.items()}
