"""What the benchmarks compare: the optimisation paths, the network sizes, and the agent and batch of each.

A path is a named set of AgentConfig overrides applied on top of the profile's own AgentConfig
(PATHS). Adding an optimisation path: one more entry in PATHS, and in DEFAULT_PATHS to run it
without --paths. "plain" sets every field of OPTIMISATION_KNOBS to its AgentConfig default (off); a
new knob goes into that tuple (bench.py warns about AgentConfig fields it knows neither as knob nor
as hyperparameter).

On a CPU that only emulates bf16, bench.py refuses a path that sets precision="bf16" (`bf16`) up
front, and skips a (size, path) whose agent computes in bf16 through its profile (`computes_in_bf16`, e.g.
`optimised` at `paper`).
"""

from __future__ import annotations

import dataclasses

import torch

from paperlib.experiment import methods
from paperlib.experiment.profiles import PROFILES
from paperlib.rl.agents import DDPGAgent
from paperlib.rl.hyperparameters import AgentConfig

# AgentConfig fields that change how fast an update runs, not what it computes. Each one's
# AgentConfig default is its "off" value; the plain path sets them all to that.
OPTIMISATION_KNOBS: tuple[str, ...] = ("precision", "fused_adam", "compile", "cuda_graph")
# every other AgentConfig field (checked at start-up, so a new knob cannot slip into "plain" unseen)
HYPERPARAMETERS: tuple[str, ...] = (
    "hidden_dim",
    "batch_size",
    "lr",
    "gamma",
    "nstep",
    "tau",
    "stddev",
    "stddev_clip",
    "update_every",
    "skill_dim",
    "skill_every",
)
AGENT_DEFAULTS = {f.name: f.default for f in dataclasses.fields(AgentConfig)}

# Each path: AgentConfig fields set on top of the profile's own AgentConfig.
#   plain:      every optimisation knob off (eager float32): the reference of every speed-up;
#   optimised:  the profile's AgentConfig exactly as the profile sets it;
#   the others: one knob on top of the profile, to see what it adds (opt-in with --paths).
PATHS: dict[str, dict] = {
    "plain": {k: AGENT_DEFAULTS[k] for k in OPTIMISATION_KNOBS},
    "optimised": {},
    "compiled": dict(compile=True),  # torch.compile: its compile time is excluded from the timings
    "bf16": dict(precision="bf16"),  # refused where bf16 is only emulated (a CPU without AMX/AVX512-BF16)
    "fp32": dict(precision="fp32"),
    "graphed": dict(cuda_graph=True),  # CUDA graph of the whole update (cuda only; on cpu = optimised)
}
DEFAULT_PATHS: tuple[str, ...] = ("plain", "optimised")
CUDA_DEFAULT_PATHS: tuple[str, ...] = ("plain", "optimised", "graphed")
REFERENCE_PATH = "plain"
SIZES: tuple[str, ...] = ("paper", "small")  # profile names; their AgentConfig gives hidden and batch

# walker: obs 24, action 6; DIAYN's 16 skills come from the AgentConfig (skill_dim)
OBS_DIM, ACTION_DIM = 24, 6
PRETRAIN_DOMAIN, FINETUNE_TASK, FINETUNE_METHOD = "walker", "walker_run", "same"


def path_config(size: str, path: str) -> AgentConfig:
    return dataclasses.replace(PROFILES[size].agent, **PATHS[path])


def computes_in_bf16(size: str, path: str) -> bool:
    """Whether the agent of `path` at `size` computes in bf16 (the path's precision, or its profile's)."""
    return path_config(size, path).precision == "bf16"


def knobs(cfg: AgentConfig, size: str) -> dict:
    """The fields in which `cfg` differs from the plain path of its size (what the path turns on)."""
    plain = path_config(size, REFERENCE_PATH)
    return {k: getattr(cfg, k) for k in OPTIMISATION_KNOBS if getattr(cfg, k) != getattr(plain, k)}


def fmt_knobs(k: dict) -> str:
    return ",".join(f"{a}={b}" for a, b in k.items()) or "-"


def make_agent(cfg: AgentConfig, phase: str, device: torch.device, seed: int = 0) -> DDPGAgent:
    torch.manual_seed(seed)
    if phase == "pretrain":
        return DDPGAgent(OBS_DIM, ACTION_DIM, cfg, meta_dim=cfg.skill_dim, diayn=True, device=str(device))
    m = methods.METHODS[FINETUNE_METHOD]
    head = m.make_head(OBS_DIM, cfg.skill_dim, cfg.hidden_dim)
    return DDPGAgent(OBS_DIM, ACTION_DIM, cfg, meta_dim=m.meta_dim(cfg.skill_dim), head=head, device=str(device))


def make_batch(agent: DDPGAgent, batch_size: int, device: torch.device, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    B, k = batch_size, agent.meta_dim
    meta = torch.zeros(B, k)
    if k:
        meta[torch.arange(B), torch.randint(k, (B,), generator=g)] = 1.0
    cfg = agent.cfg
    batch = dict(
        obs=torch.randn(B, OBS_DIM, generator=g),
        action=torch.rand(B, ACTION_DIM, generator=g) * 2 - 1,
        reward=torch.rand(B, generator=g),
        discount=torch.full((B,), cfg.gamma**cfg.nstep),
        next_obs=torch.randn(B, OBS_DIM, generator=g),
        meta=meta,
        next_meta=meta.clone(),
    )
    return {key: v.to(device) for key, v in batch.items()}
