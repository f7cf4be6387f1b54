"""Made-up results of finished fine-tuning runs, for tests of what is drawn from them (never of learning)."""

import numpy as np
import pandas as pd


def write_eval_tables(runs, build, profile, rng: np.random.Generator) -> None:
    """Each run's eval table: a uniform random return at frame 0 and at its last frame."""
    for r in runs:
        f = r.eval_table(build, profile)
        f.parent.mkdir(parents=True, exist_ok=True)
        rows = [
            dict(phase="finetune", task=r.task, method=r.method, seed=r.seed, profile=profile.name, frame=frame,
                 episode_return=rng.uniform(0, 100))
            for frame in (0, r.budget)
        ]  # fmt: skip
        pd.DataFrame(rows).to_csv(f, index=False)
