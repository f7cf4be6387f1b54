"""Table A.1 and figure 4.4 assembled from the published domain parts: the same as drawn from the runs, or refused."""

import io
import shutil

import numpy as np
import pandas as pd
import pytest
from fake_results import pretend_made, write_eval_tables
from repo_copy import copy_of_the_repository, make_in

from paperlib import assembly, experiments
from paperlib.config import get_profile


def _shelved(name: str) -> str:
    """`make publish`'s name for a figure's file at tiny: `table-A.1_full.csv` as `table-A.1_full_tiny.csv`."""
    stem, ext = name.rsplit(".", 1)
    return f"{stem}_tiny.{ext}"


def test_assembled_from_published_parts_as_drawn_from_the_runs(tmp_path, capsys):
    profile = get_profile("tiny")
    build, shelf = tmp_path / "build", tmp_path / "figures"
    shelf.mkdir()
    write_eval_tables(experiments.get_figure_runs("table-A.1", profile), build, profile, np.random.default_rng(0))
    pretend_made(build, profile, ["table-A.1"])  # each run recorded as made with this checkout's code and settings
    for part in assembly.PARTS:  # drawn, then published under make publish's names (`<file>_<profile>.<ext>`)
        for f in experiments.make_figure(part, profile, build):
            shutil.copyfile(f, shelf / _shelved(f.name))
    assert assembly.published("table-A.1-jaco", "_normalised.csv", profile, shelf).exists()

    def refused(match):
        with pytest.raises(ValueError, match=match):
            assembly.assemble(profile, shelf)
        assert not list(shelf.glob("table-A.1_*")) and not list(shelf.glob("figure-4.4_*")), "written when refused"

    provenance = assembly.published("table-A.1-quadruped", "_provenance.csv", profile, shelf)
    kept = provenance.read_text()
    provenance.unlink()
    refused(r"table-A.1-quadruped is not published at tiny .*_provenance_tiny.csv.*make table-A.1-quadruped")
    stale = pd.read_csv(io.StringIO(kept))
    stale.loc[stale["run"].str.startswith("pretrain"), "made_with"] = "0123456789abcdef"  # made by other code
    stale.to_csv(provenance, index=False)
    refused(r"table-A.1-quadruped_tiny: 1 of its 13 runs were not made with this checkout's code .*pretrain quadruped")
    provenance.write_text(kept)
    finals = assembly.published("table-A.1-walker", "_normalised.csv", profile, shelf)
    whole = pd.read_csv(finals)
    whole.iloc[1:].to_csv(finals, index=False)
    refused(r"table-A.1-walker_tiny's finals are not its runs' finals: 1 missing, 0 not its own")
    whole.to_csv(finals, index=False)

    written = assembly.assemble(profile, shelf)
    direct = {f.name: f for fig in assembly.ASSEMBLED for f in experiments.make_figure(fig, profile, build)}
    assert sorted(f.name for f in written) == sorted(map(_shelved, direct))
    for name in ("table-A.1_full.csv", "table-A.1_normalised.csv", "figure-4.4_aggregates.csv"):
        got = pd.read_csv(shelf / _shelved(name))
        pd.testing.assert_frame_equal(got, pd.read_csv(direct[name]), obj=name)
    caption = (shelf / "table-A.1_tiny.md").read_text()
    assert "assembled from the published table-A.1-walker, table-A.1-quadruped, table-A.1-jaco" in caption
    assert len(pd.read_csv(shelf / "table-A.1_provenance_tiny.csv")) == 3 + 12 * 3  # 3 pretrainings, 36 fine-tunings

    assert assembly.main(["--profile", "tiny", "--published", str(shelf)]) == 1
    assert "the tiny profile is not published" in capsys.readouterr().err
    assert assembly.main(["--profile", "huge"]) == 1
    assert "valid" in capsys.readouterr().err


def test_make_publish_then_make_assemble(tmp_path):
    """The parts as `make publish` names them are what `make assemble` reads."""
    repo, profile = copy_of_the_repository(tmp_path), get_profile("small")
    (repo / "figures").mkdir()
    build = repo / "build"
    write_eval_tables(experiments.get_figure_runs("table-A.1", profile), build, profile, np.random.default_rng(1))
    pretend_made(build, profile, list(assembly.PARTS))  # the runs made, as make would have them: then the parts
    for part in assembly.PARTS:
        experiments.make_figure(part, profile, build)
    pretend_made(build, profile, list(assembly.PARTS))  # drawn outside make, the parts are marked current again
    r = make_in(repo, "assemble", "PROFILE=small")
    assert r.returncode != 0 and "table-A.1-walker is not published at small" in r.stderr, r.stderr
    assert make_in(repo, "publish", "PROFILE=small").returncode == 0
    r = make_in(repo, "assemble", "PROFILE=small")
    assert r.returncode == 0, r.stderr
    assert "assembled table-A.1, figure-4.4 at small" in r.stdout
    assert (repo / "figures" / "table-A.1_small.md").exists() and (repo / "figures" / "figure-4.4_small.png").exists()
