"""One DAG run as Make calls it: a lock on its target, its notebook executed into a temporary file and renamed
onto the target only on success, a stop passed on to it, and one line as it starts and one as it ends
(`python -m paperlib.pipeline.launch`)."""

from __future__ import annotations

import argparse
import csv
import errno
import fcntl
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from contextlib import ExitStack, contextmanager
from pathlib import Path


def lock_path(target: Path) -> Path:
    """The lock of the run that writes `target` (one per target: the figures share a folder)."""
    target = Path(target)
    return target.parent / f".{target.name}.lock"


# Set for a run's command: the target whose lock this process holds for it (a notebook's run under make
# then neither takes the lock again nor is refused it; see runs.execute).
HELD = "PAPERLIB_LOCK_HELD"


class Busy(RuntimeError):
    """The run's lock is held by another process: `who` names it."""

    def __init__(self, who: str, message: str = ""):
        super().__init__(message or who)
        self.who = who


# A lock probe (`holder`) holds the lock, shared, for microseconds: a writer retries this long before it is
# refused, so that `make status` or a notebook reading a run back never fails a run make starts beside it.
PROBE_GRACE_S = 1.0


@contextmanager
def locked(target: Path):
    """The lock of the run that writes `target`, held for the block (its open file is given) and stamped with
    this process; Busy, naming the holder, if another process still has it after PROBE_GRACE_S."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    with open(lock_path(target), "a+") as lock:
        deadline = time.monotonic() + PROBE_GRACE_S
        while True:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    lock.seek(0)
                    raise Busy(lock.read().strip() or "another process") from None
                time.sleep(0.02)
        lock.truncate(0)
        lock.write(f"pid {os.getpid()} on {os.uname().nodename}, since {time.strftime('%Y-%m-%d %H:%M:%S')}\n")
        lock.flush()
        yield lock


def held_here(target: Path) -> bool:
    """Whether this process runs under the launcher that holds `target`'s lock (HELD names the same lock file)."""
    held = os.environ.get(HELD)
    try:
        return bool(held) and os.path.samefile(lock_path(Path(held)), lock_path(target))
    except OSError:  # no such lock file: not this run's
        return False


@contextmanager
def writing(target: Path, name: str):
    """For code that writes run (or figure) `name`'s results, the block holding its lock; yields whether make
    runs it. Under make the launcher holds the lock already for this very run; anywhere else (a notebook in
    JupyterLab) it is taken here, and Busy, naming the run and the holder, if another process has it."""
    if held_here(target):
        yield True
        return
    with ExitStack() as held:
        try:
            held.enter_context(locked(target))
        except Busy as busy:
            raise Busy(
                busy.who,
                f"{name}: {target.parent} is being written by {busy.who}; wait for it, or stop it "
                f"(`make status` lists what runs)",
            ) from None
        except OSError as e:
            if e.errno not in (errno.EACCES, errno.EPERM, errno.EROFS):
                raise
            raise PermissionError(
                e.errno,
                f"{name}: {target.parent} may not be written here ({e.strerror}); what is made there is read "
                f"back, but writing it needs a writable build folder",
            ) from None
        yield False


