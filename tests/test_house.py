"""Where things live: no import circles, a method is one registry entry, and results know when they are stale."""

import dataclasses
import json
import re
import subprocess
from pathlib import Path

import pandas as pd
import pytest
import torch
from fake_results import pretend_made
from repo_copy import copy_of_the_repository, make_in

from paperlib.experiment import methods, pretraining, settings
from paperlib.experiment.profiles import get_profile
from paperlib.pipeline import fingerprint, paths, runs
from paperlib.reporting import registry
from paperlib.rl import checkpoint, envs

ROOT = Path(__file__).resolve().parents[1]


def test_a_new_method_is_one_registry_entry_and_fine_tunes(walker_snapshot, tmp_path):
    # a throw-away method: the sequential DIAYN skill choice with the `same` head
    m = methods.Method(
        "half_same",
        "Half (test)",
        "fusion",
        "test",
        "actor, critic",
        skill_choice=methods.ResampledSkill(),
        head=methods.uniform_mix,
        start_from=methods.urlb_start,
    )
    methods.register(m)
    try:
        with pytest.raises(ValueError, match="already registered"):
            methods.register(m)
        curve = runs.finetune(
            "walker_run",
            "half_same",
            0,
            get_profile("tiny"),
            tmp_path,
            snapshot=walker_snapshot,
            frames=400,
            progress=False,
        )
        assert curve["frame"].tolist() == [0, 400] and curve["episode_return"].notna().all()
        run = json.loads((tmp_path / "run.json").read_text())
        assert run["fingerprint"]["settings"]["method"]["name"] == "half_same"
    finally:
        del methods.METHODS["half_same"]


def test_a_snapshot_from_other_settings_is_refused_before_training(walker_snapshot, tmp_path):
    snap = torch.load(walker_snapshot, weights_only=False)
    snap["settings"]["agent"]["lr"] = 3e-4
    other = tmp_path / "pre" / "snapshot_1000.pt"
    other.parent.mkdir()
    torch.save(snap, other)
    with pytest.raises(ValueError, match=r"other settings.*agent\.lr: 0\.0003 then, 0\.0001 now.*make pretrain-walker"):
        runs.finetune("walker_run", "same", 0, get_profile("tiny"), tmp_path / "ft", snapshot=other, progress=False)
    assert not (tmp_path / "ft" / "eval.csv").exists()


def test_a_damaged_snapshot_names_its_file_and_the_target_that_rebuilds_it(walker_snapshot, tmp_path):
    broken = tmp_path / "snapshot_1000.pt"
    broken.write_bytes(walker_snapshot.read_bytes()[:1000])
    with pytest.raises(ValueError, match=r"snapshot_1000\.pt is damaged.*make pretrain-walker PROFILE=tiny"):
        runs.finetune("walker_run", "same", 0, get_profile("tiny"), tmp_path / "ft", snapshot=broken, progress=False)


def test_a_checkpoint_from_other_settings_is_refused_and_kept(tmp_path):
    p = get_profile("tiny")
    algorithm = pretraining.DIAYN()
    agent = algorithm.make_agent(envs.make_env("walker_stand", 0), p)
    fp = fingerprint.of_run(
        settings.pretrain_settings(dataclasses.replace(p, seed_frames=100), algorithm), algorithm.code_modules
    )
    folder = tmp_path / "run" / "checkpoints"
    checkpoint.Checkpointer(folder, 1, 1).save(
        1000, dict(complete=True, frame=1000, fingerprint=fp, agent=checkpoint.agent_state(agent))
    )
    with pytest.raises(RuntimeError, match=r"other settings or code.*seed_frames: 100 then, 200 now.*delete"):
        runs.pretrain("walker", 0, p, tmp_path / "run", progress=False)
    assert list(folder.glob("ckpt_*.pt"))


