"""Method B (thesis Sec. 3.2, Algorithm 1): learn psi(s,a,z)ᵀphi(s') reward-free, then act zero-shot with z_r = E_ρ[phi r]."""
from __future__ import annotations

import contextlib
import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd
import torch
import torch.nn.functional as F
from torch import nn

from . import envs
from .agents import Actor, clipped_noise_action, orthogonal_init
from .checkpoint import check_writable
from .config import ContrastiveConfig, Profile, get_profile
from .results import atomic_write, write_table
from .training import Run, SkillSchedule, _seed_everything, _write_outputs, evaluate, resolve_device, train

OBJECTIVES: tuple[str, ...] = ("nce", "fb")

# ------------------------------------------------------------------------------------------------
# The two objectives, as functions of features so that the tabular tests call exactly this code.
#
# NCE (thesis eq. 3.5).  f(s,a,z,s') = psi(s,a,z)ᵀphi(s') must be a positive ratio.
#   Parametrisation: POSITIVE FEATURES.  The networks output log-features u = log psi, v = log phi,
#   and f = Σ_k exp(u_k) exp(v_k) = psiᵀphi.  f > 0 for every input, f is still LINEAR in phi, so the
#   thesis's eqs. (3.7)-(3.10) hold as written: Q_r(s,a) = E_ρ[f r] = psiᵀ E_ρ[phi r] = psiᵀ z_r.
#   (The other obvious choice, f = exp(psiᵀphi) as in Contrastive RL, is positive too but breaks
#   this linearity: E_ρ[exp(psiᵀphi) r] is not psiᵀz_r, so zero-shot inference would be wrong.)
#   log f = logsumexp_k(u_k + v_k) is the logit of (3.5): σ(log f) = f/(1+f), so the loss per pair is
#   softplus(-log f⁺) + softplus(log f⁻), computed in log space (never forms a huge or zero f).
#
#   The constant.  Each row i has one positive s⁺_i ~ p(·|s_i,a_i,z_i) (s_{t+k}, k ~ Geom(1-γ), same
#   episode) and M negatives s⁻_j ~ ρ shared by all rows (uniform next-states of the replay buffer:
#   exactly the ρ over which zero-shot inference averages).  We average the positive terms over
#   the N rows and the negative terms over the N×M matrix SEPARATELY:
#       L = mean_i softplus(-ℓ_ii⁺) + mean_ij softplus(ℓ_ij⁻).
#   For fixed (s,a,z) the expected loss is Σ_s' [p(s') softplus(-ℓ(s')) + ρ(s') softplus(ℓ(s'))];
#   its derivative in ℓ(s') is -p σ(-ℓ) + ρ σ(ℓ) = 0  =>  e^ℓ = p/ρ.  So f* = p/ρ exactly, with no
#   constant, whatever M.  (Had we taken the mean of the binary cross-entropy over a B×B matrix
#   whose diagonal holds the positives, as Contrastive RL does, each positive would face B-1
#   negatives of equal weight: -p σ(-ℓ) + (B-1) ρ σ(ℓ) = 0 gives f* = p / ((B-1) ρ), i.e. the
#   logit log(p/ρ) - log(B-1); and ρ there would be the marginal of the future states, not of the
#   buffer's states.)  At the optimum E_ρ[f] = E_ρ[p/ρ] = 1: the metric `f_rho_mean` tracks it.
#
# FB (Touati & Ollivier; the diagonal/off-diagonal form of their code).  M = F(s,a,z)ᵀB(s'):
#       L = ½ mean_{i≠j} (M_ij - γ_i M̄_ij)² - mean_i M_ii,   M̄_ij = F̄(s'_i, π(s'_i,z_i)+ε, z_i)ᵀ B̄(s'_j),
#   s'_i the batch's one-step next states, γ_i = γ·(env discount), F twin heads, M̄ the min over the
#   target twins.  Off-diagonal columns are next-states of other rows, i.e. samples of ρ = the
#   marginal of next states.  Setting the gradient in M(s,a,·) to zero gives
#   M(s,a,s') = P(s'|s,a)/ρ(s') + γ E[M̄(s', π(s'), s')], whose fixed point is
#       M(s,a,s') ρ(s') = Σ_{t≥0} γ^t P(s_{t+1}=s' | s,a) = p^π(s'|s,a) / (1-γ):
#   FB's target is the successor measure WITHOUT the (1-γ) factor of the thesis's eq. (3.3).
#   Orthonormality penalty (FB's): E_{s≠s'~ρ}[(B(s)ᵀB(s'))²] - 2 E_ρ[B(s)ᵀB(s)]
#   = ‖E_ρ[B Bᵀ] - I‖²_F - d (up to the diagonal's share of the first term), minimal at E_ρ[B Bᵀ] = I.
# ------------------------------------------------------------------------------------------------


