"""`make adopt`: finished runs carried over a code change that is checked not to alter results (the same
eval and metrics tables, bit for bit, from the old and the new code on a short run of each kind involved;
for members of batched runs, a short batched run's members)."""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import hashlib
import io
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from paperlib.commands import keep
from paperlib.experiment.profiles import Profile, get_profile
from paperlib.experiment.settings import differences
from paperlib.experiment.snapshots import snapshot_path_in
from paperlib.pipeline import paths, store
from paperlib.pipeline.fingerprint import REPOSITORY
from paperlib.pipeline.outputs import device_kind, device_of, read_exactly, read_json, write_json
from paperlib.pipeline.store import without_method_code
from paperlib.rl.agents import resolve_device

# The short configuration of a check: the profile's own agent (its widths, fused Adam, precision) and
# run settings, with frame counts that take seconds. Two walker episodes; half of them with updates. The
# replay buffer wraps at 1,500 frames and a checkpoint is written at 1,000, so both paths run.
SHORT = dict(
    seed_frames=1_000,
    pretrain_frames=2_000,
    snapshot_frames=(1_000, 2_000),
    finetune_frames=2_000,
    long_finetune_frames=2_000,
    eval_every=1_000,
    eval_episodes=1,
    orig_diayn_select_episodes=1,
    replay_capacity=1_500,
    checkpoint_every_frames=1_000,
    checkpoint_every_seconds=1e9,
)
# A batched check trains these seeds as one batched run: two members, so that one reading another would show.
BATCHED_SEEDS = (0, 1)
TIMING_COLUMNS = {"fps", "wall_s"}  # how long things took, never what was learned
# What each kind of run must write, training's own record first (it differs first): a check compares all of
# them, and a table missing under either code refuses (a check that compared nothing would pass).
TABLES = {
    "pretrain": ("metrics.csv", "eval.csv"),
    "finetune": ("metrics.csv", "eval.csv"),
    "contrastive": ("metrics.csv", "eval.csv", "zero_shot.csv"),
}


class Refused(Exception):
    """Adoption refused; nothing was changed."""


def git(*args: str, cwd: Path = REPOSITORY) -> str:
    r = subprocess.run(["git", "-C", str(cwd), *args], capture_output=True, text=True)
    if r.returncode:
        raise Refused(f"git {' '.join(args)}: {r.stderr.strip()}")
    return r.stdout.strip()


# What a run reads from the repository: the package, and (fingerprinted by content) the notebooks and the lock.
EXPORTED = ("paperlib", "notebooks", "environment.lock")
# The short checks run the package, not the notebooks, in this environment: these must not differ in the
# fingerprint of a run to adopt (every notebook a run's fingerprint reads, a batched member's included, and the lock).
UNCHECKED = (
    "notebooks/pretrain.ipynb",
    "notebooks/finetune.ipynb",
    "notebooks/contrastive.ipynb",
    "notebooks/batched.ipynb",
    "environment.lock",
)


def export(commit: str, dst: Path) -> Path:
    """The committed package at `commit` (paperlib, its data included), with the notebooks and the lock that
    fingerprints read, unpacked into `dst`."""
    there = set(git("ls-tree", "--name-only", commit).split())
    archive = subprocess.run(
        ["git", "-C", str(REPOSITORY), "archive", "--format=tar", commit, *[p for p in EXPORTED if p in there]],
        capture_output=True,
    )
    if archive.returncode:
        raise Refused(f"cannot read commit {commit}: {archive.stderr.decode().strip()}")
    dst.mkdir(parents=True)
    with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:
        tar.extractall(dst, filter="data")
    return dst


# ---- run under one tree's code, in a process of its own -------------------------------------------
# Both scripts run under the old tree's code and the new one's: a tree from before the package's layers has
# its modules flat in paperlib/ (paperlib.experiments, paperlib.runs, paperlib.config). The layout is read from
# the tree's files, never by trying an import: a module the tree lacks would be found in the editable
# install's checkout instead, and the check would run the other code.
_IMPORTS = """
import pathlib
import paperlib
if (pathlib.Path(paperlib.__file__).parent / "reporting" / "registry.py").exists():
    from paperlib.reporting import registry
    from paperlib.pipeline import runs
    from paperlib.experiment.profiles import get_profile
else:
    from paperlib import experiments as registry, runs
    from paperlib.config import get_profile
"""

