"""`make import`: a clone's finished runs copied in only when they are current here, with what they loaded."""

import datetime as dt
import fcntl
import hashlib
import json
import os
import re

import pytest

from paperlib import experiments, launch, paths, runs, status, transfer
from paperlib.config import get_profile

P = get_profile("tiny")
BY_NAME = {r.name: r for r in experiments.all_runs(P)}
PRE = BY_NAME["pretrain walker seed 0"]
SAME = BY_NAME["finetune walker_run same seed 0 (1000 frames, from the 1000-frame snapshot)"]
DDPG = BY_NAME["finetune walker_run ddpg seed 0 (1000 frames)"]
SIMPLE = BY_NAME["finetune walker_run simple seed 0 (1000 frames, from the 1000-frame snapshot)"]
EARLY = BY_NAME["finetune walker_run same seed 0 (1000 frames, from the 500-frame snapshot)"]


def _made(run, build, snapshot=b"weights", digest=None):
    """A finished run as make leaves it: its record, its tables (and snapshots, or the digest of the one it
    loaded), then its executed notebook."""
    f = run.folder(build, P)
    f.mkdir(parents=True, exist_ok=True)
    for need in run.needs():  # each snapshot's bytes name its frame: a run loads one of them
        loaded = snapshot + need.snapshot(build, P, run.snapshot_frame).name.encode()
        (f / "run.json").write_text(json.dumps({"snapshot_sha256": hashlib.sha256(loaded).hexdigest()}))
    paths.made_with_file(f).write_text(json.dumps({"digest": digest} if digest else run.fingerprint(P)))
    paths.fingerprint_file(f).write_text(f"written in {build}\n")
    for out in run.outputs(build, P):
        out.write_bytes(snapshot + out.name.encode() if out.suffix == ".pt" else b"frame,episode_return\n0,1.0\n")
    runs.target(run, build, P).write_text("{}")


def _states(build):
    return {r["run"]: r["state"] for r in status.status(P, str(build))[0]}


def test_import_copies_the_runs_current_here_with_the_snapshot_they_loaded_and_nothing_else(tmp_path, capsys):
    there, here = tmp_path / "clone" / "build", tmp_path / "build"
    for run in (PRE, SAME, DDPG, SIMPLE, EARLY):
        _made(run, there)
    other_code = SIMPLE.fingerprint(P) | {"digest": "other code"}
    other_code["code"]["modules"]["replay"] = "0" * 16
    paths.made_with_file(SIMPLE.folder(there, P)).write_text(json.dumps(other_code))
    (DDPG.folder(there, P) / "checkpoints").mkdir()  # a stray one: never carried
    half = BY_NAME["finetune walker_stand same seed 0 (1000 frames, from the 1000-frame snapshot)"]
    (half.folder(there, P) / "checkpoints").mkdir(parents=True)
    (half.folder(there, P) / "checkpoints" / "ckpt_000000500.pt").write_bytes(b"")
    # here: an interrupted ddpg, whose checkpoint goes when the finished one comes
    (DDPG.folder(here, P) / "checkpoints").mkdir(parents=True)
    (DDPG.folder(here, P) / "checkpoints" / "ckpt_000000500.pt").write_bytes(b"")

    finished = dt.datetime(2026, 1, 2, 3, 4).timestamp()  # the run's finish there, which its provenance gives
    os.utime(SAME.folder(there, P) / "run.json", (finished, finished))

    assert transfer.main(["--profile", "tiny", "--build", str(here), "--from", str(there)]) == 0
    out = capsys.readouterr().out
    assert f"imported  {PRE.name}" in out and f"imported  {SAME.name}" in out and f"imported  {DDPG.name}" in out
    assert f"left      {SIMPLE.name}: stale there: code changed: replay; make re-runs it" in out
    assert f"left      {half.name}: not finished there (interrupted at frame 500)" in out
    assert "4 imported, 2 left" in out and "not made there." in out
    states = _states(here)
    assert states[PRE.name] == states[SAME.name] == states[DDPG.name] == states[EARLY.name] == "done"
    assert states[SIMPLE.name] == states[half.name] == "missing"
    assert not (DDPG.folder(here, P) / "checkpoints").exists()
    assert not paths.fingerprint_file(SAME.folder(here, P)).exists(), "this checkout's DAG writes its own"
    assert PRE.snapshot(here, P).read_bytes() == b"weights" + PRE.snapshot(here, P).name.encode()
    assert runs.target(SAME, here, P).stat().st_mtime >= runs.target(PRE, here, P).stat().st_mtime
    assert experiments.provenance_of([SAME], here, P)["finished"].tolist() == ["2026-01-02 03:04"]

    # again: nothing to do; a clone with another pretraining: its fine-tunings are not from the one here
    assert transfer.main(["--profile", "tiny", "--build", str(here), "--from", str(there)]) == 0
    assert "0 imported" not in (out := capsys.readouterr().out) and "4 here already" in out and "imported " not in out
    other = tmp_path / "other" / "build"
    _made(PRE, other, snapshot=b"other weights")
    _made(SIMPLE, other, snapshot=b"other weights")
    rows = {r["run"]: r for r in transfer.import_runs(P, other, here)}
    assert rows[PRE.name]["action"] == "here already"
    assert rows[SIMPLE.name] == dict(
        run=SIMPLE.name, action="left", why=f"trained from a snapshot of {PRE.name} that is not the one here"
    )
    assert _states(here)[SIMPLE.name] == "missing"
    (SIMPLE.folder(other, P) / "run.json").write_text("{}")  # no record of what it loaded: left too
    assert {r["run"]: r for r in transfer.import_runs(P, other, here)}[SIMPLE.name]["action"] == "left"

    # a run being written here is left alone
    _made(SIMPLE, there)
    SIMPLE.folder(here, P).mkdir(parents=True)
    with open(launch.lock_path(runs.target(SIMPLE, here, P)), "a+") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        lock.write("pid 4242 on here\n")
        lock.flush()
        row = {r["run"]: r for r in transfer.import_runs(P, there, here)}[SIMPLE.name]
    assert row["action"] == "left" and row["why"].startswith("being written here (pid 4242")
    assert not runs.target(SIMPLE, here, P).exists()