def _no_autocast(t: torch.Tensor):
    return torch.autocast(t.device.type, enabled=False)


def log_inner_exp(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """log(exp(a) @ exp(b)ᵀ) for a [N, d], b [M, d]: the N×M matrix of log f, stable.

    The row maxima are taken out before the matmul (log f is invariant to that shift, so the
    detached maxima cost no gradient); the inner product of the shifted features is in (0, d],
    and is clamped at the smallest normal float only where it underflows.
    """
    with _no_autocast(a):
        a, b = a.float(), b.float()
        ma = a.max(-1, keepdim=True).values.detach()
        mb = b.max(-1, keepdim=True).values.detach()
        inner = torch.exp(a - ma) @ torch.exp(b - mb).T
        return torch.log(inner.clamp_min(torch.finfo(inner.dtype).tiny)) + ma + mb.T


def nce_loss(log_psi: torch.Tensor, log_phi_pos: torch.Tensor, log_phi_neg: torch.Tensor):
    """Binary NCE (eq. 3.5) for f = psiᵀphi with psi = exp(log_psi), phi = exp(log_phi); see the notes above.

    log_psi [N, d]: rows (s_i, a_i, z_i); log_phi_pos [N, d]: their positives s⁺_i;
    log_phi_neg [M, d]: states of ρ, each a negative for every row. Returns (loss, metrics).
    The minimiser is f = p/ρ (no log(B-1) offset: positives and negatives are averaged apart).
    """
    with _no_autocast(log_psi):
        log_psi, log_phi_pos = log_psi.float(), log_phi_pos.float()
        logit_pos = torch.logsumexp(log_psi + log_phi_pos, -1)  # log f(s_i, a_i, z_i, s⁺_i)
        logit_neg = log_inner_exp(log_psi, log_phi_neg)  # log f(s_i, a_i, z_i, s⁻_j)
        loss = F.softplus(-logit_pos).mean() + F.softplus(logit_neg).mean()
    with torch.no_grad():
        metrics = {"nce_loss": loss.detach(), "logit_pos": logit_pos.mean(), "logit_neg": logit_neg.mean(),
                   # E_ρ[f] -> 1 at the optimum (E_ρ[p/ρ] = 1): a calibration check
                   "f_rho_mean": torch.exp(logit_neg).mean(),
                   "nce_acc": (logit_pos > logit_neg.mean(-1)).float().mean()}
    return loss, metrics


def _offdiag_mean(x: torch.Tensor) -> torch.Tensor:
    """Mean of the off-diagonal entries of the last two (square) dims, without a boolean mask."""
    n = x.shape[-1]
    return (x.sum((-2, -1)) - x.diagonal(dim1=-2, dim2=-1).sum(-1)) / (n * (n - 1))


def fb_measure_loss(M: torch.Tensor, target_M: torch.Tensor, discount: torch.Tensor):
    """FB's measure loss, ½ mean_{i≠j}(M_ij - γ_i M̄_ij)² - mean_i M_ii, summed over the heads of M.

    M [H, N, N]: M[h, i, j] = F_h(s_i, a_i, z_i)ᵀ B(s'_j); target_M [N, N] (no gradient);
    discount [N]: γ times the environment's discount of row i. Fixed point: M ρ = Σ_t γ^t P_{t+1}.
    """
    with _no_autocast(M):
        M, target_M = M.float(), target_M.float()
        diff2 = (M - discount.float()[:, None] * target_M).pow(2)
        offdiag = 0.5 * _offdiag_mean(diff2).sum()
        diag = -M.diagonal(dim1=-2, dim2=-1).mean(-1).sum()
    return offdiag + diag, {"fb_offdiag": offdiag.detach(), "fb_diag": diag.detach()}


def ortho_loss(B: torch.Tensor) -> torch.Tensor:
    """FB's orthonormality penalty on B [N, d]: mean_{i≠j}(B_iᵀB_j)² - 2 mean_i B_iᵀB_i (min at E_ρ[BBᵀ] = I)."""
    with _no_autocast(B):
        B = B.float()
        cov = B @ B.T
        return _offdiag_mean(cov.pow(2)) - 2 * cov.diagonal().mean()


def sphere_normalise(x: torch.Tensor) -> torch.Tensor:
    """Rows scaled to the sphere of radius sqrt(d), where the skill schedule draws z (zero rows stay zero)."""
    return x * (math.sqrt(x.shape[-1]) / x.norm(dim=-1, keepdim=True).clamp_min(1e-12))


# ------------------------------------------------------------------------------------------------
# Networks


class ForwardNet(nn.Module):
    """psi(s, a, z) ∈ R^{heads×d}: (obs ‖ a ‖ z) -> hidden -> LayerNorm -> tanh -> hidden -> ReLU -> heads·d."""

    def __init__(self, obs_dim: int, action_dim: int, z_dim: int, hidden: int, heads: int):
        super().__init__()
        self.heads, self.z_dim = heads, z_dim
        self.net = nn.Sequential(
            nn.Linear(obs_dim + action_dim + z_dim, hidden), nn.LayerNorm(hidden), nn.Tanh(),
            nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, heads * z_dim))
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
            nn.Linear(obs_dim, hidden), nn.LayerNorm(hidden), nn.Tanh(),
            nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, z_dim))
        self.apply(orthogonal_init)

    def forward(self, obs) -> torch.Tensor:
        out = self.net(obs)
        return sphere_normalise(out.float()) if self.normalise else out


