"""Skill distinctness of the walker DIAYN snapshots: small's 50k, medium's 100k and 300k (both seeds).

    python benchmarks/diayn_distinctness.py BUILD OUT.csv

Each snapshot's 16 skills run 200 steps with the mean action (diagnostics.skill_rollouts); the table has
the discriminator's accuracy over the last tenth of training up to the snapshot (chance 1/16) and the
spread over skills of the end states (forward position, height, joint-space distance).
"""

import sys

import pandas as pd

from paperlib import diagnostics, paths

B = sys.argv[1]
rows = []
for profile, frames in (("small", 50_000), ("medium", 100_000), ("medium", 300_000)):
    for seed in (0, 1):
        folder = paths.pretrain_dir(B, profile, "walker", seed)
        snap = paths.snapshot_path_in(folder, frames)
        if not snap.exists():
            print("missing", snap)
            continue
        metrics = pd.read_csv(folder / "metrics.csv")
        metrics = metrics[metrics["frame"] <= frames]
        d = diagnostics.skill_distinctness(diagnostics.skill_rollouts(snap, steps=200), metrics)
        rows.append(dict(profile=profile, seed=seed, pretrain_frames=frames, **{k: round(v, 3) for k, v in d.items()}))
t = pd.DataFrame(rows)
keep = [
    "profile",
    "seed",
    "pretrain_frames",
    "disc_acc_last_tenth",
    "spread_rootx",
    "spread_rootz",
    "mean_pairwise_distance",
]
t[keep].to_csv(sys.argv[2], index=False)
print(t[keep].to_string(index=False))
