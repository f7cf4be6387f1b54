"""A notebook executed again, as a researcher does in JupyterLab: a run already made is read back, not
trained again; one that make is writing is refused; a relative build folder is the checkout's."""

import os

import pandas as pd
import pytest

from paperlib import launch, paths, runs, training
from paperlib.fingerprint import REPOSITORY


def _trained_again(*args, **kwargs):
    raise AssertionError("trained again")


@pytest.fixture
def made_pretraining(tmp_path):
    run = runs.PretrainRun("walker", 0)
    metrics = run.execute("tiny", tmp_path, progress=False)
    return run, metrics


def test_a_made_run_is_read_back_and_rerun_trains_it(tmp_path, made_pretraining, monkeypatch, capsys):
    run, metrics = made_pretraining
    monkeypatch.setattr(training, "pretrain", _trained_again)
    again = run.execute("tiny", tmp_path, progress=False)
    assert "already made with these settings and code" in capsys.readouterr().out
    pd.testing.assert_frame_equal(again, metrics.reset_index(drop=True))
    with pytest.raises(AssertionError, match="trained again"):
        run.execute("tiny", tmp_path, progress=False, rerun=True)


def test_a_run_made_with_other_code_or_before_its_pretraining_is_not_made(tmp_path, made_pretraining):
    pre, _ = made_pretraining
    assert runs.made(pre, tmp_path, "tiny")
    ft = runs.FinetuneRun.of("walker_run", "urlb_diayn", 0, "tiny")
    assert not runs.made(ft, tmp_path, "tiny"), "no result yet"
    folder = ft.folder(tmp_path, "tiny")
    folder.mkdir(parents=True)
    ft.eval_table(tmp_path, "tiny").write_text("frame,episode_return\n0,1.0\n")
    record = paths.made_with_file(folder)
    record.write_text('{"digest": "of other code"}')
    assert not runs.made(ft, tmp_path, "tiny")
    record.write_text(f'{{"digest": "{ft.fingerprint("tiny")["digest"]}"}}')
    assert runs.made(ft, tmp_path, "tiny")
    later = ft.eval_table(tmp_path, "tiny").stat().st_mtime + 10
    os.utime(pre.result_table(tmp_path, "tiny"), (later, later))  # its pretraining made again since
    assert not runs.made(ft, tmp_path, "tiny")


def test_a_run_another_process_writes_is_refused_and_left_as_it_is(tmp_path, made_pretraining, monkeypatch):
    run, _ = made_pretraining
    tgt = runs.target(run, tmp_path, "tiny")
    record = paths.made_with_file(run.folder(tmp_path, "tiny")).read_text()
    with launch.locked(tgt):  # as make's launcher holds it (another open file: flock refuses this process too)
        with pytest.raises(RuntimeError, match=r"pretrain walker seed 0: .* is being written by pid \d+"):
            run.execute("tiny", tmp_path, progress=False)
        assert paths.made_with_file(run.folder(tmp_path, "tiny")).read_text() == record
        # the notebook of that very run, under make: its launcher names the target it holds
        monkeypatch.setenv(launch.HELD, str(tgt.resolve()))
        monkeypatch.setattr(training, "pretrain", _trained_again)
        run.execute("tiny", tmp_path, progress=False)


def test_a_relative_build_folder_is_the_checkouts_in_a_kernel_started_in_notebooks(tmp_path, monkeypatch):
    run = runs.PretrainRun("walker", 0)
    monkeypatch.chdir(REPOSITORY / "notebooks")
    assert run.folder("build", "tiny") == REPOSITORY / "build" / "tiny" / "pretrain" / "walker" / "seed0"
    assert run.folder(tmp_path, "tiny") == tmp_path / "tiny" / "pretrain" / "walker" / "seed0"
    monkeypatch.chdir(tmp_path)
    assert run.folder("build", "tiny") == paths.pretrain_dir("build", "tiny", "walker", 0)
    assert not run.folder("build", "tiny").is_absolute()
