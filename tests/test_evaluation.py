"""The 12-task evaluation: normalisation, table A.1 against the paper's data file, rliable aggregates."""

import dataclasses
import re
import tempfile
import time

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from fake_results import write_eval_tables

from paperlib.experiment.profiles import get_profile
from paperlib.reporting import evaluation, plots, registry, report
from paperlib.rl.envs import TASKS


def fake_finals(value_of):
    rows = [
        dict(task=t, method=m, seed=s, frame=1000, episode_return=value_of(t, m, s))
        for t in TASKS
        for m in registry.TWELVE_TASK_METHODS
        for s in (0, 1)
    ]
    return pd.DataFrame(rows)


def test_normalisation_divides_by_the_expert():
    finals = pd.DataFrame(
        [
            dict(task="walker_run", method="same", seed=0, episode_return=398.0),
            dict(task="jaco_reach_top_right", method="same", seed=0, episode_return=22.3),
        ]
    )
    norm = evaluation.normalised_finals(finals)
    assert norm["normalised"].tolist() == pytest.approx([398 / 796, 22.3 / 223])
    assert norm["domain"].tolist() == ["walker", "jaco"]


def test_table_a1_rows_carry_the_paper_values_of_the_data_file():
    paper = evaluation.paper_table()
    finals = fake_finals(lambda t, m, s: {"same": 500.0, "urlb_diayn": 400.0, "ddpg": 100.0}[m] + 10 * s)
    t = evaluation.table_a1(finals, registry.TWELVE_TASK_METHODS, paper)
    assert len(t) == 12 and set(t["task"]) == set(TASKS)
    for _, row in t.iterrows():
        p = paper[paper["task"] == row["task"]].iloc[0]
        assert row["expert"] == p["expert"]
        assert row["paper_same"] == f"{p['same_mean']:.0f}±{p['same_se']:.0f}"
        assert row["paper_urlb_diayn"] == f"{p['urlb_diayn_mean']:.0f}±{p['urlb_diayn_se']:.0f}"
        assert row["ours_same_mean"] == 505.0 and row["ours_same_se"] == pytest.approx(5.0)  # (500, 510)
        assert row["ours_same_seeds"] == 2
    w = evaluation.wins(t, paper)
    assert w["ours"] == 12 and w["ours_clear"] == 12 and w["tasks"] == 12  # 505 ± 5 against 405 ± 5
    # counted from the data file: same > urlb_diayn on all 12, same > other best on 9 of 12
    assert w["paper"] == 12 and w["paper_vs_other_best"] == 9


def test_a_higher_mean_within_the_noise_is_not_counted_as_a_clear_win():
    paper = evaluation.paper_table()
    # same above urlb_diayn on walker's tasks by 10 (0.35 combined s.e.), elsewhere by 100 (3.5 s.e.)
    finals = fake_finals(
        lambda t, m, s: {"same": 100.0 if t.startswith("walker") else 190.0, "urlb_diayn": 90.0}.get(m, 0.0) + 40 * s
    )
    w = evaluation.wins(evaluation.table_a1(finals, registry.TWELVE_TASK_METHODS, paper), paper)
    assert (w["ours"], w["ours_clear"]) == (12, 8)
    assert "above urlb_diayn's on 12 of 12 tasks in this run, by more than 2 combined standard errors on 8;" in (
        evaluation.verdict(w)
    )


