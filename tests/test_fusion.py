"""Table 3.1's methods: heads on the simplex, which losses reach them, and how each one starts."""

import numpy as np
import pytest
import torch

from paperlib.experiment import finetuning, training
from paperlib.experiment.methods import METHODS, get_method
from paperlib.experiment.pretraining import DIAYN
from paperlib.experiment.profiles import get_profile
from paperlib.experiment.snapshots import load_snapshot
from paperlib.rl import fusion
from paperlib.rl.agents import DDPGAgent
from paperlib.rl.hyperparameters import AgentConfig

OBS, ACT, K = 6, 2, 16


def agent_for(method, hidden=16):
    torch.manual_seed(0)
    m = get_method(method)
    cfg = AgentConfig(hidden_dim=hidden, batch_size=8)
    return DDPGAgent(OBS, ACT, cfg, meta_dim=m.meta_dim(K), head=m.make_head(OBS, K, hidden))


def batch(meta_dim, n=8):
    g = torch.Generator().manual_seed(1)
    meta = torch.zeros(n, meta_dim)
    return dict(
        obs=torch.randn(n, OBS, generator=g),
        action=torch.rand(n, ACT, generator=g) * 2 - 1,
        reward=torch.rand(n, generator=g),
        discount=torch.ones(n),
        next_obs=torch.randn(n, OBS, generator=g),
        meta=meta,
        next_meta=meta,
    )


@pytest.mark.parametrize("method", ["same", "simple", "scratch_ctrl", "diayn_ctrl"])
def test_fused_skill_stays_on_the_simplex(method):
    agent = agent_for(method)
    for _ in range(5):  # also after training moved the head
        agent.update(batch(0))
    z = agent.head(torch.randn(32, OBS) * 10, torch.zeros(32, 0))
    assert z.shape == (32, K)
    assert torch.all(z >= 0) and torch.allclose(z.sum(-1), torch.ones(32), atol=1e-5)


def test_same_is_the_uniform_mix_and_simple_starts_there():
    obs = torch.randn(4, OBS)
    assert torch.allclose(fusion.UniformMix(K)(obs, None), torch.full((4, K), 1 / K))
    assert torch.allclose(fusion.LearnedMix(K)(obs, None), torch.full((4, K), 1 / K))


@pytest.mark.parametrize("method, param", [("simple", "w"), ("scratch_ctrl", "g.net.0.weight")])
def test_head_learns_from_the_actor_loss_only(method, param):
    agent = agent_for(method)
    b = batch(0)
    p = dict(agent.head.named_parameters())[param]
    before = p.detach().clone()
    agent.update_critic(
        b["obs"], b["action"], b["reward"][:, None], b["discount"][:, None], b["next_obs"], b["meta"], b["next_meta"]
    )
    assert torch.equal(p, before), "a critic step must not move the skill head"
    agent.update_actor(b["obs"], b["meta"])
    assert not torch.equal(p, before), "the actor loss must reach the skill head"


def test_sequential_methods_pass_the_sampled_skill_through():
    agent = agent_for("urlb_diayn")
    meta = torch.eye(K)[:3]
    assert torch.equal(agent.head(torch.randn(3, OBS), meta), meta)
    assert get_method("ddpg").meta_dim(K) == 0 and agent_for("ddpg").head.out_dim == 0


def test_diayn_controller_starts_as_the_discriminator(walker_snapshot):
    snap = load_snapshot(walker_snapshot, "walker_run", get_profile("tiny"), DIAYN())
    agent = finetuning.finetune_agent("walker_run", get_method("diayn_ctrl"), snap, get_profile("tiny"))
    disc = DDPGAgent(24, 6, get_profile("tiny").agent, 16, diayn=True).discriminator
    disc.load_state_dict(snap["discriminator"])
    obs = torch.randn(10, 24)
    with torch.no_grad():
        assert torch.allclose(agent.head(obs, None), torch.softmax(disc(obs), -1), atol=1e-6)


def test_pretrained_methods_start_from_the_same_weights(walker_snapshot):
    snap = load_snapshot(walker_snapshot, "walker_run", get_profile("tiny"), DIAYN())
    agents = {
        m: finetuning.finetune_agent("walker_run", get_method(m), snap, get_profile("tiny"))
        for m in ("same", "urlb_diayn")
    }
    for m, agent in agents.items():
        for k, v in agent.actor.state_dict().items():
            assert torch.equal(v, snap["actor"][k]), (m, k)
        for k, v in agent.critic.trunk.state_dict().items():
            assert torch.equal(v, snap["critic"]["trunk." + k]), (m, k)
    # the Q heads start fresh, as in URLB
    assert not torch.equal(agents["same"].critic.heads.hidden.weight, snap["critic"]["heads.hidden.weight"])


class FakeEnv:
    episode_length = 10


def test_orig_diayn_picks_the_skill_with_the_best_return(monkeypatch):
    returns = np.arange(16.0)
    returns[11] = 99.0  # skill 11 is best
    monkeypatch.setattr(
        finetuning, "evaluate", lambda env, agent, schedule, episodes: np.array([returns[schedule.fixed.argmax()]])
    )
    run = training.Run("finetune", "walker_run", "orig_diayn", 0, get_profile("tiny"), 100, None)
    assert finetuning.select_best_skill(None, FakeEnv(), 16, 2, run) == 11
    sel = run.info["skill_selection"]
    assert sel["best"] == 11 and sel["returns"][11] == 99.0 and sel["uncounted_frames"] == 16 * 2 * 10


def test_registry_has_the_seven_methods_of_table_3_1():
    assert list(METHODS) == ["ddpg", "urlb_diayn", "orig_diayn", "same", "simple", "scratch_ctrl", "diayn_ctrl"]
    assert [m.pretrained for m in METHODS.values()] == [False] + [True] * 6
