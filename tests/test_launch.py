"""A long make as its user sees it: one line per run, a lock per run folder, and `make status`."""

import fcntl
import json
import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from paperlib.commands import status
from paperlib.experiment.profiles import get_profile
from paperlib.pipeline import launch, paths, runs, store
from paperlib.reporting import registry

ROOT = Path(__file__).resolve().parents[1]


def _make(*args, **kw):
    env = {k: v for k, v in os.environ.items() if not k.startswith("MAKE")}
    return subprocess.Popen(
        ["make", "--no-print-directory", *args],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        **kw,
    )


def test_status_tells_done_running_interrupted_and_missing(tmp_path):
    p = get_profile("tiny")
    done, running, interrupted = [r for r in registry.all_runs(p) if isinstance(r, runs.FinetuneRun)][:3]
    # done: the executed notebook, its run.json and what made it
    f = done.folder(tmp_path, p)
    f.mkdir(parents=True)
    runs.target(done, tmp_path, p).write_text(json.dumps({"metadata": {"papermill": {"duration": 30.0}}}))
    (f / "run.json").write_text(json.dumps({"frames_per_second": 100.0, "train_seconds": 10.0}))
    paths.made_with_file(f).write_text(json.dumps(done.fingerprint(p)))
    # running: its lock held, then its log's progress bar at frame 600
    f = running.folder(tmp_path, p)
    f.mkdir(parents=True)
    lock = open(launch.lock_path(runs.target(running, tmp_path, p)), "a+")
    fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    lock.write("pid 4242 on here\n")
    lock.flush()
    log = Path(f"{runs.target(running, tmp_path, p)}.log")
    log.write_text("finetune:  60%|██   | 600/1000 [00:06<00:04]\n")
    # interrupted: a checkpoint and no lock
    f = interrupted.folder(tmp_path, p) / "checkpoints"
    f.mkdir(parents=True)
    (f / "ckpt_000000500.pt").write_bytes(b"")
    try:
        rows, summary = status.status(p, str(tmp_path), jobs=2)
    finally:
        lock.close()
    by_name = {r["run"]: r for r in rows}
    assert by_name[done.name]["state"] == "done"
    assert by_name[running.name]["state"] == "running" and by_name[running.name]["frame"] == 600
    # a log older than the lock is an earlier make's (a notebook writing the run keeps none): its checkpoint
    os.utime(log, (0, 0))
    running_folder = running.folder(tmp_path, p)
    (running_folder / "checkpoints").mkdir()
    (running_folder / "checkpoints" / "ckpt_000000300.pt").write_bytes(b"")
    assert status.latest_frame(running_folder, runs.target(running, tmp_path, p)) == 300
    assert "pid 4242" in by_name[running.name]["by"]
    assert by_name[interrupted.name]["state"] == "interrupted" and by_name[interrupted.name]["frame"] == 500
    assert sum(r["state"] == "missing" for r in rows) == len(rows) - 3
    assert "1 done, 1 running, 1 interrupted" in summary and "left at 2 runs at a time" in summary
    assert summary.endswith(
        "; not measured yet: jaco fine-tunings, quadruped fine-tunings (guessed from other domains' runs of their "
        "kind); jaco pretraining, quadruped pretraining, walker contrastive runs, walker pretraining (the profile's "
        "estimate, 200 fps: none of their kind measured)."
    )
    # done, but on a pretraining that is missing, then on one made again since: stale, and why
    tuned = next(r for r in registry.all_runs(p) if isinstance(r, runs.FinetuneRun) and r.needs())
    (pre,) = tuned.needs()
    for r in (pre, tuned):  # each recorded as made with the current code, the fine-tuning second
        r.folder(tmp_path, p).mkdir(parents=True, exist_ok=True)
        paths.made_with_file(r.folder(tmp_path, p)).write_text(json.dumps(r.fingerprint(p)))
    runs.target(tuned, tmp_path, p).write_text("{}")
    row = {r["run"]: r for r in status.status(p, str(tmp_path))[0]}[tuned.name]
    assert (row["state"], row["why"]) == (
        "stale",
        "pretrain walker seed 0 is missing here: make re-makes it, then this",
    )
    runs.target(pre, tmp_path, p).write_text("{}")
    os.utime(runs.target(tuned, tmp_path, p), (1, 1))
    row = {r["run"]: r for r in status.status(p, str(tmp_path))[0]}[tuned.name]
    assert (row["state"], row["why"]) == ("stale", "pretrain walker seed 0 was made again since: make re-runs this")
    os.utime(runs.target(pre, tmp_path, p), (0, 0))
    assert {r["run"]: r for r in status.status(p, str(tmp_path))[0]}[tuned.name]["state"] == "done"
    # the run done with other settings is stale
    paths.made_with_file(done.folder(tmp_path, p)).write_text(json.dumps({"digest": "other"}))
    assert {r["run"]: r for r in status.status(p, str(tmp_path))[0]}[done.name]["state"] == "stale"
    # the runs of some figures only: figure 4.2's fine-tuning runs and the pretraining they need
    rows, summary = status.status(p, str(tmp_path), figure_ids=["figure-4.2"])
    fig = registry.get_figure_runs("figure-4.2", p)
    assert {r["run"] for r in rows} == {r.name for r in fig} | {n.name for r in fig for n in r.needs()}
    assert summary.startswith(f"tiny (figure-4.2): {len(rows)} runs:")
    with pytest.raises(ValueError, match="unknown figure 'figure-9'; valid figures: figure-4.2"):
        status.status(p, str(tmp_path), figure_ids=["figure-9"])


