"""Figures and tables of the thesis, drawn from the runs' eval tables into the profile's figures folder."""

from __future__ import annotations

import textwrap
from dataclasses import dataclass
from pathlib import Path

# No matplotlib.use() here: a notebook keeps its inline backend (so its plots show), and a script
# without a display gets Agg from matplotlib's own fallback.
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import seaborn as sns

from paperlib.experiment.methods import METHODS
from paperlib.experiment.profiles import Profile, scale, short_number
from paperlib.pipeline.outputs import aggregate_over_seeds, final_returns, write_table, write_text
from paperlib.reporting import evaluation
from paperlib.reporting.evaluation import mean_pm
from paperlib.rl.checkpoint import atomic_write
from paperlib.rl.envs import TASKS

# One colour per method in every figure, in the registry's order (a new method gets the next colour).
METHOD_COLOURS: dict[str, tuple] = dict(zip(METHODS, sns.color_palette("tab10", max(10, len(METHODS)))))
CAPTION_CHARS = 180  # a line of figure 4.4's 10-point caption across its 15 inches


@dataclass
class FigureInputs:
    """What a figure is drawn from: the experiment registry's record and the runs' results, read for it."""

    figure_id: str
    title: str
    profile: Profile
    description: str  # profile, frames and seeds, for captions
    curves: pd.DataFrame  # the fine-tuning runs' eval tables
    zero_shot: pd.DataFrame  # the contrastive runs' zero-shot tables
    methods: list  # the fine-tuning methods, in the order the figure's record lists them
    provenance: pd.DataFrame  # one row per run: commit, seed, frames, wall time, fps, date


def _out(folder: Path, figure_id: str, suffix: str) -> Path:
    return folder / f"{figure_id}{suffix}"  # not with_suffix: ids like "figure-4.2" contain a dot


def _save(fig, folder: Path, figure_id: str) -> list[Path]:
    written = []
    for ext in ("png", "pdf"):
        written.append(
            atomic_write(
                _out(folder, figure_id, f".{ext}"),
                # no creation date in the PDF: a figure drawn again from the same runs is the same file
                lambda tmp, e=ext: fig.savefig(
                    tmp, format=e, dpi=150, bbox_inches="tight", metadata={"CreationDate": None} if e == "pdf" else None
                ),
            )
        )
    plt.close(fig)
    return written


def return_curves(curves: pd.DataFrame, title: str, ax=None):
    """Mean ± standard error over seeds of the eval return against frames, one line per method."""
    agg = aggregate_over_seeds(curves)
    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 4.2))
    palette = METHOD_COLOURS
    order = [m for m in METHODS if m in set(agg["method"])]  # registry order, as in Table 3.1
    for method in order:
        g = agg[agg["method"] == method]
        label = f"{METHODS[method].label} (n={int(g['seeds'].max())})"
        ax.plot(g["frame"], g["mean"], label=label, color=palette[method])
        ax.fill_between(g["frame"], g["mean"] - g["se"], g["mean"] + g["se"], alpha=0.2, color=palette[method])
    ax.set_xlabel("fine-tuning frames")
    ax.xaxis.set_major_formatter(lambda x, _: short_number(int(x)) if x >= 0 else "")
    ax.set_ylabel("episode return (mean ± s.e. over seeds)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside the axes: clear of the curves
    return ax.figure


def table_3_1() -> pd.DataFrame:
    """Thesis Table 3.1, rendered from the method registry."""
    return pd.DataFrame(
        [
            dict(
                method=m.name,
                name=m.label,
                class_=m.category,
                skill_input=m.skill_input_description,
                trained=m.trained_description,
                pretrained=m.pretrained,
            )
            for m in METHODS.values()
        ]
    ).rename(columns={"class_": "class"})


LATEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
                 "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}",
                 "<": r"\textless{}", ">": r"\textgreater{}", "±": r"$\pm$", "≈": r"$\approx$", "·": r"$\cdot$",
                 "→": r"$\to$", "z̃": r"$\tilde{z}$", "—": "---", "–": "--"}  # fmt: skip


def latex_text(text) -> str:
    """Text as pdflatex typesets it: LaTeX's special characters escaped, the few non-ASCII ones as math."""
    text, out, i = str(text), [], 0
    keys = sorted(LATEX_SPECIAL, key=len, reverse=True)  # "z̃" before "z"-free singles; longest match first
    while i < len(text):
        k = next((k for k in keys if text.startswith(k, i)), None)
        out.append(LATEX_SPECIAL[k] if k else text[i])
        i += len(k) if k else 1
    return "".join(out)


def _write_tables(t: pd.DataFrame, folder: Path, figure_id: str, caption: str, label: str) -> list[Path]:
    """The same table as markdown (caption first), LaTeX (booktabs; compiles with pdflatex) and CSV."""
    tex = t.rename(columns=latex_text).map(latex_text)
    latex = tex.to_latex(index=False, escape=False, caption=latex_text(caption), label=label)
    return [
        write_text(f"{caption}\n\n{t.to_markdown(index=False)}\n", _out(folder, figure_id, ".md")),
        write_text(latex, _out(folder, figure_id, ".tex")),
        write_table(t, _out(folder, figure_id, ".csv")),
    ]


