"""Batched runs at `tiny`: members train, evaluate, checkpoint, stop, resume and write their outputs as single runs do."""

import dataclasses
import json

import pandas as pd
import pytest

from paperlib.experiment import batched
from paperlib.experiment.methods import METHODS
from paperlib.experiment.profiles import get_profile
from paperlib.experiment.training import RunInterrupted
from paperlib.pipeline import runs
from paperlib.pipeline.runs import FinetuneRun
from paperlib.rl.checkpoint import Checkpointer

TINY = get_profile("tiny")
# two episodes of walker, a checkpoint at the first episode end
LONGER = dataclasses.replace(TINY, finetune_frames=2000, eval_every=1000, checkpoint_every_frames=1000,
                             checkpoint_every_seconds=1e9)  # fmt: skip


def folders(root, seeds):
    return [root / f"seed{s}" for s in seeds]


def returns(curve: pd.DataFrame) -> list[float]:
    return curve["episode_return"].tolist()


def test_a_member_is_the_same_whatever_seeds_it_is_batched_with(tmp_path):
    a = batched.finetune_members(
        "walker_run", METHODS["ddpg"], (0, 1), TINY, folders(tmp_path / "a", (0, 1)), progress=False
    )
    b = batched.finetune_members(
        "walker_run", METHODS["ddpg"], (0, 2), TINY, folders(tmp_path / "b", (0, 2)), progress=False
    )
    assert returns(a[0].curve) == returns(b[0].curve)  # bit-identical
    metrics = [t.metrics.drop(columns="fps") for t in (a[0], b[0])]
    pd.testing.assert_frame_equal(*metrics, check_exact=True)
    assert returns(a[1].curve) != returns(b[1].curve)  # the other members were other runs


def test_each_member_writes_a_single_runs_outputs_marked_batched(tmp_path):
    out = folders(tmp_path, (3, 4))
    curves = runs.finetune_batched("walker_run", "ddpg", (3, 4), TINY, out, progress=False)
    single = FinetuneRun.of("walker_run", "ddpg", 3, TINY).fingerprint(TINY)
    for k, (folder, curve) in enumerate(zip(out, curves)):
        assert {"eval.csv", "metrics.csv", "run.json"} <= {p.name for p in folder.iterdir()}
        assert not (folder / "checkpoints").exists()
        record = json.loads((folder / "run.json").read_text())
        assert record["seed"] == (3, 4)[k] and record["batched"] == dict(seeds=[3, 4], member=k)
        assert record["fingerprint"]["settings"]["batched"] is True
        assert record["fingerprint"]["digest"] != single["digest"]  # a batched member never passes as a single run
        assert "experiment.batched" in record["fingerprint"]["code"]["modules"]
        assert curve["frame"].tolist() == [0, 500, 1000] and curve["seed"].eq((3, 4)[k]).all()


def stop_at(frame_to_stop: int):
    """Checkpointer.due as if SIGTERM came at `frame_to_stop`."""
    due = Checkpointer.due

    def patched(self, frame):
        if frame >= frame_to_stop:
            self.stop_requested = "SIGTERM"
        return due(self, frame)

    return patched


def test_a_stopped_batched_run_resumes_to_the_uninterrupted_curves(tmp_path, monkeypatch):
    seeds = (0, 1)
    straight = batched.finetune_members(
        "walker_run", METHODS["ddpg"], seeds, LONGER, folders(tmp_path / "a", seeds), progress=False
    )
    out = folders(tmp_path / "b", seeds)
    with monkeypatch.context() as m:
        m.setattr(Checkpointer, "due", stop_at(1000))
        with pytest.raises(RunInterrupted, match="stopped by SIGTERM at frame 1000"):
            batched.finetune_members("walker_run", METHODS["ddpg"], seeds, LONGER, out, progress=False)
    assert all(sorted(p.name for p in (f / "checkpoints").glob("ckpt_*.pt"))[-1] == "ckpt_000001000.pt" for f in out)
    resumed = batched.finetune_members("walker_run", METHODS["ddpg"], seeds, LONGER, out, progress=False)
    for again, first in zip(resumed, straight):
        assert returns(again.curve) == returns(first.curve)  # bit-identical
        assert again.metrics["critic_loss"].tolist() == first.metrics["critic_loss"].tolist()


def test_members_checkpointed_at_different_frames_are_refused_and_kept(tmp_path, monkeypatch):
    seeds = (0, 1)
    out = folders(tmp_path, seeds)
    with monkeypatch.context() as m:
        m.setattr(Checkpointer, "due", stop_at(1000))
        with pytest.raises(RunInterrupted):
            batched.finetune_members("walker_run", METHODS["ddpg"], seeds, LONGER, out, progress=False)
    Checkpointer(out[1] / "checkpoints", 0, 0).clear()
    with pytest.raises(RuntimeError, match="seed 0: 1000, seed 1: none: a batched run resumes only as a whole"):
        batched.finetune_members("walker_run", METHODS["ddpg"], seeds, LONGER, out, progress=False)
    assert list((out[0] / "checkpoints").glob("ckpt_*.pt"))


def test_batched_pretraining_writes_snapshots_a_single_fine_tuning_starts_from(tmp_path):
    out = folders(tmp_path / "pre", (0, 1))
    runs.pretrain_batched("walker", (0, 1), TINY, out, progress=False)
    for folder in out:
        assert (folder / f"snapshot_{TINY.pretrain_frames}.pt").exists()
        assert json.loads((folder / "run.json").read_text())["fingerprint"]["settings"]["batched"] is True
    curve = runs.finetune(
        "walker_run", "same", 1, TINY, tmp_path / "ft", snapshot=out[1] / f"snapshot_{TINY.pretrain_frames}.pt",
        progress=False,
    )  # fmt: skip
    assert len(curve) == 3


@pytest.mark.parametrize(
    "seeds, n_folders, error",
    [((0, 0), 2, "distinct seeds"), ((0, 1), 1, "one output folder per seed"), ((), 0, "distinct seeds")],
)
def test_bad_seeds_are_refused_before_any_work(tmp_path, seeds, n_folders, error):
    with pytest.raises(ValueError, match=error):
        batched.finetune_members("walker_run", METHODS["ddpg"], seeds, TINY, folders(tmp_path, range(n_folders)))


def test_a_pretrained_method_needs_a_snapshot_per_member(tmp_path):
    with pytest.raises(ValueError, match="pass one per seed"):
        batched.finetune_members(
            "walker_run", METHODS["same"], (0, 1), TINY, folders(tmp_path, (0, 1)), snapshots=["x"]
        )