def test_rliable_aggregates_and_profile():
    from scipy import stats

    b = np.linspace(0, 1.2, 36).reshape(3, 12) ** 3  # skewed, some above the expert: each metric its own value
    scores = {"a": np.full((3, 12), 0.5), "b": b}
    agg = evaluation.aggregates(scores, reps=20)
    a = agg[agg["method"] == "a"].set_index("metric")["value"]
    assert a["IQM"] == pytest.approx(0.5) and a["mean"] == pytest.approx(0.5)
    assert a["optimality gap"] == pytest.approx(0.5)
    got = agg[agg["method"] == "b"].set_index("metric")["value"]
    assert got["IQM"] == pytest.approx(stats.trim_mean(b.ravel(), 0.25)) and got["IQM"] != pytest.approx(b.mean())
    assert got["mean"] == pytest.approx(b.mean())
    assert got["optimality gap"] == pytest.approx(np.mean(1 - np.minimum(b, 1)))  # gap to the expert, capped
    # the intervals: around each value, collapsed where every score is alike, and drawn from a seeded bootstrap
    assert ((agg["ci_low"] <= agg["value"] + 1e-12) & (agg["value"] <= agg["ci_high"] + 1e-12)).all()
    a_ci = agg[agg["method"] == "a"]
    assert a_ci["ci_low"].to_numpy() == pytest.approx([0.5] * 3) and a_ci["ci_high"].to_numpy() == pytest.approx(
        [0.5] * 3
    )
    b_ci = agg[agg["method"] == "b"]
    assert (b_ci["ci_low"] < b_ci["ci_high"]).all()
    assert evaluation.aggregates(scores, reps=20).equals(agg)
    prof, _ = evaluation.performance_profile(scores, np.array([0.25, 0.75]), reps=20)
    assert prof["a"].tolist() == [1.0, 0.0]
    assert prof["b"].tolist() == pytest.approx([(b > 0.25).mean(), (b > 0.75).mean()])


@pytest.mark.parametrize("runs", [2, 5])
def test_the_bootstrap_intervals_are_as_much_narrower_than_the_standard_error_as_the_verdict_says(runs):
    # rliable's stratified bootstrap of a mean over tasks, against the usual standard error of that mean
    rng = np.random.default_rng(0)
    scores = rng.normal(0.5, 0.1, (runs, 12)) * rng.uniform(0.5, 2.0, 12)  # each task its own spread
    mean = evaluation.aggregates({"m": scores}, reps=5000).set_index("metric").loc["mean"]
    se = np.sqrt((scores.var(axis=0, ddof=1) / runs).sum()) / 12
    width = (mean["ci_high"] - mean["ci_low"]) / (2 * 1.959964 * se)
    assert width == pytest.approx(1 - evaluation.bootstrap_narrowing(runs), rel=0.03)
    assert f"(the mean's by {evaluation.bootstrap_narrowing(runs):.0%})" in evaluation.bootstrap_caveat(runs)
    assert round(evaluation.bootstrap_narrowing(2), 2) == 0.29 and round(evaluation.bootstrap_narrowing(5), 2) == 0.11