def holder(target: Path) -> str | None:
    """The process holding the lock of the run that writes `target` ("pid 123 on host, since ..."), or None:
    also when no lock can be probed here (no lock file, or one this process may not read or lock). A probe
    only reads: it creates no lock file (a build folder may be read-only) and takes the lock shared, so that
    probes never refuse each other."""
    try:
        with open(lock_path(target)) as f:
            try:
                fcntl.flock(f, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return f.read().strip() or "another process"
            fcntl.flock(f, fcntl.LOCK_UN)
    except OSError:  # no lock file, not readable, or no locks on this file system
        pass
    return None


def say(line: str, stream=None) -> None:
    """One line in one write, so that lines of runs side by side never interleave."""
    stream = stream or sys.stdout
    stream.write(line + "\n")
    stream.flush()


def _minutes(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    return f"{m} m {s:02d} s" if m else f"{s} s"


# A batched run's folder lists its members' folders here (pipeline/runs.py, BatchedRun): they hold its results.
MEMBERS_FILE = "members.json"


def member_folders(folder: Path) -> list[Path]:
    """The folders of a batched run's members, or [folder] itself for a single run."""
    listed = folder / MEMBERS_FILE
    return [Path(f) for f in json.loads(listed.read_text())] if listed.exists() else [folder]


def summary(folder: Path, wall: float) -> str:
    """'2 m 41 s, 280 fps, final return 312' from the run's own records (what of it exists); for a batched run
    its members' fps (each member's) and final returns, 'final returns 312, 280'."""
    parts, fps, finals = [_minutes(wall)], None, []
    for f in member_folders(folder):
        run_json = f / "run.json"
        if run_json.exists():
            fps = json.loads(run_json.read_text()).get("frames_per_second") or fps
        evals = f / "eval.csv"
        if evals.exists() and "finetune" in f.parts:  # a pretraining run's return is of no task
            rows = list(csv.DictReader(evals.open()))
            if rows:
                finals.append(f"{float(rows[-1]['episode_return']):.0f}")
    if fps:
        parts.append(f"{fps:.0f} fps")
    if finals:
        parts.append(f"final return{'s' * (len(finals) > 1)} {', '.join(finals)}")
    return ", ".join(parts)


def stopped_at(folder: Path) -> str:
    """Where a stopped run can continue from: its newest checkpoint's frame (a batched run's members', which
    stand at one frame), if it has one."""
    ckpts = sorted(c for f in member_folders(folder) for c in (f / "checkpoints").glob("ckpt_*.pt"))
    if not ckpts:
        return "no checkpoint (it restarts from the beginning)"
    return f"checkpoint at frame {int(ckpts[-1].stem.split('_')[1])}"


def run_passing_on_stops(command: list[str], out, lock, target: Path) -> tuple[int, str | None]:
    """Run `command` in a session of its own; the first SIGTERM/SIGINT here is passed on to it as SIGUSR1,
    which papermill's engine takes as a stop (paperlib.pipeline.kernels) and srun forwards to its job as it is (a
    SIGTERM srun would turn into SIGKILL), and the command is waited for. The lock's file is handed down,
    so a command that outlives this process still holds the run, and its environment names the target (HELD)."""
    stop: list[str] = []

    def pass_on(signum, _frame):
        if not stop:
            stop.append(signal.Signals(signum).name)
            proc.send_signal(signal.SIGUSR1)

    proc = subprocess.Popen(
        command,
        stdout=out,
        stderr=subprocess.STDOUT,
        start_new_session=True,
        pass_fds=(lock.fileno(),),
        env={**os.environ, HELD: str(Path(target).resolve())},
    )
    previous = {s: signal.signal(s, pass_on) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        rc = proc.wait()
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    return rc, (stop[0] if stop else None)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--target", required=True, type=Path)
    ap.add_argument("--name", required=True)
    ap.add_argument("--index", default="")
    ap.add_argument("--launch", default="", help="prefix for the command (e.g. srun ...)")
    ap.add_argument("command", nargs=argparse.REMAINDER, help="-- the papermill command, writing TARGET.tmp.ipynb")
    args = ap.parse_args(argv)
    target, folder = args.target, args.target.parent
    command = args.command[1:] if args.command[:1] == ["--"] else args.command  # only the separator
    tmp, log = Path(f"{target}.tmp.ipynb"), Path(f"{target}.log")
    tag = f"[{args.index}] {args.name}" if args.index else args.name
    with ExitStack() as held:
        try:
            lock = held.enter_context(locked(target))
        except Busy as busy:
            say(
                f"error: {tag}: {target} is being written by {busy.who}; that run is left alone "
                f"(wait for it, or stop it and run make again)",
                sys.stderr,
            )
            return 1
        say(f"{tag}: started (log: {log})")
        start = time.perf_counter()
        with open(log, "w") as out:
            rc, stop = run_passing_on_stops(shlex.split(args.launch) + command, out, lock, target)
        wall = time.perf_counter() - start
        if stop is not None and rc != 0:
            tmp.unlink(missing_ok=True)
            say(
                f"{tag}: stopped by {stop} after {_minutes(wall)}, {stopped_at(folder)}; "
                f"the same make continues it (log: {log})"
            )
            return 128 + signal.Signals[stop].value
        if rc != 0:
            tmp.unlink(missing_ok=True)
            tail = log.read_text(errors="replace").splitlines()[-40:]
            say("\n".join(tail + [f"{tag}: FAILED after {_minutes(wall)} (exit {rc}); the whole log: {log}"]))
            return 1
        os.replace(tmp, target)
        say(f"{tag}: {summary(folder, wall)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