# ------------------------------------------------------------------------------------------------
# The agent


class ContrastiveAgent(nn.Module):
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

    def autocast(self):
        """bf16 autocast for the forward passes when the config asks for it (losses stay float32)."""
        if self.cfg.precision == "bf16":
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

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

    # ---- acting -------------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs, z, explore: bool) -> np.ndarray:
        obs_t = torch.as_tensor(obs, device=self.device).unsqueeze(0)
        z_t = torch.as_tensor(z, device=self.device).unsqueeze(0)
        with self.autocast():
            mean = self.actor(obs_t, z_t).float()
        action = clipped_noise_action(mean, self.cfg.stddev, None) if explore else mean
        return action[0].cpu().numpy()

    # ---- zero-shot inference ------------------------------------------------------------------
    @torch.no_grad()
    def infer_z(self, next_obs, rewards, normalise: bool = True, center: bool | None = None,
                chunk: int = 4096) -> np.ndarray:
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
            z += (self.phi(obs[i:i + chunk]).double() * r[i:i + chunk, None]).sum(0)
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
        return self.update({k: torch.from_numpy(v).to(self.device, non_blocking=True)
                            for k, v in batch.items() if k in keep})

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
            next_action = clipped_noise_action(self.actor(next_obs, z).float(), self.cfg.stddev,
                                               self.cfg.stddev_clip)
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
        metrics.update(fb_loss=fb.detach(), ortho_loss=orth.detach(),
                       m_next=M.detach().diagonal(dim1=-2, dim2=-1).mean(), target_m=target_M.mean())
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

    @torch.no_grad()
    def soft_update_target(self) -> None:
        if self._target_params:
            torch._foreach_lerp_(self._target_params, self._online_params, self.cfg.tau)

    # ---- snapshots ----------------------------------------------------------------------------
    def networks_state(self) -> dict:
        return dict(forward=self.forward_net.state_dict(), backward=self.backward_net.state_dict(),
                    actor=self.actor.state_dict())

    @classmethod
    def from_snapshot(cls, snap: dict, device: str = "cpu") -> "ContrastiveAgent":
        agent = cls(snap["obs_dim"], snap["action_dim"], ContrastiveConfig(**snap["contrastive_config"]), device)
        agent.forward_net.load_state_dict(snap["forward"])
        agent.backward_net.load_state_dict(snap["backward"])
        agent.actor.load_state_dict(snap["actor"])
        return agent