def test_figure_4_4_and_table_a1_from_eval_tables(tmp_path, monkeypatch):
    profile = get_profile("tiny")
    rng = np.random.default_rng(0)
    write_eval_tables(registry.get_figure_runs("table-A.1", profile), tmp_path, profile, rng)
    table = registry.make_figure("table-A.1", profile, tmp_path)
    md = next(p for p in table if p.suffix == ".md").read_text()
    scale = "pretraining 1k · fine-tuning 1k · width 32 · batch 32 · 1 seed (thesis: 2M · 100k · 1024 · 1024 · 3)"
    assert scale in md and "above urlb_diayn's on" in md and md.count("\n|") == 2 + 12  # header, rule, 12 rows
    full = pd.read_csv(next(p for p in table if p.name.endswith("_full.csv"))).set_index("task")
    assert full.loc["walker_run", ["paper_same_mean", "paper_same_se", "paper_urlb_diayn_mean"]].tolist() == [
        537,
        22,
        242,
    ]
    assert "paper_same_mean" not in md  # the numbers are in the full CSV, the table shows mean±s.e.
    # one task's part: its runs are the 12-task table's on that task, its row that table's row
    task = "jaco_reach_top_left"
    assert registry.get_figure_runs(f"table-A.1-{task}", profile) == [
        r for r in registry.get_figure_runs("table-A.1", profile) if r.task == task
    ]
    part = registry.make_figure(f"table-A.1-{task}", profile, tmp_path)
    part_full = pd.read_csv(next(p for p in part if p.name.endswith("_full.csv"))).set_index("task")
    pd.testing.assert_frame_equal(part_full, full.loc[[task]])
    part_md = next(p for p in part if p.suffix == ".md" and "verdict" not in p.name).read_text()
    assert f"its {task} row" in part_md and part_md.count("\n|") == 2 + 1 and "of 1 task in this run" in part_md
    claims = next(p for p in part if p.name.endswith("_verdict.md")).read_text()
    assert (
        f"- {task}, same mean:" in claims
        and "Over 1 task:" in claims
        and "One task's count (above or not) cannot settle" in claims
    )
    assert "tasks of a domain" not in claims and "on all 1" not in claims, claims
    assert "(here p is at least 0.5: it cannot)" in claims, "one seed a side: one reversal pair, p at least 1/2"
    assert "walker" not in claims and "all tasks" not in claims and "jaco, " not in claims, claims
    # one domain's part: its 4 tasks' rows, judged as a domain (its sign test and aggregates), no other domain's
    assert registry.get_figure(f"table-A.1-{task}").part_of == "table-A.1-jaco"
    domain = registry.make_figure("table-A.1-jaco", profile, tmp_path)
    domain_full = pd.read_csv(next(p for p in domain if p.name.endswith("_full.csv"))).set_index("task")
    pd.testing.assert_frame_equal(domain_full, full[full.index.str.startswith("jaco_")])
    domain_md = next(p for p in domain if p.suffix == ".md" and "verdict" not in p.name).read_text()
    assert "its jaco rows" in domain_md and domain_md.count("\n|") == 2 + 4, domain_md
    claims = next(p for p in domain if p.name.endswith("_verdict.md")).read_text()
    assert "Over 4 tasks:" in claims and "- jaco's 4 tasks, same mean:" in claims, claims
    assert "- jaco's 4 tasks: the thesis has same above urlb_diayn on all 4" in claims, claims
    assert "walker" not in claims and "all tasks" not in claims and "quadruped" not in claims, claims
    fig = registry.make_figure("figure-4.4", profile, tmp_path)
    png = next(p for p in fig if p.suffix == ".png")
    assert png.stat().st_size > 20_000
    # a long caption (an assembled one's) is wrapped: the image keeps the figure's width, 15 inches at 150 dpi
    data = registry.figure_inputs("figure-4.4", profile, tmp_path)
    (tmp_path / "long").mkdir()
    long = plots.figure_4_4(
        dataclasses.replace(data, description=data.description + "; a note" * 80), tmp_path / "long"
    )
    assert plt.imread(next(p for p in long if p.suffix == ".png")).shape[1] <= 15 * 150
    # each run's normalised final: the same in figure 4.4, the table and the task's part
    norm = pd.read_csv(next(p for p in fig if p.name.endswith("_normalised.csv")))
    pd.testing.assert_frame_equal(pd.read_csv(next(p for p in table if p.name.endswith("_normalised.csv"))), norm)
    part_norm = pd.read_csv(next(p for p in part if p.name.endswith("_normalised.csv")))
    pd.testing.assert_frame_equal(part_norm, norm[norm["task"] == task].reset_index(drop=True))
    agg = pd.read_csv(next(p for p in fig if p.name.endswith("_aggregates.csv")))
    assert set(agg["metric"]) == {"IQM", "mean", "optimality gap"}
    assert set(agg["domain"]) == {"all", "walker", "quadruped", "jaco"}  # over all tasks and per domain

    # the report page shows a part only while its whole is not built; table 3.1, not built, is drawn beside
    # the page, and nothing is left in the temporary folder
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    figures = report.shown(profile, tmp_path)
    shown = [fig.id for fig, _ in figures]
    assert not list((tmp_path / "tmp").iterdir())
    drawn = {f.parent for fig, files in figures if fig.id == "table-3.1" for f in files}
    assert drawn == {tmp_path / profile.name / "report" / "table-3.1"}, drawn
    assert "table-A.1" in shown and not any(f.startswith("table-A.1-") for f in shown), shown
    for f in registry.get_figure("table-A.1").files(tmp_path, profile):
        f.unlink()
    shown = [fig.id for fig, _ in report.shown(profile, tmp_path)]
    assert "table-A.1-jaco" in shown and sum(f.startswith("table-A.1-") for f in shown) == 1, shown  # not its task
    for f in registry.get_figure("table-A.1-jaco").files(tmp_path, profile):
        f.unlink()
    shown = [fig.id for fig, _ in report.shown(profile, tmp_path)]
    assert f"table-A.1-{task}" in shown and sum(f.startswith("table-A.1-") for f in shown) == 1, shown

    # a run still going: its eval table stops short of its frames, and no figure passes it for finished
    run = registry.get_figure_runs("table-A.1", profile)[5]
    table = pd.read_csv(run.eval_table(tmp_path, profile))
    table[table["frame"] == 0].to_csv(run.eval_table(tmp_path, profile), index=False)
    with pytest.raises(ValueError, match=rf"unfinished runs: {re.escape(run.name)} at frame 0; .*make status"):
        registry.make_figure("figure-4.4", profile, tmp_path)