def test_the_readme_lists_the_targets_of_the_registry():
    from paperlib.commands import dag

    readme = (ROOT / "README.md").read_text()
    assert dag.readme_with_help(readme) == readme, "run `python -m paperlib.commands.dag --update-readme README.md`"
    assert all(f"make {f.id}" in readme for f in registry.FIGURES.values() if not f.part_of)
    assert "make table-A.1-<task>" in readme and "make table-A.1-<domain>" in readme


def _published_markdown() -> str:
    """Every published Markdown file (tables and verdicts) as one text."""
    return "\n".join(f.read_text() for f in (ROOT / "figures").rglob("*.md"))


def test_the_results_page_quotes_only_what_the_published_verdicts_say():
    # docs/results.md quotes the verdicts; a figure drawn again must not leave its old words quoted there
    said = set(_published_markdown().splitlines())
    page = (ROOT / "docs" / "results.md").read_text().splitlines()
    quoted = [line[2:] for line in page if line.startswith("> ") and line[2:].strip()]
    assert quoted, "docs/results.md quotes no verdict"
    stale = [q for q in quoted if q not in said]
    assert not stale, "quoted in docs/results.md but in no published file: " + " | ".join(q[:80] for q in stale)


def test_the_numbers_the_readme_and_results_page_give_are_those_of_a_published_table():
    # The pages' tables and intervals are typed by hand; drawn again at more seeds, a figure must not leave
    # a number behind that no published file holds. A Table A.1 row is `| task | same | urlb_diayn | ddpg |
    # thesis same / URLB DIAYN | same − urlb_diayn | ...`, seeds' finals in brackets where it gives them.
    said = _published_markdown()
    rows = set()
    for f in (ROOT / "figures").rglob("table-A.1*_full.csv"):
        for r in pd.read_csv(f).itertuples():
            rows.add((r.task, r.ours_same, r.ours_urlb_diayn, r.ours_ddpg, f"{r.paper_same} / {r.paper_urlb_diayn}"))
    assert rows and said, "no published Table A.1"
    tasks = {t for t, *_ in rows}
    unbacked = []
    for doc in ("README.md", "docs/results.md"):
        text = (ROOT / doc).read_text()
        intervals = re.findall(r"\d+\.\d+ \[\d+\.\d+, \d+\.\d+\]", text)
        unbacked += [f"{doc}: {i}" for i in intervals if i not in said]
        for line in text.splitlines():
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if not line.startswith("| ") or cells[0] not in tasks or len(cells) < 6:
                continue
            plain = [re.sub(r" \(.*\)$", "", c).replace(" ± ", "±") for c in cells[1:4]]
            thesis = cells[4].replace(" ± ", "±")
            gap = f"- {cells[0]}: {cells[5].replace('−', '-')}"
            if (cells[0], *plain, thesis) not in rows or gap not in said:
                unbacked.append(f"{doc}: {line[:90]}")
    assert not unbacked, "given by hand but in no published table or verdict: " + " | ".join(unbacked)


# ---- make -q knows what is stale -------------------------------------------------------------
_copy_of_the_repository, _make = copy_of_the_repository, make_in


def _fake_finished_build(repo: Path) -> None:
    """Every run and figure of the tiny profile as if made with the copy's settings and code (this checkout's,
    until a test edits them)."""
    pretend_made(repo / "build", get_profile("tiny"))


def _would_run(repo: Path) -> set[str]:
    r = _make(repo, "-n", "all")
    assert r.returncode == 0, r.stdout + r.stderr
    out = set()
    for line in r.stdout.splitlines():
        if "paperlib.pipeline.launch --target" in line:
            tgt = Path(line.split("--target", 1)[1].split()[0])
            out.add(str(tgt.relative_to(repo / "build" / "tiny")))
    return out