def sample_rho(replay, rng: np.random.Generator, n: int) -> dict:
    """n uniform replay states (ρ) with their physics states, as tensors for a snapshot."""
    s = replay.sample_states(rng, n)
    return dict(next_obs=torch.from_numpy(s["next_obs"].copy()), physics=torch.from_numpy(s["physics"].copy()))


# ------------------------------------------------------------------------------------------------
# Entry points


def pretrain_contrastive(domain: str, objective: str, seed: int, profile: str | Profile, out_dir,
                         progress: bool = True):
    """Reward-free pretraining of method B on the domain's pretraining env (Algorithm 1).

    z ~ uniform on the sphere of radius sqrt(z_dim), drawn at each episode start (line 2), also for
    the evaluation episodes (their returns on the pretraining task mean little). Writes
    snapshot_{frame}.pt at the profile's snapshot frames (networks, config, domain, dims and ρ:
    `reward_samples` uniform replay states with their physics), metrics.csv, run.json, eval.csv.
    Returns the training metrics table.
    """
    if objective not in OBJECTIVES:
        raise ValueError(f"unknown objective {objective!r}; valid objectives: {', '.join(OBJECTIVES)}")
    profile = get_profile(profile) if isinstance(profile, str) else profile
    if domain not in envs.DOMAINS:
        raise ValueError(f"unknown domain {domain!r}; valid domains: {', '.join(envs.DOMAINS)}")
    cfg = dataclasses.replace(profile.contrastive, objective=objective)
    profile = dataclasses.replace(profile, contrastive=cfg)  # run.json records the objective used
    task, frames = envs.PRETRAIN_TASK[domain], profile.pretrain_frames
    out_dir = Path(out_dir)
    check_writable(out_dir)

    rng = _seed_everything(seed)
    env, eval_env = envs.make_env(task, seed), envs.make_env(task, seed + 10_000)
    agent = ContrastiveAgent(env.obs_dim, env.action_dim, cfg, device=resolve_device())
    schedule = SkillSchedule("sphere", cfg.z_dim, 0, rng)
    eval_schedule = SkillSchedule("sphere", cfg.z_dim, 0, np.random.default_rng(seed + 10_000))
    snapshot_frames = tuple(sorted({*profile.snapshot_frames, frames}))
    run = Run("pretrain", task, f"contrastive_{objective}", seed, profile, frames, out_dir, snapshot_frames)

    def rho_rng(frame: int) -> np.random.Generator:
        # its own generator, a function of (seed, frame): snapshots leave the training draws alone,
        # and a run resumed from a checkpoint writes the same snapshot as an uninterrupted one
        return np.random.default_rng([seed, frame, 20_000])

    def save_snapshot(frame: int, replay) -> None:
        snap = dict(domain=domain, task=task, objective=objective, obs_dim=env.obs_dim, action_dim=env.action_dim,
                    frame=frame, seed=seed, profile=profile.name, contrastive_config=dataclasses.asdict(cfg),
                    rho=sample_rho(replay, rho_rng(frame), cfg.reward_samples), **agent.networks_state())
        atomic_write(out_dir / f"snapshot_{frame}.pt", lambda tmp: torch.save(snap, tmp))

    curve, logged = train(run, env, eval_env, agent, schedule, eval_schedule, rng, save_snapshot, progress)
    _write_outputs(run, curve, logged)
    return logged


