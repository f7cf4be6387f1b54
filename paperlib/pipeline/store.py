"""The results store: each finished run as a few small committed files under results/<profile>/, and whether it is current."""

from __future__ import annotations

import datetime as dt
import hashlib
import io
import json
import os
import zipfile
from pathlib import Path

import pandas as pd

from paperlib.experiment.profiles import Profile
from paperlib.experiment.settings import differences
from paperlib.pipeline import paths
from paperlib.pipeline.fingerprint import REPOSITORY, is_input_file
from paperlib.pipeline.outputs import read_exactly, read_json
from paperlib.pipeline.runs import fingerprint_like, target

RECORD = "record.json"
# The tables a run of each kind writes that the store keeps: the result a figure draws first, then the rest.
TABLES = {
    "pretrain": ("metrics.csv", "eval.csv"),
    "finetune": ("eval.csv", "metrics.csv"),
    "contrastive": ("zero_shot.csv", "metrics.csv", "eval.csv"),
}
# What a figure draws from each kind: without it a committed run cannot stand in for a made one.
RESULT = {"pretrain": None, "finetune": "eval.csv", "contrastive": "zero_shot.csv"}
REQUIRED = ("run", "kind", "seed", "frames", "made_with", "tables")


class DamagedRecord(ValueError):
    """A committed run whose files cannot be trusted: named, with what is wrong and how to mend it."""


def root() -> Path:
    """The store's folder: $PAPERLIB_RESULTS (make's RESULTS), relative to the checkout, else results/."""
    folder = Path(os.environ.get("PAPERLIB_RESULTS") or "results")
    return folder if folder.is_absolute() else REPOSITORY / folder


def kind_of(run) -> str:
    return run.notebook  # pretrain | finetune | contrastive: the run kind's notebook is its kind's name


def folder(run, profile: Profile, store: Path | None = None) -> Path:
    """Where the store keeps `run`: its build folder's path below the build root (results/medium/finetune/...)."""
    return (store or root()) / run.folder("", profile)


def record_file(run, profile: Profile, store: Path | None = None) -> Path:
    return folder(run, profile, store) / RECORD


def snapshots_digest(run_folder: Path, frames, stamp: str | None = None) -> str:
    """A digest (16 hex) of a pretraining's snapshot files' contents, the weights fine-tuning loads (and the
    settings and code stamp written beside them): the same pretraining made again, elsewhere or later, is told
    to be a copy or a replicate by it. Each snapshot is a zip whose members sit in a folder named after the
    temporary file it was written to (`results.atomic_write`), so members are hashed by their names within that
    folder and their bytes. With `stamp`, the digest the snapshots would have if the digest of the code that
    wrote them (their `fingerprint`) were `stamp`: a pretraining made again by adopted code writes the same
    weights under another stamp."""
    files = [paths.snapshot_path_in(run_folder, f) for f in frames]
    if not all(f.exists() for f in files):
        return "not built"
    whole = hashlib.sha256()
    for f in files:
        with zipfile.ZipFile(f if stamp is None else _restamped(f, stamp)) as snapshot:
            members = sorted(snapshot.infolist(), key=lambda m: m.filename.split("/", 1)[-1])
            for m in members:
                whole.update(m.filename.split("/", 1)[-1].encode() + b"\0" + snapshot.read(m))
    return whole.hexdigest()[:16]


def _restamped(snapshot: Path, stamp: str) -> io.BytesIO:
    """A snapshot file as torch would write it with `stamp` for its code's digest, all else as it is."""
    import torch

    state = torch.load(snapshot, map_location="cpu", weights_only=False)
    state["fingerprint"] = stamp
    out = io.BytesIO()
    torch.save(state, out)
    out.seek(0)
    return out


NOT_LOADED = ("not built", "made again since")  # what no pretraining's snapshots digest is: never a match
MAKINGS = "makings"  # a committed pretraining's other makings: its record's entries, and a folder of their tables


def making_folder(run, profile: Profile, snapshots: str, store: Path | None = None) -> Path:
    return folder(run, profile, store) / MAKINGS / snapshots


def makings(record: dict) -> dict[str, dict | None]:
    """The snapshots a committed pretraining stands for, by digest: its own making's (None), then each other
    making's entry, kept by `make keep` when the pretraining was made again. Its `kind`: a copy (the committed
    weights, bit for bit, written under another code stamp: its snapshots, stamped as the committed ones were,
    have their digest) or a replicate (other weights from the same code and settings, as arithmetic that rounds
    otherwise gives: docs/reproducibility.md), another draw of the same experiment. A fine-tuning may load any."""
    return {record.get("snapshots"): None} | {r["snapshots"]: r for r in record.get(MAKINGS) or []}


