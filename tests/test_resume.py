"""Interrupted runs resume exactly: SIGKILL and SIGTERM part-way, damaged checkpoints, unusable folders."""

import signal
import subprocess
import sys
import time
from collections import namedtuple
from pathlib import Path

import pandas as pd
import pytest
import torch

from paperlib.experiment.profiles import get_profile
from paperlib.pipeline import runs
from paperlib.rl import checkpoint

# A tiny pretraining run long enough to pass several episode ends (1000 frames each on walker).
RUNNER = """
import dataclasses, sys
from paperlib.experiment.profiles import get_profile
from paperlib.pipeline import runs
p = dataclasses.replace(get_profile("tiny"), pretrain_frames=4000, snapshot_frames=(4000,), eval_every=1000,
                        checkpoint_every_frames=1000, checkpoint_every_seconds=1e9)
runs.pretrain("walker", 0, p, sys.argv[1], progress=False)
"""


def start(out):
    # one thread in every process: the same arithmetic, hence bit-identical curves
    env = {"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    return subprocess.Popen(
        [sys.executable, "-c", RUNNER, str(out)], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def wait_for_checkpoint(proc, folder, timeout=120):
    t0 = time.time()
    while not list(Path(folder).glob("ckpt_*.pt")):
        assert proc.poll() is None, "run ended before its first checkpoint: " + proc.stdout.read()
        assert time.time() - t0 < timeout
        time.sleep(0.02)


@pytest.fixture(scope="module")
def straight_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("straight")
    proc = start(out)
    assert proc.wait(timeout=300) == 0, proc.stdout.read()
    return pd.read_csv(out / "eval.csv")


def test_sigkill_then_rerun_gives_the_uninterrupted_curve(tmp_path, straight_run):
    proc = start(tmp_path)
    wait_for_checkpoint(proc, tmp_path / "checkpoints")
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (tmp_path / "eval.csv").exists()
    again = start(tmp_path)
    out = again.stdout.read()
    assert again.wait(timeout=300) == 0, out
    assert "resuming from" in out
    resumed = pd.read_csv(tmp_path / "eval.csv")
    assert resumed["frame"].tolist() == straight_run["frame"].tolist()
    assert resumed["episode_return"].tolist() == straight_run["episode_return"].tolist()  # bit-identical
    assert not (tmp_path / "checkpoints").exists()  # cleared once the run finished


def test_sigterm_leaves_a_checkpoint_and_no_target(tmp_path):
    proc = start(tmp_path)
    wait_for_checkpoint(proc, tmp_path / "checkpoints")
    proc.send_signal(signal.SIGTERM)
    out = proc.stdout.read()
    assert proc.wait(timeout=120) != 0
    assert "stopped by SIGTERM" in out
    assert list((tmp_path / "checkpoints").glob("ckpt_*.pt"))
    assert not (tmp_path / "eval.csv").exists() and not list(tmp_path.rglob("*.tmp"))


def test_damaged_checkpoint_is_skipped_with_a_message(tmp_path):
    c = checkpoint.Checkpointer(tmp_path, 1, 1)
    c.save(1000, dict(complete=True, frame=1000))
    (tmp_path / "ckpt_000002000.pt").write_bytes(b"\x80\x02 this is not a checkpoint")
    said = []
    state = c.newest_valid(log=said.append)
    assert state["frame"] == 1000
    assert "skipping damaged checkpoint" in said[0] and "ckpt_000002000.pt" in said[0]
    assert "resuming from" in said[1]


def test_a_checkpoint_of_another_agent_layout_is_refused_and_kept(tmp_path):
    """E.g. one written before the critic's twin heads became one layer: a clear error, nothing lost."""
    old = dict(modules={"critic.q1.0.weight": torch.zeros(4, 4)}, optimisers={})
    checkpoint.Checkpointer(tmp_path / "run" / "checkpoints", 1, 1).save(
        1000, dict(complete=True, frame=1000, agent=old)
    )
    with pytest.raises(RuntimeError, match="does not fit this agent.*delete .*checkpoints to start this run afresh"):
        runs.pretrain("walker", 0, get_profile("tiny"), tmp_path / "run", progress=False)
    assert list((tmp_path / "run" / "checkpoints").glob("ckpt_*.pt"))


def test_only_the_newest_checkpoints_are_kept(tmp_path):
    c = checkpoint.Checkpointer(tmp_path, 1, 1)
    for f in (1, 2, 3, 4):
        c.save(f, dict(complete=True, frame=f))
    assert len(list(tmp_path.glob("ckpt_*.pt"))) == checkpoint.KEEP
    assert c.newest_valid(log=lambda m: None)["frame"] == 4


def test_unwritable_output_folder_fails_before_training(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    with pytest.raises(PermissionError, match="cannot be written"):
        runs.pretrain("walker", 0, get_profile("tiny"), blocker / "run")


def test_full_disk_fails_before_training(tmp_path, monkeypatch):
    Usage = namedtuple("Usage", "total used free")
    monkeypatch.setattr(checkpoint.shutil, "disk_usage", lambda p: Usage(10**9, 10**9, 1000))
    with pytest.raises(OSError, match="not enough disk space.*GiB needed"):
        runs.pretrain("walker", 0, get_profile("tiny"), tmp_path / "run", progress=False)
    assert not (tmp_path / "run" / "eval.csv").exists()


FINETUNE_RUNNER = """
import dataclasses, sys
from paperlib.experiment.profiles import get_profile
from paperlib.pipeline import runs
p = dataclasses.replace(get_profile("tiny"), checkpoint_every_frames=1000, checkpoint_every_seconds=1e9)
runs.finetune("walker_run", "same", 0, p, sys.argv[1], snapshot=sys.argv[2], frames=4000, progress=False)
"""


def test_a_fine_tuning_is_not_resumed_from_another_snapshot_than_it_was_trained_from(tmp_path, walker_snapshot, capsys):
    import dataclasses

    from paperlib.experiment.profiles import get_profile

    snapshot = tmp_path / "snapshot.pt"
    snapshot.write_bytes(walker_snapshot.read_bytes())
    out = tmp_path / "run"
    env = {"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    proc = subprocess.Popen(
        [sys.executable, "-c", FINETUNE_RUNNER, str(out), str(snapshot)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    wait_for_checkpoint(proc, out / "checkpoints")
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=120) != 0
    original = snapshot.read_bytes()
    made_again = torch.load(snapshot, weights_only=False)
    torch.save({**made_again, "made": "again"}, snapshot)  # the same settings and code: the same fingerprint
    p = dataclasses.replace(get_profile("tiny"), checkpoint_every_frames=1000, checkpoint_every_seconds=1e9)
    with pytest.raises(RuntimeError, match="trained from another pretraining snapshot .* left as it is"):
        runs.finetune("walker_run", "same", 0, p, out, snapshot=snapshot, frames=4000, progress=False)
    assert list((out / "checkpoints").glob("ckpt_*.pt"))
    snapshot.write_bytes(original)  # the one it was trained from: it resumes, not starts again
    capsys.readouterr()
    runs.finetune("walker_run", "same", 0, p, out, snapshot=snapshot, frames=4000, progress=False)
    assert f"resuming from {out / 'checkpoints'}" in capsys.readouterr().out
    curve = pd.read_csv(out / "eval.csv")
    assert list(curve["frame"]) == list(range(0, 4001, p.eval_every)) and not (out / "checkpoints").exists()
