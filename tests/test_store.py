"""The results store: a committed run stands for a made one while current, is stale otherwise, and is refused when damaged."""

import dataclasses
import json
import shutil

import numpy as np
import pandas as pd
import pytest
from fake_results import pretend_made, write_eval_tables, write_run_records, write_snapshots

from paperlib.commands import dag, keep, status
from paperlib.experiment import methods
from paperlib.experiment.profiles import get_profile
from paperlib.pipeline import paths, store
from paperlib.pipeline.runs import target
from paperlib.reporting import registry

P = get_profile("tiny")


@pytest.fixture
def results(tmp_path, monkeypatch):
    """An empty store of the test's own, as make's RESULTS=<folder> sets it."""
    folder = tmp_path / "results"
    monkeypatch.setenv("PAPERLIB_RESULTS", str(folder))
    return folder


def finish(build, figure_ids, rng=None, profile=P):
    """The figures' runs finished in `build` as make leaves them (made with this code), with made-up results."""
    rng = rng or np.random.default_rng(0)
    runs = registry.all_runs(profile, figure_ids)
    tuned = [r for r in runs if hasattr(r, "budget")]
    pretend_made(build, profile, figure_ids)
    write_eval_tables(tuned, build, profile, rng)
    write_run_records(tuned, build, profile)
    write_snapshots(tuned, build, profile)
    for r in runs:  # a training log of 120 rows, as training writes one
        pd.DataFrame(dict(frame=np.arange(120) * 10, critic_loss=rng.normal(size=120))).to_csv(
            r.folder(build, profile) / "metrics.csv", index=False
        )
    return runs


def figure_deps(build, figure_id) -> list[str]:
    """The prerequisites of a figure's rule in the generated Makefile, its fingerprint file aside."""
    rules = dag.makefile(P, str(build))
    tgt = str(registry.get_figure(figure_id).target(build, P))
    line = next(x for x in rules.splitlines() if x.startswith(f"{tgt}: ") and " | notebooks/" in x)
    return [d for d in line.split(":", 1)[1].split("|")[0].split() if not d.endswith("fingerprint.json")]


def test_a_kept_run_is_drawn_from_the_store_without_its_build_folder(tmp_path, results):
    build = tmp_path / "build"
    runs = finish(build, ["figure-4.2"])
    said = []
    done = keep.keep_all(P, build, said.append)
    assert len(done["kept"]) == len(runs) and "commit it" in said[-1]
    tuned = next(r for r in runs if getattr(r, "method", "") == "same")
    kept = store.folder(tuned, P)
    assert (kept / "eval.csv").read_bytes() == tuned.eval_table(build, P).read_bytes(), "eval curve byte for byte"
    summary = pd.read_csv(kept / "metrics.csv")
    assert len(summary) <= keep.METRICS_ROWS + 1 and summary["frame"].iloc[-1] == 1190, "a summary, its last row"
    record = json.loads((kept / "record.json").read_text())
    assert record["made_with"]["digest"] == tuned.fingerprint(P)["digest"] and record["seed"] == 0
    assert (
        record["pretraining_snapshots"]
        == json.loads(store.record_file(tuned.pretraining(), P).read_text())["snapshots"]
        != "not built"
    ), "a fine-tuning records the snapshots it loaded"
    assert record["fps"] and record["machines"] and record["finished"]
    assert keep.keep_all(P, build, said.append) == {"already kept": runs}

    shutil.rmtree(build)  # the machine is gone: the store alone remains
    fresh = tmp_path / "fresh"
    assert figure_deps(fresh, "figure-4.2") == [
        str(store.record_file(r, P)) for r in registry.get_figure_runs("figure-4.2", P)
    ]
    data = registry.figure_inputs("figure-4.2", P, fresh)
    assert len(data.curves) == 2 * len(registry.get_figure_runs("figure-4.2", P))
    assert set(data.provenance["source"]) == {"committed"} and data.provenance["fps"].notna().all()

    # a fine-tuning still to make from the committed pretraining's earlier snapshot: the store keeps no
    # snapshot, so make trains the pretraining again first, and status counts its time and says so
    rows, summary = status.status(P, str(fresh), jobs=1, figure_ids=["figure-pretraining"])
    by_name = {r["run"]: r for r in rows}
    pretraining = tuned.pretraining()
    assert by_name[pretraining.name]["state"] == "committed" and "which the store does not keep" in by_name[
        pretraining.name
    ].get("remake", ""), by_name[pretraining.name]
    assert "1 committed pretraining to train again here" in summary, summary
    to_go = [r for r in rows if r["state"] not in ("committed", "done")]
    assert status.seconds_left(rows, rows, P) > status.seconds_left(to_go, rows, P) > 0
    rows, summary = status.status(P, str(fresh), jobs=1, figure_ids=["figure-4.2"])  # all committed: nothing to train
    assert not any(r.get("remake") for r in rows) and "to train again" not in summary
    # over every figure, the pretraining's time counts where a run still to make loads it, not in figure 4.2
    rows, _ = status.status(P, str(fresh), jobs=1)
    figures = {f["figure"]: f for f in status.by_figure(P, rows, jobs=1)}
    assert {r["run"]: r for r in rows}[pretraining.name].get("remake")
    assert figures["figure-4.2"]["left_s"] == 0 < figures["figure-pretraining"]["left_s"]


