"""The 12-task evaluation: expert normalisation, table A.1 beside the paper's values, rliable aggregates."""

from __future__ import annotations

from importlib import resources

import numpy as np
import pandas as pd

from .envs import TASKS

# Methods whose paper values table A.1 reports, and the column prefix of each in the data file.
PAPER_METHODS = {"urlb_diayn": "urlb_diayn", "same": "same"}


def paper_table() -> pd.DataFrame:
    """Thesis Table A.1 (and URLB's expert scores), from paperlib/data/table_a1_paper.csv."""
    with resources.files("paperlib").joinpath("data/table_a1_paper.csv").open() as f:
        t = pd.read_csv(f)
    assert set(t["task"]) == set(TASKS), "the paper table must list exactly the 12 tasks"
    return t


def normalised_finals(finals: pd.DataFrame, paper: pd.DataFrame | None = None) -> pd.DataFrame:
    """Add `normalised` = final return / expert score (URLB's normalisation: divide by the expert)."""
    paper = paper_table() if paper is None else paper
    out = finals.merge(paper[["task", "domain", "expert"]], on="task", how="left")
    out["normalised"] = out["episode_return"] / out["expert"]
    return out


def _mean_se(x: pd.Series) -> tuple[float, float]:
    return float(x.mean()), float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else 0.0


def table_a1(finals: pd.DataFrame, methods, paper: pd.DataFrame | None = None) -> pd.DataFrame:
    """One row per task: expert, paper's other best, and per method the paper's value beside ours."""
    paper = paper_table() if paper is None else paper
    rows = []
    for _, p in paper.sort_values(["domain", "task"]).iterrows():
        row = dict(
            domain=p["domain"],
            task=p["task"],
            expert=p["expert"],
            paper_other_best=f"{p['other_best_mean']:.0f}±{p['other_best_se']:.0f}",
        )
        for m in methods:
            if m in PAPER_METHODS:
                c = PAPER_METHODS[m]
                row[f"paper_{m}"] = f"{p[c + '_mean']:.0f}±{p[c + '_se']:.0f}"
            ours = finals[(finals["task"] == p["task"]) & (finals["method"] == m)]["episode_return"]
            if len(ours):
                mean, se = _mean_se(ours)
                row[f"ours_{m}"] = f"{mean:.0f}±{se:.0f}"
                row[f"ours_{m}_mean"], row[f"ours_{m}_se"], row[f"ours_{m}_seeds"] = mean, se, len(ours)
        rows.append(row)
    return pd.DataFrame(rows)


def wins(table: pd.DataFrame, paper: pd.DataFrame, a: str = "same", b: str = "urlb_diayn") -> dict:
    """On how many tasks `a` beats `b` (by mean) in this run, and in the paper (also a vs other best)."""
    ours = int((table[f"ours_{a}_mean"] > table[f"ours_{b}_mean"]).sum())
    paper_vs_b = int((paper[f"{a}_mean"] > paper[f"{b}_mean"]).sum())
    paper_vs_best = int((paper[f"{a}_mean"] > paper["other_best_mean"]).sum())
    return dict(ours=ours, paper=paper_vs_b, paper_vs_other_best=paper_vs_best, tasks=len(table))


def verdict(w: dict, a: str = "same", b: str = "urlb_diayn") -> str:
    return (
        f"{a} beats {b} on {w['ours']} of {w['tasks']} tasks in this run; in the paper on {w['paper']} of 12 "
        f"(and beats the other best of URLB on {w['paper_vs_other_best']} of 12)."
    )


def score_matrix(norm: pd.DataFrame, methods) -> dict:
    """rliable's input: method -> [runs (seeds), tasks] array of normalised scores."""
    tasks = sorted(norm["task"].unique())
    out = {}
    for m in methods:
        piv = norm[norm["method"] == m].pivot_table(index="seed", columns="task", values="normalised")
        out[m] = piv.reindex(columns=tasks).dropna().to_numpy()
    return out


def aggregates(scores: dict, reps: int, seed: int = 0) -> pd.DataFrame:
    """IQM, mean and optimality gap with stratified-bootstrap 95% CIs (rliable)."""
    from rliable import library as rly
    from rliable import metrics

    def agg(x):
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x), metrics.aggregate_optimality_gap(x)])

    np.random.seed(seed)  # rliable draws its bootstrap from numpy's global generator
    point, ci = rly.get_interval_estimates(scores, agg, reps=reps)
    rows = []
    for m in scores:
        for i, name in enumerate(["IQM", "mean", "optimality gap"]):
            rows.append(dict(method=m, metric=name, value=point[m][i], ci_low=ci[m][0, i], ci_high=ci[m][1, i]))
    return pd.DataFrame(rows)


def performance_profile(scores: dict, thresholds: np.ndarray, reps: int):
    """Fraction of runs above each normalised-score threshold, with bootstrap CIs (rliable)."""
    from rliable import library as rly

    return rly.create_performance_profile(scores, thresholds, reps=reps)
