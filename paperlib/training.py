"""One training loop for both phases: reward-free DIAYN pretraining and fine-tuning on a task reward."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from tqdm.auto import tqdm

from . import checkpoint, envs
from .agents import DDPGAgent, resolve_device
from .config import Profile, get_profile
from .methods import Method, get_method
from .checkpoint import Checkpointer, check_disk_space, check_writable
from .replay import ReplayBuffer
from .results import code_version, write_json, write_table, atomic_write


class SkillSchedule:
    """The meta the agent acts with, by mode: "none"; "resample": a uniform one-hot, redrawn every `every`
    steps and at episode start; "best": the one-hot of skill `fixed`; "fixed": the vector `fixed`; "sphere": z uniform on the sphere of radius
    sqrt(dim), drawn at episode start (Algorithm 1 of the thesis, as FB normalises z)."""

    def __init__(self, mode: str, skill_dim: int, every: int, rng: np.random.Generator | None, fixed=None):
        self.mode, self.skill_dim, self.every, self.rng, self.fixed = mode, skill_dim, every, rng, fixed
        self.meta = self._draw()

    def _one_hot(self, k: int) -> np.ndarray:
        z = np.zeros(self.skill_dim, np.float32)
        z[k] = 1.0
        return z

    def _draw(self) -> np.ndarray:
        if self.mode == "none":
            return np.zeros(0, np.float32)
        if self.mode == "best":
            return self._one_hot(self.fixed)
        if self.mode == "fixed":
            return np.asarray(self.fixed, np.float32)
        if self.mode == "sphere":
            z = self.rng.standard_normal(self.skill_dim)
            return (z * np.sqrt(self.skill_dim) / np.linalg.norm(z)).astype(np.float32)
        return self._one_hot(int(self.rng.integers(self.skill_dim)))

    def episode_start(self) -> np.ndarray:
        self.meta = self._draw()
        return self.meta

    def after_step(self, steps_in_episode: int) -> np.ndarray:
        if self.mode == "resample" and steps_in_episode % self.every == 0:
            self.meta = self._draw()
        return self.meta


def evaluate(env, agent: DDPGAgent, schedule: SkillSchedule, episodes: int) -> np.ndarray:
    """Returns of `episodes` episodes acting with the mean action (no exploration noise)."""
    returns = []
    for _ in range(episodes):
        ts, total, t = env.reset(), 0.0, 0
        meta = schedule.episode_start()
        while not ts.last():
            ts = env.step(agent.act(ts.observation, meta, explore=False))
            total += ts.reward
            t += 1
            meta = schedule.after_step(t)
        returns.append(total)
    return np.asarray(returns)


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
    snapshot_frames: tuple[int, ...] = ()
    info: dict = field(default_factory=dict)

    def tags(self) -> dict:
        return dict(phase=self.phase, task=self.task, method=self.method, seed=self.seed, profile=self.profile.name)


class RunInterrupted(KeyboardInterrupt):
    """A stop asked for by SIGTERM/SIGINT, after a checkpoint was written: re-run to resume."""


def train(run: Run, env, eval_env, agent, schedule: SkillSchedule, eval_schedule: SkillSchedule,
          rng: np.random.Generator, on_snapshot=None, progress: bool = True):
    """The loop both phases share. Returns (eval curve, training metrics) as tables.

    Resumes from the newest valid checkpoint in run.out_dir/checkpoints when there is one. Checkpoints
    are taken at episode ends, before the reset: restoring every generator there makes the resumed run
    draw exactly what the uninterrupted one would have.
    """
    p, cfg = run.profile, agent.cfg
    replay = ReplayBuffer(min(p.replay_capacity, run.frames), env.obs_dim, env.action_dim,
                          schedule.meta.shape[0], env.physics_state().shape[0])
    ckpt = Checkpointer(run.out_dir / "checkpoints", p.checkpoint_every_frames, p.checkpoint_every_seconds)
    # the replay buffer dominates a checkpoint; KEEP of them plus one being written
    check_disk_space(run.out_dir, (checkpoint.KEEP + 1) * (replay.nbytes + 64 * 2**20))
    curve, logged, frame, elapsed = [], [], 0, 0.0

    state = ckpt.newest_valid(log=lambda m: print(m, flush=True))
    if state is not None:
        try:
            checkpoint.load_agent_state(agent, state["agent"])
        except (RuntimeError, KeyError, ValueError) as e:  # other layer names or shapes
            raise RuntimeError(
                f"{run.phase} {run.task} {run.method} seed {run.seed}: the checkpoint in {ckpt.folder} (frame "
                f"{state['frame']}) does not fit this agent: it was written by another version of paperlib or "
                f"another config ({type(e).__name__}: {' '.join(str(e).split())[:300]}). It is left as it is; delete "
                f"{ckpt.folder} to start this run afresh.") from e
        replay.load_state_dict(state["replay"])
        checkpoint.set_rng_state(rng, state["rng"])
        checkpoint.set_rng_state(eval_schedule.rng, state["eval_rng"])
        torch.set_rng_state(state["torch_rng"])
        env.set_rng_state(state["env_rng"])
        eval_env.set_rng_state(state["eval_env_rng"])
        curve, logged, frame, elapsed = state["curve"], state["logged"], state["frame"], state["elapsed"]
        run.info.update(state["info"])
    start = time.perf_counter() - elapsed

    def record_eval(frame):
        returns = evaluate(eval_env, agent, eval_schedule, p.eval_episodes)
        curve.append(dict(**run.tags(), frame=frame, episode_return=float(returns.mean()),
                          return_std=float(returns.std()), episodes=len(returns),
                          wall_s=round(time.perf_counter() - start, 2)))
        return curve[-1]["episode_return"]

    def save_checkpoint(frame):
        ckpt.save(frame, dict(
            complete=True, frame=frame, elapsed=time.perf_counter() - start, curve=curve, logged=logged,
            info=run.info, agent=checkpoint.agent_state(agent), replay=replay.state_dict(),
            rng=checkpoint.rng_state(rng), eval_rng=checkpoint.rng_state(eval_schedule.rng),
            torch_rng=torch.get_rng_state(), env_rng=env.get_rng_state(), eval_env_rng=eval_env.get_rng_state()))

    bar = tqdm(total=run.frames, initial=frame, desc=f"{run.phase} {run.task} {run.method} s{run.seed}",
               disable=not progress, mininterval=10, smoothing=0.05)
    # about 200 rows of training metrics per run, whatever its length
    log_every = max(1, (run.frames - p.seed_frames) // (200 * cfg.update_every))
    ts = env.reset()
    meta = schedule.episode_start()
    steps_in_episode = 0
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
            replay.add(obs, action, ts.reward, ts.discount, ts.observation, meta, env.physics_state(),
                       last=ts.last())

            if frame >= p.seed_frames and frame % cfg.update_every == 0:
                metrics = agent.learn(replay, rng)
                if (frame // cfg.update_every) % log_every == 0:
                    row = {k: float(v) for k, v in metrics.items()}
                    bad = [k for k, v in row.items() if not math.isfinite(v)]
                    if bad:
                        raise FloatingPointError(
                            f"{run.phase} {run.task} {run.method} seed {run.seed}: non-finite {', '.join(bad)} "
                            f"at frame {frame}; stopped. Outputs already written in {run.out_dir} are kept.")
                    logged.append(dict(frame=frame, fps=(frame + 1) / (time.perf_counter() - start), **row))
            frame += 1
            bar.update(1)
            if on_snapshot is not None and frame in run.snapshot_frames:
                on_snapshot(frame, replay)
            if ts.last():
                if frame < run.frames and ckpt.due(frame):
                    save_checkpoint(frame)
                    if ckpt.stop_requested:
                        raise RunInterrupted(f"stopped by {ckpt.stop_requested} at frame {frame}; checkpoint "
                                             f"written in {ckpt.folder}: run the same command again to resume")
                ts = env.reset()
                meta = schedule.episode_start()
                steps_in_episode = 0
            else:
                meta = schedule.after_step(steps_in_episode)
        record_eval(run.frames)
    bar.close()
    run.info["train_seconds"] = round(time.perf_counter() - start, 2)
    run.info["frames_per_second"] = round(run.frames / run.info["train_seconds"], 1)
    return pd.DataFrame(curve), pd.DataFrame(logged)


def _seed_everything(seed: int) -> np.random.Generator:
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


def _write_outputs(run: Run, curve: pd.DataFrame, logged: pd.DataFrame) -> None:
    # eval.csv is written last: a run that has it finished; then its checkpoints are no longer needed
    write_table(logged, run.out_dir / "metrics.csv")
    write_json(dict(**run.tags(), frames=run.frames, code=code_version(), profile_settings=run.profile.to_dict(),
                    **run.info),
               run.out_dir / "run.json")
    write_table(curve, run.out_dir / "eval.csv")
    Checkpointer(run.out_dir / "checkpoints", 0, 0).clear()


def pretrain(domain: str, seed: int, profile: str | Profile, out_dir, progress: bool = True) -> pd.DataFrame:
    """Reward-free DIAYN pretraining on the domain's pretraining env; snapshots at the profile's frames."""
    profile = get_profile(profile) if isinstance(profile, str) else profile
    if domain not in envs.DOMAINS:
        raise ValueError(f"unknown domain {domain!r}; valid domains: {', '.join(envs.DOMAINS)}")
    task, cfg = envs.PRETRAIN_TASK[domain], profile.agent
    out_dir = Path(out_dir)
    check_writable(out_dir)
    rng = _seed_everything(seed)
    env, eval_env = envs.make_env(task, seed), envs.make_env(task, seed + 10_000)
    agent = DDPGAgent(env.obs_dim, env.action_dim, cfg, meta_dim=cfg.skill_dim, diayn=True, device=resolve_device())
    schedule = SkillSchedule("resample", cfg.skill_dim, cfg.skill_every, rng)
    eval_schedule = SkillSchedule("resample", cfg.skill_dim, cfg.skill_every, np.random.default_rng(seed + 10_000))
    run = Run("pretrain", task, "diayn", seed, profile, profile.pretrain_frames, out_dir, profile.snapshot_frames)

    def save_snapshot(frame: int, replay) -> None:
        snap = dict(domain=domain, task=task, obs_dim=env.obs_dim, action_dim=env.action_dim, frame=frame,
                    seed=seed, profile=profile.name, agent_config=profile.agent.__dict__,
                    actor=agent.actor.state_dict(), critic=agent.critic.state_dict(),
                    discriminator=agent.discriminator.state_dict())
        atomic_write(out_dir / f"snapshot_{frame}.pt", lambda tmp: torch.save(snap, tmp))

    curve, logged = train(run, env, eval_env, agent, schedule, eval_schedule, rng, save_snapshot, progress)
    _write_outputs(run, curve, logged)
    return logged


def load_snapshot(path, task: str, profile: Profile) -> dict:
    """Load a pretraining snapshot and check it fits `task` and `profile`; errors say what is wrong."""
    path = Path(path)
    if not path.exists():
        there = sorted(p.name for p in path.parent.glob("snapshot_*.pt")) if path.parent.exists() else []
        raise FileNotFoundError(
            f"pretraining snapshot {path} does not exist"
            + (f" (that folder has: {', '.join(there)})" if there else " (nor does any snapshot in its folder)")
            + ". Build it first, e.g. `make pretrain-" + envs.domain_of(task) + f" PROFILE={profile.name}`.")
    snap = torch.load(path, map_location="cpu", weights_only=False)
    domain = envs.domain_of(task)
    if snap["domain"] != domain:
        raise ValueError(f"snapshot {path} is of domain {snap['domain']!r}, but task {task!r} is of domain {domain!r}")
    if snap["agent_config"]["hidden_dim"] != profile.agent.hidden_dim:
        raise ValueError(f"snapshot {path} has hidden size {snap['agent_config']['hidden_dim']}, profile "
                         f"{profile.name!r} uses {profile.agent.hidden_dim}")
    return snap


def finetune(task: str, method: str, seed: int, profile: str | Profile, out_dir, snapshot=None,
             frames: int | None = None, progress: bool = True) -> pd.DataFrame:
    """Fine-tune on `task`'s reward with a Table 3.1 method; returns the eval curve (also in out_dir/eval.csv)."""
    # every check that can fail comes before any work
    profile = get_profile(profile) if isinstance(profile, str) else profile
    envs.domain_of(task)  # an unknown task fails here, before any work
    m: Method = get_method(method)
    cfg = profile.agent
    frames = profile.finetune_frames if frames is None else int(frames)
    snap = None
    if m.pretrained:
        if snapshot is None:
            raise ValueError(f"method {method!r} starts from a pretraining snapshot; pass snapshot=")
        snap = load_snapshot(snapshot, task, profile)
    out_dir = Path(out_dir)
    check_writable(out_dir)

    rng = _seed_everything(seed)
    env, eval_env = envs.make_env(task, seed), envs.make_env(task, seed + 10_000)
    if snap is not None and snap["obs_dim"] != env.obs_dim:
        raise ValueError(f"snapshot {snapshot} expects observations of size {snap['obs_dim']}, {task} gives {env.obs_dim}")
    head = m.make_head(env.obs_dim, cfg.skill_dim, cfg.hidden_dim)
    agent = DDPGAgent(env.obs_dim, env.action_dim, cfg, meta_dim=m.meta_dim(cfg.skill_dim), head=head,
                      device=resolve_device())
    run = Run("finetune", task, method, seed, profile, frames, out_dir)
    if snap is not None:
        # As URLB: the pretrained actor and critic trunk carry over; the Q heads start fresh.
        agent.actor.load_state_dict(snap["actor"])
        trunk = {k[len("trunk."):]: v for k, v in snap["critic"].items() if k.startswith("trunk.")}
        agent.critic.trunk.load_state_dict(trunk)
        agent.critic_target.load_state_dict(agent.critic.state_dict())
        if m.name == "diayn_ctrl":
            agent.head.g.load_state_dict(snap["discriminator"])
        agent.build_optimisers()  # fresh Adam state for the loaded weights
        run.info["snapshot"] = str(snapshot)
        run.info["snapshot_frame"] = snap["frame"]

    fixed = None
    if m.skill_schedule == "best":
        fixed = select_best_skill(agent, eval_env, cfg.skill_dim, profile.orig_diayn_select_episodes, run)
    schedule = SkillSchedule(m.skill_schedule, cfg.skill_dim, cfg.skill_every, rng, fixed)
    eval_schedule = SkillSchedule(m.skill_schedule, cfg.skill_dim, cfg.skill_every,
                                  np.random.default_rng(seed + 10_000), fixed)
    curve, logged = train(run, env, eval_env, agent, schedule, eval_schedule, rng, progress=progress)
    _write_outputs(run, curve, logged)
    return curve


def select_best_skill(agent: DDPGAgent, env, skill_dim: int, episodes: int, run: Run) -> int:
    """Original DIAYN: evaluate every skill on the task reward and keep the best.

    These steps are not counted in the run's frames (as in the thesis); run.json records them.
    """
    returns = []
    for k in range(skill_dim):
        returns.append(float(evaluate(env, agent, SkillSchedule("best", skill_dim, 0, None, k), episodes).mean()))
    best = int(np.argmax(returns))
    run.info["skill_selection"] = dict(returns=returns, best=best,
                                       uncounted_frames=skill_dim * episodes * env.episode_length)
    return best
