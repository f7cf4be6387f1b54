"""The learners' hyperparameters, as data: DDPG with DIAYN's skills, and the contrastive representation."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class AgentConfig:
    """DDPG + DIAYN settings; the defaults are thesis Table A.2 (= URLB's, for states)."""

    hidden_dim: int = 1024
    batch_size: int = 1024  # the thesis table prints "24"; URLB's value is 1024
    lr: float = 1e-4
    gamma: float = 0.99
    nstep: int = 3
    tau: float = 0.01
    stddev: float = 0.2
    stddev_clip: float = 0.3
    update_every: int = 2
    skill_dim: int = 16
    skill_every: int = 50  # steps between skill resamples (pretraining, urlb_diayn)
    # "fp32": plain eager float32.  "bf16": matmuls under bfloat16 autocast (fast on CPUs with
    # AMX/AVX512-bf16 and on GPUs); parameters, optimiser state and losses stay float32.
    precision: str = "fp32"
    fused_adam: bool = False  # Adam's fused kernel: fewer per-tensor operations
    compile: bool = False  # torch.compile the three losses (forward and backward)
    # On a CUDA device: capture the whole update (losses, backward, Adam, target update) once as a
    # CUDA graph and replay it (cudagraph.GraphedStep); ignored on CPU, which has no graphs.
    cuda_graph: bool = False


# Method B's objectives (contrastive/objectives.py): here, without torch, so that a run is checked as it is named.
OBJECTIVES: tuple[str, ...] = ("nce", "fb")


@dataclass(frozen=True)
class ContrastiveConfig:
    """Method B (thesis Sec. 3.2): psi(s,a,z)ᵀphi(s') representations; defaults follow FB's published facts."""

    objective: str = "nce"  # "nce": the thesis's eq. (3.5); "fb": Forward-Backward least squares
    z_dim: int = 50
    hidden_dim: int = 1024
    batch_size: int = 1024
    lr: float = 1e-4
    gamma: float = 0.98
    tau: float = 0.01
    stddev: float = 0.2
    stddev_clip: float = 0.3
    update_every: int = 2
    ortho_coef: float = 1.0  # FB's orthonormality penalty on phi (B)
    z_from_phi_fraction: float = 0.5  # share of a batch's z replaced by normalised phi(s) of replay states
    reward_samples: int = 10_000  # replay states whose rewards are recomputed to infer z_r
    precision: str = "fp32"
