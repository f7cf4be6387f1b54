"""The 12-task evaluation: expert normalisation, table A.1 beside the paper's values, rliable aggregates."""

from __future__ import annotations

import functools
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
    """Mean and standard error over seeds; the s.e. of one seed is unknown (nan), not 0."""
    return float(x.mean()), float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")


def mean_pm(mean: float, se: float) -> str:
    """'414 ± 62', or '414 (one seed)' where no s.e. can be estimated."""
    return f"{mean:.0f} (one seed)" if np.isnan(se) else f"{mean:.0f} ± {se:.0f}"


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
            paper_other_best_mean=p["other_best_mean"],  # the numbers, for the full CSV
            paper_other_best_se=p["other_best_se"],
        )
        for m in methods:
            if m in PAPER_METHODS:
                c = PAPER_METHODS[m]
                row[f"paper_{m}"] = f"{p[c + '_mean']:.0f}±{p[c + '_se']:.0f}"
                row[f"paper_{m}_mean"], row[f"paper_{m}_se"] = p[c + "_mean"], p[c + "_se"]
            ours = finals[(finals["task"] == p["task"]) & (finals["method"] == m)]["episode_return"]
            if len(ours):
                mean, se = _mean_se(ours)
                row[f"ours_{m}"] = f"{mean:.0f}" if np.isnan(se) else f"{mean:.0f}±{se:.0f}"
                row[f"ours_{m}_mean"], row[f"ours_{m}_se"], row[f"ours_{m}_seeds"] = mean, se, len(ours)
        rows.append(row)
    return pd.DataFrame(rows)


def wins(table: pd.DataFrame, paper: pd.DataFrame, a: str = "same", b: str = "urlb_diayn") -> dict:
    """On how many tasks `a`'s mean is above `b`'s in this run (and by more than 2 combined s.e.), and in the
    paper (also against URLB's best other method)."""
    z = task_z(table, a, b)
    return dict(
        ours=int((table[f"ours_{a}_mean"] > table[f"ours_{b}_mean"]).sum()),
        ours_clear=int(sum(v > 2 for v in z)),  # nan (one seed) is never clear
        paper=int((paper[f"{a}_mean"] > paper[f"{b}_mean"]).sum()),
        paper_vs_other_best=int((paper[f"{a}_mean"] > paper["other_best_mean"]).sum()),
        tasks=len(table),
    )


def verdict(w: dict, a: str = "same", b: str = "urlb_diayn") -> str:
    # A higher mean is not a win with 2 seeds: the sentence gives both counts, as the task-by-task verdict does.
    return (
        f"{a}'s mean return is above {b}'s on {w['ours']} of {w['tasks']} tasks in this run, by more than 2 "
        f"combined standard errors on {w['ours_clear']}; the paper's is above on {w['paper']} of 12 "
        f"(and above URLB's best other method on {w['paper_vs_other_best']} of 12)."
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


def combined_z(mean_a, se_a, mean_b, se_b) -> float:
    """a's mean minus b's in combined standard errors; nan if either side has no s.e. (one seed: an s.e. of
    the other side alone would overstate the gap) or both have none to speak of (every seed alike)."""
    se = float(np.hypot(se_a, se_b))
    return (mean_a - mean_b) / se if se > 0 else float("nan")  # hypot propagates a nan


@functools.cache
def _chance_z(n_a: int, n_b: int, draws: int = 1_000_000) -> np.ndarray:
    """`combined_z` of n_a against n_b seeds drawn from one normal distribution, sorted: the gaps that chance
    alone makes, when the two methods do equally well. With 2 seeds a side its tails are far heavier than a
    normal's (each s.e. rests on one degree of freedom), so this, not a normal or t table, says how rare a gap is."""
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((draws, n_a)), rng.standard_normal((draws, n_b))
    se = np.hypot(a.std(axis=1, ddof=1) / np.sqrt(n_a), b.std(axis=1, ddof=1) / np.sqrt(n_b))
    return np.sort((a.mean(axis=1) - b.mean(axis=1)) / se)


def chance_beyond(z: float, n_a: int, n_b: int) -> float:
    """How often chance alone puts `a` at least |z| combined s.e. ahead of `b` (or, for a negative z, behind):
    one-sided, with n_a and n_b seeds; nan where a side has one seed (no s.e.)."""
    if n_a < 2 or n_b < 2 or np.isnan(z):
        return float("nan")
    null = _chance_z(n_a, n_b)
    return float(1 - np.searchsorted(null, abs(z), side="left") / len(null))


def at_least(k: int, probs) -> float:
    """P(at least k of independent events with these probabilities happen) (the Poisson binomial tail)."""
    dist = np.ones(1)
    for q in probs:
        dist = np.append(dist * (1 - q), 0.0) + np.insert(dist * q, 0, 0.0)
    return float(dist[k:].sum())


def beyond_chance(z: list[float], seeds: list[tuple[int, int]], direction: int) -> tuple[int, float]:
    """Tasks where `a` is more than 2 combined s.e. ahead of `b` (direction +1) or behind (-1), and the chance
    of a result at least that far that way if the two did equally well on every task: the smaller p of two
    tests, doubled (a union bound keeps the pair at its level): the count of such tasks (Poisson binomial,
    each task's chance from its seeds), and the farthest task alone, times the tasks (Bonferroni)."""
    told = [(zi, n) for zi, n in zip(z, seeds) if not np.isnan(zi) and min(n) >= 2]
    if not told:
        return 0, float("nan")
    count = sum(direction * zi > 2 for zi, _ in told)
    p_count = at_least(count, [chance_beyond(2.0, *n) for _, n in told]) if count else 1.0
    farthest, n = max(told, key=lambda t: direction * t[0])
    p_farthest = len(told) * chance_beyond(farthest, *n) if direction * farthest > 0 else 1.0
    return count, min(1.0, 2 * min(p_count, p_farthest))


def task_z(table: pd.DataFrame, a: str, b: str) -> list[float]:
    """Per row of Table A.1: `a`'s final return minus `b`'s in combined standard errors."""
    return [
        combined_z(r[f"ours_{a}_mean"], r[f"ours_{a}_se"], r[f"ours_{b}_mean"], r[f"ours_{b}_se"])
        for _, r in table.iterrows()
    ]


def in_se(z: float) -> str:
    """'+2.6 s.e.'; two decimals next to the 2 s.e. line, so that a gap just short of it never reads as on it."""
    return f"{z:+.2f} s.e." if 1.95 <= abs(z) < 2.05 else f"{z:+.1f} s.e."


def _where(z: float) -> str:
    return "no s.e." if np.isnan(z) else "above" if z > 2 else "below" if z < -2 else "level"


def aggregates_by_domain(norm: pd.DataFrame, methods, reps: int) -> pd.DataFrame:
    """`aggregates` over all tasks (domain 'all') and over each domain's tasks alone."""
    parts = [aggregates(score_matrix(norm, methods), reps).assign(domain="all")]
    for domain, d in norm.groupby("domain", sort=True):
        parts.append(aggregates(score_matrix(d, methods), reps).assign(domain=domain))
    agg = pd.concat(parts, ignore_index=True)
    return agg[["domain", *[c for c in agg.columns if c != "domain"]]]


def verdict_12_tasks(
    table: pd.DataFrame, agg: pd.DataFrame, paper: pd.DataFrame, scale_note: str, a: str = "same", b: str = "urlb_diayn"
) -> str:
    """Table A.1 and figure 4.4 against the thesis, claim by claim: `a` against `b` per task in combined
    standard errors, the rliable aggregates with their intervals (`aggregates_by_domain`), and each domain."""
    rows = [
        dict(
            domain=r["domain"],
            task=r["task"],
            diff=r[f"ours_{a}_mean"] - r[f"ours_{b}_mean"],
            z=z,
            where=_where(z),
            seeds=(int(r[f"ours_{a}_seeds"]), int(r[f"ours_{b}_seeds"])),
        )
        for (_, r), z in zip(table.iterrows(), task_z(table, a, b))
    ]
    per = pd.DataFrame(rows)
    count = per["where"].value_counts()
    n_above, n_below, n = int(count.get("above", 0)), int(count.get("below", 0)), len(per)
    fewest = min(min(s) for s in per["seeds"])
    chance = chance_beyond(2.0, fewest, fewest)
    lines = [
        f"**{a} against {b}, task by task** (final return, difference in combined standard errors over "
        f"seeds; above or below: more than 2 s.e."
        + (
            f", which chance alone gives a task with probability {chance:.1%} each way at {fewest} seeds a side"
            if not np.isnan(chance)
            else ""
        )
        + "):",
        "",
    ]
    lines += [
        f"- {r.task}: {r.diff:+.0f} ({'no s.e.' if np.isnan(r.z) else in_se(r.z)}): {r.where}" for r in per.itertuples()
    ]
    lines += [
        "",
        f"Over {n} tasks: {a} above {b} on {n_above}, level on {int(count.get('level', 0))}, below on "
        f"{n_below}"
        + (f", without an s.e. (one seed) on {int(count['no s.e.'])}" if count.get("no s.e.", 0) else "")
        + ".",
        "",
    ]
    seeds = fewest
    lines += [
        "**Aggregates** (expert-normalised, rliable, 95% stratified-bootstrap intervals"
        + (
            f"; with {seeds} runs a task the bootstrap redraws from only {seeds} values per task, so these "
            "intervals are narrower than the uncertainty they stand for"
            if 2 <= seeds <= 3
            else ""
        )
        + "):",
        "",
    ]
    lines += [
        f"- {r.domain if r.domain != 'all' else 'all tasks'}, {r.method} {r.metric}: {r.value:.2f} "
        + (f"[{r.ci_low:.2f}, {r.ci_high:.2f}]" if seeds >= 2 else "(one seed: no interval)")
        for r in agg.itertuples()
    ]

    def interval(domain, m, metric):
        row = agg[(agg["domain"] == domain) & (agg["method"] == m) & (agg["metric"] == metric)].iloc[0]
        return row["value"], row["ci_low"], row["ci_high"]

    # The thesis's own claims, read off its Table A.1 (3 seeds): `a`'s mean above `b`'s on every task (by more
    # than 2 combined s.e. on fewer), and `a`'s expert-normalised mean above `b`'s, over all tasks and per domain.
    paper_z = pd.Series(
        [combined_z(r[f"{a}_mean"], r[f"{a}_se"], r[f"{b}_mean"], r[f"{b}_se"]) for _, r in paper.iterrows()],
        index=paper["task"],
    )

    def tasks_claim(label: str, d: pd.DataFrame) -> str:
        up, p_up = beyond_chance(list(d["z"]), list(d["seeds"]), +1)
        down, p_down = beyond_chance(list(d["z"]), list(d["seeds"]), -1)
        word = (
            "cannot tell"
            if np.isnan(p_up)
            else "disagrees"
            if p_down < 0.05
            else "agrees"
            if p_up < 0.05
            else "cannot tell"
        )
        wins = int((d["diff"] > 0).sum())
        odds = "" if np.isnan(p_up) else f" (p = {p_up:.2g})", "" if np.isnan(p_down) else f" (p = {p_down:.2g})"
        return (
            f"- {label}: the thesis has {a} above {b} on all {len(d)} (by more than 2 s.e. on "
            f"{int((paper_z.loc[d['task']] > 2).sum())}): **{word}** (here the mean is above on {wins} of "
            f"{len(d)}; above by more than 2 s.e. on {up}{odds[0]}, below on {down}{odds[1]})"
        )

    def mean_claim(label: str, domain: str) -> str:
        tasks = paper if domain == "all" else paper[paper["domain"] == domain]
        thesis = {m: float((tasks[f"{m}_mean"] / tasks["expert"]).mean()) for m in (a, b)}
        va, la, ha = interval(domain, a, "mean")
        vb, lb, hb = interval(domain, b, "mean")
        word = "cannot tell" if seeds < 2 else "agrees" if la > hb else "disagrees" if ha < lb else "cannot tell"
        return (
            f"- {label}: {a}'s expert-normalised mean above {b}'s (the thesis: {thesis[a]:.2f} against "
            f"{thesis[b]:.2f}): **{word}** (here {va:.2f} [{la:.2f}, {ha:.2f}] against {vb:.2f} [{lb:.2f}, {hb:.2f}]"
            + ("; 'agrees' needs the intervals apart)" if seeds >= 2 else "; one seed: no interval to tell them apart)")
        )

    lines += [
        "",
        "**Against the thesis** (Table A.1 and figure 4.4), one claim at a time, each read off the thesis's Table "
        f"A.1. A task-count claim **disagrees** where {a} is behind {b} further than chance explains, **agrees** "
        f"where it is ahead further than chance explains and behind nowhere so, and cannot tell otherwise; p is "
        f"the chance of a result at least that far that way if the two did equally well on every task (the "
        f"smaller of two tests, the number of tasks beyond 2 s.e. and the farthest task times the tasks, "
        f"doubled), and below 0.05 counts. A mean claim agrees (disagrees) where the two intervals are apart "
        f"with {a} above (below).",
        "",
        tasks_claim(f"{n} tasks", per),
        mean_claim("all tasks", "all"),
    ]
    for domain, d in per.groupby("domain", sort=False):
        lines += [tasks_claim(domain, d), mean_claim(domain, domain)]
    lines += ["", "What limits every claim here: " + scale_note]
    return "\n".join(lines) + "\n"
