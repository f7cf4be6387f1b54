"""`make keep`: the finished runs of a build folder written into the results store, ready to commit (the store's one writer)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import shutil
import sys
from pathlib import Path

import pandas as pd

from paperlib.experiment.profiles import Profile, get_profile
from paperlib.pipeline import store
from paperlib.pipeline.outputs import read_exactly, write_json, write_table, write_text
from paperlib.pipeline.runs import build_folder, fingerprint_like
from paperlib.pipeline.store import DamagedRecord, folder, read_record, record_file, record_from_build, state
from paperlib.reporting import registry

METRICS_ROWS = 50  # a training summary: about this many rows of the run's metrics, evenly spread, the last kept


def summarise_metrics(metrics: pd.DataFrame, rows: int = METRICS_ROWS) -> pd.DataFrame:
    """About `rows` of a run's training metrics, evenly spread over it, its last row kept."""
    if len(metrics) <= rows:
        return metrics
    step = -(-len(metrics) // rows)
    keep = sorted(set(range(0, len(metrics), step)) | {len(metrics) - 1})
    return metrics.iloc[keep].reset_index(drop=True)


def write_run(run, profile: Profile, record: dict, tables: dict[str, pd.DataFrame | str], into=None) -> Path:
    """Write a run into the store (`into`: another than make's RESULTS): its tables (a DataFrame, or a CSV's
    text kept byte for byte), then its record, last: a folder without a record is no committed run."""
    where = folder(run, profile, into)
    (where / store.RECORD).unlink(missing_ok=True)
    for old in where.glob("*.csv"):
        if old.name not in tables:
            old.unlink()
    write_tables(tables, where)
    write_json(dict(record, tables=list(tables)), where / store.RECORD)
    return where


def tables_from_build(run_folder: Path, names) -> dict[str, pd.DataFrame | str]:
    """What the store keeps of a run's tables: each as its CSV's text, byte for byte, but the training metrics,
    summarised (`summarise_metrics`)."""
    return {
        name: summarise_metrics(read_exactly(run_folder / name))
        if name == "metrics.csv"
        else (run_folder / name).read_text()
        for name in names
    }


def write_tables(tables: dict[str, pd.DataFrame | str], where: Path) -> None:
    for name, table in tables.items():
        if isinstance(table, str):
            write_text(table, where / name)
        else:
            write_table(table, where / name)


def same_making(committed: dict, record: dict) -> bool:
    """Whether a committed record is this making of the run (`record`, from a build): the same record, or the same
    carried on by `make adopt`, which stamps a new `made_with` and keeps the one it was made with as its first
    adoption's `old_digest` (in the store, in the build folder, or in both)."""
    rest = ("tables", "made_with", "adopted")
    return first_made_with(committed) == first_made_with(record) and all(
        committed.get(k) == v for k, v in record.items() if k not in rest
    )


def first_made_with(record: dict) -> str | None:
    """The digest a run was made with: its first adoption's old one if adopted (in the store or in its build
    folder), else its own."""
    adopted = record.get("adopted") or []
    return adopted[0]["old_digest"] if adopted else (record.get("made_with") or {}).get("digest")


def keep(run, build, profile: Profile, into=None) -> str:
    """Put a finished run of `build` into the store (its eval and result tables byte for byte, a summary of its
    metrics, its record). Returns what was done: 'kept', 'already kept' (this making is there, adopted or not),
    'kept as a copy' or 'kept as a replicate' (`keep_other_making`), or 'left': a committed run that is current is
    never replaced by another making (one of other code or settings, or a pretraining made again, whose snapshots
    the committed fine-tunings did not load: it is added beside it instead, where it may be); delete its folder
    first to replace it. A run whose files are damaged or incomplete is a ValueError that names what is wrong."""
    record = record_from_build(run, build, profile)
    other = store.trained_as_asked(run, build, profile)
    if other:  # the pipeline's code is outside a run's fingerprint: what the training read is checked here
        raise ValueError(f"its run.json says it trained with other settings than its made_with.json names ({other})")
    result = store.RESULT[store.kind_of(run)]
    if result and result not in record["tables"]:
        raise ValueError(f"its {result} is not in {run.folder(build, profile)}: make the run again")
    try:
        there = read_record(run, profile, into)
    except DamagedRecord:
        there = None  # a damaged committed run is replaced by a whole one
    current_there = there is not None and state(run, profile, into)[0] == "current"  # judged once
    same = there is not None and same_making(there, record)
    if same:
        made_with_now = fingerprint_like(run, profile, record["made_with"])["digest"]
        if current_there or record["made_with"]["digest"] != made_with_now:
            return "already kept"
        # else the build's own adoption carried this making to the current code, and the store's did not
    if current_there and store.kind_of(run) == "pretrain":
        return keep_other_making(run, build, profile, there, record, into)
    if current_there:
        return "left"
    if same and there.get(store.MAKINGS):  # its adoption, carried: so are they
        record = dict(record, **{store.MAKINGS: there[store.MAKINGS]})
    else:  # another making replaces it: the other makings of the one replaced go with it
        shutil.rmtree(store.folder(run, profile, into) / store.MAKINGS, ignore_errors=True)
    write_run(run, profile, record, tables_from_build(run.folder(build, profile), record["tables"]), into)
    return "kept"


def keep_other_making(run, build, profile: Profile, committed: dict, record: dict, into=None) -> str:
    """A pretraining made again beside its current committed making (`store.making_built`). A copy, or a
    replicate of code and settings the committed making stands for, is 'kept as' what it is: its tables under
    `makings/<its snapshots digest>/` and an entry appended to the committed record, so that the fine-tunings
    made from it here are current against the store and say which making they loaded. The committed snapshots
    themselves, or other weights from other code or settings: 'left'."""
    folder = run.folder(build, profile)
    kind, here = store.making_built(run, folder, committed, profile)
    if kind not in ("copy", "replicate"):
        return "left"
    if here in store.makings(committed):
        return "already kept"
    keys = ("made_with", "settings_digest", "commit", "dirty", "machines", "wall_s", "fps", "finished", "tables")
    entry = dict(snapshots=here, kind=kind, **{k: record[k] for k in (*keys, "batched") if k in record})
    where = store.making_folder(run, profile, here, into)
    where.mkdir(parents=True, exist_ok=True)
    write_tables(tables_from_build(folder, record["tables"]), where)
    committed_file = record_file(run, profile, into)
    whole = json.loads(committed_file.read_text())
    whole[store.MAKINGS] = [*(whole.get(store.MAKINGS) or []), entry]
    write_json(whole, committed_file)
    return f"kept as a {kind}"


def making_words(kind: str, here: str, committed: dict, build) -> str:
    """What a pretraining built in `build` is beside its committed making (`store.making_built`), in words."""
    kept = " the store keeps" if here in store.makings(committed) else ", not in the store yet: make keep adds it"
    return {
        "not built": f"its snapshots are not in {build}: nothing here loads them",
        "committed": f"its snapshots are the committed ones, {here}: a copy",
        "copy": f"its snapshots, {here}, hold the committed weights under another code stamp: a copy{kept}",
        "replicate": f"its snapshots, {here}, are other weights from the same code and settings: a replicate{kept}",
        "other": f"its snapshots, {here}, are not the committed ones, {committed.get('snapshots')}, and other code "
        f"or settings made it: the fine-tunings made from them in {build} are stale against the store",
    }[kind]


def stamp_adopted(run, profile: Profile, entry: dict, new_fingerprint: dict, into=None) -> None:
    """`make adopt` for a committed run: its record now says it is made with the new code, the adoption
    (with its check) appended to its history."""
    f = record_file(run, profile, into)
    record = json.loads(f.read_text())
    record["adopted"] = [*(record.get("adopted") or []), entry]
    record["made_with"] = new_fingerprint
    write_json(record, f)


def seeds_in(profile: Profile, build) -> tuple[int, ...]:
    """The profile's seeds and those of every run folder in `build` (a long run may make seeds beyond the
    profile's: a run's seed is its own, the profile's seeds choose what figures draw)."""
    found = {
        int(m.group(1))
        for f in (Path(build) / profile.name).rglob("seed*")
        if (m := re.fullmatch(r"seed(\d+)", f.name))
    }
    return tuple(sorted(found | set(profile.seeds)))


def keep_all(profile: Profile, build, log=print) -> dict[str, list]:
    """Every run of the profile that `build` holds finished, of any seed, into the store; the runs by what was
    done."""
    build = build_folder(build)
    if not (Path(build) / profile.name).is_dir():
        raise ValueError(f"{build} holds no runs of profile {profile.name} (no folder {Path(build) / profile.name})")
    done: dict[str, list] = {}
    runs = registry.all_runs(dataclasses.replace(profile, seeds=seeds_in(profile, build)))
    # pretrainings first: another making of one is kept before the fine-tunings made from it
    for run in sorted(runs, key=lambda r: bool(r.needs())):
        if store.finished_in(run, build, profile):
            try:
                what = keep(run, build, profile)
            except ValueError as damaged:  # named; the other runs are still kept
                done.setdefault("not kept", []).append(run)
                log(f"not kept {run.name}: {damaged}")
                continue
            done.setdefault(what, []).append(run)
            if what == "already kept":
                continue
            state, why, committed = store.judge(run, profile)
            about = ""
            if what != "kept" and (committed or {}).get("snapshots"):  # a pretraining made again beside its own
                about = making_words(
                    *store.making_built(run, run.folder(build, profile), committed, profile), committed, build
                )
            if what.startswith("kept as a"):
                log(f"{what} {run.name}  ({about}; the fine-tunings made from them here are current)")
            else:
                not_current = "" if state == "current" else f"  (not current here: {why})"
                log(f"{what:<6} {run.name}{not_current}" + (f"  ({about})" if about else ""))
    counts = ", ".join(f"{len(v)} {k}" for k, v in done.items()) or "no finished run"
    log(
        f"{build}: {counts}, into {store.root() / profile.name}"
        + (": commit it" if any(what.startswith("kept") for what in done) else "")
    )
    return done


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--profile", required=True)
    ap.add_argument("--build", default="build", help="the build folder whose finished runs to keep")
    args = ap.parse_args(argv)
    try:
        profile = get_profile(args.profile)
        if profile.name == "tiny" and store.root() == store.REPOSITORY / "results":
            raise ValueError(
                "the tiny profile's runs mean nothing and are never committed (RESULTS=<folder> for a test)"
            )
        if keep_all(profile, args.build).get("not kept"):
            return 1
    except ValueError as e:
        print(f"error: nothing more kept: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
