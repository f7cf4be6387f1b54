"""`make reproducibility`: re-made eval curves against published ones, bit for bit, run by run."""

import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from fake_results import pretend_made
from repo_copy import copy_of_the_repository, make_in

from paperlib.experiment.profiles import get_profile
from paperlib.pipeline.outputs import read_exactly, write_table
from paperlib.reporting import reproducibility
from paperlib.reporting.reproducibility import compare_curves


def committed(repo, *paths):
    """`repo` made a git repository whose one commit holds `paths`."""
    for args in (["init", "-q"], ["add", *paths], ["-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "c"]):
        subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True)


def curves(methods=("ddpg", "same"), seeds=(0, 1), frames=(0, 1000, 2000), seed=0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    rows = [
        dict(phase="finetune", task="walker_run", method=m, seed=s, profile="small", frame=f,
             episode_return=rng.normal(300, 100), return_std=rng.normal(20, 5), episodes=10, wall_s=rng.random())
        for m in methods for s in seeds for f in frames
    ]  # fmt: skip
    return pd.DataFrame(rows)


def states(comparison: pd.DataFrame) -> dict:
    return {(r.method, r.seed): r.state for r in comparison.itertuples()}


def test_identical_curves_are_identical_whatever_their_wall_times_and_written_through_csv(tmp_path):
    published = curves()
    rebuilt = curves().assign(wall_s=lambda d: d["wall_s"] + 5, snapshot_frame=300_000)  # a column added since
    for name, t in (("published", published), ("rebuilt", rebuilt)):
        write_table(t, tmp_path / f"{name}.csv")
    # pandas' default float parser reads about one value in six one unit in the last place off: the same
    # doubles read that way from two files written differently would not compare equal
    assert (pd.read_csv(tmp_path / "published.csv")["episode_return"] != published["episode_return"]).any()
    comparison = compare_curves(read_exactly(tmp_path / "published.csv"), read_exactly(tmp_path / "rebuilt.csv"))
    assert set(states(comparison).values()) == {"identical"} and len(comparison) == 4
    assert (comparison["frames_compared"] == 3).all() and (comparison["final_frame"] == 2000).all()


def test_a_table_that_cannot_be_compared_is_refused_and_a_missing_key_is_still_a_run():
    published = curves()
    with pytest.raises(ValueError, match=r"the published curves have 2 rows that repeat a run's eval frame, e\.g\. "
                       r"task=walker_run, method=ddpg, seed=0, frame=0"):  # fmt: skip
        compare_curves(pd.concat([published.iloc[:1], published]), curves())
    with pytest.raises(ValueError, match="the re-made curves have no column episode_return"):
        compare_curves(published, curves().drop(columns="episode_return"))
    # a column one table lacks is left out, and the report says so
    c = compare_curves(published, curves().drop(columns="return_std"))
    text = reproducibility.report(
        "figure-4.2",
        get_profile("small"),
        "abc",
        "abc",
        c,
        dict(published="?", rebuilt="?"),
        dict(published="?", rebuilt="?"),
    )
    assert "Compared at each eval frame: episode_return, episodes; not return_std, which one table lacks" in text
    # a run whose snapshot frame is unknown on both sides is compared, not dropped
    unknown = curves().assign(snapshot_frame=float("nan"))
    rebuilt = unknown.copy()
    rebuilt.loc[0, "episode_return"] += 1
    assert set(states(compare_curves(unknown, rebuilt)).values()) == {"identical", "differs"}


def test_the_first_differing_frame_and_column_of_each_run():
    published = curves(methods=("ddpg", "same", "urlb_diayn", "simple"))
    rebuilt = published.copy()
    at = lambda m, s, f: (rebuilt["method"] == m) & (rebuilt["seed"] == s) & (rebuilt["frame"] >= f)  # noqa: E731
    rebuilt.loc[at("urlb_diayn", 0, 0), "episode_return"] += 1.0  # differs from its first evaluation
    rebuilt.loc[at("ddpg", 1, 1000), "return_std"] += np.finfo(float).eps * 64  # a few last bits: rounding
    rebuilt.loc[at("simple", 0, 0), "episode_return"] *= 1 + 4 * np.finfo(float).eps  # rounding, then
    rebuilt.loc[at("simple", 0, 2000), "episode_return"] *= 1 + 1e-11  # a difference past rounding
    rebuilt = rebuilt[~(at("same", 1, 2000))]  # its last evaluation missing
    rebuilt = rebuilt[~((rebuilt["method"] == "same") & (rebuilt["seed"] == 0))]  # the run missing
    c = compare_curves(published, rebuilt).set_index(["method", "seed"])
    assert c.loc[("ddpg", 0), "state"] == "identical"
    r = c.loc[("urlb_diayn", 0)]
    assert (r["state"], r["first_frame"], r["column"], r["max_return_difference"]) == (
        "differs",
        0,
        "episode_return",
        1.0,
    )
    assert r["rebuilt_value"] - r["published_value"] == 1.0 and r["rebuilt_final"] - r["published_final"] == 1.0
    r = c.loc[("ddpg", 1)]
    assert (r["state"], r["first_frame"], r["column"], r["max_return_difference"]) == (
        "rounding",
        1000,
        "return_std",
        0.0,
    )
    assert r["rebuilt_value"] != r["published_value"]
    r = c.loc[("simple", 0)]  # its first difference past rounding, not its first bits apart
    assert (r["state"], r["first_frame"], r["column"]) == ("differs", 2000, "episode_return")
    assert c.loc[("simple", 1), "state"] == "identical"
    r = c.loc[("same", 1)]
    assert (r["state"], r["first_frame"], r["only_in"], r["frames_compared"]) == ("differs", 2000, "published", 2)
    assert c.loc[("same", 0), "state"] == "only published"
    assert c.loc[("urlb_diayn", 1), "state"] == "identical"
    # a known change of urlb_diayn's evaluation explains its difference, and the report says so; the others
    # that differ from frame 0 would be named as unexplained
    change = {c.method: c for c in reproducibility.KNOWN_CHANGES}["urlb_diayn"]
    comparison = compare_curves(published, rebuilt)
    text = reproducibility.report(
        "figure-4.2", get_profile("medium"), "abc", "abc", comparison, dict(published="?", rebuilt="?"),
        dict(published="?", rebuilt="?"), {"urlb_diayn": change},
    )  # fmt: skip
    line = next(x for x in text.splitlines() if x.startswith("- walker_run urlb_diayn seed 0"))
    assert f"expected since {change.commit}: its evaluation holds one uniform skill" in line
    assert "**3 of 8 runs identical** at every eval frame; **1 more equal to rounding**" in text
    line = next(x for x in text.splitlines() if x.startswith("- walker_run ddpg seed 1"))
    assert "equal to rounding at all 3 eval frames: bits part from frame 1,000, in return_std" in line
    assert "metrics.csv" in text and "without a known change" not in text
    text = reproducibility.report(
        "figure-4.2", get_profile("medium"), "abc", "abc", comparison, dict(published="?", rebuilt="?"),
        dict(published="?", rebuilt="?"),
    )  # fmt: skip
    assert "expected since" not in text and "1 of the 1 runs that differ from frame 0 are of methods without a " in text
    # the change explains a difference from frame 0 only: one that starts later is not put down to it
    later = published.copy()
    later.loc[
        (later["method"] == "urlb_diayn") & (later["seed"] == 1) & (later["frame"] >= 1000), "episode_return"
    ] += 1
    text = reproducibility.report(
        "figure-4.2", get_profile("medium"), "abc", "abc", compare_curves(published, later),
        dict(published="?", rebuilt="?"), dict(published="?", rebuilt="?"), {"urlb_diayn": change},
        ["finetune walker_run ddpg seed 0 (2000 frames)", "pretrain walker seed 0"],
    )  # fmt: skip
    line = next(x for x in text.splitlines() if x.startswith("- walker_run urlb_diayn seed 1"))
    assert "differs from frame 1,000" in line and "expected since" not in line
    # runs whose provenance is the same on both sides were not re-made, and the report names them
    assert "1 of these are the same runs on both sides" in text and "finetune walker_run ddpg seed 0" in text


def test_a_known_change_applies_between_runs_made_before_and_after_it():
    root = Path(__file__).resolve().parents[1]
    git = ["git", "-C", str(root), "cat-file", "-e"]
    if any(
        subprocess.run([*git, f"{c}^{{commit}}"], capture_output=True).returncode
        for c in ("7370cd5053", "961fd94", "ce9cc6d")
    ):
        pytest.skip("this checkout lacks the project's history")
    change = {c.method: c for c in reproducibility.KNOWN_CHANGES}["urlb_diayn"]

    def made_at(*commits, method="urlb_diayn"):
        runs = [f"finetune walker_run {method} seed {i} (100000 frames)" for i in range(len(commits))]
        return pd.DataFrame(dict(run=runs, commit=list(commits)))

    assert reproducibility._changed_between(change, made_at("7370cd5053"), made_at("961fd94"), "HEAD")
    assert not reproducibility._changed_between(change, made_at("961fd94"), made_at("961fd94"), "HEAD")
    assert not reproducibility._changed_between(change, made_at("7370cd5053"), made_at("7370cd5053"), "HEAD")
    # only the change's method's runs count: another method's runs, carried over from an old commit, hide nothing
    rebuilt = pd.concat([made_at("961fd94"), made_at("7370cd5053", method="same")])
    assert reproducibility._changed_between(change, made_at("7370cd5053"), rebuilt, "HEAD")
    # a commit unknown here counts as before the change
    assert reproducibility._changed_between(change, made_at("not recorded"), None, "HEAD")


def drawn_whole(folder, figure_id):
    """Placeholders for the files of a figure's outputs not written yet: a drawing make publish takes as whole."""
    from paperlib.reporting import registry

    for suffix in registry.get_figure(figure_id).outputs:
        if not (folder / f"{figure_id}{suffix}").exists():
            (folder / f"{figure_id}{suffix}").write_text("drawn\n")


def test_make_reproducibility_compares_with_the_committed_curves_and_publish_carries_the_answer(tmp_path):
    repo = copy_of_the_repository(tmp_path)
    (repo / "figures" / "small").mkdir(parents=True)
    published = curves()
    write_table(published, repo / "figures" / "small" / "figure-4.2_curves.csv")
    committed(repo, "figures")
    rebuilt = published.copy()
    rebuilt.loc[(rebuilt["method"] == "same") & (rebuilt["frame"] == 2000), "episode_return"] += 0.5
    build_figures = repo / "build" / "small" / "figures"
    write_table(rebuilt, build_figures / "figure-4.2_curves.csv")
    provenance = pd.DataFrame(dict(run=["a", "b"], commit="abc", machine=["AMD EPYC, AVX2, 1 thread"] * 2))
    write_table(provenance, build_figures / "figure-4.2_provenance.csv")

    r = make_in(repo, "reproducibility", "PROFILE=small")
    assert r.returncode == 0, r.stderr
    assert "- Machines: published on not recorded; re-made on AMD EPYC, AVX2, 1 thread (2 runs)." in r.stdout
    assert "**2 of 4 runs identical** at every eval frame" in r.stdout
    assert "walker_run same seed 0: **differs from frame 2,000**, in episode_return" in r.stdout
    assert (build_figures / "figure-4.2_reproducibility.md").read_text() == r.stdout

    # publish: only a figure that is current, so figure 4.2 and its runs recorded as made here
    r = make_in(repo, "publish", "PROFILE=small")
    assert r.returncode != 0 and "error: nothing published: not current: figure-4.2 (a run missing" in r.stderr
    assert sorted(p.name for p in (repo / "figures" / "small").iterdir()) == ["figure-4.2_curves.csv"], "nothing copied"
    pretend_made(repo / "build", get_profile("small"), ["figure-4.2"])
    drawn_whole(build_figures, "figure-4.2")  # a figure drawn in part is refused like one not current
    assert make_in(repo, "reproducibility", "PROFILE=small").returncode == 0  # after the figure, as it goes
    r = make_in(repo, "publish", "PROFILE=small")
    assert r.returncode == 0, r.stderr
    assert "warning" not in r.stderr, "publish's `make -q` shares the jobs of the make that runs it"
    for suffix in ("md", "csv"):
        carried = (repo / "figures" / "small" / f"figure-4.2_reproducibility.{suffix}").read_text()
        assert carried == (build_figures / f"figure-4.2_reproducibility.{suffix}").read_text()
    assert read_exactly(repo / "figures" / "small" / "figure-4.2_curves.csv").equals(
        read_exactly(build_figures / "figure-4.2_curves.csv")
    )
    # a reproducibility report older than its figure is not published, nor is anything else
    for suffix in ("md", "csv"):
        os.utime(build_figures / f"figure-4.2_reproducibility.{suffix}", (0, 0))
    r = make_in(repo, "publish", "PROFILE=small")
    assert r.returncode != 0 and "figure-4.2_reproducibility.csv is older than figure-4.2; make reproducibility" in (
        r.stderr
    )
    for suffix in ("md", "csv"):
        (build_figures / f"figure-4.2_reproducibility.{suffix}").touch()
    # a report page older than a figure is not published with it, nor is anything else
    report = repo / "build" / "small" / "report" / "index.html"
    report.parent.mkdir(parents=True)
    report.write_text("<html>the page</html>")
    os.utime(report, (0, 0))
    r = make_in(repo, "publish", "PROFILE=small")
    assert r.returncode != 0 and "the report page is older than figure-4.2; make report PROFILE=small" in r.stderr
    assert not (repo / "figures" / "small" / "report.html").exists()
    report.touch()
    assert make_in(repo, "publish", "PROFILE=small").returncode == 0
    assert (repo / "figures" / "small" / "report.html").read_text() == "<html>the page</html>"
    # a task's row of Table A.1, drawn before its domain's rows: published into parts/, and the domain's rows,
    # whose id its files' names begin with, are not taken for drawn (nor refused as not current)
    pretend_made(repo / "build", get_profile("small"), ["figure-4.2", "table-A.1-walker_run"])  # runs shared
    (build_figures / "table-A.1-walker_run.md").write_text("| task |\n")
    drawn_whole(build_figures, "table-A.1-walker_run")
    for later in (*build_figures.glob("figure-4.2_reproducibility.*"), report):
        later.touch()
    r = make_in(repo, "publish", "PROFILE=small")
    assert r.returncode == 0, r.stderr
    assert (repo / "figures" / "small" / "parts" / "table-A.1-walker_run.md").read_text() == "| task |\n"
    # figure 4.2 published again without a reproducibility report: the published one, of another drawing, goes
    for suffix in ("md", "csv"):
        (build_figures / f"figure-4.2_reproducibility.{suffix}").unlink()
    r = make_in(repo, "publish", "PROFILE=small")
    assert r.returncode == 0 and "removed figures/small/figure-4.2_reproducibility.md" in r.stdout, r.stdout + r.stderr
    assert not list((repo / "figures" / "small").glob("figure-4.2_reproducibility.*"))
    # the training code changed since the runs were made: the figure is no longer current, nor published
    with open(repo / "paperlib" / "experiment" / "training.py", "a") as f:
        f.write("\nCHANGED = True\n")
    r = make_in(repo, "publish", "PROFILE=small")
    assert r.returncode != 0 and "not current: figure-4.2" in r.stderr
    # the working tree's curves are the re-made ones now; the comparison is still with the committed ones
    r = make_in(repo, "reproducibility", "PROFILE=small")
    assert "**2 of 4 runs identical**" in r.stdout
    r = make_in(repo, "reproducibility", "PROFILE=small", "FIGURE=figure-4.3")
    assert (
        r.returncode != 0
        and (
            "figures/small/figure-4.3_curves.csv is not published at HEAD; the published curves of profile 'small' "
            "there: figures/small/figure-4.2_curves.csv"
        )
        in r.stderr
    )
    # the published figure committed: HEAD's curves are this build's own, and comparing them with themselves
    # is refused, naming the revision to compare with instead
    subprocess.run(["git", "-C", str(repo), "add", "figures"], check=True)
    subprocess.run(
        ["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "p"], check=True
    )
    r = make_in(repo, "reproducibility", "PROFILE=small")
    assert r.returncode != 0 and "are this build's own, from the same runs" in r.stderr, r.stderr
    against = re.search(r"AGAINST=(\S+)", r.stderr).group(1)
    r = make_in(repo, "reproducibility", "PROFILE=small", f"AGAINST={against}")
    assert r.returncode == 0 and "**2 of 4 runs identical**" in r.stdout, r.stderr


def test_unknown_figures_and_curves_never_published_are_refused_with_the_valid_ones(tmp_path, capsys):
    assert reproducibility.main(["figure-9", "--profile", "small", "--build", str(tmp_path)]) == 2
    assert "unknown figure 'figure-9'; valid figures: figure-4.2, figure-4.3" in capsys.readouterr().err
    assert reproducibility.main(["figure-4.2", "--profile", "huge", "--build", str(tmp_path)]) == 2
    assert "unknown profile 'huge'" in capsys.readouterr().err
    # nothing is published at tiny: the answer names what is published (here, at small) instead
    assert reproducibility.main(["figure-4.2", "--profile", "tiny", "--build", str(tmp_path)]) == 2
    assert (
        "figures/tiny/figure-4.2_curves.csv is not published at HEAD; the published curves of profile 'tiny'"
        in capsys.readouterr().err
    )
