"""The tiny DAG end to end through make and papermill, into a temporary build folder."""

import hashlib
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from paperlib.commands import publish
from paperlib.experiment.methods import METHODS
from paperlib.experiment.profiles import get_profile, scale
from paperlib.reporting import registry, report
from paperlib.reporting.registry import FIGURE_4_3_METHODS

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.dag


def make(*args, timeout=1500):
    env = {k: v for k, v in os.environ.items() if not k.startswith("MAKE")}  # not the outer make's flags
    return subprocess.run(
        ["make", "--no-print-directory", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env
    )


def published():
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in (ROOT / "figures").glob("*") if p.is_file()}


@pytest.fixture(scope="module")
def tiny_dag(tmp_path_factory):
    build = tmp_path_factory.mktemp("dag")
    before = published()
    r = make("-j2", "all", "PROFILE=tiny", f"BUILD={build}")
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]
    assert published() == before, "the tiny profile must never touch figures/"
    return build / "tiny"


def test_figure_4_2_and_its_eval_tables(tiny_dag):
    p = get_profile("tiny")
    png = tiny_dag / "figures" / "figure-4.2.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert (tiny_dag / "figures" / "figure-4.2.pdf").exists()
    curves = pd.read_csv(tiny_dag / "figures" / "figure-4.2_curves.csv")
    assert set(curves["method"]) == set(METHODS)
    for (method, _seed), g in curves.groupby(["method", "seed"]):
        assert g["frame"].tolist() == list(range(0, p.finetune_frames + 1, p.eval_every)), method
        assert g["episode_return"].notna().all()
        assert (g["task"] == "walker_run").all() and (g["profile"] == "tiny").all()
    long = pd.read_csv(tiny_dag / "figures" / "figure-4.3_curves.csv")
    assert set(long["method"]) == set(FIGURE_4_3_METHODS)
    assert long["frame"].max() == p.long_finetune_frames


def test_twelve_task_table_and_figure(tiny_dag):
    figs = tiny_dag / "figures"
    table = pd.read_csv(figs / "table-A.1_full.csv")
    assert len(table) == 12 and table["ours_same_seeds"].eq(1).all()
    verdict = (figs / "table-A.1_verdict.md").read_text()
    assert "above urlb_diayn's on" in verdict and "Against the thesis" in verdict and "IQM" in verdict
    assert verdict.count("\n- walker_") == 4 and "- jaco: the thesis has same above urlb_diayn on all 4" in verdict
    assert len(pd.read_csv(figs / "table-A.1_provenance.csv")) == len(pd.read_csv(figs / "figure-4.4_provenance.csv"))
    norm = pd.read_csv(figs / "figure-4.4_normalised.csv")
    assert len(norm) == 12 * 3  # tasks x methods x 1 seed
    assert np.allclose(norm["normalised"], norm["episode_return"] / norm["expert"], rtol=1e-12)
    assert (figs / "figure-4.4.png").stat().st_size > 20_000


def test_contrastive_zero_shot_figure(tiny_dag):
    rows = pd.read_csv(tiny_dag / "figures" / "figure-contrastive_returns.csv")
    assert set(rows["method"]) == {"zero-shot nce", "zero-shot fb", "random policy", "same, fine-tuned 1000 frames"}
    assert set(rows["task"]) == {"walker_flip", "walker_run", "walker_stand", "walker_walk"}
    assert rows["episode_return"].notna().all()
    verdict = (tiny_dag / "figures" / "figure-contrastive_verdict.md").read_text()
    assert "- zero-shot fb against random policy:" in verdict and "does not evaluate it" in verdict
    provenance = pd.read_csv(tiny_dag / "figures" / "figure-contrastive_provenance.csv")
    assert {"contrastive walker nce seed 0", "contrastive walker fb seed 0"} <= set(provenance["run"])


def test_table_3_1_lists_every_method(tiny_dag):
    md = (tiny_dag / "figures" / "table-3.1.md").read_text()
    assert all(m in md for m in METHODS)
    assert "\\begin{table}" in (tiny_dag / "figures" / "table-3.1.tex").read_text()


def test_executed_notebooks_kept_per_run(tiny_dag):
    nb = tiny_dag / "pretrain" / "walker" / "seed0" / "pretrain.ipynb"
    assert nb.exists() and (nb.parent / "snapshot_1000.pt").exists()
    assert not list(tiny_dag.rglob("*.tmp.ipynb"))


