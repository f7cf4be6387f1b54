"""Method B: NCE and FB recover the exact ratios of a tabular MDP; positivity, linear z_r, recomputed rewards, end to end."""

import dataclasses

import numpy as np
import pytest
import torch

from paperlib.experiment.pretraining import ContrastivePretraining
from paperlib.experiment.profiles import get_profile
from paperlib.pipeline import runs
from paperlib.rl import envs, networks, rollouts
from paperlib.rl.contrastive import agent as CA
from paperlib.rl.contrastive import objectives as C
from paperlib.rl.contrastive import zero_shot as ZS
from paperlib.rl.hyperparameters import ContrastiveConfig
from paperlib.rl.replay import ReplayBuffer


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    # Tiny networks: a second intra-op thread only adds overhead, and when another process holds
    # a core an update became ~50x slower with 2 threads (measured: 6 ms -> 300 ms).
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


# ---------------------------------------------------------------------------- a tabular MDP
# 5 states on a ring, actions left/right that move w.p. 0.8 (stay 0.1, slip back 0.1), and a
# fixed stochastic policy. Exact discounted occupancy p(s'|s,a) = (1-γ) Σ_t γ^t P(s_{t+1}=s'|s,a).
S, A, GAMMA = 5, 2, 0.8


def ring_mdp():
    T = np.zeros((S, A, S))
    for s in range(S):
        for a, step in ((0, -1), (1, 1)):
            T[s, a, (s + step) % S] += 0.8
            T[s, a, s] += 0.1
            T[s, a, (s - step) % S] += 0.1
    pi = np.array([[0.3, 0.7], [0.4, 0.6], [0.2, 0.8], [0.7, 0.3], [0.5, 0.5]])
    P = np.einsum("sa,sat->st", pi, T)
    # Σ_{t>=0} γ^t P(s_{t+1} = · | s_0=s, a_0=a) = T[s,a] (I - γ P_π)^{-1}: the successor measure
    succ = np.einsum("sat,tu->sau", T, np.linalg.inv(np.eye(S) - GAMMA * P))
    return T, pi, succ