def test_a_committed_run_of_other_code_or_settings_is_stale_and_made_again(tmp_path, results):
    build = tmp_path / "build"
    runs = finish(build, ["figure-4.2"])
    keep.keep_all(P, build, lambda _: None)
    ddpg = next(r for r in runs if getattr(r, "method", "") == "ddpg")
    f = store.record_file(ddpg, P)
    record = json.loads(f.read_text())
    record["made_with"]["settings"]["eval_every"] = 123
    record["made_with"]["digest"] = "another digest"
    f.write_text(json.dumps(record))
    state, why = store.state(ddpg, P)
    assert state == "stale" and "settings changed: eval_every: 123 then, 500 now" in why
    deps = figure_deps(tmp_path / "fresh", "figure-4.2")
    assert str(target(ddpg, tmp_path / "fresh", P)) in deps, "make re-makes it"
    assert sum(d.endswith("record.json") for d in deps) == len(deps) - 1, "and only it"
    # a fine-tuning on a pretraining made again with other weights is stale too
    same = next(r for r in runs if getattr(r, "method", "") == "same")
    pre = store.record_file(same.pretraining(), P)
    pre.write_text(json.dumps(dict(json.loads(pre.read_text()), snapshots="0123456789abcdef")))
    state, why = store.state(same, P)
    assert state == "stale" and "and pretrain walker seed 0 in the store has 0123456789abcdef" in why


@pytest.mark.parametrize(
    "damage, says",
    [
        (lambda f: f.write_text("{not json"), "not a readable record"),
        (lambda f: f.write_text(json.dumps({"run": "x"})), "no kind, seed, frames, made_with, tables"),
        (lambda f: (f.parent / "eval.csv").unlink(), "its eval.csv is missing or unreadable"),
        (
            lambda f: (f.parent / "eval.csv").write_text(
                "\n".join((f.parent / "eval.csv").read_text().splitlines()[:2]) + "\n"
            ),
            "its eval.csv stops at frame 0 of 1,000: a partial run",
        ),
    ],
)
def test_a_damaged_or_partial_committed_run_is_refused_naming_its_file(tmp_path, results, damage, says):
    build = tmp_path / "build"
    runs = finish(build, ["figure-4.2"])
    keep.keep_all(P, build, lambda _: None)
    ddpg = next(r for r in runs if getattr(r, "method", "") == "ddpg")
    damage(store.record_file(ddpg, P))
    with pytest.raises(store.DamagedRecord, match=says) as refused:
        dag.makefile(P, str(tmp_path / "fresh"))  # make's DAG: refused before any run starts
    assert str(store.record_file(ddpg, P)) in str(refused.value) and "git checkout --" in str(refused.value)


def test_a_new_method_is_compared_against_committed_baselines_and_only_its_runs_are_made(
    tmp_path, results, monkeypatch
):
    build = tmp_path / "build"
    finish(build, ["figure-4.2"])
    keep.keep_all(P, build, lambda _: None)
    shutil.rmtree(build)
    new = dataclasses.replace(methods.METHODS["same"], name="same_again", label="same, again")
    monkeypatch.setitem(methods.METHODS, "same_again", new)
    fresh = tmp_path / "fresh"
    to_make = [d for d in figure_deps(fresh, "figure-4.2") if not d.endswith("record.json")]
    assert to_make == [
        str(target(r, fresh, P)) for r in registry.get_figure_runs("figure-4.2", P) if r.method == "same_again"
    ]
    assert len(to_make) == len(P.seeds)


