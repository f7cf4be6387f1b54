"""Replay buffer: n-step returns at episode ends, terminals, wrap-around, future-state sampling."""

import os

import numpy as np
import pytest
import torch

from paperlib.rl.replay import DeviceMirror, ReplayBuffer

# Skipped without CUDA, unless PAPERLIB_REQUIRE_CUDA=1 (benchmarks/gpu_check.sh), where they must run.
needs_cuda = pytest.mark.skipif(
    not torch.cuda.is_available() and os.environ.get("PAPERLIB_REQUIRE_CUDA") != "1", reason="needs a CUDA device"
)

GAMMA = 0.9


def fill(buf, episodes, length, terminal_at=None):
    """Episodes whose obs encode (episode, t) and whose reward at step t is t + 1."""
    for e in range(episodes):
        for t in range(length):
            term = terminal_at is not None and t == terminal_at
            buf.add(
                obs=[e, t],
                action=[t],
                reward=t + 1,
                discount=0.0 if term else 1.0,
                next_obs=[e, t + 1],
                meta=[e],
                physics=[e * 100 + t + 1],
                last=(t == length - 1) or term,
            )
            if term:
                break


def test_nstep_inside_and_at_episode_end():
    buf = ReplayBuffer(100, 2, 1, 1, 1)
    fill(buf, 2, 5)
    rng = np.random.default_rng(0)
    b = buf.sample(rng, 500, nstep=3, gamma=GAMMA)
    for obs, r, d, nxt in zip(b["obs"], b["reward"], b["discount"], b["next_obs"]):
        e, t = int(obs[0]), int(obs[1])
        m = min(3, 5 - t)  # steps left in the episode
        want = sum(GAMMA**k * (t + 1 + k) for k in range(m))
        assert r == pytest.approx(want, rel=1e-5)
        assert d == pytest.approx(GAMMA**m)
        assert tuple(nxt) == (e, t + m)  # never crosses into the next episode


def test_terminal_stops_return_and_bootstrap():
    buf = ReplayBuffer(100, 2, 1, 1, 1)
    fill(buf, 1, 5, terminal_at=1)  # transitions t=0 and t=1; t=1 is terminal
    b = buf.sample(np.random.default_rng(0), 200, nstep=3, gamma=GAMMA)
    for obs, r, d in zip(b["obs"], b["reward"], b["discount"]):
        if obs[1] == 0:
            assert r == pytest.approx(1 + GAMMA * 2)
        else:
            assert r == pytest.approx(2)
        assert d == 0.0


def test_terminal_in_the_middle_of_the_window():
    # rewards after a terminal must not count even if the window would reach them
    buf = ReplayBuffer(10, 2, 1, 1, 1)
    buf.add([0, 0], [0], 1.0, 0.0, [0, 1], [0], [1], last=False)  # terminal flag but episode marked open
    buf.add([0, 1], [0], 5.0, 1.0, [0, 2], [0], [2], last=True)
    b = buf.sample(np.random.default_rng(0), 100, nstep=2, gamma=GAMMA)
    first = b["obs"][:, 1] == 0
    assert np.allclose(b["reward"][first], 1.0) and np.allclose(b["discount"][first], 0.0)


def test_wraparound_keeps_only_newest_and_stays_within_episodes():
    buf = ReplayBuffer(7, 2, 1, 1, 1)
    fill(buf, 4, 4)  # 16 transitions into 7 slots
    assert len(buf) == 7
    b = buf.sample(np.random.default_rng(1), 1000, nstep=3, gamma=GAMMA)
    seen = {(int(e), int(t)) for e, t in b["obs"]}
    newest = {(e, t) for e in range(4) for t in range(4)} - {
        (e, t) for e in range(4) for t in range(4) if e * 4 + t < 16 - 7
    }
    assert seen == newest
    assert np.all(b["next_obs"][:, 0] == b["obs"][:, 0])


