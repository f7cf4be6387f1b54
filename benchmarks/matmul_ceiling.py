"""Matmul ceiling: what one update would cost if everything but its matmuls took no time.

The matmuls of one eager update are recorded at the dispatcher (a TorchDispatchMode; forward and
backward; op, shapes, strides, dtypes, as autocast and autograd handed them over: 36 in pretraining,
28 in fine-tuning) and replayed alone on random tensors, timed in the same alternating rounds as
the updates (update_throughput.bench_updates). Their time over the update's is the matmuls' share;
FLOPs per update / their time = the ceiling GFLOP/s (and % of peak) of an update whose non-matmul
work took no time; plain ms / a path's matmul ms = the ceiling of its speed-up (speedup_ceiling and
ceiling_pct_bf16_peak are filled in with the other speed-ups and % of peak, in update_throughput;
where bf16 is not measured the % of bf16 peak columns show —).
The record also counts the twin Q heads' block-diagonal output matmul, which is not an nn.Linear
and so not in the FLOPs count: 2·B·(2·width)·2 FLOPs per product.
"""

from __future__ import annotations

import dataclasses
import statistics

import torch
from optimisation_paths import make_agent
from timing import fmt_table, num
from torch.utils._python_dispatch import TorchDispatchMode

from paperlib.rl.hyperparameters import AgentConfig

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
            self.calls.append(
                (
                    func,
                    [
                        TensorSpec(tuple(a.shape), a.stride(), a.dtype) if isinstance(a, torch.Tensor) else a
                        for a in args
                    ],
                    dict(kwargs or {}),
                )
            )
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

    prepared = [
        (func, [tensor(a) if isinstance(a, TensorSpec) else a for a in args], kwargs) for func, args, kwargs in calls
    ]

    def run():
        for func, args, kwargs in prepared:
            func(*args, **kwargs)

    return run


def ceiling_fields(calls: list[tuple], mm_times: list[float], s: float, flops: int) -> dict:
    """The ceiling columns of an update row: its recorded `calls`, their replay's round times
    `mm_times`, the update's median seconds `s` and its FLOPs per update `flops`."""
    mm = statistics.median(mm_times)
    return dict(
        matmuls=len(calls),
        flops_dispatched_matmuls=dispatched_matmul_flops(calls),
        matmul_ms=round(mm * 1e3, 3),
        matmul_share=round(mm / s, 3),
        gflops_ceiling=round(flops / mm / 1e9, 2),
    )


def report_ceiling(updates: list[dict]) -> list[str]:
    """The matmul ceiling table of the update rows."""
    rows = [
        [
            r["size"],
            r["phase"],
            r["path"],
            r["matmuls"],
            f"{r['flops_dispatched_matmuls'] / 1e9:.3f}",
            f"{r['ms_per_update']:.2f}",
            f"{r['matmul_ms']:.2f}",
            f"{100 * r['matmul_share']:.0f}",
            f"{r['gflops_ceiling']:.1f}",
            num(r.get("pct_bf16_peak")),
            num(r.get("ceiling_pct_bf16_peak")),
            f"{r['speedup']:.2f}x",
            f"{r['speedup_ceiling']:.2f}x",
        ]
        for r in updates
    ]
    return [
        "",
        "Matmul ceiling: the update's own matmuls (recorded in one update, forward and backward, with "
        "their shapes, strides and dtypes) run alone, timed in the same alternating rounds. matmul ms / "
        "update ms = their share of the update; ceiling = GFLOP/upd / matmul time: the GFLOP/s (and % of the "
        "bf16 peak) this update would reach if everything but its matmuls took no time at all; ceiling speed-up = "
        "plain ms/upd / this path's matmul ms: the most any path with these matmuls can gain over plain.",
        fmt_table(
            [
                "size",
                "phase",
                "path",
                "matmuls",
                "GFLOP(mm)",
                "ms/upd",
                "matmul ms",
                "share%",
                "ceiling GFLOP/s",
                "%bf16pk",
                "ceiling %bf16pk",
                "speed-up",
                "ceiling speed-up",
            ],
            rows,
        ),
    ]