def test_import_replaces_a_stale_run_whole_and_makes_its_dependents_stale(tmp_path):
    there, here = tmp_path / "clone" / "build", tmp_path / "build"
    _made(PRE, there)
    _made(PRE, here, snapshot=b"old weights", digest="old code")  # stale here
    # what its old record left: gone with it
    paths.adopted_file(PRE.folder(here, P)).write_text('[{"new_digest": "old code", "to": "0123456789"}]')
    _made(SAME, here)  # done here, on that old pretraining: stale, and stays so
    os.utime(runs.target(SAME, here, P), (1, 1))
    os.utime(runs.target(PRE, here, P), (0, 0))
    assert _states(here)[SAME.name] == "stale"
    rows = {r["run"]: r for r in transfer.import_runs(P, there, here)}
    assert rows[PRE.name]["action"] == "imported" and rows[SAME.name]["action"] == "not made there"
    assert PRE.snapshot(here, P).read_bytes() == b"weights" + PRE.snapshot(here, P).name.encode()
    assert not paths.adopted_file(PRE.folder(here, P)).exists()
    assert paths.fingerprint_file(PRE.folder(here, P)).read_text() == f"written in {here}\n", "here's own, kept"
    states = _states(here)
    assert states[PRE.name] == "done" and states[SAME.name] == "stale"


def test_import_names_a_source_that_is_no_build_folder_and_imports_nothing(tmp_path, capsys):
    (tmp_path / "clone" / "build" / "tiny").mkdir(parents=True)
    nowhere, profile_folder, clone = tmp_path / "nowhere", tmp_path / "clone" / "build" / "tiny", tmp_path / "clone"
    for source, says in (
        (nowhere, f"FROM={nowhere} has no tiny runs (no folder {nowhere}/tiny)"),
        (profile_folder, f"; give the build folder that holds it: FROM={profile_folder.parent}"),
        (clone, f"FROM={clone} has no tiny runs (no folder {clone}/tiny); it holds build"),
    ):
        assert transfer.main(["--profile", "tiny", "--build", str(tmp_path / "b"), "--from", str(source)]) == 2
        err = capsys.readouterr().err
        assert says in err and err.endswith("; nothing was imported\n")
    with pytest.raises(ValueError, match="is this build folder"):
        transfer.check_source(P, tmp_path / "clone" / "build", tmp_path / "clone" / "build")
    assert not (tmp_path / "b").exists()


def test_import_checks_again_under_the_lock_and_undoes_a_copy_the_source_rewrote(tmp_path, monkeypatch):
    there, here = tmp_path / "clone" / "build", tmp_path / "build"
    for run in (PRE, SAME):
        _made(run, there)
    # made here between the look and the copy: kept
    _made(DDPG, here)
    with pytest.raises(transfer.Left, match="made here meanwhile"):
        transfer._replace(DDPG, there, here, P)
    # a pretraining is not replaced under a fine-tuning that loads it
    SAME.folder(here, P).mkdir(parents=True)
    with open(launch.lock_path(runs.target(SAME, here, P)), "a+") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(transfer.Left, match=f"{re.escape(SAME.name)}, which loads its snapshot, is being written"):
            transfer._replace(PRE, there, here, P)
    # a run written there again during the copy: its copy here is undone
    copytree = transfer.shutil.copytree

    def rewritten_there(*args, **kw):
        copytree(*args, **kw)
        runs.target(PRE, there, P).write_text('{"again": 1}')

    monkeypatch.setattr(transfer.shutil, "copytree", rewritten_there)
    row = {r["run"]: r for r in transfer.import_runs(P, there, here)}[PRE.name]
    assert row == dict(run=PRE.name, action="left", why="written there again during the copy")
    assert _states(here)[PRE.name] == "missing" and not paths.made_with_file(PRE.folder(here, P)).exists()
    os.utime(runs.target(PRE, there, P), (0, 0))  # there, SAME is done from it again; here, PRE is not done
    rows = {r["run"]: r for r in transfer.import_runs(P, there, here)}
    assert rows[SAME.name]["why"] == f"{PRE.name} is not done here"
    # a run being written there is not finished there
    monkeypatch.undo()
    with open(launch.lock_path(runs.target(PRE, there, P)), "a+") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        row = {r["run"]: r for r in transfer.import_runs(P, there, here)}[PRE.name]
    assert row["action"] == "left" and row["why"].startswith("not finished there (running")
