"""Update throughput: the cost of one update, path by path, with its FLOPs and what bounds it.

Cost of one update, for each network size (optimisation_paths.SIZES) and each path (optimisation_paths.PATHS), on a fixed
random batch with walker's sizes (obs 24, action 6, skills 16):
  pretrain: DDPGAgent(diayn=True), meta = one-hot skill: discriminator + critic + actor;
  finetune: method `same` (UniformMix head, meta_dim 0, no discriminator): critic + actor.
The paths of one (size, phase) are timed side by side, in alternating rounds (together with their
matmul replays, see matmul_ceiling.py); the median round and the best (fastest) round are
reported, and the speed-up is plain ms / path ms of either (on a shared VM the two differ a lot:
the best round is the machine undisturbed). The first update of each agent is timed apart
(first_update_s: one-time costs, torch.compile's compilation). Fixed cost: the same update at
hidden = batch = FIXED_COST_WIDTH, whose arithmetic is nearly nil, bounds what any path can gain at
the small size.

FLOPs per update, counted from the nn.Linear shapes of the agent's networks (bias, LayerNorm,
activations, losses and Adam are left out: they are O(B·width), the matmuls O(B·width²); so is the
twin Q heads' block-diagonal output matmul, not an nn.Linear: 2·B·(2·width)·2 per product).
For an nn.Linear with in_features i, out_features o applied to a batch of B rows:
    forward                                       2·B·i·o
    backward, weight gradient  (weight trained)   2·B·i·o
    backward, input gradient   (input needs it)   2·B·i·o
so a trained layer inside a network costs 2·B·i·o forward + 4·B·i·o backward; a frozen layer that
the gradient must pass through (the critic inside the actor loss, requires_grad_(False)) costs
2·B·i·o backward; a no-grad forward (the TD target) costs nothing backward; and the first layer of
a network, whose input is data (obs ‖ z ‖ a, no gradient wanted), only needs its weight gradient,
2·B·i·o, which is what autograd computes.
One update (agents.DDPGAgent.update), network by network, for a batch of B:
    discriminator(next_obs)           forward + backward, trained         (pretraining only)
    head(next_obs), actor(next_obs)   forward, no grad                    (target action)
    critic_target(next_obs, z, a')    forward, no grad                    (TD target)
    head(obs) (detached)              forward only                        (critic's z)
    critic(obs, z, a)                 forward + backward, trained         (TD loss)
    head(obs), actor(obs)             forward + backward, trained         (actor loss)
    critic(obs, z, actor(obs))        forward + input-gradient backward   (critic frozen)
(the `same` and DIAYN heads have no Linear layers; a Controller head would be counted too.)
The count is checked against a second one taken by hooks on every nn.Linear during one real update
(forward hooks for the calls, gradient hooks on their outputs for the backward part).
Achieved GFLOP/s = FLOPs per update / seconds per update, also as % of the fp32 and bf16 peaks
(matmul_peak.py); where bf16 is not measured (a CPU that only emulates it) the % of the bf16 peak is
None in the record and — in the report. Where bf16 is not native, a (size, path) whose agent computes
in bf16 (e.g. `optimised` at a profile with precision="bf16") is skipped (bench.py's `skip`).
"""

from __future__ import annotations

import dataclasses
import functools
import statistics

import torch
from matmul_ceiling import ceiling_fields, matmul_replay, record_matmuls
from matmul_peak import speed_probe
from optimisation_paths import REFERENCE_PATH, fmt_knobs, knobs, make_agent, make_batch, path_config
from timing import CpuMeter, alternating_rounds, calls_per_round, fmt_table, num, pct, time_calls
from torch import nn

from paperlib.rl.agents import DDPGAgent

FIXED_COST_WIDTH = 8  # hidden and batch of the fixed-cost rows


# ---- FLOPs -------------------------------------------------------------------------------------
def linears(module: nn.Module | None) -> list[tuple[str, int, int]]:
    if module is None:
        return []
    return [(name, m.in_features, m.out_features) for name, m in module.named_modules() if isinstance(m, nn.Linear)]