# Every paperlib module the script loaded must be the tree's own, else it ran the other code: refused.
_OWN_CODE_ONLY = """
_tree = str(pathlib.Path(paperlib.__file__).parent)
_foreign = sorted(m.__file__ for n, m in list(sys.modules.items())
                  if n.startswith("paperlib") and getattr(m, "__file__", None) and not m.__file__.startswith(_tree))
if _foreign:
    sys.exit("imported paperlib modules from outside the tree " + _tree + ": " + ", ".join(_foreign))
"""

_FINGERPRINTS = (
    """
import dataclasses, json, sys
"""
    + _IMPORTS
    + """
# the profile with the seeds made (argv[2]): a long run makes seeds beyond the profile's, at either commit
p = dataclasses.replace(get_profile(sys.argv[1]), seeds=tuple(json.loads(sys.argv[2])))
# per run, the fingerprint its single run carries and, for a kind that can be batched (in a tree that has
# batched runs), the one a batched member carries
fingerprints = {
    str(r.folder("", p)): dict(single=r.fingerprint(p),
                               **({"batched": r.batched_fingerprint(p)} if hasattr(r, "batched_fingerprint") else {}))
    for r in registry.all_runs(p)
}
"""
    + _OWN_CODE_ONLY
    + """
print(json.dumps(fingerprints))
"""
)

_CHECK = (
    """
import dataclasses, json, sys
import torch
torch.set_num_threads(1)
import paperlib
"""
    + _IMPORTS
    + """
spec = json.loads(sys.argv[1])
base = get_profile(spec["profile"])
p = dataclasses.replace(base, **spec["short"],
                        contrastive=dataclasses.replace(base.contrastive, reward_samples=spec["reward_samples"]))
kind, build = spec["kind"], spec["build"]
if kind == "pretrain":
    run = runs.PretrainRun(spec["domain"], 0)
elif kind == "finetune":
    run = runs.FinetuneRun.of(spec["task"], spec["method"], 0, p)
else:
    run = runs.ContrastiveRun(spec["domain"], spec["objective"], 0)
if spec.get("seeds"):  # a batched run of these seeds; a fine-tuning loads the batched pretraining check's snapshots
    run = runs.BatchedRun(tuple(dataclasses.replace(run, seed=s) for s in spec["seeds"]))
    run.execute(p, build, progress=False)
    folders = run.member_folders(build, p)
else:
    run.execute(p, build, progress=False, **({"pretrain_if_missing": True} if kind == "finetune" else {}))
    folders = [run.folder(build, p)]
"""
    + _OWN_CODE_ONLY
    + """
print(json.dumps(dict(folders=[str(f) for f in folders], paperlib=paperlib.__file__)))
"""
)


def _python(tree: Path, script: str, *args: str) -> str:
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    r = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, env=env, cwd=tree)
    if r.returncode:
        raise Refused(f"the code of {tree.name} failed:\n{r.stderr[-3000:]}")
    return r.stdout.strip().splitlines()[-1]


@dataclasses.dataclass(frozen=True)
class Check:
    """One short run of a run kind (and domain, method or objective), or for members of batched runs one short
    batched run of BATCHED_SEEDS: what both codes must agree on."""

    kind: str
    domain: str
    task: str = ""
    method: str = ""
    objective: str = ""
    batched: bool = False

    @property
    def name(self) -> str:
        words = ("batched" if self.batched else "", self.kind, self.task or self.domain, self.method, self.objective)
        return " ".join(x for x in words if x)

    @property
    def members(self) -> int:
        return len(BATCHED_SEEDS) if self.batched else 1

    def spec(self, profile: Profile, build: Path) -> str:
        fields = {k: v for k, v in dataclasses.asdict(self).items() if v and k != "batched"}
        reward_samples = min(profile.contrastive.reward_samples, 1_000)
        seeds = dict(seeds=list(BATCHED_SEEDS)) if self.batched else {}
        return json.dumps(
            dict(**fields, **seeds, profile=profile.name, short=SHORT, reward_samples=reward_samples, build=str(build))
        )


def check_of(run, batched: bool = False) -> Check:
    """The check that covers `run`'s code path: its kind, domain and method (or objective); for a member of a
    batched run, its kind's batched check."""
    from paperlib.pipeline.runs import FinetuneRun, PretrainRun
    from paperlib.rl.envs import domain_of

    if isinstance(run, PretrainRun):
        return Check("pretrain", run.domain, batched=batched)
    if isinstance(run, FinetuneRun):
        return Check("finetune", domain_of(run.task), task=run.task, method=run.method, batched=batched)
    if batched:
        raise ValueError(f"{run.name}: only pretraining and fine-tuning runs are made batched")
    return Check("contrastive", run.domain, objective=run.objective)


def first_difference(a: pd.DataFrame, b: pd.DataFrame) -> str | None:
    """'column X, row i: A then, B now' for the earliest row that differs and its first differing column
    (timings aside), or None."""
    a, b = (t.drop(columns=[c for c in t.columns if c in TIMING_COLUMNS]) for t in (a, b))
    if list(a.columns) != list(b.columns):
        return f"columns: {list(a.columns)} then, {list(b.columns)} now"
    if len(a) != len(b):
        return f"rows: {len(a)} then, {len(b)} now"
    differs = ~((a == b) | (a.isna() & b.isna()))
    if not differs.to_numpy().any():
        return None
    i = int(differs.any(axis=1).to_numpy().nonzero()[0][0])
    col = differs.columns[differs.iloc[i].to_numpy()][0]
    then, now = (_plain(t[col].iloc[i]) for t in (a, b))
    where = f"row {i}" + (f" (frame {_plain(a['frame'].iloc[i])})" if "frame" in a.columns else "")
    return f"column {col}, {where}: {then!r} then, {now!r} now"


def _plain(value):
    """A table's cell as Python writes it (1.5, not np.float64(1.5)): every digit of a float kept."""
    return value.item() if hasattr(value, "item") else value


def run_side(check: Check, profile: Profile, tree: Path, build: Path) -> list[Path]:
    """Run `check` under one tree's code into `build`; the folders of the runs it made (a batched check's
    members, in seed order)."""
    out = json.loads(_python(tree, _CHECK, check.spec(profile, build)))  # _python refuses a failed run
    if not out["paperlib"].startswith(str(tree)):  # the other tree's code ran: the check would be void
        raise Refused(f"the check of {check.name} imported paperlib from {out['paperlib']}, not {tree}")
    folders = [Path(f) for f in out["folders"]]
    if len(folders) != check.members:
        raise Refused(f"the check of {check.name} made {len(folders)} runs, not {check.members}")
    return folders


def compare(check: Check, folders: dict) -> dict:
    """The tables of `check`'s old and new runs (each member's, for a batched check), bit for bit (timings
    aside); a Refused names the first difference. `folders` maps 'old' and 'new' to a run's folder, or to
    the members' folders in seed order."""
    sides = {side: [f] if isinstance(f, Path) else list(f) for side, f in folders.items()}
    digests = {}
    for k, (old_run, new_run) in enumerate(zip(sides["old"], sides["new"], strict=True)):
        member = f" (member {k}, seed {BATCHED_SEEDS[k]})" if check.batched else ""
        for table in TABLES[check.kind]:
            old, new = old_run / table, new_run / table
            missing = [side for side, f in (("old", old), ("new", new)) if not f.exists()]
            if missing:
                raise Refused(
                    f"{check.name}{member}: the short run under the {' and the '.join(missing)} code wrote no {table}"
                )
            diff = first_difference(read_exactly(old), read_exactly(new))
            if diff:
                raise Refused(f"{check.name}{member}: the short run's {table} differs between the two codes, {diff}")
            name = f"seed{BATCHED_SEEDS[k]}/{table}" if check.batched else table
            digests[name] = hashlib.sha256(new.read_bytes()).hexdigest()[:16]
    return dict(check=check.name, identical=sorted(digests), sha256=digests)


def checks_for(runs, batched=()) -> list[Check]:
    """The checks covering `runs` (and the members of batched runs, `batched`), pretraining first: also that of
    each domain whose snapshot a fine-tuning run loads, so that two fine-tuning checks of one domain, running
    at once, never both pretrain it (a batched fine-tuning check loads the batched pretraining check's)."""
    checks = {check_of(r, b) for rs, b in ((runs, False), (batched, True)) for r in rs}
    checks |= {check_of(n, b) for rs, b in ((runs, False), (batched, True)) for r in rs for n in r.needs()}
    return sorted(checks, key=lambda c: (c.kind != "pretrain", c.name))


def snapshot_difference(old: Path, new: Path) -> str | None:
    """Where two snapshot files' contents first differ (a key, a tensor, a value), or None: what fine-tuning
    loads, bit for bit, less the fingerprint each code stamps on its own."""

    def first(a, b, where: str) -> str | None:
        if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
            same = isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor) and a.dtype == b.dtype
            return None if same and a.shape == b.shape and torch.equal(a, b) else f"{where}: other tensors"
        if isinstance(a, dict) and isinstance(b, dict):
            if set(a) != set(b):
                only = {side: sorted(map(str, set(x) - set(y))) for side, x, y in (("old", a, b), ("new", b, a))}
                return (
                    f"{where or 'the file'}: other keys (only the old code's: {', '.join(only['old']) or 'none'}; "
                    f"only the new code's: {', '.join(only['new']) or 'none'})"
                )
            return next((d for k in a if (d := first(a[k], b[k], f"{where}[{k!r}]"))), None)
        if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)) and len(a) == len(b):
            return next((d for i, (x, y) in enumerate(zip(a, b)) if (d := first(x, y, f"{where}[{i}]"))), None)
        if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
            same = isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype
            return None if same and np.array_equal(a, b) else f"{where}: other arrays"
        return None if type(a) is type(b) and a == b else f"{where}: {a!r} then, {b!r} now"

    contents = []
    for f in (old, new):
        try:
            contents.append(torch.load(f, map_location="cpu", weights_only=False))
        except Exception as e:  # a snapshot one code cannot read here is no match
            raise Refused(f"the pretraining check's snapshot {f} cannot be read ({type(e).__name__}: {e})") from e
    old_content, new_content = contents
    for content in (old_content, new_content):
        content.pop("fingerprint", None)
    return first(old_content, new_content, "")


def carry_snapshots(work: Path) -> dict[str, str]:
    """Check that the old and the new code's pretraining checks under `work` wrote the same snapshots, in
    content (what a pretraining made again by the new code would give fine-tuning), then put the old code's
    files in place of the new code's: the new code's fine-tuning checks load what the old code wrote, as its
    runs will load the adopted pretrainings' snapshots. A format changed on both its saving and its loading
    side shows in one or the other. Returns each carried file's sha256 with its path below a side's
    folder."""
    pattern = snapshot_path_in("", "*").name  # the new code's rule for a snapshot's name
    found = {side: {p.relative_to(work / side) for p in (work / side).rglob(pattern)} for side in ("old", "new")}
    if found["old"] != found["new"]:
        only = {side: sorted(map(str, found[side] - found[other])) for side, other in (("old", "new"), ("new", "old"))}
        raise Refused(
            "the old and the new code's pretraining checks wrote other snapshot files (only the old code's: "
            f"{', '.join(only['old']) or 'none'}; only the new code's: {', '.join(only['new']) or 'none'}): the "
            "adopted pretrainings' snapshots are not those the new code makes and names"
        )
    carried = {}
    for rel in sorted(found["old"]):
        diff = snapshot_difference(work / "old" / rel, work / "new" / rel)
        if diff:
            raise Refused(
                f"the pretraining check's snapshot {rel} holds other contents under the new code than under the "
                f"old, {diff}: a pretraining made again by the new code would start fine-tuning elsewhere than "
                "the adopted one's snapshots"
            )
        data = (work / "old" / rel).read_bytes()
        (work / "new" / rel).write_bytes(data)
        carried[hashlib.sha256(data).hexdigest()] = str(rel)
    return carried


def loaded_carried(check: Check, infos: list[dict], carried: dict[str, str]) -> str | None:
    """For a fine-tuning check of a method that starts from a snapshot: the carried snapshot (path below the
    side's folder) that the new code's short run loaded, each member (its run.json in `infos`) the same way;
    refused if one loaded anything else. None for the checks that load no snapshot."""
    from paperlib.experiment.methods import METHODS

    if check.kind != "finetune" or not METHODS[check.method].pretrained:
        return None
    other = {info.get("snapshot_sha256") for info in infos} - carried.keys()
    if other:
        named = ", ".join(sorted(f"sha256 {x}" if x else "none recorded" for x in other))
        raise Refused(
            f"{check.name}: the new code's short fine-tuning loaded another snapshot than the old code's "
            f"pretraining check wrote ({named}): the check would not show that the new code reads the adopted "
            "snapshots as the old code did"
        )
    return ", ".join(sorted({carried[info["snapshot_sha256"]] for info in infos}))