def test_status_shows_the_final_returns_of_the_fine_tunings_done_and_only_those(tmp_path, capsys):
    p = get_profile("tiny")
    by_name = {r.name: r for r in registry.all_runs(p)}

    def made(run, returns=None, seconds=0):
        f = run.folder(tmp_path, p)
        f.mkdir(parents=True, exist_ok=True)
        paths.made_with_file(f).write_text(json.dumps(run.fingerprint(p)))
        if returns is not None:
            frames = [i * p.eval_every for i in range(len(returns))]
            (f / "eval.csv").write_text(
                "frame,episode_return\n" + "".join(f"{t},{g}\n" for t, g in zip(frames, returns))
            )
        runs.target(run, tmp_path, p).write_text("{}")
        os.utime(runs.target(run, tmp_path, p), (seconds, seconds))

    made(by_name["pretrain walker seed 0"])
    made(by_name["finetune walker_run same seed 0 (1000 frames, from the 1000-frame snapshot)"], [1.0, 5.0, 40.25], 9)
    made(by_name["finetune walker_run ddpg seed 0 (1000 frames)"], [1.0, 2.0, 7.5], 9)
    made(by_name["finetune walker_run same seed 0 (1000 frames, from the 500-frame snapshot)"], [1.0, 3.0], 9)
    made(
        by_name["finetune walker_run same seed 0 (1500 frames, from the 1000-frame snapshot)"], [1.0, 3.0, 4.0, 60.0], 9
    )
    stale = by_name["finetune walker_run simple seed 0 (1000 frames, from the 1000-frame snapshot)"]
    made(stale, [1.0, 2.0, 999.0], 9)  # made by other code: its return is not shown as current
    paths.made_with_file(stale.folder(tmp_path, p)).write_text(json.dumps({"digest": "other"}))
    status.main(["--profile", "tiny", "--build", str(tmp_path)])
    out = capsys.readouterr().out
    assert (
        "done         finetune walker_run same seed 0 (1000 frames, from the 1000-frame snapshot)  final return 40.2 at frame 1,000"
        in out
    )
    assert "999" not in out
    rows, _ = status.status(p, str(tmp_path))
    finals = status.interim_finals(rows)
    assert finals.loc["walker_run"].to_dict() == {
        "ddpg": "8 (1)",
        "same": "40 (1)",
        "same for 1,500": "60 (1)",
        "same from 500": "3 (1)",
    }
    assert finals.to_string() in out and "not a result" in out
    # a done run whose pretraining was made again since is stale too, and leaves the table
    os.utime(runs.target(by_name["pretrain walker seed 0"], tmp_path, p), (99, 99))
    assert status.interim_finals(status.status(p, str(tmp_path))[0]).loc["walker_run"].to_dict() == {"ddpg": "8 (1)"}


