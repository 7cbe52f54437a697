"""The paper's figures as data: which tasks, curves, budget and seeds; the runs they need.

`harness figure NAME` turns a spec into a grid (through the same resumable runner as
`harness run`), runs what is missing, and draws it into the experiment's folder.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import algos
from harness.record.identity import RunSpec
from harness.record.identity import run_label as label
from harness.tasks import PAPER_TASKS


@dataclasses.dataclass(frozen=True)
class Curve:
    algo: str
    overrides: tuple[tuple[str, Any], ...] = ()
    name: str = ""  # legend label; default: algo [variant]
    preset: str = ""  # the `algos.PRESETS` entry the overrides come from: the runs are named by it


@dataclasses.dataclass(frozen=True)
class FigureSpec:
    name: str
    title: str
    tasks: tuple[str, ...]
    curves: tuple[Curve, ...]
    budget: int
    seeds: int
    dotted: Curve | None = None  # a dotted line on every panel: this curve's mean final return
    dotted_factor: int = 8  # after dotted_factor × the budget (TRPO after 8M in the paper's Figure 1)
    # The evaluation protocol of its runs: every eval_every samples (one SLBO stage, as the paper
    # and the curated runs), eval_episodes episodes; the dotted line's runs every dotted_factor × that.
    eval_every: int = 10_000
    eval_episodes: int = 10
    # Runs judged beside the curves where they exist (the figure neither runs nor draws them).
    also: tuple[Curve, ...] = ()

    def eval_every_at(self, budget: int) -> int:
        """The evaluation interval at `budget`: the figure's own wherever the budget holds ten of
        them, else a tenth of the budget (scaled-down figures keep ten evaluations a run)."""
        return self.eval_every if budget >= 10 * self.eval_every else max(budget // 10, 1)

    @property
    def n_runs(self) -> int:
        """Runs of the full figure: every curve and the dotted line's, on every task and seed."""
        return (len(self.curves) + (self.dotted is not None)) * len(self.tasks) * self.seeds


_TRPO_8M = Curve("trpo", name="TRPO (8x budget)")
# Figure 1's SAC is the paper's: the first version (value network, fixed temperature as reward
# scale), not `sac` (automatic temperature, the stronger later version); the legend says which.
_PAPER_SAC = Curve("sac-v1", name="SAC (paper's: v1, value net, fixed temperature)")
FIGURES: dict[str, FigureSpec] = {
    "figure1": FigureSpec(
        "figure1",
        "Figure 1: SLBO vs baselines",
        tuple(PAPER_TASKS),
        # random: the 0 of normalised scores (the aggregate figure), drawn in grey.
        (Curve("slbo"), Curve("slbo-mse"), Curve("mb-trpo"), Curve("trpo"), _PAPER_SAC, Curve("random")),
        1_000_000,
        10,
        dotted=_TRPO_8M,
        also=(Curve("sac", name="SAC (v2: automatic temperature)"),),  # claim 1 against today's SAC too
    ),
    "multistep": FigureSpec(
        "multistep",
        "Multi-step model loss ablation (H)",
        ("ant", "walker2d", "humanoid"),
        tuple(Curve("slbo", (("multi_step", h),), f"SLBO H={h}") for h in (1, 2, 4, 8)),
        1_000_000,
        10,
    ),
    "entropy": FigureSpec(
        "entropy",
        "Entropy bonus ablation (λ)",
        ("ant", "walker2d"),
        tuple(Curve("slbo", (("entropy_coef", c),), f"SLBO λ={c}") for c in (0.0, 0.001, 0.003, 0.005)),
        1_000_000,
        10,
    ),
    "longrun": FigureSpec(
        "longrun",
        "Long runs (4M samples)",
        tuple(PAPER_TASKS),
        # Beyond the paper: the later SAC (automatic temperature), the stronger baseline at 4M.
        (Curve("slbo"), Curve("sac", name="SAC (v2: automatic temperature)"), Curve("trpo")),
        4_000_000,
        10,
        dotted=_TRPO_8M,
        dotted_factor=2,
    ),
}


# The README's main job (`make demo`): several algorithms incl. SLBO on two tasks, two seeds, in a
# few minutes on two cores. SLBO and SAC run scaled-down settings (named in the legend); the figure
# shows that the pipeline works end to end, not the paper's numbers.
def _preset(algo: str, name: str) -> tuple[tuple[str, object], ...]:
    """An `algos.PRESETS` entry as a curve's overrides (lists as tuples)."""
    return tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in algos.preset(algo, name).items()))


FIGURES["demo"] = FigureSpec(
    "demo",
    "Demo (scaled-down SLBO and SAC settings: the 'demo' preset)",
    ("swimmer", "halfcheetah"),
    (
        Curve("slbo", _preset("slbo", "demo"), "slbo (2 inner x 10 policy, 2k per stage)", "demo"),
        Curve("trpo"),
        Curve("sac", _preset("sac", "demo"), "sac (64-64 Q, 1k random steps)", "demo"),
        Curve("random"),
    ),
    20_000,
    2,
    eval_every=2_000,
    eval_episodes=5,
)


DOTTED_DIR = "dotted"  # below the figure's folder: the dotted line's runs (e.g. TRPO after 8x the samples)


def plural(n: int, noun: str) -> str:
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def title(spec: FigureSpec, budget: int, seeds: int, tasks: tuple[str, ...], asked: int | None = None) -> str:
    """The figure's title, saying where it departs from the paper's budget, seeds or tasks. `seeds`:
    the most any of its curves has drawn; `asked`, where that differs, the seeds asked for."""
    text = spec.title
    if budget != spec.budget or seeds != spec.seeds or tasks != spec.tasks:
        drawn = plural(seeds, "seed") + (f" drawn of {asked} asked" if asked is not None and asked != seeds else "")
        text += f" (scaled down: {budget:,} samples, {drawn}; full figure: {spec.budget:,} samples, {plural(spec.seeds, 'seed')})"
    beyond = [t for t in tasks if t not in spec.tasks]
    if beyond:
        text += f"; {', '.join(beyond)} not in the paper's figure"
    return text


def data_label(curve: Curve) -> str:
    """The label its runs carry in the results: algo [preset name, else every override]."""

    spec = RunSpec(curve.algo, "", 0, 1, tuple(sorted(curve.overrides)), 1, 1)
    return label(curve.algo, curve.preset if curve.preset and curve.overrides else spec.variant)


def curve_label(curve: Curve) -> str:
    """Its name in the legend."""
    return curve.name or data_label(curve)