def pass_flops(module, B: int, *, backward: bool, train_weights: bool, input_grad: bool) -> tuple[int, int]:
    """(forward, backward) FLOPs of one pass of a network over B rows, by the docstring's formula.

    The first nn.Linear in module order reads the network's input (true for Actor, Critic and
    Discriminator); every later one reads something that depends on trained weights or on a
    gradient-carrying input, so it needs its input gradient whenever any gradient flows.
    """
    fwd = bwd = 0
    for k, (_, i, o) in enumerate(linears(module)):
        mm = 2 * B * i * o
        fwd += mm
        if backward:
            bwd += mm * train_weights
            bwd += mm * (input_grad if k == 0 else (input_grad or train_weights))
    return fwd, bwd


def count_update_flops(agent: DDPGAgent, B: int) -> dict:
    """FLOPs of one DDPGAgent.update, pass by pass, as read from agents.py."""
    head_trained = any(p.requires_grad for p in agent.head.parameters())
    passes = []
    if agent.discriminator is not None:
        passes.append(("discriminator fwd+bwd", agent.discriminator, True, True, False))
    passes += [
        ("target: head(next_obs), no grad", agent.head, False, False, False),
        ("target: actor(next_obs), no grad", agent.actor, False, False, False),
        ("target: critic_target, no grad", agent.critic_target, False, False, False),
        ("critic loss: head(obs), detached", agent.head, False, False, False),
        ("critic loss: critic fwd+bwd", agent.critic, True, True, False),
        ("actor loss: head(obs) fwd+bwd", agent.head, head_trained, head_trained, False),
        ("actor loss: actor fwd+bwd", agent.actor, True, True, head_trained),
        ("actor loss: critic fwd + input-grad bwd (frozen)", agent.critic, True, False, True),
    ]
    rows, total_f, total_b = [], 0, 0
    for name, module, backward, train_w, in_grad in passes:
        f, b = pass_flops(module, B, backward=backward, train_weights=train_w, input_grad=in_grad)
        if f or b:
            rows.append({"pass": name, "forward": f, "backward": b})
        total_f += f
        total_b += b
    return dict(forward=total_f, backward=total_b, total=total_f + total_b, passes=rows)


def hooked_update_flops(agent: DDPGAgent, batch: dict) -> dict:
    """FLOPs of one real update, seen by hooks on every nn.Linear (a check of count_update_flops)."""
    counts = dict(forward=0, backward=0, calls=0)
    handles = []

    def fwd_hook(module, inputs, output):
        x = inputs[0]
        rows = x.numel() // x.shape[-1]
        mm = 2 * rows * module.in_features * module.out_features
        counts["forward"] += mm
        counts["calls"] += 1
        if torch.is_grad_enabled() and output.requires_grad:
            per = mm * bool(module.weight.requires_grad) + mm * bool(x.requires_grad)

            def grad_hook(grad, per=per):
                counts["backward"] += per

            output.register_hook(grad_hook)

    for m in agent.modules():
        if isinstance(m, nn.Linear):
            handles.append(m.register_forward_hook(fwd_hook))
    try:
        agent.update(batch)
    finally:
        for h in handles:
            h.remove()
    counts["total"] = counts["forward"] + counts["backward"]
    return counts


# ---- time per update ---------------------------------------------------------------------------
def time_updates(agent: DDPGAgent, batch: dict, n: int) -> float:
    return time_calls(lambda: agent.update(batch), n, agent.device)