def test_future_state_geometric_same_episode():
    buf = ReplayBuffer(10_000, 2, 1, 1, 1)
    fill(buf, 10, 200)
    f = buf.sample_future(np.random.default_rng(0), 20_000, gamma=0.9)
    e, t = f["obs"][:, 0], f["obs"][:, 1]
    fe, ft = f["future_obs"][:, 0], f["future_obs"][:, 1]
    assert np.all(fe == e)  # same episode
    assert np.all(ft == np.minimum(t + f["k"], 200))  # s_{t+k}, cut at the episode's end
    # k ~ Geometric(1 - gamma) on {1, 2, ...}: mean 1 / (1 - gamma) = 10
    assert f["k"].min() >= 1
    assert f["k"].mean() == pytest.approx(10, rel=0.05)


def test_meta_and_physics_travel_with_transitions():
    buf = ReplayBuffer(100, 2, 1, 1, 1)
    fill(buf, 3, 4)
    b = buf.sample(np.random.default_rng(0), 50, nstep=1, gamma=GAMMA)
    assert np.all(b["meta"][:, 0] == b["obs"][:, 0])
    s = buf.sample_states(np.random.default_rng(0), 50)
    e, t = s["next_obs"][:, 0], s["next_obs"][:, 1]
    assert np.all(s["physics"][:, 0] == e * 100 + t)  # the physics state is that of s'


def test_empty_buffer_is_an_error():
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(10, 2, 1, 1).sample(np.random.default_rng(0), 4, 3, GAMMA)


def wrapped_buffer():
    buf = ReplayBuffer(23, 2, 1, 1, 1)  # a capacity that no episode length divides
    fill(buf, 4, 9, terminal_at=None)
    fill(buf, 1, 9, terminal_at=4)
    return buf


def test_tensor_batch_is_the_numpy_batch():
    """sample_tensors draws the same transitions from the same rng, value for value."""
    buf = wrapped_buffer()
    a = buf.sample(np.random.default_rng(3), 64, nstep=3, gamma=GAMMA)
    b = buf.sample_tensors(np.random.default_rng(3), 64, nstep=3, gamma=GAMMA, device="cpu")
    assert set(a) == set(b)
    for k in a:
        assert b[k].dtype == torch.float32 and b[k].device.type == "cpu"
        np.testing.assert_array_equal(b[k].numpy(), a[k], err_msg=k)


def test_device_mirror_tops_up_across_wraps_and_reloads():
    """The device copy (here made on the CPU) equals the buffer after adds that wrap the ring, and
    after a checkpoint reload; only the rows added since the last top-up are copied."""
    buf = ReplayBuffer(23, 2, 1, 1, 1)
    mirror = DeviceMirror(buf, torch.device("cpu"))

    def same():
        mirror.top_up(buf)
        for k, t in mirror.arrays.items():
            np.testing.assert_array_equal(t.numpy()[: len(buf)], getattr(buf, k)[: len(buf)], err_msg=k)

    fill(buf, 1, 5)
    same()
    for _ in range(4):  # 4 x 9 rows: wraps the 23-slot ring more than once between top-ups
        fill(buf, 1, 9)
        same()
    mirror.arrays["obs"][:] = -1  # rows already copied are not copied again
    buf.add(obs=[7, 7], action=[0], reward=0, discount=1, next_obs=[7, 8], meta=[0], physics=[0], last=True)
    mirror.top_up(buf)
    newest = (buf.total - 1) % buf.capacity
    assert (mirror.arrays["obs"][newest] == torch.tensor([7.0, 7.0])).all()
    assert (mirror.arrays["obs"][(newest + 1) % buf.capacity] == -1).all()

    copy = ReplayBuffer(23, 2, 1, 1, 1)
    copy.load_state_dict(buf.state_dict())
    mirror = DeviceMirror(copy, torch.device("cpu"))
    buf = copy
    same()


@needs_cuda
def test_tensor_batch_on_cuda_is_the_numpy_batch():
    buf = wrapped_buffer()
    for draw in range(3):  # the device copy is topped up between batches
        fill(buf, 1, 9)
        a = buf.sample(np.random.default_rng(draw), 64, nstep=3, gamma=GAMMA)
        b = buf.sample_tensors(np.random.default_rng(draw), 64, nstep=3, gamma=GAMMA, device="cuda")
        for k in a:
            np.testing.assert_array_equal(b[k].cpu().numpy(), a[k], err_msg=k)