def run_checks(checks, profile: Profile, old_tree: Path, new_tree: Path, work: Path, jobs: int, log=print) -> dict:
    """Every check under both codes, `jobs` short runs at a time, each code in its own build folder under
    `work`, the batched checks in one of their own (the checks of a folder share it: fine-tuning loads the
    pretraining checked before it, the new code the old code's snapshots). The first difference refuses, and
    no further run starts. Each result names the machine the checks ran on; a pretraining's, that its
    snapshots hold the same contents under both codes; a fine-tuning's that loads a snapshot, the old code's
    snapshot the new code loaded."""
    results, carried = {}, {}
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        for phase in ([c for c in checks if c.kind == "pretrain"], [c for c in checks if c.kind != "pretrain"]):
            sides = {
                (c, side): pool.submit(run_side, c, profile, tree, work / side / ("batched" if c.batched else "single"))
                for c in phase
                for side, tree in (("old", old_tree), ("new", new_tree))
            }
            c = None
            try:
                for c in phase:
                    folders = {side: sides[(c, side)].result() for side in ("old", "new")}
                    results[c] = compare(c, folders)
                    infos = [read_json(f / "run.json") for f in folders["new"]]  # as the new code wrote them
                    loaded = loaded_carried(c, infos, carried)
                    if loaded:
                        results[c]["loaded_old_snapshot"] = loaded
                    results[c]["machine"] = (infos[0].get("machines") or [None])[-1]
                    log(f"  {c.name}: identical ({', '.join(results[c]['identical'])})")
                if phase and phase[0].kind == "pretrain":
                    carried = carry_snapshots(work)
                    for c in phase:
                        results[c]["snapshots"] = "the same contents under both codes"
                    log(
                        f"  their {len(carried)} snapshots: the same contents under both codes; the new code's "
                        "fine-tuning checks load the old code's"
                    )
            except BaseException as e:  # a refusal, Ctrl-C, or a failure of our own: start no further run
                pool.shutdown(wait=False, cancel_futures=True)
                if isinstance(e, (Refused, KeyboardInterrupt)):
                    raise
                raise Refused(f"the check of {c.name if c else 'the first run'} failed: {e!r}") from e
    return results


@dataclasses.dataclass(frozen=True)
class Adoptable:
    """A finished run made with the old code: where it is ('build' or 'store'), and which fingerprint it
    carries ('single', or 'batched' for a member of a batched run)."""

    run: object
    where: str
    made_as: str = "single"


def plan(profile: Profile, build: Path, old: dict, new: dict) -> tuple[list[Adoptable], list[str]]:
    """The finished runs made with the old code, built in `build` or committed in the store (their record's
    digest is the old code's single run's or batched member's), and the reasons to refuse (a settings
    change). Runs made with anything else are left as they are. `old` and `new` map each run's folder to
    its fingerprints by how it was made."""
    from paperlib.pipeline.runs import target
    from paperlib.reporting import registry

    adoptable, refusals = [], []
    for run in registry.all_runs(profile):
        key = str(run.folder("", profile))
        if key not in old:
            continue
        made = paths.made_with_file(run.folder(build, profile))
        digests = {}
        if made.exists() and target(run, build, profile).exists():
            digests["build"] = json.loads(made.read_text()).get("digest")
        committed = store.read_record(run, profile)  # a damaged one refuses the whole adoption, naming it
        if committed:
            digests["store"] = committed["made_with"]["digest"]
        for where, digest in digests.items():
            made_as = next((m for m, fp in old[key].items() if fp["digest"] == digest), None)
            then, now = old[key].get(made_as), new.get(key, {}).get(made_as)
            if then is None or now is None or digest == now["digest"]:
                continue  # made with other code, by a kind the new code has not, or current already
            diff = differences(without_method_code(then["settings"]), without_method_code(now["settings"]))
            if diff:
                refusals.append(f"{run.name}: its settings changed ({'; '.join(diff)}); adoption is for code only")
            else:
                adoptable.append(Adoptable(run, where, made_as))
    return adoptable, refusals