def replicate_current(run, replicate: dict, record: dict, profile: Profile) -> bool:
    """Whether a committed pretraining's replicate stands for this checkout's code and settings: its own
    fingerprint is the one this checkout gives it (a batched member's, for one made batched), or the committed
    making's adoptions carried the fingerprint it was made with to this code."""
    made_with = replicate["made_with"]
    now = fingerprint_like(run, profile, made_with)["digest"]
    return made_with["digest"] == now or (
        made_with["digest"] in digests_passed(record)
        and record["made_with"]["digest"] == fingerprint_like(run, profile, record["made_with"])["digest"]
    )


def digests_passed(record: dict) -> set[str]:
    """The fingerprint digests a record has stood for: the one it was made with and each its adoptions gave it
    (an adoption checked that the code change leaves the run's results as they were)."""
    adopted = record.get("adopted") or []
    return {
        record["made_with"]["digest"],
        *(a.get("old_digest") for a in adopted),
        *(a.get("new_digest") for a in adopted),
    }


def making_built(run, run_folder: Path, committed: dict, profile: Profile) -> tuple[str, str]:
    """What a pretraining built in `run_folder` is beside its committed record, and its snapshots digest: 'not
    built' (its snapshots gone), 'committed' (the committed snapshots), 'copy' (the committed weights: its
    snapshots, stamped with the committed making's digest, have the committed digest), 'replicate' (other
    weights, by code and settings the committed making stands for: `replicate_current`) or 'other' (other
    weights from other code or settings). A copy or replicate may be one the record already keeps (`makings`)."""
    here = snapshots_digest(run_folder, profile.snapshot_frames)
    if here in NOT_LOADED or here == committed.get("snapshots"):
        return ("not built" if here in NOT_LOADED else "committed"), here
    known = makings(committed).get(here)
    if known:
        return known["kind"], here
    stamp = committed.get("settings_digest")  # the digest training stamped the committed snapshots with
    if stamp and snapshots_digest(run_folder, profile.snapshot_frames, stamp) == committed.get("snapshots"):
        return "copy", here
    made_with = read_json(paths.made_with_file(run_folder), missing={})
    if "digest" in made_with and replicate_current(run, dict(made_with=made_with), committed, profile):
        return "replicate", here
    return "other", here


def loaded_snapshots(info: dict, pretraining: Path, profile: Profile) -> str:
    """The snapshots digest of the pretraining a fine-tuning loaded (its run.json `info`): the build's
    pretraining's, if the file it loaded is still there byte for byte; 'made again since' if that pretraining
    was made again after it (its snapshots are not what this run learned from), 'not built' if gone."""
    loaded = paths.snapshot_path_in(pretraining, info.get("snapshot_frame", -1))
    if not loaded.exists():
        return "not built"
    if hashlib.sha256(loaded.read_bytes()).hexdigest() != info.get("snapshot_sha256"):
        return "made again since"
    return snapshots_digest(pretraining, profile.snapshot_frames)


def trained_as_asked(run, build, profile: Profile) -> str:
    """'' if every setting the run's training recorded (its run.json) is what make asked for (its made_with.json),
    else the first differences. make's settings may hold more (a contrastive run's zero-shot evaluation, run
    after training); a method's source is code, compared by its fingerprint."""
    f = run.folder(build, profile)
    trained = without_method_code((read_json(f / "run.json").get("fingerprint") or {}).get("settings") or {})
    asked = without_method_code(read_json(paths.made_with_file(f)).get("settings") or {})
    changed = differences(trained, {k: asked[k] for k in trained if k in asked})
    return "; ".join(changed[:2]) + (f" (and {len(changed) - 2} more)" if len(changed) > 2 else "")


