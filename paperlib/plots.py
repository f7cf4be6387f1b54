"""Figures and tables of the thesis, drawn from the runs' eval tables into the profile's figures folder."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless by default; notebooks show the saved files
import matplotlib.pyplot as plt
import pandas as pd
import seaborn as sns

from . import dag, paths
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


def make_figure(figure_id: str, profile: str | Profile, build: str | Path = "build") -> list[Path]:
    """Draw `figure_id` for `profile` from its runs; returns the files written."""
    profile = get_profile(profile) if isinstance(profile, str) else profile
    runs = dag.get_figure_runs(figure_id, profile)
    folder = paths.figures_dir(build, profile.name)
    if figure_id == "table-3.1":
        t = table_3_1()
        return [atomic_write(_out(folder, figure_id, ".md"), lambda tmp: Path(tmp).write_text(t.to_markdown(index=False))),
                atomic_write(_out(folder, figure_id, ".tex"), lambda tmp: Path(tmp).write_text(
                    t.to_latex(index=False, caption="Fine-tuning methods (thesis Table 3.1), from paperlib.methods.",
                               label="tab:methods"))),
                write_table(t, _out(folder, figure_id, ".csv"))]
    curves = read_eval_curves([dag.eval_table(build, profile, r) for r in runs])
    frames = max(r.frames for r in runs)
    seeds = sorted({r.seed for r in runs})
    what = {"figure-4.2": "fine-tuning on walker_run (thesis Fig. 4.2)",
            "figure-4.3": "long fine-tuning on walker_run (thesis Fig. 4.3)"}[figure_id]
    title = f"{what}\nprofile={profile.name}, {frames} frames, seeds={seeds}, mean ± s.e."
    fig = return_curves(curves, title)
    written = _save(fig, folder, figure_id)
    finals = final_returns(curves).groupby("method")["episode_return"].agg(["mean", "sem", "count"]).reset_index()
    written.append(write_table(curves, _out(folder, figure_id, "_curves.csv")))
    written.append(write_table(finals, _out(folder, figure_id, "_final.csv")))
    return written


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