def test_status_counts_each_figures_runs_done_and_says_which_can_be_drawn(tmp_path, capsys):
    p = get_profile("tiny")
    drawable = registry.all_runs(p, ["figure-4.3"])
    for run in drawable:  # every run figure 4.3 needs, done with the current code (pretrainings first)
        run.folder(tmp_path, p).mkdir(parents=True, exist_ok=True)
        paths.made_with_file(run.folder(tmp_path, p)).write_text(json.dumps(run.fingerprint(p)))
        runs.target(run, tmp_path, p).write_text("{}")
    rows, _ = status.status(p, str(tmp_path), jobs=2)
    figures = {f["figure"]: f for f in status.by_figure(p, rows, jobs=2)}
    assert figures["figure-4.3"] == dict(
        figure="figure-4.3", done=len(drawable), committed=0, runs=len(drawable), left_s=0.0
    )
    # figure 4.2 shares some of those runs (walker's pretraining, ddpg, same) and needs more
    of_4_2 = {r.name for r in registry.all_runs(p, ["figure-4.2"])}
    shared = of_4_2 & {r.name for r in drawable}
    assert 0 < figures["figure-4.2"]["done"] == len(shared) < figures["figure-4.2"]["runs"] == len(of_4_2)
    to_go = [r for r in rows if r["run"] in of_4_2]
    left = status.seconds_left(to_go, rows, p)
    assert left > 0 and figures["figure-4.2"]["left_s"] == pytest.approx(left / 2)
    status.main(["--profile", "tiny", "--build", str(tmp_path), "--jobs", "2"])
    out = capsys.readouterr().out
    assert re.search(
        rf"figure-4.3 +{len(drawable)} of {len(drawable)} done \(0 committed\): make figure-4.3 PROFILE=tiny draws it",
        out,
    )
    assert re.search(rf"figure-4.2 +{len(shared)} of {len(of_4_2)} done; about ", out)
    assert "of its runs left at 2 at a time" in out and re.search(r"table-3.1 +no runs: make table-3.1", out)


def test_status_says_why_a_run_is_stale_and_the_way_on(tmp_path):
    p = get_profile("tiny")
    run = next(r for r in registry.all_runs(p) if isinstance(r, runs.FinetuneRun))
    now = run.fingerprint(p)
    other_lr = json.loads(json.dumps(now))
    other_lr["settings"]["agent"]["lr"] = 3e-4
    assert status.why_stale(other_lr, now, "96a8b4d608aa") == (
        f"settings changed: agent.lr: 0.0003 then, {now['settings']['agent']['lr']!r} now: make re-runs it"
    )
    other_code = json.loads(json.dumps(now))
    other_code["code"]["modules"]["replay"] = "0" * 16
    assert status.why_stale(other_code, now, "96a8b4d608aa") == (
        "code changed since 96a8b4d608: replay; make re-runs it, make adopt FROM=96a8b4d608 can carry it over"
    )
    assert status.why_stale({}, now, None) == "no record of what made it: make re-runs it"
    other_notebook = json.loads(json.dumps(now))  # adopt's checks run the package, not the notebook: no adopt
    other_notebook["code"]["modules"]["notebooks/finetune.ipynb"] = "0" * 16
    assert status.why_stale(other_notebook, now, "96a8b4d608aa") == (
        "notebooks/finetune.ipynb changed: make re-runs it (make adopt checks the package's code alone, not these)"
    )
    other_head = json.loads(json.dumps(now))  # a method's source only: code, which adoption can check
    other_head["settings"]["method"]["head"] = other_head["settings"]["method"]["head"].split(":")[0] + ":0"
    assert status.why_stale(other_head, now, "96a8b4d608aa+dirty") == (
        "code changed since 96a8b4d608 with uncommitted changes: method.head; make re-runs it (no commit to adopt from)"
    )
    # the commit a record stands for: the last adoption's when it stamped this record, else the run's own
    folder = tmp_path / "run"
    folder.mkdir()
    info = dict(code=dict(commit="aaaa", dirty=False))
    assert status.made_at(folder, now, info) == "aaaa"
    paths.adopted_file(folder).write_text(json.dumps([dict(to="bbbb", new_digest=now["digest"])]))
    assert status.made_at(folder, now, info) == "bbbb"
    assert status.made_at(folder, {"digest": "other"}, info) == "aaaa"


