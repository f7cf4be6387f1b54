"""In-memory replay buffer: n-step transitions with the skill ("meta") and physics state of each step."""
from __future__ import annotations

import numpy as np


class ReplayBuffer:
    """A ring of transitions (s, a, r, discount, s', meta, physics state of s').

    Transitions are numbered globally in the order they were added; transition g lives in slot
    g % capacity. Each remembers the global number of the first transition of its episode, and
    an episode's last transition is known once the episode ends (while it runs, the newest one
    stands in). That is all n-step returns and future-state sampling need, vectorised, and it
    stays right when the ring wraps: look-ahead only ever reaches newer transitions.

    `discount` is the environment's: 0 at a true terminal, 1 otherwise (a time limit is not a
    terminal, so the n-step target bootstraps from the last next-state there).
    """

    def __init__(self, capacity: int, obs_dim: int, action_dim: int, meta_dim: int, physics_dim: int = 0):
        self.capacity = int(capacity)
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.action = np.zeros((capacity, action_dim), np.float32)
        self.reward = np.zeros(capacity, np.float32)
        self.discount = np.zeros(capacity, np.float32)
        self.meta = np.zeros((capacity, meta_dim), np.float32)
        # float64: rewards are recomputed from these and must equal what the env returned
        self.physics = np.zeros((capacity, physics_dim), np.float64)
        self.episode_start = np.zeros(capacity, np.int64)
        self.episode_end = np.zeros(capacity, np.int64)  # global index of the episode's last transition
        self.total = 0  # transitions ever added
        self._current_start = 0
        self._open = False  # an episode is being written

    def __len__(self) -> int:
        return min(self.total, self.capacity)

    def add(self, obs, action, reward, discount, next_obs, meta, physics=None, last: bool = False) -> None:
        """Store one transition; `last` marks the final transition of its episode."""
        if not self._open:
            self._current_start = self.total
            self._open = True
        i = self.total % self.capacity
        self.obs[i] = obs
        self.action[i] = action
        self.reward[i] = reward
        self.discount[i] = discount
        self.next_obs[i] = next_obs
        self.meta[i] = meta
        if physics is not None:
            self.physics[i] = physics
        self.episode_start[i] = self._current_start
        self.episode_end[i] = np.iinfo(np.int64).max
        self.total += 1
        if last:
            first = max(self._current_start, self.total - self.capacity)
            idx = np.arange(first, self.total) % self.capacity
            self.episode_end[idx] = self.total - 1
            self._open = False

    def _last_of_episode(self, g: np.ndarray) -> np.ndarray:
        return np.minimum(self.episode_end[g % self.capacity], self.total - 1)

    def _sample_global(self, rng: np.random.Generator, n: int) -> np.ndarray:
        if self.total == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        oldest = max(0, self.total - self.capacity)
        return rng.integers(oldest, self.total, size=n)

    def sample(self, rng: np.random.Generator, batch_size: int, nstep: int, gamma: float) -> dict:
        """A batch of n-step transitions as numpy arrays.

        reward = sum_k gamma^k r_{t+k} (stopping at a terminal), discount = gamma^m * prod(discount)
        over the m <= nstep steps actually taken within the episode; next_obs = s_{t+m}.
        """
        g = self._sample_global(rng, batch_size)
        steps = np.minimum(nstep, self._last_of_episode(g) - g + 1)  # m, >= 1
        k = np.arange(nstep)
        within = k[None, :] < steps[:, None]  # [B, n]
        slots = (g[:, None] + np.minimum(k[None, :], steps[:, None] - 1)) % self.capacity
        disc = np.where(within, self.discount[slots], 1.0)
        # reward k counts only if no terminal came before it: prod of the discounts before k
        alive_before = np.cumprod(np.concatenate([np.ones((batch_size, 1)), disc[:, :-1]], 1), 1)
        reward = (np.where(within, self.reward[slots], 0.0) * alive_before * gamma ** k).sum(1)
        discount = np.prod(disc, 1) * gamma ** steps
        i = g % self.capacity
        last = slots[np.arange(batch_size), steps - 1]
        return dict(
            obs=self.obs[i],
            action=self.action[i],
            reward=reward.astype(np.float32),
            discount=discount.astype(np.float32),
            next_obs=self.next_obs[last],
            meta=self.meta[i],
            next_meta=self.meta[last],
        )

    def sample_future(self, rng: np.random.Generator, batch_size: int, gamma: float) -> dict:
        """(s_t, a_t, meta_t, s_{t+k}) with k ~ Geometric(1 - gamma) >= 1 from the same episode.

        A k that runs past the episode's end is cut to the episode's last next-state.
        """
        g = self._sample_global(rng, batch_size)
        k = rng.geometric(1.0 - gamma, size=batch_size)
        future = np.minimum(g + k - 1, self._last_of_episode(g))
        i = g % self.capacity
        return dict(
            obs=self.obs[i],
            action=self.action[i],
            meta=self.meta[i],
            future_obs=self.next_obs[future % self.capacity],
            k=k,
        )

    def sample_states(self, rng: np.random.Generator, n: int) -> dict:
        """Next-states and their physics states, drawn uniformly from the buffer (ρ)."""
        g = self._sample_global(rng, n) % self.capacity
        return dict(next_obs=self.next_obs[g], physics=self.physics[g])

    # -- checkpoints --------------------------------------------------------------------------------
    _ARRAYS = ("obs", "next_obs", "action", "reward", "discount", "meta", "physics", "episode_start", "episode_end")

    @property
    def nbytes(self) -> int:
        return sum(getattr(self, k).nbytes for k in self._ARRAYS)

    def state_dict(self) -> dict:
        n = len(self)  # only the filled slots
        return dict(total=self.total, current_start=self._current_start, open=self._open,
                    **{k: getattr(self, k)[:n].copy() for k in self._ARRAYS})

    def load_state_dict(self, state: dict) -> None:
        n = min(state["total"], self.capacity)
        for k in self._ARRAYS:
            getattr(self, k)[:n] = state[k]
        self.total, self._current_start, self._open = state["total"], state["current_start"], state["open"]
