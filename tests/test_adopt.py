"""`make adopt`: finished runs carried over a refactor that a short run shows changes nothing, and refused,
changing nothing, over a real change, a dirty tree or a commit that is not an ancestor."""

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from repo_copy import copy_of_the_repository, make_in

pytestmark = pytest.mark.dag
# the runs made "with the old code": a pretraining and two fine-tunings of walker, the `same` one built as a member
# of a batched run (so four short checks: the batched fine-tuning's loads the batched pretraining check's snapshots)
RUNS = """
from paperlib.pipeline import runs
from paperlib.experiment.profiles import get_profile
p = get_profile("tiny")
RUNS = [runs.PretrainRun("walker", 0), runs.FinetuneRun.of("walker_run", "ddpg", 0, p),
        runs.FinetuneRun.of("walker_run", "same", 0, p)]
"""


def _git(repo: Path, *args: str) -> str:
    env = {
        **os.environ,
        "GIT_AUTHOR_NAME": "t",
        "GIT_AUTHOR_EMAIL": "t@t",
        "GIT_COMMITTER_NAME": "t",
        "GIT_COMMITTER_EMAIL": "t@t",
    }
    return subprocess.run(
        ["git", "-C", str(repo), *args], check=True, capture_output=True, text=True, env=env
    ).stdout.strip()


def _commit(repo: Path, message: str) -> str:
    _git(repo, "add", "-A")
    _git(repo, "commit", "-q", "-m", message)
    return _git(repo, "rev-parse", "HEAD")


@pytest.fixture
def repo(tmp_path):
    """A git repository holding a copy of the project, with three tiny runs 'finished' by its first commit."""
    repo = copy_of_the_repository(tmp_path)
    (repo / ".gitignore").write_text("build/\n.venv-stamp\n__pycache__/\n")
    _git(repo, "init", "-q")
    first = _commit(repo, "the code that made the runs")
    script = (
        RUNS
        + """
import json
from paperlib.pipeline import paths
for r in RUNS:
    t = runs.target(r, "build", p)
    t.parent.mkdir(parents=True, exist_ok=True)
    t.write_text("{}")
    made_with = r.batched_fingerprint(p) if r is RUNS[2] else r.fingerprint(p)
    paths.made_with_file(t.parent).write_text(json.dumps(made_with))
# and one run committed in the results store, with no build folder anywhere
import pandas as pd
from paperlib.commands import keep
ddpg = RUNS[1]
curve = pd.DataFrame(dict(frame=[0, ddpg.budget], episode_return=[1.0, 2.0]))
keep.write_run(ddpg, p, dict(run=ddpg.name, kind="finetune", seed=0, frames=ddpg.budget, commit="x",
                             made_with=ddpg.fingerprint(p)), {"eval.csv": curve}, into="results")
"""
    )
    subprocess.run([sys.executable, "-c", script], cwd=repo, check=True, timeout=120)
    return repo, first


def _make(repo: Path, *args):
    return make_in(repo, f"RESULTS={repo / 'results'}", *args, timeout=900)


def _targets(repo: Path) -> list[str]:
    script = RUNS + "print(' '.join(str(runs.target(r, 'build', p)) for r in RUNS))"
    out = subprocess.run([sys.executable, "-c", script], cwd=repo, check=True, capture_output=True, text=True)
    return [str(repo / t) for t in out.stdout.split()]


