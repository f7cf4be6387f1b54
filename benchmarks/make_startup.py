"""Make's start-up cost: the seconds a `make` spends before its first recipe when its DAG is out of date (a
new build folder, or any change in paperlib/, the notebooks or the lock), writing it (`python -m
paperlib.commands.dag`, which fingerprints every run and figure of the profile), and how much of that is parsing module
sources to find each run's import closure.

Each run's fingerprint holds the digest of its code's import closure (`fingerprint.closure`), which is found
once per version of paperlib's module files. This prints the parses, and the share of the fingerprints' time
spent finding closures.

    python benchmarks/make_startup.py [--profiles tiny medium] [--out build/make_startup.json]
"""

from __future__ import annotations

import argparse
import ast
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from paperlib.experiment.profiles import get_profile
from paperlib.pipeline import fingerprint
from paperlib.pipeline.outputs import machine as this_machine
from paperlib.reporting import registry
from paperlib.reporting.registry import machine_name

ROOT = Path(__file__).resolve().parents[1]


def dag_seconds(profile_name: str) -> float:
    """Wall seconds of the DAG's generation as make runs it, imports included, into a fresh build folder."""
    with tempfile.TemporaryDirectory() as build:
        start = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "paperlib.commands.dag", "--profile", profile_name, "--build", build],
            cwd=ROOT,
            check=True,
            stdout=subprocess.DEVNULL,
        )
        return time.perf_counter() - start


def fingerprint_cost(profile_name: str) -> dict:
    """Every run's and figure's fingerprint, in this process (imports done): seconds in all, and the module
    parses of their import closures (`fingerprint.local_imports`) with the seconds spent in them."""
    profile = get_profile(profile_name)
    parses, in_closure = 0, 0.0
    parse, local_imports = ast.parse, fingerprint.local_imports

    def counted_parse(*args, **kwargs):
        nonlocal parses
        parses += 1
        return parse(*args, **kwargs)

    def timed_local_imports(module):
        nonlocal in_closure
        start = time.perf_counter()
        try:
            return local_imports(module)
        finally:
            in_closure += time.perf_counter() - start

    ast.parse, fingerprint.local_imports = counted_parse, timed_local_imports  # measured, then put back
    try:
        start = time.perf_counter()
        runs = registry.all_runs(profile)
        for r in runs:
            r.fingerprint(profile)
        for f in registry.FIGURES.values():
            f.fingerprint(profile)
        seconds = time.perf_counter() - start
    finally:
        ast.parse, fingerprint.local_imports = parse, local_imports
    return dict(
        runs=len(runs),
        figures=len(registry.FIGURES),
        fingerprint_s=seconds,
        parses=parses,
        closure_s=in_closure,
        closure_share=in_closure / seconds if seconds else None,
    )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profiles", nargs="+", default=["tiny", "medium"])
    ap.add_argument("--out", type=Path, default=ROOT / "build" / "make_startup.json")
    args = ap.parse_args(argv)
    try:
        for name in args.profiles:
            get_profile(name)  # an unknown profile named before anything is timed
    except ValueError as e:
        sys.exit(f"error: {e}")
    rows = []
    print(
        f"{'profile':<8} {'runs':>5} {'dag s':>7} {'fingerprints s':>15} {'parses':>7} {'closure s':>10} {'share':>6}"
    )
    for name in args.profiles:
        row = dict(profile=name, dag_s=dag_seconds(name), **fingerprint_cost(name))
        rows.append(row)
        print(
            f"{name:<8} {row['runs']:>5} {row['dag_s']:>7.1f} {row['fingerprint_s']:>15.1f} {row['parses']:>7} "
            f"{row['closure_s']:>10.1f} {row['closure_share']:>6.0%}"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(dict(machine=machine_name(this_machine()), rows=rows), indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
