"""Figures and tables of the thesis, drawn from the runs' eval tables into the profile's figures folder."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless by default; notebooks show the saved files
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import seaborn as sns

from . import dag, evaluation, paths
from .config import Profile, get_profile
from .methods import METHODS
from .results import aggregate_over_seeds, atomic_write, final_returns, read_eval_curves, write_table


def _out(folder: Path, figure_id: str, suffix: str) -> Path:
    return folder / f"{figure_id}{suffix}"  # not with_suffix: ids like "figure-4.2" contain a dot


def _save(fig, folder: Path, figure_id: str) -> list[Path]:
    written = []
    for ext in ("png", "pdf"):
        written.append(atomic_write(_out(folder, figure_id, f".{ext}"),
                                    lambda tmp, e=ext: fig.savefig(tmp, format=e, dpi=150, bbox_inches="tight")))
    plt.close(fig)
    return written


def return_curves(curves: pd.DataFrame, title: str, ax=None):
    """Mean ± standard error over seeds of the eval return against frames, one line per method."""
    agg = aggregate_over_seeds(curves)
    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 4.2))
    palette = dict(zip(METHODS, sns.color_palette("tab10", len(METHODS))))
    order = [m for m in METHODS if m in set(agg["method"])]  # registry order, as in Table 3.1
    for method in order:
        g = agg[agg["method"] == method]
        label = f"{METHODS[method].label} (n={int(g['seeds'].max())})"
        ax.plot(g["frame"], g["mean"], label=label, color=palette[method])
        ax.fill_between(g["frame"], g["mean"] - g["se"], g["mean"] + g["se"], alpha=0.2, color=palette[method])
    ax.set_xlabel("fine-tuning frames")
    ax.set_ylabel("episode return")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7)
    return ax.figure


def table_3_1() -> pd.DataFrame:
    """Thesis Table 3.1, rendered from the method registry."""
    return pd.DataFrame([dict(method=m.name, name=m.label, class_=m.klass, skill_input=m.skill_input,
                              trained=m.trained, pretrained=m.pretrained) for m in METHODS.values()]
                        ).rename(columns={"class_": "class"})


def _write_text(path: Path, text: str) -> Path:
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def _write_tables(t: pd.DataFrame, folder: Path, figure_id: str, caption: str, label: str) -> list[Path]:
    """The same table as markdown (caption first), LaTeX and CSV."""
    return [_write_text(_out(folder, figure_id, ".md"), f"{caption}\n\n{t.to_markdown(index=False)}\n"),
            _write_text(_out(folder, figure_id, ".tex"), t.to_latex(index=False, caption=caption, label=label)),
            write_table(t, _out(folder, figure_id, ".csv"))]


def _describe(profile: Profile, runs) -> str:
    budgets = sorted({r.budget for r in runs if isinstance(r, dag.FinetuneRun)})
    return (f"profile={profile.name}, {'/'.join(map(str, budgets))} fine-tuning frames, "
            f"{profile.pretrain_frames} pretraining frames, seeds={sorted({r.seed for r in runs})}")


def _curve_figure(figure_id, profile, runs, curves, folder, build):
    what = {"figure-4.2": "fine-tuning on walker_run (thesis Fig. 4.2)",
            "figure-4.3": "long fine-tuning on walker_run (thesis Fig. 4.3)"}[figure_id]
    fig = return_curves(curves, f"{what}\n{_describe(profile, runs)}, mean ± s.e.")
    finals = final_returns(curves).groupby("method")["episode_return"].agg(["mean", "sem", "count"]).reset_index()
    return [*_save(fig, folder, figure_id), write_table(curves, _out(folder, figure_id, "_curves.csv")),
            write_table(finals, _out(folder, figure_id, "_final.csv"))]


def _table_a1(figure_id, profile, runs, curves, folder, build):
    paper = evaluation.paper_table()
    finals = final_returns(curves)
    t = evaluation.table_a1(finals, dag.TWELVE_TASK_METHODS, paper)
    shown = [c for c in t.columns if not c.endswith(("_mean", "_se", "_seeds"))]
    caption = (f"Table A.1 reproduced: return after fine-tuning ({_describe(profile, runs)}); paper values "
               f"(1e5 fine-tuning frames after 2e6 pretraining, 3 seeds) beside ours, mean ± s.e. over seeds. "
               + evaluation.verdict(evaluation.wins(t, paper)))
    return [*_write_tables(t[shown], folder, figure_id, caption, "tab:twelve-tasks"),
            write_table(t, _out(folder, figure_id, "_full.csv")),
            _write_text(_out(folder, figure_id, "_verdict.txt"), evaluation.verdict(evaluation.wins(t, paper)) + "\n")]


def _figure_4_4(figure_id, profile, runs, curves, folder, build):
    methods = list(dag.TWELVE_TASK_METHODS)
    norm = evaluation.normalised_finals(final_returns(curves))
    scores = evaluation.score_matrix(norm, methods)
    agg = evaluation.aggregates(scores, profile.bootstrap_reps)
    thresholds = np.linspace(0.0, 1.2, 61)
    prof, prof_ci = evaluation.performance_profile(scores, thresholds, profile.bootstrap_reps)

    fig = plt.figure(figsize=(15, 8.5))
    grid = fig.add_gridspec(2, 12, hspace=0.45, wspace=1.2)  # top: 3 domains x 4 columns; bottom: 4 x 3
    palette = dict(zip(methods, sns.color_palette("tab10", len(methods))))
    for i, domain in enumerate(("walker", "quadruped", "jaco")):
        ax = fig.add_subplot(grid[0, 4 * i:4 * i + 4])
        d = norm[norm["domain"] == domain]
        tasks = sorted(d["task"].unique())
        sns.barplot(d, x="task", y="normalised", hue="method", hue_order=methods, errorbar="se", ax=ax,
                    palette=palette, order=tasks)
        ax.set_xticks(ax.get_xticks(), [t.replace(domain + "_", "").replace("reach_", "").replace("_", "\n")
                                        for t in tasks], fontsize=8)
        ax.set(title=domain, xlabel="", ylabel="expert-normalised return" if i == 0 else "")
        if i:
            ax.get_legend().remove()
    for j, metric in enumerate(("IQM", "mean", "optimality gap")):
        ax = fig.add_subplot(grid[1, 3 * j:3 * j + 3])
        a = agg[agg["metric"] == metric]
        ax.barh(a["method"], a["value"], xerr=[a["value"] - a["ci_low"], a["ci_high"] - a["value"]],
                color=[palette[m] for m in a["method"]])
        ax.set(title=metric, xlabel="expert-normalised score\n(95% stratified-bootstrap CI)")
        if j:
            ax.set_yticklabels([])
    ax = fig.add_subplot(grid[1, 9:12])
    for m in methods:
        ax.plot(thresholds, prof[m], color=palette[m], label=m)
        ax.fill_between(thresholds, prof_ci[m][0], prof_ci[m][1], color=palette[m], alpha=0.2)
    ax.set(title="performance profile", xlabel="normalised score τ", ylabel="fraction of runs > τ")
    ax.legend(fontsize=7)
    fig.suptitle(f"Expert-normalised return on the 12 URLB tasks (thesis Fig. 4.4); {_describe(profile, runs)}",
                 fontsize=10)
    return [*_save(fig, folder, figure_id), write_table(norm, _out(folder, figure_id, "_normalised.csv")),
            write_table(agg, _out(folder, figure_id, "_aggregates.csv"))]


def _figure_contrastive(figure_id, profile, runs, curves, folder, build):
    """Zero-shot return of method B per task, beside a random policy and `same` fine-tuned."""
    zero = read_eval_curves([dag.zero_shot_table(build, profile, r) for r in runs
                             if isinstance(r, dag.ContrastiveRun)])
    tuned = final_returns(curves).assign(method=lambda d: "same, fine-tuned " + d["frame"].astype(str) + " frames")
    rows = pd.concat([zero[["task", "method", "seed", "episode_return"]],
                      tuned[["task", "method", "seed", "episode_return"]]], ignore_index=True)
    # the random policy is evaluated in every contrastive run: keep one set per seed
    rows = rows.drop_duplicates(["task", "method", "seed"])
    fig, ax = plt.subplots(figsize=(8, 4.2))
    sns.barplot(rows, x="task", y="episode_return", hue="method", errorbar="se", ax=ax,
                order=sorted(rows["task"].unique()))
    ax.set(xlabel="", ylabel="episode return",
           title=f"Zero-shot adaptation of the contrastive representation (thesis Sec. 3.2)\n{_describe(profile, runs)}, "
                 f"mean ± s.e. over seeds")
    ax.legend(fontsize=7)
    summary = rows.groupby(["task", "method"])["episode_return"].agg(["mean", "sem", "count"]).reset_index()
    return [*_save(fig, folder, figure_id), write_table(rows, _out(folder, figure_id, "_returns.csv")),
            write_table(summary, _out(folder, figure_id, "_summary.csv"))]


_DRAW = {"figure-4.2": _curve_figure, "figure-4.3": _curve_figure, "figure-4.4": _figure_4_4,
         "table-A.1": _table_a1, "figure-contrastive": _figure_contrastive}


def make_figure(figure_id: str, profile: str | Profile, build: str | Path = "build") -> list[Path]:
    """Draw `figure_id` for `profile` from its runs; returns the files written."""
    profile = get_profile(profile) if isinstance(profile, str) else profile
    runs = dag.get_figure_runs(figure_id, profile)
    folder = paths.figures_dir(build, profile.name)
    if figure_id == "table-3.1":
        return _write_tables(table_3_1(), folder, figure_id,
                             "Fine-tuning methods (thesis Table 3.1), generated from paperlib.methods.METHODS.",
                             "tab:methods")
    curves = read_eval_curves([dag.eval_table(build, profile, r) for r in runs if isinstance(r, dag.FinetuneRun)])
    return _DRAW[figure_id](figure_id, profile, runs, curves, folder, build)


def pretraining_diagnostics(metrics: pd.DataFrame, title: str = ""):
    """What DIAYN learned over time: discriminator accuracy (chance = 1/16) and intrinsic reward."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    if len(metrics):
        axes[0].plot(metrics["frame"], metrics["disc_acc"])
        axes[1].plot(metrics["frame"], metrics["intrinsic_reward"])
    axes[0].axhline(1 / 16, ls="--", c="gray", label="chance")
    axes[0].set(xlabel="frame", ylabel="discriminator accuracy", ylim=(0, 1))
    axes[0].legend()
    axes[1].set(xlabel="frame", ylabel="intrinsic reward log q(z|s') - log p(z)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def skill_trajectories(rollouts: dict, coords=(0, 1), title: str = ""):
    """Each skill's path in two body coordinates (walker: root height and forward position)."""
    q, names = rollouts["qpos"], rollouts["joint_names"]
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    colors = sns.color_palette("husl", q.shape[0])
    for k in range(q.shape[0]):
        ax.plot(q[k, :, coords[1]], q[k, :, coords[0]], color=colors[k], label=f"z={k}", lw=1)
        ax.plot(q[k, -1, coords[1]], q[k, -1, coords[0]], "o", color=colors[k], ms=3)
    ax.set(xlabel=names[coords[1]], ylabel=names[coords[0]], title=title)
    ax.legend(fontsize=6, ncol=4)
    return fig


def skill_filmstrip(rollouts: dict, title: str = ""):
    """A row of frames per skill; None when rendering was not available."""
    images = rollouts["images"]
    if images is None:
        return None
    k, n = images.shape[:2]
    fig, axes = plt.subplots(k, n, figsize=(n * 0.9, k * 0.9), squeeze=False)
    for i in range(k):
        for j in range(n):
            axes[i, j].imshow(images[i, j])
            axes[i, j].axis("off")
        axes[i, 0].text(-5, images.shape[2] / 2, f"z={i}", ha="right", va="center", fontsize=6)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig
