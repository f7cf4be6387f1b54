"""A notebook executed again, as a researcher does in JupyterLab: a run already made is read back, not
trained again; one trained there makes make re-run it; one that make is writing is refused; a relative
build folder is the checkout's."""

import json
import os
import shutil
import sys

import pandas as pd
import pytest

from paperlib.experiment.profiles import get_profile
from paperlib.pipeline import launch, paths, runs
from paperlib.pipeline.fingerprint import REPOSITORY
from paperlib.pipeline.outputs import write_json

TINY = get_profile("tiny")


def _trained_again(*args, **kwargs):
    raise AssertionError("trained again")


@pytest.fixture(scope="module")
def pretrained_build(tmp_path_factory):
    """One tiny walker pretraining, made once for the module (each test gets a copy of its build folder)."""
    build = tmp_path_factory.mktemp("pretrained")
    return build, runs.PretrainRun("walker", 0).execute("tiny", build, progress=False)


@pytest.fixture
def made_pretraining(tmp_path, pretrained_build):
    build, metrics = pretrained_build
    shutil.copytree(build, tmp_path, dirs_exist_ok=True)  # dates kept: the made-before checks read them
    return runs.PretrainRun("walker", 0), metrics.copy()


def test_a_made_run_is_read_back_and_one_trained_again_is_make_s_to_redo(
    tmp_path, made_pretraining, monkeypatch, capsys
):
    run, metrics = made_pretraining
    monkeypatch.setattr(runs, "pretrain", _trained_again)
    again = run.execute("tiny", tmp_path, progress=False)
    assert "already made with these settings and code" in capsys.readouterr().out
    pd.testing.assert_frame_equal(again, metrics.reset_index(drop=True))
    tgt = runs.target(run, tmp_path, TINY)
    tgt.write_text("{}")  # as make left it

    def trained_under_its_lock(*args, **kwargs):
        assert launch.holder(tgt) is not None, "trained without the run's lock"
        _trained_again()

    monkeypatch.setattr(runs, "pretrain", trained_under_its_lock)
    with pytest.raises(AssertionError, match="trained again"):
        run.execute("tiny", tmp_path, progress=False, rerun=True)
    assert not tgt.exists(), "make's target outlived a result written without make"
    assert not runs.made(run, tmp_path, TINY), "a rerun cut short left its run looking made"


def test_made_needs_every_output_this_code_and_settings_and_a_pretraining_made_first(tmp_path, made_pretraining):
    pre, _ = made_pretraining
    assert runs.made(pre, tmp_path, TINY)
    ft = runs.FinetuneRun.of("walker_run", "urlb_diayn", 0, "tiny")
    assert not runs.made(ft, tmp_path, TINY), "no result yet"
    folder = ft.folder(tmp_path, TINY)
    folder.mkdir(parents=True)
    ft.eval_table(tmp_path, TINY).write_text("frame,episode_return\n0,1.0\n")
    record = paths.made_with_file(folder)
    record.write_text('{"digest": "of other code"}')
    assert not runs.made(ft, tmp_path, TINY)
    record.write_text(f'{{"digest": "{ft.fingerprint(TINY)["digest"]}"}}')
    assert runs.made(ft, tmp_path, TINY)

    pre_record = paths.made_with_file(pre.folder(tmp_path, TINY))
    current = pre_record.read_text()
    pre_record.write_text('{"digest": "of other code"}')  # its pretraining is not current
    assert not runs.made(ft, tmp_path, TINY)
    pre_record.write_text(current)
    later = ft.eval_table(tmp_path, TINY).stat().st_mtime + 10
    os.utime(pre.result_table(tmp_path, TINY), (later, later))  # its pretraining made again since
    assert not runs.made(ft, tmp_path, TINY)
    pre.snapshot(tmp_path, TINY).unlink()  # what fine-tuning loads
    assert not runs.made(pre, tmp_path, TINY)


