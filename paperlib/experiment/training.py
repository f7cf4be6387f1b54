"""The training loop both phases share: act, store, learn, evaluate, checkpoint, for one run's frames."""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from paperlib.experiment import resume
from paperlib.experiment.profiles import Profile
from paperlib.rl import checkpoint
from paperlib.rl.checkpoint import Checkpointer, check_disk_space
from paperlib.rl.replay import ReplayBuffer
from paperlib.rl.rollouts import evaluate
from paperlib.rl.skills import Schedule


@dataclass
class Run:
    """What identifies a run and where it writes; the columns that tell runs apart in every table."""

    phase: str  # pretrain | finetune
    task: str
    method: str  # "diayn" when pretraining
    seed: int
    profile: Profile
    frames: int
    out_dir: Path
    snapshot_frames: tuple[int, ...] = ()  # pretraining: the frames it writes snapshots at
    snapshot_frame: int = 0  # fine-tuning: the pretraining frame of the snapshot it starts from (0: none)
    fingerprint: dict = field(default_factory=dict)  # settings and code digest, from the run kind
    info: dict = field(default_factory=dict)
    # what the run records of where it runs, given by its caller: {"code": the commit, "machine": this one}
    provenance: dict = field(default_factory=dict)

    @property
    def label(self) -> str:
        """How its messages name it: 'finetune walker_run same seed 0'."""
        return f"{self.phase} {self.task} {self.method} seed {self.seed}"

    def tags(self) -> dict:
        return dict(
            phase=self.phase,
            task=self.task,
            method=self.method,
            seed=self.seed,
            profile=self.profile.name,
            snapshot_frame=self.snapshot_frame,
        )


@dataclass
class Trained:
    """A finished run: its eval curve and training metrics, as tables, and the run with what it recorded."""

    run: Run
    curve: pd.DataFrame
    metrics: pd.DataFrame


@dataclass
class Setup:
    """A run set up, before its first frame: its record, envs, agent, skill schedules and generator, as `train`
    takes them (a batched member is set up by the same function as its single run)."""

    run: Run
    env: object
    eval_env: object
    agent: object
    schedule: Schedule
    eval_schedule: Schedule
    rng: np.random.Generator


def progress_bar(**kwargs):
    """A live widget in JupyterLab; text lines where PAPERLIB_PROGRESS=text (the DAG's logs, for tail -f)."""
    if os.environ.get("PAPERLIB_PROGRESS") == "text":
        from tqdm import tqdm
    else:
        from tqdm.auto import tqdm
    return tqdm(**kwargs)


class RunInterrupted(KeyboardInterrupt):
    """A stop asked for by SIGTERM/SIGINT/SIGUSR1, after a checkpoint was written: re-run to resume."""


def seed_everything(seed: int) -> np.random.Generator:
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


