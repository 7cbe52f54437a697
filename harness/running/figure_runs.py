"""A figure's runs: its curves and dotted line as requests like any grid's, and the folder they land in."""

from __future__ import annotations

import dataclasses

from harness.record.figures import Curve, FigureSpec, curve_label
from harness.record.identity import RunSpec
from harness.record.identity import run_label as label


@dataclasses.dataclass(frozen=True)
class FigureRuns:
    """A possibly scaled-down figure's runs: its curves' and its dotted line's, each curve a
    `harness.running.plan.Request` like any grid's, and {the label the curves' runs carry: the legend}."""

    curve_runs: list[RunSpec]
    dotted_runs: list[RunSpec]
    labels: dict[str, str]
    budget: int
    seeds: tuple[int, ...]
    tasks: tuple[str, ...]
    notes: tuple[str, ...] = ()
    also_runs: list[RunSpec] = dataclasses.field(default_factory=list)  # judged beside the curves where they exist


def requests_for(
    spec: FigureSpec,
    tasks_given=None,
    seeds: int | str | None = None,
    budget: int | str | None = None,
    eval_every: int | str | None = None,
    eval_episodes: int | None = None,
    preset: str | None = None,
    device: str = "cpu",
    threads: int = 1,
) -> FigureRuns:
    """The figure's runs, each curve (and the dotted line) through `Request.make` with what the
    user gave (None: the figure's own tasks, seeds, budget and evaluation protocol). A curve's own
    settings are the user's settings of its request, so they name its runs; a curve made of a
    preset (the demo's) is that preset's request; a user's preset (e.g. tiny) sets what a curve
    does not set itself. Raises GridError (one line) as `harness run` does."""
    from harness.running.grid import GridError
    from harness.running.plan import Request

    def request(curve: Curve, steps, every) -> Request:
        settings = {curve.algo: dict(curve.overrides)}
        own_preset = preset
        if preset is None and curve.preset:
            settings, own_preset = None, curve.preset
        return Request.make(
            curve.algo,
            spec.tasks if tasks_given is None else tasks_given,
            spec.seeds if seeds is None else seeds,
            None,
            steps,
            every,
            eval_episodes,
            settings=settings,
            preset=own_preset,
            device=device,
            threads=threads,
            default_budget=spec.budget,
            default_eval_every=spec.eval_every_at,
            default_eval_episodes=spec.eval_episodes,
            budget_flag="--budget",
        )

    labels, curve_runs, notes = {}, [], []
    first = None
    for curve in spec.curves:
        req = request(curve, budget, eval_every)
        first = first or req
        runs = req.specs()
        labels[label(runs[0].algo, runs[0].short_variant)] = curve_label(curve)
        curve_runs += runs
        notes += [n for n in req.notes if n not in notes]
    dotted_runs = []
    if spec.dotted:
        steps = first.budget * spec.dotted_factor
        dotted_runs = request(spec.dotted, steps, min(first.eval_every * spec.dotted_factor, steps)).specs()
    also_runs = []
    for curve in spec.also:
        try:
            also_runs += request(curve, budget, eval_every).specs()
        except GridError:  # a budget the curve cannot run at: nothing of it to judge
            pass
    return FigureRuns(curve_runs, dotted_runs, labels, first.budget, first.seeds, first.tasks, tuple(notes), also_runs)


def folder_name(spec: FigureSpec, budget: int) -> str:
    """The figure's folder below --out: its name, and for a scaled-down budget the budget too
    (figure1-100k), so that trying a figure small never meets the full figure's runs."""
    from harness.running.plan import count_text

    return spec.name if budget == spec.budget else f"{spec.name}-{count_text(budget)}"