def bench_updates(size: str, phase: str, paths: list[str], device, args, width: int | None = None) -> list[dict]:
    """Time one update per path side by side, with its matmul ceiling; `width` overrides hidden and batch
    (the fixed-cost rows, which have no ceiling)."""
    cfgs = {p: path_config(size, p) for p in paths}
    if width is not None:
        cfgs = {p: dataclasses.replace(c, hidden_dim=width, batch_size=width) for p, c in cfgs.items()}
    B = cfgs[paths[0]].batch_size
    agents = {p: make_agent(cfgs[p], phase, device) for p in paths}
    batch = make_batch(agents[paths[0]], B, device)
    flops = count_update_flops(agents[paths[0]], B)
    check = hooked_update_flops(make_agent(cfgs[REFERENCE_PATH], phase, device), batch)
    # the matmul ceiling, for the network sizes (the fixed-cost rows' matmuls are nearly nil)
    matmuls = {p: record_matmuls(cfgs[p], phase, batch, device) for p in paths} if width is None else {}
    replays = {p: matmul_replay(calls, device) for p, calls in matmuls.items()}
    n_of, first_of, n_mm = {}, {}, {}
    for p, agent in agents.items():
        first_of[p] = time_updates(agent, batch, 1)  # one-time costs (and torch.compile) land here
        for _ in range(args.warmup - 1):
            agent.update(batch)
        n_of[p] = calls_per_round(lambda agent=agent: agent.update(batch), device, args.round_seconds)
    for p, replay in replays.items():
        replay()  # warm-up
        n_mm[p] = calls_per_round(replay, device, args.round_seconds)
    timed = {}  # each round: every path's updates, each followed by its matmuls alone
    for p in paths:
        timed[p] = functools.partial(time_updates, agents[p], batch, n_of[p])
        if p in replays:
            timed[p, "matmuls"] = functools.partial(time_calls, replays[p], n_mm[p], device)
    probe = speed_probe(device)
    with CpuMeter() as meter:
        times = alternating_rounds(timed, args.rounds)
    out = []
    for p in paths:
        s = statistics.median(times[p])
        row = dict(
            size=size,
            phase=phase,
            path=p,
            knobs=knobs(cfgs[p], size),
            hidden=cfgs[p].hidden_dim,
            batch=B,
            first_update_s=round(first_of[p], 3),
            updates_timed=n_of[p] * args.rounds,
            rounds=args.rounds,
            ms_per_update=round(s * 1e3, 3),
            ms_best=round(min(times[p]) * 1e3, 3),
            ms_rounds=[round(t * 1e3, 3) for t in times[p]],
            flops_per_update=flops["total"],
            flops_forward=flops["forward"],
            flops_backward=flops["backward"],
            flops_passes=flops["passes"],
            flops_hook_check=check["total"],
            flops_check_ok=check["total"] == flops["total"],
            gflops_achieved=round(flops["total"] / s / 1e9, 2),
            cpu_others=meter.others,
            cpu_steal=meter.steal,
            probe_gflops=probe,
        )
        if p in replays:
            row.update(ceiling_fields(matmuls[p], times[p, "matmuls"], s, flops["total"]))
        out.append(row)
    return out


def update_rows(sizes: list[str], paths: list[str], device, args, skip=()) -> list[dict]:
    """bench_updates of every size and phase, with each path's speed-ups over plain; the (size, path)
    pairs in `skip` are left out."""
    updates = []
    for size in sizes:
        here = [p for p in paths if (size, p) not in skip]
        for phase in ("pretrain", "finetune"):
            print(f"[bench] updates: {size} {phase} ...", flush=True)
            rows = bench_updates(size, phase, here, device, args)
            ref = next(r for r in rows if r["path"] == REFERENCE_PATH)
            for r in rows:
                r["speedup"] = round(ref["ms_per_update"] / r["ms_per_update"], 3)
                r["speedup_best"] = round(ref["ms_best"] / r["ms_best"], 3)
                # the speed-up this path would have if only its matmuls took time
                r["speedup_ceiling"] = round(ref["ms_per_update"] / r["matmul_ms"], 3)
            updates += rows
    return updates


def fixed_cost_rows(sizes: list[str], paths: list[str], device, args, skip=()) -> list[dict]:
    """bench_updates at hidden = batch = FIXED_COST_WIDTH, when the small size is benched (the
    (size, path) pairs in `skip` left out)."""
    fixed_cost = []
    if "small" in sizes:  # what an update costs when its arithmetic is nearly nil
        here = [p for p in paths if ("small", p) not in skip]
        for phase in ("pretrain", "finetune"):
            print(f"[bench] fixed cost: {phase} at hidden = batch = {FIXED_COST_WIDTH} ...", flush=True)
            fixed_cost += bench_updates("small", phase, here, device, args, width=FIXED_COST_WIDTH)
    return fixed_cost