def _compare(a: str, b: str, stats: pd.DataFrame) -> tuple[float, float, str]:
    """(difference, difference in combined standard errors (nan without seeds to estimate one), a phrase)
    of method a's final mean against b's."""
    ma, sa = stats.loc[a, "mean"], stats.loc[a, "se"]
    mb, sb = stats.loc[b, "mean"], stats.loc[b, "se"]
    z = evaluation.combined_z(ma, sa, mb, sb)
    spread = "no s.e. to weigh it by" if np.isnan(z) else evaluation.in_se(z)
    return ma - mb, z, f"{a} {mean_pm(ma, sa)} vs {b} {mean_pm(mb, sb)}: {_signed(ma - mb)}, {spread}"


def claim_verdict(z: float, z_needed: float = 2.0) -> str:
    """The bare word on a claim 'a > b' whose gap is z combined s.e.: agrees, opposite or cannot tell."""
    return "agrees" if z > z_needed else "opposite" if z < -z_needed else "cannot tell"  # nan: cannot tell


def claim_word(z: float, z_needed: float = 2.0) -> str:
    """The verdict on a claim 'a > b' whose gap is z combined s.e.: agrees past +z_needed, opposite past -z_needed
    (the data has the other order), else cannot tell, saying which way the gap leans."""
    word = claim_verdict(z, z_needed)
    if np.isnan(z):
        return f"**{word}** (no s.e. to weigh it by)"
    if word == "opposite":
        return f"**{word}** (the other way, by {evaluation.in_se(-z)[1:]})"
    if word == "cannot tell":
        lean = "the thesis's way" if z > 0 else "the other way"
        return f"**{word}** (within 2 s.e., leaning {lean})"
    return f"**{word}**"


def _claim(a: str, b: str, stats: pd.DataFrame, z_needed: float = 2.0) -> str:
    """The thesis says a > b: does the data agree (a ahead by > z_needed combined s.e.), say the opposite, or not tell?"""
    if a not in stats.index or b not in stats.index:
        return f"- {a} > {b}: not run"
    _, z, phrase = _compare(a, b, stats)
    return f"- {a} > {b}: {claim_word(z, z_needed)} ({phrase})"


def _chance_line(seed_counts) -> list[str]:
    """How many of these comparisons chance alone would put past 2 combined s.e., with no true difference
    anywhere: each word is one such gap, and a verdict of many words has some by chance (seed counts a, b)."""
    n, alike, bound = evaluation.expected_beyond(seed_counts)
    if not n:
        return []
    return [
        "",
        f"Each of the {n} comparisons just above is weighed at 2 combined s.e. With no true "
        f"difference anywhere, chance alone would put about {alike:.1f} of these {n} comparisons past "
        f"that line (Student's t; up to {bound:.1f} by Welch's bound): one word alone is weak evidence; words "
        f"that agree across comparisons are stronger.",
    ]


def _seed_counts(pairs, stats: pd.DataFrame) -> list[tuple[int, int]]:
    return [(stats.loc[a, "seeds"], stats.loc[b, "seeds"]) for a, b in pairs if a in stats.index and b in stats.index]


def final_stats(curves: pd.DataFrame) -> pd.DataFrame:
    """Per method: mean, s.e. and seeds of the return at the last evaluated frame."""
    finals = final_returns(curves)
    g = finals.groupby("method")
    out = pd.DataFrame(
        dict(
            mean=g["episode_return"].mean(),
            se=g["episode_return"].sem(),  # nan for one seed: no s.e., not 0
            seeds=g["seed"].nunique(),
            frame=g["frame"].max(),
        )
    )
    return out.sort_values("mean", ascending=False)


def _scale_note(profile: Profile, n: int, frames=None, thesis_frames: int = 0) -> str:
    """The scale beside the thesis's (`frames`: the fine-tuning lengths drawn, default the profile's; `thesis_frames`:
    the thesis's for this figure), and what `n` seeds a side (the data's, not the profile's) can tell."""
    alike, bound = evaluation.chance_beyond(2.0, n, n)
    return f"Scale: {scale(profile, frames, n, thesis_frames)}. With so few seeds a standard error is a rough guide" + (
        f": with {n} seeds a side, chance alone puts one method more than 2 combined standard errors ahead "
        f"of an equal one {alike:.0%} of the time each way where the two vary alike across seeds (Student's "
        f"t), up to {bound:.0%} where they do not (Welch's bound), against 2% for a normal distribution."
        if n >= 2
        else "; one seed has none."
    )


def _mean_seeds(r) -> str:
    """'414 ± 62 (n=2)' for a stats row; '500 (one seed)' says its count already."""
    return mean_pm(r["mean"], r["se"]) + ("" if int(r["seeds"]) < 2 else f" (n={int(r['seeds'])})")


