"""What pretraining learned: one rollout per skill, body-coordinate trajectories and filmstrips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from paperlib.rl import envs
from paperlib.rl.agents import Actor
from paperlib.rl.skills import one_hot


def skill_rollouts(
    snapshot: dict | str | Path, steps: int = 200, seed: int = 0, frames_per_skill: int = 0, render_size: int = 64
) -> dict:
    """Run each skill for `steps` steps with the mean action; record qpos and, optionally, images.

    Returns {"joint_names": [...], "qpos": [skills, steps, nq], "images": [skills, frames, H, W, 3] or None}.
    Images need headless rendering (EGL); without it `images` is None and `render_error` says why.
    """
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be a positive whole number of steps per skill, got {steps!r}")
    if isinstance(frames_per_skill, bool) or not isinstance(frames_per_skill, int) or not 0 <= frames_per_skill:
        raise ValueError(f"frames_per_skill must be 0 (no images) or a positive whole number, got {frames_per_skill!r}")
    if not isinstance(snapshot, dict):
        snapshot = torch.load(snapshot, map_location="cpu", weights_only=False)
    cfg = snapshot["agent_config"]
    k = cfg["skill_dim"]
    actor = Actor(snapshot["obs_dim"], k, snapshot["action_dim"], cfg["hidden_dim"])
    actor.load_state_dict(snapshot["actor"])
    env = envs.make_env(snapshot["task"], seed)
    physics = env.physics
    qpos, images, render_error = [], [], None
    shot_at = set(np.linspace(0, steps - 1, frames_per_skill).astype(int)) if frames_per_skill else set()
    for skill in range(k):
        meta = one_hot(skill, k)
        ts = env.reset()
        physics = env.physics  # composer tasks may rebuild the physics at reset
        traj, shots = [], []
        for t in range(steps):
            with torch.no_grad():
                a = actor(torch.as_tensor(ts.observation)[None], torch.as_tensor(meta)[None])[0].numpy()
            ts = env.step(a)
            traj.append(physics.data.qpos.copy())
            if t in shot_at and render_error is None:
                try:
                    shots.append(physics.render(render_size, render_size, camera_id=0))
                except Exception as e:  # no EGL/OSMesa here: keep the trajectories, say why
                    render_error = f"{type(e).__name__}: {e}"
            if ts.last():
                break
        qpos.append(np.asarray(traj))
        images.append(shots)
    n = min(len(q) for q in qpos)
    model = physics.model
    # one name per coordinate where every joint has one (walker); free joints (quadruped) do not
    names = (
        [model.id2name(j, "joint") for j in range(model.njnt)]
        if model.nq == model.njnt
        else [f"qpos[{i}]" for i in range(model.nq)]
    )
    have_images = frames_per_skill and render_error is None
    return dict(
        joint_names=names,
        qpos=np.stack([q[:n] for q in qpos]),
        images=np.asarray(images) if have_images else None,
        render_error=render_error,
    )


def skill_distinctness(rollouts: dict, metrics=None) -> dict:
    """How different the skills are: the spread over skills of each body coordinate at the rollouts' last
    step (walker: rootz = height, rootx = forward position), their mean pairwise distance in joint space,
    and, given the run's metrics table, the discriminator's accuracy over the last tenth of training."""
    last = rollouts["qpos"][:, -1, :]  # [skills, nq]
    out = {f"spread_{n}": float(last[:, i].std()) for i, n in enumerate(rollouts["joint_names"])}
    diffs = last[:, None, :] - last[None, :, :]
    k = len(last)
    out["mean_pairwise_distance"] = float(np.sqrt((diffs**2).sum(-1)).sum() / (k * (k - 1)))
    if metrics is not None and len(metrics):
        tail = metrics[metrics["frame"] >= metrics["frame"].max() * 0.9]
        out["disc_acc_last_tenth"] = float(tail["disc_acc"].mean())
    return out