def test_a_fine_tuning_whose_pretraining_is_not_made_is_refused_or_pretrains_first(
    tmp_path, made_pretraining, monkeypatch
):
    pre, _ = made_pretraining
    paths.made_with_file(pre.folder(tmp_path, TINY)).write_text('{"digest": "of other code"}')  # snapshot kept
    monkeypatch.setattr(runs, "finetune", _trained_again)
    ft = runs.FinetuneRun.of("walker_run", "same", 0, "tiny")
    tgt = runs.target(ft, tmp_path, TINY)
    tgt.parent.mkdir(parents=True)
    tgt.write_text("{}")
    with pytest.raises(RuntimeError, match=r"first pretrain walker seed 0, .*`make pretrain-walker PROFILE=tiny`"):
        ft.execute("tiny", tmp_path, progress=False)
    assert tgt.exists(), "a refused run lost make's target"

    def pretrained(*a, **k):
        raise AssertionError("pretrained")

    monkeypatch.setattr(runs, "pretrain", pretrained)
    with pytest.raises(AssertionError, match="pretrained"):  # the stale pretraining is made again first
        ft.execute("tiny", tmp_path, progress=False, pretrain_if_missing=True)


def test_a_run_another_process_writes_is_refused_and_under_make_a_made_run_trains(
    tmp_path, made_pretraining, monkeypatch
):
    run, _ = made_pretraining
    tgt = runs.target(run, tmp_path, TINY)
    record = paths.made_with_file(run.folder(tmp_path, TINY)).read_text()
    monkeypatch.setattr(runs, "pretrain", _trained_again)
    monkeypatch.setattr(launch, "PROBE_GRACE_S", 0.05)
    with launch.locked(tgt):  # as make's launcher holds it (another open file: flock refuses this process too)
        with pytest.raises(RuntimeError, match=r"pretrain walker seed 0: .* is being written by pid \d+"):
            run.execute("tiny", tmp_path, progress=False)
        assert paths.made_with_file(run.folder(tmp_path, TINY)).read_text() == record
        # the notebook of that very run, under make (its launcher names the lock it holds): make decided
        monkeypatch.setenv(launch.HELD, str(tgt))
        with pytest.raises(AssertionError, match="trained again"):
            run.execute("tiny", tmp_path, progress=False)


def test_the_launcher_names_the_run_it_holds_to_its_command(tmp_path):
    tgt = tmp_path / "run" / "pretrain.ipynb"
    probe = (
        "import os, sys; from pathlib import Path; from paperlib.pipeline import launch; "
        f"ok = launch.held_here(Path({str(tgt)!r})); "
        f"Path({str(tgt)!r} + '.tmp.ipynb').write_text(str(ok)); sys.exit(0 if ok else 3)"
    )
    rc = launch.main(["--target", str(tgt), "--name", "probe", "--", sys.executable, "-c", probe])
    assert rc == 0 and tgt.read_text() == "True"


def test_a_relative_build_folder_is_the_checkouts_in_a_kernel_started_in_notebooks(tmp_path, monkeypatch):
    run = runs.PretrainRun("walker", 0)
    monkeypatch.chdir(REPOSITORY / "notebooks")
    assert run.folder("build", TINY) == REPOSITORY / "build" / "tiny" / "pretrain" / "walker" / "seed0"
    assert run.folder("../build", TINY) == paths.pretrain_dir("../build", "tiny", "walker", 0)
    assert run.folder(tmp_path, TINY) == tmp_path / "tiny" / "pretrain" / "walker" / "seed0"
    monkeypatch.chdir(tmp_path)
    assert run.folder("build", TINY) == paths.pretrain_dir("build", "tiny", "walker", 0)


