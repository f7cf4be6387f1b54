"""The DAG's kernels: many started at once never collide, one that dies before its first cell is retried
once, and a stop to make's process group reaches a running run, which checkpoints and later continues."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
import pytest

from paperlib.experiment.profiles import get_profile
from paperlib.pipeline import launch, runs

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.dag


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith("MAKE")}  # not an outer make's flags
    return {**env, **extra}


def soak(build, kernels, rounds, **env):
    return subprocess.run(
        [
            "make",
            "--no-print-directory",
            "soak-kernels",
            f"SOAK_KERNELS={kernels}",
            f"SOAK_ROUNDS={rounds}",
            f"BUILD={build}",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
        env=_env(**env),
    )


def test_kernels_started_together_never_collide(tmp_path):
    r = soak(tmp_path, 8, 2)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "8 kernels x 2 rounds: 0 failed" in r.stdout
    logs = sorted((tmp_path / "soak-kernels").glob("round*/kernel*/soak.ipynb.log"))
    assert len(logs) == 16
    for log in logs:  # no TCP port was handed out: each kernel's sockets are in a folder of its own
        assert " ran over ipc at " in log.read_text(), log


def _kernelspec(folder: Path, script: str) -> dict:
    """A kernel named `paperlib` that runs `script` first (JUPYTER_PATH wins over the environment's own)."""
    spec = folder / "kernels" / "paperlib"
    spec.mkdir(parents=True)
    (spec / "start.py").write_text(script)
    (spec / "kernel.json").write_text(
        json.dumps(
            {
                "argv": [sys.executable, str(spec / "start.py"), "{connection_file}"],
                "display_name": "test",
                "language": "python",
            }
        )
    )
    return dict(JUPYTER_PATH=str(folder))


FLAKY = """import os, sys
marker = os.path.join(os.path.dirname(__file__), "died-once")
if not os.path.exists(marker):
    open(marker, "w").close()
    sys.exit(3)  # dies before its first cell
os.execv(sys.executable, [sys.executable, "-m", "ipykernel_launcher", "-f", sys.argv[1]])
"""


def test_a_kernel_that_dies_before_its_first_cell_is_started_once_more(tmp_path):
    r = soak(tmp_path / "build", 1, 1, **_kernelspec(tmp_path / "jupyter", FLAKY))
    assert r.returncode == 0, r.stdout[-3000:]
    log = (tmp_path / "build" / "soak-kernels" / "round1" / "kernel1" / "soak.ipynb.log").read_text()
    assert "the kernel died before its first cell" in log and "starting a new kernel, once" in log
    assert log.count("starting a new kernel, once") == 1


def test_a_kernel_that_dies_twice_fails_the_run_and_the_soak_says_so(tmp_path):
    sockets = Path(tempfile.mkdtemp(prefix="pk-", dir="/tmp"))  # short: a long TMPDIR is not used for sockets
    try:
        env = dict(TMPDIR=str(sockets), **_kernelspec(tmp_path / "jupyter", "import sys\nsys.exit(3)\n"))
        r = soak(tmp_path / "build", 2, 1, **env)
        left = sorted(p.name for p in sockets.glob("paperlib-kernel-*"))
    finally:
        shutil.rmtree(sockets)
    assert not left, f"the dead kernels' socket folders were left behind: {left}"
    assert r.returncode != 0
    assert "2 kernels x 1 rounds: 2 failed" in r.stdout
    assert "FAILED" in r.stdout
    log = (tmp_path / "build" / "soak-kernels" / "round1" / "kernel1" / "soak.ipynb.log").read_text()
    assert log.count("starting a new kernel, once") == 1  # bounded: one retry, then the failure
    assert not list((tmp_path / "build" / "soak-kernels" / "round1").glob("*/soak.ipynb"))


def test_a_stop_to_make_checkpoints_the_running_run_and_the_same_make_continues_it(tmp_path):
    p = get_profile("tiny")
    # figure 4.3's tiny run: 1500 frames, so one episode end (frame 1000) falls inside it
    run = runs.FinetuneRun.of("walker_run", "same", 0, p, frames=p.long_finetune_frames)
    tgt = runs.target(run, tmp_path, p)
    log = Path(f"{tgt}.log")
    cmd = ["make", "--no-print-directory", str(tgt), "PROFILE=tiny", f"BUILD={tmp_path}"]
    make = subprocess.Popen(
        cmd, cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )  # its own process group, as a terminal gives it
    # while it makes the pretraining first, a second make of that run is refused and leaves it alone
    pre = runs.PretrainRun("walker", 0)
    deadline = time.monotonic() + 120
    while launch.holder(runs.target(pre, tmp_path, p)) is None:
        assert make.poll() is None and time.monotonic() < deadline, "the first make never took the pretraining's lock"
        time.sleep(0.2)
    second = subprocess.run(
        ["make", "--no-print-directory", "pretrain-walker", "PROFILE=tiny", f"BUILD={tmp_path}"],
        cwd=ROOT,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    said = second.stdout + second.stderr
    assert second.returncode != 0 and "pretrain walker seed 0" in said and "is being written by pid" in said, said
    assert "left alone" in said and launch.holder(runs.target(pre, tmp_path, p)) is not None
    deadline = time.monotonic() + 300
    while not (log.exists() and f"/{p.long_finetune_frames}" in log.read_text(errors="replace")):
        assert make.poll() is None and time.monotonic() < deadline, "the fine-tuning run never started training"
        time.sleep(0.1)
    os.killpg(make.pid, signal.SIGTERM)  # what `kill -TERM -PGID` (or Ctrl-C's SIGINT) does
    out, _ = make.communicate(timeout=300)
    assert make.returncode != 0 and not tgt.exists()
    assert f"{run.name}: stopped by SIGTERM" in out and "checkpoint at frame 1000" in out, out
    assert re.search(r"\[\d+/\d+\] pretrain walker seed 0: started \(log: ", out), out  # one line as it starts,
    assert re.search(r"\] pretrain walker seed 0: \d+ (m \d+ )?s, \d+ fps\n", out), out  # one as it ends
    assert sorted(p.name for p in (run.folder(tmp_path, p) / "checkpoints").glob("ckpt_*.pt")) == ["ckpt_000001000.pt"]

    again = subprocess.run(cmd, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stdout[-3000:]
    assert "pretrain walker" not in again.stdout  # the finished pretraining is not made again
    assert "(frame 1000)" in log.read_text() and "resuming from" in log.read_text()
    curve = pd.read_csv(run.eval_table(tmp_path, p))
    assert curve["frame"].tolist() == list(range(0, p.long_finetune_frames + 1, p.eval_every))