def test_make_reports_exactly_the_runs_a_change_makes_stale(tmp_path):
    repo = _copy_of_the_repository(tmp_path)
    _fake_finished_build(repo)
    assert _make(repo, "-q", "all").returncode == 0, "a build made with the current settings is up to date"
    assert _would_run(repo) == set()

    # a profile setting only orig_diayn reads: its runs, and the figures drawn from them, and nothing else
    config = repo / "paperlib" / "experiment" / "profiles.py"
    text = config.read_text()
    tiny = text.index('"tiny": Profile(')
    edited = text[:tiny] + text[tiny:].replace("orig_diayn_select_episodes=1,", "orig_diayn_select_episodes=2,", 1)
    config.write_text(edited)
    assert _make(repo, "-q", "all").returncode != 0
    assert _would_run(repo) == {
        "finetune/walker_run/orig_diayn/pretrain1000/frames1000/seed0/finetune.ipynb",
        "figures/figure-4.2.ipynb",
    }
    config.write_text(text)  # reverting the edit makes the build current again
    assert _would_run(repo) == set()

    # plotting code: every figure is redrawn, no run re-trains
    plots = repo / "paperlib" / "reporting" / "plots.py"
    plots.write_text(plots.read_text() + "\n\ndef _a_new_helper():\n    return 1\n")
    assert _would_run(repo) == {f"figures/{f.id}.ipynb" for f in registry.FIGURES.values() if not f.part_of}
    plots.write_text(plots.read_text().replace("\n\ndef _a_new_helper():\n    return 1\n", ""))
    # a helper that writes run outputs: the figures read through it are redrawn, no run re-trains
    writers = repo / "paperlib" / "pipeline" / "outputs.py"
    writers.write_text(writers.read_text() + "\n\ndef _a_new_helper():\n    return 1\n")
    assert _would_run(repo) == {f"figures/{f.id}.ipynb" for f in registry.FIGURES.values() if not f.part_of}
    writers.write_text(writers.read_text().replace("\n\ndef _a_new_helper():\n    return 1\n", ""))
    # a comment in the training code is no change
    training_py = repo / "paperlib" / "experiment" / "training.py"
    training_py.write_text(training_py.read_text() + "\n# a comment\n")
    assert _would_run(repo) == set()

    # a fresh clone or a rebuilt environment: notebooks and the environment newer by date, the same by content
    for f in [*(repo / "notebooks").glob("*.ipynb"), repo / ".venv-stamp"]:
        f.touch()
    assert _would_run(repo) == set()
    # a notebook's code: every run it executes, and the figures drawn from them
    nb = repo / "notebooks" / "finetune.ipynb"
    cells = json.loads(nb.read_text())
    code = next(
        c for c in cells["cells"] if c["cell_type"] == "code" and "parameters" not in c["metadata"].get("tags", [])
    )
    code["source"] = [*code["source"], "\n", "assert True"]
    nb.write_text(json.dumps(cells))
    p = get_profile("tiny")
    tuned = {str(runs.target(r, repo / "build", p).relative_to(repo / "build" / "tiny")) for r in registry.all_runs(p)
             if isinstance(r, runs.FinetuneRun)}  # fmt: skip
    drawn_from_them = {
        f"figures/{f.id}.ipynb"
        for f in registry.FIGURES.values()
        if not f.part_of and any(isinstance(r, runs.FinetuneRun) for r in f.runs(p))
    }
    assert _would_run(repo) == tuned | drawn_from_them


def test_a_build_folder_inside_another_checkout_is_refused_before_anything_is_written(tmp_path):
    (tmp_path / "here").mkdir()
    repo, other = _copy_of_the_repository(tmp_path / "here"), tmp_path / "other"
    for r in (repo, other):
        subprocess.run(["git", "init", "-q", str(r)], check=True)
    _fake_finished_build(other)  # that checkout's runs, in its build folder
    before = {p: p.stat().st_mtime_ns for p in (other / "build").rglob("*")}
    for goal in ("-n", "all"), ("figure-4.2",), ("clean",), ("adopt", "FROM=HEAD"), ("import", f"FROM={tmp_path}"):
        r = _make(repo, *goal, f"BUILD={other / 'build'}")
        assert r.returncode != 0, goal
        assert f"lies in another git checkout, {other}" in r.stderr and f"Run make in {other}" in r.stderr, goal
    assert {p: p.stat().st_mtime_ns for p in (other / "build").rglob("*")} == before, "nothing written there"
    assert _make(repo, "status", f"BUILD={other / 'build'}").returncode == 0, "reading it is fine"