def _image_outputs(nb_path: Path) -> int:
    cells = json.loads(nb_path.read_text())["cells"]
    return sum("image/png" in o.get("data", {}) for c in cells for o in c.get("outputs", []))


def test_executed_notebooks_carry_their_plots_and_the_project_kernel(tiny_dag):
    # plots.py once forced the Agg backend on import, which left every executed notebook without images
    pretrain_nb = tiny_dag / "pretrain" / "walker" / "seed0" / "pretrain.ipynb"
    finetune_nb = (
        tiny_dag / "finetune" / "walker_run" / "same" / "pretrain1000" / "frames1000" / "seed0" / "finetune.ipynb"
    )
    assert _image_outputs(pretrain_nb) >= 2  # the training diagnostics and the per-skill trajectories
    assert _image_outputs(finetune_nb) == 1  # the return curve
    assert _image_outputs(tiny_dag / "figures" / "figure-4.2.ipynb") == 1
    assert json.loads(pretrain_nb.read_text())["metadata"]["kernelspec"]["name"] == "paperlib"


def test_second_make_does_nothing(tiny_dag):
    build = tiny_dag.parent
    r = make("-q", "all", "PROFILE=tiny", f"BUILD={build}")
    assert r.returncode == 0, "every run and figure should be up to date: " + r.stdout


def test_failed_run_leaves_no_target(tmp_path):
    # a run that fails (here: a device that does not exist) must not leave anything that looks done
    r = make("pretrain-walker", "PROFILE=tiny", f"BUILD={tmp_path}", "LAUNCH=env PAPERLIB_DEVICE=bogus")
    assert r.returncode != 0
    run = tmp_path / "tiny" / "pretrain" / "walker" / "seed0"
    assert not (run / "pretrain.ipynb").exists() and not list(run.glob("*.tmp.ipynb"))
    assert "bogus" in r.stdout + r.stderr  # the log's tail names the problem


def test_unknown_profile_is_refused_with_the_valid_ones(tmp_path):
    r = make("all", "PROFILE=huge", f"BUILD={tmp_path}")
    assert r.returncode != 0
    assert "unknown profile 'huge'" in r.stderr and "tiny, small, medium, paper" in r.stderr


def test_report_page_from_the_finished_runs(tiny_dag):
    before = {p: p.stat().st_mtime for p in tiny_dag.rglob("eval.csv")}
    compared = tiny_dag / "figures" / "figure-4.2_reproducibility.md"  # as `make reproducibility` writes it
    compared.write_text(
        "# figure-4.2 at `tiny`: re-made eval curves against the published ones\n\n**9 of 9 runs identical**\n"
    )
    try:
        r = make("report", "PROFILE=tiny", f"BUILD={tiny_dag.parent}")
    finally:
        compared.unlink()
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    page = (tiny_dag / "report" / "index.html").read_text()
    # the page's title, and first, before any figure, the scale and each verdict's words counted
    assert "<title>Reproduction of 'State Representation for Efficient Task Adaptation in Reinforcement" in page
    top, n = page.split('<h2 id="figure-4.2">')[0], len(registry.all_runs(get_profile("tiny")))
    assert "What holds and what does not" in top and scale(get_profile("tiny")) in top
    assert f"{n} of {n} runs done" in top and 'href="#table-A.1"' in top
    table_3_1 = page.split('<h2 id="table-3.1">')[1].split("<h2")[0]
    assert "<table" in table_3_1 and "<p>|" not in table_3_1  # an HTML table, not its Markdown as text
    assert page.count("<details") == 1 and '<details class="paperlib-provenance">' in page  # closed until opened
    assert "9 of 9 runs identical" in page and "<h3" in page.split("re-made eval curves")[0][-300:]
    pngs = list((tiny_dag / "figures").glob("*.png"))
    drawn = sum(".png" in f.outputs for f in registry.FIGURES.values())
    assert page.count('src="data:image/png;base64,') == len(pngs) == drawn == 5  # embedded: readable without a server
    assert all(
        f'alt="{f.id} at tiny: ' in page for f in registry.FIGURES.values() if ".png" in f.outputs and not f.part_of
    )
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout[:10]
    assert page.count("<tr>") >= 1 + 49 and head in page  # a provenance row per run, naming the commit
    assert "Not built for this profile" not in page and "same 537 ± 22" in page
    # Table A.1's task parts: not drawn by make all, not shown beside the whole table
    parts = [f for f, fig in registry.FIGURES.items() if fig.part_of]
    assert (
        len(parts) == 3 + 12  # each domain's rows, each task's row
        and not any(p in page for p in parts)
        and not list((tiny_dag / "figures").glob("table-A.1-*.ipynb"))
    )
    with_runs = [f for f in registry.FIGURES.values() if f.runs(get_profile("tiny")) and f.id not in parts]
    assert page.count("runs done were made on:</em>") == len(with_runs) and "replicates, not copies" not in page
    assert page.count("<td>optimality gap</td>") == 4 * len(
        registry.TWELVE_TASK_METHODS
    )  # figure 4.4's aggregates as a table: all tasks, each domain
    assert {p: p.stat().st_mtime for p in tiny_dag.rglob("eval.csv")} == before, "the report trains nothing"


