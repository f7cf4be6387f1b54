"""Zero-shot adaptation of method B: infer z_r from a reward over the snapshot's replay states, then act with pi(s, z_r)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import torch

from paperlib.rl import envs
from paperlib.rl.agents import resolve_device
from paperlib.rl.contrastive.agent import ContrastiveAgent
from paperlib.rl.rollouts import evaluate, random_policy_returns
from paperlib.rl.skills import FixedSkill


def load_contrastive_snapshot(snapshot) -> dict:
    """A snapshot dict, from a path or passed through; a missing file says so."""
    if isinstance(snapshot, dict):
        return snapshot
    path = Path(snapshot)
    if not path.exists():
        raise FileNotFoundError(f"contrastive snapshot {path} does not exist; build it first (make figure-contrastive)")
    return torch.load(path, map_location="cpu", weights_only=True)


def zero_shot(snapshot, task: str, seed: int, episodes: int, reward_samples: int | None = None) -> dict:
    """Zero-shot return on `task`: rewards of the snapshot's ρ states are recomputed from their physics,
    z_r is inferred and the policy acts with pi(s, z_r) (mean action). No gradient step is taken.

    Returns dict(task, z_norm = ‖z_r‖ before the rescaling to sqrt(d), returns, mean, ...).
    """
    snap = load_contrastive_snapshot(snapshot)
    domain = envs.domain_of(task)
    if snap["domain"] != domain:
        raise ValueError(
            f"snapshot is of domain {snap['domain']!r} (pretrained on {snap['task']}), "
            f"but task {task!r} is of domain {domain!r}"
        )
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
    returns = evaluate(env, agent, FixedSkill(z), episodes)
    return dict(
        task=task,
        objective=snap["objective"],
        snapshot_frame=snap["frame"],
        reward_samples=n,
        mean_reward_rho=float(rewards.mean()),
        z_norm=float(np.linalg.norm(raw)),
        returns=[float(r) for r in returns],
        mean=float(returns.mean()),
    )


def zero_shot_table(snapshot, domain: str, seed: int, episodes: int) -> pd.DataFrame:
    """Zero-shot return on every task of `domain`, beside a random policy."""
    snap = load_contrastive_snapshot(snapshot)
    rows = []
    for task in [t for t, d in envs.TASKS.items() if d == domain]:
        zs = zero_shot(snap, task, seed, episodes)
        rnd = random_policy_returns(task, seed, episodes)
        for method, r in ((f"zero-shot {snap['objective']}", zs), ("random policy", rnd)):
            rows.append(
                dict(
                    task=task,
                    method=method,
                    seed=seed,
                    episode_return=r["mean"],
                    episodes=len(r["returns"]),
                    z_norm=r.get("z_norm"),
                    reward_samples=r.get("reward_samples"),
                )
            )
    return pd.DataFrame(rows)
