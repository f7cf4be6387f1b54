#!/usr/bin/env python
"""How fast DIAYN + DDPG trains here: matmul peak, cost of one update, frames per second of the real loop.

Run from the repository root:  python benchmarks/bench.py [--out build/bench.json] [--quick]

What it measures, on the device paperlib would use (cuda if available, else cpu; PAPERLIB_DEVICE
overrides; on cpu torch's thread count is used as it is):

1. Matmul peak: GFLOP/s of an n x n @ n x n matmul (n = 1024, 2048; 2 n^3 FLOPs each) in float32
   and bfloat16, after warm-up. The peak of a dtype is the best of its sizes.
2. Cost of one update, for each network size (SIZES) and each path (PATHS), on a fixed random
   batch with walker's sizes (obs 24, action 6, skills 16):
     pretrain: DDPGAgent(diayn=True), meta = one-hot skill: discriminator + critic + actor;
     finetune: method `same` (UniformMix head, meta_dim 0, no discriminator): critic + actor.
   The paths of one (size, phase) are timed side by side, in alternating rounds; the median
   round and the best (fastest) round are reported, and the speed-up is plain ms / path ms of
   either (on a shared VM the two differ a lot: the best round is the machine undisturbed). The
   first update of each agent is timed apart (first_update_s: one-time costs, torch.compile's
   compilation). Fixed cost: the same update at hidden = batch = FIXED_COST_WIDTH, whose
   arithmetic is nearly nil, bounds what any path can gain at the small size.
3. FLOPs per update, counted from the nn.Linear shapes of the agent's networks (bias, LayerNorm,
   activations, losses and Adam are left out: they are O(B·width), the matmuls O(B·width²); so is
   the twin Q heads' block-diagonal output matmul, not an nn.Linear: 2·B·(2·width)·2 per product).
   For an nn.Linear with in_features i, out_features o applied to a batch of B rows:
       forward                                       2·B·i·o
       backward, weight gradient  (weight trained)   2·B·i·o
       backward, input gradient   (input needs it)   2·B·i·o
   so a trained layer inside a network costs 2·B·i·o forward + 4·B·i·o backward; a frozen layer
   that the gradient must pass through (the critic inside the actor loss, requires_grad_(False))
   costs 2·B·i·o backward; a no-grad forward (the TD target) costs nothing backward; and the
   first layer of a network, whose input is data (obs ‖ z ‖ a, no gradient wanted), only needs
   its weight gradient, 2·B·i·o, which is what autograd computes.
   One update (agents.DDPGAgent.update), network by network, for a batch of B:
       discriminator(next_obs)           forward + backward, trained         (pretraining only)
       head(next_obs), actor(next_obs)   forward, no grad                    (target action)
       critic_target(next_obs, z, a')    forward, no grad                    (TD target)
       head(obs) (detached)              forward only                        (critic's z)
       critic(obs, z, a)                 forward + backward, trained         (TD loss)
       head(obs), actor(obs)             forward + backward, trained         (actor loss)
       critic(obs, z, actor(obs))        forward + input-gradient backward   (critic frozen)
   (the `same` and DIAYN heads have no Linear layers; a Controller head would be counted too.)
   The count is checked against a second one taken by hooks on every nn.Linear during one real
   update (forward hooks for the calls, gradient hooks on their outputs for the backward part).
   Achieved GFLOP/s = FLOPs per update / seconds per update, also as % of the fp32 and bf16 peaks.
   Matmul ceiling: the matmuls of one eager update are recorded at the dispatcher (forward and
   backward; op, shapes, strides, dtypes) and replayed alone on random tensors, timed in the same
   alternating rounds as the updates. FLOPs per update / their time = the ceiling GFLOP/s (and %
   of peak) of an update whose non-matmul work took no time; plain ms / a path's matmul ms = the
   ceiling of its speed-up. (The record also counts the block-diagonal output matmul, see above.)
4. Frames per second of the real loop (paperlib.training.pretrain on walker, then finetune of
   `same` on walker_run from that run's last snapshot), for each size and path, with short
   frame counts, few seed frames and one eval episode at frame 0 and at the end. Reported:
   fps of run.json (frames / train_seconds, the evals included), fps without the evals, and the
   steady fps after the seed frames and the first WARM_UPDATES updates (the part with an update
   every `update_every` frames; one-time costs such as torch.compile left out), with the share
   of that steady time spent inside agent.update. The evals and updates are timed by
   wrapping paperlib.training.evaluate and the agent class within this process only (on cuda the
   update share is host time: updates are not synchronised, as in the real loop).
   A loop run whose estimate (from the update timings) would overshoot --budget is skipped, one
   still going at the deadline is stopped (its fps so far kept); both are reported. The cheapest
   sizes run first.
   --quick shrinks every count and runs the loop at the small size only (--loop-sizes overrides).

Each measurement also records how much CPU other processes and the hypervisor (steal) took
meanwhile (other%); the report warns when that is high, since such timings are contended. And
each records a speed probe (bf16 GFLOP/s of a 0.2 s n=1024 matmul just before it): on a shared VM
the machine's own speed drifts a lot with nothing else running, and the probe shows by how much.

Adding an optimisation path: one more entry in PATHS (AgentConfig fields to override on top of
the profile's own AgentConfig), and in DEFAULT_PATHS to run it without --paths. "plain" sets every
field of OPTIMISATION_KNOBS to its AgentConfig default (off); a new knob goes into that tuple (the
script warns about AgentConfig fields it knows neither as knob nor as hyperparameter).
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

try:
    import paperlib  # noqa: F401
except ImportError:  # run from a checkout without the editable install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch
from torch import nn
from torch.utils._python_dispatch import TorchDispatchMode

from paperlib import methods
from paperlib.agents import DDPGAgent, resolve_device
from paperlib.config import PROFILES, AgentConfig, Profile

# ---- the table of what is compared -------------------------------------------------------------
# AgentConfig fields that change how fast an update runs, not what it computes. Each one's
# AgentConfig default is its "off" value; the plain path sets them all to that.
OPTIMISATION_KNOBS: tuple[str, ...] = ("precision", "fused_adam", "compile", "cuda_graph")
# every other AgentConfig field (checked at start-up, so a new knob cannot slip into "plain" unseen)
HYPERPARAMETERS: tuple[str, ...] = ("hidden_dim", "batch_size", "lr", "gamma", "nstep", "tau", "stddev",
                                    "stddev_clip", "update_every", "skill_dim", "skill_every")
_DEFAULTS = {f.name: f.default for f in dataclasses.fields(AgentConfig)}

# Each path: AgentConfig fields set on top of the profile's own AgentConfig.
#   plain:      every optimisation knob off (eager float32): the reference of every speed-up;
#   optimised:  the profile's AgentConfig exactly as the profile sets it;
#   the others: one knob on top of the profile, to see what it adds (opt-in with --paths).
PATHS: dict[str, dict] = {
    "plain": {k: _DEFAULTS[k] for k in OPTIMISATION_KNOBS},
    "optimised": {},
    "compiled": dict(compile=True),  # torch.compile: its compile time is excluded from the timings
    "bf16": dict(precision="bf16"),
    "fp32": dict(precision="fp32"),
    "graphed": dict(cuda_graph=True),  # CUDA graph of the whole update (cuda only; on cpu = optimised)
}
DEFAULT_PATHS: tuple[str, ...] = ("plain", "optimised")
CUDA_DEFAULT_PATHS: tuple[str, ...] = ("plain", "optimised", "graphed")
REFERENCE_PATH = "plain"
SIZES: tuple[str, ...] = ("paper", "small")  # profile names; their AgentConfig gives hidden and batch

# walker: obs 24, action 6; DIAYN's 16 skills come from the AgentConfig (skill_dim)
OBS_DIM, ACTION_DIM = 24, 6
PRETRAIN_DOMAIN, FINETUNE_TASK, FINETUNE_METHOD = "walker", "walker_run", "same"

# frames of the loop runs: (pretrain frames, finetune frames, seed frames), per size
LOOP_FRAMES = {"paper": (700, 700, 400), "small": (3_000, 3_000, 500)}
LOOP_FRAMES_QUICK = {"paper": (110, 110, 100), "small": (150, 150, 100)}
FIXED_COST_WIDTH = 8  # hidden and batch of the fixed-cost rows
WARM_UPDATES = 3  # first updates of a loop run, left out of its steady fps (one-time costs, compile)
BUSY_WARN = 0.15  # warn when other processes keep more than this fraction of the CPUs busy


# ---- device ------------------------------------------------------------------------------------
def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def machine_info(device: torch.device) -> dict:
    info = dict(device=str(device), torch=torch.__version__, python=platform.python_version(),
                threads=torch.get_num_threads(), cpu_count=os.cpu_count(), platform=platform.platform())
    try:
        info["cpu_capability"] = torch.backends.cpu.get_cpu_capability()
    except Exception:  # older torch
        pass
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu_model"] = line.split(":", 1)[1].strip()
                flags = next((ln for ln in Path("/proc/cpuinfo").read_text().splitlines()
                              if ln.startswith("flags")), "")
                info["cpu_flags"] = sorted(f for f in flags.split() if f.startswith(("amx", "avx512_bf16", "avx512f")))
                break
    if device.type == "cuda":
        info["gpu"] = torch.cuda.get_device_name(device)
    return info


def _cpu_sample():
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    steal = v[7] if len(v) > 7 else 0
    return sum(v[:8]), v[3] + v[4], steal, time.process_time()


class CpuMeter:
    """How much of the machine other processes (and the hypervisor: steal) took during a block.

    others = (busy CPU time of the whole machine - this process's CPU time) / (cores x wall time);
    this process's CPU time includes its threads' OpenMP spinning, so `others` is other work only.
    """

    def __enter__(self):
        try:
            self._s0 = _cpu_sample()
        except (OSError, IndexError, ValueError):
            self._s0 = None
        self.others = self.steal = None
        return self

    def __exit__(self, *exc):
        if self._s0 is None:
            return False
        t1, i1, st1, p1 = _cpu_sample()
        t0, i0, st0, p0 = self._s0
        total = max(t1 - t0, 1)
        hz = os.sysconf("SC_CLK_TCK")
        self.others = round(max(0.0, ((total - (i1 - i0)) - (p1 - p0) * hz) / total), 3)
        self.steal = round((st1 - st0) / total, 3)
        return False


def cpu_busy_elsewhere(seconds: float = 0.5) -> float | None:
    """Fraction of all CPUs kept busy by other processes during `seconds` while this one sleeps."""
    with CpuMeter() as m:
        time.sleep(seconds)
    return m.others


# ---- 1. matmul peak ----------------------------------------------------------------------------
def matmul_gflops(n: int, dtype: torch.dtype, device: torch.device, seconds: float, warmup: int) -> float:
    a = torch.randn(n, n, device=device).to(dtype)
    b = torch.randn(n, n, device=device).to(dtype)
    for _ in range(warmup):
        torch.mm(a, b)
    sync(device)
    t0 = time.perf_counter()
    torch.mm(a, b)
    sync(device)
    once = time.perf_counter() - t0
    reps = max(2, math.ceil(seconds / max(once, 1e-6)))
    t0 = time.perf_counter()
    for _ in range(reps):
        torch.mm(a, b)
    sync(device)
    dt = time.perf_counter() - t0
    return 2 * n ** 3 * reps / dt / 1e9


def speed_probe(device: torch.device) -> float:
    """bf16 GFLOP/s of a short n=1024 matmul now: how fast this (shared) machine runs at this moment."""
    return round(matmul_gflops(1024, torch.bfloat16, device, seconds=0.2, warmup=2), 1)


def measure_peak(device, sizes, seconds, warmup) -> dict:
    """{dtype: {str(n): GFLOP/s}} for the square matmuls of `sizes`."""
    return {name: {str(n): round(matmul_gflops(n, dtype, device, seconds, warmup), 1) for n in sizes}
            for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16))}


def combine_peaks(start: dict, end: dict, probes: list[float]) -> dict:
    """The peak of a dtype is the fastest matmul seen in the run: at its start, at its end, and
    (bf16) in the speed probes. A peak measured in a slow minute would overstate every % of peak."""
    out = {}
    for name in start:
        seen = [*start[name].values(), *end[name].values(), *(probes if name == "bf16" else [])]
        out[name] = dict(gflops_by_n_start=start[name], gflops_by_n_end=end[name], peak_gflops=max(seen))
    return out


# ---- agents, batches, paths --------------------------------------------------------------------
def path_config(size: str, path: str) -> AgentConfig:
    return dataclasses.replace(PROFILES[size].agent, **PATHS[path])


def knobs(cfg: AgentConfig, size: str) -> dict:
    """The fields in which `cfg` differs from the plain path of its size (what the path turns on)."""
    plain = path_config(size, REFERENCE_PATH)
    return {k: getattr(cfg, k) for k in OPTIMISATION_KNOBS if getattr(cfg, k) != getattr(plain, k)}


def make_agent(cfg: AgentConfig, phase: str, device: torch.device, seed: int = 0) -> DDPGAgent:
    torch.manual_seed(seed)
    if phase == "pretrain":
        return DDPGAgent(OBS_DIM, ACTION_DIM, cfg, meta_dim=cfg.skill_dim, diayn=True, device=str(device))
    m = methods.METHODS[FINETUNE_METHOD]
    head = m.make_head(OBS_DIM, cfg.skill_dim, cfg.hidden_dim)
    return DDPGAgent(OBS_DIM, ACTION_DIM, cfg, meta_dim=m.meta_dim(cfg.skill_dim), head=head,
                     device=str(device))


def make_batch(agent: DDPGAgent, batch_size: int, device: torch.device, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    B, k = batch_size, agent.meta_dim
    meta = torch.zeros(B, k)
    if k:
        meta[torch.arange(B), torch.randint(k, (B,), generator=g)] = 1.0
    cfg = agent.cfg
    batch = dict(
        obs=torch.randn(B, OBS_DIM, generator=g),
        action=torch.rand(B, ACTION_DIM, generator=g) * 2 - 1,
        reward=torch.rand(B, generator=g),
        discount=torch.full((B,), cfg.gamma ** cfg.nstep),
        next_obs=torch.randn(B, OBS_DIM, generator=g),
        meta=meta,
        next_meta=meta.clone(),
    )
    return {key: v.to(device) for key, v in batch.items()}


# ---- 3. FLOPs ----------------------------------------------------------------------------------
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


# ---- 3b. matmul ceiling ------------------------------------------------------------------------
MATMUL_OPS = (torch.ops.aten.mm.default, torch.ops.aten.addmm.default, torch.ops.aten.bmm.default)


@dataclasses.dataclass(frozen=True)
class TensorSpec:
    """What a matmul was handed, enough to hand it the same again: shape, strides, dtype."""
    shape: tuple[int, ...]
    stride: tuple[int, ...]
    dtype: torch.dtype


class _MatmulRecorder(TorchDispatchMode):
    """Records each matmul an update dispatches (forward and backward): the op, and the shape,
    strides and dtype of each tensor argument, as autocast and autograd handed them to it."""

    def __init__(self):
        super().__init__()
        self.calls: list[tuple] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func in MATMUL_OPS:
            self.calls.append((func, [TensorSpec(tuple(a.shape), a.stride(), a.dtype) if isinstance(a, torch.Tensor)
                                      else a for a in args], dict(kwargs or {})))
        return func(*args, **(kwargs or {}))


def record_matmuls(cfg: AgentConfig, phase: str, batch: dict, device: torch.device) -> list[tuple]:
    """The matmuls of one eager update of a fresh agent of `cfg` (same shapes with or without graphs/compile)."""
    agent = make_agent(dataclasses.replace(cfg, cuda_graph=False, compile=False), phase, device)
    with _MatmulRecorder() as rec:
        agent.update(batch)
    return rec.calls


def dispatched_matmul_flops(calls: list[tuple]) -> int:
    """2·m·k·n of every recorded matmul (addmm's bias add left out)."""
    total = 0
    for func, args, _ in calls:
        a, b = (args[1], args[2]) if func is torch.ops.aten.addmm.default else (args[0], args[1])
        batch = a.shape[0] if func is torch.ops.aten.bmm.default else 1
        (m, k), n = a.shape[-2:], b.shape[-1]
        total += 2 * batch * m * k * n
    return total


def matmul_replay(calls: list[tuple], device: torch.device):
    """A function that runs the recorded matmuls alone, on random tensors of the same shapes, strides
    and dtypes: what the update's matmuls cost with nothing else around them."""
    def tensor(spec: TensorSpec) -> torch.Tensor:
        size = 1 + sum((n - 1) * st for n, st in zip(spec.shape, spec.stride))  # storage the strides reach
        return torch.randn(size, device=device).to(spec.dtype).as_strided(spec.shape, spec.stride)
    prepared = [(func, [tensor(a) if isinstance(a, TensorSpec) else a for a in args], kwargs)
                for func, args, kwargs in calls]

    def run():
        for func, args, kwargs in prepared:
            func(*args, **kwargs)
    return run


# ---- 2. time per update ------------------------------------------------------------------------
def time_calls(fn, n: int, device: torch.device) -> float:
    sync(device)
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    sync(device)
    return (time.perf_counter() - t0) / n


def time_updates(agent: DDPGAgent, batch: dict, n: int) -> float:
    return time_calls(lambda: agent.update(batch), n, agent.device)


def calls_per_round(fn, device: torch.device, round_seconds: float) -> int:
    """How many calls of `fn` (already warm) fill a timed round, from one timed call."""
    return max(2, min(10_000, round(round_seconds / max(time_calls(fn, 1, device), 1e-6))))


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
        n_of[p] = calls_per_round(lambda: agent.update(batch), device, args.round_seconds)
    for p, replay in replays.items():
        replay()  # warm-up
        n_mm[p] = calls_per_round(replay, device, args.round_seconds)
    times = {p: [] for p in paths}
    mm_times = {p: [] for p in replays}
    probe = speed_probe(device)
    with CpuMeter() as meter:
        for _ in range(args.rounds):  # alternate the paths so drifts (clock, neighbours) hit all alike
            for p in paths:
                times[p].append(time_updates(agents[p], batch, n_of[p]))
                if p in replays:
                    mm_times[p].append(time_calls(replays[p], n_mm[p], device))
    out = []
    for p in paths:
        s = statistics.median(times[p])
        row = dict(size=size, phase=phase, path=p, knobs=knobs(cfgs[p], size), hidden=cfgs[p].hidden_dim,
                   batch=B, first_update_s=round(first_of[p], 3), updates_timed=n_of[p] * args.rounds, rounds=args.rounds,
                   ms_per_update=round(s * 1e3, 3), ms_best=round(min(times[p]) * 1e3, 3), ms_rounds=[round(t * 1e3, 3) for t in times[p]],
                   flops_per_update=flops["total"], flops_forward=flops["forward"],
                   flops_backward=flops["backward"], flops_passes=flops["passes"],
                   flops_hook_check=check["total"], flops_check_ok=check["total"] == flops["total"],
                   gflops_achieved=round(flops["total"] / s / 1e9, 2),
                   cpu_others=meter.others, cpu_steal=meter.steal, probe_gflops=probe)
        if p in replays:
            mm = statistics.median(mm_times[p])
            row.update(matmuls=len(matmuls[p]), flops_dispatched_matmuls=dispatched_matmul_flops(matmuls[p]),
                       matmul_ms=round(mm * 1e3, 3), matmul_share=round(mm / s, 3),
                       gflops_ceiling=round(flops["total"] / mm / 1e9, 2))
        out.append(row)
    return out


# ---- 5. the real loop --------------------------------------------------------------------------
class _OutOfBudget(Exception):
    """Raised from inside the loop's agent.update once the --budget deadline has passed."""


class _Timers:
    """Wraps paperlib.training's evaluate and agent class in this process to time evals and updates.

    The first WARM_UPDATES updates of a run (one-time costs: allocator, kernels, torch.compile) are
    timed apart; the steady window starts when they are done.
    """

    def __init__(self, device: torch.device, deadline: float = math.inf):
        self.device = device
        self.deadline = deadline
        self.evals: list[tuple[float, float]] = []
        self.updates = 0
        self.warm_seconds = 0.0  # in the first WARM_UPDATES updates
        self.steady_update_seconds = 0.0  # in the updates after them
        self.steady_start: float | None = None  # when the WARM_UPDATES-th update returned

    @contextlib.contextmanager
    def installed(self):
        from paperlib import training  # here, not at the top: the update tables need no simulator
        timers = self
        orig_eval, orig_agent = training.evaluate, training.DDPGAgent

        def evaluate(*a, **k):
            t0 = time.perf_counter()
            try:
                return orig_eval(*a, **k)
            finally:
                timers.evals.append((t0, time.perf_counter()))

        class TimedAgent(orig_agent):
            def update(self, batch):
                t0 = time.perf_counter()
                out = super().update(batch)
                t1 = time.perf_counter()
                timers.updates += 1
                if timers.updates <= WARM_UPDATES:
                    timers.warm_seconds += t1 - t0
                    if timers.updates == WARM_UPDATES:
                        timers.steady_start = t1
                else:
                    timers.steady_update_seconds += t1 - t0
                if t1 > timers.deadline:
                    raise _OutOfBudget
                return out

        training.evaluate, training.DDPGAgent = evaluate, TimedAgent
        try:
            yield self
        finally:
            training.evaluate, training.DDPGAgent = orig_eval, orig_agent

    def steady(self, end: float, update_every: int) -> dict:
        """fps and update share between the end of the warm updates and `end`."""
        if self.steady_start is None or self.updates <= WARM_UPDATES:
            return dict(warm_update_seconds=round(self.warm_seconds, 2))
        seconds = end - self.steady_start - sum(b - a for a, b in self.evals if a >= self.steady_start and b <= end)
        frames = (self.updates - WARM_UPDATES) * update_every
        return dict(warm_update_seconds=round(self.warm_seconds, 2), steady_frames=frames,
                    steady_seconds=round(seconds, 2), fps_steady=round(frames / seconds, 1),
                    update_share=round(self.steady_update_seconds / seconds, 3))


def estimate_loop_seconds(updates: list[dict], size: str, path: str, frames) -> float | None:
    """Rough seconds of bench_loop(size, path): its updates at the measured speed (and the first
    updates' one-time cost, twice), plus the frames and the four 1000-step eval episodes at
    ~1 ms a step (env step + act)."""
    pre, fine, seed = frames
    rows = {r["phase"]: r for r in updates if r["size"] == size and r["path"] == path}
    if set(rows) != {"pretrain", "finetune"}:
        return None
    every = path_config(size, path).update_every
    n_pre, n_fine = max(0, pre - seed) / every, max(0, fine - seed) / every
    first = sum(r.get("first_update_s", 0.0) for r in rows.values())
    return ((n_pre * rows["pretrain"]["ms_per_update"] + n_fine * rows["finetune"]["ms_per_update"]) / 1e3
            + first + (pre + fine + 4 * 1000) * 1e-3 + 5)


def loop_profile(size: str, path: str, frames: tuple[int, int, int]) -> Profile:
    pre, fine, seed = frames
    return dataclasses.replace(
        PROFILES[size], name=f"bench-{size}-{path}", agent=path_config(size, path),
        replay_capacity=max(pre, fine), seed_frames=seed,
        pretrain_frames=pre, snapshot_frames=(pre,), finetune_frames=fine, long_finetune_frames=fine,
        eval_every=max(pre, fine) + 1, eval_episodes=1, seeds=(0,),
        # no checkpoint I/O inside the measurement (nor a stale one to resume from in --runs-dir)
        checkpoint_every_frames=10 ** 12, checkpoint_every_seconds=1e12)


def loop_row(size, path, phase, profile, frames, out_dir: Path, timers: _Timers) -> dict:
    run = json.loads((out_dir / "run.json").read_text())
    train_s = float(run["train_seconds"])
    eval_s = sum(b - a for a, b in timers.evals)
    row = dict(size=size, path=path, phase=phase, knobs=knobs(profile.agent, size), frames=frames,
               seed_frames=profile.seed_frames, train_seconds=train_s, fps_run_json=run["frames_per_second"],
               eval_seconds=round(eval_s, 2), evals=len(timers.evals),
               fps_excl_eval=round(frames / max(train_s - eval_s, 1e-9), 1))
    if timers.evals:  # the steady window ends where the final eval starts
        row.update(timers.steady(timers.evals[-1][0], profile.agent.update_every))
    return row


def aborted_row(size, path, phase, profile, timers: _Timers) -> dict:
    """What a run stopped at the budget deadline still tells: the steady fps of its updates so far."""
    row = dict(size=size, path=path, phase=phase, knobs=knobs(profile.agent, size), aborted=True,
               frames=profile.seed_frames + timers.updates * profile.agent.update_every,
               seed_frames=profile.seed_frames, evals=len(timers.evals))
    row.update(timers.steady(time.perf_counter(), profile.agent.update_every))
    return row


def bench_loop(size: str, path: str, frames, device, work: Path, deadline: float = math.inf) -> list[dict]:
    """pretrain, then finetune from its snapshot; a run still going at `deadline` is stopped (and
    reported as aborted, with what it measured so far), and a stopped pretrain skips the finetune."""
    from paperlib import training
    profile = loop_profile(size, path, frames)
    pre_dir, fine_dir = work / f"{size}-{path}" / "pretrain", work / f"{size}-{path}" / "finetune"
    runs = [
        ("pretrain", profile.pretrain_frames, pre_dir,
         lambda: training.pretrain(PRETRAIN_DOMAIN, 0, profile, pre_dir, progress=False)),
        ("finetune", profile.finetune_frames, fine_dir,
         lambda: training.finetune(FINETUNE_TASK, FINETUNE_METHOD, 0, profile, fine_dir,
                                   snapshot=pre_dir / f"snapshot_{profile.pretrain_frames}.pt",
                                   frames=profile.finetune_frames, progress=False)),
    ]
    rows = []
    for phase, n_frames, out_dir, run in runs:
        timers = _Timers(device, deadline)
        probe = speed_probe(device)
        try:
            with timers.installed(), CpuMeter() as meter:
                run()
        except _OutOfBudget:
            rows.append(aborted_row(size, path, phase, profile, timers)
                        | dict(cpu_others=meter.others, cpu_steal=meter.steal, probe_gflops=probe))
            print(f"[bench]   {size} {path} {phase} stopped at the --budget deadline", flush=True)
            break
        rows.append(loop_row(size, path, phase, profile, n_frames, out_dir, timers)
                    | dict(cpu_others=meter.others, cpu_steal=meter.steal, probe_gflops=probe))
    return rows


# ---- 6. report ---------------------------------------------------------------------------------
def fmt_table(header: list[str], rows: list[list]) -> str:
    cells = [header] + [["" if c is None else str(c) for c in r] for r in rows]
    width = [max(len(r[i]) for r in cells) for i in range(len(header))]
    line = lambda r: "  ".join(c.rjust(w) if k else c.ljust(w) for k, (c, w) in enumerate(zip(r, width)))
    return "\n".join([line(cells[0]), line(["-" * w for w in width])] + [line(r) for r in cells[1:]])


def report(result: dict) -> str:
    m, peak = result["machine"], result["peak"]
    out = [f"device {m['device']}" + (f" ({m.get('gpu')})" if m.get("gpu") else f" ({m.get('cpu_model', '?')})")
           + f", torch {m['torch']}, {m['threads']} threads, cpu capability {m.get('cpu_capability', '?')}"
           + f", flags {' '.join(m.get('cpu_flags', []))}"]
    ns = list(peak["fp32"]["gflops_by_n_start"])
    out += ["", "Matmul peak (GFLOP/s of an n x n matmul, at the start and at the end of the run; peak = the "
            "fastest seen, bf16 speed probes included)",
            fmt_table(["dtype", *[f"start n={n}" for n in ns], *[f"end n={n}" for n in ns], "peak"],
                      [[d, *peak[d]["gflops_by_n_start"].values(), *peak[d]["gflops_by_n_end"].values(),
                        peak[d]["peak_gflops"]] for d in ("fp32", "bf16")])]
    rows = []
    for r in result["updates"]:
        rows.append([r["size"], r["phase"], r["path"], fmt_knobs(r["knobs"]), f"{r['hidden']}/{r['batch']}",
                     f"{r['first_update_s']:.2f}", f"{r['ms_per_update']:.2f}", f"{r['ms_best']:.2f}",
                     f"{r['flops_per_update'] / 1e9:.3f}", f"{r['gflops_achieved']:.1f}",
                     f"{r['pct_fp32_peak']:.1f}", f"{r['pct_bf16_peak']:.1f}",
                     f"{r['speedup']:.2f}x", f"{r['speedup_best']:.2f}x", "ok" if r["flops_check_ok"] else f"MISMATCH {r['flops_hook_check']}",
                     pct(r.get("cpu_others")), r.get("probe_gflops")])
    out += ["", "One update on a fixed batch (ms/upd: median of alternating rounds, best: the fastest round; "
            "speed-up = plain ms / path ms, of the medians and of the best rounds; GFLOP/s of the median)",
            fmt_table(["size", "phase", "path", "knobs", "hid/B", "1st upd s", "ms/upd", "best", "GFLOP/upd",
                       "GFLOP/s", "%fp32pk", "%bf16pk", "speed-up", "best", "flops chk", "other%", "probe"], rows)]
    rows = [[r["size"], r["phase"], r["path"], r["matmuls"], f"{r['flops_dispatched_matmuls'] / 1e9:.3f}",
             f"{r['ms_per_update']:.2f}", f"{r['matmul_ms']:.2f}", f"{100 * r['matmul_share']:.0f}",
             f"{r['gflops_ceiling']:.1f}", f"{r['pct_bf16_peak']:.1f}", f"{r['ceiling_pct_bf16_peak']:.1f}",
             f"{r['speedup']:.2f}x", f"{r['speedup_ceiling']:.2f}x"]
            for r in result["updates"]]
    out += ["", "Matmul ceiling: the update's own matmuls (recorded in one update, forward and backward, with "
            "their shapes, strides and dtypes) run alone, timed in the same alternating rounds. matmul ms / "
            "update ms = their share of the update; ceiling = GFLOP/upd / matmul time: the GFLOP/s (and % of the "
            "bf16 peak) this update would reach if everything but its matmuls took no time at all; ceiling speed-up = "
            "plain ms/upd / this path's matmul ms: the most any path with these matmuls can gain over plain.",
            fmt_table(["size", "phase", "path", "matmuls", "GFLOP(mm)", "ms/upd", "matmul ms", "share%",
                       "ceiling GFLOP/s", "%bf16pk", "ceiling %bf16pk", "speed-up", "ceiling speed-up"], rows)]
    if result.get("fixed_cost"):
        small = {(r["phase"], r["path"]): r["ms_per_update"] for r in result["updates"] if r["size"] == "small"}
        rows = []
        for r in result["fixed_cost"]:
            here, plain = small.get((r["phase"], r["path"])), small.get((r["phase"], REFERENCE_PATH))
            rows.append([r["phase"], r["path"], f"{r['ms_per_update']:.2f}", f"{r['ms_best']:.2f}",
                         f"{100 * r['ms_per_update'] / here:.0f}" if here else "?",
                         f"{plain / r['ms_per_update']:.2f}x" if plain else "?"])
        out += ["", f"Fixed cost of one update: the same update at hidden = batch = {FIXED_COST_WIDTH}, whose "
                "arithmetic is nearly nil (Python, dispatch, autograd, optimiser bookkeeping); % of small = share "
                "of the small-size update; bound = small plain ms / this: the most a path with this fixed cost "
                "can speed up the small update, however fast its arithmetic.",
                fmt_table(["phase", "path", "ms/upd", "best", "% of small", "bound"], rows)]
    if result["loops"]:
        rows = [[r["size"], r["phase"], r["path"] + (" (stopped)" if r.get("aborted") else ""), r["frames"],
                 r["seed_frames"], r.get("train_seconds"), r.get("eval_seconds"), r.get("fps_run_json"),
                 r.get("fps_excl_eval"), r.get("fps_steady"),
                 r.get("update_share"), f"{r['speedup_steady']:.2f}x" if r.get("speedup_steady") else None,
                 pct(r.get("cpu_others")), r.get("probe_gflops")]
                for r in result["loops"]]
        out += ["", "Training loop, walker (pretrain: DIAYN on walker_stand; finetune: `same` on walker_run)",
                fmt_table(["size", "phase", "path", "frames", "seed", "train_s", "eval_s", "fps(run.json)",
                           "fps(-eval)", "fps(steady)", "upd share", "speed-up", "other%", "probe"], rows),
                "fps(run.json) = frames / train_seconds (2 evals of 1 episode included); fps(-eval) excludes "
                "them; fps(steady) = frames after the seed frames and the first 3 updates / their time, evals "
                "excluded (an update every update_every frames); upd share = time in agent.update / steady time; speed-up on fps(steady).",
                "probe = bf16 GFLOP/s of a short n=1024 matmul just before the row was measured: this VM's "
                "speed drifts by 2x and more within minutes, with nothing else running, so compare rows of "
                "similar probe (and the side-by-side update ratios over the sequential loop ratios).",
                "other% = CPU time other processes (and steal) took during the measurement, % of all cores; "
                "(stopped) = cut at the --budget deadline: frames and fps(steady) are those done so far."]
    for r in result.get("loops_skipped", []):
        out.append(f"loop {r['size']} {r['path']} skipped: estimated {r['estimate_s']} s, {r['left_s']} s of the "
                   "budget left (see --budget)")
    busy = result["busy_elsewhere"]
    out += ["", f"total {result['seconds']:.0f} s; CPU busy with other processes (fraction of all cores, "
            f"sampled while idle): " + ", ".join(f"{k} {v}" for k, v in busy.items())]
    meters = list(busy.values()) + [r.get("cpu_others") for r in result["updates"] + result["loops"]]
    if any(v is not None and v > BUSY_WARN for v in meters):
        out.append(f"WARNING: other processes used more than {BUSY_WARN:.0%} of the CPUs around this run; "
                   "rows with a high other% are contended and not representative of this machine.")
    return "\n".join(out)


def pct(x) -> str:
    return "?" if x is None else f"{100 * x:.0f}"


def fmt_knobs(k: dict) -> str:
    return ",".join(f"{a}={b}" for a, b in k.items()) or "-"


# ---- main --------------------------------------------------------------------------------------
def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="build/bench.json", help="JSON results (default build/bench.json)")
    ap.add_argument("--quick", action="store_true", help="tiny everything: a smoke run in under a minute")
    ap.add_argument("--paths", default=None,
                    help=f"comma-separated, of {', '.join(PATHS)} (default {','.join(DEFAULT_PATHS)}; "
                         f"on cuda {','.join(CUDA_DEFAULT_PATHS)})")
    ap.add_argument("--sizes", default=",".join(SIZES), help=f"comma-separated subset of {', '.join(SIZES)}")
    ap.add_argument("--loop-sizes", default=None,
                    help="sizes of the training-loop runs (default: --sizes; with --quick: small only)")
    ap.add_argument("--no-loop", action="store_true", help="skip the training-loop runs")
    ap.add_argument("--budget", type=float, default=None,
                    help="seconds for the whole run: a loop run whose estimate (from the update timings) "
                         "would overshoot is skipped, one still going at the deadline is stopped; both are "
                         "reported as such; 0 = no limit (default 360, with --quick 60)")
    ap.add_argument("--runs-dir", default=None, help="keep the loop runs' outputs here (default: a temp dir)")
    args = ap.parse_args(argv)
    device = torch.device(resolve_device())
    if args.paths is None:
        args.paths = ",".join(CUDA_DEFAULT_PATHS if device.type == "cuda" else DEFAULT_PATHS)
    paths = [p for p in args.paths.split(",") if p]
    sizes = [s for s in args.sizes.split(",") if s]
    for p in paths:
        if p not in PATHS:
            ap.error(f"unknown path {p!r}; valid: {', '.join(PATHS)}")
    if args.loop_sizes is not None:
        loop_sizes = [s for s in args.loop_sizes.split(",") if s]
    else:
        loop_sizes = ["small"] if args.quick and "small" in sizes else sizes
    for s in sizes + loop_sizes:
        if s not in PROFILES:
            ap.error(f"unknown size {s!r}; valid: {', '.join(PROFILES)}")
    if not args.no_loop:
        try:
            from paperlib import training  # noqa: F401  (the loop needs the simulator)
        except ImportError as e:
            ap.error(f"the training-loop runs need {e.name or e} (install the project's environment.lock), "
                     "or pass --no-loop for the update tables alone")
    if args.budget is None:
        args.budget = 60.0 if args.quick else 360.0
    if REFERENCE_PATH not in paths:
        paths.insert(0, REFERENCE_PATH)
    if args.quick:
        args.warmup, args.rounds, args.round_seconds = 1, 1, 0.1
        peak_ns, peak_s, peak_warmup, loop_frames = (1024,), 0.1, 1, LOOP_FRAMES_QUICK
    else:
        # many short alternating rounds: this class of machine drifts within seconds (see ms_best)
        # 5 warm-up updates: past a CUDA graph's 3 eager ones and its capture, so no timed round holds those
        args.warmup, args.rounds, args.round_seconds = 5, 9, 0.4
        peak_ns, peak_s, peak_warmup, loop_frames = (1024, 2048), 1.0, 3, LOOP_FRAMES

    unknown = [f for f in _DEFAULTS if f not in OPTIMISATION_KNOBS + HYPERPARAMETERS]
    if unknown:
        print(f"[bench] WARNING: AgentConfig has field(s) {', '.join(unknown)} that bench.py does not know: "
              "if one is an optimisation knob, add it to OPTIMISATION_KNOBS so that `plain` turns it off",
              flush=True)
    for p in paths:
        bad = [k for k in PATHS[p] if k not in _DEFAULTS]
        if bad:
            ap.error(f"path {p!r} sets {', '.join(bad)}, which AgentConfig does not have")

    t_start = time.perf_counter()
    result = dict(machine=machine_info(device), quick=args.quick,
                  paths={p: PATHS[p] for p in paths},
                  configs={s: {p: dataclasses.asdict(path_config(s, p)) for p in paths}
                           for s in dict.fromkeys(sizes + loop_sizes)})
    result["busy_elsewhere"] = {"start": cpu_busy_elsewhere()}
    print(f"[bench] matmul peak on {device} ...", flush=True)
    peak_start = measure_peak(device, peak_ns, peak_s, peak_warmup)

    result["updates"] = []
    for size in sizes:
        for phase in ("pretrain", "finetune"):
            print(f"[bench] updates: {size} {phase} ...", flush=True)
            rows = bench_updates(size, phase, paths, device, args)
            ref = next(r for r in rows if r["path"] == REFERENCE_PATH)
            for r in rows:
                r["speedup"] = round(ref["ms_per_update"] / r["ms_per_update"], 3)
                r["speedup_best"] = round(ref["ms_best"] / r["ms_best"], 3)
                # the speed-up this path would have if only its matmuls took time
                r["speedup_ceiling"] = round(ref["ms_per_update"] / r["matmul_ms"], 3)
            result["updates"] += rows
    result["fixed_cost"] = []
    if "small" in sizes:  # what an update costs when its arithmetic is nearly nil
        for phase in ("pretrain", "finetune"):
            print(f"[bench] fixed cost: {phase} at hidden = batch = {FIXED_COST_WIDTH} ...", flush=True)
            result["fixed_cost"] += bench_updates("small", phase, paths, device, args, width=FIXED_COST_WIDTH)

    result["busy_elsewhere"]["after_updates"] = cpu_busy_elsewhere()
    result["loops"], result["loops_skipped"] = [], []
    if not args.no_loop:
        with contextlib.ExitStack() as stack:
            work = Path(args.runs_dir) if args.runs_dir else Path(stack.enter_context(
                tempfile.TemporaryDirectory(prefix="paperlib-bench-")))
            def plain_cost(size):  # cheapest sizes first, so a tight budget still gets some
                e = estimate_loop_seconds(result["updates"], size, REFERENCE_PATH,
                                          loop_frames.get(size, loop_frames["small"]))
                return math.inf if e is None else e
            for size in sorted(loop_sizes, key=plain_cost):
                for path in paths:
                    frames = loop_frames.get(size, loop_frames["small"])
                    est = estimate_loop_seconds(result["updates"], size, path, frames)
                    left = args.budget - (time.perf_counter() - t_start) if args.budget > 0 else math.inf
                    if est is not None and est > left:
                        print(f"[bench] loop: {size} {path} skipped: needs ~{est:.0f} s, {max(left, 0):.0f} s "
                              f"of --budget {args.budget:.0f} s left", flush=True)
                        result["loops_skipped"].append(dict(size=size, path=path, estimate_s=round(est),
                                                            left_s=round(max(left, 0))))
                        continue
                    print(f"[bench] loop: {size} {path} (frames pretrain, finetune, seed {frames}; "
                          f"~{est or 0:.0f} s) ...", flush=True)
                    t0 = time.perf_counter()
                    result["loops"] += bench_loop(size, path, frames, device, work,
                                                  deadline=t_start + args.budget if args.budget > 0 else math.inf)
                    print(f"[bench]   {time.perf_counter() - t0:.0f} s", flush=True)
        for r in result["loops"]:
            ref = next((x for x in result["loops"] if x["size"] == r["size"] and x["phase"] == r["phase"]
                        and x["path"] == REFERENCE_PATH), None)
            if ref is None:
                continue
            if r.get("fps_steady") and ref.get("fps_steady"):
                r["speedup_steady"] = round(r["fps_steady"] / ref["fps_steady"], 3)
            if r.get("fps_excl_eval") and ref.get("fps_excl_eval"):
                r["speedup_excl_eval"] = round(r["fps_excl_eval"] / ref["fps_excl_eval"], 3)

    print("[bench] matmul peak again, at the end ...", flush=True)
    peak_end = measure_peak(device, peak_ns, peak_s, peak_warmup)
    probes = [r["probe_gflops"] for r in result["updates"] + result["fixed_cost"] + result["loops"]]
    result["peak"] = combine_peaks(peak_start, peak_end, probes)
    for r in result["updates"]:
        r["pct_fp32_peak"] = round(100 * r["gflops_achieved"] / result["peak"]["fp32"]["peak_gflops"], 2)
        r["pct_bf16_peak"] = round(100 * r["gflops_achieved"] / result["peak"]["bf16"]["peak_gflops"], 2)
        r["ceiling_pct_bf16_peak"] = round(100 * r["gflops_ceiling"] / result["peak"]["bf16"]["peak_gflops"], 2)
    result["busy_elsewhere"]["end"] = cpu_busy_elsewhere()
    result["seconds"] = round(time.perf_counter() - t_start, 1)
    text = report(result)
    print("\n" + text)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2, default=str))
    print(f"\nwrote {out}")
    return result


if __name__ == "__main__":
    main()
