"""DDPG + DIAYN: targets, losses, noise, soft updates and the intrinsic reward on hand-built batches."""

import math
import os

import pytest
import torch
import torch.nn.functional as F

from paperlib.rl.agents import ACTION_LIMIT, DDPGAgent, TwinQHeads, clipped_noise_action
from paperlib.rl.hyperparameters import AgentConfig

# Skipped without CUDA, unless PAPERLIB_REQUIRE_CUDA=1 (benchmarks/gpu_check.sh), where they must run.
needs_cuda = pytest.mark.skipif(
    not torch.cuda.is_available() and os.environ.get("PAPERLIB_REQUIRE_CUDA") != "1", reason="needs a CUDA device"
)

OBS, ACT, SKILLS = 5, 2, 4


def make_agent(diayn=False, **cfg):
    torch.manual_seed(0)
    c = AgentConfig(hidden_dim=16, batch_size=8, skill_dim=SKILLS, **cfg)
    return DDPGAgent(OBS, ACT, c, meta_dim=SKILLS, diayn=diayn)


def batch(n=8):
    g = torch.Generator().manual_seed(1)
    meta = F.one_hot(torch.randint(0, SKILLS, (n,), generator=g), SKILLS).float()
    return dict(
        obs=torch.randn(n, OBS, generator=g),
        action=torch.rand(n, ACT, generator=g) * 2 - 1,
        reward=torch.rand(n, generator=g),
        discount=torch.full((n,), 0.97),
        next_obs=torch.randn(n, OBS, generator=g),
        meta=meta,
        next_meta=meta,
    )


def test_critic_target_is_reward_plus_discounted_min_of_target_twins():
    agent = make_agent(stddev=0.0)  # no target noise: a' is the actor's mean
    b = batch()
    with torch.no_grad():
        a_next = agent.actor(b["next_obs"], b["next_meta"])
        tq1, tq2 = agent.critic_target(b["next_obs"], b["next_meta"], a_next)
        target = b["reward"][:, None] + b["discount"][:, None] * torch.min(tq1, tq2)
        q1, q2 = agent.critic(b["obs"], b["meta"], b["action"])
        want = F.mse_loss(q1, target) + F.mse_loss(q2, target)
    m = agent.update_critic(
        b["obs"], b["action"], b["reward"][:, None], b["discount"][:, None], b["next_obs"], b["meta"], b["next_meta"]
    )
    assert float(m["critic_loss"]) == pytest.approx(float(want), rel=1e-5)
    assert float(m["target_q"]) == pytest.approx(float(target.mean()), rel=1e-5)


def test_actor_loss_is_minus_min_q_and_leaves_critic_alone():
    agent = make_agent(stddev=0.0)
    b = batch()
    with torch.no_grad():
        q1, q2 = agent.critic(b["obs"], b["meta"], agent.actor(b["obs"], b["meta"]))
        want = -torch.min(q1, q2).mean()
    critic_before = [p.clone() for p in agent.critic.parameters()]
    actor_before = [p.clone() for p in agent.actor.parameters()]
    m = agent.update_actor(b["obs"], b["meta"])
    assert float(m["actor_loss"]) == pytest.approx(float(want), rel=1e-5)
    assert all(torch.equal(p, q) for p, q in zip(critic_before, agent.critic.parameters()))
    assert any(not torch.equal(p, q) for p, q in zip(actor_before, agent.actor.parameters()))
    assert all(p.requires_grad for p in agent.critic.parameters())


def test_soft_target_update_moves_tau_of_the_way():
    agent = make_agent()
    with torch.no_grad():
        for p in agent.critic.parameters():
            p.add_(1.0)
    before = [p.clone() for p in agent.critic_target.parameters()]
    agent.soft_update_target()
    tau = agent.cfg.tau
    for old, new, online in zip(before, agent.critic_target.parameters(), agent.critic.parameters()):
        assert torch.allclose(new, (1 - tau) * old + tau * online, atol=1e-6)


def test_clipped_noise_stays_within_clip_and_action_box():
    mean = torch.tensor([[0.0, 0.99, -0.99]]).repeat(10_000, 1)
    a = clipped_noise_action(mean, std=5.0, clip=0.3)
    assert (a - mean).abs().max() <= 0.3 + 1e-6
    assert a.abs().max() <= ACTION_LIMIT
    unclipped = clipped_noise_action(mean, std=5.0, clip=None)
    assert (unclipped - mean).abs().max() > 0.3


def test_intrinsic_reward_is_log_q_minus_log_prior():
    agent = make_agent(diayn=True)
    obs, z = torch.randn(3, OBS), F.one_hot(torch.tensor([0, 1, 2]), SKILLS).float()
    with torch.no_grad():
        for p in agent.discriminator.parameters():
            p.zero_()  # uniform q(z|s): reward log(1/k) - log(1/k) = 0
    assert torch.allclose(agent.intrinsic_reward(obs, z), torch.zeros(3, 1), atol=1e-6)
    with torch.no_grad():
        agent.discriminator.net[-1].bias.copy_(torch.tensor([50.0, 0, 0, 0]))  # certain it is skill 0
    r = agent.intrinsic_reward(obs, z)
    assert float(r[0]) == pytest.approx(math.log(SKILLS), abs=1e-4)
    assert float(r[1]) < -40