def read_record(run, profile: Profile, store: Path | None = None) -> dict | None:
    """The committed record of `run`, checked whole (None if the store has none): a record that is not JSON,
    lacks a field, names another run, or whose tables are missing, unreadable or stop short of the run's
    frames raises DamagedRecord naming the file."""
    f = record_file(run, profile, store)
    if not f.exists():
        return None

    def damaged(what: str) -> DamagedRecord:
        return DamagedRecord(
            f"{f}: {what}. A committed run must be whole: restore it (git checkout -- {f.parent}) or delete "
            f"the folder, and make re-makes the run"
        )

    try:
        record = json.loads(f.read_text())
    except (OSError, ValueError) as e:
        raise damaged(f"not a readable record ({e})") from None
    missing = [k for k in REQUIRED if not isinstance(record, dict) or k not in record]
    if missing:
        raise damaged(f"no {', '.join(missing)}")
    if record["run"] != run.name:
        raise damaged(f"it is the record of {record['run']!r}, not of {run.name!r}")
    if not isinstance(record["made_with"], dict) or "digest" not in record["made_with"]:
        raise damaged("its made_with has no digest")
    result = RESULT[kind_of(run)]
    if result and result not in record["tables"]:
        raise damaged(f"it keeps no {result}, the result a figure draws")
    if not isinstance(record["tables"], list) or not all(isinstance(t, str) for t in record["tables"]):
        raise damaged("its tables are not a list of file names")
    others = record.get(MAKINGS) or []
    if not isinstance(others, list) or not all(
        isinstance(r, dict)
        and isinstance(r.get("snapshots"), str)
        and r["snapshots"] != record.get("snapshots")
        and r.get("kind") in ("copy", "replicate")
        and isinstance(r.get("made_with"), dict)
        and "digest" in r["made_with"]
        and isinstance(r.get("tables", []), list)
        for r in others
    ):
        raise damaged(
            f"its {MAKINGS} are not a list of entries, each with its own snapshots digest (not the committed "
            "making's), its kind (copy or replicate), its made_with and its tables"
        )
    for r in others:
        for table in r.get("tables", []):
            try:
                read_exactly(f.parent / MAKINGS / r["snapshots"] / str(table))
            except (OSError, ValueError) as e:
                why = f"{table} is missing or unreadable ({type(e).__name__})"
                raise damaged(f"its other making {r['snapshots']}'s {why}") from None
    for table in record["tables"]:
        t = f.parent / table
        try:
            rows = read_exactly(t)
        except (OSError, ValueError) as e:
            raise damaged(f"its {table} is missing or unreadable ({type(e).__name__})") from None
        if table == "eval.csv" and kind_of(run) == "finetune" and (rows.empty or rows["frame"].max() < run.budget):
            last = 0 if rows.empty else int(rows["frame"].max())
            raise damaged(f"its eval.csv stops at frame {last:,} of {run.budget:,}: a partial run")
    return record


def state(run, profile: Profile, store: Path | None = None) -> tuple[str, str]:
    """('absent' | 'current' | 'stale', why) for `run` in the store. Current: its record's fingerprint is the one
    this checkout gives the run, and a fine-tuning's pretraining is committed and current with the very
    snapshots it loaded (its committed making's or another's, `makings`). A damaged record raises DamagedRecord."""
    return judge(run, profile, store)[:2]


def current_record(run, profile: Profile, store: Path | None = None) -> dict | None:
    """The committed record of `run` if it is current (`state`), else None: judged and read once."""
    verdict, _, record = judge(run, profile, store)
    return record if verdict == "current" else None


def judge(run, profile: Profile, store: Path | None = None) -> tuple[str, str, dict | None]:
    """`state` with the record it read (None if absent), so that no caller reads and checks a record twice."""
    record = read_record(run, profile, store)
    if record is None:
        return "absent", "not in the store", None
    now = fingerprint_like(run, profile, record["made_with"])  # a batched member's, for a member made batched
    if record["made_with"]["digest"] != now["digest"]:
        return "stale", why_stale(record["made_with"], now, _made_at(record)), record
    for need in run.needs():
        need_state, why, need_record = judge(need, profile, store)
        if need_state != "current":
            return "stale", f"its pretraining, {need.name}, is {need_state} in the store ({why})", record
        loaded, known = record.get("pretraining_snapshots"), makings(need_record)
        if loaded in (None, *NOT_LOADED):
            return "stale", f"what it loaded is not known ({loaded or 'not recorded'}): make re-runs it", record
        if loaded not in known:
            there = need_record.get("snapshots") + "".join(f", {e['kind']} {d}" for d, e in list(known.items())[1:])
            return "stale", f"it loaded snapshots {loaded}, and {need.name} in the store has {there}", record
        other = known[loaded]  # a copy holds the committed weights: current as they are
        if (
            other is not None
            and other["kind"] == "replicate"
            and not replicate_current(need, other, need_record, profile)
        ):
            why = (
                f"it loaded the replicate {loaded} of {need.name}, made by other code or settings than this checkout's"
            )
            return "stale", why, record
    return "current", "", record


def loaded_making(run, record: dict, profile: Profile, store: Path | None = None) -> dict | None:
    """The entry of the other making of its pretraining whose snapshots a committed fine-tuning loaded (a copy's
    or a replicate's: `makings`); None for the committed making's, or for a run that loads none."""
    if not run.needs():
        return None
    need_record = read_record(run.needs()[0], profile, store) or {}
    return makings(need_record).get(record.get("pretraining_snapshots"))


def without_method_code(settings: dict) -> dict:
    """A run's settings less the source digests of its method's parts (those are code, checked by running)."""
    s = dict(settings)
    if isinstance(s.get("method"), dict):
        s["method"] = s["method"].get("name")
    return s


