"""Learning-curve figures drawn from evaluation CSVs alone (pandas + seaborn, no training imports).

One panel per task; x = real samples, y = average evaluation return; a mean line over seeds with
a band (±1 sample std by default, the paper's; standard error or a 95% bootstrap interval on request);
every run interpolated onto a common step grid first; one fixed colour per algorithm.
"""

from __future__ import annotations

import functools
import re
import warnings
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
import seaborn as sns
from matplotlib import cycler
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

from harness.reading import analysis
from harness.record import results

# One colour per algorithm across every figure; variants of an algorithm are shades and line
# styles of its colour.
ALGO_COLOURS = {
    "slbo": "#d62728",
    "slbo-mse": "#ff7f0e",
    "mb-trpo": "#2ca02c",
    "trpo": "#1f77b4",
    "sac": "#9467bd",
    "sac-v1": "#8c564b",
    "random": "#7f7f7f",
}
BAND_NAMES = {"std": "±1 sample std", "se": "±1 standard error", "ci95": "95% bootstrap CI of the mean"}
_LINE_STYLES = ["-", "--", "-.", (0, (5, 1, 1, 1, 1, 1)), (0, (1, 1))]
# The paper's panel order (Figure 1: Swimmer, Half Cheetah, Ant, Walker, Humanoid), then the rest
# alphabetically; `harness.tasks.PAPER_TASKS` holds the same five (a test checks).
PAPER_ORDER = ("swimmer", "halfcheetah", "ant", "walker2d", "humanoid")
TASK_TITLES = {"swimmer": "Swimmer", "halfcheetah": "Half Cheetah", "ant": "Ant", "walker2d": "Walker", "humanoid": "Humanoid"}


def paper_order(tasks: list[str]) -> list[str]:
    """Tasks in the paper's panel order, others after them alphabetically."""
    rank = {t: i for i, t in enumerate(PAPER_ORDER)}
    return sorted(dict.fromkeys(tasks), key=lambda t: (rank.get(t, len(rank)), t))


def samples_label(x: float, _pos=None) -> str:
    if x >= 1e6:
        return f"{x / 1e6:g}M"
    if x >= 1e3:
        return f"{x / 1e3:g}k"
    return f"{x:g}"


def _shade(colour: str, amount: float) -> str:
    """`colour` mixed with black (amount < 0) or white (amount > 0)."""
    rgb = np.array(matplotlib.colors.to_rgb(colour))
    target = np.ones(3) if amount > 0 else np.zeros(3)
    return matplotlib.colors.to_hex(rgb + (target - rgb) * abs(amount))


def styles_for(curves: list[tuple[str, str]]) -> dict[str, tuple[str, object]]:
    """curves: (label, algo) -> {label: (colour, line style)}. Each algorithm keeps its fixed
    colour whatever else is drawn; its variants (an ablation) are shades from dark to light and
    line styles of it. Algorithms without a fixed colour take the next free one of tab10."""
    by_algo: dict[str, list[str]] = {}
    for lab, algo in curves:
        by_algo.setdefault(algo, []).append(lab)
    spare = iter(c for c in sns.color_palette("tab10", 10).as_hex() if c not in ALGO_COLOURS.values())
    out = {}
    for algo, labels in by_algo.items():
        base = ALGO_COLOURS.get(algo) or next(spare, "#17becf")
        n = len(labels)
        for i, lab in enumerate(labels):
            amount = 0.0 if n == 1 else -0.35 + 0.8 * i / (n - 1)
            out[lab] = (_shade(base, amount), _LINE_STYLES[i % len(_LINE_STYLES)])
    return out


def colours_for(curves: list[tuple[str, str]]) -> dict[str, str]:
    """curves: (label, algo) -> {label: colour} (see `styles_for`)."""
    return {lab: colour for lab, (colour, _) in styles_for(curves).items()}