def test_a_figure_drawn_again_is_the_same_file_byte_for_byte(tmp_path):
    files = []
    for again in ("first", "second"):
        if files:
            time.sleep(1.1)  # a PDF's creation date counts seconds
        (tmp_path / again).mkdir()
        fig, ax = plt.subplots()
        ax.plot([0, 1], [1, 0])
        files.append(plots._save(fig, tmp_path / again, "figure-x"))
    for first, second in zip(*files):
        assert first.read_bytes() == second.read_bytes(), first.name


def test_one_seed_has_no_standard_error_and_weighs_no_claim():
    from paperlib.reporting import plots

    # one seed against two: an s.e. of the two-seed side alone would make +95 look like +19 s.e.
    assert np.isnan(evaluation.combined_z(500.0, float("nan"), 405.0, 5.0))
    curves = pd.DataFrame(
        [dict(task="walker_run", method="same", seed=0, frame=100, episode_return=500.0)]
        + [
            dict(task="walker_run", method="urlb_diayn", seed=s, frame=100, episode_return=400.0 + 10 * s)
            for s in (0, 1)
        ]
    )
    assert np.isnan(plots.final_stats(curves).loc["same", "se"])
    text = plots.verdict_4_2(curves, get_profile("small"))
    assert "same 500 (one seed);" in text and "(n=1)" not in text, text
    assert "- same > urlb_diayn: **cannot tell**" in text, text
    t = evaluation.table_a1(fake_finals(lambda t, m, s: 100.0).query("seed == 0"), ["same"], evaluation.paper_table())
    assert (t["ours_same"] == "100").all()


def test_figure_4_2_verdict_weighs_each_claim_of_the_thesis():
    from paperlib.reporting import plots

    returns = {"same": (500, 510), "simple": (300, 700), "urlb_diayn": (200, 210), "ddpg": (250, 262)}
    curves = pd.DataFrame(
        [
            dict(task="walker_run", method=m, seed=s, frame=f, episode_return=v if f else 0.0)
            for m, vs in returns.items()
            for s, v in enumerate(vs)
            for f in (0, 100)
        ]
    )
    text = plots.verdict_4_2(curves, get_profile("small"))
    assert text.index("same 505 ± 5") < text.index("simple 500 ± 200") < text.index("ddpg 256 ± 6")
    assert "- same > urlb_diayn: **agrees**" in text  # 300 apart, s.e. about 7
    assert "- simple > urlb_diayn: **cannot tell**" in text  # s.e. 200
    assert "- ddpg > urlb_diayn: **agrees**" in text
    assert "- same > scratch_ctrl: not run" in text
    assert "urlb_diayn is below DDPG from scratch" in text
    assert "Scale: pretraining 50k · fine-tuning 10k · width 256 · batch 256 · 2 seeds (thesis: 2M · 100k" in text
    # an order of the thesis that the data reverses is called so, with its size; a gap within 2 s.e. says its lean
    for ddpg, says in (
        ((100, 110), "- ddpg > urlb_diayn: **opposite** (the other way, by 14.1 s.e.)"),
        ((150, 200), "- ddpg > urlb_diayn: **cannot tell** (within 2 s.e., leaning the other way)"),
    ):
        finals = [
            dict(task="walker_run", method=m, seed=s, frame=100, episode_return=v)
            for m, vs in dict(returns, ddpg=ddpg).items()
            for s, v in enumerate(vs)
        ]
        other = plots.verdict_4_2(pd.DataFrame(finals), get_profile("small"))
        assert says in other, other
    # five claims run, 2 seeds a side: chance alone gives a word to 2 x 9.2% of them (t), 2 x 14.8% (Welch)
    assert "chance alone would put about 0.9 of these 5 comparisons past that line (Student's t; up to 1.5" in text


QUADRUPED = ("quadruped_jump", "quadruped_run", "quadruped_stand", "quadruped_walk")
WALKER = ("walker_flip", "walker_run", "walker_stand", "walker_walk")