def add_peak_shares(updates: list[dict], peak: dict) -> None:
    """Each update row's achieved GFLOP/s and its ceiling as % of the run's peaks (matmul_peak.combine_peaks);
    the bf16 shares are None where the run has no bf16 peak (not measured: bf16 not native)."""
    bf16 = peak.get("bf16", {}).get("peak_gflops")
    for r in updates:
        r["pct_fp32_peak"] = round(100 * r["gflops_achieved"] / peak["fp32"]["peak_gflops"], 2)
        r["pct_bf16_peak"] = round(100 * r["gflops_achieved"] / bf16, 2) if bf16 else None
        r["ceiling_pct_bf16_peak"] = round(100 * r["gflops_ceiling"] / bf16, 2) if bf16 else None


# ---- report ------------------------------------------------------------------------------------
def report_updates(updates: list[dict]) -> list[str]:
    """The table of one update per size, phase and path."""
    rows = []
    for r in updates:
        rows.append(
            [
                r["size"],
                r["phase"],
                r["path"],
                fmt_knobs(r["knobs"]),
                f"{r['hidden']}/{r['batch']}",
                f"{r['first_update_s']:.2f}",
                f"{r['ms_per_update']:.2f}",
                f"{r['ms_best']:.2f}",
                f"{r['flops_per_update'] / 1e9:.3f}",
                f"{r['gflops_achieved']:.1f}",
                f"{r['pct_fp32_peak']:.1f}",
                num(r.get("pct_bf16_peak")),
                f"{r['speedup']:.2f}x",
                f"{r['speedup_best']:.2f}x",
                "ok" if r["flops_check_ok"] else f"MISMATCH {r['flops_hook_check']}",
                pct(r.get("cpu_others")),
                r.get("probe_gflops"),
            ]
        )
    return [
        "",
        "One update on a fixed batch (ms/upd: median of alternating rounds, best: the fastest round; "
        "speed-up = plain ms / path ms, of the medians and of the best rounds; GFLOP/s of the median)",
        fmt_table(
            [
                "size",
                "phase",
                "path",
                "knobs",
                "hid/B",
                "1st upd s",
                "ms/upd",
                "best",
                "GFLOP/upd",
                "GFLOP/s",
                "%fp32pk",
                "%bf16pk",
                "speed-up",
                "best",
                "flops chk",
                "other%",
                "probe",
            ],
            rows,
        ),
    ]


def report_fixed_cost(updates: list[dict], fixed_cost: list[dict]) -> list[str]:
    """The fixed-cost table, each row beside the small-size update of its phase and path."""
    small = {(r["phase"], r["path"]): r["ms_per_update"] for r in updates if r["size"] == "small"}
    rows = []
    for r in fixed_cost:
        here, plain = small.get((r["phase"], r["path"])), small.get((r["phase"], REFERENCE_PATH))
        rows.append(
            [
                r["phase"],
                r["path"],
                f"{r['ms_per_update']:.2f}",
                f"{r['ms_best']:.2f}",
                f"{100 * r['ms_per_update'] / here:.0f}" if here else "?",
                f"{plain / r['ms_per_update']:.2f}x" if plain else "?",
            ]
        )
    return [
        "",
        f"Fixed cost of one update: the same update at hidden = batch = {FIXED_COST_WIDTH}, whose "
        "arithmetic is nearly nil (Python, dispatch, autograd, optimiser bookkeeping); % of small = share "
        "of the small-size update; bound = small plain ms / this: the most a path with this fixed cost "
        "can speed up the small update, however fast its arithmetic.",
        fmt_table(["phase", "path", "ms/upd", "best", "% of small", "bound"], rows),
    ]
