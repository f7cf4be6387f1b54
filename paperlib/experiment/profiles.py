"""Every hyperparameter in one place: the agent's settings and the run profiles, as data."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from paperlib.rl.hyperparameters import AgentConfig, ContrastiveConfig


@dataclass(frozen=True)
class Resources:
    """What one run of a profile asks a cluster for (LAUNCH=slurm); the time limit follows its frames."""

    cpus: int = 1
    mem_gb: int = 4
    gpus: int = 0
    frames_per_second: float = 100.0  # a cautious estimate of the run's speed on that hardware
    min_minutes: int = 10

    def time_limit_minutes(self, frames: int) -> int:
        # twice the estimate (evaluation, start-up, a slow node), never under min_minutes
        return max(self.min_minutes, int(2 * frames / self.frames_per_second / 60) + 1)


@dataclass(frozen=True)
class Profile:
    """How big the runs are. A profile changes numbers; its agent's fused_adam and precision also switch code paths."""

    name: str
    agent: AgentConfig
    replay_capacity: int
    seed_frames: int  # uniform random actions and no updates, at the start of every run
    pretrain_frames: int
    snapshot_frames: tuple[int, ...]  # pretraining snapshots; the last one is what fine-tuning loads
    finetune_frames: int
    long_finetune_frames: int  # figure 4.3
    eval_every: int
    eval_episodes: int
    seeds: tuple[int, ...]
    orig_diayn_select_episodes: int  # episodes per skill when `orig_diayn` picks its skill
    bootstrap_reps: int  # rliable's stratified-bootstrap repetitions (figure 4.4)
    # checkpoints of runs in progress, written at the first episode end past either interval
    checkpoint_every_frames: int
    checkpoint_every_seconds: float
    contrastive: ContrastiveConfig = ContrastiveConfig()
    resources: Resources = Resources()
    description: str = ""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


PROFILES: dict[str, Profile] = {
    "tiny": Profile(
        name="tiny",
        agent=AgentConfig(hidden_dim=32, batch_size=32),
        replay_capacity=20_000,
        seed_frames=200,
        pretrain_frames=1_000,
        snapshot_frames=(500, 1_000),
        finetune_frames=1_000,
        long_finetune_frames=1_500,
        eval_every=500,
        eval_episodes=1,
        seeds=(0,),
        orig_diayn_select_episodes=1,
        bootstrap_reps=50,
        checkpoint_every_frames=1_000,
        checkpoint_every_seconds=60,
        contrastive=ContrastiveConfig(z_dim=8, hidden_dim=32, batch_size=32, reward_samples=500),
        resources=Resources(cpus=1, mem_gb=2, frames_per_second=200),
        description="CI: every code path of the DAG in minutes on 2 CPU cores; numbers mean nothing",
    ),
    "small": Profile(
        name="small",
        agent=AgentConfig(hidden_dim=256, batch_size=256, fused_adam=True),  # bf16 does not pay at 256 on CPU
        replay_capacity=200_000,
        seed_frames=2_000,
        pretrain_frames=50_000,
        snapshot_frames=(25_000, 50_000),
        finetune_frames=10_000,
        long_finetune_frames=30_000,
        eval_every=2_000,
        eval_episodes=5,
        seeds=(0, 1),
        orig_diayn_select_episodes=1,
        bootstrap_reps=2_000,
        checkpoint_every_frames=10_000,
        checkpoint_every_seconds=300,
        contrastive=ContrastiveConfig(z_dim=32, hidden_dim=256, batch_size=256, reward_samples=5_000),
        resources=Resources(cpus=1, mem_gb=4, frames_per_second=150),
        description="laptop: real but smaller runs (2 cores, a few hours for every figure)",
    ),
    "paper": Profile(
        name="paper",
        agent=AgentConfig(precision="bf16", fused_adam=True),
        replay_capacity=1_000_000,
        seed_frames=4_000,
        pretrain_frames=2_000_000,
        snapshot_frames=(100_000, 500_000, 1_000_000, 2_000_000),
        finetune_frames=100_000,
        long_finetune_frames=2_000_000,
        eval_every=10_000,
        eval_episodes=10,
        seeds=(0, 1, 2),
        orig_diayn_select_episodes=1,
        bootstrap_reps=50_000,
        checkpoint_every_frames=50_000,
        checkpoint_every_seconds=600,
        contrastive=ContrastiveConfig(precision="bf16"),
        resources=Resources(cpus=4, mem_gb=32, gpus=1, frames_per_second=100),
        description="thesis Table A.2 exactly; meant for a GPU",
    ),
}


