"""One training loop for both phases: reward-free pretraining (DIAYN, or a contrastive objective) and fine-tuning on a task reward."""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from . import checkpoint, envs, fingerprint, paths
from .agents import DDPGAgent, resolve_device
from .checkpoint import Checkpointer, check_disk_space, check_writable
from .config import Profile, get_profile
from .methods import Method, get_method
from .replay import ReplayBuffer
from .results import atomic_write, code_version, machine, write_json, write_table
from .rollouts import eval_seed, evaluate
from .skills import FixedSkill, Schedule, UniformOneHot, one_hot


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
    fingerprint: dict = field(default_factory=dict)  # run_fingerprint(): settings, code digest
    info: dict = field(default_factory=dict)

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


def progress_bar(**kwargs):
    """A live widget in JupyterLab; text lines where PAPERLIB_PROGRESS=text (the DAG's logs, for tail -f)."""
    if os.environ.get("PAPERLIB_PROGRESS") == "text":
        from tqdm import tqdm
    else:
        from tqdm.auto import tqdm
    return tqdm(**kwargs)


class RunInterrupted(KeyboardInterrupt):
    """A stop asked for by SIGTERM/SIGINT/SIGUSR1, after a checkpoint was written: re-run to resume."""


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
):
    """The loop both phases share. Returns (eval curve, training metrics) as tables.

    Resumes from the newest valid checkpoint in run.out_dir/checkpoints when there is one. Checkpoints
    are taken at episode ends, before the reset: restoring every generator there makes the resumed run
    draw exactly what the uninterrupted one would have.
    """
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
    curve, logged, frame, elapsed = [], [], 0, 0.0
    # the commit the run starts from (a resumed run keeps its first start's): HEAD may move while it runs
    run.info.setdefault("code", code_version())

    state = ckpt.newest_valid(log=lambda m: print(m, flush=True))
    if state is not None:
        try:
            checkpoint.load_agent_state(agent, state["agent"])
        except (RuntimeError, KeyError, ValueError) as e:  # other layer names or shapes
            raise RuntimeError(
                f"{run.label}: the checkpoint in {ckpt.folder} (frame "
                f"{state['frame']}) does not fit this agent: it was written by another version of paperlib or "
                f"another config ({type(e).__name__}: {' '.join(str(e).split())[:300]}). It is left as it is; delete "
                f"{ckpt.folder} to start this run afresh."
            ) from e
        if run.fingerprint and state.get("fingerprint", {}).get("digest") != run.fingerprint["digest"]:
            then = state.get("fingerprint") or {}
            diff = fingerprint.differences(then.get("settings", {}), run.fingerprint["settings"])
            changed = [
                m
                for m, d in run.fingerprint["code"]["modules"].items()
                if then.get("code", {}).get("modules", {}).get(m) != d
            ]
            raise RuntimeError(
                f"{run.label}: the checkpoint in {ckpt.folder} (frame "
                f"{state['frame']}) was written under other settings or code, and resuming would mix two versions in "
                f"one result. Settings: {'; '.join(diff) or 'the same'}. Code changed in: {', '.join(changed) or 'none'}"
                f". It is left as it is; delete {ckpt.folder} to start this run afresh."
            )
        trained_from = state.get("info", {}).get("snapshot_sha256")
        if trained_from != run.info.get("snapshot_sha256"):
            raise RuntimeError(
                f"{run.label}: the checkpoint in {ckpt.folder} (frame {state['frame']}) was trained from another "
                f"pretraining snapshot than {run.info.get('snapshot')} is now (it was made again since), and "
                f"resuming would mix two in one result. It is left as it is; delete {ckpt.folder} to start this "
                f"run afresh."
            )
        replay.load_state_dict(state["replay"])
        checkpoint.set_rng_state(rng, state["rng"])
        checkpoint.set_rng_state(eval_schedule.rng, state["eval_rng"])
        torch.set_rng_state(state["torch_rng"])
        env.set_rng_state(state["env_rng"])
        eval_env.set_rng_state(state["eval_env_rng"])
        curve, logged, frame, elapsed = state["curve"], state["logged"], state["frame"], state["elapsed"]
        run.info.update(state["info"])
    here = machine()  # a run resumed elsewhere lists each machine it ran on
    run.info["machines"] = [*(m for m in run.info.get("machines", []) if m != here), here]
    start = time.perf_counter() - elapsed

    def record_eval(frame):
        returns = evaluate(eval_env, agent, eval_schedule, p.eval_episodes)
        curve.append(
            dict(
                **run.tags(),
                frame=frame,
                episode_return=float(returns.mean()),
                return_std=float(returns.std()),
                episodes=len(returns),
                wall_s=round(time.perf_counter() - start, 2),
            )
        )
        return curve[-1]["episode_return"]

    def save_checkpoint(frame):
        ckpt.save(
            frame,
            dict(
                complete=True,
                frame=frame,
                elapsed=time.perf_counter() - start,
                curve=curve,
                logged=logged,
                fingerprint=run.fingerprint,
                info=run.info,
                agent=checkpoint.agent_state(agent),
                replay=replay.state_dict(),
                rng=checkpoint.rng_state(rng),
                eval_rng=checkpoint.rng_state(eval_schedule.rng),
                torch_rng=torch.get_rng_state(),
                env_rng=env.get_rng_state(),
                eval_env_rng=eval_env.get_rng_state(),
            ),
        )

    bar = progress_bar(
        total=run.frames,
        initial=frame,
        desc=f"{run.phase} {run.task} {run.method} s{run.seed}",
        disable=not progress,
        mininterval=10,
        smoothing=0.05,
    )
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
            replay.add(obs, action, ts.reward, ts.discount, ts.observation, meta, env.physics_state(), last=ts.last())

            if frame >= p.seed_frames and frame % cfg.update_every == 0:
                metrics = agent.learn(replay, rng)
                if (frame // cfg.update_every) % log_every == 0:
                    row = {k: float(v) for k, v in metrics.items()}
                    bad = [k for k, v in row.items() if not math.isfinite(v)]
                    if bad:
                        raise FloatingPointError(
                            f"{run.label}: non-finite {', '.join(bad)} "
                            f"at frame {frame}; stopped. Outputs already written in {run.out_dir} are kept."
                        )
                    logged.append(dict(frame=frame, fps=(frame + 1) / (time.perf_counter() - start), **row))
            frame += 1
            bar.update(1)
            if on_snapshot is not None and frame in run.snapshot_frames:
                on_snapshot(frame, replay)
            if ts.last():
                if frame < run.frames and ckpt.due(frame):
                    save_checkpoint(frame)
                    if ckpt.stop_requested:
                        raise RunInterrupted(
                            f"stopped by {ckpt.stop_requested} at frame {frame}; checkpoint "
                            f"written in {ckpt.folder}: run the same command again to resume"
                        )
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


def seed_everything(seed: int) -> np.random.Generator:
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


def write_outputs(run: Run, curve: pd.DataFrame, logged: pd.DataFrame) -> None:
    # eval.csv is written last: a run that has it finished; then its checkpoints are no longer needed
    write_table(logged, run.out_dir / "metrics.csv")
    write_json(
        dict(
            **run.tags(),
            frames=run.frames,
            fingerprint=run.fingerprint,
            profile_settings=run.profile.to_dict(),
            **run.info,
        ),
        run.out_dir / "run.json",
    )
    write_table(curve, run.out_dir / "eval.csv")
    Checkpointer(run.out_dir / "checkpoints", 0, 0).clear()


# ---- what a run reads: its settings, fingerprinted with its code -----------------------------------
RUN_SETTINGS = ("replay_capacity", "seed_frames", "eval_every", "eval_episodes")


def pretrain_settings(profile: Profile, algorithm) -> dict:
    """The settings a pretraining run reads (the rest of the profile cannot change its result)."""
    return dict(
        algorithm=algorithm.name,
        **algorithm.settings(profile),
        **{k: getattr(profile, k) for k in RUN_SETTINGS},
        pretrain_frames=profile.pretrain_frames,
        snapshot_frames=list(algorithm.snapshot_frames(profile)),
    )


def finetune_settings(profile: Profile, method: Method, frames: int, snapshot_frame: int) -> dict:
    """The settings a fine-tuning run reads: the agent's, the run's, its method's definition and the frame of
    the pretraining snapshot it starts from (0: none)."""
    return dict(
        agent=dataclasses.asdict(profile.agent),
        **{k: getattr(profile, k) for k in RUN_SETTINGS},
        **{k: getattr(profile, k) for k in method.skills.profile_settings},
        frames=frames,
        snapshot_frame=snapshot_frame,
        method=method.definition(),
    )


def run_fingerprint(settings: dict, code_modules) -> dict:
    """settings + the digest of the code that trains the run: what a checkpoint, snapshot and Make target carry."""
    code = fingerprint.code(code_modules)
    return dict(digest=fingerprint.digest([settings, code["digest"]]), settings=settings, code=code)


# The code a DIAYN or fine-tuning run executes (the contrastive algorithm adds its own module).
TRAINING_CODE = ("training",)


# ---- pretraining: one entry point, the algorithm is what differs ----------------------------------
class DIAYN:
    """Reward-free DIAYN on a DDPG agent: a uniform one-hot skill, resampled every `skill_every` steps."""

    name = "diayn"
    code_modules = TRAINING_CODE

    def adjust(self, profile: Profile) -> Profile:
        return profile

    def settings(self, profile: Profile) -> dict:
        return dict(agent=dataclasses.asdict(profile.agent))

    def snapshot_frames(self, profile: Profile) -> tuple[int, ...]:
        return profile.snapshot_frames

    def make_agent(self, env, profile: Profile):
        cfg = profile.agent
        return DDPGAgent(env.obs_dim, env.action_dim, cfg, meta_dim=cfg.skill_dim, diayn=True, device=resolve_device())

    def schedules(self, profile: Profile, rng, eval_rng):
        cfg = profile.agent
        return UniformOneHot(cfg.skill_dim, cfg.skill_every, rng), UniformOneHot(
            cfg.skill_dim, cfg.skill_every, eval_rng
        )

    def snapshot(self, agent, replay, frame: int, seed: int) -> dict:
        return dict(
            agent_config=dataclasses.asdict(agent.cfg),
            actor=agent.actor.state_dict(),
            critic=agent.critic.state_dict(),
            discriminator=agent.discriminator.state_dict(),
        )


def pretrain(
    domain: str, seed: int, profile: str | Profile, out_dir, progress: bool = True, algorithm=None
) -> pd.DataFrame:
    """Reward-free pretraining on the domain's pretraining env (DIAYN by default, or a contrastive
    objective: contrastive_agent.ContrastivePretraining); snapshots at the algorithm's snapshot frames.
    Returns the training metrics table."""
    algorithm = algorithm or DIAYN()
    profile = algorithm.adjust(get_profile(profile) if isinstance(profile, str) else profile)
    if domain not in envs.DOMAINS:
        raise ValueError(f"unknown domain {domain!r}; valid domains: {', '.join(envs.DOMAINS)}")
    task = envs.PRETRAIN_TASK[domain]
    out_dir = Path(out_dir)
    check_writable(out_dir)
    fp = run_fingerprint(pretrain_settings(profile, algorithm), algorithm.code_modules)
    rng = seed_everything(seed)
    env, eval_env = envs.make_env(task, seed), envs.make_env(task, eval_seed(seed))
    agent = algorithm.make_agent(env, profile)
    schedule, eval_schedule = algorithm.schedules(profile, rng, np.random.default_rng(eval_seed(seed)))
    run = Run(
        "pretrain",
        task,
        algorithm.name,
        seed,
        profile,
        profile.pretrain_frames,
        out_dir,
        algorithm.snapshot_frames(profile),
        fingerprint=fp,
    )

    def save_snapshot(frame: int, replay) -> None:
        snap = dict(
            domain=domain,
            task=task,
            obs_dim=env.obs_dim,
            action_dim=env.action_dim,
            frame=frame,
            seed=seed,
            profile=profile.name,
            settings=fp["settings"],
            fingerprint=fp["digest"],
            **algorithm.snapshot(agent, replay, frame, seed),
        )
        atomic_write(paths.snapshot_path_in(out_dir, frame), lambda tmp: torch.save(snap, tmp))

    curve, logged = train(run, env, eval_env, agent, schedule, eval_schedule, rng, save_snapshot, progress)
    write_outputs(run, curve, logged)
    return logged


# ---- fine-tuning ---------------------------------------------------------------------------------
def load_snapshot(path, task: str, profile: Profile, algorithm=None) -> dict:
    """Load a pretraining snapshot and check it fits `task` and `profile`; errors say what is wrong
    and which `make` target rebuilds it."""
    algorithm = algorithm or DIAYN()
    path = Path(path)
    domain = envs.domain_of(task)
    rebuild = f"`make pretrain-{domain} PROFILE={profile.name}`"
    if not path.exists():
        there = sorted(p.name for p in path.parent.glob("snapshot_*.pt")) if path.parent.exists() else []
        raise FileNotFoundError(
            f"pretraining snapshot {path} does not exist"
            + (f" (that folder has: {', '.join(there)})" if there else " (nor does any snapshot in its folder)")
            + f". Build it first, e.g. {rebuild}."
        )
    try:
        snap = torch.load(path, map_location="cpu", weights_only=False)
        if not isinstance(snap, dict) or "domain" not in snap:
            raise ValueError("not a pretraining snapshot")
    except Exception as e:  # truncated, corrupted or foreign file
        raise ValueError(
            f"pretraining snapshot {path} is damaged and cannot be read ({type(e).__name__}: "
            f"{' '.join(str(e).split())[:200]}). Delete it and rebuild it with {rebuild}."
        ) from e
    if snap["domain"] != domain:
        raise ValueError(f"snapshot {path} is of domain {snap['domain']!r}, but task {task!r} is of domain {domain!r}")
    expected = pretrain_settings(profile, algorithm)
    if "settings" not in snap:
        raise ValueError(
            f"snapshot {path} records no settings (written by an older paperlib); rebuild it with {rebuild}"
        )
    diff = fingerprint.differences(snap["settings"], expected)
    if diff:
        raise ValueError(
            f"snapshot {path} was pretrained under other settings than profile {profile.name!r} "
            f"now has: {'; '.join(diff)}. Rebuild it with {rebuild}."
        )
    return snap


def finetune_agent(
    task: str, method: str | Method, snapshot: dict | None, profile: str | Profile, device: str | None = None
) -> DDPGAgent:
    """The agent that fine-tunes `method` on `task`: its head, its meta width, and the weights it starts
    from (`snapshot`, a loaded pretraining snapshot, for the pretrained methods; None otherwise)."""
    profile = get_profile(profile) if isinstance(profile, str) else profile
    m = get_method(method) if isinstance(method, str) else method
    cfg = profile.agent
    obs_dim, action_dim = envs.dims(task)
    if m.pretrained and snapshot is None:
        raise ValueError(f"method {m.name!r} starts from a pretraining snapshot; pass one")
    if snapshot is not None and snapshot["obs_dim"] != obs_dim:
        raise ValueError(f"the snapshot expects observations of size {snapshot['obs_dim']}, {task} gives {obs_dim}")
    agent = DDPGAgent(
        obs_dim,
        action_dim,
        cfg,
        meta_dim=m.meta_dim(cfg.skill_dim),
        head=m.make_head(obs_dim, cfg.skill_dim, cfg.hidden_dim),
        device=device or resolve_device(),
    )
    if m.pretrained:
        m.start_from(agent, snapshot)
        agent.build_optimisers()  # fresh Adam state for the loaded weights
    return agent


def finetune(
    task: str,
    method: str,
    seed: int,
    profile: str | Profile,
    out_dir,
    snapshot=None,
    frames: int | None = None,
    progress: bool = True,
) -> pd.DataFrame:
    """Fine-tune on `task`'s reward with a Table 3.1 method; returns the eval curve (also in out_dir/eval.csv)."""
    # every check that can fail comes before any work
    profile = get_profile(profile) if isinstance(profile, str) else profile
    envs.domain_of(task)  # an unknown task fails here, before any work
    m: Method = get_method(method)
    frames = profile.finetune_frames if not frames else int(frames)
    snap = None
    if m.pretrained:
        if snapshot is None:
            raise ValueError(f"method {method!r} starts from a pretraining snapshot; pass snapshot=")
        snap = load_snapshot(snapshot, task, profile)
    out_dir = Path(out_dir)
    check_writable(out_dir)
    fp = run_fingerprint(finetune_settings(profile, m, frames, snap["frame"] if snap else 0), TRAINING_CODE)

    rng = seed_everything(seed)
    env, eval_env = envs.make_env(task, seed), envs.make_env(task, eval_seed(seed))
    agent = finetune_agent(task, m, snap, profile)
    run = Run(
        "finetune",
        task,
        method,
        seed,
        profile,
        frames,
        out_dir,
        snapshot_frame=snap["frame"] if snap else 0,
        fingerprint=fp,
    )
    if snap is not None:
        run.info["snapshot"] = str(snapshot)
        run.info["snapshot_fingerprint"] = snap.get("fingerprint")
        # its bytes: a snapshot made again under the same settings and code has the same fingerprint
        run.info["snapshot_sha256"] = hashlib.sha256(Path(snapshot).read_bytes()).hexdigest()

    def best_skill() -> int:
        return select_best_skill(agent, eval_env, profile.agent.skill_dim, profile.orig_diayn_select_episodes, run)

    schedule, eval_schedule = m.skills.schedules(
        profile.agent.skill_dim, profile.agent.skill_every, rng, np.random.default_rng(eval_seed(seed)), best_skill
    )
    curve, logged = train(run, env, eval_env, agent, schedule, eval_schedule, rng, progress=progress)
    write_outputs(run, curve, logged)
    return curve


def select_best_skill(agent: DDPGAgent, env, skill_dim: int, episodes: int, run: Run) -> int:
    """Original DIAYN: evaluate every skill on the task reward and keep the best.

    These steps are not counted in the run's frames (as in the thesis); run.json records them.
    """
    returns = []
    for k in range(skill_dim):
        returns.append(float(evaluate(env, agent, FixedSkill(one_hot(k, skill_dim)), episodes).mean()))
    best = int(np.argmax(returns))
    run.info["skill_selection"] = dict(
        returns=returns, best=best, uncounted_frames=skill_dim * episodes * env.episode_length
    )
    return best