def _signed(x: float) -> str:
    """'+12', '-3'; a gap that rounds to nothing reads '+0', never '-0'."""
    text = f"{x:+.0f}"
    return "+0" if text == "-0" else text


def _finals_line(stats: pd.DataFrame) -> str:
    """The final returns of `final_stats`, best first."""
    return (
        f"**Final return at {int(stats['frame'].max()):,} fine-tuning frames** (mean ± s.e. over seeds), best first: "
        + "; ".join(f"{m} {_mean_seeds(r)}" for m, r in stats.iterrows())
        + "."
    )


# The thesis's orderings 'a > b' that figures 4.2 and 4.3 weigh, in the order their verdicts list them.
FIGURE_4_2_CLAIMS = (
    ("same", "urlb_diayn"),
    ("simple", "urlb_diayn"),
    ("same", "ddpg"),
    ("simple", "ddpg"),
    ("ddpg", "urlb_diayn"),
    ("same", "scratch_ctrl"),
    ("same", "diayn_ctrl"),
    ("simple", "scratch_ctrl"),
    ("simple", "diayn_ctrl"),
    ("orig_diayn", "ddpg"),
    ("scratch_ctrl", "ddpg"),
    ("diayn_ctrl", "ddpg"),
)
THESIS_FIGURE_4_3_FRAMES = 2_000_000  # the thesis's figure 4.3 fine-tunes this long (its Table A.1: 100k)
FIGURE_4_3_CLAIMS = (
    ("same", "scratch_ctrl"),
    ("same", "diayn_ctrl"),
    ("simple", "scratch_ctrl"),
    ("simple", "diayn_ctrl"),
    ("diayn_ctrl", "scratch_ctrl"),
)


def claims_since_fewer_seeds(curves: pd.DataFrame, claims, fewer: int = 2) -> list[str]:
    """Where the curves have more seeds than `fewer`: each claim whose word differs between the first `fewer`
    seeds and all of them (what the added seeds changed), as verdict lines; none otherwise."""

    def words(rows: pd.DataFrame) -> dict[str, str]:
        stats = final_stats(rows)
        run = [(a, b) for a, b in claims if {a, b} <= set(stats.index)]
        return {f"{a} > {b}": claim_verdict(_compare(a, b, stats)[1]) for a, b in run}

    return evaluation.changed_words(curves, words, "claim", fewer)


def verdict_4_2(curves: pd.DataFrame, profile: Profile) -> str:
    """What figure 4.2's eval curves show at their last frame, and the thesis's ordering (same ≈ simple >
    controllers ≈ orig_diayn > ddpg > urlb_diayn at 100k frames) claim by claim."""
    stats = final_stats(curves)
    lines = [_finals_line(stats), ""]
    pairs = [(m, "urlb_diayn") for m in ("same", "simple") if m in stats.index and "urlb_diayn" in stats.index]
    pairs += [(m, "ddpg") for m in stats.index.drop("ddpg")] if "ddpg" in stats.index else []
    for m, other in pairs:
        _, z, phrase = _compare(m, other, stats)
        where = (
            "not comparable (no s.e.) with"
            if np.isnan(z)
            else "above"
            if z > 2
            else "below"
            if z < -2
            else "level with (within 2 s.e.)"
        )
        lines.append(f"- {m} is {where} {'DDPG from scratch' if other == 'ddpg' else other}: {phrase}")
    lines += [
        "",
        "**Against the thesis's figure 4.2** (same ≈ simple > controllers ≈ orig_diayn > ddpg > urlb_diayn), "
        "each of its orderings 'a > b': agrees (a ahead by more than 2 combined s.e.), opposite (b ahead by "
        "more than 2), or cannot tell, leaning one way or the other:",
    ]
    lines += [_claim(a, b, stats) for a, b in FIGURE_4_2_CLAIMS]
    lines += _chance_line(_seed_counts(FIGURE_4_2_CLAIMS, stats))
    lines += claims_since_fewer_seeds(curves, FIGURE_4_2_CLAIMS)
    return "\n".join(lines + ["", _scale_note(profile, curves["seed"].nunique())]) + "\n"


def verdict_4_3(curves: pd.DataFrame, profile: Profile) -> str:
    """Figure 4.3's claim: state-aware (controllers) overtake state-agnostic (same, simple) by 2M frames,
    diayn_ctrl above scratch_ctrl; what this length can and cannot show."""
    stats = final_stats(curves)
    frame = int(stats["frame"].max())
    lines = [
        _finals_line(stats),
        "",
        f"**Against the thesis's figure 4.3** (2M frames: the state-aware controllers end above the "
        f"state-agnostic mixes, diayn_ctrl above scratch_ctrl; at 100k the mixes lead). This run stops at "
        f"{frame / THESIS_FIGURE_4_3_FRAMES:.1%} of the thesis's length, so whether the controllers overtake later cannot be "
        f"seen here; what can be seen is the early phase, where the thesis has the mixes ahead:",
    ]
    lines += [_claim(a, b, stats) for a, b in FIGURE_4_3_CLAIMS]
    lines += _chance_line(_seed_counts(FIGURE_4_3_CLAIMS, stats))
    lines += claims_since_fewer_seeds(curves, FIGURE_4_3_CLAIMS)
    note = _scale_note(profile, curves["seed"].nunique(), [frame], THESIS_FIGURE_4_3_FRAMES)
    return "\n".join(lines + ["", note]) + "\n"