def train(
    run: Run,
    env,
    eval_env,
    agent,
    schedule: Schedule,
    eval_schedule: Schedule,
    rng: np.random.Generator,
    on_snapshot=None,
    progress: bool = True,
) -> Trained:
    """Train `agent` for `run.frames` frames, resuming from the newest valid checkpoint in
    run.out_dir/checkpoints when there is one (resume.py)."""
    p, cfg = run.profile, agent.cfg
    replay = ReplayBuffer(
        min(p.replay_capacity, run.frames),
        env.obs_dim,
        env.action_dim,
        schedule.meta.shape[0],
        env.physics_state().shape[0],
    )
    ckpt = Checkpointer(run.out_dir / "checkpoints", p.checkpoint_every_frames, p.checkpoint_every_seconds)
    # the replay buffer dominates a checkpoint; KEEP of them plus one being written
    check_disk_space(run.out_dir, (checkpoint.KEEP + 1) * (replay.nbytes + 64 * 2**20))
    generators = (rng, eval_schedule, env, eval_env)
    curve, logged, frame, elapsed = [], [], 0, 0.0
    # the commit the run starts from (a resumed run keeps its first start's): HEAD may move while it runs
    run.info.setdefault("code", run.provenance.get("code"))
    state = ckpt.newest_valid(log=lambda m: print(m, flush=True))
    if state is not None:
        curve, logged, frame, elapsed = resume.restore(state, run, ckpt.folder, agent, replay, *generators)
    here = run.provenance.get("machine")  # a run resumed elsewhere lists each machine it ran on
    run.info["machines"] = [*(m for m in run.info.get("machines", []) if m != here), *([here] if here else [])]
    start = time.perf_counter() - elapsed

    def record_eval(frame):
        returns = evaluate(eval_env, agent, eval_schedule, p.eval_episodes)
        curve.append(eval_row(run, frame, returns, wall_s=round(time.perf_counter() - start, 2)))
        return curve[-1]["episode_return"]

    desc = f"{run.phase} {run.task} {run.method} s{run.seed}"
    bar = progress_bar(total=run.frames, initial=frame, desc=desc, disable=not progress, mininterval=10, smoothing=0.05)
    # about 200 rows of training metrics per run, whatever its length
    log_every = max(1, (run.frames - p.seed_frames) // (200 * cfg.update_every))
    ts, meta, steps_in_episode = env.reset(), schedule.episode_start(), 0
    with ckpt:
        while frame < run.frames:
            if frame % p.eval_every == 0:
                bar.set_postfix(eval_return=f"{record_eval(frame):.1f}")
            obs = ts.observation
            if frame < p.seed_frames:
                action = rng.uniform(-1, 1, env.action_dim).astype(np.float32)
            else:
                action = agent.act(obs, meta, explore=True)
            ts = env.step(action)
            steps_in_episode += 1
            replay.add(obs, action, ts.reward, ts.discount, ts.observation, meta, env.physics_state(), last=ts.last())
            if frame >= p.seed_frames and frame % cfg.update_every == 0:
                metrics = agent.learn(replay, rng)
                if (frame // cfg.update_every) % log_every == 0:
                    fps = (frame + 1) / (time.perf_counter() - start)
                    logged.append(dict(frame=frame, fps=fps, **finite_metrics(metrics, run, frame)))
            frame += 1
            bar.update(1)
            if on_snapshot is not None and frame in run.snapshot_frames:
                on_snapshot(frame, replay)
            if ts.last():
                if frame < run.frames and ckpt.due(frame):
                    elapsed = time.perf_counter() - start
                    ckpt.save(
                        frame, resume.training_state(run, frame, elapsed, curve, logged, agent, replay, *generators)
                    )
                    if ckpt.stop_requested:
                        raise RunInterrupted(
                            f"stopped by {ckpt.stop_requested} at frame {frame}; checkpoint "
                            f"written in {ckpt.folder}: run the same command again to resume"
                        )
                ts, meta, steps_in_episode = env.reset(), schedule.episode_start(), 0
            else:
                meta = schedule.after_step(steps_in_episode)
        record_eval(run.frames)
    bar.close()
    run.info["train_seconds"] = round(time.perf_counter() - start, 2)
    run.info["frames_per_second"] = round(run.frames / run.info["train_seconds"], 1)
    return Trained(run, pd.DataFrame(curve), pd.DataFrame(logged))


def eval_row(run: Run, frame: int, returns: np.ndarray, wall_s: float) -> dict:
    """One row of the eval curve: the run's tags, the frame, the episodes' mean return and its spread."""
    return dict(
        **run.tags(),
        frame=frame,
        episode_return=float(returns.mean()),
        return_std=float(returns.std()),
        episodes=len(returns),
        wall_s=wall_s,
    )


def finite_metrics(metrics: dict, run: Run, frame: int) -> dict:
    """An update's metrics as floats; a NaN or infinite one stops the run, naming it (outputs so far are kept)."""
    row = {k: float(v) for k, v in metrics.items()}
    bad = [k for k, v in row.items() if not math.isfinite(v)]
    if bad:
        raise FloatingPointError(
            f"{run.label}: non-finite {', '.join(bad)} "
            f"at frame {frame}; stopped. Outputs already written in {run.out_dir} are kept."
        )
    return row
