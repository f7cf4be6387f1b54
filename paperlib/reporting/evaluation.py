"""The 12-task evaluation: expert normalisation, table A.1 beside the paper's values, rliable aggregates."""

from __future__ import annotations

from importlib import resources

import numpy as np
import pandas as pd

from paperlib.rl.envs import TASKS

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
    order = {t: i for i, t in enumerate(TASKS)}  # the thesis's order: walker, quadruped, jaco
    for _, p in paper.sort_values("task", key=lambda t: t.map(order)).iterrows():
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
        paper_tasks=len(paper),
    )


def verdict(w: dict, a: str = "same", b: str = "urlb_diayn") -> str:
    # A higher mean is not a win with 2 seeds: the sentence gives both counts, as the task-by-task verdict does.
    return (
        f"{a}'s mean return is above {b}'s on {w['ours']} of {w['tasks']} task{'s' * (w['tasks'] != 1)} in this run, "
        f"by more than 2 "
        f"combined standard errors on {w['ours_clear']}; the paper's is above on {w['paper']} of {w['paper_tasks']} "
        f"(and above URLB's best other method on {w['paper_vs_other_best']} of {w['paper_tasks']})."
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


def bootstrap_narrowing(runs: int) -> float:
    """How much narrower a bootstrap interval of a mean of `runs` values is than its standard error implies.

    Resampling n values with replacement gives the mean a variance of (n - 1) / n times the usual s² / n, and
    stratifying by task keeps that ratio for the mean over tasks: 1 - sqrt((n - 1) / n), 29% at 2 runs, 11% at 5.
    """
    return 1 - np.sqrt((runs - 1) / runs)


def bootstrap_caveat(runs: int) -> str:
    """Why a stratified-bootstrap interval over `runs` runs a task is too narrow, in the verdict's words."""
    return (
        f"the bootstrap redraws from only {runs} values per task, so these intervals are narrower than the "
        f"uncertainty they stand for (the mean's by {bootstrap_narrowing(runs):.0%})"
    )


def performance_profile(scores: dict, thresholds: np.ndarray, reps: int):
    """Fraction of runs above each normalised-score threshold, with bootstrap CIs (rliable)."""
    from rliable import library as rly

    return rly.create_performance_profile(scores, thresholds, reps=reps)


def combined_z(mean_a, se_a, mean_b, se_b) -> float:
    """a's mean minus b's in combined standard errors; nan if either side has no s.e. (one seed: an s.e. of
    the other side alone would overstate the gap) or both have none to speak of (every seed alike)."""
    se = float(np.hypot(se_a, se_b))
    return (mean_a - mean_b) / se if se > 0 else float("nan")  # hypot propagates a nan


def chance_beyond(z: float, n_a: int, n_b: int) -> tuple[float, float]:
    """How often chance alone puts a method at least |z| combined s.e. ahead of an equal one, one-sided, with
    n_a and n_b seeds: (where the two vary alike across seeds: Student's t, n_a + n_b - 2 degrees of freedom,
    exact for equal seed counts; the most it can be, however unlike their spreads: min(n) - 1, Welch's
    bound). nan where a side has one seed (no s.e.)."""
    from scipy import stats

    if min(n_a, n_b) < 2 or np.isnan(z):
        return float("nan"), float("nan")
    return float(stats.t.sf(abs(z), n_a + n_b - 2)), float(stats.t.sf(abs(z), min(n_a, n_b) - 1))


def expected_beyond(seed_counts, z: float = 2.0) -> tuple[int, float, float]:
    """Of comparisons with these seed counts (n_a, n_b), how many have an s.e. (2 seeds or more a side), and
    how many of those chance alone would put past z combined s.e. either way with no true difference
    anywhere: (count, Student's t, Welch's bound). An expected count: it holds however the gaps correlate."""
    chances = [c for c in (chance_beyond(z, a, b) for a, b in seed_counts) if not np.isnan(c[0])]
    return len(chances), 2 * sum(c[0] for c in chances), 2 * sum(c[1] for c in chances)


def paired_differences(norm: pd.DataFrame, a: str, b: str) -> pd.DataFrame:
    """`a`'s expert-normalised final return minus `b`'s, per task and seed: the two runs of one seed fine-tune
    from one pretraining snapshot, so they are a pair. Seeds that only one method has are left out."""
    both = norm[norm["method"].isin([a, b])]
    wide = both.pivot_table(index=["domain", "task", "seed"], columns="method", values="normalised").dropna()
    if a not in wide.columns or b not in wide.columns:
        return pd.DataFrame(columns=["domain", "task", "seed", "d"])
    return (wide[a] - wide[b]).rename("d").reset_index()


EXACT_PAIRS = 40  # up to this many pairs the mean's test is exact (two halves of 2^20 sign patterns each)
MONTE_CARLO_DRAWS = 200_000


def _task_weights(pairs: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Each pair's task index and its weight in the mean over tasks of each task's seeds' mean."""
    tasks = pd.factorize(pairs["task"])[0]
    counts = np.bincount(tasks)
    return tasks, 1.0 / (len(counts) * counts[tasks])


def _all_sums(v: np.ndarray) -> np.ndarray:
    """Σ s_k v_k over every sign pattern s of v (2^len(v) values)."""
    sums = np.zeros(1)
    for x in v:
        sums = np.concatenate([sums + x, sums - x])
    return sums


def sign_flip_p(pairs: pd.DataFrame, statistic: str, draws: int | None = None, seed: int = 0) -> tuple[float, float]:
    """One-sided p-values (a ahead, a behind) of a paired sign-flip test: under "the two methods are
    exchangeable on each task and snapshot", each pair's difference is as likely negated, so the statistic
    over every pattern of flips is its chance distribution. No normality, no equal spreads, ties counted
    against the claim. `statistic`: "mean" (the mean difference over tasks, each task its seeds' mean) or
    "wins" (the tasks whose mean difference is positive). Exact (`sign_flip_method` says how) unless `draws`
    random patterns are asked for, or the mean has more than EXACT_PAIRS pairs."""
    if pairs.empty:
        return float("nan"), float("nan")
    d = pairs["d"].to_numpy(float)
    tasks, weight = _task_weights(pairs)
    if statistic == "wins" and draws is None:
        # tasks flip independently: each task's chance of a positive mean, then the count's exact distribution
        up = []
        for t in range(tasks.max() + 1):
            sums = _all_sums(d[tasks == t])
            up.append(np.mean(sums > 0))
        dist = np.ones(1)
        for q in up:  # Poisson-binomial, by convolution
            dist = np.convolve(dist, [1 - q, q])
        observed = int(sum(np.sum(d[tasks == t]) > 0 for t in range(tasks.max() + 1)))
        return float(dist[observed:].sum()), float(dist[: observed + 1].sum())
    if statistic == "mean" and draws is None and len(d) <= EXACT_PAIRS:
        v = d * weight
        observed = v.sum()
        tol = 1e-12 * max(1.0, abs(observed))
        half = len(v) // 2
        first, second = _all_sums(v[:half]), np.sort(_all_sums(v[half:]))
        total = len(first) * len(second)
        above = len(second) - np.searchsorted(second, observed - tol - first, side="left")
        below = np.searchsorted(second, observed + tol - first, side="right")
        return float(above.sum() / total), float(below.sum() / total)
    per_task = np.zeros((tasks.max() + 1, len(d)))
    per_task[tasks, np.arange(len(d))] = 1.0
    per_task /= per_task.sum(axis=1, keepdims=True)  # each task's seeds' mean

    def value(x: np.ndarray) -> np.ndarray:  # x: [patterns, pairs]
        task_means = x @ per_task.T
        return task_means.mean(axis=1) if statistic == "mean" else (task_means > 0).sum(axis=1).astype(float)

    signs = np.random.default_rng(seed).choice([-1.0, 1.0], size=(draws or MONTE_CARLO_DRAWS, len(d)))
    signs[0] = 1.0  # the observed pattern is one of them
    chance, observed = value(signs * d), value(d[None])[0]
    tol = 1e-12 * max(1.0, abs(observed))
    return float(np.mean(chance >= observed - tol)), float(np.mean(chance <= observed + tol))


def sign_flip_method(pairs: pd.DataFrame, statistic: str) -> str:
    """How `sign_flip_p` (with its defaults) computes the p-values for these pairs, for the verdict to say."""
    n = len(pairs)
    if statistic == "wins":
        return "exact: each task's chance of a positive mean over all its sign patterns, then the count's distribution"
    if n <= EXACT_PAIRS:
        return f"exact: all {2**n:,} sign patterns of its {n} pairs"
    return f"Monte Carlo: {MONTE_CARLO_DRAWS:,} random sign patterns of its {n} pairs"


def task_z(table: pd.DataFrame, a: str, b: str) -> list[float]:
    """Per row of Table A.1: `a`'s final return minus `b`'s in combined standard errors."""
    return [
        combined_z(r[f"ours_{a}_mean"], r[f"ours_{a}_se"], r[f"ours_{b}_mean"], r[f"ours_{b}_se"])
        for _, r in table.iterrows()
    ]


def in_se(z: float) -> str:
    """'+2.6 s.e.'; two decimals next to the 2 s.e. line, so that a gap just short of it never reads as on it."""
    if 1.95 <= abs(z) < 2.05:
        return f"{np.trunc(z * 100) / 100:+.2f} s.e."  # truncated: 1.999 reads 1.99, never 2.00
    return f"{z:+.1f} s.e."


def where_word(z: float) -> str:
    """A comparison's word: above or below past 2 combined s.e., level within; 'no s.e.' where a side has one seed."""
    return "no s.e." if np.isnan(z) else "above" if z > 2 else "below" if z < -2 else "level"


def aggregates_by_domain(norm: pd.DataFrame, methods, reps: int) -> pd.DataFrame:
    """`aggregates` over all tasks (domain 'all') and over each domain's tasks alone."""
    parts = [aggregates(score_matrix(norm, methods), reps).assign(domain="all")]
    for domain, d in norm.groupby("domain", sort=True):
        parts.append(aggregates(score_matrix(d, methods), reps).assign(domain=domain))
    agg = pd.concat(parts, ignore_index=True)
    return agg[["domain", *[c for c in agg.columns if c != "domain"]]]


def task_words(norm: pd.DataFrame, paper: pd.DataFrame, a: str, b: str) -> dict[str, str]:
    """Each task's word for `a` against `b` (above, level, below: 2 combined s.e.) from the finals in `norm`."""
    table = table_a1(norm, [a, b], paper[paper["task"].isin(norm["task"])])
    return {r["task"]: where_word(z) for (_, r), z in zip(table.iterrows(), task_z(table, a, b))}


def words_since_fewer_seeds(norm: pd.DataFrame, paper: pd.DataFrame, a: str, b: str, fewer: int = 2) -> list[str]:
    """Where the finals have more seeds than `fewer`: each task whose word for `a` against `b` differs between
    its first `fewer` seeds and all of them (what the added seeds changed), as verdict lines; none otherwise."""
    return changed_words(norm, lambda rows: task_words(rows, paper, a, b), "task", fewer)


def changed_words(data: pd.DataFrame, words, noun: str, fewer: int = 2) -> list[str]:
    """Where `data` (rows with a seed) has more seeds than `fewer`: which of the words `words(rows)` gives
    (label → word; each label a `noun`: task, claim, comparison) differ between its first `fewer` seeds and all
    of them, as verdict lines; none otherwise."""
    seeds = sorted(data["seed"].unique())
    if len(seeds) <= fewer:
        return []
    then, now = words(data[data["seed"].isin(seeds[:fewer])]), words(data)
    changed = [f"{k}: {then.get(k)} → {w}" for k, w in now.items() if then.get(k) != w]
    many = f"{noun}{'s' * (len(now) != 1)}"
    return [
        "",
        f"**Since {fewer} seeds** (seeds {', '.join(map(str, seeds[:fewer]))} against all {len(seeds)}): "
        + (
            f"{len(changed)} of {len(now)} {many} changed {'its' if len(changed) == 1 else 'their'} word: "
            + "; ".join(changed)
            if changed
            else f"no {noun}'s word changed ({len(now)} {many})"
        )
        + ".",
    ]


def verdict_12_tasks(
    table: pd.DataFrame,
    norm: pd.DataFrame,
    agg: pd.DataFrame,
    paper: pd.DataFrame,
    scale_note: str,
    a: str = "same",
    b: str = "urlb_diayn",
) -> str:
    """Table A.1 and figure 4.4 against the thesis, claim by claim: `a` against `b` per task in combined
    standard errors (descriptive), each claim over all tasks and per domain judged by a paired sign-flip test
    on the expert-normalised finals `norm` (`sign_flip_p`), and the rliable aggregates (`aggregates_by_domain`)."""
    rows = [
        dict(
            domain=r["domain"],
            task=r["task"],
            diff=r[f"ours_{a}_mean"] - r[f"ours_{b}_mean"],
            z=z,
            where=where_word(z),
            seeds=(int(r[f"ours_{a}_seeds"]), int(r[f"ours_{b}_seeds"])),
        )
        for (_, r), z in zip(table.iterrows(), task_z(table, a, b))
    ]
    per = pd.DataFrame(rows)
    domains = list(dict.fromkeys(per["domain"]))
    whole = "all tasks" if len(domains) > 1 else f"{domains[0]}'s {len(per)} tasks"  # one domain: no domain lines
    if len(per) == 1:  # one task's part of the table
        whole = per["task"].iloc[0]
    count = per["where"].value_counts()
    n_above, n_below, n = int(count.get("above", 0)), int(count.get("below", 0)), len(per)
    seeds = min(min(s) for s in per["seeds"])
    least = int(per.groupby("domain").size().min())  # a domain's tasks: 4 in URLB
    alike, bound = chance_beyond(2.0, seeds, seeds)
    weighed, by_t, by_welch = expected_beyond(per["seeds"])
    lines = [
        f"**{a} against {b}, task by task** (final return, difference in combined standard errors over "
        f"seeds; above or below: more than 2 s.e."
        + (
            f"; with {seeds} seeds a side chance alone goes that far one way {alike:.0%} of the time where the "
            f"two vary alike across seeds, up to {bound:.0%} where they do not: a label, not a test"
            if not np.isnan(alike)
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
        f"Over {n} task{'s' * (n != 1)}: {a} above {b} on {n_above}, level on {int(count.get('level', 0))}, below on "
        f"{n_below}"
        + (f", without an s.e. (one seed) on {int(count['no s.e.'])}" if count.get("no s.e.", 0) else "")
        + (
            f"; with no true difference on any task, chance alone would put about {by_t:.1f} of these "
            f"{weighed} above or below (up to {by_welch:.1f} by Welch's bound)"
            if weighed
            else ""
        )
        + ".",
        "",
    ]
    lines += [
        "**Aggregates** (expert-normalised, rliable, 95% stratified-bootstrap intervals"
        + (f"; with {seeds} runs a task {bootstrap_caveat(seeds)}" if seeds >= 2 else "")
        + "):",
        "",
    ]
    lines += [
        f"- {r.domain if r.domain != 'all' else whole}, {r.method} {r.metric}: {r.value:.2f} "
        + (f"[{r.ci_low:.2f}, {r.ci_high:.2f}]" if seeds >= 2 else "(one seed: no interval)")
        for r in agg.itertuples()
        if len(domains) > 1 or r.domain == "all"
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
    pairs = paired_differences(norm, a, b)

    def word(p_up: float, p_down: float, lean: float) -> str:
        """The claim's word in bold; a 'cannot tell' says which way the data leans (`lean`: above 0 the thesis's)."""
        said = "opposite" if p_down < 0.05 else "agrees" if p_up < 0.05 else "cannot tell"  # nan: cannot tell
        if said != "cannot tell" or lean == 0 or np.isnan(lean):
            return f"**{said}**"
        return f"**{said}**, leaning " + ("the thesis's way" if lean > 0 else "the other way")

    def tasks_claim(label: str, d: pd.DataFrame) -> str:
        p_up, p_down = sign_flip_p(pairs[pairs["task"].isin(d["task"])], "wins")
        wins, clear = int((d["diff"] > 0).sum()), int((paper_z.loc[d["task"]] > 2).sum())
        thesis = (
            f"on all {len(d)} (by more than 2 s.e. on {clear})"
            if len(d) > 1
            else f"(by {'more' if clear else 'less'} than 2 s.e.)"
        )
        said = word(p_up, p_down, wins - len(d) / 2)
        if 0.5 ** len(d) > 0.05 and "cannot tell" in said:  # not the data's fault: no count of so few tasks can agree
            said += f"; no count of {len(d)} task{'s' * (len(d) > 1)} can agree"
        return (
            f"- {label}: the thesis has {a} above {b} {thesis}: {said} (here above on {wins} of "
            f"{len(d)}: p = {p_up:.2g} for that many or more, {p_down:.2g} for that few or fewer, "
            f"{sign_flip_method(pairs[pairs['task'].isin(d['task'])], 'wins')}; by more than 2 "
            f"s.e. above on {int((d['where'] == 'above').sum())}, below on {int((d['where'] == 'below').sum())})"
        )

    def mean_claim(label: str, domain: str) -> str:
        tasks = paper if domain == "all" else paper[paper["domain"] == domain]
        thesis = {m: float((tasks[f"{m}_mean"] / tasks["expert"]).mean()) for m in (a, b)}
        mine = pairs if domain == "all" else pairs[pairs["domain"] == domain]
        p_up, p_down = sign_flip_p(mine, "mean")
        va, la, ha = interval(domain, a, "mean")
        vb, lb, hb = interval(domain, b, "mean")
        return (
            f"- {label}: {a}'s expert-normalised mean above {b}'s (the thesis: {thesis[a]:.2f} against "
            f"{thesis[b]:.2f}): {word(p_up, p_down, va - vb)} (here {va:.2f} [{la:.2f}, {ha:.2f}] against {vb:.2f} "
            f"[{lb:.2f}, {hb:.2f}]: p = {p_up:.2g} for a mean gap that large or larger, {p_down:.2g} for one "
            f"that small or smaller, {sign_flip_method(mine, 'mean')})"
        )

    lines += [
        "",
        "**Against the thesis** (Table A.1 and figure 4.4), one claim at a time, each read off the thesis's Table "
        f"A.1. Each is judged by a paired sign-flip test: the two runs of one seed fine-tune from one pretraining "
        f"snapshot, and if {a} and {b} were interchangeable, each such pair's difference would be as likely "
        f"reversed; p is the share of all those reversals giving a result at least as far that way (for a task "
        f"count, the tasks where {a}'s mean is above; for a mean, the expert-normalised mean difference). A claim "
        f"**agrees** where p < 0.05 with {a} ahead, **opposite** where p < 0.05 with {a} behind, and cannot tell "
        f"otherwise, saying which way the data leans. "
        + (
            f"A task count is weak with few tasks, whatever the seeds: by chance {a}'s mean is above on each task "
            f"half the time, so above on all {least} tasks of a domain has p about 1/{2**least}, above 0.05: a "
            f"domain's task count cannot agree, and its mean is its test."
            if n > 1
            else f"One task's count (above or not) cannot settle the claim: by chance {a}'s mean is above half "
            f"the time. Its mean can only where its {seeds} pairs' {2**seeds} reversals let p fall below 0.05 "
            + (
                f"(here p can reach {1 / 2**seeds:.2g}); the whole Table A.1 judges both."
                if 2**seeds > 20
                else f"(here p is at least {1 / 2**seeds:.2g}: it cannot); the whole Table A.1 judges both."
            )
        ),
        "",
        tasks_claim(whole if len(domains) == 1 and n > 1 else f"{n} task{'s' * (n != 1)}", per),
        mean_claim(whole, "all"),
    ]
    if len(domains) > 1:  # one domain's claims are the lines above
        for domain, d in per.groupby("domain", sort=False):
            lines += [tasks_claim(domain, d), mean_claim(domain, domain)]
    lines += words_since_fewer_seeds(norm, paper, a, b)
    lines += ["", "What limits every claim here: " + scale_note]
    return "\n".join(lines) + "\n"
