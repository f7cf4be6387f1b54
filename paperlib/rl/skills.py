"""Skill schedules: the meta (skill vector) a run acts with, step by step; numpy only."""

from __future__ import annotations

import numpy as np


def one_hot(k: int, skill_dim: int) -> np.ndarray:
    z = np.zeros(skill_dim, np.float32)
    z[k] = 1.0
    return z


class Schedule:
    """The meta to act with: `evaluation_start()` as an evaluation (a set of episodes) begins,
    `episode_start()` at each reset, `after_step(t)` after step t of an episode.

    `rng` is the generator it draws from (None if it draws nothing); checkpoints save its state.
    """

    rng: np.random.Generator | None = None

    def __init__(self):
        self.meta = self.draw()

    def draw(self) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def evaluation_start(self) -> None:
        pass

    def episode_start(self) -> np.ndarray:
        self.meta = self.draw()
        return self.meta

    def after_step(self, steps_in_episode: int) -> np.ndarray:
        return self.meta


class NoSkill(Schedule):
    """No meta at all (DDPG, the fusion heads, the random policy)."""

    def draw(self) -> np.ndarray:
        return np.zeros(0, np.float32)


class FixedSkill(Schedule):
    """The same vector throughout: one skill's one-hot, or an inferred z_r."""

    def __init__(self, meta):
        self.fixed = np.asarray(meta, np.float32)
        super().__init__()

    def draw(self) -> np.ndarray:
        return self.fixed


class UniformOneHot(Schedule):
    """DIAYN: a uniform one-hot skill, redrawn at episode start and every `every` steps."""

    def __init__(self, skill_dim: int, every: int, rng: np.random.Generator):
        self.skill_dim, self.every, self.rng = skill_dim, every, rng
        super().__init__()

    def draw(self) -> np.ndarray:
        return one_hot(int(self.rng.integers(self.skill_dim)), self.skill_dim)

    def after_step(self, steps_in_episode: int) -> np.ndarray:
        if steps_in_episode % self.every == 0:
            self.meta = self.draw()
        return self.meta


class UniformOneHotPerEvaluation(UniformOneHot):
    """URLB's evaluation of DIAYN fine-tuning (its finetune.py, `eval()`): one uniform one-hot skill drawn as
    an evaluation starts, held for every episode and step of it."""

    def __init__(self, skill_dim: int, rng: np.random.Generator):
        super().__init__(skill_dim, 0, rng)

    def evaluation_start(self) -> None:
        self.meta = self.draw()

    def episode_start(self) -> np.ndarray:
        return self.meta

    def after_step(self, steps_in_episode: int) -> np.ndarray:
        return self.meta


class UniformSphere(Schedule):
    """Method B (Algorithm 1): z uniform on the sphere of radius sqrt(dim), drawn at episode start."""

    def __init__(self, dim: int, rng: np.random.Generator):
        self.dim, self.rng = dim, rng
        super().__init__()

    def draw(self) -> np.ndarray:
        z = self.rng.standard_normal(self.dim)
        return (z * np.sqrt(self.dim) / np.linalg.norm(z)).astype(np.float32)