def _records(repo: Path) -> dict:
    """What says what made each run (make itself rewrites the fingerprint files of what runs should be)."""
    files = [p for pattern in ("made_with.json", "adopted.json") for p in (repo / "build").rglob(pattern)]
    files += list((repo / "results").rglob("record.json"))
    return {str(p.relative_to(repo)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(files)}


def test_a_pure_refactor_is_adopted_and_make_is_then_up_to_date(repo):
    from paperlib.rl.agents import resolve_device

    repo, first = repo
    assert _make(repo, "-q", *_targets(repo)).returncode == 0, "made with the first commit's code"
    # a helper renamed and moved: the code's digest changes, what it computes does not
    training = repo / "paperlib" / "experiment" / "training.py"
    text = training.read_text()
    start = text.index("def finite_metrics(")
    end = text.find("\ndef ", start + 1)
    end = len(text) if end < 0 else end
    helper = text[start:end].rstrip() + "\n"
    text = (text[:start] + text[end:].lstrip("\n")).replace("finite_metrics(", "_checked_metrics(")
    training.write_text(text.rstrip() + "\n\n\n" + helper.replace("def finite_metrics(", "def _checked_metrics("))
    for user in (repo / "paperlib").rglob("*.py"):  # and wherever else it is used (the batched loop)
        if user != training and "finite_metrics" in user.read_text():
            user.write_text(user.read_text().replace("finite_metrics", "_checked_metrics"))
    second = _commit(repo, "rename and move a helper")
    assert _make(repo, "-q", *_targets(repo)).returncode != 0, "a code change makes the runs stale"

    r = _make(repo, "adopt", f"FROM={first[:8]}")
    assert r.returncode == 0, r.stdout + r.stderr
    for check in (
        "pretrain walker",
        "finetune walker_run ddpg",
        "batched pretrain walker",
        "batched finetune walker_run same",
    ):
        assert f"\n  {check}: identical" in r.stdout, r.stdout
    assert "4 checks" in r.stdout, r.stdout
    assert "adopted 4 runs (3 built, 1 committed; 1 of them members of batched runs)" in r.stdout
    assert _make(repo, "-q", *_targets(repo)).returncode == 0, "adopted runs are current"
    committed = json.loads(next((repo / "results").rglob("record.json")).read_text())
    (entry,) = committed["adopted"]
    assert entry["from"] == first and entry["to"] == second and committed["made_with"]["digest"] == entry["new_digest"]
    for tgt in _targets(repo):
        (entry,) = json.loads((Path(tgt).parent / "adopted.json").read_text())
        assert entry["from"] == first and entry["to"] == second
        assert entry["check"]["configuration"]["finetune_frames"]
        made_with = json.loads((Path(tgt).parent / "made_with.json").read_text())
        assert made_with["digest"] == entry["new_digest"]
        assert entry["check"]["machine"]["device"] == resolve_device()
        if "/same/" in tgt:  # the batched member: checked by a batched run's members, stamped as one
            assert entry["check"]["identical"] == [f"seed{s}/{t}" for s in (0, 1) for t in ("eval.csv", "metrics.csv")]
            assert made_with["settings"]["batched"]
            # each member under the new code fine-tuned from the snapshot its seed's old pretraining wrote
            assert entry["check"]["loaded_old_snapshot"] == ", ".join(
                f"batched/tiny/pretrain/walker/seed{s}/snapshot_2000.pt" for s in (0, 1)
            )
        else:
            assert "metrics.csv" in entry["check"]["identical"] and "batched" not in made_with["settings"]
            assert "loaded_old_snapshot" not in entry["check"]  # ddpg and the pretraining load none


def test_a_real_change_is_refused_and_nothing_changes(repo):
    repo, first = repo
    agents = repo / "paperlib" / "rl" / "agents.py"
    text = agents.read_text()
    old = "loss = F.mse_loss(q1.float(), target) + F.mse_loss(q2.float(), target)"
    assert old in text
    agents.write_text(text.replace(old, old.replace("+ F.mse_loss", "+ 1.01 * F.mse_loss")))
    before = _records(repo)

    r = _make(repo, "adopt", f"FROM={first}")  # uncommitted: refused before anything runs
    assert r.returncode != 0 and "uncommitted changes" in r.stderr
    _commit(repo, "a constant in the critic's loss")
    r = _make(repo, "adopt", "FROM=HEAD~1")
    assert r.returncode != 0, r.stdout
    assert "adoption refused; nothing was changed" in r.stderr
    assert "the short run's metrics.csv differs between the two codes, column critic_loss" in r.stderr, r.stderr
    assert _records(repo) == before
    assert _make(repo, "-q", *_targets(repo)).returncode != 0

    # a change to batched training alone: single runs stay current, the batched member's check refuses
    agents.write_text(text)
    batched = repo / "paperlib" / "rl" / "batched.py"
    loss = "per_member = ((q1 - target) ** 2).mean((1, 2)) + ((q2 - target) ** 2).mean((1, 2))"
    assert loss in batched.read_text()
    batched.write_text(batched.read_text().replace(loss, loss.replace("+ ((q2", "+ 1.01 * ((q2")))
    _commit(repo, "a constant in the batched critic's loss")
    r = _make(repo, "adopt", f"FROM={first}")
    assert r.returncode != 0, r.stdout
    assert "1 runs made with" in r.stdout and "finetune walker_run ddpg" not in r.stdout, r.stdout
    assert (  # the batched DIAYN's critic is the same code: the pretraining check, run first, refuses
        "batched pretrain walker (member 0, seed 0): the short run's metrics.csv differs between the two "
        "codes, column critic_loss" in r.stderr
    ), r.stderr
    assert _records(repo) == before

    _git(repo, "checkout", "-q", "-b", "elsewhere", first)
    (repo / "README").write_text("another line of history\n")
    _commit(repo, "a side branch")
    _git(repo, "checkout", "-q", "-")
    r = _make(repo, "adopt", "FROM=elsewhere")
    assert r.returncode != 0 and "is not an ancestor of HEAD" in r.stderr
    assert _records(repo) == before


def test_checks_cover_the_pretraining_that_fine_tuning_checks_load():
    from paperlib.commands import adopt
    from paperlib.experiment.profiles import get_profile
    from paperlib.pipeline import runs

    p = get_profile("tiny")
    tuned = [runs.FinetuneRun.of(t, m, 0, p) for t, m in (("walker_run", "same"), ("walker_walk", "ddpg"))]
    checks = adopt.checks_for([*tuned, runs.FinetuneRun.of("quadruped_run", "ddpg", 1, p)])
    assert [c.name for c in checks] == [
        "pretrain walker",  # the snapshot `same` loads, first, though no pretraining run is adopted
        "finetune quadruped_run ddpg",  # from scratch: no pretraining of quadruped
        "finetune walker_run same",
        "finetune walker_walk ddpg",
    ]
    # a batched member's check is a batched run's, which loads the batched pretraining check's snapshots
    checks = adopt.checks_for([tuned[0]], batched=[tuned[0], runs.FinetuneRun.of("walker_walk", "ddpg", 0, p)])
    assert [c.name for c in checks] == [
        "batched pretrain walker",
        "pretrain walker",
        "batched finetune walker_run same",
        "batched finetune walker_walk ddpg",
        "finetune walker_run same",
    ]
    with pytest.raises(ValueError, match="only pretraining and fine-tuning runs are made batched"):
        adopt.checks_for([], batched=[runs.ContrastiveRun("walker", "nce", 0)])


def test_every_notebook_a_runs_fingerprint_reads_is_unchecked_and_so_refused_when_changed():
    """The short checks run the package, not the notebooks: a change to any notebook a run's (or a batched
    member's) fingerprint reads must refuse adoption before any check."""
    from paperlib.commands import adopt
    from paperlib.experiment.profiles import get_profile
    from paperlib.pipeline import runs

    p = get_profile("tiny")
    made = [runs.PretrainRun("walker", 0), runs.FinetuneRun.of("walker_run", "same", 0, p)]
    fingerprints = [r.fingerprint(p) for r in made] + [r.batched_fingerprint(p) for r in made]
    fingerprints.append(runs.ContrastiveRun("walker", "nce", 0).fingerprint(p))
    read = {
        k for fp in fingerprints for k in fp["code"]["modules"] if k.startswith("notebooks/") or k.endswith(".lock")
    }
    assert read == set(adopt.UNCHECKED), read  # so the gate names each, and nothing else
    assert "notebooks/batched.ipynb" in read


def test_a_check_that_compared_nothing_refuses(tmp_path):
    from paperlib.commands import adopt

    for side in ("old", "new"):
        (tmp_path / side).mkdir()
        for table in ("metrics.csv", "eval.csv"):
            (tmp_path / side / table).write_text("frame,value\n0,1.5\n")
    folders = {side: tmp_path / side for side in ("old", "new")}
    check = adopt.Check("contrastive", "walker", objective="nce")
    with pytest.raises(
        adopt.Refused,
        match="contrastive walker nce: the short run under the old and the new code wrote no zero_shot.csv",
    ):
        adopt.compare(check, folders)
    assert adopt.compare(adopt.Check("pretrain", "walker"), folders)["identical"] == ["eval.csv", "metrics.csv"]

    # a batched check compares every member: the first to differ is named, with its seed
    members = {side: [tmp_path / side, tmp_path / f"{side}1"] for side in ("old", "new")}
    for side in ("old", "new"):
        (tmp_path / f"{side}1").mkdir()
        for table in ("metrics.csv", "eval.csv"):
            (tmp_path / f"{side}1" / table).write_text(f"frame,value\n0,{2.5 if side == 'new' else 1.5}\n")
    with pytest.raises(
        adopt.Refused,
        match=r"batched pretrain walker \(member 1, seed 1\): the short run's metrics.csv differs between the two "
        r"codes, column value, row 0 \(frame 0\): 1.5 then, 2.5 now",
    ):
        adopt.compare(adopt.Check("pretrain", "walker", batched=True), members)


def test_a_run_made_anew_is_no_longer_shown_as_adopted(tmp_path):
    from paperlib.experiment.profiles import get_profile
    from paperlib.pipeline import paths, runs
    from paperlib.reporting import registry

    p = get_profile("tiny")
    run = runs.PretrainRun("walker", 0)
    folder = run.folder(tmp_path, p)
    folder.mkdir(parents=True)
    record = [
        {"from": "a" * 40, "to": "b" * 40, "new_digest": run.fingerprint(p)["digest"], "check": {"summary": "ok"}}
    ]
    paths.adopted_file(folder).write_text(json.dumps(record))
    paths.made_with_file(folder).write_text(json.dumps(run.fingerprint(p)))
    runs.target(run, tmp_path, p).write_text("{}")  # finished by make
    (folder / "run.json").write_text("{}")
    assert registry.provenance_of([run], tmp_path, p)["adopted"].tolist() == [
        "made at aaaaaaaaaa, adopted at bbbbbbbbbb (ok)"
    ]
    paths.made_with_file(folder).write_text(json.dumps({"digest": "made by later code"}))  # a record it did not stamp
    assert "adopted" not in registry.provenance_of([run], tmp_path, p)
    with runs._recording(run, p, tmp_path):  # a run made anew drops its adoption record as it starts
        assert not paths.adopted_file(folder).exists()
    assert json.loads(paths.made_with_file(folder).read_text()) == run.fingerprint(p)


def test_a_changed_notebook_or_lock_is_refused_before_any_check(repo):
    repo, first = repo
    nb = repo / "notebooks" / "finetune.ipynb"
    nb.write_text(nb.read_text().replace('"cells": [', '"cells": [{"cell_type": "code", "execution_count": null, '
                                         '"metadata": {}, "outputs": [], "source": ["x = 1"]}, ', 1))  # fmt: skip
    _commit(repo, "a cell in the fine-tuning notebook")
    before = _records(repo)
    r = _make(repo, "adopt", f"FROM={first}")
    assert r.returncode != 0 and "notebooks/finetune.ipynb changed between" in r.stderr, r.stderr
    assert "checks, old code against new" not in r.stdout and _records(repo) == before


def test_a_run_made_again_or_being_made_while_the_checks_ran_is_left_as_it_is(tmp_path, monkeypatch):
    from paperlib.commands import adopt
    from paperlib.experiment.profiles import get_profile
    from paperlib.pipeline import launch, paths, runs

    monkeypatch.setattr(launch, "PROBE_GRACE_S", 0.05)
    p = get_profile("tiny")
    checked = [runs.PretrainRun("walker", 0)] + [runs.FinetuneRun.of("walker_run", m, 0, p) for m in ("ddpg", "same")]
    old_fp, new_fp = {}, {}
    for i, r in enumerate(checked):
        key = str(r.folder("", p))
        old_fp[key], new_fp[key] = dict(single=dict(digest=f"old {i}")), dict(single=dict(digest=f"new {i}"))
        tgt = runs.target(r, tmp_path, p)
        tgt.parent.mkdir(parents=True)
        tgt.write_text("{}")
        paths.made_with_file(tgt.parent).write_text(json.dumps(old_fp[key]["single"]))
    made_again = checked[1].folder(tmp_path, p)
    paths.made_with_file(made_again).write_text('{"digest": "a notebook\'s rerun"}')
    said = []
    with launch.locked(runs.target(checked[2], tmp_path, p)):  # being made by make now
        stamped = adopt.stamp(
            [adopt.Adoptable(r, "build") for r in checked],
            p,
            tmp_path,
            "a" * 40,
            "b" * 40,
            old_fp,
            new_fp,
            {adopt.check_of(r): {"check": "c"} for r in checked},
            said.append,
        )
    assert stamped == [adopt.Adoptable(checked[0], "build")]
    assert json.loads(paths.made_with_file(checked[0].folder(tmp_path, p)).read_text())["digest"] == "new 0"
    assert paths.adopted_file(checked[0].folder(tmp_path, p)).exists()
    for r in checked[1:]:
        assert not paths.adopted_file(r.folder(tmp_path, p)).exists()
    assert json.loads(paths.made_with_file(made_again).read_text())["digest"] == "a notebook's rerun"
    assert "adopted 1 runs" in said[0] and f"{checked[1].name} (made again while the checks ran)" in said[0]
    assert f"{checked[2].name} (being written by pid" in said[0]


def test_an_unchecked_file_refuses_only_the_runs_it_shaped():
    """A notebook no run to adopt reads (the batched one, added or changed, for single runs) refuses nothing;
    one a run to adopt reads, or the lock, is named with the runs it shaped."""
    from paperlib.commands import adopt
    from paperlib.experiment.profiles import get_profile
    from paperlib.pipeline import runs

    p = get_profile("tiny")
    single = runs.FinetuneRun.of("walker_run", "same", 0, p)
    old = {str(single.folder("", p)): {"single": single.fingerprint(p), "batched": single.batched_fingerprint(p)}}
    new = json.loads(json.dumps(old))
    plan = [adopt.Adoptable(single, "store")]
    assert "notebooks/batched.ipynb" not in old[str(single.folder("", p))]["single"]["code"]["modules"]
    new[str(single.folder("", p))]["batched"]["code"]["modules"]["notebooks/batched.ipynb"] = "another cell"
    assert adopt.unchecked_changes(plan, p, old, new) == {}
    assert adopt.unchecked_changes([adopt.Adoptable(single, "store", "batched")], p, old, new) == {
        "notebooks/batched.ipynb": [single.name]
    }
    new[str(single.folder("", p))]["single"]["code"]["modules"]["environment.lock"] = "another lock"
    assert adopt.unchecked_changes(plan, p, old, new) == {"environment.lock": [single.name]}


def test_adoption_fingerprints_every_seed_made_beyond_the_profiles(tmp_path, monkeypatch):
    """A long run's seeds (committed or built) are not the profile's: adopt must fingerprint them too, at both
    commits, or their runs are left stale while the profile's seeds are carried over."""
    from paperlib.commands import adopt
    from paperlib.experiment.profiles import get_profile
    from paperlib.pipeline.fingerprint import REPOSITORY

    monkeypatch.setenv("PAPERLIB_RESULTS", str(tmp_path / "results"))
    (tmp_path / "results/tiny/finetune/walker_run/same/pretrain1000/frames1000/seed3").mkdir(parents=True)
    (tmp_path / "build/tiny/pretrain/walker/seed5").mkdir(parents=True)
    seeds = adopt.seeds_made(get_profile("tiny"), tmp_path / "build")
    assert seeds == (0, 3, 5)
    fingerprints = json.loads(adopt._python(REPOSITORY, adopt._FINGERPRINTS, "tiny", json.dumps(seeds)))
    assert {k.rsplit("/", 1)[-1] for k in fingerprints} == {"seed0", "seed3", "seed5"}
    assert "tiny/finetune/walker_run/same/pretrain1000/frames1000/seed3" in fingerprints


def _fake_codes(formats: dict, weights: dict | None = None, reloads: bool = False):
    """A stand-in for `adopt.run_side`: each code (tree 'old' or 'new') pretrains by writing a snapshot
    holding its format, its `weights` and its own fingerprint, and fine-tunes by loading one of its own format
    only, writing the weights it read into its tables and recording the file it loaded as run.json does
    (with `reloads`, the new code loads one of its own making, elsewhere)."""
    import torch

    from paperlib.commands import adopt

    weights = weights or dict(old=1.5, new=1.5)

    def run_side(check, profile, tree, build):
        folder = build / check.kind / (check.task or check.domain)
        folder.mkdir(parents=True)
        info = dict(machines=[dict(device="cpu", cpu="a CPU")])
        if check.kind == "pretrain":
            snapshot = dict(
                format=formats[tree.name], weights=torch.tensor([weights[tree.name]]), fingerprint=tree.name
            )
            torch.save(snapshot, folder / "snapshot_1000.pt")
            learned = 1.0  # its tables, whatever it saves: a code that saved other weights than it trained
        else:
            file = build / "pretrain" / check.domain / "snapshot_1000.pt"
            if reloads and tree.name == "new":
                file = folder / "snapshot_1000.pt"
                torch.save(dict(format=formats["new"], weights=torch.tensor([1.5]), fingerprint="again"), file)
            snapshot = torch.load(file)
            if snapshot["format"] != formats[tree.name]:  # as a real code reading a foreign format fails
                raise adopt.Refused(f"the code of {tree.name} failed:\nKeyError: format {snapshot['format']}")
            learned = float(snapshot["weights"][0])
            info["snapshot_sha256"] = hashlib.sha256(file.read_bytes()).hexdigest()
        (folder / "run.json").write_text(json.dumps(info))
        for table in ("metrics.csv", "eval.csv"):
            (folder / table).write_text(f"frame,weight\n0,{learned}\n")
        return [folder]

    return run_side


def test_snapshots_must_hold_the_same_under_both_codes_and_the_new_one_fine_tunes_from_the_old_ones(
    tmp_path, monkeypatch
):
    """A snapshot format changed on both its saving and its loading side passes checks in which each code reads
    its own files: the two codes' snapshots must hold the same (what a pretraining made again would give
    fine-tuning), and the new code's fine-tuning check loads the old code's, as its runs will load the
    adopted pretrainings' snapshots."""
    import torch

    from paperlib.commands import adopt
    from paperlib.experiment.profiles import get_profile

    p = get_profile("tiny")
    checks = [adopt.Check("pretrain", "walker"), adopt.Check("finetune", "walker", task="walker_run", method="same")]
    trees = {side: tmp_path / side for side in ("old", "new")}

    def run(case: str, **fake) -> dict:
        monkeypatch.setattr(adopt, "run_side", _fake_codes(**fake))
        return adopt.run_checks(checks, p, trees["old"], trees["new"], tmp_path / case, jobs=2, log=lambda _: None)

    with pytest.raises(
        adopt.Refused,
        match=r"snapshot single/pretrain/walker/snapshot_1000.pt holds other contents under the new code than "
        r"under the old, \['format'\]: 'v1' then, 'v2' now",
    ):
        run("a new format on both sides", formats=dict(old="v1", new="v2"))
    with pytest.raises(adopt.Refused, match=r"\['weights'\]: other tensors"):
        run("other weights", formats=dict(old="v1", new="v1"), weights=dict(old=1.5, new=-1.5))
    results = run("the same", formats=dict(old="v1", new="v1"))  # each code's own fingerprint differs: no matter
    assert results[checks[0]]["snapshots"] == "the same contents under both codes"
    assert results[checks[1]]["loaded_old_snapshot"] == "single/pretrain/walker/snapshot_1000.pt"
    loaded = json.loads((tmp_path / "the same/new/single/finetune/walker_run/run.json").read_text())
    old_file = tmp_path / "the same/old/single/pretrain/walker/snapshot_1000.pt"
    assert loaded["snapshot_sha256"] == hashlib.sha256(old_file.read_bytes()).hexdigest()
    assert torch.load(old_file)["fingerprint"] == "old"
    assert results[checks[0]]["machine"] == dict(device="cpu", cpu="a CPU")
    assert "loaded_old_snapshot" not in results[checks[0]]
    with pytest.raises(
        adopt.Refused, match="walker_run same: the new code's short fine-tuning loaded another snapshot"
    ):
        run("a snapshot of its own", formats=dict(old="v1", new="v1"), reloads=True)

    for side, name in (("old", "snapshot_1000.pt"), ("new", "snapshot_1k.pt")):
        (tmp_path / f"named anew/{side}/single/pretrain/walker").mkdir(parents=True)
        torch.save({}, tmp_path / f"named anew/{side}/single/pretrain/walker/{name}")
    with pytest.raises(
        adopt.Refused,
        match=r"other snapshot files \(only the old code's: single/pretrain/walker/snapshot_1000.pt; only the new "
        r"code's: single/pretrain/walker/snapshot_1k.pt\)",
    ):
        adopt.carry_snapshots(tmp_path / "named anew")


def test_runs_made_on_another_device_are_left_to_a_machine_like_theirs(tmp_path, monkeypatch):
    """Checks run the code path of the device they run on (CUDA graphs on a GPU): a run made on another, in whole
    or in part, or on one its record does not name, is not adopted by them."""
    import pandas as pd

    from paperlib.commands import adopt, keep
    from paperlib.experiment.profiles import get_profile
    from paperlib.pipeline import runs

    monkeypatch.setenv("PAPERLIB_RESULTS", str(tmp_path / "results"))
    p = get_profile("tiny")
    machines = {
        "cpu": [dict(device="cpu")],
        "gpu": [dict(device="cuda:0")],
        "resumed on a gpu": [dict(device="cpu"), dict(device="cuda")],
        "no record of a machine": [],
        "recorded before devices were, with a gpu there": [dict(gpu="NVIDIA H100")],
        "recorded before devices were, without": [dict(gpu=None)],
    }
    plan = []
    for seed, made_on in enumerate(machines.values()):
        run = runs.PretrainRun("walker", seed)
        run.folder(tmp_path / "build", p).mkdir(parents=True)
        (run.folder(tmp_path / "build", p) / "run.json").write_text(json.dumps(dict(machines=made_on)))
        plan.append(adopt.Adoptable(run, "build"))
    committed = runs.PretrainRun("walker", 9)  # a committed run: its record in the store says where it was made
    record = dict(
        run=committed.name,
        kind="pretrain",
        seed=9,
        frames=1,
        made_with=dict(digest="x"),
        machines=[dict(device="cuda")],
    )
    keep.write_run(committed, p, record, {"metrics.csv": pd.DataFrame(dict(frame=[0]))})
    plan.append(adopt.Adoptable(committed, "store"))
    assert adopt.made_elsewhere(plan, p, tmp_path / "build", "cpu") == [plan[i] for i in (1, 2, 4, 6)]
    assert adopt.made_elsewhere(plan, p, tmp_path / "build", "cuda") == [plan[i] for i in (0, 2, 4, 5)]