def test_keep_leaves_a_current_committed_run_and_replaces_a_stale_one(tmp_path, results, monkeypatch):
    build = tmp_path / "build"
    runs = finish(build, ["figure-4.2"])
    keep.keep_all(P, build, lambda _: None)
    ddpg = next(r for r in runs if getattr(r, "method", "") == "ddpg")
    run_json = ddpg.folder(build, P) / "run.json"
    run_json.write_text(json.dumps(dict(json.loads(run_json.read_text()), frames_per_second=1.0)))  # made again
    assert keep.keep(ddpg, build, P) == "left", "a current committed run is not replaced by another making"
    f = store.record_file(ddpg, P)
    f.write_text(json.dumps(dict(json.loads(f.read_text()), made_with={"digest": "old code"})))
    assert keep.keep(ddpg, build, P) == "kept" and store.is_current(ddpg, P)
    assert json.loads(f.read_text())["fps"] == 1.0
    # that making carried to later code by make adopt, and the code moved on again: neither the committed record
    # nor the build's is current, but the committed one is this making, adopted, and stays as it is
    made = json.loads(f.read_text())["made_with"]["digest"]
    entry = dict(old_digest=made, new_digest="later code", to="0" * 40)
    keep.stamp_adopted(ddpg, P, entry, {"digest": "later code"})
    real = store.fingerprint_like

    def even_later(run, profile, like):
        return dict(real(run, profile, like), digest="even later code")

    with monkeypatch.context() as m:
        m.setattr(keep, "fingerprint_like", even_later)
        m.setattr(store, "fingerprint_like", even_later)
        assert keep.keep(ddpg, build, P) == "already kept" and json.loads(f.read_text())["adopted"]
        assert not store.is_current(ddpg, P)

    # a pretraining made again beside its committed one is left, saying whether its snapshots are the
    # committed ones (what the fine-tunings made from them here need to be current against the store)
    pretraining = next(r for r in runs if not hasattr(r, "budget"))
    run_json = pretraining.folder(build, P) / "run.json"
    run_json.write_text(json.dumps(dict(json.loads(run_json.read_text()), frames_per_second=2.0)))
    said = []
    keep.keep_all(P, build, said.append)
    (line,) = [x for x in said if pretraining.name in x]
    assert line.startswith("left") and "its snapshots are the committed ones" in line and "a copy" in line, line
    write_snapshots(runs, build, P, lambda r: {"w": 7})  # other weights, and made by other code: no replicate
    made_with = paths.made_with_file(pretraining.folder(build, P))
    made_with.write_text(json.dumps(dict(json.loads(made_with.read_text()), digest="other code")))
    tuned = next(r for r in runs if getattr(r, "method", "") == "same")
    shutil.rmtree(store.folder(tuned, P))  # one of its fine-tunings, made from it and not in the store yet
    said = []
    keep.keep_all(P, build, said.append)
    (line,) = [x for x in said if x.startswith(f"left   {pretraining.name}")]
    assert "are not the committed ones" in line and "stale against the store" in line, line
    assert not store.read_record(pretraining, P).get("replicates")
    assert any(x.startswith(f"kept   {tuned.name}") and "not current here" in x for x in said), said
    state, why = store.state(tuned, P)
    assert state == "stale" and "it loaded snapshots" in why, why
    for frame in P.snapshot_frames:  # and one whose snapshots are gone: nothing here can load them
        pretraining.snapshot(build, P, frame).unlink()
    said = []
    keep.keep_all(P, build, said.append)
    (line,) = [x for x in said if pretraining.name in x]
    assert "its snapshots are not in" in line and "replicate" not in line, line


