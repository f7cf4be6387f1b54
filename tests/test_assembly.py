"""Table A.1 and figure 4.4 assembled from the published task parts: the same as drawn from the runs, or refused."""

import io
import re
import shutil

import numpy as np
import pandas as pd
import pytest
from fake_results import pretend_made, write_eval_tables, write_run_records, write_snapshots
from repo_copy import copy_of_the_repository, make_in

from paperlib import assembly, experiments
from paperlib.config import get_profile


def _shelved(name: str) -> str:
    """`make publish`'s name for a figure's file at tiny: `table-A.1_full.csv` as `table-A.1_full_tiny.csv`."""
    stem, ext = name.rsplit(".", 1)
    return f"{stem}_tiny.{ext}"


ASSEMBLED_NOTE = "; assembled from Table A.1's 12 published parts, table-A.1-<task>"
ASSEMBLED_NOTE_RE = re.escape(ASSEMBLED_NOTE) + r"; its \d+ makings of runs took [^;]*?h two at a time"


def _set(column, value, where=lambda t: t.index == 0):
    def tamper(t):
        t.loc[where(t), column] = value
        return t

    return tamper


# Published parts made wrong, and what assembling from them says: (task, file, tamper, message) in rounds,
# several parts each, since every part's problem is named at once.
TAMPERED = [
    [
        (
            "quadruped_walk",
            "_provenance.csv",
            None,
            r"1 of the 12 parts are not published at tiny in [^:]*: table-A.1-quadruped_walk \(no "
            r"table-A.1-quadruped_walk_provenance_tiny.csv\); for each, once its runs are done",
        ),
        (
            "jaco_reach_top_left",
            "_provenance.csv",
            _set("state", "not built", lambda t: t["run"].str.contains("ddpg")),  # drawn outside make, unfinished
            r"jaco_reach_top_left_tiny: 1 of its 4 runs were not done [^;]*: finetune jaco_reach_top_left ddpg",
        ),
        (
            "walker_stand",
            "_normalised.csv",
            lambda t: t.iloc[1:],
            r"walker_stand_tiny's finals are not its runs' finals, one each: 1 missing, 0 not its own, 0 twice",
        ),
    ],
    [
        (
            "quadruped_run",
            "_provenance.csv",
            _set("made_with", "0123456789abcdef", lambda t: t["run"].str.startswith("pretrain")),  # other code
            r"quadruped_run_tiny: 1 of its 4 runs were not done with this checkout's code [^;]*: pretrain quadruped",
        ),
        ("jaco_reach_top_right", "_normalised.csv", lambda t: pd.concat([t, t.iloc[:1]]), r"right_tiny's [^;]*1 twice"),
        ("walker_walk", "_provenance.csv", lambda t: t.drop(columns="made_with"), r"walk_tiny has no column made_with"),
        (
            "quadruped_stand",
            "_provenance.csv",
            _set("snapshots", "not built", lambda t: t["run"].str.startswith("pretrain")),  # drawn before them
            r"quadruped_stand_tiny's provenance has no snapshot digest for pretrain quadruped seed 0",
        ),
    ],
    [
        ("walker_run", "_normalised.csv", _set("seed", 7), r"walker_run_tiny's [^;]*1 missing, 1 not its own, 0 twice"),
        ("jaco_reach_bottom_left", "_normalised.csv", _set("snapshot_frame", 500), r"left_tiny's [^;]*1 not its own"),
        ("walker_flip", "_provenance.csv", lambda t: t.drop(columns="snapshots"), r"flip_tiny has no column snapshots"),
    ],
]