def made_elsewhere(runs: list[Adoptable], profile: Profile, build: Path, device: str) -> list[Adoptable]:
    """The runs to adopt whose record says they computed, in whole or in part (resumed elsewhere), on another
    device than `device` (cpu, cuda, cuda:0), or on one not recorded: checks run here would not run their
    code path. A run that records no machine at all is taken as made here."""

    def machines(a: Adoptable) -> list[dict]:
        if a.where == "store":
            return (store.read_record(a.run, profile) or {}).get("machines", [])
        return read_json(a.run.folder(build, profile) / "run.json", missing={}).get("machines", [])

    return [a for a in runs if {device_of(m) for m in machines(a)} - {device_kind(device)}]


def seeds_made(profile: Profile, build: Path) -> tuple[int, ...]:
    """The profile's seeds and every seed that a run folder of the build or of the store holds: a long run makes
    seeds beyond the profile's, and its committed runs are adopted with the rest."""
    return tuple(sorted({*keep.seeds_in(profile, build), *keep.seeds_in(profile, store.root())}))


def unchecked_changes(runs: list[Adoptable], profile: Profile, old: dict, new: dict) -> dict[str, list[str]]:
    """The UNCHECKED files (a notebook, the lock) whose content differs between the old and the new fingerprint
    of a run to adopt, each with the runs it shaped: a file no such run reads (the batched notebook, for single
    runs) refuses nothing."""
    changed: dict[str, list[str]] = {}
    for a in runs:
        key = str(a.run.folder("", profile))
        then, now = (fp[key][a.made_as]["code"]["modules"] for fp in (old, new))
        for file in UNCHECKED:
            if then.get(file) != now.get(file):
                changed.setdefault(file, []).append(a.run.name)
    return changed


def adopt(profile: Profile, build: Path, from_commit: str, jobs: int = 1, log=print) -> list:
    """Carry the finished runs made with `from_commit`'s code over to the current commit's, if every check
    agrees bit for bit (`jobs` short runs at a time); otherwise raise Refused and change nothing. Returns the
    adopted runs."""
    head = git("rev-parse", "HEAD")
    old_commit = git("rev-parse", "--verify", f"{from_commit}^{{commit}}")
    if git("status", "--porcelain", "--untracked-files=no"):
        raise Refused("the working tree has uncommitted changes: commit them first (adoption stamps a commit)")
    if subprocess.run(["git", "-C", str(REPOSITORY), "merge-base", "--is-ancestor", old_commit, head]).returncode:
        raise Refused(f"{from_commit} is not an ancestor of HEAD ({head[:10]}): adoption follows history forward")
    with tempfile.TemporaryDirectory(prefix="paperlib-adopt-") as tmp:
        old_tree, new_tree = export(old_commit, Path(tmp) / "old"), export(head, Path(tmp) / "new")
        profile = dataclasses.replace(profile, seeds=seeds_made(profile, build))
        old_fp, new_fp = (
            json.loads(_python(tree, _FINGERPRINTS, profile.name, json.dumps(profile.seeds)))
            for tree in (old_tree, new_tree)
        )
        runs, refusals = plan(profile, build, old_fp, new_fp)
        refusals += [
            f"{file} changed between {from_commit} and HEAD, and {len(made)} of the runs to adopt were made by it "
            f"({made[0]}{', ...' if len(made) > 1 else ''}): the short checks run the package in this environment, "
            "not the notebooks nor another lock, so they cannot show the results unchanged"
            for file, made in unchecked_changes(runs, profile, old_fp, new_fp).items()
        ]
        if refusals:
            raise Refused("\n".join(refusals))
        here = resolve_device()  # what the checks compute on: the code path they check is that device's
        elsewhere = made_elsewhere(runs, profile, build, here)
        if elsewhere:
            log(
                f"left as they are, not checked here: {len(elsewhere)} runs made on another device than this "
                f"machine's {here} (or on one not recorded), whose code path these checks would not run; adopt "
                f"them on a machine like the one that made them: {', '.join(a.run.name for a in elsewhere)}"
            )
            runs = [a for a in runs if a not in elsewhere]
            if not runs:
                log("nothing adopted: every run made with that code was made on another device")
                return []
        if not runs:
            log(
                f"no finished run of profile {profile.name} in {build} or in the store was made with "
                f"{old_commit[:10]}'s code and is out of date: nothing to adopt"
            )
            return []
        checks = checks_for(
            {a.run for a in runs if a.made_as == "single"}, {a.run for a in runs if a.made_as == "batched"}
        )
        log(
            f"{len(runs)} runs made with {old_commit[:10]}'s code; {len(checks)} checks, old code against new "
            f"(profile {profile.name}'s agent, {SHORT['finetune_frames']} frames each, {jobs} at a time):"
        )
        results = run_checks(checks, profile, old_tree, new_tree, Path(tmp) / "checks", jobs, log)
    return stamp(runs, profile, build, old_commit, head, old_fp, new_fp, results, log)