@pytest.mark.parametrize(
    "reversed_tasks, level_tasks, words",
    [
        (  # same ahead everywhere: the 12-task count and every mean agree; 4 of 4 tasks is chance 1 in 16
            (),
            (),
            [
                "- 12 tasks: the thesis has same above urlb_diayn on all 12 (by more than 2 s.e. on 10): **agrees**",
                "- all tasks: same's expert-normalised mean above urlb_diayn's (the thesis: 0.76 against 0.42): **agrees**",
                "; with no true difference on any task, chance alone would put about 2.2 of these 12 above or below "
                "(up to 3.5 by Welch's bound).",
                "- walker: the thesis has same above urlb_diayn on all 4 (by more than 2 s.e. on 4): **cannot tell**, "
                "leaning the thesis's way; no count of 4 tasks can agree (here above on 4 of 4: p = 0.062 for that many or more",
                "- walker: same's expert-normalised mean above urlb_diayn's (the thesis: 0.85 against 0.58): **agrees**",
            ],
        ),
        (  # one task far the other way is no disagreement: 11 of 12 is still ahead beyond chance
            ("quadruped_run",),
            (),
            [
                "- 12 tasks: the thesis has same above urlb_diayn on all 12 (by more than 2 s.e. on 10): **agrees**",
                "- quadruped_run: -",
                "- quadruped: the thesis has same above urlb_diayn on all 4 (by more than 2 s.e. on 2): **cannot tell**",
            ],
        ),
        (  # a whole domain the other way: its mean disagrees; the 12-task count (8 of 12) cannot tell
            QUADRUPED,
            (),
            [
                "- quadruped: same's expert-normalised mean above urlb_diayn's (the thesis: 0.78 against 0.59): "
                "**opposite**",
                "- 12 tasks: the thesis has same above urlb_diayn on all 12 (by more than 2 s.e. on 10): **cannot tell**",
                # the whole domain reversed, short of p < 0.05 (0 of 4 is 1 in 16): not a bare 'cannot tell'
                "- quadruped: the thesis has same above urlb_diayn on all 4 (by more than 2 s.e. on 2): **cannot tell**, "
                "leaning the other way; no count of 4 tasks can agree (here above on 0 of 4",
                "- walker: same's expert-normalised mean above urlb_diayn's (the thesis: 0.85 against 0.58): **agrees**",
            ],
        ),
        (  # level everywhere in a domain: nothing to tell there
            (),
            WALKER,
            [
                "- walker: the thesis has same above urlb_diayn on all 4 (by more than 2 s.e. on 4): **cannot tell**",
                "- walker: same's expert-normalised mean above urlb_diayn's (the thesis: 0.85 against 0.58): "
                "**cannot tell**",
            ],
        ),
    ],
)
def test_twelve_task_verdict_weighs_each_claim_of_the_thesis(reversed_tasks, level_tasks, words):
    paper = evaluation.paper_table()
    expert = paper.set_index("task")["expert"]

    def value(t, m, s):  # same at 0.8 of the expert, urlb_diayn at 0.3 (0.3 and 0.8 on a reversed task)
        share = {"same": 0.8, "urlb_diayn": 0.3, "ddpg": 0.2}[m]
        if t in reversed_tasks and m != "ddpg":
            share = 1.1 - share
        if t in level_tasks and m == "same":
            share = 0.3
        return expert[t] * (share + {"same": 0.01, "urlb_diayn": 0.02, "ddpg": 0.0}[m] * s)  # pairs unalike

    finals = fake_finals(value)
    table = evaluation.table_a1(finals, list(registry.TWELVE_TASK_METHODS), paper)
    norm = evaluation.normalised_finals(finals, paper)
    agg = evaluation.aggregates_by_domain(norm, list(registry.TWELVE_TASK_METHODS), 200)
    text = evaluation.verdict_12_tasks(table, norm, agg, paper, "scale")
    for w in words:
        assert w in text, (w, text)
    assert "with 2 runs a task " + evaluation.bootstrap_caveat(2) in text  # the aggregates' intervals, too narrow


