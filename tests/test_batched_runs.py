"""Batched runs in the DAG: a batch's members are current as single runs are, and `BATCH_SEEDS=1` batches only what is left."""

import dataclasses
import json

import pytest
from repo_copy import copy_of_the_repository, make_in

from paperlib.commands import dag
from paperlib.experiment.profiles import get_profile
from paperlib.pipeline import launch, paths, store
from paperlib.pipeline.runs import BatchedRun, FinetuneRun, PretrainRun, made, target

TWO_SEEDS = dataclasses.replace(get_profile("tiny"), seeds=(0, 1))


@pytest.fixture(scope="module")
def batched_build(tmp_path_factory):
    """Walker's pretraining and `same` on walker_run, seeds 0 and 1 of each as one batched run."""
    build = tmp_path_factory.mktemp("batched")
    BatchedRun.of("pretrain", "0,1", TWO_SEEDS, domain="walker").execute(TWO_SEEDS, build, progress=False)
    same = BatchedRun.of("finetune", [0, 1], TWO_SEEDS, task="walker_run", method="same")
    same.execute(TWO_SEEDS, build, progress=False)
    return build


def test_members_of_a_batch_are_made_as_single_runs_are_and_say_they_were_batched(batched_build):
    p = TWO_SEEDS
    for seed in (0, 1):
        for run in PretrainRun("walker", seed), FinetuneRun.of("walker_run", "same", seed, p):
            assert made(run, batched_build, p)
            record = json.loads(paths.made_with_file(run.folder(batched_build, p)).read_text())
            assert record["digest"] == run.batched_fingerprint(p)["digest"] != run.fingerprint(p)["digest"]
            info = json.loads((run.folder(batched_build, p) / "run.json").read_text())
            assert info["batched"] == dict(seeds=[0, 1], member=seed)
            assert not store.trained_as_asked(run, batched_build, p), "what it trained with is what make asked"
        snapshot = json.loads((FinetuneRun.of("walker_run", "same", seed, p).folder(batched_build, p) / "run.json")
                              .read_text())["snapshot"]  # fmt: skip
        assert snapshot == str(PretrainRun("walker", seed).snapshot(batched_build, p))  # its own seed's


def test_a_batch_whose_members_are_made_trains_nothing(batched_build, capsys):
    same = BatchedRun.of("finetune", "0,1", TWO_SEEDS, task="walker_run", method="same")
    before = [paths.made_with_file(m.folder(batched_build, TWO_SEEDS)).stat().st_mtime_ns for m in same.members]
    curves = same.execute(TWO_SEEDS, batched_build, progress=False)
    assert "every member is already made" in capsys.readouterr().out
    assert [c["seed"].iloc[0] for c in curves] == [0, 1]
    assert before == [paths.made_with_file(m.folder(batched_build, TWO_SEEDS)).stat().st_mtime_ns for m in same.members]


def test_the_dag_batches_only_the_seeds_still_to_make(batched_build):
    p = TWO_SEEDS
    batches = dag.batches_to_make(p, batched_build)
    made_here = {PretrainRun("walker", s) for s in (0, 1)} | {
        FinetuneRun.of("walker_run", "same", s, p) for s in (0, 1)
    }
    assert not any(m in made_here for b in batches for m in b.members)
    assert all(len(b.members) == 2 for b in batches)
    assert "batched finetune walker_run ddpg seeds 0,1 (1000 frames)" in {b.name for b in batches}
    rules = dag.makefile(p, str(batched_build), batches)
    ddpg = next(b for b in batches if b.name.startswith("batched finetune walker_run ddpg"))
    member = target(ddpg.members[1], batched_build, p)
    assert f"{member}: {target(ddpg, batched_build, p)}\n\tcp $< $@" in rules
    assert "notebooks/batched.ipynb,-p phase finetune -p task walker_run -p method ddpg -r seeds 0-1" in rules


@pytest.mark.parametrize(
    "members, error",
    [
        ((PretrainRun("walker", 0),), "two or more runs of one kind"),
        ((PretrainRun("walker", 0), PretrainRun("walker", 0)), "distinct seeds"),
        ((PretrainRun("walker", 0), PretrainRun("quadruped", 1)), "differ only in their seed"),
    ],
)
def test_runs_that_cannot_be_one_batch_are_refused(members, error):
    with pytest.raises(ValueError, match=error):
        BatchedRun(members)


def test_an_unknown_phase_is_refused_naming_the_valid_ones():
    with pytest.raises(ValueError, match="unknown phase 'train'; valid phases: pretrain, finetune"):
        BatchedRun.of("train", "0,1", TWO_SEEDS)


@pytest.mark.dag
def test_make_with_batch_seeds_makes_runs_that_make_without_it_finds_current(tmp_path):
    repo = copy_of_the_repository(tmp_path)
    profiles = repo / "paperlib" / "experiment" / "profiles.py"
    text = profiles.read_text()
    assert text.count("        seeds=(0,),\n") == 1  # tiny's
    profiles.write_text(text.replace("        seeds=(0,),\n", "        seeds=(0, 1),\n"))
    p = TWO_SEEDS
    # `same` on walker_run, both seeds: the fewest goals that need a batched pretraining and a batched fine-tuning
    same = [FinetuneRun.of("walker_run", "same", seed, p) for seed in (0, 1)]
    goals = [str(target(run, repo / "build", p)) for run in same]
    r = make_in(repo, "BATCH_SEEDS=1", *goals, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "batched pretrain walker seeds 0,1: started" in r.stdout
    assert "batched finetune walker_run same seeds 0,1 (1000 frames, from" in r.stdout
    assert "finetune walker_run same seed 1" not in r.stdout  # no single run
    for run in same:
        assert json.loads((run.folder(repo / "build", p) / "run.json").read_text())["batched"]["seeds"] == [0, 1]
    # without the switch, the batched members are current: nothing is made again
    q = make_in(repo, "-q", *goals)
    assert q.returncode == 0, make_in(repo, "-n", *goals).stdout[-2000:]
    lines = make_in(repo, "status").stdout.splitlines()
    for name in [f"{kind} seed {s}" for kind in ("pretrain walker", "finetune walker_run same") for s in (0, 1)]:
        assert any(line.split()[:1] == ["done"] and name in line for line in lines), (name, lines[:40])


def test_a_bad_batch_seeds_value_is_refused_naming_the_valid_ones(tmp_path):
    r = make_in(copy_of_the_repository(tmp_path), "BATCH_SEEDS=yes", "-n", "all")
    assert r.returncode != 0 and "BATCH_SEEDS=yes: 1 batches the seeds of each run" in r.stderr


def test_the_launchers_lines_for_a_batch_read_its_members(tmp_path):
    members = [tmp_path / "finetune" / f"seed{s}" for s in (0, 1)]
    for folder, final in zip(members, (312.4, 280.0)):
        (folder / "checkpoints").mkdir(parents=True)
        (folder / "checkpoints" / "ckpt_000004000.pt").touch()
        (folder / "run.json").write_text(json.dumps(dict(frames_per_second=95.2)))
        (folder / "eval.csv").write_text(f"frame,episode_return\n0,1.0\n1000,{final}\n")
    batch = tmp_path / "batched"
    batch.mkdir()
    (batch / launch.MEMBERS_FILE).write_text(json.dumps([str(f) for f in members]))
    assert launch.summary(batch, 161) == "2 m 41 s, 95 fps, final returns 312, 280"
    assert launch.stopped_at(batch) == "checkpoint at frame 4000"
    assert launch.summary(members[0], 161) == "2 m 41 s, 95 fps, final return 312"  # a single run, as before
