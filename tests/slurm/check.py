"""Checks for tests/slurm/test_dag_through_slurm.sh (standard library only).

check.py jobs --name NAME [--after JOBID] [--expect-completed N] [--expect-failed N]
    The jobs of the test cluster, from its job-completion log read through `sacct --completion`
    (jobcomp/filetxt; there is no slurmdbd). Counts the jobs called NAME with an id above JOBID by
    final state, prints them and the most that ran at once, and asserts the expected counts.
check.py maxid
    The highest job id in that log (0 when empty).
check.py notebooks [--whole] BUILD PROFILE
    The number of executed notebooks under BUILD/PROFILE; asserts that no temporary notebook was
    left behind and, with --whole (`make all`), that it equals the number of runs in dag.mk.
check.py samedag LOCAL SLURM PROFILE
    The two builds' dag.mk equal but for the build folder (else the tree changed during the test).
check.py compare LOCAL SLURM PROFILE
    Every eval.csv of the two builds equal on the columns frame and episode_return (as written,
    exactly), and the same set of files in the figures folders.
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
from datetime import datetime
from pathlib import Path

EVAL_COLUMNS = ("frame", "episode_return")


def fail(msg: str) -> None:
    print(f"FAIL: {msg}", file=sys.stderr)
    sys.exit(1)


def sacct_jobs() -> list[dict]:
    # -c reads the job-completion log (JobCompLoc) instead of the accounting database
    fields = ["jobid", "jobname", "state", "exitcode", "start", "end"]
    out = subprocess.run(
        ["sacct", "--completion", "--noheader", "--parsable2", "--format=" + ",".join(fields)],
        capture_output=True,
        text=True,
    )
    if out.returncode != 0:
        fail(f"sacct --completion failed: {out.stderr.strip()}")
    jobs = []
    for line in out.stdout.splitlines():
        if line.strip():
            job = dict(zip(fields, line.split("|")))
            job["jobid"] = int(job["jobid"])
            jobs.append(job)
    return jobs


def max_concurrency(jobs: list[dict]) -> int:
    events = []
    for j in jobs:
        try:
            s, e = datetime.fromisoformat(j["start"]), datetime.fromisoformat(j["end"])
        except ValueError:
            continue
        events += [(s, 1), (e, -1)]
    now = best = 0
    for _, d in sorted(events, key=lambda x: (x[0], x[1])):  # an end before a start in the same second
        now += d
        best = max(best, now)
    return best


def cmd_jobs(a) -> None:
    jobs = [j for j in sacct_jobs() if j["jobname"] == a.name and j["jobid"] > a.after]
    states: dict[str, int] = {}
    for j in jobs:
        states[j["state"]] = states.get(j["state"], 0) + 1
    print(
        f"slurm jobs named {a.name} with id > {a.after}: {len(jobs)} "
        f"({', '.join(f'{k} {v}' for k, v in sorted(states.items())) or 'none'}); "
        f"at most {max_concurrency(jobs)} at once"
    )
    for j in jobs:
        if j["state"] != "COMPLETED":
            print(f"  job {j['jobid']}: {j['state']} exit {j['exitcode']}")
    if a.expect_completed is not None and states.get("COMPLETED", 0) != a.expect_completed:
        fail(f"expected {a.expect_completed} COMPLETED jobs named {a.name}, found {states.get('COMPLETED', 0)}")
    if a.expect_failed is not None and states.get("FAILED", 0) != a.expect_failed:
        fail(f"expected {a.expect_failed} FAILED jobs named {a.name}, found {states.get('FAILED', 0)}")
    if (
        a.expect_completed is not None
        and a.expect_failed is not None
        and len(jobs) != a.expect_completed + a.expect_failed
    ):
        fail(f"unexpected jobs: {states}")


def cmd_maxid(a) -> None:
    print(max((j["jobid"] for j in sacct_jobs()), default=0))


def executed_notebooks(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*.ipynb") if not p.name.endswith(".tmp.ipynb"))


def cmd_notebooks(a) -> None:
    root = Path(a.build) / a.profile
    runs = (root / "dag.mk").read_text().count("$(call notebook,")
    nbs = executed_notebooks(root)
    tmp = list(root.rglob("*.tmp.ipynb"))
    if tmp:
        fail(f"temporary notebooks left behind: {tmp[:5]}")
    if not nbs:
        fail(f"no executed notebook under {root}")
    if a.whole and len(nbs) != runs:
        fail(f"{root}: {len(nbs)} executed notebooks but dag.mk has {runs} runs")
    print(len(nbs))


def cmd_samedag(a) -> None:
    dags = [(Path(b) / a.profile / "dag.mk").read_text().replace(str(b), "BUILD") for b in (a.local, a.slurm)]
    if dags[0] != dags[1]:
        fail("the two builds have different DAGs (dag.mk): the code changed while the test ran?")


def read_eval(path: Path) -> list[tuple[str, ...]]:
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        fail(f"{path} is empty")
    missing = [c for c in EVAL_COLUMNS if c not in rows[0]]
    if missing:
        fail(f"{path} lacks the columns {missing}")
    return [tuple(r[c] for c in EVAL_COLUMNS) for r in rows]


def cmd_compare(a) -> None:
    local, slurm = Path(a.local) / a.profile, Path(a.slurm) / a.profile

    def rel(root, pattern):
        return {p.relative_to(root) for p in root.rglob(pattern) if p.is_file()}

    evals_l, evals_s = rel(local, "eval.csv"), rel(slurm, "eval.csv")
    if not evals_l:
        fail(f"no eval.csv under {local}")
    if evals_l != evals_s:
        fail(
            f"different eval.csv sets: only local {sorted(map(str, evals_l - evals_s))}, "
            f"only slurm {sorted(map(str, evals_s - evals_l))}"
        )
    rows = 0
    for r in sorted(evals_l):
        a_rows, b_rows = read_eval(local / r), read_eval(slurm / r)
        if a_rows != b_rows:
            diff = next(i for i, (x, y) in enumerate(zip(a_rows + [None], b_rows + [None])) if x != y)
            fail(
                f"{r}: {EVAL_COLUMNS} differ from row {diff}: local {a_rows[diff : diff + 1]} "
                f"slurm {b_rows[diff : diff + 1]} ({len(a_rows)} vs {len(b_rows)} rows)"
            )
        rows += len(a_rows)
    figs_l, figs_s = rel(local / "figures", "*"), rel(slurm / "figures", "*")
    if not figs_l:
        fail(f"no figure files under {local / 'figures'}")
    if figs_l != figs_s:
        fail(
            f"different figure files: only local {sorted(map(str, figs_l - figs_s))}, "
            f"only slurm {sorted(map(str, figs_s - figs_l))}"
        )
    print(
        f"{len(evals_l)} eval.csv equal on {'+'.join(EVAL_COLUMNS)} ({rows} rows); same {len(figs_l)} files in figures/"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    j = sub.add_parser("jobs")
    j.add_argument("--name", required=True)
    j.add_argument("--after", type=int, default=0)
    j.add_argument("--expect-completed", type=int)
    j.add_argument("--expect-failed", type=int)
    sub.add_parser("maxid")
    n = sub.add_parser("notebooks")
    n.add_argument("--whole", action="store_true")
    n.add_argument("build")
    n.add_argument("profile")
    for name in ("samedag", "compare"):
        c = sub.add_parser(name)
        c.add_argument("local")
        c.add_argument("slurm")
        c.add_argument("profile")
    a = ap.parse_args()
    {"jobs": cmd_jobs, "maxid": cmd_maxid, "notebooks": cmd_notebooks, "samedag": cmd_samedag, "compare": cmd_compare}[
        a.cmd
    ](a)


if __name__ == "__main__":
    main()