def test_chance_gaps_of_few_seeds_and_the_sign_flip_test():
    from scipy import stats

    # a 2 s.e. gap at 2 seeds a side: Student's t with 2 dof where the two vary alike, Welch's bound (1 dof) at most
    assert evaluation.chance_beyond(2.0, 2, 2) == pytest.approx((stats.t.sf(2, 2), stats.t.sf(2, 1)))
    assert 0.09 < evaluation.chance_beyond(-2.0, 2, 2)[0] < 0.1 and np.isnan(evaluation.chance_beyond(2.0, 1, 2)[0])
    # how many of several comparisons chance puts past 2 s.e. either way: one-seed sides have no s.e. and no count
    n, by_t, by_welch = evaluation.expected_beyond([(2, 2), (1, 3), (3, 2)])
    assert n == 2 and by_t == pytest.approx(2 * (stats.t.sf(2, 2) + stats.t.sf(2, 3)))
    assert by_welch == pytest.approx(4 * stats.t.sf(2, 1))
    # a gap next to the 2 s.e. line is printed to two decimals, truncated: it never reads as on the line
    assert [evaluation.in_se(z) for z in (1.96, -2.04, 1.999, 2.6)] == [
        "+1.96 s.e.",
        "-2.04 s.e.",
        "+1.99 s.e.",
        "+2.6 s.e.",
    ]
    # the sign-flip test, exactly: 3 tasks, one pair each, all ahead: 1 pattern of 8 is that far
    pairs = pd.DataFrame(dict(domain="x", task=["a", "b", "c"], seed=0, d=[1.0, 2.0, 3.0]))
    assert evaluation.sign_flip_p(pairs, "mean") == (1 / 8, 1.0)
    assert evaluation.sign_flip_p(pairs, "wins") == (1 / 8, 1.0)
    assert evaluation.sign_flip_p(pairs.assign(d=[1.0, -2.0, 3.0]), "mean") == (3 / 8, 6 / 8)  # sums 6, 4, 2 of 8
    # its level and its power, on 12 tasks x 2 seeds of differences with unlike spreads per task
    rng = np.random.default_rng(1)
    scale = np.repeat(rng.uniform(0.1, 3.0, 12), 2)
    frame = pd.DataFrame(dict(domain="x", task=np.repeat(np.arange(12), 2), seed=np.tile([0, 1], 12)))

    def told(shift: float) -> float:
        return np.mean(
            [
                evaluation.sign_flip_p(frame.assign(d=scale * (rng.standard_normal(24) + shift)), "mean", draws=2000)[0]
                < 0.05
                for _ in range(200)
            ]
        )

    assert told(0.0) < 0.09 and told(1.0) > 0.8
    # pairs from one seed's snapshot: a seed only one method has is no pair
    norm = pd.DataFrame(
        dict(domain="x", task="a", method=["same", "same", "urlb_diayn"], seed=[0, 1, 0], normalised=[0.5, 0.6, 0.2])
    )
    assert evaluation.paired_differences(norm, "same", "urlb_diayn")[["seed", "d"]].values.tolist() == [[0, 0.3]]


