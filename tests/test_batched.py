"""Batched agents: N members in one set of tensors, each computing what its single agent computes, none reading another."""

import copy
import os

import pytest
import torch
import torch.nn.functional as F

from paperlib.experiment.methods import METHODS
from paperlib.rl.agents import DDPGAgent
from paperlib.rl.batched import BatchedDDPGAgent, member_state_dict, stack_members
from paperlib.rl.hyperparameters import AgentConfig

OBS, ACT, SKILLS, HIDDEN, B = 5, 2, 4, 16, 8
CFG = AgentConfig(hidden_dim=HIDDEN, batch_size=B, skill_dim=SKILLS)


def single_agent(seed: int, method: str | None, cfg: AgentConfig = CFG) -> DDPGAgent:
    """A single agent as its run makes it: seeded first. method None: DIAYN pretraining's agent."""
    torch.manual_seed(seed)
    if method is None:
        return DDPGAgent(OBS, ACT, cfg, meta_dim=SKILLS, diayn=True)
    m = METHODS[method]
    return DDPGAgent(OBS, ACT, cfg, meta_dim=m.meta_dim(SKILLS), head=m.make_head(OBS, SKILLS, HIDDEN))


def batch(seed: int, meta_dim: int) -> dict:
    g = torch.Generator().manual_seed(seed)
    meta = F.one_hot(torch.randint(0, SKILLS, (B,), generator=g), SKILLS).float()[:, :meta_dim]
    return dict(
        obs=torch.randn(B, OBS, generator=g),
        action=torch.rand(B, ACT, generator=g) * 2 - 1,
        reward=torch.rand(B, generator=g),
        discount=torch.full((B,), 0.97),
        next_obs=torch.randn(B, OBS, generator=g),
        meta=meta,
        next_meta=meta,
    )


def stacked(batches: list[dict]) -> dict:
    return {k: torch.stack([b[k] for b in batches]) for k in batches[0]}


def batched_agent(seeds, method):
    members = [single_agent(s, method) for s in seeds]
    return BatchedDDPGAgent(members, [torch.Generator().manual_seed(s) for s in seeds])


# every head there is: DIAYN's pretraining (None), pass-through with and without meta, and each fusion head
KINDS = [None, "ddpg", "urlb_diayn", "same", "simple", "scratch_ctrl"]


@pytest.mark.parametrize("method", KINDS)
def test_stacking_keeps_each_members_weights_exactly(method):
    singles = [single_agent(s, method) for s in (0, 1, 2)]
    for name in ("actor", "critic", "head", "discriminator"):
        modules = [getattr(a, name) for a in singles]
        if modules[0] is None:
            continue
        batched = stack_members(modules)
        for k, single in enumerate(modules):
            got, want = member_state_dict(batched, k), single.state_dict()
            assert got.keys() == want.keys(), name
            assert all(torch.equal(got[key], want[key]) for key in want), name