def why_stale(recorded: dict, current: dict, commit: str | None) -> str:
    """What makes a finished run out of date, from the fingerprint it was made with and the current one, and
    the way on: a settings change re-runs it; a code change (a method's source included) may instead be
    carried over by `make adopt`, from the commit that made it."""
    if not recorded:
        return "no record of what made it: make re-runs it"
    then_settings, now_settings = recorded.get("settings", {}), current["settings"]
    changed = differences(without_method_code(then_settings), without_method_code(now_settings))
    if changed:
        more = f" (and {len(changed) - 2} more)" if len(changed) > 2 else ""
        return f"settings changed: {'; '.join(changed[:2])}{more}: make re-runs it"
    then, now = (recorded.get("code") or {}).get("modules", {}), current["code"]["modules"]
    code = sorted(m for m in then.keys() | now.keys() if then.get(m) != now.get(m))
    code += [k for k in differences(then_settings, now_settings)]  # a method's source
    what = ", ".join(c.split(":")[0] for c in code) or "its digest"
    if code and all(map(is_input_file, code)):  # a notebook or the lock, which adoption's checks do not run
        return f"{what} changed: make re-runs it (make adopt checks the package's code alone, not these)"
    if commit and commit.endswith("+dirty"):
        return f"code changed since {commit[:10]} with uncommitted changes: {what}; make re-runs it (no commit to adopt from)"
    since = f" since {commit[:10]}" if commit else ""
    adopt = f"make adopt FROM={commit[:10]}" if commit else "make adopt FROM=<the commit that made it>"
    return f"code changed{since}: {what}; make re-runs it, {adopt} can carry it over"


def _made_at(record: dict) -> str | None:
    """The commit whose code the record stands for: its last adoption's, else the commit that made it."""
    adopted = record.get("adopted") or []
    if adopted and adopted[-1].get("new_digest") == record["made_with"]["digest"]:
        return adopted[-1]["to"]
    commit = record.get("commit")
    return commit + ("+dirty" if record.get("dirty") else "") if commit else None


def is_current(run, profile: Profile, store: Path | None = None) -> bool:
    return current_record(run, profile, store) is not None


def result_table(run, build, profile: Profile) -> Path:
    """The file a figure reads for `run`: the committed one if current, else the build folder's."""
    if is_current(run, profile):
        return folder(run, profile) / RESULT[kind_of(run)]
    return run.result_table(build, profile)


def read_results(files) -> pd.DataFrame:
    """Runs' result tables as one, each float the double its text was written from (a committed table read and
    drawn again gives the same text); a missing one is an error that names it."""
    files = [Path(f) for f in files]
    missing = [str(f) for f in files if not f.exists()]
    if missing:
        raise FileNotFoundError(f"result tables not found (make their runs first): {', '.join(missing)}")
    return pd.concat([read_exactly(f) for f in files], ignore_index=True)


# ---- a finished run of a build folder, as the store keeps it ---------------------------------------
def finished_in(run, build, profile: Profile) -> bool:
    """Whether the build folder holds `run` finished by make: its executed notebook, its outputs and its record."""
    f = run.folder(build, profile)
    return target(run, build, profile).exists() and paths.made_with_file(f).exists() and (f / "run.json").exists()


def record_from_build(run, build, profile: Profile) -> dict:
    """What the store keeps of a finished run: what made it, on what, how long it took, when it ended. A damaged
    run.json or made_with.json is a ValueError."""
    f = run.folder(build, profile)
    info = read_json(f / "run.json")
    made_with = read_json(paths.made_with_file(f))
    code = info.get("code") or {}
    ended = dt.datetime.fromtimestamp((f / "run.json").stat().st_mtime).astimezone()
    record = dict(
        run=run.name,
        kind=kind_of(run),
        seed=run.seed,
        frames=run.frames(profile),
        made_with=made_with,
        settings_digest=(info.get("fingerprint") or {}).get("digest"),  # settings and package code alone
        commit=code.get("commit"),
        dirty=code.get("dirty"),
        machines=info.get("machines", []),
        wall_s=info.get("train_seconds"),
        fps=info.get("frames_per_second"),
        finished=ended.isoformat(timespec="seconds"),
        tables=[t for t in TABLES[kind_of(run)] if (f / t).exists()],
    )
    if info.get("batched"):  # a member of a batched run: its seeds, and which member it was
        record["batched"] = info["batched"]
    if kind_of(run) == "pretrain":
        record["snapshots"] = snapshots_digest(f, profile.snapshot_frames)
    for need in run.needs():
        record["pretraining_snapshots"] = loaded_snapshots(info, need.folder(build, profile), profile)
    adopted = paths.adopted_file(f)
    if adopted.exists():
        record["adopted"] = read_json(adopted)
    return record
