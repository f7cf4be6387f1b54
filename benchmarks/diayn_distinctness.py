"""Skill distinctness of a domain's DIAYN snapshots: small's 50k, medium's 100k and 300k (both seeds).

    python benchmarks/diayn_distinctness.py BUILD OUT.csv [DOMAIN]     (DOMAIN: walker, the default, quadruped, jaco)

Each snapshot's 16 skills run 200 steps with the mean action (diagnostics.skill_rollouts); the table has
the discriminator's accuracy over the last tenth of training up to the snapshot (chance 1/16) and the
spread over skills of the end states: the body's position where the domain has one (walker: forward
position rootx and height rootz; quadruped: its free joint's x, y and height z), and the mean distance
between skills in joint space (qpos: angles, and for quadruped its position and orientation quaternion).
"""

import sys

import pandas as pd

from paperlib.pipeline import paths
from paperlib.reporting import diagnostics

# the end-state coordinates shown per domain: column name -> skill_rollouts' joint name (jaco: a fixed arm)
POSITION = {
    "walker": {"spread_rootx": "spread_rootx", "spread_rootz": "spread_rootz"},
    "quadruped": {"spread_x": "spread_qpos[0]", "spread_y": "spread_qpos[1]", "spread_z": "spread_qpos[2]"},
    "jaco": {},
}

if len(sys.argv) not in (3, 4):
    sys.exit(__doc__)
B, out = sys.argv[1], sys.argv[2]
domain = sys.argv[3] if len(sys.argv) == 4 else "walker"
if domain not in POSITION:
    sys.exit(f"unknown domain {domain!r}: choose one of {', '.join(POSITION)}")
rows = []
for profile, frames in (("small", 50_000), ("medium", 100_000), ("medium", 300_000)):
    for seed in (0, 1):
        folder = paths.pretrain_dir(B, profile, domain, seed)
        snap = paths.snapshot_path_in(folder, frames)
        if not snap.exists():
            print("missing", snap)
            continue
        metrics = pd.read_csv(folder / "metrics.csv")
        metrics = metrics[metrics["frame"] <= frames]
        d = diagnostics.skill_distinctness(diagnostics.skill_rollouts(snap, steps=200), metrics)
        shown = {c: d[name] for c, name in POSITION[domain].items()}
        rows.append(
            dict(
                profile=profile,
                seed=seed,
                pretrain_frames=frames,
                **{k: round(v, 3) for k, v in dict(disc_acc_last_tenth=d["disc_acc_last_tenth"], **shown).items()},
                mean_pairwise_distance=round(d["mean_pairwise_distance"], 3),
            )
        )
if not rows:
    sys.exit(f"no {domain} snapshot in {B}")
t = pd.DataFrame(rows)
t.to_csv(out, index=False)
print(t.to_string(index=False))