def test_diayn_update_trains_discriminator_with_cross_entropy():
    agent = make_agent(diayn=True)
    b = batch()
    with torch.no_grad():
        want = F.cross_entropy(agent.discriminator(b["next_obs"]), b["meta"].argmax(-1))
    m = agent.update(b)
    assert float(m["disc_loss"]) == pytest.approx(float(want), rel=1e-5)
    assert {"disc_acc", "intrinsic_reward", "critic_loss", "actor_loss"} <= set(m)
    # the discriminator learns: repeated updates on one batch drive its loss down
    for _ in range(50):
        m = agent.update(b)
    assert float(m["disc_loss"]) < float(want)


def test_twin_q_heads_are_two_separate_heads():
    """The fused heads compute q_i = out_weight[i] · relu(W_i h + b_i) + out_bias[i], with W_i, b_i
    head i's block of the wide hidden layer; each head's loss reaches only its own block."""
    torch.manual_seed(0)
    H = 6
    heads = TwinQHeads(H)
    with torch.no_grad():  # non-zero biases, so that a mix-up of the blocks' biases shows too
        heads.hidden.bias.normal_()
        heads.out_bias.normal_()
    h = torch.randn(5, H)
    q = heads(h)
    W, b = heads.hidden.weight, heads.hidden.bias
    for i in range(2):
        rows = slice(i * H, (i + 1) * H)
        want = F.relu(h @ W[rows].T + b[rows]) @ heads.out_weight[i] + heads.out_bias[i]
        assert q[i].shape == (5, 1)
        assert torch.allclose(q[i][:, 0], want, atol=1e-6), i
        # each block starts orthogonal, as a separate head's layer would
        assert torch.allclose(W[rows] @ W[rows].T, torch.eye(H), atol=1e-5)
        assert heads.out_weight[i].detach().norm().item() == pytest.approx(1.0, rel=1e-5)
    q[0].sum().backward()
    assert torch.count_nonzero(W.grad[H:]) == 0 and torch.count_nonzero(heads.out_weight.grad[1]) == 0
    assert torch.count_nonzero(W.grad[:H]) > 0 and torch.count_nonzero(heads.out_weight.grad[0]) > 0


def test_networks_start_orthogonal_with_zero_bias():
    agent = make_agent()
    w = agent.actor.policy[0].weight  # square hidden x hidden: orthogonal
    assert torch.allclose(w @ w.T, torch.eye(w.shape[0]), atol=1e-5)
    assert torch.count_nonzero(agent.actor.policy[0].bias) == 0


@pytest.mark.parametrize(
    "path, rel",
    [
        # bf16 keeps 8 bits of mantissa (~4e-3 per rounding), accumulated over a few layers: 5e-2
        (dict(precision="bf16"), 5e-2),
        # the fused Adam kernel and the compiled losses do the same float32 arithmetic, reordered: 1e-4
        (dict(fused_adam=True), 1e-4),
        (dict(fused_adam=True, compile=True), 1e-4),
    ],
)
def test_optimised_paths_match_the_plain_losses(path, rel):
    """The optimised paths give the plain fp32 path's losses on a fixed batch, over a few updates
    (so that the optimiser steps are compared too). A wrong path (a missing term, a wrong target)
    moves the losses by far more than these tolerances."""
    b = batch(64)
    losses = {}
    for name, kw in (("plain", {}), ("optimised", path)):
        agent = make_agent(diayn=True, stddev=0.0, **kw)
        for _ in range(3):
            m = agent.update(dict(b))
        losses[name] = {k: float(v) for k, v in m.items()}
    for k in ("critic_loss", "actor_loss", "disc_loss"):
        assert losses["optimised"][k] == pytest.approx(losses["plain"][k], rel=rel, abs=1e-4), k


@needs_cuda  # CUDA graphs need a CUDA device
def test_graphed_update_gives_the_eager_updates():
    """Warm-up calls, the capturing call and replays each do exactly one update, the eager one."""

    def agent(graphed):
        torch.manual_seed(0)
        c = AgentConfig(hidden_dim=16, batch_size=8, skill_dim=SKILLS, stddev=0.0, cuda_graph=graphed)
        return DDPGAgent(OBS, ACT, c, meta_dim=SKILLS, diayn=True, device="cuda")

    eager, graphed = agent(False), agent(True)
    for step in range(7):  # 3 warm-up, 1 capture, 3 replays
        b = {k: v.cuda() for k, v in batch().items()}
        b["reward"] = b["reward"] + step
        m_eager, m_graphed = eager.update(b), graphed.update(b)
        for k in m_eager:
            assert float(m_graphed[k]) == pytest.approx(float(m_eager[k]), rel=1e-4, abs=1e-6), (step, k)
    for p, q in zip(eager.parameters(), graphed.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-6)


@needs_cuda
@pytest.mark.parametrize("graphed", [False, True])
def test_an_update_does_not_wait_for_the_gpu(graphed):
    """No .item(), no device-to-host copy: torch's sync debug mode turns any such wait into an error."""
    torch.manual_seed(0)
    c = AgentConfig(hidden_dim=16, batch_size=8, skill_dim=SKILLS, fused_adam=True, cuda_graph=graphed)
    agent = DDPGAgent(OBS, ACT, c, meta_dim=SKILLS, diayn=True, device="cuda")
    b = {k: v.cuda() for k, v in batch().items()}
    # first-call set-up (optimiser state, cuBLAS handles) and the graph's capture may synchronise
    for _ in range(agent._graphed_update.warmup + 1 if graphed else 1):
        agent.update(b)
    torch.cuda.set_sync_debug_mode("error")
    try:
        for _ in range(3):
            agent.update(b)
    finally:
        torch.cuda.set_sync_debug_mode("default")
