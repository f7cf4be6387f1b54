"""Matmul peak and speed probe: how fast this machine multiplies matrices, at the start, at the end
and just before every measured row.

Matmul peak: GFLOP/s of an n x n @ n x n matmul (n = 1024, 2048; 2 n^3 FLOPs each) in float32 and
bfloat16, after warm-up. The peak of a dtype is the fastest matmul seen in the run: at its start,
at its end, and (bf16) in the speed probes; achieved GFLOP/s are reported as % of these peaks.

Speed probe (`probe`): bf16 GFLOP/s of a 0.2 s n=1024 matmul, taken just before each measurement:
on a shared VM the machine's own speed drifts a lot with nothing else running, and the probe shows
by how much.
"""

from __future__ import annotations

import math
import time

import torch
from timing import fmt_table, sync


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
    return 2 * n**3 * reps / dt / 1e9


def speed_probe(device: torch.device) -> float:
    """bf16 GFLOP/s of a short n=1024 matmul now: how fast this (shared) machine runs at this moment."""
    return round(matmul_gflops(1024, torch.bfloat16, device, seconds=0.2, warmup=2), 1)


def measure_peak(device, sizes, seconds, warmup) -> dict:
    """{dtype: {str(n): GFLOP/s}} for the square matmuls of `sizes`."""
    return {
        name: {str(n): round(matmul_gflops(n, dtype, device, seconds, warmup), 1) for n in sizes}
        for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16))
    }


def combine_peaks(start: dict, end: dict, probes: list[float]) -> dict:
    """The peak of a dtype is the fastest matmul seen in the run: at its start, at its end, and
    (bf16) in the speed probes. A peak measured in a slow minute would overstate every % of peak."""
    out = {}
    for name in start:
        seen = [*start[name].values(), *end[name].values(), *(probes if name == "bf16" else [])]
        out[name] = dict(gflops_by_n_start=start[name], gflops_by_n_end=end[name], peak_gflops=max(seen))
    return out


def report_peak(peak: dict) -> list[str]:
    """The matmul peak table of combine_peaks' result."""
    ns = list(peak["fp32"]["gflops_by_n_start"])
    return [
        "",
        "Matmul peak (GFLOP/s of an n x n matmul, at the start and at the end of the run; peak = the "
        "fastest seen, bf16 speed probes included)",
        fmt_table(
            ["dtype", *[f"start n={n}" for n in ns], *[f"end n={n}" for n in ns], "peak"],
            [
                [
                    d,
                    *peak[d]["gflops_by_n_start"].values(),
                    *peak[d]["gflops_by_n_end"].values(),
                    peak[d]["peak_gflops"],
                ]
                for d in ("fp32", "bf16")
            ],
        ),
    ]