def _curve_figure(data: FigureInputs, folder: Path, verdict, title: str = "") -> list[Path]:
    fig = return_curves(data.curves, f"{title or data.title}\n{data.description}")
    stats = final_stats(data.curves)
    finals = stats.reset_index()[["method", "mean", "se", "seeds", "frame"]]
    return [
        *_save(fig, folder, data.figure_id),
        write_table(data.curves, _out(folder, data.figure_id, "_curves.csv")),
        write_table(finals, _out(folder, data.figure_id, "_final.csv")),
        write_table(data.provenance, _out(folder, data.figure_id, "_provenance.csv")),
        write_text(verdict(data.curves, data.profile), _out(folder, data.figure_id, "_verdict.md")),
    ]


def figure_4_2(data: FigureInputs, folder: Path) -> list[Path]:
    return _curve_figure(data, folder, verdict_4_2)


def figure_4_3(data: FigureInputs, folder: Path) -> list[Path]:
    p = data.profile
    if p.long_finetune_frames > p.finetune_frames:
        return _curve_figure(data, folder, verdict_4_3)
    # not long at this profile: said so, with the thesis's length (its runs are figure 4.2's)
    title = (
        f"Fine-tuning on walker_run for {short_number(p.long_finetune_frames)} frames, state-agnostic vs "
        f"state-aware mixes (thesis Fig. 4.3 fine-tunes for 2M)"
    )
    return _curve_figure(data, folder, verdict_4_3, title)


def pretraining_length_stats(curves: pd.DataFrame) -> pd.DataFrame:
    """Per method and snapshot frame (0: from scratch): mean, s.e. and seeds of the final return."""
    finals = pd.concat([final_returns(g) for _, g in curves.groupby("snapshot_frame")], ignore_index=True)
    g = finals.groupby(["method", "snapshot_frame"])["episode_return"]
    return pd.DataFrame(
        dict(
            mean=g.mean(),
            se=g.sem(),  # nan for one seed: no s.e., not 0
            seeds=g.count(),
            frame=finals.groupby(["method", "snapshot_frame"])["frame"].max(),
        )
    ).reset_index()


def _where_word(z: float) -> str:
    return (
        "**ahead**"
        if z > 2
        else "**behind**: the opposite of what pretraining is for"
        if z < -2
        else f"**cannot tell** (within 2 s.e., {'ahead' if z > 0 else 'behind'})"
    )


@dataclass(frozen=True)
class LengthComparison:
    """One comparison of figure-pretraining's verdict: a method across pretraining lengths, or one length of it
    against DDPG from scratch; the gap `diff` is `z` combined s.e."""

    label: str  # "same, 100,000 → 300,000 pretraining frames", "same from 100,000 pretraining frames against DDPG from scratch"
    kind: str  # "length" or "scratch"
    method: str
    diff: float
    z: float
    seeds: tuple[int, int]

    @property
    def word(self) -> str:
        """Its bare word: grows / falls (length), ahead / behind (against DDPG), or cannot tell."""
        up, down = ("grows", "falls") if self.kind == "length" else ("ahead", "behind")
        return up if self.z > 2 else down if self.z < -2 else "cannot tell"  # nan: cannot tell


def pretraining_comparisons(stats: pd.DataFrame) -> list[LengthComparison]:
    """Each pretrained method from its shortest to its longest snapshot, then each snapshot against DDPG from
    scratch (what pretraining of that length buys over none), in the verdict's order."""
    out = []
    for method in [m for m in METHODS if m in set(stats["method"]) and m != "ddpg"]:
        s = stats[stats["method"] == method].set_index("snapshot_frame").sort_index()
        if len(s) < 2:
            continue
        lo, hi = s.index[0], s.index[-1]
        z = evaluation.combined_z(s.loc[hi, "mean"], s.loc[hi, "se"], s.loc[lo, "mean"], s.loc[lo, "se"])
        out.append(
            LengthComparison(f"{method}, {lo:,} → {hi:,} pretraining frames", "length", method,
                             s.loc[hi, "mean"] - s.loc[lo, "mean"], z, (s.loc[hi, "seeds"], s.loc[lo, "seeds"]))
        )  # fmt: skip
    if "ddpg" in set(stats["method"]):
        scratch = stats[stats["method"] == "ddpg"].iloc[0]
        for (method, snap), r in stats[stats["method"] != "ddpg"].set_index(["method", "snapshot_frame"]).iterrows():
            z = evaluation.combined_z(r["mean"], r["se"], scratch["mean"], scratch["se"])
            out.append(
                LengthComparison(f"{method} from {snap:,} pretraining frames against DDPG from scratch", "scratch",
                                 method, r["mean"] - scratch["mean"], z, (r["seeds"], scratch["seeds"]))
            )  # fmt: skip
    return out