# `medium`: URLB's fine-tuning protocol (seed frames, 100k frames, eval every 10k x 10) with the `small`
# networks (and the rest of `small`), on a laptop: the walker experiment, and the 12 tasks over several sessions.
PROFILES["medium"] = dataclasses.replace(
    PROFILES["small"],
    name="medium",
    replay_capacity=1_000_000,  # URLB's; a run never holds more than its own frames
    seed_frames=4_000,
    pretrain_frames=300_000,
    snapshot_frames=(100_000, 300_000),
    finetune_frames=100_000,
    long_finetune_frames=100_000,  # figure 4.3 at medium is not sized; its runs are the 100k ones
    eval_every=10_000,
    eval_episodes=10,
    seeds=(0, 1, 2, 3, 4),  # rliable: fewer than 5 runs a task and which method is ahead flips often
    checkpoint_every_frames=50_000,
    checkpoint_every_seconds=600,
    resources=Resources(cpus=1, mem_gb=6, frames_per_second=150),
    description="laptop: URLB's fine-tuning protocol (100k frames after 300k pretraining) with the small networks, "
    "5 seeds: on 2 cores a pretraining takes 67-86 min and a fine-tuning 15-17 min (AMD EPYC, AVX2), so the 12 "
    "tasks' 195 runs take about 32 hours, 2.5 times the 13 measured at 2 seeds",
)
PROFILES = {k: PROFILES[k] for k in ("tiny", "small", "medium", "paper")}  # the order the errors list them


def get_profile(name: str) -> Profile:
    """The named profile, or a ValueError that lists the valid names."""
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown profile {name!r}; valid profiles: {', '.join(PROFILES)}") from None


def short_number(n: int) -> str:
    """A frame count as a reader says it: 300k, 2M, 1.5k, 500."""
    for unit, size in (("M", 1_000_000), ("k", 1_000)):
        if n >= size:
            return f"{n / size:.3g}{unit}"
    return str(n)


def scale(profile: Profile, finetune_frames=None, seeds: int | None = None, thesis_finetune_frames: int = 0) -> str:
    """A figure's scale beside the thesis's (Table A.2, the `paper` profile), as every caption states it:
    'pretraining 300k · fine-tuning 100k · width 256 · batch 256 · 2 seeds (thesis: 2M · 100k · 1024 · 1024 · 3)'.
    `finetune_frames`: the figure's fine-tuning budgets (default the profile's); `seeds`: its seed count;
    `thesis_finetune_frames`: the thesis's fine-tuning length for that figure (default Table A.2's, 100k)."""
    thesis = PROFILES["paper"]

    def line(p: Profile, budgets, n: int) -> list[str]:
        return [short_number(p.pretrain_frames), "/".join(map(short_number, budgets)), str(p.agent.hidden_dim),
                str(p.agent.batch_size), str(n)]  # fmt: skip

    ours = line(profile, sorted(set(finetune_frames or [profile.finetune_frames])), seeds or len(profile.seeds))
    theirs = line(thesis, [thesis_finetune_frames or thesis.finetune_frames], len(thesis.seeds))
    names = ("pretraining", "fine-tuning", "width", "batch", "seeds")
    return (
        " · ".join(f"{k} {v}" if k != "seeds" else f"{v} seed{'s' * (v != '1')}" for k, v in zip(names, ours))
        + f" (thesis: {' · '.join(theirs)})"
    )


def with_agent(profile: Profile, **changes) -> Profile:
    """A copy of `profile` with some agent settings changed (benchmarks, tests)."""
    return dataclasses.replace(profile, agent=dataclasses.replace(profile.agent, **changes))
