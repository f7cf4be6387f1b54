"""Acting without learning: evaluation episodes of a policy, and the uniform random policy baseline."""

from __future__ import annotations

import numpy as np

from paperlib.rl import envs
from paperlib.rl.skills import NoSkill, Schedule


def eval_seed(seed: int) -> int:
    """The seed of a run's evaluation env and generators, apart from its training ones."""
    return seed + 10_000


def evaluate(env, agent, schedule: Schedule, episodes: int) -> np.ndarray:
    """Returns of `episodes` episodes acting with the mean action (no exploration noise)."""
    returns = []
    schedule.evaluation_start()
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


class UniformRandom:
    """The random baseline as an `evaluate` agent: uniform actions in [-1, 1]."""

    def __init__(self, action_dim: int, rng: np.random.Generator):
        self.action_dim, self.rng = action_dim, rng

    def act(self, obs, meta, explore: bool) -> np.ndarray:
        return self.rng.uniform(-1, 1, self.action_dim).astype(np.float32)


def random_policy_returns(task: str, seed: int, episodes: int) -> dict:
    """Returns of uniform random actions on `task`: the floor beside the zero-shot returns."""
    env = envs.make_env(task, seed)
    returns = evaluate(env, UniformRandom(env.action_dim, np.random.default_rng(seed)), NoSkill(), episodes)
    return dict(task=task, returns=[float(r) for r in returns], mean=float(returns.mean()))