def test_a_pretraining_made_again_with_other_weights_is_kept_as_a_replicate(tmp_path, results, monkeypatch):
    """Made again by the same code and settings, a pretraining whose weights came out otherwise (arithmetic that
    rounds otherwise) is another draw of the same experiment: the store keeps it beside the committed making, and
    a fine-tuning made from it is current and says which making it loaded. The committed fine-tunings stay."""
    build = tmp_path / "build"
    runs = finish(build, ["table-A.1-walker_run"])
    keep.keep_all(P, build, lambda _: None)
    pretraining = next(r for r in runs if not r.needs())
    tuned, other = [r for r in runs if getattr(r, "method", "") in ("same", "urlb_diayn") and r.seed == 0]
    committed = store.read_record(pretraining, P)["snapshots"]
    shutil.rmtree(store.folder(tuned, P))  # a fine-tuning the store has no making of yet
    write_snapshots(runs, build, P, lambda r: {"w": 7})  # other weights, which the build's fine-tunings load

    def making_here():
        rows, _ = status.survey(P, str(build), ["table-A.1-walker_run"])
        return next(r for r in rows if r["run"] == pretraining.name).get("making_here", "")

    assert "a replicate" in making_here() and "make keep adds it" in making_here()
    said = []
    keep.keep_all(P, build, said.append)
    assert "a replicate the store keeps" in making_here()
    (line,) = [x for x in said if pretraining.name in x and "seed 0" in x]
    assert line.startswith("kept as a replicate") and "commit it" in said[-1], said
    record = store.read_record(pretraining, P)
    (replicate,) = record["makings"]
    assert replicate["kind"] == "replicate"
    assert record["snapshots"] == committed != replicate["snapshots"]
    assert (store.making_folder(pretraining, P, replicate["snapshots"]) / "metrics.csv").exists()
    tuned_record = store.current_record(tuned, P)
    assert tuned_record and store.loaded_making(tuned, tuned_record, P) == replicate
    other_record = store.current_record(other, P)  # made from the committed making: left as it was
    assert other_record and store.loaded_making(other, other_record, P) is None
    assert other_record["pretraining_snapshots"] == committed
    rows = registry.provenance_of([tuned, other], build, P).set_index("run")["pretraining"]
    assert replicate["snapshots"] in rows[tuned.name] and "loaded a replicate" in rows[tuned.name]
    assert pd.isna(rows[other.name])
    keep.keep_all(P, build, lambda _: None)  # kept once
    assert len(store.read_record(pretraining, P)["makings"]) == 1
    # a replicate made by code the committed making never stood for: what was made from it is not current
    f = store.record_file(pretraining, P)
    whole = json.loads(f.read_text())
    f.write_text(
        json.dumps(dict(whole, makings=[dict(replicate, made_with=dict(replicate["made_with"], digest="other code"))]))
    )
    state, why = store.state(tuned, P)
    assert state == "stale" and "made by other code or settings" in why, why
    f.write_text(json.dumps(whole))
    assert store.is_current(tuned, P)
    # the code moves on and make adopt carries the committed makings over: the replicate rides with its record
    real = store.fingerprint_like

    def later(run, profile, like):
        return dict(real(run, profile, like), digest="later code")

    with monkeypatch.context() as m:
        m.setattr(store, "fingerprint_like", later)
        assert not store.is_current(tuned, P)
        for r in (pretraining, tuned):
            made = store.read_record(r, P)["made_with"]["digest"]
            keep.stamp_adopted(
                r, P, dict(old_digest=made, new_digest="later code", to="0" * 40), {"digest": "later code"}
            )
        assert store.is_current(tuned, P), store.state(tuned, P)
    f.write_text(json.dumps(whole))
    f.write_text(json.dumps(dict(whole, makings=[dict(replicate, snapshots=committed)])))
    with pytest.raises(store.DamagedRecord, match="its own snapshots digest"):
        store.read_record(pretraining, P)
    f.write_text(json.dumps(whole))
    (store.making_folder(pretraining, P, replicate["snapshots"]) / "metrics.csv").unlink()
    with pytest.raises(store.DamagedRecord, match=f"other making {replicate['snapshots']}'s metrics.csv is missing"):
        store.read_record(pretraining, P)
    # replaced by another making (its committed record damaged, say), it takes its other makings with it
    keep.keep_all(P, build, lambda _: None)
    record = store.read_record(pretraining, P)
    assert record["snapshots"] == replicate["snapshots"] and not record.get("makings")
    assert not (store.folder(pretraining, P) / "makings").exists()


