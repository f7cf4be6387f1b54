"""What every benchmark here shares: the machine (and whether it computes bf16 natively), how busy it
is with other work, timed calls in alternating rounds, the report's tables and the JSON record.

bf16 is measured only where the device computes it natively (`bf16_not_native`): a CUDA device, or
a CPU with one of paperlib.rl.hardware.BF16_FLAGS. Elsewhere torch emulates it, about 100x slower
than fp32, and the benchmarks leave it out and say why.

Each measurement records how much CPU other processes and the hypervisor (steal) took meanwhile
(`CpuMeter`, other%); the report warns when that is high (`BUSY_WARN`), since such timings are
contended.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import time
from pathlib import Path

import torch

from paperlib.rl import hardware

BUSY_WARN = 0.15  # warn when other processes keep more than this fraction of the CPUs busy


# ---- device ------------------------------------------------------------------------------------
def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def bf16_not_native(device: torch.device) -> str | None:
    """Why `device` does not compute bf16 natively, in words; None where it does (a CUDA device, or a
    CPU whose flags include one of hardware.BF16_FLAGS)."""
    if device.type == "cuda" or hardware.cpu_flags() & hardware.BF16_FLAGS:
        return None
    return (
        f"this CPU only emulates it (none of its flags is {' or '.join(sorted(hardware.BF16_FLAGS))}), "
        "about 100x slower than fp32"
    )


def machine_info(device: torch.device) -> dict:
    info = dict(
        device=str(device),
        torch=torch.__version__,
        python=platform.python_version(),
        threads=torch.get_num_threads(),
        cpu_count=os.cpu_count(),
        platform=platform.platform(),
    )
    try:
        info["cpu_capability"] = torch.backends.cpu.get_cpu_capability()
    except Exception:  # older torch
        pass
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu_model"] = line.split(":", 1)[1].strip()
                flags = next(
                    (ln for ln in Path("/proc/cpuinfo").read_text().splitlines() if ln.startswith("flags")), ""
                )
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


# ---- timed calls -------------------------------------------------------------------------------
def time_calls(fn, n: int, device: torch.device) -> float:
    sync(device)
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    sync(device)
    return (time.perf_counter() - t0) / n


def calls_per_round(fn, device: torch.device, round_seconds: float) -> int:
    """How many calls of `fn` (already warm) fill a timed round, from one timed call."""
    return max(2, min(10_000, round(round_seconds / max(time_calls(fn, 1, device), 1e-6))))


def alternating_rounds(timed: dict, rounds: int) -> dict[object, list[float]]:
    """{key: [seconds of each round]}: every round calls each of `timed`'s functions (which time one
    round and return its seconds) once, in order; alternating them so that drifts (clock, neighbours)
    hit all alike."""
    times = {key: [] for key in timed}
    for _ in range(rounds):
        for key, fn in timed.items():
            times[key].append(fn())
    return times


# ---- report and record -------------------------------------------------------------------------
def fmt_table(header: list[str], rows: list[list]) -> str:
    cells = [header] + [["" if c is None else str(c) for c in r] for r in rows]
    width = [max(len(r[i]) for r in cells) for i in range(len(header))]

    def line(r):
        return "  ".join(c.rjust(w) if k else c.ljust(w) for k, (c, w) in enumerate(zip(r, width)))

    return "\n".join([line(cells[0]), line(["-" * w for w in width])] + [line(r) for r in cells[1:]])


def num(x, spec: str = ".1f") -> str:
    """`x` formatted by `spec`; "—" where there is none (a share of a peak that was not measured)."""
    return "—" if x is None else format(x, spec)


def pct(x) -> str:
    return "?" if x is None else f"{100 * x:.0f}"


def report_machine(m: dict) -> list[str]:
    """The report's first line: the machine of machine_info."""
    return [
        f"device {m['device']}"
        + (f" ({m.get('gpu')})" if m.get("gpu") else f" ({m.get('cpu_model', '?')})")
        + f", torch {m['torch']}, {m['threads']} threads, cpu capability {m.get('cpu_capability', '?')}"
        + f", flags {' '.join(m.get('cpu_flags', []))}"
    ]


def report_busy(seconds: float, busy: dict, rows: list[dict]) -> list[str]:
    """The report's last lines: the run's time, the CPU others took while it idled (`busy`), and a
    warning when that or any row's other% is above BUSY_WARN."""
    out = [
        "",
        f"total {seconds:.0f} s; CPU busy with other processes (fraction of all cores, "
        f"sampled while idle): " + ", ".join(f"{k} {v}" for k, v in busy.items()),
    ]
    meters = list(busy.values()) + [r.get("cpu_others") for r in rows]
    if any(v is not None and v > BUSY_WARN for v in meters):
        out.append(
            f"WARNING: other processes used more than {BUSY_WARN:.0%} of the CPUs around this run; "
            "rows with a high other% are contended and not representative of this machine."
        )
    return out


def write_record(result: dict, out: str | Path) -> Path:
    """The JSON record of a run, at `out` (its folder made)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2, default=str))
    return out