def test_time_left_is_sized_by_the_done_runs_of_the_same_kind_and_domain():
    p = get_profile("medium")
    done = [
        dict(kind="FinetuneRun", domain="walker", fps=150.0),
        dict(kind="FinetuneRun", domain="walker", fps=140.0),
        dict(kind="FinetuneRun", domain="jaco", fps=90.0),
        dict(kind="PretrainRun", domain="walker", fps=120.0),
    ]
    assert status.expected_fps(dict(kind="FinetuneRun", domain="jaco"), done, p) == 90.0
    assert status.expected_fps(dict(kind="FinetuneRun", domain="quadruped"), done, p) == 140.0  # any domain's
    assert status.expected_fps(dict(kind="PretrainRun", domain="jaco"), done, p) == 120.0
    assert status.expected_fps(dict(kind="ContrastiveRun", domain="walker"), done, p) == p.resources.frames_per_second
    # a machine's speed drifts: the runs made in this build size what is left, before the committed ones
    here = [
        *done,
        dict(kind="FinetuneRun", domain="jaco", fps=180.0, state="running"),
        dict(kind="FinetuneRun", domain="walker", fps=200.0, state="committed", built="done"),
        dict(kind="PretrainRun", domain="quadruped", fps=170.0, state="done"),
    ]
    assert status.expected_fps(dict(kind="FinetuneRun", domain="jaco"), here, p) == 180.0
    assert status.expected_fps(dict(kind="FinetuneRun", domain="walker"), here, p) == 200.0
    assert status.expected_fps(dict(kind="FinetuneRun", domain="quadruped"), here, p) == 190.0  # made here, any domain
    assert status.expected_fps(dict(kind="PretrainRun", domain="walker"), here, p) == 120.0  # its domain's, committed
    stopped = [*here, dict(kind="ContrastiveRun", domain="walker", fps=150.0, state="committed"),
               dict(kind="ContrastiveRun", domain="walker", fps=80.0, state="interrupted")]  # fmt: skip
    assert status.expected_fps(dict(kind="ContrastiveRun", domain="walker"), stopped, p) == 80.0  # made here, stopped


def test_make_lab_starts_for_root_too():
    out, _ = _make("-n", "lab").communicate(timeout=60)
    line = next(x for x in out.splitlines() if "jupyter lab" in x)
    assert ("--allow-root" in line) == (os.geteuid() == 0), line


def test_make_runs_one_run_per_core_unless_told(tmp_path, monkeypatch):
    mk = tmp_path / "probe.mk"
    mk.write_text("include Makefile\nprobe:\n\t@echo 'flags: $(MAKEFLAGS)'\n")
    cores = len(os.sched_getaffinity(0))  # the cores this process may run on
    monkeypatch.setenv("OMP_NUM_THREADS", "1")  # a shell set up for one-thread runs; plain nproc would say 1
    out, _ = _make("-f", str(mk), "probe", "PROFILE=tiny", f"BUILD={tmp_path}").communicate(timeout=120)
    assert f"-j{cores}" in out, out
    out, _ = _make("-f", str(mk), "-j1", "probe", "PROFILE=tiny", f"BUILD={tmp_path}").communicate(timeout=120)
    assert re.findall(r"-j(\d+)", out) in ([], ["1"]), out  # -j1 as given, never one per core added