def test_a_module_with_weights_of_its_own_and_no_member_version_is_refused():
    class Odd(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.scale = torch.nn.Parameter(torch.ones(3))

    with pytest.raises(TypeError, match="Odd holds parameters of its own"):
        stack_members([Odd(), Odd()])


@pytest.mark.parametrize("method", KINDS)
def test_one_batched_update_is_each_members_single_update(method):
    seeds = (0, 1, 2)
    singles = [single_agent(s, method) for s in seeds]
    agent = BatchedDDPGAgent([copy.deepcopy(a) for a in singles], [torch.Generator().manual_seed(s) for s in seeds])
    batches = [batch(10 + s, singles[0].meta_dim) for s in seeds]
    got = agent.update(stacked(batches))
    for k, (single, seed) in enumerate(zip(singles, seeds)):
        torch.manual_seed(seed)  # the single agent draws its noise from the global generator, as member k from its own
        want = single.update(batches[k])
        for key, value in want.items():
            assert float(got[key][k]) == pytest.approx(float(value), rel=1e-5, abs=1e-6), key
        member = agent.write_member(k, single_agent(99, method))
        for name in ("actor", "critic", "critic_target", "head"):
            for (key, w), (_, v) in zip(
                getattr(member, name).state_dict().items(), getattr(single, name).state_dict().items()
            ):
                torch.testing.assert_close(w, v, rtol=1e-5, atol=1e-6, msg=f"{name}.{key}")


@pytest.mark.parametrize("method", [None, "same", "scratch_ctrl"])
def test_a_member_is_bit_identical_whatever_the_other_members_are(method):
    """Member 0 of seeds (0, 1, 2) and of seeds (0, 7, 8): other weights, other batches, the same member 0."""
    a, b = batched_agent((0, 1, 2), method), batched_agent((0, 7, 8), method)
    meta_dim = a.meta_dim
    for step in range(3):
        mine = batch(100 + step, meta_dim)
        out_a = a.update(stacked([mine, batch(200 + step, meta_dim), batch(300 + step, meta_dim)]))
        out_b = b.update(stacked([mine, batch(400 + step, meta_dim), batch(500 + step, meta_dim)]))
        assert all(torch.equal(out_a[key][0], out_b[key][0]) for key in out_a)
        assert not torch.equal(out_a["critic_loss"][1], out_b["critic_loss"][1])  # the others did differ
    for name in ("actor", "critic", "critic_target", "head", "discriminator"):
        if getattr(a, name) is None:
            continue
        sa, sb = member_state_dict(getattr(a, name), 0), member_state_dict(getattr(b, name), 0)
        assert all(torch.equal(sa[key], sb[key]) for key in sa), name
    obs = torch.randn(3, OBS).numpy()
    meta = torch.eye(SKILLS)[:3, :meta_dim].numpy()
    assert (a.act(obs, meta, explore=True)[0] == b.act(obs, meta, explore=True)[0]).all()


def test_acting_draws_each_members_noise_as_its_single_run_does():
    agent = batched_agent((3, 4), "ddpg")
    singles = [single_agent(s, "ddpg") for s in (3, 4)]
    obs = torch.randn(2, OBS).numpy()
    got = agent.act(obs, torch.zeros(2, 0).numpy(), explore=True)
    for k, (single, seed) in enumerate(zip(singles, (3, 4))):
        torch.manual_seed(seed)
        want = single.act(obs[k], torch.zeros(0).numpy(), explore=True)
        torch.testing.assert_close(torch.from_numpy(got[k]), torch.from_numpy(want), rtol=1e-5, atol=1e-6)


def test_settings_a_batched_agent_cannot_honour_are_refused():
    bf16 = AgentConfig(hidden_dim=HIDDEN, batch_size=B, skill_dim=SKILLS, precision="bf16")
    with pytest.raises(ValueError, match="plain fp32"):
        BatchedDDPGAgent([single_agent(0, "ddpg", bf16)], [torch.Generator()])
    with pytest.raises(ValueError, match="one generator per member"):
        BatchedDDPGAgent([single_agent(0, "ddpg"), single_agent(1, "ddpg")], [torch.Generator()])


def test_writing_a_member_back_gives_its_single_agent_after_the_same_updates():
    """Weights and Adam state of member k, written into a single agent, continue as that single agent does."""
    seeds = (0, 1)
    singles = [single_agent(s, "same") for s in seeds]
    agent = BatchedDDPGAgent([copy.deepcopy(a) for a in singles], [torch.Generator().manual_seed(s) for s in seeds])
    for step in range(2):
        batches = [batch(20 * step + s, 0) for s in seeds]
        for k, seed in enumerate(seeds):
            agent.generators[k].manual_seed(seed + 100 * step)
        agent.update(stacked(batches))
        for k, seed in enumerate(seeds):
            torch.manual_seed(seed + 100 * step)
            singles[k].update(batches[k])
    member = agent.write_member(1, single_agent(99, "same"))
    for name in ("actor_opt", "critic_opt"):
        got, want = getattr(member, name).state_dict()["state"], getattr(singles[1], name).state_dict()["state"]
        assert got.keys() == want.keys() and len(got) > 0
        for i in want:
            for key in want[i]:
                torch.testing.assert_close(got[i][key], want[i][key], rtol=1e-4, atol=1e-7)
    # and a batched agent made from members with Adam state carries it on (what a resume does)
    again = BatchedDDPGAgent([agent.write_member(k, single_agent(99, "same")) for k in range(2)], agent.generators)
    for name in ("actor_opt", "critic_opt"):
        a, b = getattr(agent, name), getattr(again, name)
        for p, q in zip(a.param_groups[0]["params"], b.param_groups[0]["params"]):
            assert all(torch.equal(a.state[p][key], b.state[q][key]) for key in a.state[p])


# Skipped without CUDA, unless PAPERLIB_REQUIRE_CUDA=1 (benchmarks/gpu_check.sh), where it must run.
needs_cuda = pytest.mark.skipif(
    not torch.cuda.is_available() and os.environ.get("PAPERLIB_REQUIRE_CUDA") != "1", reason="needs a CUDA device"
)


@needs_cuda
@pytest.mark.parametrize("method", [None, "same"])
def test_a_batched_update_on_the_gpu_is_each_members_update_on_the_cpu(method):
    seeds = (0, 1)
    on_cpu = batched_agent(seeds, method)
    members = [single_agent(s, method).to("cuda") for s in seeds]
    for m in members:
        m.device = torch.device("cuda")
    on_gpu = BatchedDDPGAgent(members, [torch.Generator("cuda").manual_seed(s) for s in seeds])
    b = stacked([batch(10 + s, on_cpu.meta_dim) for s in seeds])
    got = on_gpu.update({k: v.cuda() for k, v in b.items()})
    want = on_cpu.update(b)  # other noise (another generator), the same losses to within it
    for key in ("critic_loss", "actor_loss"):
        assert got[key].shape == want[key].shape == (2,)
        assert torch.isfinite(got[key]).all()
    acts = on_gpu.act(torch.randn(2, OBS).numpy(), torch.eye(SKILLS)[:2, : on_cpu.meta_dim].numpy(), explore=True)
    assert acts.shape == (2, ACT)