def test_assembled_from_published_parts_as_drawn_from_the_runs(tmp_path, capsys):
    profile = get_profile("tiny")
    build, shelf = tmp_path / "build", tmp_path / "figures"
    shelf.mkdir()
    # seed 2: finals among which pandas' default float parser reads one a unit in the last place off
    write_eval_tables(experiments.get_figure_runs("table-A.1", profile), build, profile, np.random.default_rng(2))
    write_snapshots(experiments.get_figure_runs("table-A.1", profile), build, profile)
    write_run_records(experiments.get_figure_runs("table-A.1", profile), build, profile)
    pretend_made(build, profile, ["table-A.1"])  # each run recorded as made with this checkout's code and settings
    for part in assembly.PARTS:  # drawn, then published under make publish's names (`<file>_<profile>.<ext>`)
        for f in experiments.make_figure(part, profile, build):
            shutil.copyfile(f, shelf / _shelved(f.name))

    assert assembly.unpublished(profile, shelf) == []
    (shelf / "table-A.1-walker_run_verdict_tiny.md").unlink()  # one file short: not published
    assert assembly.unpublished(profile, shelf) == ["table-A.1-walker_run"]
    shutil.copyfile(
        build / "tiny" / "figures" / "table-A.1-walker_run_verdict.md",
        shelf / _shelved("table-A.1-walker_run_verdict.md"),
    )

    for tampered in TAMPERED:
        kept = {}
        for task, suffix, tamper, _ in tampered:
            published = assembly.published(f"table-A.1-{task}", suffix, profile, shelf)
            kept[published] = published.read_text()
            if tamper is None:
                published.unlink()
            else:
                table = pd.read_csv(io.StringIO(kept[published]), dtype=str, keep_default_na=False)
                tamper(table).to_csv(published, index=False)
        with pytest.raises(ValueError) as refusal:
            assembly.assemble(profile, shelf)
        for *_, match in tampered:
            assert re.search(match, str(refusal.value)), (match, str(refusal.value))
        assert not list(shelf.glob("table-A.1_*")) and not list(shelf.glob("figure-4.4_*")), "written when refused"
        for published, text in kept.items():
            published.write_text(text)

    written = assembly.assemble(profile, shelf)
    direct = {f.name: f for fig in assembly.ASSEMBLED for f in experiments.make_figure(fig, profile, build)}
    assert sorted(f.name for f in written) == sorted(map(_shelved, direct))
    # the same files as drawn from the runs in one build, byte for byte, but for the captions' note
    for name, f in direct.items():
        if f.suffix in (".png", ".pdf"):
            continue
        got = (shelf / _shelved(name)).read_text()
        assert (ASSEMBLED_NOTE in got) == (f.suffix in (".md", ".tex") and "verdict" not in name), name
        assert re.sub(ASSEMBLED_NOTE_RE, "", got) == f.read_text(), name

    # walker's pretraining made again for two parts (in other sessions), once to the same snapshots, once to
    # others; quadruped's once, to the same; jaco's imported again (redated, not remade): each making's row
    # kept once, and the caption says which are copies
    def again(task, finished, wall_min=None, snapshots=None):
        published = assembly.published(f"table-A.1-{task}", "_provenance.csv", profile, shelf)
        table = pd.read_csv(published, dtype=str, keep_default_na=False)
        pretraining = table["run"].str.startswith("pretrain")
        table.loc[pretraining, "finished"] = finished
        table.loc[pretraining, "wall_min"] = wall_min or table.loc[pretraining, "wall_min"]
        table.loc[pretraining, "snapshots"] = snapshots or table.loc[pretraining, "snapshots"]
        table.to_csv(published, index=False)

    again("walker_walk", "2027-01-02 10:00", "54.2")
    again("walker_run", "2027-01-03 10:00", "53.9", "fedcba9876543210")
    again("quadruped_jump", "2027-01-02 10:00", "61.0")
    again("jaco_reach_top_right", "2027-01-02 10:00")
    assembly.assemble(profile, shelf)
    caption = (shelf / "table-A.1_tiny.md").read_text()
    assert "2 pretrainings made again for other parts: 1 with byte-identical snapshots each time, 1 with " in caption
    # the whole target's cost, from its provenance: each making counted (walker's pretraining three times)
    made = pd.read_csv(shelf / "figure-4.4_provenance_tiny.csv")
    hours, frames = made["wall_min"].sum() / 60, made["frames"].sum()
    assert f"its {len(made)} makings of runs took {hours:.1f} h of one core in all ({frames:,} frames, " in caption
    assert f"{frames / (hours * 3600):.0f} frames per second a run), {hours / 2:.1f} h two at a time" in caption
    assert "differ between parts, replicates, not copies (pretrain walker seed 0)" in caption, caption
    made = pd.read_csv(shelf / "figure-4.4_provenance_tiny.csv")["run"].value_counts()
    assert made["pretrain walker seed 0"] == 3 and made["pretrain quadruped seed 0"] == 2, made  # 4 parts each
    assert (
        made["pretrain jaco seed 0"] == 1 and (made.drop(made.index[made.index.str.startswith("pretrain")]) == 1).all()
    )

    assert assembly.main(["--profile", "tiny", "--published", str(shelf)]) == 1
    assert "the tiny profile is not published" in capsys.readouterr().err
    assert assembly.main(["--profile", "huge"]) == 1
    assert "valid profiles: tiny, small, medium, paper" in capsys.readouterr().err