def _length_word(c: LengthComparison) -> str:
    """The comparison's word as the verdict prints it: in bold, a 'cannot tell' with its lean."""
    if np.isnan(c.z):
        return "cannot tell (no s.e. to weigh it by)" if c.kind == "length" else "cannot tell (no s.e.)"
    if c.word != "cannot tell":
        return f"**{c.word}**" + (": the opposite of what pretraining is for" if c.word == "behind" else "")
    lean = ("growing" if c.z > 0 else "falling") if c.kind == "length" else ("ahead" if c.z > 0 else "behind")
    return f"**cannot tell** (within 2 s.e., {lean})"


def pretraining_words_since_fewer_seeds(curves: pd.DataFrame, fewer: int = 2) -> list[str]:
    """Where the curves have more seeds than `fewer`: each comparison whose word differs between the first
    `fewer` seeds and all of them, as verdict lines; none otherwise."""

    def words(rows: pd.DataFrame) -> dict[str, str]:
        return {c.label: c.word for c in pretraining_comparisons(pretraining_length_stats(rows))}

    return evaluation.changed_words(curves, words, "comparison", fewer)


def verdict_pretraining(curves: pd.DataFrame, profile: Profile) -> str:
    """Does fine-tuned return grow with pretraining length, and how far is it from the thesis's 2M frames?"""
    stats = pretraining_length_stats(curves)
    paper = evaluation.paper_table().set_index("task").loc["walker_run"]
    frame = int(stats["frame"].max())
    lines = [
        f"**Final return on walker_run at {frame:,} fine-tuning frames** against pretraining frames "
        f"(mean ± s.e. over seeds):",
        "",
    ]
    for (method, snap), r in stats.set_index(["method", "snapshot_frame"]).iterrows():
        lines.append(f"- {method}, {snap:,} pretraining frames: {_mean_seeds(r)}")
    lines.append("")
    comparisons = pretraining_comparisons(stats)
    for c in comparisons:
        thesis = paper.get(f"{c.method}_mean") if c.kind == "length" else None
        lines.append(
            f"- {c.label}: {_signed(c.diff)}"
            + ("" if np.isnan(c.z) else f" ({evaluation.in_se(c.z)})")
            + f": {_length_word(c)}"
            + (f"; the thesis has {thesis:.0f} ± {paper[f'{c.method}_se']:.0f} after 2M." if thesis else "")
            + ("." if c.kind == "length" and not thesis else "")
        )
    lines += _chance_line([c.seeds for c in comparisons])
    lines += pretraining_words_since_fewer_seeds(curves)
    lines += [
        "",
        "A return that grows with pretraining here makes the thesis's longer pretraining (2M frames) a plausible "
        "part of our distance from its values; a fall points elsewhere (network width, seeds, the method "
        "itself); 'cannot tell', with this few seeds, leaves both open.",
        "",
        _scale_note(profile, int(stats["seeds"].max())),
    ]
    return "\n".join(lines) + "\n"


def figure_pretraining(data: FigureInputs, folder: Path) -> list[Path]:
    """Final fine-tuned return against pretraining frames, one line per method; DDPG from scratch at 0."""
    stats = pretraining_length_stats(data.curves)
    paper = evaluation.paper_table().set_index("task").loc["walker_run"]
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    scratch = stats[stats["method"] == "ddpg"]
    pretrained = [m for m in METHODS if m in set(stats["method"]) and m != "ddpg"]
    span = max(stats["snapshot_frame"].max(), 1)
    for i, method in enumerate(pretrained):
        s = stats[stats["method"] == method].sort_values("snapshot_frame")
        dodge = (i - (len(pretrained) - 1) / 2) * 0.012 * span  # error bars at one x side by side, not overlaid
        ax.errorbar(
            s["snapshot_frame"] + dodge,
            s["mean"],
            yerr=s["se"],
            marker="o",
            capsize=3,
            color=METHOD_COLOURS[method],
            label=METHODS[method].label,
        )
        if f"{method}_mean" in paper:  # the thesis's value after 2M frames, off this axis: a reference line
            ax.axhline(paper[f"{method}_mean"], color=METHOD_COLOURS[method], ls="--", lw=1,
                       label=f"{METHODS[method].label}: the thesis, after 2M frames")  # fmt: skip
    if len(scratch):  # no pretraining at all: a point of its own, not the start of the DIAYN lines
        ax.errorbar(
            scratch["snapshot_frame"],
            scratch["mean"],
            yerr=scratch["se"],
            marker="s",
            ls="none",
            capsize=3,
            color=METHOD_COLOURS["ddpg"],
            label=METHODS["ddpg"].label,
        )
    ax.set(
        xlabel="DIAYN pretraining frames (DDPG from scratch at 0)",
        ylabel=f"return after {short_number(int(stats['frame'].max()))} fine-tuning frames\n(mean ± s.e. over seeds)",
        title=f"{data.title}\n{data.description}",
    )
    ax.xaxis.set_major_formatter(lambda x, _: short_number(int(x)) if x >= 0 else "")
    ax.title.set_fontsize(10)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2)  # clear of the lines
    return [
        *_save(fig, folder, data.figure_id),
        write_table(stats, _out(folder, data.figure_id, "_final.csv")),
        write_table(data.provenance, _out(folder, data.figure_id, "_provenance.csv")),
        write_text(verdict_pretraining(data.curves, data.profile), _out(folder, data.figure_id, "_verdict.md")),
    ]


