"""Method B's objectives (thesis Sec. 3.2): binary NCE on f = psiᵀphi and Forward-Backward least squares, as functions of features."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from paperlib.rl.hyperparameters import OBJECTIVES  # noqa: F401 (part of this module's interface)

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
        metrics = {
            "nce_loss": loss.detach(),
            "logit_pos": logit_pos.mean(),
            "logit_neg": logit_neg.mean(),
            # E_ρ[f] -> 1 at the optimum (E_ρ[p/ρ] = 1): a calibration check
            "f_rho_mean": torch.exp(logit_neg).mean(),
            "nce_acc": (logit_pos > logit_neg.mean(-1)).float().mean(),
        }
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