def test_make_publish_then_make_assemble(tmp_path):
    """The parts as `make publish` names them are what `make assemble` reads."""
    repo, profile = copy_of_the_repository(tmp_path), get_profile("small")
    (repo / "figures").mkdir()
    build = repo / "build"
    write_eval_tables(experiments.get_figure_runs("table-A.1", profile), build, profile, np.random.default_rng(1))
    write_snapshots(experiments.get_figure_runs("table-A.1", profile), build, profile)
    pretend_made(build, profile, list(assembly.PARTS))  # the runs made, as make would have them: then the parts
    for part in assembly.PARTS:
        experiments.make_figure(part, profile, build)
    pretend_made(build, profile, list(assembly.PARTS))  # drawn outside make, the parts are marked current again
    r = make_in(repo, "assemble", "PROFILE=small")
    assert r.returncode != 0 and "12 of the 12 parts are not published at small" in r.stderr, r.stderr
    listed = make_in(repo, "assemble", "PROFILE=small", "UNPUBLISHED=1")
    assert listed.returncode == 0 and listed.stdout.split() == list(assembly.PARTS), listed.stdout + listed.stderr
    assert make_in(repo, "publish", "PROFILE=small").returncode == 0
    listed = make_in(repo, "assemble", "PROFILE=small", "UNPUBLISHED=1")  # every part as make publish named it
    assert listed.returncode == 0 and listed.stdout.split() == [], listed.stdout + listed.stderr
    r = make_in(repo, "assemble", "PROFILE=small")
    assert r.returncode == 0, r.stderr
    assert "assembled table-A.1, figure-4.4 at small" in r.stdout
    assert (repo / "figures" / "table-A.1_small.md").exists() and (repo / "figures" / "figure-4.4_small.png").exists()


def test_a_remade_pretraining_with_the_same_weights_has_the_same_snapshots_digest(tmp_path):
    """Training writes a snapshot through a temporary file whose name torch puts in the zip: not in the digest."""
    profile = get_profile("tiny")
    runs = experiments.get_figure_runs("table-A.1-walker_run", profile)
    pretraining = runs[0].needs()[0]
    digests = []
    for build, content in (("a", {}), ("b", {}), ("c", {"w": 1})):  # c: other weights
        write_snapshots(runs, tmp_path / build, profile, lambda r, content=content: content)
        digests.append(experiments.snapshots_digest(pretraining, tmp_path / build, profile))
    files = [pretraining.snapshot(tmp_path / b, profile) for b in "ab"]
    assert files[0].read_bytes() != files[1].read_bytes()  # the temporary file's name is in the zip
    assert digests[0] == digests[1] != digests[2] and all(re.fullmatch("[0-9a-f]{16}", d) for d in digests)
    files[0].unlink()
    assert experiments.snapshots_digest(pretraining, tmp_path / "a", profile) == "not built"
