#!/usr/bin/env python
"""How fast DIAYN + DDPG trains here: matmul peak, cost of one update, frames per second of the real loop.

Run from the repository root:  python benchmarks/bench.py [--out build/bench.json] [--quick]

What it measures, on the device paperlib would use (cuda if available, else cpu; PAPERLIB_DEVICE
overrides; on cpu torch's thread count is used as it is), each in its own module beside this one
(whose docstring says how):

1. matmul_peak.py: GFLOP/s of an n x n matmul in float32 and bfloat16 (the peaks), and the speed
   probe taken before every row. bf16 only where the device computes it natively (a GPU, or a CPU
   with AMX or AVX512-BF16): elsewhere torch emulates it about 100x slower than fp32, so bf16 is not
   measured (the report and the JSON's `bf16_skipped` say why), the probe runs in fp32, `--paths bf16`
   is refused up front, and a (size, path) whose profile computes in bf16 is skipped (`updates_skipped`).
2. update_throughput.py: the cost of one update for each network size and path, timed side by side
   in alternating rounds; its FLOPs (counted from the nn.Linear shapes, checked by hooks), achieved
   GFLOP/s and % of peak; the fixed cost of an update at hidden = batch = 8.
3. matmul_ceiling.py: the matmuls of one update, recorded at the dispatcher and replayed alone in
   the same rounds: the GFLOP/s and speed-up an update would reach if only its matmuls took time.
4. loop_fps.py: frames per second of the real loop (pretrain on walker, finetune `same` on
   walker_run), within --budget.
   --quick shrinks every count and runs the loop at the small size only (--loop-sizes overrides).

optimisation_paths.py holds what is compared (PATHS, the sizes, the agent and batch of each); timing.py what all
share (the CPU meter, timed calls, alternating rounds, tables, the JSON record). This file parses
the command line, runs the measurements in order and writes the report and the JSON (--out).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

try:
    import paperlib  # noqa: F401
except ImportError:  # run from a checkout without the editable install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch
from loop_fps import LOOP_FRAMES, LOOP_FRAMES_QUICK, report_loops, run_loops
from matmul_ceiling import report_ceiling
from matmul_peak import combine_peaks, measure_peak, probe_dtype, report_peak
from optimisation_paths import (
    AGENT_DEFAULTS,
    CUDA_DEFAULT_PATHS,
    DEFAULT_PATHS,
    HYPERPARAMETERS,
    OPTIMISATION_KNOBS,
    PATHS,
    REFERENCE_PATH,
    SIZES,
    computes_in_bf16,
    path_config,
)
from timing import bf16_not_native, cpu_busy_elsewhere, machine_info, report_busy, report_machine, write_record
from update_throughput import add_peak_shares, fixed_cost_rows, report_fixed_cost, report_updates, update_rows

from paperlib.experiment.profiles import PROFILES
from paperlib.rl.agents import resolve_device


def report(result: dict) -> str:
    out = report_machine(result["machine"])
    out += report_peak(result["peak"], result.get("probe_dtype", "bf16"), result.get("bf16_skipped"))
    out += report_updates(result["updates"])
    out += [f"{r['size']} {r['path']}: not measured: {r['reason']}" for r in result.get("updates_skipped", [])]
    out += report_ceiling(result["updates"])
    if result.get("fixed_cost"):
        out += report_fixed_cost(result["updates"], result["fixed_cost"])
    out += report_loops(result["loops"], result.get("loops_skipped", []), result.get("probe_dtype", "bf16"))
    out += report_busy(result["seconds"], result["busy_elsewhere"], result["updates"] + result["loops"])
    return "\n".join(out)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="build/bench.json", help="JSON results (default build/bench.json)")
    ap.add_argument("--quick", action="store_true", help="tiny everything: a smoke run in under a minute")
    ap.add_argument(
        "--paths",
        default=None,
        help=f"comma-separated, of {', '.join(PATHS)} (default {','.join(DEFAULT_PATHS)}; "
        f"on cuda {','.join(CUDA_DEFAULT_PATHS)})",
    )
    ap.add_argument("--sizes", default=",".join(SIZES), help=f"comma-separated subset of {', '.join(SIZES)}")
    ap.add_argument(
        "--loop-sizes",
        default=None,
        help="sizes of the training-loop runs (default: --sizes; with --quick: small only)",
    )
    ap.add_argument("--no-loop", action="store_true", help="skip the training-loop runs")
    ap.add_argument(
        "--budget",
        type=float,
        default=None,
        help="seconds for the whole run: a loop run whose estimate (from the update timings) "
        "would overshoot is skipped, one still going at the deadline is stopped; both are "
        "reported as such; 0 = no limit (default 360, with --quick 60)",
    )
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
    bf16_skipped = bf16_not_native(device)  # None where bf16 is native
    if bf16_skipped:
        asked = [p for p in paths if PATHS[p].get("precision") == "bf16"]
        if asked:
            ap.error(
                f"path {', '.join(map(repr, asked))} computes in bf16, and {bf16_skipped}: it would time "
                "the emulation, not the path, and take far longer than the whole bench. Run it on a GPU or "
                f"on a CPU with native bf16; here, use --paths of {', '.join(p for p in PATHS if p not in asked)}"
            )
    if args.loop_sizes is not None:
        loop_sizes = [s for s in args.loop_sizes.split(",") if s]
    else:
        loop_sizes = ["small"] if args.quick and "small" in sizes else sizes
    for s in sizes + loop_sizes:
        if s not in PROFILES:
            ap.error(f"unknown size {s!r}; valid: {', '.join(PROFILES)}")
    if not args.no_loop:
        try:
            from paperlib.experiment import training  # noqa: F401  (the loop needs the simulator)
        except ImportError as e:
            ap.error(
                f"the training-loop runs need {e.name or e} (install the project's environment.lock), "
                "or pass --no-loop for the update tables alone"
            )
    if args.budget is None:
        args.budget = 60.0 if args.quick else 360.0
    if REFERENCE_PATH not in paths:
        paths.insert(0, REFERENCE_PATH)
    # a (size, path) whose profile computes in bf16 (optimised at paper) is skipped where bf16 is emulated
    skip = {
        (s, p): f"its agent computes in bf16 (the {s} profile's precision), and {bf16_skipped}"
        for s in dict.fromkeys(sizes + loop_sizes)
        for p in paths
        if bf16_skipped and computes_in_bf16(s, p)
    }
    if args.quick:
        args.warmup, args.rounds, args.round_seconds = 1, 1, 0.1
        peak_ns, peak_s, peak_warmup, loop_frames = (1024,), 0.1, 1, LOOP_FRAMES_QUICK
    else:
        # many short alternating rounds: this class of machine drifts within seconds (see ms_best)
        # 5 warm-up updates: past a CUDA graph's 3 eager ones and its capture, so no timed round holds those
        args.warmup, args.rounds, args.round_seconds = 5, 9, 0.4
        peak_ns, peak_s, peak_warmup, loop_frames = (1024, 2048), 1.0, 3, LOOP_FRAMES

    unknown = [f for f in AGENT_DEFAULTS if f not in OPTIMISATION_KNOBS + HYPERPARAMETERS]
    if unknown:
        print(
            f"[bench] WARNING: AgentConfig has field(s) {', '.join(unknown)} that bench.py does not know: "
            "if one is an optimisation knob, add it to OPTIMISATION_KNOBS so that `plain` turns it off",
            flush=True,
        )
    for p in paths:
        bad = [k for k in PATHS[p] if k not in AGENT_DEFAULTS]
        if bad:
            ap.error(f"path {p!r} sets {', '.join(bad)}, which AgentConfig does not have")

    t_start = time.perf_counter()
    result = dict(
        machine=machine_info(device),
        quick=args.quick,
        bf16_skipped=bf16_skipped,
        probe_dtype=probe_dtype(device),
        paths={p: PATHS[p] for p in paths},
        configs={
            s: {p: dataclasses.asdict(path_config(s, p)) for p in paths} for s in dict.fromkeys(sizes + loop_sizes)
        },
    )
    result["updates_skipped"] = [dict(size=s, path=p, reason=why) for (s, p), why in skip.items() if s in sizes]
    result["busy_elsewhere"] = {"start": cpu_busy_elsewhere()}
    if bf16_skipped:
        print(f"[bench] bf16 not measured: {bf16_skipped}; speed probe in fp32", flush=True)
    for (s, p), why in skip.items():
        print(f"[bench] {s} {p} skipped: {why}", flush=True)
    print(f"[bench] matmul peak on {device} ...", flush=True)
    peak_start = measure_peak(device, peak_ns, peak_s, peak_warmup)

    result["updates"] = update_rows(sizes, paths, device, args, skip)
    result["fixed_cost"] = fixed_cost_rows(sizes, paths, device, args, skip)

    result["busy_elsewhere"]["after_updates"] = cpu_busy_elsewhere()
    result["loops"], result["loops_skipped"] = [], []
    if not args.no_loop:
        result["loops"], result["loops_skipped"] = run_loops(
            result["updates"], loop_sizes, paths, loop_frames, device, args, t_start, skip
        )

    print("[bench] matmul peak again, at the end ...", flush=True)
    peak_end = measure_peak(device, peak_ns, peak_s, peak_warmup)
    probes = [r["probe_gflops"] for r in result["updates"] + result["fixed_cost"] + result["loops"]]
    result["peak"] = combine_peaks(peak_start, peak_end, probes, result["probe_dtype"])
    add_peak_shares(result["updates"], result["peak"])
    result["busy_elsewhere"]["end"] = cpu_busy_elsewhere()
    result["seconds"] = round(time.perf_counter() - t_start, 1)
    text = report(result)
    print("\n" + text)
    out = write_record(result, args.out)
    print(f"\nwrote {out}")
    return result


if __name__ == "__main__":
    main()