def table_3_1_files(data: FigureInputs, folder: Path) -> list[Path]:
    return _write_tables(
        table_3_1(),
        folder,
        data.figure_id,
        "Fine-tuning methods (thesis Table 3.1), generated from paperlib.experiment.methods.METHODS.",
        "tab:methods",
    )


def table_a1(data: FigureInputs, folder: Path) -> list[Path]:
    """Table A.1 on the tasks of the figure's runs: all 12, one domain's rows or one task's (a part,
    `table-A.1-<domain>`, `table-A.1-<task>`)."""
    paper = evaluation.paper_table()
    paper = paper[paper["task"].isin(data.curves["task"])]
    t = evaluation.table_a1(final_returns(data.curves), data.methods, paper)
    names = {"paper_other_best": "URLB's best other, thesis"}
    for m in data.methods:
        names |= {f"paper_{m}": f"{METHODS[m].label}, thesis", f"ours_{m}": f"{METHODS[m].label}, reproduced"}
    shown = [c for c in t.columns if not c.endswith(("_mean", "_se", "_seeds"))]
    verdict = evaluation.verdict(evaluation.wins(t, paper))
    # the whole table, or a part: one task's row, or one domain's rows
    domains = list(dict.fromkeys(paper["domain"]))
    only = paper["task"].iloc[0] if len(paper) == 1 else domains[0] if len(domains) == 1 else ""
    part = f", its {only} row{'s' * (len(paper) > 1)}" if only else ""
    label = f"tab:twelve-tasks-{only}" if only else "tab:twelve-tasks"
    caption = (
        f"Table A.1 reproduced{part}: return after fine-tuning, mean ± s.e. over seeds; the thesis's values "
        f"(Same over its 3 seeds; URLB's DIAYN and best other method as URLB reported them) beside the "
        f"reproduced ones. Scale: {data.description}. " + verdict
    )
    norm = evaluation.normalised_finals(final_returns(data.curves), paper)
    agg = evaluation.aggregates_by_domain(norm, data.methods, data.profile.bootstrap_reps)
    claims = evaluation.verdict_12_tasks(t, norm, agg, paper, _scale_note(data.profile, data.curves["seed"].nunique()))
    return [
        *_write_tables(t[shown].rename(columns=names), folder, data.figure_id, caption, label),
        write_table(t, _out(folder, data.figure_id, "_full.csv")),
        # each run's final, as figure 4.4 writes it: what the verdict's paired test and aggregates are computed from
        write_table(norm, _out(folder, data.figure_id, "_normalised.csv")),
        write_text(f"{verdict}\n\n{claims}", _out(folder, data.figure_id, "_verdict.md")),
        write_table(data.provenance, _out(folder, data.figure_id, "_provenance.csv")),
    ]