def test_the_report_names_the_machines_of_a_figures_runs_and_says_when_they_differ():
    p = get_profile("tiny")
    names = [r.name for r in registry.all_runs(p, ["figure-4.3"])]
    prov = pd.DataFrame(dict(run=names, state="done", machine="AMD EPYC, AVX2, 1 thread"))
    assert report.machines("figure-4.3", prov, p) == (
        f"*Its {len(names)} runs done were made on:* AMD EPYC, AVX2, 1 thread ({len(names)})."
    )
    prov.loc[0, "machine"], prov.loc[1, "state"] = "Intel Xeon, AVX512, 1 thread", "not built"
    line = report.machines("figure-4.3", prov, p)
    assert f"AMD EPYC, AVX2, 1 thread ({len(names) - 2}); Intel Xeon, AVX512, 1 thread (1)." in line
    assert "compared as replicates" in line and report.machines("table-3.1", prov, p) is None


def test_publish_copies_each_figures_own_files_and_a_parts_into_parts(tiny_dag, tmp_path):
    p, build = get_profile("tiny"), tmp_path / "build"
    shutil.copytree(tiny_dag.parent, build, ignore=shutil.ignore_patterns("*.pt"))  # the runs' results, no snapshots
    registry.make_figure("table-A.1-walker_run", p, build)  # a part: its id extends its domain's and the table's
    drawn = {
        f.name for f in (build / "tiny" / "figures").iterdir() if f.suffix in (".png", ".pdf", ".csv", ".md", ".tex")
    }
    named = {f"{fig.id}{s}" for fig in registry.FIGURES.values() for s in fig.outputs}
    assert drawn <= named, f"drawn, but named by no figure's outputs: {sorted(drawn - named)}"

    written = publish.publish(p, build, is_current=lambda fig: True, root=tmp_path)
    part = registry.get_figure("table-A.1-walker_run")
    expected = {tmp_path / fig.published("tiny", s) for fig in registry.FIGURES.values() for s in fig.outputs}
    expected = {e for e in expected if e.name in drawn}
    assert set(written) - {tmp_path / "figures/tiny/report.html"} == expected
    assert {tmp_path / "figures/tiny/parts" / f"table-A.1-walker_run{s}" for s in part.outputs} <= set(written)
    assert not (tmp_path / "figures/tiny/table-A.1-walker_run.md").exists()
    assert (tmp_path / "figures/tiny/table-A.1.md").read_text() == (build / "tiny/figures/table-A.1.md").read_text()


def test_publish_refuses_a_figure_not_current_before_copying_anything(tiny_dag, tmp_path):
    with pytest.raises(ValueError, match=r"not current: figure-4\.3 \(.*make figure-4\.3 PROFILE=tiny"):
        publish.publish(get_profile("tiny"), tiny_dag.parent, is_current=lambda f: f.id != "figure-4.3", root=tmp_path)
    assert not (tmp_path / "figures").exists()
    # and make publish refuses the tiny profile, whose runs mean nothing, before it looks at any figure
    r = make("publish", "PROFILE=tiny", f"BUILD={tiny_dag.parent}")
    assert r.returncode != 0 and "error: nothing published: the tiny profile is not published" in r.stderr