def test_an_unknown_target_is_named_and_the_targets_listed(tmp_path):
    make = _make("figure-9", "PROFILE=tiny", f"BUILD={tmp_path}")
    out, _ = make.communicate(timeout=120)
    assert make.returncode != 0
    assert "error: no target 'figure-9'" in out and "make figure-4.2" in out and "make table-A.1" in out, out
    assert "No rule to make target" not in out


def test_status_of_some_figures_sizes_their_time_by_the_runs_done_outside_them(tmp_path):
    """`make status FIGURES=<jaco's parts>` in a build where only walker has run: jaco's time is guessed from
    walker's fine-tunings there, as the whole build's status would, not from the profile's estimate."""
    p = get_profile("tiny")
    walker = next(r for r in registry.all_runs(p, ["figure-4.2"]) if isinstance(r, runs.FinetuneRun))
    walker.folder(tmp_path, p).mkdir(parents=True)
    (walker.folder(tmp_path, p) / "run.json").write_text(json.dumps(dict(frames_per_second=50.0, train_seconds=9.0)))
    runs.target(walker, tmp_path, p).write_text("{}")
    rows, summary = status.status(p, str(tmp_path), figure_ids=["table-A.1-jaco_reach_top_left"])
    assert walker.name not in {r["run"] for r in rows}
    assert "none yet" not in summary and "not measured yet: jaco fine-tunings (guessed from other domains'" in summary
    assert "jaco pretraining (the profile's estimate, 200 fps: none of their kind measured)" in summary
    timed = status.timed_elsewhere(p, str(tmp_path), rows)
    assert [r["run"] for r in timed] == [walker.name]
    fine_tunings = [r for r in rows if r["kind"] == "FinetuneRun"]
    assert status.seconds_left(fine_tunings, [*rows, *timed], p) == pytest.approx(
        sum(r["frames"] for r in fine_tunings) / 50.0
    )
    (figure,) = status.by_figure(p, rows, ["table-A.1-jaco_reach_top_left"], 1, timed)
    assert figure["left_s"] == pytest.approx(status.seconds_left(rows, [*rows, *timed], p))


def test_the_time_left_is_never_less_than_the_longest_chain_of_runs_to_make():
    """Two cores do not halve one run, nor start a fine-tuning before the pretraining it loads: the time left
    is the runs' time shared by the cores, or their longest chain where that is longer."""
    p = get_profile("tiny")

    def row(name, frames, needs=(), state="missing"):
        return dict(run=name, kind="Run", domain="walker", frames=frames, fps=10.0, needs=list(needs), state=state)

    one = [row("a", 600)]
    assert status.time_left(one, one, p, jobs=2) == pytest.approx(60)  # not 30
    chain = [row("pre", 1000), row("ft1", 300, ["pre"]), row("ft2", 200, ["pre"])]
    assert status.time_left(chain, chain, p, jobs=2) == pytest.approx(130)  # pre, then ft1: not 150 / 2
    many = [row("pre", 100), *(row(f"ft{i}", 300, ["pre"]) for i in range(6))]
    assert status.time_left(many, many, p, jobs=2) == pytest.approx(95)  # 1900 frames shared by 2 cores
    done = [row("pre", 1000, state="committed"), row("ft", 300, ["pre"])]
    assert status.time_left(done, done, p, jobs=2) == pytest.approx(30)  # a finished need adds nothing
    assert status.time_left([], [], p, jobs=2) == 0