def figure_4_4(data: FigureInputs, folder: Path) -> list[Path]:
    methods, reps = data.methods, data.profile.bootstrap_reps
    norm = evaluation.normalised_finals(final_returns(data.curves))
    scores = evaluation.score_matrix(norm, methods)
    agg = evaluation.aggregates_by_domain(norm, methods, reps)  # the bars: all tasks; the CSV: each domain too
    thresholds = np.linspace(0.0, 1.2, 61)
    prof, prof_ci = evaluation.performance_profile(scores, thresholds, reps)
    # one seed per task: the stratified bootstrap redraws the same run, so an interval would be [v, v]
    one_seed = min(len(x) for x in scores.values()) < 2

    runs_a_task = min(len(x) for x in scores.values())
    interval_note = (
        "one seed: no interval"
        if one_seed
        else f"95% stratified-bootstrap CI over {runs_a_task} runs a task: narrower than the uncertainty "
        f"(the mean's by {evaluation.bootstrap_narrowing(runs_a_task):.0%})"
    )
    label = {m: METHODS[m].label for m in methods}

    fig = plt.figure(figsize=(15, 8.5))
    grid = fig.add_gridspec(2, 12, hspace=0.45, wspace=1.2)  # top: 3 domains x 4 columns; bottom: 4 x 3
    palette = {label[m]: METHOD_COLOURS[m] for m in methods}
    shown = norm.assign(method=norm["method"].map(label))
    top = []
    for i, domain in enumerate(("walker", "quadruped", "jaco")):
        ax = fig.add_subplot(grid[0, 4 * i : 4 * i + 4], sharey=top[0] if top else None)
        top.append(ax)
        d = shown[shown["domain"] == domain]
        tasks = [t for t in TASKS if t in set(d["task"])]  # the thesis's order
        sns.barplot(
            d,
            x="task",
            y="normalised",
            hue="method",
            hue_order=[label[m] for m in methods],
            errorbar="se",
            ax=ax,
            palette=palette,
            order=tasks,
        )
        ax.set_xticks(
            ax.get_xticks(),
            [t.replace(domain + "_", "").replace("reach_", "").replace("_", "\n") for t in tasks],
            fontsize=8,
        )
        ax.set(title=domain, xlabel="", ylabel="expert-normalised return\n(mean ± s.e. over seeds)" if i == 0 else "")
        handles, names = ax.get_legend_handles_labels()
        ax.get_legend().remove()
    fig.legend(handles, names, loc="upper right", ncol=len(methods), fontsize=9, frameon=False,
               bbox_to_anchor=(0.9, 0.955))  # one legend above the panels, over no bar  # fmt: skip
    for j, metric in enumerate(("IQM", "mean", "optimality gap")):
        ax = fig.add_subplot(grid[1, 3 * j : 3 * j + 3])
        a = agg[(agg["domain"] == "all") & (agg["metric"] == metric)]
        ax.barh(
            a["method"].map(label),
            a["value"],
            xerr=[a["value"] - a["ci_low"], a["ci_high"] - a["value"]],
            color=[METHOD_COLOURS[m] for m in a["method"]],
        )
        better = "lower" if metric == "optimality gap" else "higher"
        ax.set(title=f"{metric} ({better} is better)", xlabel="expert-normalised score, all tasks")
        if j:
            ax.set_yticklabels([])
    # the intervals' basis, once under the three aggregate panels (it does not fit under each)
    fig.text(0.39, 0.015, f"Aggregates: point estimate and {interval_note}.", ha="center", fontsize=9)
    ax = fig.add_subplot(grid[1, 9:12])
    for m in methods:
        ax.plot(thresholds, prof[m], color=METHOD_COLOURS[m], label=label[m])
        ax.fill_between(thresholds, prof_ci[m][0], prof_ci[m][1], color=METHOD_COLOURS[m], alpha=0.2)
    ax.set(title="performance profile", xlabel="normalised score τ", ylabel="fraction of runs > τ")
    ax.legend(fontsize=7)
    # wrapped to the figure's width: bbox_inches="tight" keeps the whole title, so one long line would widen it
    caption = "\n".join(textwrap.fill(line, CAPTION_CHARS) for line in (data.title, data.description))
    fig.suptitle(caption, fontsize=10, x=0.1, ha="left")
    return [
        *_save(fig, folder, data.figure_id),
        write_table(norm, _out(folder, data.figure_id, "_normalised.csv")),
        write_table(agg, _out(folder, data.figure_id, "_aggregates.csv")),
        write_table(data.provenance, _out(folder, data.figure_id, "_provenance.csv")),
    ]


def figure_contrastive(data: FigureInputs, folder: Path) -> list[Path]:
    """Zero-shot return of method B per task, beside a random policy and `same` fine-tuned."""
    tuned = final_returns(data.curves).assign(method=lambda d: "same, fine-tuned " + d["frame"].astype(str) + " frames")
    cols = ["task", "method", "seed", "episode_return"]
    rows = pd.concat([data.zero_shot[cols], tuned[cols]], ignore_index=True)
    # the random policy is evaluated in every contrastive run: keep one set per seed
    rows = rows.drop_duplicates(["task", "method", "seed"])
    tasks, zero_shot, random, tuned = _contrastive_order(rows)
    labels, untrained = [*zero_shot, *random, *tuned], [*zero_shot, *random]
    # left, every policy; right, without `same`, on their own scale: the zero-shot policies beside the random one,
    # the comparison the verdict weighs first (beside `same`'s bars theirs are a few pixels high)
    fig, (ax, zoom) = plt.subplots(1, 2, figsize=(12, 4.2), gridspec_kw=dict(width_ratios=[3, 2]))
    # each zero-shot policy gets a colour of its own, the random policy is a grey baseline, and `same` keeps its
    # colour of every other figure
    palette = {
        **dict(zip(zero_shot, sns.color_palette("Set2", len(zero_shot)))),
        **{m: "0.65" for m in random},
        **{m: METHOD_COLOURS["same"] for m in tuned},
    }
    for axis, shown in ((ax, labels), (zoom, untrained)):
        sns.barplot(
            rows[rows["method"].isin(shown)],
            x="task",
            y="episode_return",
            hue="method",
            hue_order=shown,
            errorbar="se",
            ax=axis,
            palette=palette,
            order=tasks,
        )
        axis.tick_params(axis="x", labelsize=8)
    ax.set(xlabel="", ylabel="episode return (mean ± s.e. over seeds)", title="every policy")
    ax.legend(fontsize=7)
    zoom.set(xlabel="", ylabel="", title="zero-shot and random policies alone, on their own scale")
    zoom.get_legend().remove()
    fig.suptitle(f"{data.title}\n{data.description}", fontsize=11)
    fig.tight_layout()
    summary = rows.groupby(["task", "method"])["episode_return"].agg(["mean", "sem", "count"]).reset_index()
    return [
        *_save(fig, folder, data.figure_id),
        write_table(rows, _out(folder, data.figure_id, "_returns.csv")),
        write_table(summary, _out(folder, data.figure_id, "_summary.csv")),
        write_table(data.provenance, _out(folder, data.figure_id, "_provenance.csv")),
        write_text(verdict_contrastive(rows, data.profile), _out(folder, data.figure_id, "_verdict.md")),
    ]


