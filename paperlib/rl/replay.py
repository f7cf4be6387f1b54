"""In-memory replay buffer: n-step transitions with the skill ("meta") and physics state of each step."""

from __future__ import annotations

import numpy as np
import torch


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
        self._mirror: DeviceMirror | None = None  # the transitions' copy on a GPU, if one samples there
        self._cpu_views: dict | None = None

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

    def _nstep_slots(self, rng: np.random.Generator, batch_size: int, nstep: int, gamma: float):
        """Slots of s_t and of s_{t+m} for a uniform batch, with its n-step rewards and discounts.

        reward = sum_k gamma^k r_{t+k} (stopping at a terminal), discount = gamma^m * prod(discount)
        over the m <= nstep steps actually taken within the episode; s_{t+m} is next_obs of slot `last`.
        """
        g = self._sample_global(rng, batch_size)
        steps = np.minimum(nstep, self._last_of_episode(g) - g + 1)  # m, >= 1
        k = np.arange(nstep)
        within = k[None, :] < steps[:, None]  # [B, n]
        slots = (g[:, None] + np.minimum(k[None, :], steps[:, None] - 1)) % self.capacity
        disc = np.where(within, self.discount[slots], 1.0)
        # reward k counts only if no terminal came before it: prod of the discounts before k
        alive_before = np.cumprod(np.concatenate([np.ones((batch_size, 1)), disc[:, :-1]], 1), 1)
        reward = (np.where(within, self.reward[slots], 0.0) * alive_before * gamma**k).sum(1)
        discount = np.prod(disc, 1) * gamma**steps
        last = slots[np.arange(batch_size), steps - 1]
        return g % self.capacity, last, reward.astype(np.float32), discount.astype(np.float32)

    def sample(self, rng: np.random.Generator, batch_size: int, nstep: int, gamma: float) -> dict:
        """A batch of n-step transitions as numpy arrays (see `_nstep_slots`)."""
        i, last, reward, discount = self._nstep_slots(rng, batch_size, nstep, gamma)
        return dict(
            obs=self.obs[i],
            action=self.action[i],
            reward=reward,
            discount=discount,
            next_obs=self.next_obs[last],
            meta=self.meta[i],
            next_meta=self.meta[last],
        )

    def sample_tensors(
        self, rng: np.random.Generator, batch_size: int, nstep: int, gamma: float, device: torch.device
    ) -> dict:
        """The batch `sample` draws with the same rng, as torch tensors on `device`, gathered there.

        Off the CPU the buffer keeps a copy of its transitions on the device, topped up with what
        was added since the last batch (a few rows), so that per update only the slot numbers and
        the n-step rewards and discounts (B numbers each) cross to the device, not the batch.
        """
        device = torch.device(device)
        i, last, reward, discount = self._nstep_slots(rng, batch_size, nstep, gamma)
        store = self._device_store(device)
        i, last = (torch.from_numpy(x).to(device, non_blocking=True) for x in (i, last))
        return dict(
            obs=store["obs"][i],
            action=store["action"][i],
            reward=torch.from_numpy(reward).to(device, non_blocking=True),
            discount=torch.from_numpy(discount).to(device, non_blocking=True),
            next_obs=store["next_obs"][last],
            meta=store["meta"][i],
            next_meta=store["meta"][last],
        )

    _GATHERED = ("obs", "next_obs", "action", "meta")  # what sample_tensors gathers on the device

    def _device_store(self, device: torch.device) -> dict:
        if device.type == "cpu":  # views of the numpy arrays themselves (made once): nothing to copy
            if self._cpu_views is None:
                self._cpu_views = {k: torch.from_numpy(getattr(self, k)) for k in self._GATHERED}
            return self._cpu_views
        if self._mirror is None or self._mirror.device != device:
            self._mirror = DeviceMirror(self, device)
        self._mirror.top_up(self)
        return self._mirror.arrays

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
        return dict(
            total=self.total,
            current_start=self._current_start,
            open=self._open,
            **{k: getattr(self, k)[:n].copy() for k in self._ARRAYS},
        )

    def load_state_dict(self, state: dict) -> None:
        n = min(state["total"], self.capacity)
        for k in self._ARRAYS:
            getattr(self, k)[:n] = state[k]
        self.total, self._current_start, self._open = state["total"], state["current_start"], state["open"]
        self._mirror = None  # rebuilt, whole, at the next device batch


class DeviceMirror:
    """A copy of a buffer's gathered arrays on a device, made whole once, then topped up row by row."""

    def __init__(self, buffer: ReplayBuffer, device: torch.device):
        self.device = device
        self.arrays = {
            k: torch.empty(getattr(buffer, k).shape, dtype=torch.float32, device=device) for k in buffer._GATHERED
        }
        self.copied = 0  # transitions (global numbers) copied so far; top_up skips those a wrap overwrote

    def top_up(self, buffer: ReplayBuffer) -> None:
        """Copy the transitions added since the last call (only the newest `capacity` survive a wrap)."""
        first = max(self.copied, buffer.total - buffer.capacity)
        if first >= buffer.total:
            return
        a, b = first % buffer.capacity, (buffer.total - 1) % buffer.capacity + 1  # slots [a, b), or wrapped
        ranges = [(a, b)] if a < b else [(a, buffer.capacity), (0, b)]
        for k, dst in self.arrays.items():
            src = getattr(buffer, k)
            for lo, hi in ranges:
                dst[lo:hi].copy_(torch.from_numpy(src[lo:hi]))
        self.copied = buffer.total