def test_make_n_after_a_deleted_fingerprint_file_lists_what_make_runs(tmp_path):
    repo = _copy_of_the_repository(tmp_path)
    _fake_finished_build(repo)
    p = get_profile("tiny")
    run = runs.FinetuneRun.of("walker_run", "same", 0, p)
    fp = paths.fingerprint_file(run.folder(repo / "build", p))
    tgt = runs.target(run, repo / "build", p)
    made = paths.made_with_file(tgt.parent)
    assert _make(repo, "-q", "all").returncode == 0  # the DAG's makefile and fingerprint files written

    # the run was made with its current fingerprint: neither `make -n` nor `make` runs anything
    fp.unlink()
    assert _would_run(repo) == set() and fp.exists()
    fp.unlink()
    before = tgt.stat().st_mtime_ns
    r = _make(repo, "all")
    assert r.returncode == 0 and "paperlib.pipeline.launch" not in r.stdout and "started" not in r.stdout, r.stdout
    assert tgt.stat().st_mtime_ns == before and fp.exists()

    # not made with it (its record gone): that run and the figures drawn from it, under -n as for real
    made.unlink()
    fp.unlink()
    uses = {f"figures/{f.id}.ipynb" for f in registry.FIGURES.values() if not f.part_of and run in f.runs(p)}
    assert _would_run(repo) == {str(tgt.relative_to(repo / "build" / "tiny")), *uses}
    assert len(uses) >= 4


def _parameters_cell(notebook: dict) -> dict:
    return next(c for c in notebook["cells"] if "parameters" in c.get("metadata", {}).get("tags", []))


def test_a_notebooks_parameters_are_no_change_to_its_runs_but_its_code_is(tmp_path, monkeypatch):
    (tmp_path / "notebooks").mkdir()
    nb = json.loads((ROOT / "notebooks" / "finetune.ipynb").read_text())
    copy = tmp_path / "notebooks" / "finetune.ipynb"
    monkeypatch.setattr(fingerprint, "REPOSITORY", tmp_path)

    def digest_after(edit):
        edit(nb)
        copy.write_text(json.dumps(nb))
        return fingerprint.inputs("finetune")["notebooks/finetune.ipynb"]

    before = digest_after(lambda nb: None)
    params = _parameters_cell(nb)
    assert digest_after(lambda nb: params.update(source=["profile = 'medium'\n", "seed = 3\n"])) == before
    code = next(c for c in nb["cells"] if c["cell_type"] == "code" and c is not params)
    assert digest_after(lambda nb: code.update(source="".join(code["source"]))) == before  # a string, not lines
    assert digest_after(lambda nb: code.update(source=code["source"] + "\nassert True")) != before


# Parameters of a run notebook that make leaves at their defaults: none of them shapes a result.
NOT_RESULTS = {"diagnostic_steps"}  # pretrain.ipynb: the length of its skill rollouts, drawn after training


def test_make_passes_every_parameter_that_shapes_a_result():
    """The parameters cell is not fingerprinted, so each parameter a result depends on must come from make."""
    import ast

    p = get_profile("tiny")
    kinds = {type(r): r for r in registry.all_runs(p)}
    assert set(kinds) == {runs.PretrainRun, runs.FinetuneRun, runs.ContrastiveRun}
    for run in kinds.values():
        nb = json.loads((ROOT / "notebooks" / f"{run.notebook}.ipynb").read_text())
        tree = ast.parse("".join(_parameters_cell(nb)["source"]))
        names = {n.target.id if isinstance(n, ast.AnnAssign) else n.targets[0].id for n in tree.body}
        passed = {"profile", "build_dir", *run.params().split()[1::3]}  # "-p name value ..."
        assert names - passed <= NOT_RESULTS, f"{run.notebook}.ipynb: make leaves {names - passed - NOT_RESULTS}"
