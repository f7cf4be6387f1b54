"""Matmul peak and speed probe: how fast this machine multiplies matrices, at the start, at the end
and just before every measured row.

Matmul peak: GFLOP/s of an n x n @ n x n matmul (n = 1024, 2048; 2 n^3 FLOPs each) in float32 and,
where the device computes it natively (timing.bf16_not_native: a CUDA device, or a CPU with
AVX512-BF16 or AMX), bfloat16, after warm-up. On a CPU that only emulates bf16 (about 100x slower
than fp32) bf16 is not measured: the peaks have no bf16 entry and the report says why. The peak of
a dtype is the fastest matmul seen in the run: at its start, at its end, and (in the probe's dtype)
in the speed probes; achieved GFLOP/s are reported as % of these peaks.

Speed probe (`probe`): GFLOP/s of a 0.2 s n=1024 matmul, taken just before each measurement, in
bf16 where it is native and in fp32 elsewhere (`probe_dtype`): on a shared VM the machine's own
speed drifts a lot with nothing else running, and the probe shows by how much.
"""

from __future__ import annotations

import math
import time

import torch
from timing import bf16_not_native, fmt_table, sync

DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}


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


def peak_dtypes(device: torch.device) -> list[str]:
    """The dtypes whose peak is measured on `device`: fp32, and bf16 where it is native."""
    return ["fp32"] if bf16_not_native(device) else ["fp32", "bf16"]


def probe_dtype(device: torch.device) -> str:
    """The speed probe's dtype: bf16 where the device computes it natively, else fp32."""
    return peak_dtypes(device)[-1]


def speed_probe(device: torch.device) -> float:
    """GFLOP/s of a short n=1024 matmul (in probe_dtype) now: how fast this (shared) machine runs at this moment."""
    return round(matmul_gflops(1024, DTYPES[probe_dtype(device)], device, seconds=0.2, warmup=2), 1)


def measure_peak(device, sizes, seconds, warmup) -> dict:
    """{dtype: {str(n): GFLOP/s}} for the square matmuls of `sizes`, of the dtypes of peak_dtypes."""
    return {
        name: {str(n): round(matmul_gflops(n, DTYPES[name], device, seconds, warmup), 1) for n in sizes}
        for name in peak_dtypes(device)
    }


def combine_peaks(start: dict, end: dict, probes: list[float], probe_dtype: str = "bf16") -> dict:
    """The peak of a dtype is the fastest matmul seen in the run: at its start, at its end, and
    (the probes' dtype) in the speed probes. A peak measured in a slow minute would overstate every % of peak."""
    out = {}
    for name in start:
        seen = [*start[name].values(), *end[name].values(), *(probes if name == probe_dtype else [])]
        out[name] = dict(gflops_by_n_start=start[name], gflops_by_n_end=end[name], peak_gflops=max(seen))
    return out


def report_peak(peak: dict, probe_dtype: str = "bf16", bf16_skipped: str | None = None) -> list[str]:
    """The matmul peak table of combine_peaks' result, a line saying why bf16 is missing (`bf16_skipped`)
    and what the speed probe is."""
    ns = list(peak["fp32"]["gflops_by_n_start"])
    out = [
        "",
        "Matmul peak (GFLOP/s of an n x n matmul, at the start and at the end of the run; peak = the "
        f"fastest seen, {probe_dtype} speed probes included)",
        fmt_table(
            ["dtype", *[f"start n={n}" for n in ns], *[f"end n={n}" for n in ns], "peak"],
            [
                [
                    d,
                    *peak[d]["gflops_by_n_start"].values(),
                    *peak[d]["gflops_by_n_end"].values(),
                    peak[d]["peak_gflops"],
                ]
                for d in peak
            ],
        ),
    ]
    if "bf16" not in peak:
        out.append(
            f"bf16: not measured: {bf16_skipped or 'not asked for'}; the % of bf16 peak columns show —, "
            "and paths whose agent computes in bf16 are not run."
        )
    out.append(
        f"probe = {probe_dtype} GFLOP/s of a 0.2 s n=1024 matmul taken just before each row"
        + (" (fp32: bf16 is not native here)" if probe_dtype == "fp32" and "bf16" not in peak else "")
    )
    return out
