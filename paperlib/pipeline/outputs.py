"""Run outputs on disk: atomic writes, eval-curve tables, and their aggregation over seeds."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd

from paperlib.rl.checkpoint import Checkpointer, atomic_write

EVAL_COLUMNS = [
    "phase",
    "task",
    "method",
    "seed",
    "profile",
    "frame",
    "episode_return",
    "return_std",
    "episodes",
    "wall_s",
]


def code_version() -> dict:
    """The git commit of the paperlib that is running, and whether its tree had uncommitted changes."""
    here = Path(__file__).resolve().parent

    def git(*args):
        return subprocess.run(["git", "-C", str(here), *args], capture_output=True, text=True).stdout.strip()

    try:
        commit = git("rev-parse", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    except OSError:  # no git on this machine
        return dict(commit="unknown", dirty=None)
    return dict(commit=commit or "unknown", dirty=dirty if commit else None)


def machine() -> dict:
    """The arithmetic a run's numbers came from: the device it computed on, the CPU, the CPU kernels torch
    dispatches to, its threads and the numerical libraries' versions. Two runs bit-identical on one machine
    need not be on another (see benchmarks/arithmetic.py), so a comparison of runs can say whether they shared
    it."""
    import platform

    import mujoco
    import torch

    from paperlib.rl.agents import resolve_device

    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):  # not Linux: platform's name is what there is
        pass
    return dict(
        device=resolve_device(),
        cpu=cpu,
        cpu_capability=torch.backends.cpu.get_cpu_capability(),
        threads=torch.get_num_threads(),
        gpu=torch.cuda.get_device_name() if torch.cuda.is_available() else None,
        torch=torch.__version__,
        numpy=np.__version__,
        mujoco=mujoco.__version__,
    )


def device_of(machine: dict) -> str:
    """The kind of device a run computed on, from its machine record: 'cpu', 'cuda' (of any index), or 'not
    recorded' for a record from before the device was recorded that names a GPU, which the run may or may not
    have used (PAPERLIB_DEVICE)."""
    if machine.get("device"):
        return device_kind(machine["device"])
    return "not recorded" if machine.get("gpu") else "cpu"


def device_kind(device: str) -> str:
    """'cuda' for 'cuda' or 'cuda:0', 'cpu' for 'cpu': a device's kind, which its code path depends on."""
    import torch

    return torch.device(device).type


def write_table(df: pd.DataFrame, path: str | Path) -> Path:
    return atomic_write(path, lambda tmp: df.to_csv(tmp, index=False))


def write_text(text: str, path: str | Path) -> Path:
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def write_json(obj, path: str | Path) -> Path:
    return write_text(json.dumps(obj, indent=2, default=str), path)


def read_json(path: str | Path, missing=None):
    """A JSON file a run wrote (`missing` if there is none); one cut short or not JSON is a ValueError that
    names it and the way on."""
    path = Path(path)
    if not path.exists() and missing is not None:
        return missing
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is damaged ({e}): make its run again (delete the run's folder first)") from None


def write_run(trained) -> None:
    """A finished run's outputs in its folder: metrics.csv, run.json, then eval.csv, last: a run that has it
    finished, and its checkpoints are no longer needed."""
    run = trained.run
    write_table(trained.metrics, run.out_dir / "metrics.csv")
    write_json(
        dict(
            **run.tags(),
            frames=run.frames,
            fingerprint=run.fingerprint,
            profile_settings=run.profile.to_dict(),
            **run.info,
        ),
        run.out_dir / "run.json",
    )
    write_table(trained.curve, run.out_dir / "eval.csv")
    Checkpointer(run.out_dir / "checkpoints", 0, 0).clear()


def provenance() -> dict:
    """What a run records of where it runs: the commit of the paperlib running, and this machine."""
    return dict(code=code_version(), machine=machine())


def read_exactly(source) -> pd.DataFrame:
    """A CSV table with each float parsed to the double it was written from: pandas' default parser reads
    about one value in six a unit in the last place off, which would blur a bit-for-bit comparison."""
    return pd.read_csv(source, float_precision="round_trip")


def read_eval_curves(paths) -> pd.DataFrame:
    """Concatenate eval tables; a missing one is an error that names it."""
    paths = [Path(p) for p in paths]
    missing = [str(p) for p in paths if not p.exists()]
    if missing:
        raise FileNotFoundError(f"eval tables not found (run their targets first): {', '.join(missing)}")
    # pandas' default float parser, an ulp off now and then, as for every curve published so far: a figure's
    # re-made curves then compare bit for bit with its published ones (make reproducibility)
    return pd.concat([pd.read_csv(p) for p in paths], ignore_index=True)


def aggregate_over_seeds(curves: pd.DataFrame, by=("task", "method", "frame")) -> pd.DataFrame:
    """Mean and standard error (over seeds) of the episode return at each frame."""

    def sem(x):
        return x.std(ddof=1) / np.sqrt(len(x)) if len(x) > 1 else 0.0

    g = curves.groupby(list(by))["episode_return"]
    out = g.agg(mean="mean", se=sem, seeds="count").reset_index()
    return out


def final_returns(curves: pd.DataFrame) -> pd.DataFrame:
    """Each run's return at its last evaluated frame."""
    last = curves.loc[curves.groupby(["task", "method", "seed"])["frame"].idxmax()]
    return last.reset_index(drop=True)
