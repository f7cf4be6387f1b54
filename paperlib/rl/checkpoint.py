"""Checkpoints of a run in progress: everything needed to continue as if never stopped, written atomically."""

from __future__ import annotations

import os
import shutil
import signal
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def atomic_write(path: str | Path, write) -> Path:
    """Call write(tmp_path) and rename the result onto `path`, so `path` is never half-written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; the result should be an ordinary file
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path


KEEP = 2  # newest checkpoints kept; an older one is the fallback if the newest is damaged


def _optimisers(agent) -> dict:
    return {k: v for k, v in vars(agent).items() if isinstance(v, torch.optim.Optimizer)}


def agent_state(agent) -> dict:
    return dict(modules=agent.state_dict(), optimisers={k: o.state_dict() for k, o in _optimisers(agent).items()})


def load_agent_state(agent, state: dict) -> None:
    agent.load_state_dict(state["modules"])
    for k, o in _optimisers(agent).items():
        o.load_state_dict(state["optimisers"][k])


def rng_state(rng: np.random.Generator | None):
    return None if rng is None else rng.bit_generator.state


def set_rng_state(rng: np.random.Generator | None, state) -> None:
    if rng is not None:
        rng.bit_generator.state = state


class Checkpointer:
    """Writes `ckpt_<frame>.pt` into `folder` every `every_frames` frames or `every_seconds` seconds
    (checked at episode ends, where a run can be continued exactly), and when a stop was requested
    by SIGTERM/SIGINT (or SIGUSR1: the launcher's stop, which srun delivers to every process of its job
    step, this one included); finds the newest checkpoint that loads."""

    def __init__(self, folder: str | Path, every_frames: int, every_seconds: float):
        self.folder = Path(folder)
        self.every_frames, self.every_seconds = every_frames, every_seconds
        self.last_frame, self.last_time = 0, time.monotonic()
        self.stop_requested: str | None = None
        self._previous = {}

    # -- signals: ask the loop to checkpoint at the next episode end and stop --------------------------
    def __enter__(self):
        def request_stop(signum, _frame):
            self.stop_requested = signal.Signals(signum).name

        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGUSR1):
            try:
                self._previous[sig] = signal.signal(sig, request_stop)
            except ValueError:  # not the main thread: no handlers, periodic checkpoints still work
                pass
        return self

    def __exit__(self, *exc):
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        return False

    def due(self, frame: int) -> bool:
        return (
            self.stop_requested is not None
            or frame - self.last_frame >= self.every_frames
            or time.monotonic() - self.last_time >= self.every_seconds
        )

    def save(self, frame: int, state: dict) -> Path:
        path = atomic_write(self.folder / f"ckpt_{frame:09d}.pt", lambda tmp: torch.save(state, tmp))
        for old in sorted(self.folder.glob("ckpt_*.pt"))[:-KEEP]:
            old.unlink()
        self.last_frame, self.last_time = frame, time.monotonic()
        return path

    def newest_valid(self, log=print) -> dict | None:
        """The newest checkpoint that loads; damaged ones are reported and skipped, never used."""
        for path in sorted(self.folder.glob("ckpt_*.pt"), reverse=True):
            try:
                state = torch.load(path, map_location="cpu", weights_only=False)
                if not isinstance(state, dict) or state.get("complete") is not True:
                    raise ValueError("not a complete checkpoint")
            except Exception as e:  # truncated, corrupted or foreign file
                log(f"skipping damaged checkpoint {path}: {type(e).__name__}: {e}")
                continue
            log(f"resuming from {path} (frame {state['frame']})")
            self.last_frame = state["frame"]
            return state
        return None

    def clear(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


def check_writable(folder: str | Path) -> None:
    """A clear error, before any training, for an output folder that cannot be written."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".write-probe")
        os.close(fd)
        os.remove(probe)
    except OSError as e:
        raise PermissionError(f"output folder {folder} cannot be written: {e.strerror or e}") from None


def check_disk_space(folder: str | Path, need_bytes: int) -> None:
    """A clear error, before any training, when the disk cannot hold the checkpoints."""
    free = shutil.disk_usage(Path(folder)).free
    if free < need_bytes:
        raise OSError(
            f"not enough disk space in {folder} for this run's checkpoints: about "
            f"{need_bytes / 2**30:.2f} GiB needed (replay buffer included), {free / 2**30:.2f} GiB free"
        )