def test_a_pretraining_made_again_as_a_batched_member_is_a_replicate_too(tmp_path, results):
    """A batched member is a replicate of its single run (its own fingerprint, both current): made again as one
    beside a committed single making, it is kept as a replicate, which the fine-tunings made from it are current
    with, and its entry says it was batched."""
    build = tmp_path / "build"
    runs = finish(build, ["table-A.1-walker_run"])
    keep.keep_all(P, build, lambda _: None)
    pretraining = next(r for r in runs if not r.needs() and r.seed == 0)
    tuned = next(r for r in runs if getattr(r, "method", "") == "same" and r.seed == 0)
    shutil.rmtree(store.folder(tuned, P))
    write_snapshots(runs, build, P, lambda r: {"w": 7})
    paths.made_with_file(pretraining.folder(build, P)).write_text(json.dumps(pretraining.batched_fingerprint(P)))
    run_json = pretraining.folder(build, P) / "run.json"
    run_json.write_text(json.dumps(dict(json.loads(run_json.read_text()), batched=dict(seeds=[0], member=0))))
    keep.keep_all(P, build, lambda _: None)
    (replicate,) = store.read_record(pretraining, P)["makings"]
    assert (
        replicate["kind"] == "replicate"
        and replicate["batched"]["seeds"] == [0]
        and replicate["made_with"] == pretraining.batched_fingerprint(P)
    )
    assert store.is_current(tuned, P), store.state(tuned, P)


def test_a_pretraining_made_again_by_other_code_with_the_same_weights_is_kept_as_a_copy(tmp_path, results):
    """Training stamps each snapshot with the digest of the code that wrote it, so a pretraining made again by
    adopted code has other snapshot files though its weights are the committed ones, bit for bit: stamped as the
    committed making was, its snapshots have the committed digest. It is kept as a copy, whatever made it, and
    the fine-tunings made from it are current; other weights under another stamp are no copy."""
    build = tmp_path / "build"
    runs = finish(build, ["table-A.1-walker_run"])
    pretraining = next(r for r in runs if not r.needs() and r.seed == 0)
    tuned = next(r for r in runs if getattr(r, "method", "") == "same" and r.seed == 0)
    run_json = pretraining.folder(build, P) / "run.json"

    def made_by(stamp, content=lambda r: {}):  # training's stamp, in the snapshots and in run.json alike
        write_snapshots(runs, build, P, lambda r: {"fingerprint": stamp} | content(r))
        run_json.write_text(json.dumps(dict(json.loads(run_json.read_text()), fingerprint={"digest": stamp})))

    made_by("old code")
    keep.keep_all(P, build, lambda _: None)
    committed = store.read_record(pretraining, P)
    assert committed["settings_digest"] == "old code"
    shutil.rmtree(store.folder(tuned, P))
    made_by("new code")  # the same weights, under the new code's stamp; and made by other code altogether
    made_with = paths.made_with_file(pretraining.folder(build, P))
    made_with.write_text(json.dumps(dict(json.loads(made_with.read_text()), digest="other code")))
    here = store.snapshots_digest(pretraining.folder(build, P), P.snapshot_frames)
    assert here != committed["snapshots"]
    assert store.snapshots_digest(pretraining.folder(build, P), P.snapshot_frames, "old code") == committed["snapshots"]
    said = []
    keep.keep_all(P, build, said.append)
    assert any(x.startswith(f"kept as a copy {pretraining.name}") for x in said), said
    (copy,) = store.read_record(pretraining, P)["makings"]
    assert (copy["kind"], copy["snapshots"], copy["settings_digest"]) == ("copy", here, "new code")
    assert store.is_current(tuned, P), store.state(tuned, P)
    rows = registry.provenance_of([tuned], build, P).set_index("run")["pretraining"]
    assert "loaded a copy" in rows[tuned.name] and here in rows[tuned.name]
    # other weights under another stamp, from other code: neither copy nor replicate
    shutil.rmtree(store.folder(tuned, P))
    shutil.rmtree(store.folder(pretraining, P) / "makings")
    f = store.record_file(pretraining, P)
    f.write_text(json.dumps(committed))
    made_by("new code", lambda r: {"w": 7})
    said = []
    keep.keep_all(P, build, said.append)
    assert any(x.startswith(f"left   {pretraining.name}") for x in said), said
    assert not store.read_record(pretraining, P).get("makings") and not store.is_current(tuned, P)