def test_a_running_runs_speed_is_read_from_its_progress_bar_since_its_last_start(tmp_path):
    """A fresh build's first hour has no run done: the time left is sized by the runs in progress, each at the
    speed of its progress bar's last ten minutes, not by the profile's estimate (3x off for jaco)."""
    p = get_profile("medium")
    pretrain = next(r for r in registry.all_runs(p, ["table-A.1-jaco_reach_top_left"]) if r.needs() == [])
    tgt = runs.target(pretrain, tmp_path, p)
    pretrain.folder(tmp_path, p).mkdir(parents=True)
    log = Path(f"{tgt}.log")
    bar = "pretrain jaco s0:  {:>3}%|█  | {}/300000 [{}<1:02:03, 9.9it/s, eval_return=0.0]"
    # seed frames at first (fast), then an hour later 50 fps over the last ten minutes
    log.write_text("\r".join(bar.format(0, n, t) for n, t in [(4000, "00:10"), (10000, "1:00:00"), (40000, "1:10:00")]))
    assert status.recent_fps(tgt) == pytest.approx(50.0) and status.latest_frame(tgt.parent, tgt) == 40000
    # resumed from its checkpoint: the bar counts frames on from there, its clock from 0
    with open(log, "a") as f:
        f.write("\n" + "\r".join(bar.format(0, n, t) for n, t in [(36000, "00:05"), (36600, "01:05")]))
    assert status.recent_fps(tgt) == pytest.approx(10.0) and status.latest_frame(tgt.parent, tgt) == 36600
    log.write_text(bar.format(0, 36000, "00:05"))  # under a minute of bar: no speed yet
    assert status.recent_fps(tgt) is None
    # just started: its seed frames (no updates) are fast, and only the frames past them measure the machine
    log.write_text("\r".join(bar.format(0, n, t) for n, t in [(1000, "00:05"), (4000, "00:20"), (5200, "01:50")]))
    assert status.recent_fps(tgt, p.seed_frames) == pytest.approx(1200 / 90)
    assert status.recent_fps(tgt) == pytest.approx(4200 / 105)  # counting seed frames: 3x too fast
    log.write_text("\r".join(bar.format(0, n, t) for n, t in [(1000, "00:05"), (4000, "00:20"), (4600, "01:10")]))
    assert status.recent_fps(tgt, p.seed_frames) is None  # under a minute past its seed frames

    log.write_text("\r".join(bar.format(0, n, t) for n, t in [(10000, "1:00:00"), (40000, "1:10:00")]))
    lock = open(launch.lock_path(tgt), "a+")
    fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    lock.write("pid 4242 on here\n")
    lock.flush()
    os.utime(lock.name, (0, 0))  # taken before the log was written: the log is this make's
    try:
        rows, summary = status.status(p, str(tmp_path), jobs=1, figure_ids=["table-A.1-jaco_reach_top_left"])
    finally:
        lock.close()
    row = next(r for r in rows if r["run"] == pretrain.name)
    assert (row["state"], row["frame"], row["fps"]) == ("running", 40000, pytest.approx(50.0))
    assert "none yet" not in summary and summary.endswith(
        "from the frames per second of the runs made in this build (done, running or stopped part-way), else of "
        "those committed; not "
        "measured yet: jaco fine-tunings (the "
        "profile's estimate, 150 fps: none of their kind measured)."
    )
    pretrainings = [r for r in rows if r["kind"] == "PretrainRun"]
    left = sum(r["frames"] - (r.get("frame") or 0) for r in pretrainings) / 50.0
    assert status.seconds_left(pretrainings, rows, p) == pytest.approx(left)
    # stopped part-way (its checkpoint, no process): its last make's bar still sizes the time left
    (pretrain.folder(tmp_path, p) / "checkpoints").mkdir()
    (pretrain.folder(tmp_path, p) / "checkpoints" / "ckpt_40000.pt").write_bytes(b"")
    rows, summary = status.status(p, str(tmp_path), jobs=1, figure_ids=["table-A.1-jaco_reach_top_left"])
    row = next(r for r in rows if r["run"] == pretrain.name)
    assert (row["state"], row["frame"], row["fps"]) == ("interrupted", 40000, pytest.approx(50.0))
    assert status.seconds_left([r for r in rows if r["kind"] == "PretrainRun"], rows, p) == pytest.approx(left)