def load_contrastive_snapshot(snapshot) -> dict:
    """A snapshot dict, from a path or passed through; a missing file says so."""
    if isinstance(snapshot, dict):
        return snapshot
    path = Path(snapshot)
    if not path.exists():
        raise FileNotFoundError(f"contrastive snapshot {path} does not exist; run pretrain_contrastive first")
    return torch.load(path, map_location="cpu", weights_only=True)


def zero_shot(snapshot, task: str, seed: int, episodes: int, reward_samples: int | None = None) -> dict:
    """Zero-shot return on `task`: rewards of the snapshot's ρ states are recomputed from their physics,
    z_r is inferred and the policy acts with pi(s, z_r) (mean action). No gradient step is taken.

    Returns dict(task, z_norm = ‖z_r‖ before the rescaling to sqrt(d), returns, mean, ...).
    """
    snap = load_contrastive_snapshot(snapshot)
    domain = envs.domain_of(task)
    if snap["domain"] != domain:
        raise ValueError(f"snapshot is of domain {snap['domain']!r} (pretrained on {snap['task']}), "
                         f"but task {task!r} is of domain {domain!r}")
    stored = len(snap["rho"]["physics"])
    n = stored if reward_samples is None else int(reward_samples)
    if not 0 < n <= stored:
        raise ValueError(f"reward_samples must be in 1..{stored} (the states the snapshot stores); got {n}")
    env = envs.make_env(task, seed)
    if env.obs_dim != snap["obs_dim"]:
        raise ValueError(f"snapshot expects observations of size {snap['obs_dim']}, {task} gives {env.obs_dim}")
    agent = ContrastiveAgent.from_snapshot(snap, device=resolve_device())
    agent.eval()
    # the stored sample is i.i.d. uniform over the buffer, so its first n rows are a uniform sample too
    next_obs = snap["rho"]["next_obs"][:n].numpy()
    rewards = env.reward_of_states(snap["rho"]["physics"][:n].numpy())
    raw = agent.infer_z(next_obs, rewards, normalise=False)
    z = agent.infer_z(next_obs, rewards, normalise=True)
    returns = evaluate(env, agent, SkillSchedule("fixed", len(z), 0, None, fixed=z), episodes)
    return dict(task=task, objective=snap["objective"], snapshot_frame=snap["frame"], reward_samples=n,
                mean_reward_rho=float(rewards.mean()), z_norm=float(np.linalg.norm(raw)),
                returns=[float(r) for r in returns], mean=float(returns.mean()))


class _UniformRandom:
    """The random baseline as an `evaluate` agent: uniform actions in [-1, 1]."""

    def __init__(self, action_dim: int, rng: np.random.Generator):
        self.action_dim, self.rng = action_dim, rng

    def act(self, obs, meta, explore: bool) -> np.ndarray:
        return self.rng.uniform(-1, 1, self.action_dim).astype(np.float32)


def random_policy_returns(task: str, seed: int, episodes: int) -> dict:
    """Returns of uniform random actions on `task`: the floor beside the zero-shot returns."""
    env = envs.make_env(task, seed)
    returns = evaluate(env, _UniformRandom(env.action_dim, np.random.default_rng(seed)),
                       SkillSchedule("none", 0, 0, None), episodes)
    return dict(task=task, returns=[float(r) for r in returns], mean=float(returns.mean()))


def zero_shot_table(snapshot, domain: str, seed: int, episodes: int, out_path=None) -> pd.DataFrame:
    """Zero-shot return on every task of `domain`, beside a random policy; written to out_path if given."""
    snap = load_contrastive_snapshot(snapshot)
    rows = []
    for task in [t for t, d in envs.TASKS.items() if d == domain]:
        zs = zero_shot(snap, task, seed, episodes)
        rnd = random_policy_returns(task, seed, episodes)
        for method, r in ((f"zero-shot {snap['objective']}", zs), ("random policy", rnd)):
            rows.append(dict(task=task, method=method, seed=seed, episode_return=r["mean"],
                             episodes=len(r["returns"]), z_norm=r.get("z_norm"),
                             reward_samples=r.get("reward_samples")))
    table = pd.DataFrame(rows)
    if out_path is not None:
        write_table(table, out_path)
    return table