def draw(cdf: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    """One index per row of a [N, K] (or [K]) cumulative distribution."""
    u = torch.rand(cdf.shape[:-1] + (1,), generator=g, dtype=cdf.dtype)
    return torch.searchsorted(cdf, u).squeeze(-1).clamp_max(cdf.shape[-1] - 1)


def test_tabular_mdp_exact_quantities_are_consistent():
    T, pi, succ = ring_mdp()
    occ = (1 - GAMMA) * succ
    assert np.allclose(occ.sum(-1), 1.0)  # a distribution over s'
    # brute force: Σ_t γ^t P(s_{t+1}) by powers
    P = np.einsum("sa,sat->st", pi, T)
    brute = sum(GAMMA**t * np.einsum("sat,tu->sau", T, np.linalg.matrix_power(P, t)) for t in range(200))
    assert np.allclose(brute, succ, atol=1e-9)


def test_nce_loss_recovers_p_over_rho_on_exact_samples():
    """Positives s⁺ ~ p(·|s,a) and negatives s⁻ ~ ρ drawn exactly; f = psiᵀphi from free log-feature
    tables (d = 8 >= |S|, so p/ρ factorises exactly with positive features).

    Tolerance 0.1 on |log f - log(p/ρ)|, max over all 50 (s,a,s'): measured 0.047 (seed 0). What is
    left is the SGD noise of the last steps (cosine-decayed Adam, 512 positives and 64 negatives a
    step). A wrong constant fails by far: the mean-over-a-B×B-matrix form (Contrastive RL's) would
    be off by log(#negatives) = 4.2; p itself (ρ forgotten) by up to |log ρ| >= 1.2.
    """
    T, pi, succ = ring_mdp()
    occ = (1 - GAMMA) * succ
    rho = np.array([0.1, 0.15, 0.2, 0.25, 0.3])  # any negative-sampling distribution
    target = occ / rho
    g = torch.Generator().manual_seed(0)
    d, steps, batch, negatives = 8, 1000, 512, 64
    u = torch.zeros(S * A, d).normal_(0, 0.1, generator=g).requires_grad_()
    v = torch.zeros(S, d).normal_(0, 0.1, generator=g).requires_grad_()
    opt = torch.optim.Adam([u, v], lr=0.05)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    occ_cdf = torch.tensor(occ.reshape(S * A, S)).cumsum(-1)
    rho_cdf = torch.tensor(rho).cumsum(-1)
    for _ in range(steps):
        sa = torch.randint(0, S * A, (batch,), generator=g)
        pos = draw(occ_cdf[sa], g)
        neg = draw(rho_cdf.expand(negatives, S).contiguous(), g)
        loss, metrics = C.nce_loss(u[sa], v[pos], v[neg])
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    with torch.no_grad():
        f = torch.exp(C.log_inner_exp(u, v)).numpy().reshape(S, A, S)
    err = np.abs(np.log(f) - np.log(target))
    assert err.max() < 0.1, f"max |log f - log p/ρ| = {err.max():.3f}"
    # calibration: E_ρ[f] = Σ_s' ρ(s') p/ρ = 1 for every (s, a)
    assert np.allclose((f * rho).sum(-1), 1.0, atol=0.05)


def test_nce_agent_learns_p_over_rho_from_replay_trajectories():
    """The whole data path: a trajectory of the MDP in a ReplayBuffer (one-hot states and actions),
    agent.learn (sample_future for positives, sample_states for negatives), the agent's networks.
    ρ is then the buffer's next-state frequencies.

    Tolerance 0.25 on max |log f - log(p/ρ)|, 0.08 on the mean: measured 0.075-0.13 (max) and
    0.033-0.037 (mean) over seeds 0-2. Finite data alone accounts for 0.045-0.08 of the max (the
    empirical future-state frequencies of a 20k-step trajectory vs the exact p); the rest is
    SGD noise of a 32-unit MLP after 1000 steps.
    """
    T, pi, succ = ring_mdp()
    occ = (1 - GAMMA) * succ
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    z_dim, n, lr = 8, 20_000, 3e-3
    cfg = ContrastiveConfig(objective="nce", z_dim=z_dim, hidden_dim=32, batch_size=256, lr=lr, gamma=GAMMA)
    agent = CA.ContrastiveAgent(S, A, cfg)
    buf = ReplayBuffer(n, S, A, z_dim)
    eye_s, eye_a = np.eye(S, dtype=np.float32), np.eye(A, dtype=np.float32)
    z0 = networks.sphere_normalise(torch.ones(1, z_dim))[0].numpy()
    s = 0
    for _ in range(n):  # one long episode: the cut at its end touches only the last few transitions
        a = rng.choice(A, p=pi[s])
        s2 = rng.choice(S, p=T[s, a])
        buf.add(eye_s[s], eye_a[a], 0.0, 1.0, eye_s[s2], z0)
        s = s2
    rho = np.bincount(buf.next_obs.argmax(1), minlength=S) / n
    for i in range(1000):
        if i == 700:
            for group in agent.rep_opt.param_groups:
                group["lr"] = lr / 10
        metrics = agent.learn(buf, rng)
    obs, act = torch.tensor(np.repeat(eye_s, A, 0)), torch.tensor(np.tile(eye_a, (S, 1)))
    f = agent.ratio(obs, act, torch.tensor(z0).expand(S * A, z_dim), torch.tensor(eye_s)).numpy().reshape(S, A, S)
    err = np.abs(np.log(f) - np.log(occ / rho))
    assert err.max() < 0.25 and err.mean() < 0.08, f"max {err.max():.3f}, mean {err.mean():.3f}"
    assert abs(float(metrics["f_rho_mean"]) - 1) < 0.1


def test_fb_loss_recovers_the_successor_measure():
    """FB's measure loss + orthonormality penalty on tables F [(s,a), d], B [s', d] (d = |S|), the
    bootstrap F̄(s', a')ᵀB̄(s'') with a' ~ π(·|s') and soft-updated targets (τ = 0.05).

    With ρ = the marginal of the batch's next states (the off-diagonal columns), the fixed point is
    M(s,a,s') ρ(s') = Σ_t γ^t P(s_{t+1}=s'|s,a) = p/(1-γ): the successor measure WITHOUT (1-γ).
    Tolerance 8% relative, max over all entries: measured 2.8%; what is left is the TD/SGD noise
    (128 rows a step, 2000 steps, cosine-decayed Adam). With (1-γ) it would be off by 5x.
    """
    T, pi, succ = ring_mdp()
    rho = T.reshape(S * A, S).mean(0)  # rows (s, a) uniform: ρ = their next-state marginal
    g = torch.Generator().manual_seed(0)
    d, steps, batch, tau = S, 2000, 128, 0.05
    Fw = torch.zeros(S * A, d).normal_(0, 0.1, generator=g).requires_grad_()
    Bw = torch.zeros(S, d).normal_(0, 0.1, generator=g).requires_grad_()
    Ft, Bt = Fw.detach().clone(), Bw.detach().clone()
    opt = torch.optim.Adam([Fw, Bw], lr=0.02)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    T_cdf = torch.tensor(T.reshape(S * A, S)).cumsum(-1)
    pi_cdf = torch.tensor(pi).cumsum(-1)
    discount = torch.full((batch,), GAMMA)
    for _ in range(steps):
        sa = torch.randint(0, S * A, (batch,), generator=g)
        nxt = draw(T_cdf[sa], g)
        a_next = draw(pi_cdf[nxt], g)
        with torch.no_grad():
            target_M = Ft[nxt * A + a_next] @ Bt[nxt].T
        B_next = Bw[nxt]
        loss, _ = C.fb_measure_loss((Fw[sa] @ B_next.T)[None], target_M, discount)
        loss = loss + C.ortho_loss(B_next)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        with torch.no_grad():
            Ft.lerp_(Fw, tau)
            Bt.lerp_(Bw, tau)
    with torch.no_grad():
        M = (Fw @ Bw.T).numpy().reshape(S, A, S)
    rel = np.abs(M * rho / succ - 1)
    assert rel.max() < 0.08, f"max relative error {rel.max():.3f}"


def test_fb_and_ortho_losses_match_their_definitions():
    g = torch.Generator().manual_seed(0)
    M, target, disc = torch.randn(2, 6, 6, generator=g), torch.randn(6, 6, generator=g), torch.rand(6, generator=g)
    off = ~torch.eye(6, dtype=torch.bool)
    want = sum(0.5 * (M[h] - disc[:, None] * target)[off].pow(2).mean() - M[h].diag().mean() for h in range(2))
    assert float(C.fb_measure_loss(M, target, disc)[0]) == pytest.approx(float(want), rel=1e-5)
    B = torch.randn(6, 3, generator=g)
    cov = B @ B.T
    assert float(C.ortho_loss(B)) == pytest.approx(float(cov[off].pow(2).mean() - 2 * cov.diag().mean()), rel=1e-5)


# ---------------------------------------------------------------------------- parametrisation


def test_f_is_positive_and_log_f_finite():
    g = torch.Generator().manual_seed(0)
    for scale in (1.0, 30.0, 300.0):  # up to log-features far beyond exp's range
        a = torch.randn(64, 8, generator=g) * scale
        b = torch.randn(32, 8, generator=g) * scale
        log_f = C.log_inner_exp(a, b)
        assert torch.isfinite(log_f).all()
        if scale == 1.0:
            assert torch.allclose(log_f, torch.logsumexp(a[:, None] + b[None], -1), atol=1e-5)
            assert (torch.exp(log_f) > 0).all()
        a.requires_grad_()
        loss, _ = C.nce_loss(a, b[:1].expand(64, 8), b)
        loss.backward()
        assert torch.isfinite(loss) and torch.isfinite(a.grad).all()
    agent = CA.ContrastiveAgent(7, 3, ContrastiveConfig(z_dim=4, hidden_dim=16))
    obs, act = torch.randn(50, 7, generator=g) * 10, torch.rand(50, 3, generator=g) * 2 - 1
    z = networks.sphere_normalise(torch.randn(50, 4, generator=g))
    f = agent.ratio(obs, act, z, torch.randn(40, 7, generator=g) * 10)
    assert f.shape == (50, 40) and (f > 0).all() and torch.isfinite(torch.log(f)).all()
    assert (agent.phi(obs) > 0).all() and (agent.psi(obs, act, z) > 0).all()


@pytest.mark.parametrize("objective", ["nce", "fb"])
def test_z_r_is_linear_in_the_reward_and_normalised(objective):
    agent = CA.ContrastiveAgent(7, 3, ContrastiveConfig(objective=objective, z_dim=6, hidden_dim=16))
    rng = np.random.default_rng(0)
    states = rng.standard_normal((300, 7)).astype(np.float32)
    r1, r2, a, b = rng.random(300), rng.random(300), 2.5, -0.7
    for center in (True, False):
        z = lambda r, center=center: agent.infer_z(states, r, normalise=False, center=center)  # noqa: E731
        assert np.allclose(z(a * r1 + b * r2), a * z(r1) + b * z(r2), rtol=1e-4, atol=1e-6)
        zn = agent.infer_z(states, r1, center=center)
        assert np.linalg.norm(zn) == pytest.approx(np.sqrt(6), rel=1e-5)
        assert np.allclose(zn / np.linalg.norm(zn), z(r1) / np.linalg.norm(z(r1)), atol=1e-5)
    # the definition: the mean of phi(s') r(s'), centred by default for NCE only
    with torch.no_grad():
        phi = agent.phi(torch.from_numpy(states)).numpy()
    r = r1 - r1.mean() if objective == "nce" else r1
    assert np.allclose(agent.infer_z(states, r1, normalise=False), (phi * r[:, None]).mean(0), atol=1e-6)


def test_nce_update_uses_the_stored_z_and_actor_leaves_psi_alone():
    torch.manual_seed(0)
    cfg = ContrastiveConfig(objective="nce", z_dim=4, hidden_dim=16, batch_size=8)
    agent = CA.ContrastiveAgent(5, 2, cfg)
    g = torch.Generator().manual_seed(1)
    batch = dict(
        obs=torch.randn(8, 5, generator=g),
        action=torch.rand(8, 2, generator=g) * 2 - 1,
        meta=networks.sphere_normalise(torch.randn(8, 4, generator=g)),
        future_obs=torch.randn(8, 5, generator=g),
        rho_obs=torch.randn(8, 5, generator=g),
    )
    with torch.no_grad():
        want, _ = C.nce_loss(
            agent.log_psi(batch["obs"], batch["action"], batch["meta"])[0],
            agent.backward_net(batch["future_obs"]),
            agent.backward_net(batch["rho_obs"]),
        )
    m = agent.update(batch)
    assert float(m["nce_loss"]) == pytest.approx(float(want), rel=1e-5)
    psi_before = [p.clone() for p in agent.forward_net.parameters()]
    agent.update_actor(batch["obs"], batch["meta"])
    assert all(torch.equal(p, q) for p, q in zip(psi_before, agent.forward_net.parameters()))
    assert all(p.requires_grad for p in agent.forward_net.parameters())


def test_fb_targets_move_tau_of_the_way():
    # the update's arithmetic is test_agents'; here: both of FB's target pairs are registered for it
    torch.manual_seed(0)
    agent = CA.ContrastiveAgent(5, 2, ContrastiveConfig(objective="fb", z_dim=4, hidden_dim=16, batch_size=8))
    pairs = [(agent.forward_net, agent.forward_target), (agent.backward_net, agent.backward_target)]
    with torch.no_grad():
        for online, _ in pairs:
            for p in online.parameters():
                p.add_(1.0)
    before = [[p.clone() for p in target.parameters()] for _, target in pairs]
    agent.soft_update_target()
    tau = agent.cfg.tau
    for (online, target), old_params in zip(pairs, before):
        for old, new, on in zip(old_params, target.parameters(), online.parameters()):
            assert torch.allclose(new, (1 - tau) * old + tau * on, atol=1e-6)
    assert torch.allclose(agent.phi(torch.randn(3, 5)).norm(dim=-1), torch.full((3,), 2.0))  # FB: |B| = sqrt(d)


# ---------------------------------------------------------------------------- rewards and end to end


def test_recomputed_rewards_of_rho_equal_the_env_rewards():
    """What zero_shot does: ρ states sampled from a replay buffer (as snapshots store them), rewards
    recomputed from their physics by a separately built env of the task."""
    env = envs.make_env("walker_run", 0)
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(100, env.obs_dim, env.action_dim, 0, env.physics_state().shape[0])
    ts = env.reset()
    for _ in range(40):
        obs = ts.observation
        action = rng.uniform(-1, 1, env.action_dim).astype(np.float32)
        ts = env.step(action)
        buf.add(obs, action, ts.reward, ts.discount, ts.observation, np.zeros(0), env.physics_state())
    rho = CA.sample_rho(buf, rng, 60)
    physics = rho["physics"].numpy()
    recomputed = envs.make_env("walker_run", 123).reward_of_states(physics)
    slots = [int(np.flatnonzero((buf.physics[:40] == p).all(1))[0]) for p in physics]
    assert np.allclose(recomputed, buf.reward[slots], atol=1e-6)
    assert np.array_equal(rho["next_obs"].numpy(), buf.next_obs[slots])
    assert buf.reward[:40].std() > 0  # not a trivially constant reward


def pretrain_contrastive(domain, objective, seed, profile, out_dir, progress):
    return runs.pretrain(domain, seed, profile, out_dir, progress, algorithm=ContrastivePretraining(objective))


@pytest.fixture(scope="module")
def tiny_contrastive(tmp_path_factory):
    root = tmp_path_factory.mktemp("contrastive")
    for objective in C.OBJECTIVES:
        pretrain_contrastive("walker", objective, 0, get_profile("tiny"), root / objective, progress=False)
    return root


@pytest.mark.parametrize("objective", ["nce", "fb"])
def test_tiny_pretraining_and_zero_shot(tiny_contrastive, objective):
    import json

    import pandas as pd

    p = get_profile("tiny")
    out = tiny_contrastive / objective
    snap = torch.load(out / f"snapshot_{p.pretrain_frames}.pt", weights_only=True)
    assert snap["domain"] == "walker" and snap["objective"] == objective and snap["obs_dim"] == 24
    assert snap["rho"]["physics"].dtype == torch.float64
    assert len(snap["rho"]["next_obs"]) == len(snap["rho"]["physics"]) == p.contrastive.reward_samples
    assert snap["contrastive_config"] == dataclasses.asdict(dataclasses.replace(p.contrastive, objective=objective))
    assert all((out / f"snapshot_{f}.pt").exists() for f in p.snapshot_frames)
    curve = pd.read_csv(out / "eval.csv")
    assert curve["frame"].tolist() == list(range(0, p.pretrain_frames + 1, p.eval_every))
    assert curve["method"].iloc[0] == f"contrastive_{objective}"
    metrics = pd.read_csv(out / "metrics.csv")
    assert metrics["frame"].min() >= p.seed_frames
    assert (
        {"nce_loss", "f_rho_mean"} <= set(metrics) if objective == "nce" else {"fb_loss", "ortho_loss"} <= set(metrics)
    )
    assert json.loads((out / "run.json").read_text())["frames_per_second"] > 0

    res = ZS.zero_shot(out / f"snapshot_{p.pretrain_frames}.pt", "walker_run", 0, episodes=1, reward_samples=200)
    assert res["task"] == "walker_run" and len(res["returns"]) == 1 and res["reward_samples"] == 200
    assert np.isfinite(res["mean"]) and 0 <= res["mean"] <= 1000 and res["z_norm"] > 0


def test_zero_shot_refuses_another_domain_and_too_many_samples(tiny_contrastive):
    path = tiny_contrastive / "nce" / f"snapshot_{get_profile('tiny').pretrain_frames}.pt"
    with pytest.raises(ValueError, match="walker.*quadruped"):
        ZS.zero_shot(path, "quadruped_run", 0, episodes=1)
    with pytest.raises(ValueError, match="reward_samples"):
        ZS.zero_shot(path, "walker_run", 0, episodes=1, reward_samples=10**6)


def test_unknown_objective_refused_before_any_output(tmp_path):
    out = tmp_path / "never"
    with pytest.raises(ValueError, match="'nce', 'fb'|nce, fb"):
        pretrain_contrastive("walker", "infonce", 0, "tiny", out, progress=False)
    assert not out.exists()
    with pytest.raises(ValueError, match="nce, fb"):
        CA.ContrastiveAgent(5, 2, ContrastiveConfig(objective="infonce"))


def test_random_policy_returns_are_seeded_and_a_floor():
    res = rollouts.random_policy_returns("walker_run", 0, episodes=2)
    assert res["task"] == "walker_run" and len(res["returns"]) == 2 and res["mean"] == np.mean(res["returns"])
    assert rollouts.random_policy_returns("walker_run", 0, episodes=2) == res, "a seed gives its returns again"
    assert rollouts.random_policy_returns("walker_run", 1, episodes=2)["returns"] != res["returns"]
    assert 0 <= res["mean"] < 100, "random actions stay far below the expert's 796"


@pytest.mark.parametrize("objective", ["nce", "fb"])
def test_bf16_updates_are_finite(objective):
    torch.manual_seed(0)
    cfg = ContrastiveConfig(objective=objective, z_dim=4, hidden_dim=16, batch_size=16, precision="bf16")
    agent = CA.ContrastiveAgent(5, 2, cfg)
    buf = ReplayBuffer(200, 5, 2, 4)
    rng = np.random.default_rng(0)
    for t in range(200):
        buf.add(
            rng.standard_normal(5),
            rng.uniform(-1, 1, 2),
            0.0,
            1.0,
            rng.standard_normal(5),
            networks.sphere_normalise(torch.randn(1, 4))[0].numpy(),
            last=t % 50 == 49,
        )
    for _ in range(3):
        metrics = agent.learn(buf, rng)
    assert all(torch.isfinite(v) and v.dtype == torch.float32 for v in metrics.values())
    assert agent.act(np.zeros(5, np.float32), np.ones(4, np.float32), explore=True).dtype == np.float32


def test_a_contrastive_run_of_an_unknown_objective_or_domain_is_refused_as_it_is_named():

    with pytest.raises(ValueError, match="unknown objective 'infonce'; valid objectives: nce, fb"):
        runs.ContrastiveRun("walker", "infonce", 0)
    with pytest.raises(ValueError, match="unknown domain 'cheetah'; valid domains: walker, quadruped, jaco"):
        runs.ContrastiveRun("cheetah", "nce", 0)