def stamp(runs, profile: Profile, build: Path, old_commit: str, head: str, old_fp, new_fp, results, log=print) -> list:
    """Stamp each checked run (an `Adoptable`) as made with `head`'s code, with the fingerprint of how it was
    made, recording the adoption. A built run is stamped under its lock and only if it is still the run that
    was checked (made with the old code, its target there): one made again, or being made, while the checks
    ran is left as it is, and named. A committed run's record is stamped in the store. Returns the
    Adoptables stamped."""
    from paperlib.commands import dag
    from paperlib.pipeline import launch
    from paperlib.pipeline.runs import target

    when = dt.datetime.now().astimezone().isoformat(timespec="seconds")
    stamped, left = [], []
    for a in runs:
        r, where = a.run, a.where
        folder, key, tgt = r.folder(build, profile), str(r.folder("", profile)), target(r, build, profile)
        made = paths.made_with_file(folder)
        then, now = old_fp[key][a.made_as], new_fp[key][a.made_as]
        c = results[check_of(r, a.made_as == "batched")]
        entry = dict(
            **{
                "from": old_commit,
                "to": head,
                "date": when,
                "old_digest": then["digest"],
                "new_digest": now["digest"],
            },
            check=dict(
                summary=f"{c['check']} identical", configuration=SHORT, agent=dataclasses.asdict(profile.agent), **c
            ),
        )
        if where == "store":
            try:  # still the making that was checked: `make keep` may have replaced it while the checks ran
                record = store.read_record(r, profile)
            except store.DamagedRecord:
                record = None
            if not record or record["made_with"]["digest"] != entry["old_digest"]:
                left.append(f"{r.name} (its committed record changed while the checks ran)")
                continue
            keep.stamp_adopted(r, profile, entry, now)
            stamped.append(a)
            continue
        try:
            with launch.writing(tgt, r.name):
                try:
                    unchanged = tgt.exists() and json.loads(made.read_text()).get("digest") == entry["old_digest"]
                except (OSError, ValueError):
                    unchanged = False
                if not unchanged:
                    left.append(f"{r.name} (made again while the checks ran)")
                    continue
                record = paths.adopted_file(folder)
                history = json.loads(record.read_text()) if record.exists() else []
                write_json([*history, entry], record)
                write_json(now, made)
                # the fingerprint file as make's DAG writes it (the single run's, a batched member's record
                # current beside it), dated before the run's target, as a current run's is
                single, current = new_fp[key]["single"], {fp["digest"] for fp in new_fp[key].values()}
                dag.write_fingerprint(paths.fingerprint_file(folder), single, tgt, made, current)
        except launch.Busy as busy:
            left.append(f"{r.name} (being written by {busy.who})")
            continue
        stamped.append(a)
    committed = sum(a.where == "store" for a in stamped)
    batched = sum(a.made_as == "batched" for a in stamped)
    log(
        f"adopted {len(stamped)} runs ({len(stamped) - committed} built, {committed} committed"
        + (f"; {batched} of them members of batched runs" if batched else "")
        + f"): made with "
        f"{old_commit[:10]}, now stamped as made with {head[:10]} (recorded in each built run's "
        f"{paths.adopted_file('').name}, in each committed run's {store.RECORD})"
        + (f"; not adopted, left as they are: {', '.join(left)}" if left else "")
    )
    return stamped


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--profile", required=True)
    ap.add_argument("--build", default="build", type=Path)
    ap.add_argument("--from", dest="from_commit", required=True, help="the commit whose code made the runs")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="short runs at a time (default: the cores)")
    args = ap.parse_args(argv)
    try:
        adopt(get_profile(args.profile), args.build, args.from_commit, args.jobs)
    except (Refused, ValueError) as e:  # a DamagedRecord is a ValueError
        print(f"error: adoption refused; nothing was changed.\n{e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