def test_pretraining_length_verdict_labels_each_comparison_and_counts_what_chance_would_label():
    from paperlib.reporting import plots

    def runs(method, snap, values):
        return [
            dict(task="walker_run", method=method, snapshot_frame=snap, seed=s, frame=100_000, episode_return=v)
            for s, v in enumerate(values)
        ]

    curves = pd.DataFrame(
        runs("ddpg", 0, [140.0, 160.0])
        + runs("same", 100_000, [190.0, 210.0])  # 200 ± 10
        + runs("same", 300_000, [390.0, 410.0])  # 400 ± 10: grows, far past 2 s.e.
        + runs("urlb_diayn", 100_000, [150.0, 250.0])  # 200 ± 50
        + runs("urlb_diayn", 300_000, [160.0, 260.0])  # 210 ± 50: within 2 s.e.
    )
    text = plots.verdict_pretraining(curves, get_profile("medium"))
    assert "- same, 100,000 pretraining frames: 200 ± 10 (n=2)" in text, text
    assert "- same, 100,000 → 300,000 pretraining frames: +200 (+14.1 s.e.): **grows**" in text, text
    assert "- urlb_diayn, 100,000 → 300,000 pretraining frames: +10 (+0.1 s.e.): **cannot tell**" in text, text
    assert "- same from 300,000 pretraining frames against DDPG from scratch: +250 (+17.7 s.e.): **ahead**" in text
    assert "- urlb_diayn from 100,000 pretraining frames against DDPG from scratch: +50 (+1.0 s.e.): **cannot" in text
    # six comparisons of 2 seeds against 2: 2 x 9.2% each (t, 2 dof), up to 2 x 14.8% (t, 1 dof)
    assert "chance alone would put about 1.1 of these 6 comparisons past that line (Student's t; up to 1.8" in text
    assert "2 seeds (thesis: 2M · 100k · 1024 · 1024 · 3)" in text

    # one seed a side: no s.e., no label, nothing for chance to count; a gap that rounds to nothing is +0
    one = curves[curves["seed"] == 0].copy()
    one.loc[one["method"] == "urlb_diayn", "episode_return"] = [150.2, 149.9]
    text = plots.verdict_pretraining(one, get_profile("medium"))
    assert "- same, 100,000 pretraining frames: 190 (one seed)\n" in text, text
    assert "pretraining frames: +0: cannot tell (no s.e. to weigh it by)" in text and "-0" not in text, text
    assert "chance alone would put" not in text
    assert "Since 2 seeds" not in plots.verdict_pretraining(curves, get_profile("medium"))  # two seeds: nothing since

    # three more seeds: urlb_diayn's 300k runs climb, so it grows past 2 s.e. and moves ahead of DDPG
    more = pd.DataFrame(
        runs("ddpg", 0, [140.0, 160.0, 150.0, 150.0, 150.0])
        + runs("same", 100_000, [190.0, 210.0, 200.0, 200.0, 200.0])
        + runs("same", 300_000, [390.0, 410.0, 400.0, 400.0, 400.0])
        + runs("urlb_diayn", 100_000, [150.0, 250.0, 120.0, 280.0, 200.0])  # 200 ± 29: still level with DDPG
        + runs("urlb_diayn", 300_000, [190.0, 290.0, 420.0, 420.0, 420.0])  # 348 ± 47
    )
    since = next(
        line for line in plots.verdict_pretraining(more, get_profile("medium")).splitlines() if "Since" in line
    )
    assert since.startswith("**Since 2 seeds** (seeds 0, 1 against all 5): 2 of 6 comparisons changed their word: ")
    assert "urlb_diayn, 100,000 → 300,000 pretraining frames: cannot tell → grows" in since, since
    assert "urlb_diayn from 300,000 pretraining frames against DDPG from scratch: cannot tell → ahead" in since, since


def test_the_twelve_task_verdict_says_which_words_the_added_seeds_changed():
    paper = evaluation.paper_table()
    rng = np.random.default_rng(0)
    rows = []
    for t in paper["task"]:
        for s in range(5):
            # walker_run: level over seeds 0-1 (one seed reversed), clearly above over all five
            gap = (-0.05 if s == 1 else 0.3) if t == "walker_run" else 0.0
            for m, v in (("same", 0.5 + gap), ("urlb_diayn", 0.5)):
                rows.append(dict(task=t, method=m, seed=s, episode_return=(v + rng.normal(0, 0.01)) * 100))
    norm = evaluation.normalised_finals(pd.DataFrame(rows), paper)
    lines = evaluation.words_since_fewer_seeds(norm, paper, "same", "urlb_diayn")
    assert lines and "**Since 2 seeds** (seeds 0, 1 against all 5)" in lines[-1]
    assert "walker_run: level → above" in lines[-1], lines[-1]
    assert evaluation.words_since_fewer_seeds(norm[norm["seed"] < 2], paper, "same", "urlb_diayn") == []
    one = evaluation.words_since_fewer_seeds(norm[norm["task"] == "walker_walk"], paper, "same", "urlb_diayn")
    assert one[-1].endswith("no task's word changed (1 task)."), one  # a part of the table: one task


def test_figure_4_2_verdict_says_which_claims_the_added_seeds_changed():
    from paperlib.reporting import plots

    # same > urlb_diayn: seeds 0-1 straddle (cannot tell), all five clearly apart (agrees); ddpg > urlb_diayn
    # agrees at both counts; the claims of methods not run are left out
    returns = {
        "same": (300, 150, 310, 305, 300),
        "urlb_diayn": (200, 205, 198, 202, 201),
        "ddpg": (250, 252, 251, 249, 250),
    }
    curves = pd.DataFrame(
        [
            dict(task="walker_run", method=m, seed=s, frame=100, episode_return=float(v))
            for m, vs in returns.items()
            for s, v in enumerate(vs)
        ]
    )
    text = plots.verdict_4_2(curves, get_profile("small"))
    since = next(line for line in text.splitlines() if line.startswith("**Since 2 seeds**"))
    assert since.startswith("**Since 2 seeds** (seeds 0, 1 against all 5): 1 of 3 claims changed its word"), since
    assert "same > urlb_diayn: cannot tell → agrees" in since and "ddpg > urlb_diayn" not in since, since
    assert "Since 2 seeds" not in plots.verdict_4_2(curves[curves["seed"] < 2], get_profile("small"))


