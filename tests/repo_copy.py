"""A copy of the repository that make can run in, with this environment as it is (for the DAG's own tests)."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def copy_of_the_repository(dst: Path) -> Path:
    for name in ("Makefile", "pyproject.toml", "environment.lock"):
        shutil.copy2(ROOT / name, dst / name)
    for name in ("pyproject.toml", "environment.lock"):  # older than the environment's stamp (see make_in)
        os.utime(dst / name, (0, 0))
    (dst / ".venv-stamp").touch()
    for name in ("paperlib", "notebooks"):
        shutil.copytree(ROOT / name, dst / name, ignore=shutil.ignore_patterns("__pycache__"))
    return dst


def make_in(repo: Path, *args, timeout: float = 300) -> subprocess.CompletedProcess:
    """`make PROFILE=tiny BUILD=repo/build ARGS` in the copy. The copy uses this environment as it is: its own
    stamp, newer than the copy's lock, so that make never rebuilds (or re-installs paperlib into) it."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MAKE")}
    venv = Path(sys.executable).parent.parent
    stamp = repo / ".venv-stamp"
    cmd = [
        "make",
        "--no-print-directory",
        f"VENV={venv}",
        f"VENV_STAMP={stamp}",
        "PROFILE=tiny",
        f"BUILD={repo / 'build'}",
        *args,
    ]
    return subprocess.run(cmd, cwd=repo, capture_output=True, text=True, env=env, timeout=timeout)