def _grid_shape(n: int) -> tuple[int, int]:
    """Panels as the paper lays out five: three above, two below."""
    cols = n if n <= 3 else (2 if n == 4 else 3)
    return -(-n // cols), cols


def _themed(draw_figure):
    """Seaborn's whitegrid theme at paper scale for the figures drawn inside, and for nothing else:
    figures are matplotlib `Figure`s outside pyplot, so neither the caller's style nor its backend
    (a notebook's, say) changes."""

    @functools.wraps(draw_figure)
    def themed(*args, **kwargs):
        theme = {
            **sns.axes_style("whitegrid"),
            **sns.plotting_context("paper"),
            "font.family": ["sans-serif"],
            "axes.prop_cycle": cycler(color=sns.color_palette("deep")),
        }
        with matplotlib.rc_context(theme):
            return draw_figure(*args, **kwargs)

    return themed


def _panels(fig, n: int, rows: int, cols: int) -> list:
    """`n` panels, `cols` to a row; a last row with fewer panels is centred beneath the others."""
    grid = fig.add_gridspec(rows, 2 * cols)
    axes = []
    for i in range(n):
        r, c = divmod(i, cols)
        shift = cols - min(cols, n - r * cols)  # half-columns to the right: centres a short row
        axes.append(fig.add_subplot(grid[r, 2 * c + shift : 2 * c + shift + 2]))
    return axes


def _wrap(text: str, width: int) -> str:
    """`text` in lines of at most `width` characters where it can, broken only after ", " or "; "
    (so that a curve's name and its seed count stay on one line)."""
    pieces = re.split(r"(?<=[,;]) ", text)
    lines = [pieces[0]]
    for piece in pieces[1:]:
        if len(lines[-1]) + 1 + len(piece) > width:
            lines.append(piece)
        else:
            lines[-1] += " " + piece
    return "\n".join(lines)


def describe(seeds: dict[str, int | tuple[int, int]], band_kind: str, mode: str, episodes: list[int]) -> str:
    """The line under a figure's title: seeds, band and evaluation, as they are. `seeds`: per
    curve, its number of seeds, or (fewest, most) when that differs from panel to panel."""
    ranges = {lab: (n, n) if isinstance(n, int) else n for lab, n in seeds.items()}
    counts = sorted({n for pair in ranges.values() for n in pair})
    if len(counts) == 1:
        n = counts[0]
        seeds_text = f"{n} seed{'s' if n != 1 else ''} per curve"
    else:
        seeds_text = "seeds per curve: " + ", ".join(
            f"{lab} {lo}" if lo == hi else f"{lab} {lo}-{hi} (by task)" for lab, (lo, hi) in ranges.items()
        )
    if counts and max(counts) == 1:
        band_text = "one seed: its evaluations, no band"
    else:
        band_text = f"mean over seeds with {BAND_NAMES[band_kind]}"
        if counts and min(counts) == 1:
            band_text += " (curves of one seed: no band)"
    eps = "/".join(str(e) for e in sorted(set(episodes))) or "?"
    policy = "stochastic policy" if mode == "stochastic" else "mean action"
    return f"{seeds_text}; {band_text}; evaluation: {policy}, {eps} episodes"


def legend_labels(order: list[str], seeds: dict[str, tuple[int, int]]) -> list[str]:
    """Each curve's legend, with its seeds ("n=3", or "n=1-3" where panels differ) unless every
    curve has the same number on every panel; the dotted line's and other entries as they are."""
    counts = {seeds[k] for k in order if k in seeds}
    if len(counts) == 1 and len(set(next(iter(counts)))) == 1:
        return list(order)
    labels = []
    for k in order:
        lo, hi = seeds.get(k, (None, None))
        labels.append(k if lo is None else f"{k} (n={lo})" if lo == hi else f"{k} (n={lo}-{hi})")
    return labels


@_themed
def draw(
    df: pd.DataFrame,
    tasks: list[str],
    curves: list[tuple[str, str]],
    title: str,
    out_stem: Path,
    band_kind: str = "std",
    mode: str = "stochastic",
    dotted: dict[str, float] | None = None,
    dotted_label: str = "",
) -> list[Path]:
    """One panel per task (in the order given; `paper_order` gives the paper's), three to a row;
    one legend beneath; `dotted`: per task, a return drawn as a dotted line (e.g. TRPO after 8x
    the samples). Returns the PNG and PDF paths."""
    column = analysis.MODES[mode]
    styles = styles_for(curves)
    rows, cols = _grid_shape(len(tasks))
    width = 3.6 * cols
    fig = Figure(figsize=(width, 3.0 * rows + 0.6))
    flat = _panels(fig, len(tasks), rows, cols)
    rng = np.random.default_rng(0)
    seeds: dict[str, tuple[int, int]] = {}  # per curve: (fewest, most) seeds on a panel
    handles: dict[str, object] = {}
    for ax, task in zip(flat, tasks):
        task_df = df[df["task"] == task]
        if not task_df.empty:
            _draw_panel(ax, analysis.on_grid(task_df, column), curves, styles, band_kind, rng, seeds, handles)
        if dotted and task in dotted and np.isfinite(dotted[task]):
            line = ax.axhline(dotted[task], color="black", ls=":", lw=1.3, label=dotted_label)
            handles.setdefault(dotted_label, line)
        ax.set_title(TASK_TITLES.get(task, task))
        ax.set_xlabel("real samples")
        ax.xaxis.set_major_formatter(FuncFormatter(samples_label))
        ax.margins(x=0)
    for ax in flat[::cols]:  # the first panel of each row
        ax.set_ylabel("average return")
    order = [lab for lab, _ in curves if lab in handles] + [k for k in handles if k not in dict(curves)]
    fig.legend(
        [handles[k] for k in order],
        legend_labels(order, seeds),
        loc="lower center",
        ncol=min(len(order), 4),
        frameon=False,
        bbox_to_anchor=(0.5, 0.0),
    )
    episodes = [int(e) for e in df["episodes"].dropna().unique()] if "episodes" in df else []
    fig.suptitle(f"{title}\n{_wrap(describe(seeds, band_kind, mode, episodes), int(width * 14))}", fontsize=10)
    legend_rows = -(-len(order) // 4)
    fig.tight_layout(rect=(0, min(0.06 * legend_rows / rows + 0.02, 0.3), 1, 1))
    return _save(fig, out_stem)


def _draw_panel(ax, grid: pd.DataFrame, curves, styles, band_kind: str, rng, seeds: dict, handles: dict) -> None:
    """One task's curves: each the mean over its seeds, with its band where it has two or more;
    `seeds` (per curve: the fewest and most seeds on a panel) and `handles` (the legend's) grow."""
    for lab, _ in curves:
        runs = grid[grid["label"] == lab]
        if runs.empty:
            continue
        n = runs["seed"].nunique()
        lo, hi = seeds.get(lab, (n, n))
        seeds[lab] = (min(lo, n), max(hi, n))
        wide = runs.pivot_table(index="steps", columns="seed", values="value", dropna=False)
        steps = wide.index.to_numpy()
        with warnings.catch_warnings():  # a step no seed reached: NaN, not drawn
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(wide.to_numpy(), axis=1)
        ok = np.isfinite(mean)
        colour, style = styles[lab]
        (line,) = ax.plot(steps[ok], mean[ok], color=colour, ls=style, label=lab, lw=1.6)
        handles.setdefault(lab, line)
        if n > 1:
            low, high = np.array([analysis.band(row, band_kind, rng) for row in wide.to_numpy()]).T
            ax.fill_between(steps[ok], low[ok], high[ok], color=colour, alpha=0.18, lw=0)


def _save(fig, out_stem: Path) -> list[Path]:
    out_stem.parent.mkdir(parents=True, exist_ok=True)
    paths = [out_stem.with_suffix(".png"), out_stem.with_suffix(".pdf")]
    for p in paths:  # through a temp file renamed over it: a full disk leaves no partial figure
        with results.atomic_file(p, "wb") as f:
            # no creation date in a PDF: the same runs draw the same bytes
            metadata = {"CreationDate": None} if p.suffix == ".pdf" else None
            fig.savefig(f, format=p.suffix[1:], dpi=130, bbox_inches="tight", metadata=metadata)
    return paths


def performance_profile(scores: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """The fraction of runs whose score is above each tau (Agarwal et al. 2021, Fig. 4)."""
    scores = np.asarray(scores, dtype=float).ravel()
    return (scores[None, :] > np.asarray(taus, dtype=float)[:, None]).mean(axis=1)


@_themed
def draw_aggregate(scores: dict[str, list[np.ndarray]], curves: list[tuple[str, str]], title: str, out_stem: Path) -> list[Path]:
    """Across tasks, as the statistics literature draws it: the IQM of normalised scores with a
    95% stratified-bootstrap CI per algorithm, and performance profiles. `scores`: per label, one
    array of run scores per task."""
    styles = styles_for([(lab, algo) for lab, algo in curves if lab in scores])
    labels = [lab for lab, _ in curves if lab in scores]
    fig = Figure(figsize=(10, 0.45 * len(labels) + 2.4))
    left, right = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1, 1.3]})
    for i, lab in enumerate(labels):
        by_task = scores[lab]
        point = analysis.iqm(np.concatenate(by_task))
        low, high = analysis.stratified_bootstrap_ci(by_task)
        colour = styles[lab][0]
        left.plot([low, high], [i, i], color=colour, lw=6, alpha=0.45, solid_capstyle="butt")
        left.plot([point], [i], "|", color=colour, ms=14, mew=2.5)
    left.set_yticks(range(len(labels)), labels)
    left.invert_yaxis()
    left.set_xlabel("IQM of normalised score (95% stratified-bootstrap CI)")
    every = np.concatenate([np.concatenate(scores[lab]) for lab in labels])
    taus = np.linspace(min(every.min(), 0.0), max(every.max(), 1.0), 200)
    for lab in labels:
        colour, style = styles[lab]
        right.plot(taus, performance_profile(np.concatenate(scores[lab]), taus), color=colour, ls=style, label=lab)
    right.set_xlabel("normalised score τ")
    right.set_ylabel("fraction of runs with score > τ")
    ncol = max(1, min(len(labels), 3))  # beneath the panels: the profiles' right half is where their tails run
    fig.legend(*right.get_legend_handles_labels(), loc="lower center", ncol=ncol, frameon=False, fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, min(0.035 * -(-len(labels) // ncol) + 0.005, 0.3), 1, 1))
    return _save(fig, out_stem)