def test_figure_4_3_states_its_scale_beside_the_thesiss_2m_frames():
    """Figure 4.3's thesis fine-tunes for 2M frames, not Table A.1's 100k: its scale says so, with ours as drawn."""
    from paperlib.reporting import plots, registry

    curves = pd.DataFrame(
        [
            dict(task="walker_run", method=m, seed=s, frame=f, episode_return=100.0 * s + f)
            for m in ("same", "scratch_ctrl")
            for s in (0, 1)
            for f in (0, 20_000)
        ]
    )
    text = plots.verdict_4_3(curves, get_profile("small"))
    assert "fine-tuning 20k" in text and "(thesis: 2M · 2M · 1024 · 1024 · 3)" in text, text
    assert "1.0% of the thesis's length" in text
    small, fig_4_3, fig_4_2 = get_profile("small"), registry.get_figure("figure-4.3"), registry.get_figure("figure-4.2")
    assert registry.describe(small, fig_4_3.runs(small), fig_4_3.thesis_finetune_frames).endswith(
        "2M · 2M · 1024 · 1024 · 3)"
    )
    assert registry.describe(small, fig_4_2.runs(small)).endswith("(thesis: 2M · 100k · 1024 · 1024 · 3)")


def test_the_contrastive_verdict_weighs_each_zero_shot_policy_against_a_random_one_and_same_task_by_task():
    """The thesis never evaluates zero-shot adaptation: the verdict says above, level or below for each
    objective against the random policy and against `same` fine-tuned, and says there is no thesis number."""

    def rows(method, task, returns):
        return [dict(task=task, method=method, seed=s, episode_return=r) for s, r in enumerate(returns)]

    # rows come by run (nce's, then fb's), each run's random policy beside its zero-shot one, tasks in any order
    data = pd.DataFrame(
        rows("zero-shot nce", "walker_run", [20.0, 30.0])  # 25 ± 5, level with the random policy
        + rows("random policy", "walker_run", [25.0, 35.0])
        + rows("zero-shot nce", "walker_stand", [500.0, 510.0])  # 505 ± 5, far above it
        + rows("random policy", "walker_stand", [100.0, 110.0])
        + rows("zero-shot fb", "walker_run", [40.0, 40.0])
        + rows("zero-shot fb", "walker_stand", [90.0, 90.0])
        + rows("same, fine-tuned 100000 frames", "walker_stand", [800.0, 820.0])
        + rows("same, fine-tuned 100000 frames", "walker_run", [300.0, 320.0])
    )
    text = plots.verdict_contrastive(data, get_profile("medium"))
    # the runs' order of objectives, then the two baselines; the tasks in the thesis's order (stand before run)
    header = "| task | zero-shot nce | zero-shot fb | random policy | same, fine-tuned 100000 frames |"
    stand = "| walker_stand | 505 ± 5 (n=2) | 90 ± 0 (n=2) | 105 ± 5 (n=2) | 810 ± 10 (n=2) |"
    run = "| walker_run | 25 ± 5 (n=2) | 40 ± 0 (n=2) | 30 ± 5 (n=2) | 310 ± 10 (n=2) |"
    assert header in text and stand in text and run in text, text
    assert text.index(header) < text.index(stand) < text.index(run), text
    assert text.index("- zero-shot nce against random policy") < text.index("- zero-shot fb against random policy")
    assert (
        "- zero-shot nce against random policy: above on 1, level on 1, below on 0 of 2 tasks (walker_stand +400 "
        "(+56.6 s.e.): above; walker_run -5 (-0.7 s.e.): level)." in text
    ), text
    assert "- zero-shot nce against same, fine-tuned 100000 frames: above on 0, level on 0, below on 2 of 2" in text
    assert "does not evaluate it" in text and "Scale:" in text
