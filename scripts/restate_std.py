"""Restate the "mean ± std" values written in markdown pages with the sample std (ddof 1).

`harness compare` and the figures' bands once used the population std (ddof 0). A page's "A ± B"
whose mean and population std are those of a group of seeds in the curated runs is rewritten with
that group's sample std, std · √(n / (n − 1)), at B's own precision. A pair that no group gives (a
published number, a per-episode std, one already restated) is left as it is and listed.

    python scripts/restate_std.py --tables results/curated README.md docs/*.md results/curated/*/README.md
    python scripts/restate_std.py ... --dry-run     # what it would change, changing nothing
"""

from __future__ import annotations

import argparse
import math
import re
from decimal import Decimal
from pathlib import Path

NUMBER = r"(?:\d{1,3}(?:,\d{3})+|\d+)(?:\.\d+)?"  # 1234, 1,234 or 12.5; never a comma after it
PAIR = re.compile(rf"(?P<mean>-?{NUMBER})(?P<gap>\s*±\s*)(?P<std>{NUMBER})")


def table_rows(root: Path) -> list[tuple[float, float, int]]:
    """(mean, population std, seeds) of every group of seeds below `root`: per run folder of an
    algorithm (the parent of its seed<N> folders) and evaluation step, of the sampled and the mean
    action's return, from eval.csv; per implementation, task and step of a side_by_side.csv. From
    the runs, not the compare tables: run again after the tables are redrawn, it changes nothing."""
    import pandas as pd

    rows = []
    frames = {}
    for path in sorted(root.rglob("eval.csv")):
        if path.parent.name.startswith("seed"):
            frames.setdefault(path.parent.parent, []).append(pd.read_csv(path))
    groups = [(pd.concat(fs), ["steps"]) for fs in frames.values()]
    groups += [(pd.read_csv(p), ["impl", "task", "steps"]) for p in sorted(root.rglob("side_by_side.csv"))]
    for df, keys in groups:
        for _, g in df.groupby(keys):
            for column in ("return_mean", "det_return_mean"):
                v = g[column].to_numpy(dtype=float)
                rows.append((float(v.mean()), float(v.std()), len(v)))
    return rows


def _decimals(text: str) -> int:
    return -Decimal(text.replace(",", "")).as_tuple().exponent


def _shown_as(value: float, text: str) -> bool:
    """Whether `value` rounds to `text` at its precision (within 0.6 of its last digit)."""
    return abs(value - float(text.replace(",", ""))) <= 0.6 * 10 ** -_decimals(text)  # some pages rounded a half up


def restate(text: str, rows: list[tuple[float, float, int]]) -> tuple[str, list[str], list[str]]:
    """(the text with each matched pair restated, the changes, the pairs left as they were)."""
    changed, left = [], []

    def one(m: re.Match) -> str:
        mean, std = m["mean"], m["std"]
        found = {n for mu, sd, n in rows if n > 1 and _shown_as(mu, mean) and _shown_as(sd, std)}
        stds = {
            round(sd * math.sqrt(n / (n - 1)), _decimals(std))
            for mu, sd, n in rows
            if n in found and _shown_as(mu, mean) and _shown_as(sd, std)
        }
        if len(stds) != 1:
            left.append(f"{mean} ± {std}" + (" (ambiguous)" if stds else ""))
            return m.group(0)
        new = f"{stds.pop():.{_decimals(std)}f}"
        changed.append(f"{mean} ± {std} -> {mean} ± {new}")
        return f"{mean}{m['gap']}{new}"

    return PAIR.sub(one, text), changed, left


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("pages", nargs="+", type=Path)
    parser.add_argument(
        "--tables", type=Path, required=True, help="the folder whose compare_returns.csv files hold the population stds"
    )
    parser.add_argument("--dry-run", action="store_true")
    args = parser.parse_args()
    rows = table_rows(args.tables)
    for page in args.pages:
        text = page.read_text()
        new, changed, left = restate(text, rows)
        print(f"{page}: {len(changed)} restated, {len(left)} left: {', '.join(left) or '-'}")
        if new != text and not args.dry_run:
            page.write_text(new)


if __name__ == "__main__":
    main()