def test_a_figure_drawn_in_a_notebook_is_make_s_to_redraw_and_refused_while_make_draws_it(tmp_path, monkeypatch):
    from paperlib.reporting import registry

    fig = registry.get_figure("table-3.1")  # drawn from no runs
    tgt = fig.target(tmp_path, get_profile("tiny"))
    tgt.parent.mkdir(parents=True)
    tgt.write_text("{}")
    assert registry.make_figure("table-3.1", get_profile("tiny"), tmp_path) and not tgt.exists()
    tgt.write_text("{}")
    with launch.locked(tgt):
        with pytest.raises(RuntimeError, match=r"table-3.1: .* is being written by pid \d+"):
            registry.make_figure("table-3.1", get_profile("tiny"), tmp_path)
        monkeypatch.setenv(launch.HELD, str(tgt))  # make's own figures notebook
        registry.make_figure("table-3.1", get_profile("tiny"), tmp_path)
    assert tgt.exists()


def test_a_read_back_takes_no_lock_so_readers_neither_refuse_each_other_nor_write_the_build(
    tmp_path, made_pretraining, monkeypatch
):
    import fcntl
    import threading

    run, metrics = made_pretraining
    monkeypatch.setattr(runs, "pretrain", _trained_again)
    tgt = runs.target(run, tmp_path, TINY)
    lock = launch.lock_path(tgt)
    lock.unlink()
    pd.testing.assert_frame_equal(run.execute("tiny", tmp_path, progress=False), metrics.reset_index(drop=True))
    assert not lock.exists(), "a read-back wrote the build folder (a read-only one would refuse it)"
    lock.touch()
    with open(lock) as other_reader:  # another kernel probing the same run, as readers do: shared
        fcntl.flock(other_reader, fcntl.LOCK_SH)
        assert len(run.execute("tiny", tmp_path, progress=False)) == len(metrics)
        # make starting that run meanwhile is not refused for a probe: it waits it out
        unlock = threading.Timer(0.3, fcntl.flock, (other_reader, fcntl.LOCK_UN))
        unlock.start()
        try:
            with launch.locked(tgt):
                pass
        finally:
            unlock.join()


def test_a_table_read_while_its_run_is_made_again_is_not_taken_for_the_made_one(
    tmp_path, made_pretraining, monkeypatch
):
    run, _ = made_pretraining
    record = paths.made_with_file(run.folder(tmp_path, TINY))
    read = runs.read_exactly

    def read_as_a_writer_starts(path):
        record.unlink(missing_ok=True)  # what a writer does first
        return read(path)

    def read_as_a_rerun_ends(path):
        write_json(json.loads(record.read_text()), record)  # the same record, written anew: another run
        return read(path)

    monkeypatch.setattr(runs, "read_exactly", read_as_a_rerun_ends)
    assert runs._read_back(run, tmp_path, get_profile("tiny")) is None
    monkeypatch.setattr(runs, "read_exactly", read_as_a_writer_starts)
    monkeypatch.setattr(runs, "pretrain", _trained_again)
    with pytest.raises(AssertionError, match="trained again"):  # not made any more: trained, not read back
        run.execute("tiny", tmp_path, progress=False)


def test_make_status_tells_a_run_trained_in_a_notebook_from_a_missing_one(tmp_path, made_pretraining):
    from paperlib.commands import status

    run, _ = made_pretraining  # trained outside make: no executed notebook, which make re-runs it for
    row = status.run_state(run, tmp_path, get_profile("tiny"))
    assert row["state"] == "stale" and "trained in a notebook" in row["why"]
    never_run = runs.FinetuneRun.of("walker_run", "same", 0, "tiny")
    assert status.run_state(never_run, tmp_path, get_profile("tiny"))["state"] == "missing"


def test_a_run_to_be_made_in_a_build_folder_that_may_not_be_written_is_refused_naming_it(tmp_path, monkeypatch):
    import errno
    from contextlib import contextmanager

    @contextmanager
    def read_only(target):
        raise OSError(errno.EROFS, "Read-only file system")
        yield

    monkeypatch.setattr(launch, "locked", read_only)
    monkeypatch.setattr(runs, "pretrain", _trained_again)
    with pytest.raises(PermissionError, match=r"pretrain walker seed 0: .* may not be written here \(Read-only file"):
        runs.PretrainRun("walker", 0).execute("tiny", tmp_path, progress=False)
