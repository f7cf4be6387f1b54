"""The report page as a reader of the thesis meets it: made by `make report` from a small build of made-up results
(the figures drawn from fake eval tables, nothing trained), then read as HTML and in headless Chromium at 1400 px.

    .venv/bin/python -m pytest -q tests/test_report_page.py -s

The browser checks use Debian's chromium and chromium-driver through Selenium with both paths given (Selenium
Manager never runs or downloads anything); without them they are skipped, unless PAPERLIB_REQUIRE_BROWSER=1 (CI),
which makes them fail. A screenshot of the whole page, its provenance opened, is left in the test's folder.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from fake_results import pretend_made, write_eval_tables, write_run_records, write_snapshots
from test_browser import _require_browser, start_chromium

from paperlib.experiment.profiles import PROFILES, get_profile, scale
from paperlib.pipeline.runs import FinetuneRun
from paperlib.reporting import registry, report

REPO = Path(__file__).resolve().parents[1]
WIDTH = 1400
FIGURES = ["figure-4.2", "figure-4.3", "figure-4.4", "table-A.1", "figure-pretraining", "table-3.1"]
# a run made on two machines, each named at length: the provenance's widest cells, as a long run resumed writes them
MACHINES = [
    dict(cpu="AMD EPYC 7B13 64-Core Processor", cpu_capability="AVX2", threads=1, gpu="NVIDIA H100 80GB HBM3"),
    dict(cpu="Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz", cpu_capability="AVX512", threads=1),
]


def test_scale_line_against_the_thesis():
    assert scale(get_profile("medium")) == (
        "pretraining 300k · fine-tuning 100k · width 256 · batch 256 · 5 seeds (thesis: 2M · 100k · 1024 · 1024 · 3)"
    )
    assert scale(get_profile("medium"), seeds=2).endswith("· 2 seeds (thesis: 2M · 100k · 1024 · 1024 · 3)")
    assert scale(get_profile("tiny")) == (
        "pretraining 1k · fine-tuning 1k · width 32 · batch 32 · 1 seed (thesis: 2M · 100k · 1024 · 1024 · 3)"
    )
    assert scale(PROFILES["paper"]).startswith("pretraining 2M · fine-tuning 100k · width 1024")


def test_a_figure_not_built_names_its_published_drawing_and_its_seeds(tmp_path):
    table, part, medium = (
        registry.get_figure("table-A.1"),
        registry.get_figure("table-A.1-walker_run"),
        get_profile("medium"),
    )
    assert report.published_drawing(table, medium, root=tmp_path) is None  # nothing published: nothing said
    folder = tmp_path / "figures" / "medium"
    (folder / "parts").mkdir(parents=True)
    (folder / "table-A.1.md").write_text("| task |\n")
    (folder / "table-A.1_provenance.csv").write_text(
        "run,state,seed\npretrain walker seed 0,done,0\nfinetune walker_run same seed 1,done,1\nfinetune x seed 4,not built,4\n"
    )
    said = report.published_drawing(table, medium, root=tmp_path)
    assert said.startswith("its last published drawing, from 2 seeds a run, is in `figures/medium/` (`table-A.1.md`"), (
        said
    )
    (folder / "parts" / "table-A.1-walker_run.md").write_text("| task |\n")  # a part is published in parts/
    assert "is in `figures/medium/parts/` (`table-A.1-walker_run.md`" in report.published_drawing(
        part, medium, root=tmp_path
    )


def test_a_verdicts_words_are_counted_one_claim_a_bullet():
    text = "\n".join(
        [
            "**Final return at 100,000 fine-tuning frames** (mean ± s.e. over seeds), best first: same 308 ± 111.",
            "",
            "- same is level with (within 2 s.e.) urlb_diayn: same 308 ± 111 vs urlb_diayn 243 ± 82: +65",
            "- jaco_reach_top_right: +71 (+5.6 s.e.): above",
            "- walker, ddpg IQM: 0.62 [0.57, 0.69]",
            "",
            "A claim **agrees** where p < 0.05 with same ahead, **opposite** where p < 0.05 with same behind.",
            "- same > urlb_diayn: **cannot tell** (within 2 s.e., leaning the thesis's way) (same 308 ± 111 ...)",
            "- simple > ddpg: **agrees** (simple 367 ± 54 vs ddpg 151 ± 41: +216, +3.2 s.e.)",
            "- ddpg > urlb_diayn: **opposite** (the other way, by 2.5 s.e.)",
            "- 12 tasks: the thesis has same above urlb_diayn on all 12 (by more than 2 s.e. on 10): **agrees** (...)",
            "- jaco: same's mean above urlb_diayn's: **disagrees** (here ...)",
            "- same > diayn_ctrl: cannot tell (no s.e. to weigh it by) (same 73 (one seed) vs diayn_ctrl 3)",
            "- same from 500 pretraining frames against DDPG from scratch: +46: cannot tell (no s.e.)",
            "- urlb_diayn, 100,000 → 300,000 pretraining frames: +59 (+0.7 s.e.): **ahead**",
            "- orig_diayn > ddpg: not run",
        ]
    )
    words = report.verdict_words(text)
    assert words == Counter({"cannot tell": 3, "agrees": 2, "opposite": 1, "disagrees": 1, "ahead": 1, "not run": 1})
    assert report.counted(words) == "2 agree · 1 opposite · 1 disagree · 3 cannot tell · 1 ahead · 1 not run"


def test_a_verdict_with_no_thesis_claim_is_summed_up_by_its_comparisons(tmp_path):
    """The thesis proposes zero-shot adaptation and never evaluates it: the page's summary gives that figure's
    comparisons, counted task by task, instead of claim words it has none of."""
    verdict = tmp_path / "figure-contrastive_verdict.md"
    verdict.write_text(
        "| task | zero-shot nce | random policy |\n|---|---|---|\n| walker_stand | 136 ± 27 (n=5) | 131 ± 2 (n=5) |\n\n"
        "- zero-shot nce against random policy: above on 0, level on 3, below on 1 of 4 tasks (walker_stand +5 "
        "(+0.2 s.e.): level; ...).\n"
        "- zero-shot nce against same, fine-tuned 100000 frames: above on 0, level on 0, below on 4 of 4 tasks (...).\n"
    )
    line = report.summary([(registry.FIGURES["figure-contrastive"], [verdict])]).splitlines()[-1]
    assert line == (
        "- [figure-contrastive](#figure-contrastive): no claim of the thesis to weigh — "
        f"{registry.FIGURES['figure-contrastive'].title}: zero-shot nce against random policy: above on 0, level on "
        "3, below on 1 of 4 tasks; zero-shot nce against same, fine-tuned 100000 frames: above on 0, level on 0, "
        "below on 4 of 4 tasks"
    ), line


def test_the_summary_says_what_figure_pretrainings_words_weigh(tmp_path):
    verdict = tmp_path / "figure-pretraining_verdict.md"
    verdict.write_text(
        "- same, 100,000 → 300,000 pretraining frames: -21 (-0.1 s.e.): **cannot tell** (within 2 s.e., falling)\n"
        "- same from 100,000 pretraining frames against DDPG from scratch: +178 (+2.4 s.e.): **ahead**\n"
    )
    text = report.summary([(registry.FIGURES["figure-pretraining"], [verdict])])
    assert "shorter one (*grows*, *falls*) and each against none (*ahead*, *behind*)" in text, text
    assert text.splitlines()[-1].startswith(
        "- [figure-pretraining](#figure-pretraining): 1 cannot tell · 1 ahead (of 2"
    )


def test_the_notebook_is_thin_and_names_the_page():
    nb = json.loads((REPO / "notebooks" / "report.ipynb").read_text())
    code = [c for c in nb["cells"] if c["cell_type"] == "code"]
    assert nb["metadata"]["title"] == report.TITLE  # nbconvert's <title>
    assert len(code) == 2 and "parameters" in code[0]["metadata"]["tags"]
    assert "report.show(" in "".join(code[1]["source"])
    assert all(not c.get("outputs") and c.get("execution_count") is None for c in code), "committed without outputs"


# --- the page of a small made-up build ---------------------------------------------------------------------------


def _fake_build(build: Path, profile) -> None:
    """The runs of FIGURES finished (made-up results; two of them on two machines, one adopted over a code change),
    each figure drawn from them; figure-contrastive's runs left unbuilt."""
    runs = registry.all_runs(profile, FIGURES)
    write_eval_tables([r for r in runs if isinstance(r, FinetuneRun)], build, profile, np.random.default_rng(0))
    pretend_made(build, profile, FIGURES)
    write_run_records(runs, build, profile)
    write_snapshots(runs, build, profile)
    for r in runs[:2]:
        f = r.folder(build, profile) / "run.json"
        f.write_text(json.dumps(json.loads(f.read_text()) | dict(machines=MACHINES)))
        made = json.loads((r.folder(build, profile) / "made_with.json").read_text())
        adopted = dict(
            {"from": "1" * 40, "to": "2" * 40},
            new_digest=made["digest"],
            check=dict(summary="3 of 3 runs made again identical"),
        )
        (r.folder(build, profile) / "adopted.json").write_text(json.dumps([adopted]))
    for figure_id in FIGURES:
        registry.make_figure(figure_id, profile, build)


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    """`make report PROFILE=tiny` of a fake build, its results store empty: the page's path."""
    base = tmp_path_factory.mktemp("report")
    build, store = base / "build", base / "results"
    store.mkdir()
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PAPERLIB_RESULTS", str(store))
        mp.setenv("MPLBACKEND", "Agg")
        _fake_build(build, get_profile("tiny"))
    env = {k: v for k, v in os.environ.items() if not k.startswith("MAKE")} | {"PAPERLIB_RESULTS": str(store)}
    r = subprocess.run(
        ["make", "--no-print-directory", "report", "PROFILE=tiny", f"BUILD={build}",
         f"VENV={Path(sys.executable).parent.parent}"],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return build / "tiny" / "report" / "index.html"


def _text(html: str) -> str:
    return re.sub(r"\s+", " ", re.sub(r"<[^>]+>", "", html))


def test_the_page_opens_with_its_title_scale_and_verdicts(page):
    html = page.read_text()
    assert re.search(r"<title>Reproduction of 'State Representation for Efficient Task Adaptation in Reinforcement "
                     r"Learning'</title>", html.replace("&#39;", "'"))  # fmt: skip
    body = html.split("<body", 1)[1]
    text = _text(body)
    top = text.split("figure-4.2: Fine-tuning", 1)[0]  # before the first figure
    p = get_profile("tiny")
    assert "— tiny profile" in top and f"Scale: {scale(p)}" in top
    assert "49 of 51 runs done" in top  # figure-contrastive's two runs are not built
    assert "What holds and what does not" in top
    # one line a figure with a verdict, its words counted as its verdict file says them
    for figure_id in ("figure-4.2", "figure-4.3", "table-A.1", "figure-pretraining"):
        words = report.verdict_words((page.parents[1] / "figures" / f"{figure_id}_verdict.md").read_text())
        assert words and f"{figure_id}: {report.counted(words)} (of {sum(words.values())} claim" in top, figure_id
    assert "Not built for this profile yet: figure-contrastive" in top
    assert 'href="#figure-4.2"' in body and '<h2 id="figure-4.2">' in body  # the summary's links lead there


def test_table_3_1_is_a_table_and_the_figures_keep_their_images_and_claims(page):
    html = page.read_text()
    section = html.split('<h2 id="table-3.1">', 1)[1].split('<h2 id="figure-contrastive">', 1)[0]
    assert "<table" in section and "<p>|" not in section and "| method" not in section
    assert re.search(r"<td>[^<|]*q\(z\|s\)[^<]*</td>", section)  # the cell with a '|' in it, whole
    assert section.count("<tr") == 1 + 7  # a row a method
    drawn = ("figure-4.2", "figure-4.3", "figure-4.4", "figure-pretraining")  # figure-contrastive is not built
    assert html.count('src="data:image/png;base64,') == len(drawn)  # each figure's PNG embedded, with its alt text
    assert all(f'alt="{f} at tiny: {registry.FIGURES[f].title}"' in html for f in drawn)
    assert html.count("<em>The thesis:</em>") == sum(bool(registry.FIGURES[f].thesis) for f in
                                                     [*FIGURES, "figure-contrastive"])  # fmt: skip
    assert html.count("<td>optimality gap</td>") == 4 * len(registry.TWELVE_TASK_METHODS)  # figure 4.4's table
    table_a1 = html.split('<h2 id="table-A.1">', 1)[1].split('<h2 id="figure-pretraining">', 1)[0]
    assert "<table" in table_a1 and "<p>|" not in table_a1


def test_the_provenance_is_closed_and_its_text_names_only_its_columns(page):
    html = page.read_text()
    details = re.findall(r"<details[^>]*>", html)
    assert len(details) == 1 and " open" not in details[0]
    inside = html.split(details[0], 1)[1].split("</details>", 1)[0]
    assert "Provenance of every run" in inside.split("</summary>", 1)[0]
    header = re.findall(r"<th[^>]*>([^<]*)</th>", inside.split("<table", 1)[1])
    assert header[:2] == ["run", "state"] and "adopted" in header and "machine" in header, header
    described = re.findall(r"<b>([^<]+)</b>:", inside.split("<table", 1)[0])
    assert described == header, (described, header)  # every column described, and only those
    assert inside.count("<tr") == 1 + 51 and "then Intel(R) Xeon(R)" in inside


def test_the_page_says_plainly_what_it_means(page):
    text = _text(page.read_text().split("<body", 1)[1])
    for jargon in ("making", "current here", "published in", "replicates, not copies", "part from the first"):
        assert jargon not in text, jargon
    assert "can differ in the last digits" in text and "compared as replicates" in text


# --- in the browser ------------------------------------------------------------------------------------------------


@pytest.fixture
def browser(tmp_path):
    """Headless Debian Chromium, 1400 px wide, through /usr/bin/chromedriver; Selenium Manager is forbidden."""
    _require_browser()  # skipped, or failed where CI requires the browser, as the JupyterLab test is
    driver = start_chromium(tmp_path, (WIDTH, 1000), extra=("--hide-scrollbars",))
    try:
        yield driver
    finally:
        driver.quit()


# The rows of each table under the heading of id arguments[0], before the next heading.
TABLES_UNDER_JS = r"""
const hs = [...document.querySelectorAll('h2')], i = hs.findIndex(h => h.id === arguments[0]);
const [a, b] = [hs[i], hs[i + 1]];
return [...document.querySelectorAll('table')]
  .filter(t => (a.compareDocumentPosition(t) & Node.DOCUMENT_POSITION_FOLLOWING)
               && (!b || (b.compareDocumentPosition(t) & Node.DOCUMENT_POSITION_PRECEDING)))
  .map(t => t.rows.length);
"""

# Where each provenance header cell ends, against the box that shows the table (the output area scrolls what
# overflows it) and the window.
CLIPPED_JS = r"""
const table = document.querySelector('details.paperlib-provenance table');
let box = table.parentElement;
while (box && getComputedStyle(box).overflowX === 'visible') box = box.parentElement;
const shown = box ? box.getBoundingClientRect() : {left: 0, right: window.innerWidth};
const right = Math.min(shown.right, document.documentElement.clientWidth);
return {
  right: right,
  scroll: box ? [box.scrollWidth, box.clientWidth] : null,
  page: [document.documentElement.scrollWidth, document.documentElement.clientWidth],
  cells: [...table.querySelectorAll('th')].map(th => {
    const r = th.getBoundingClientRect();
    return [th.textContent, r.left, r.right, r.width];
  }),
};
"""


def test_in_the_browser_at_1400_px_every_provenance_column_is_in_sight(page, browser, tmp_path):
    from selenium.webdriver.common.by import By

    browser.get(page.as_uri())
    assert browser.title == report.title(get_profile("tiny"))  # the page names its profile
    body = browser.find_element(By.TAG_NAME, "body").text
    first = body.split("figure-4.2: Fine-tuning", 1)[0]
    assert "What holds and what does not" in first and "Scale: pretraining 1k" in first
    table = browser.find_element(By.CSS_SELECTOR, "details.paperlib-provenance table")
    assert not table.is_displayed(), "the provenance is closed until opened"
    assert "Provenance of every run" in body and "49 of 51 runs done" in body
    assert browser.execute_script(TABLES_UNDER_JS, "table-3.1") == [1 + 7], "table 3.1: an HTML table, a row a method"
    images = browser.execute_script("return [...document.images].map(i => [i.complete, i.naturalWidth, i.alt]);")
    assert len(images) == 4 and all(done and w > 0 and alt for done, w, alt in images), images

    browser.find_element(By.CSS_SELECTOR, "details.paperlib-provenance > summary").click()
    assert table.is_displayed()
    seen = browser.execute_script(CLIPPED_JS)
    clipped = [c for c in seen["cells"] if c[2] > seen["right"] + 0.5 or c[3] < 8]
    assert not clipped, f"provenance columns out of sight at {WIDTH} px: {clipped} (in sight up to {seen['right']})"
    assert seen["page"][0] <= seen["page"][1], f"the page scrolls sideways: {seen['page']}"
    if seen["scroll"]:
        assert seen["scroll"][0] <= seen["scroll"][1] + 1, f"the table's box scrolls sideways: {seen['scroll']}"

    height = browser.execute_script("return document.documentElement.scrollHeight")
    browser.set_window_size(WIDTH, min(height + 100, 16000))
    shot = tmp_path / "report.png"
    browser.save_screenshot(str(shot))
    print(f"\nreport: {page}, screenshot {shot} ({WIDTH} x {min(height + 100, 16000)})")