def test_a_remade_pretraining_with_the_same_weights_has_the_same_snapshots_digest(tmp_path):
    """Training writes a snapshot through a temporary file whose name torch puts in the zip: not in the digest."""
    runs = registry.get_figure_runs("table-A.1-walker_run", P)
    pretraining = runs[0].needs()[0]
    digests = []
    for build, content in (("a", {}), ("b", {}), ("c", {"w": 1})):  # c: other weights
        write_snapshots(runs, tmp_path / build, P, lambda r, content=content: content)
        digests.append(store.snapshots_digest(pretraining.folder(tmp_path / build, P), P.snapshot_frames))
    files = [pretraining.snapshot(tmp_path / b, P) for b in "ab"]
    assert files[0].read_bytes() != files[1].read_bytes()  # the temporary file's name is in the zip
    assert digests[0] == digests[1] != digests[2] and all(len(d) == 16 for d in digests)
    files[0].unlink()
    assert store.snapshots_digest(pretraining.folder(tmp_path / "a", P), P.snapshot_frames) == "not built"


def test_keep_takes_a_long_runs_seeds_beyond_the_profiles(tmp_path, results):
    """A long run makes seeds the profile does not draw yet: they are kept all the same, current, and drawn
    once the profile's seeds include them."""
    more = dataclasses.replace(P, seeds=(0, 1))
    build = tmp_path / "build"
    runs = finish(build, ["figure-4.2"], profile=more)
    done = keep.keep_all(P, build, lambda _: None)
    assert {r.seed for r in done["kept"]} == {0, 1} and len(done["kept"]) == len(runs)
    assert all(store.is_current(r, P) for r in runs if r.seed == 1)


def test_a_fine_tuning_whose_pretraining_was_made_again_since_is_kept_stale(tmp_path, results):
    """The snapshots a fine-tuning records are those it loaded (run.json's sha256 of the file), not whatever its
    pretraining's folder holds when it is kept: made again in between, the pretraining's new snapshots would
    otherwise pass for what the old fine-tuning learned from, and it for current."""
    import torch

    build = tmp_path / "build"
    runs = finish(build, ["table-A.1-walker_run"])
    tuned = next(r for r in runs if getattr(r, "method", "") == "same")
    loaded = tuned.pretraining().snapshot(build, P, tuned.snapshot_frame)
    torch.save({"w": torch.ones(4)}, loaded)  # the pretraining made again; the fine-tuning not yet
    keep.keep_all(P, build, lambda line: None)
    record = json.loads(store.record_file(tuned, P).read_text())
    assert record["pretraining_snapshots"] == "made again since"
    state, why = store.state(tuned, P)
    assert state == "stale" and "made again since" in why, why
    assert store.state(tuned.pretraining(), P)[0] == "current", "the pretraining itself is current"


def test_adopt_stamps_only_the_committed_making_it_checked(tmp_path, results):
    """A committed run replaced while adoption's checks ran (`make keep` of another making) is left as it is,
    and named: what was checked is the making that was there before."""
    from paperlib.commands import adopt

    build = tmp_path / "build"
    runs = [r for r in finish(build, ["table-A.1-walker_run"]) if hasattr(r, "budget")][:2]
    keep.keep_all(P, build, lambda line: None)
    old_fp, new_fp = {}, {}
    for r in runs:
        key, made = str(r.folder("", P)), json.loads(store.record_file(r, P).read_text())["made_with"]
        old_fp[key], new_fp[key] = dict(single=made), dict(single=dict(made, digest="new code"))
    replaced = store.record_file(runs[1], P)
    record = json.loads(replaced.read_text())
    replaced.write_text(json.dumps(dict(record, made_with=dict(record["made_with"], digest="another making"))))
    said = []
    stamped = adopt.stamp(
        [adopt.Adoptable(r, "store") for r in runs], P, build, "a" * 40, "b" * 40, old_fp, new_fp,
        {adopt.check_of(r): {"check": "c"} for r in runs}, said.append,
    )  # fmt: skip
    assert stamped == [adopt.Adoptable(runs[0], "store")]
    assert json.loads(store.record_file(runs[0], P).read_text())["made_with"]["digest"] == "new code"
    assert json.loads(replaced.read_text())["made_with"]["digest"] == "another making"
    assert "adopted 1 runs" in said[0] and f"{runs[1].name} (its committed record changed" in said[0], said[0]


