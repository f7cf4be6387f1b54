"""Made-up results of finished fine-tuning runs, for tests of what is drawn from them (never of learning)."""

import numpy as np
import pandas as pd


def write_eval_tables(runs, build, profile, rng: np.random.Generator) -> None:
    """Each run's eval table: a uniform random return at frame 0 and at its last frame."""
    for r in runs:
        f = r.eval_table(build, profile)
        f.parent.mkdir(parents=True, exist_ok=True)
        rows = [
            dict(phase="finetune", task=r.task, method=r.method, seed=r.seed, profile=profile.name,
                 snapshot_frame=r.snapshot_frame, frame=frame, episode_return=rng.uniform(0, 100))
            for frame in (0, r.budget)
        ]  # fmt: skip
        pd.DataFrame(rows).to_csv(f, index=False)


def write_run_records(runs, build, profile, seconds: float = 60.0) -> None:
    """Each run's and its pretraining's `run.json`, as training writes it: its wall time, code and machine."""
    import json

    from paperlib.reporting.registry import with_needs

    for r in with_needs(runs):
        info = dict(
            train_seconds=seconds,
            frames_per_second=r.frames(profile) / seconds,
            code=dict(commit="0" * 40, dirty=False),
            machines=[dict(cpu="AMD EPYC", cpu_capability="AVX512", threads=1)],
        )
        (r.folder(build, profile) / "run.json").write_text(json.dumps(info))


def write_snapshots(runs, build, profile, content=lambda run: {}) -> None:
    """The snapshot files of the pretrainings the runs load, as training writes them (`results.atomic_write`:
    through a temporary file), each holding its domain and seed (and `content`) instead of weights; each
    fine-tuning's `run.json`, where there is one, records the file it loaded, as fine-tuning does."""
    import hashlib
    import json

    import torch

    from paperlib.pipeline.runs import PretrainRun
    from paperlib.reporting.registry import with_needs
    from paperlib.rl.checkpoint import atomic_write

    for r in [r for r in with_needs(runs) if isinstance(r, PretrainRun)]:
        for frame in profile.snapshot_frames:
            state = dict(domain=r.domain, seed=r.seed, frame=frame, w=torch.arange(4.0) + r.seed) | content(r)
            atomic_write(r.snapshot(build, profile, frame), lambda tmp, state=state: torch.save(state, tmp))
    for r in runs:
        info = r.folder(build, profile) / "run.json"
        if r.needs() and info.exists():
            loaded = r.needs()[0].snapshot(build, profile, r.snapshot_frame)
            sha = hashlib.sha256(loaded.read_bytes()).hexdigest()
            info.write_text(
                json.dumps(json.loads(info.read_text()) | dict(snapshot_frame=r.snapshot_frame, snapshot_sha256=sha))
            )


def pretend_made(build, profile, figure_ids=None) -> None:
    """The figures (default: every one) as make sees them once drawn from finished runs, each recorded as
    made with this checkout's code and settings: a target, its record and its fingerprint file dated before
    it; every run first, then the figures. Nothing is trained."""
    import json

    from paperlib.commands import dag
    from paperlib.pipeline import paths
    from paperlib.pipeline.runs import target
    from paperlib.reporting import registry

    made = [
        (target(r, build, profile), paths.made_with_file(r.folder(build, profile)), r.fingerprint(profile),
         dag.fingerprint_file(r, build, profile))
        for r in registry.all_runs(profile, figure_ids)
    ]  # fmt: skip
    made += [
        (dag.figure_target(f, build, profile), f.made_with_file(build, profile), f.fingerprint(profile),
         dag.figure_fingerprint_file(f, build, profile))
        for f in (registry.FIGURES.values() if figure_ids is None else map(registry.get_figure, figure_ids))
    ]  # fmt: skip
    for tgt, record, fp, fp_file in made:  # in this order, each target newer than those it is made from
        tgt.parent.mkdir(parents=True, exist_ok=True)
        tgt.write_text("{}")
        record.write_text(json.dumps(fp))
        dag.write_fingerprint(fp_file, fp, tgt, record)