def test_status_counts_the_committed_runs_current_here_and_only_those(tmp_path, capsys, monkeypatch):
    """A long run's runs outlive their machines in the results store: a committed run made with this checkout's
    code and settings is `committed`, with nothing left to run; one made otherwise is stale, and says why."""
    from fake_results import pretend_made, write_eval_tables, write_run_records, write_snapshots

    from paperlib.commands import keep

    monkeypatch.setenv("PAPERLIB_RESULTS", str(tmp_path / "results"))
    p, part = get_profile("tiny"), "table-A.1-walker_run"
    needed = registry.all_runs(p, [part])
    made, build = tmp_path / "made", str(tmp_path / "build")
    tuned = [r for r in needed if isinstance(r, runs.FinetuneRun)]
    pretend_made(made, p, [part])
    write_eval_tables(tuned, made, p, np.random.default_rng(0))
    write_run_records(tuned, made, p, seconds=12.5)  # 80 fps
    write_snapshots(tuned, made, p)
    keep.keep_all(p, made, lambda _: None)
    older = next(r for r in tuned if r.method == "ddpg")
    f = store.record_file(older, p)
    f.write_text(json.dumps(dict(json.loads(f.read_text()), made_with={"digest": "made by older code"})))
    rows, summary = status.status(p, build, jobs=1, figure_ids=[part])
    by_name = {r["run"]: r for r in rows}
    assert by_name[older.name]["state"] == "stale" and by_name[older.name]["why"].startswith("committed, but ")
    assert {by_name[r.name]["state"] for r in needed if r != older} == {"committed"}
    assert f"{len(needed)} runs: {len(needed) - 1} committed, 1 stale" in summary
    assert status.seconds_left([by_name[needed[0].name]], rows, p) == 0
    # the run committed by older code measures the machine all the same
    timed = status.timed_elsewhere(p, build, [r for r in rows if r["run"] != older.name])
    assert [r["fps"] for r in timed if r["run"] == older.name] == [80.0]
    status.main(["--profile", "tiny", "--build", build, "--figures", part])
    out = capsys.readouterr().out
    assert f"committed    {needed[0].name}  80 fps" in out
    assert f"{part}  {len(needed) - 1} of {len(needed)} done ({len(needed) - 1} committed); about" in out
    # a committed pretraining being made again here (for its snapshots) stays committed, its time to go counted
    pretraining = next(r for r in needed if not r.needs())
    folder = pretraining.folder(build, p)
    (folder / "checkpoints").mkdir(parents=True)
    (folder / "checkpoints" / f"ckpt_{p.pretrain_frames // 2}.pt").write_bytes(b"")
    rows, summary = status.status(p, build, jobs=1, figure_ids=[part])
    row = {r["run"]: r for r in rows}[pretraining.name]
    assert (row["state"], row["built"]) == ("committed", "interrupted") and "being made again here" in row["remake"]
    assert status.seconds_left([row], rows, p) > 0
    (figure,) = status.by_figure(p, rows, [part], jobs=1)
    assert figure["done"] == len(needed) - 1  # the stale ddpg alone is not done
    # ... but no run of this figure still to make loads it (ddpg trains from scratch), so `make <part>` leaves
    # it as it is: neither the summary nor the figure's line counts it, only the stale ddpg's time
    stale = {r["run"]: r for r in rows}[older.name]
    assert older.needs() == [] and "to train again" not in summary, summary
    assert figure["left_s"] == status.time_left([stale], rows, p, 1) > 0


@pytest.mark.parametrize(
    "setting, says",
    [
        ("RUN_THREADS=0", "RUN_THREADS=0: torch threads per run must be a whole number, 1 or more"),
        ("RUN_THREADS=two", "RUN_THREADS=two: torch threads per run must be a whole number, 1 or more"),
        ("LAUNCH=bogus", "LAUNCH=bogus: no command 'bogus' here. LAUNCH is empty (each run here), slurm"),
    ],
)
def test_a_bad_make_variable_is_refused_before_anything_runs(tmp_path, setting, says):
    r = subprocess.run(
        ["make", "--no-print-directory", "all", "PROFILE=tiny", f"BUILD={tmp_path}", setting],
        cwd=Path(__file__).resolve().parents[1],
        capture_output=True,
        text=True,
        timeout=60,
        env={k: v for k, v in os.environ.items() if not k.startswith("MAKE")},
    )
    assert r.returncode != 0 and says in r.stderr, r.stderr
    assert not any(tmp_path.iterdir()), "nothing was written"