RANDOM_POLICY = "random policy"  # the baseline every contrastive run evaluates beside its zero-shot policy


def _contrastive_order(rows: pd.DataFrame) -> tuple[list[str], list[str], list[str], list[str]]:
    """The tasks in the thesis's order, and the methods by kind, as the figure and its verdict list them: the
    zero-shot policies in the order their runs come (the registry's objectives), the random policy (if there),
    and `same` fine-tuned."""
    tasks = [t for t in TASKS if t in set(rows["task"])]
    methods = list(dict.fromkeys(rows["method"]))
    zero_shot = [m for m in methods if m.startswith("zero-shot")]
    tuned = [m for m in methods if m.startswith("same")]
    return tasks, zero_shot, [RANDOM_POLICY] if RANDOM_POLICY in methods else [], tuned


def verdict_contrastive(rows: pd.DataFrame, profile: Profile) -> str:
    """Does each objective's zero-shot policy read its task from reward samples alone: above a random policy,
    task by task, and how far below `same` fine-tuned? The thesis proposes the method and never evaluates it,
    so there is no thesis number to agree with: the words are above, below or level (2 combined s.e.)."""
    g = rows.groupby(["method", "task"])["episode_return"]
    stats = pd.DataFrame(dict(mean=g.mean(), se=g.sem(), seeds=g.count())).reset_index()
    at = stats.set_index(["method", "task"])
    tasks, zero_shot, random, tuned = _contrastive_order(rows)
    columns = [*zero_shot, *random, *tuned]
    domains = " and ".join(sorted({TASKS[t] for t in tasks}))
    lines = [f"**Zero-shot return on {len(tasks)} {domains} tasks** (mean ± s.e. over seeds):", ""]
    lines += ["| task | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
    for task in tasks:
        cells = [_mean_seeds(at.loc[(m, task)]) if (m, task) in at.index else "" for m in columns]
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    lines.append("")
    seed_counts = []
    for method in zero_shot:
        for other in [RANDOM_POLICY, *tuned]:
            words = []
            for task in tasks:
                if (method, task) not in at.index or (other, task) not in at.index:
                    continue
                a, b = at.loc[(method, task)], at.loc[(other, task)]
                z = evaluation.combined_z(a["mean"], a["se"], b["mean"], b["se"])
                seed_counts.append((int(a["seeds"]), int(b["seeds"])))
                words.append((task, a["mean"] - b["mean"], z, evaluation.where_word(z)))
            counts = ", ".join(f"{w} on {sum(x[3] == w for x in words)}" for w in ("above", "level", "below"))
            detail = "; ".join(
                f"{task} {_signed(d)}" + ("" if np.isnan(z) else f" ({evaluation.in_se(z)})") + f": {w}"
                for task, d, z, w in words
            )
            lines.append(f"- {method} against {other}: {counts} of {len(words)} tasks ({detail}).")
    lines += _chance_line(seed_counts)
    seeds = int(stats["seeds"].max()) if len(stats) else 0
    lines += [
        "",
        "The thesis proposes this zero-shot adaptation (Sec. 3.2, Algorithm 1) and does not evaluate it: there is "
        "no thesis number to agree or disagree with. A zero-shot policy above the random one has read its task "
        "from the reward samples alone; level with it, it has not, at this scale; below it, it acts worse than at "
        "random. `same` is fine-tuned on each task with its reward for the frames its label says, a policy the "
        "zero-shot one is given no training to match.",
        "",
        _scale_note(profile, seeds),
    ]
    return "\n".join(lines) + "\n"


def show(files) -> None:
    """Display a figure's written files in a notebook: its images and its markdown tables and verdicts."""
    from IPython.display import Image, Markdown, display

    for f in map(Path, files):
        print(f)
        if f.suffix == ".png":
            display(Image(filename=str(f)))
        elif f.suffix == ".md":
            display(Markdown(f.read_text()))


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
    """A row of frames per skill; None (saying why) when rendering was not available."""
    images = rollouts["images"]
    if images is None:
        print("no filmstrip: rendering unavailable here:", rollouts["render_error"])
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