def test_a_making_adopted_in_the_build_or_in_both_places_is_the_same_making(tmp_path, results):
    """`make adopt` stamps a run where it finds it, the build or the store: keep knows the making by the digest
    it was first made with. Adopted in both it is 'already kept'; adopted in the build alone to the current code,
    its record replaces the committed one, which is stale."""
    from paperlib.pipeline import paths

    build = tmp_path / "build"
    runs = finish(build, ["table-A.1-walker_run"])
    tuned = next(r for r in runs if getattr(r, "method", "") == "ddpg")
    keep.keep_all(P, build, lambda line: None)
    committed = store.record_file(tuned, P)
    current = json.loads(committed.read_text())["made_with"]
    entry = dict(old_digest="older code", new_digest=current["digest"], to="0" * 40)
    paths.adopted_file(tuned.folder(build, P)).write_text(json.dumps([entry]))  # adopted in the build
    record = json.loads(committed.read_text())
    committed.write_text(json.dumps(dict(record, adopted=[entry])))  # and in the store
    assert keep.keep(tuned, build, P) == "already kept"

    committed.write_text(json.dumps(dict(record, made_with=dict(current, digest="older code"))))  # not in the store
    assert store.state(tuned, P)[0] == "stale"
    assert keep.keep(tuned, build, P) == "kept"
    assert store.state(tuned, P)[0] == "current" and json.loads(committed.read_text())["adopted"] == [entry]


def test_a_damaged_or_incomplete_run_in_the_build_is_named_and_the_others_kept(tmp_path, results):
    """A run.json cut short, or a fine-tuning whose eval table is gone: keep names the run and the file, keeps
    every other run, and says it did not keep them all; status names the damaged file and counts the rest."""
    build = tmp_path / "build"
    runs = finish(build, ["table-A.1-walker_run"])
    damaged, emptied, other = [r for r in runs if hasattr(r, "budget")][:3]
    (damaged.folder(build, P) / "run.json").write_text('{"train_seconds": 6')  # cut short
    emptied.eval_table(build, P).unlink()
    info, asked = (json.loads((other.folder(build, P) / f).read_text()) for f in ("run.json", "made_with.json"))
    trained = json.loads(json.dumps(asked["settings"]))
    trained["agent"]["lr"] = 1.0  # the run read other settings than make asked for
    (other.folder(build, P) / "run.json").write_text(json.dumps(dict(info, fingerprint=dict(settings=trained))))
    said = []
    done = keep.keep_all(P, build, said.append)
    assert sorted(r.name for r in done["not kept"]) == sorted([damaged.name, emptied.name, other.name])
    assert len(done["kept"]) == len(runs) - 3
    assert any(line.startswith(f"not kept {other.name}: its run.json says it trained with other settings") and
               "agent.lr: 1.0 then" in line for line in said), said  # fmt: skip
    assert any(line.startswith(f"not kept {damaged.name}") and "run.json is damaged" in line for line in said), said
    assert any(line.startswith(f"not kept {emptied.name}") and "its eval.csv is not in" in line for line in said)
    assert not store.record_file(emptied, P).exists(), "no damaged record written"
    row = status.run_state(damaged, build, P)
    assert row["state"] == "stale" and "run.json is damaged" in row["why"], row


def test_a_fine_tuning_on_a_pretraining_stale_in_the_build_is_stale_though_the_store_has_it(tmp_path, results):
    """make re-makes a pretraining that is stale in its build, then the fine-tunings that load it, whatever the
    store holds: status says so, not 'done'."""
    from paperlib.pipeline import paths

    build = tmp_path / "build"
    runs = finish(build, ["table-A.1-walker_run"])
    keep.keep_all(P, build, lambda line: None)
    pretraining = next(r for r in runs if not hasattr(r, "budget"))
    made = paths.made_with_file(pretraining.folder(build, P))
    made.write_text(json.dumps(dict(json.loads(made.read_text()), digest="older code")))
    for r in [r for r in runs if hasattr(r, "budget") and r.needs()]:
        store.record_file(r, P).unlink()  # the fine-tunings made here only
    rows, _ = status.survey(P, str(build), ["table-A.1-walker_run"])
    by_run = {row["run"]: row for row in rows}
    assert by_run[pretraining.name]["state"] == "committed"
    tuned = next(r for r in runs if getattr(r, "method", "") == "same")
    assert by_run[tuned.name]["state"] == "stale" and "is stale here" in by_run[tuned.name]["why"], by_run[tuned.name]
