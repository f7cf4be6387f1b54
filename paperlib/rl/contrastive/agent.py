"""Method B's agent (Algorithm 1): psi(s,a,z), phi(s') and pi(s,z) trained reward-free by NCE or FB."""

from __future__ import annotations

import math

import numpy as np
import torch

from paperlib.rl.agents import ActorAgent
from paperlib.rl.contrastive.objectives import OBJECTIVES, fb_measure_loss, log_inner_exp, nce_loss, ortho_loss
from paperlib.rl.hyperparameters import ContrastiveConfig
from paperlib.rl.networks import Actor, BackwardNet, ForwardNet, clipped_noise_action, sphere_normalise


class ContrastiveAgent(ActorAgent):
    """psi (forward), phi (backward) and a policy pi(s, z), trained reward-free by "nce" or "fb".

    Which z each loss sees (a design decision):
    - FB learns off-policy by bootstrapping with pi(s', z), so any z is valid for its measure loss:
      the batch's stored z (uniform on the sphere, the episode's) with a fraction
      `z_from_phi_fraction` replaced by B(s) of replay states, normalised (FB's trick), for both the
      measure loss and the actor.
    - NCE is Monte Carlo: its positive s_{t+k} was reached by the policy that collected the episode,
      pi_z with the STORED z, so psi's loss uses the stored z only (relabelling z there would teach
      psi the occupancy of the wrong policy). The relabelled z (normalised phi(s) - E_ρ[phi], the z
      that inference gives for a reward concentrated at s, centred as `infer_z` does) enter the
      actor loss, so that pi learns to act on the z that zero-shot inference produces.
    Actor: maximise psi(s, pi(s,z)+ε, z)ᵀz (eq. 3.6, Alg. 1 line 10; FB: the min over the twin F),
    with DDPG's clipped noise ε. NCE has no bootstrap and so no target networks; FB's targets
    F̄, B̄ follow by soft updates with τ after every update.
    """

    def __init__(self, obs_dim: int, action_dim: int, cfg: ContrastiveConfig, device: str = "cpu"):
        super().__init__()
        if cfg.objective not in OBJECTIVES:
            raise ValueError(f"unknown objective {cfg.objective!r}; valid objectives: {', '.join(OBJECTIVES)}")
        self.cfg, self.obs_dim, self.action_dim = cfg, obs_dim, action_dim
        self.objective, d, h = cfg.objective, cfg.z_dim, cfg.hidden_dim
        fb = self.objective == "fb"
        self.forward_net = ForwardNet(obs_dim, action_dim, d, h, heads=2 if fb else 1)
        self.backward_net = BackwardNet(obs_dim, d, h, normalise=fb)
        self.actor = Actor(obs_dim, d, action_dim, h)
        if fb:
            self.forward_target = ForwardNet(obs_dim, action_dim, d, h, heads=2)
            self.backward_target = BackwardNet(obs_dim, d, h, normalise=True)
            self.forward_target.load_state_dict(self.forward_net.state_dict())
            self.backward_target.load_state_dict(self.backward_net.state_dict())
            self.forward_target.requires_grad_(False)
            self.backward_target.requires_grad_(False)
        self.to(device)
        self.device = torch.device(device)
        self.build_optimisers()

    def build_optimisers(self) -> None:
        lr = self.cfg.lr
        self.rep_opt = torch.optim.Adam([*self.forward_net.parameters(), *self.backward_net.parameters()], lr=lr)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=lr)
        if self.objective == "fb":
            self._target_params = [*self.forward_target.parameters(), *self.backward_target.parameters()]
            self._online_params = [*self.forward_net.parameters(), *self.backward_net.parameters()]
        else:
            self._target_params, self._online_params = [], []

    # ---- the representations ------------------------------------------------------------------
    def log_psi(self, obs, action, z) -> torch.Tensor:
        """NCE: log psi [heads, N, d]; the -log d makes f = psiᵀphi start near 1 (= E_ρ[p/ρ])."""
        return self.forward_net(obs, action, z).float() - math.log(self.cfg.z_dim)

    def psi(self, obs, action, z) -> torch.Tensor:
        """The forward features of f = psiᵀphi, [heads, N, d] (NCE: exp(log psi) > 0; FB: F)."""
        if self.objective == "nce":
            return torch.exp(self.log_psi(obs, action, z))
        return self.forward_net(obs, action, z).float()

    def phi(self, obs) -> torch.Tensor:
        """The backward features [N, d] (NCE: exp(log phi) > 0; FB: B, of norm sqrt(d))."""
        out = self.backward_net(obs).float()
        return torch.exp(out) if self.objective == "nce" else out

    @torch.no_grad()
    def ratio(self, obs, action, z, next_obs) -> torch.Tensor:
        """f(s_i, a_i, z_i, s'_j) [N, M]: NCE's estimate of p/ρ; FB's M (= Σ_t γ^t P_{t+1} / ρ), head 0."""
        if self.objective == "nce":
            return torch.exp(log_inner_exp(self.log_psi(obs, action, z)[0], self.backward_net(obs=next_obs)))
        return self.psi(obs, action, z)[0] @ self.phi(next_obs).T

    # ---- zero-shot inference ------------------------------------------------------------------
    @torch.no_grad()
    def infer_z(
        self, next_obs, rewards, normalise: bool = True, center: bool | None = None, chunk: int = 4096
    ) -> np.ndarray:
        """z_r = mean_i phi(s'_i) r_i over samples s'_i ~ ρ (eqs. 3.7-3.10), then scaled to radius sqrt(d).

        - Unnormalised (normalise=False), z_r is LINEAR in the reward vector.
        - The rescaling multiplies psiᵀz_r by a positive constant, so argmax_a psi(s,a,z)ᵀz_r does not
          change; it puts z_r on the sphere where the actor and psi were trained (the schedule's z
          and the relabelled z all have norm sqrt(d)). A zero z_r stays zero.
        - center (default: True for NCE, False for FB as FB publishes): use r - mean(r). For any
          policy, Q_{r-c} = Q_r - c (NCE: ∫p = 1; FB: Q shifts by c/(1-γ)), so the greedy action is
          the same, and psiᵀz_{r-c} = psiᵀz_r - c·E_ρ[f] with E_ρ[f] = 1 at the NCE optimum. It matters
          for NCE because phi > 0 there: an uncentred z_r of a reward r >= 0 lies in the positive
          orthant, a sliver of the sphere the training z never visits; centred, it is spread like them.
        """
        if center is None:
            center = self.objective == "nce"
        obs = torch.as_tensor(np.asarray(next_obs), dtype=torch.float32, device=self.device)
        r = torch.as_tensor(np.asarray(rewards), dtype=torch.float64, device=self.device)
        if len(obs) != len(r) or len(r) == 0:
            raise ValueError(f"infer_z needs as many rewards as states (>0); got {len(r)} and {len(obs)}")
        if center:
            r = r - r.mean()
        z = torch.zeros(self.cfg.z_dim, dtype=torch.float64, device=self.device)
        for i in range(0, len(obs), chunk):
            z += (self.phi(obs[i : i + chunk]).double() * r[i : i + chunk, None]).sum(0)
        z = z / len(r)
        if normalise and z.norm() > 0:
            z = z * (math.sqrt(self.cfg.z_dim) / z.norm())
        return z.float().cpu().numpy()

    # ---- learning -----------------------------------------------------------------------------
    def learn(self, replay, rng) -> dict:
        """Sample the objective's batch plus ρ states from the replay buffer and update on it."""
        c = self.cfg
        if self.objective == "nce":
            batch = replay.sample_future(rng, c.batch_size, c.gamma)
            batch.pop("k")
        else:
            batch = replay.sample(rng, c.batch_size, 1, c.gamma)
        batch["rho_obs"] = replay.sample_states(rng, c.batch_size)["next_obs"]
        keep = ("obs", "action", "meta", "future_obs", "next_obs", "discount", "rho_obs")
        return self.update(
            {k: torch.from_numpy(v).to(self.device, non_blocking=True) for k, v in batch.items() if k in keep}
        )

    def update(self, batch: dict) -> dict:
        """One step of the representation loss, the actor and (FB) the targets; 0-d metric tensors.

        batch: obs, action, meta, rho_obs (states of ρ) and, for NCE, future_obs (s_{t+k}); for FB
        next_obs and discount (one-step).
        """
        if self.objective == "nce":
            metrics, z_actor = self._update_nce(batch)
        else:
            metrics, z_actor = self._update_fb(batch)
        metrics.update(self.update_actor(batch["obs"], z_actor))
        self.soft_update_target()
        return metrics

    def _relabel(self, z: torch.Tensor, phi_rho: torch.Tensor) -> torch.Tensor:
        """z with a fraction `z_from_phi_fraction` of rows replaced by the (normalised) phi of ρ states."""
        mask = torch.rand(len(z), 1, device=z.device) < self.cfg.z_from_phi_fraction
        return torch.where(mask, sphere_normalise(phi_rho), z)

    def _update_nce(self, batch):
        obs, action, z = batch["obs"], batch["action"], batch["meta"]
        with self.autocast():
            u = self.forward_net(obs, action, z)[0]  # log psi before the -log d
            v_pos = self.backward_net(batch["future_obs"])
            v_neg = self.backward_net(batch["rho_obs"])
        loss, metrics = nce_loss(u.float() - math.log(self.cfg.z_dim), v_pos, v_neg)
        self.rep_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.rep_opt.step()
        with torch.no_grad():
            phi = torch.exp(v_neg.detach().float())
            z_actor = self._relabel(z, phi - phi.mean(0))  # centred, as infer_z centres r
        return metrics, z_actor

    def _update_fb(self, batch):
        obs, action, next_obs, discount = batch["obs"], batch["action"], batch["next_obs"], batch["discount"]
        with torch.no_grad(), self.autocast():
            z = self._relabel(batch["meta"], self.backward_net(batch["rho_obs"]).float())
            next_action = clipped_noise_action(self.actor(next_obs, z).float(), self.cfg.stddev, self.cfg.stddev_clip)
            Ft = self.forward_target(next_obs, next_action, z).float()  # [2, N, d]
            Bt = self.backward_target(next_obs).float()
        with torch.no_grad():  # the N×N products in float32, outside autocast
            target_M = torch.einsum("hnd,md->hnm", Ft, Bt).min(0).values
        with self.autocast():
            Fo = self.forward_net(obs, action, z).float()
            Bo = self.backward_net(next_obs).float()
        M = torch.einsum("hnd,md->hnm", Fo, Bo)
        fb, metrics = fb_measure_loss(M, target_M, discount)
        orth = ortho_loss(Bo)
        loss = fb + self.cfg.ortho_coef * orth
        self.rep_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.rep_opt.step()
        metrics.update(
            fb_loss=fb.detach(),
            ortho_loss=orth.detach(),
            m_next=M.detach().diagonal(dim1=-2, dim2=-1).mean(),
            target_m=target_M.mean(),
        )
        return metrics, z

    def update_actor(self, obs, z) -> dict:
        """Maximise psi(s, pi(s,z)+ε, z)ᵀz (eq. 3.6); psi gets no weight gradient from this loss."""
        self.forward_net.requires_grad_(False)
        with self.autocast():
            action = clipped_noise_action(self.actor(obs, z).float(), self.cfg.stddev, self.cfg.stddev_clip)
            q = (self.psi(obs, action, z) * z.float()).sum(-1)  # [heads, N]
        q = q.min(0).values if self.objective == "fb" else q[0]
        actor_loss = -q.mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        self.forward_net.requires_grad_(True)
        return {"actor_loss": actor_loss.detach(), "q": q.detach().mean()}

    # ---- snapshots ----------------------------------------------------------------------------
    def networks_state(self) -> dict:
        return dict(
            forward=self.forward_net.state_dict(),
            backward=self.backward_net.state_dict(),
            actor=self.actor.state_dict(),
        )

    @classmethod
    def from_snapshot(cls, snap: dict, device: str = "cpu") -> ContrastiveAgent:
        agent = cls(snap["obs_dim"], snap["action_dim"], ContrastiveConfig(**snap["contrastive_config"]), device)
        agent.forward_net.load_state_dict(snap["forward"])
        agent.backward_net.load_state_dict(snap["backward"])
        agent.actor.load_state_dict(snap["actor"])
        return agent


def sample_rho(replay, rng: np.random.Generator, n: int) -> dict:
    """n uniform replay states (ρ) with their physics states, as tensors for a snapshot."""
    s = replay.sample_states(rng, n)
    return dict(next_obs=torch.from_numpy(s["next_obs"].copy()), physics=torch.from_numpy(s["physics"].copy()))
