"""Bring runs recorded in an older result-hash format to today's, where today's code reproduces them.

Runs made before the result key held only the settings that differ from the defaults recorded a
hash of their full settings. The readers leave such runs out by name: nothing says whether
today's code computes the same from those settings. This script decides it run group by run
group (task × algorithm), with evidence:

1. the recorded hash must be the old format's hash of the recorded settings (the file is what it
   says), and today's settings for the run's spec must equal every recorded setting (settings added
   since are at their defaults);
2. today's code declares no change of what it computes on the task since its first version
   (`Algorithm.result_version` and the task's `version` are 1): the same trust the result hash
   gives every run;
3. today's code must give every run's first evaluation (step 0, the mean action: initialisation,
   evaluation and physics) to float rounding (relative 1e-6), recomputed here.

Bitwise equality of whole learning curves is not asked for: another CPU or float rounding
(another matmul kernel, thread count or summation order) changes the last digits, and returns then
drift apart over a run while agreeing in distribution (the same seeds of one result hash rerun
on another machine do too). Where a rerun with today's code on this machine is given as
`--evidence`, its rows are compared and reported as well.

A group with all three is copied to OUT with today's hash in config.json and status.json (and the old
hash kept as `migrated_from`); a group without is not copied, and the report says why. Nothing in
SRC is changed. Usage:

    python scripts/migrate_results.py SRC [--evidence DIR ...] --out OUT

`--statuses DIR` instead brings the status.json of every finished run below DIR to today's format
in place: the checksum and row count of its eval.csv as it is now (`eval_sha256`, `eval_rows`,
which finished runs record since checksums exist; readers check the file against them), and
`checkpoint_steps` (0 unless recorded). Run it on files known to be intact (committed ones).

    python scripts/migrate_results.py --statuses results/curated
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import json
import shutil
import sys
from pathlib import Path

from harness.record import results
from harness.record.identity import RunSpec

COLUMNS = ["steps", "return_mean", "return_std", "det_return_mean", "det_return_std", "episodes"]


def old_format_hash(config: dict) -> str:
    """The result hash as it was first recorded: every setting, no schema."""
    spec = config["spec"]
    key = {
        "algo": spec["algo"],
        "task": spec["task"],
        "seed": spec["seed"],
        "budget": spec["budget"],
        "settings": config["settings"],
        "eval_every": spec["eval_every"],
        "eval_episodes": spec["eval_episodes"],
        "device": spec.get("device", "cpu"),
    }
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:16]


def rows(run_dir: Path) -> dict[int, tuple[str, ...]]:
    with open(run_dir / results.EVAL_CSV, newline="") as f:
        return {int(r["steps"]): tuple(r[c] for c in COLUMNS) for r in csv.DictReader(f)}


def first_evaluation(spec: RunSpec) -> float:
    """The mean-action return of the run's first evaluation, as a run of today's code computes it."""
    import numpy as np
    import torch

    from harness.record.threads import configure_process
    from harness.running.runner import evaluate
    from harness.tasks import get_task

    configure_process(spec.threads)
    torch.manual_seed(spec.seed)
    np.random.seed(spec.seed)
    task = get_task(spec.task)
    cls, settings = spec.settings()
    algo = cls(task, settings, seed=spec.seed, device=spec.device)
    evaluate(algo, task, spec.seed, spec.eval_episodes, deterministic=False)  # first, as a run does (its RNG)
    return float(evaluate(algo, task, spec.seed, spec.eval_episodes, deterministic=True).mean())


def seedless(spec: RunSpec) -> dict:
    key = spec.result_key()
    for k in ("seed", "budget"):
        key.pop(k)
    key["settings"] = {k: v for k, v in key["settings"].items() if k != "total_samples"}
    return key


def migrate_statuses(root: Path) -> int:
    """Finished runs' status.json with today's fields, in place; returns how many changed."""
    changed = 0
    for run_dir in results.find_runs(root):
        status = json.loads((run_dir / results.STATUS).read_text())
        if status.get("state") != "finished":
            continue
        new = dict(status)
        if "eval_sha256" not in new:
            new["eval_rows"], new["eval_sha256"] = results.file_digest(run_dir / results.EVAL_CSV)
        new.setdefault("checkpoint_steps", 0)
        if new != status:
            results.write_json_atomic(run_dir / results.STATUS, new)
            changed += 1
    return changed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("src", type=Path, nargs="?")
    parser.add_argument("--evidence", type=Path, action="append", default=[])
    parser.add_argument("--out", type=Path)
    parser.add_argument("--statuses", type=Path, help="bring the finished runs' status.json below this folder to today's format")
    args = parser.parse_args()
    if args.statuses:
        print(f"{migrate_statuses(args.statuses)} status.json file(s) brought to today's format below {args.statuses}")
        return 0
    if args.src is None or args.out is None:
        parser.error("SRC and --out are needed (or --statuses DIR)")

    reruns = []
    for d in args.evidence:
        for run_dir in results.find_runs(d):
            config = json.loads((run_dir / results.CONFIG).read_text())
            spec = RunSpec.from_dict(config["spec"])
            if config["hash"] == spec.result_hash():
                reruns.append((spec, run_dir))

    groups: dict[tuple[str, str, str], list[tuple[Path, dict, RunSpec]]] = {}
    for run_dir in results.find_runs(args.src):
        config = json.loads((run_dir / results.CONFIG).read_text())
        spec = RunSpec.from_dict(config["spec"])
        groups.setdefault((spec.task, spec.algo, spec.variant), []).append((run_dir, config, spec))

    report, migrated = [], 0
    for (task, algo, variant), runs in sorted(groups.items()):
        name = f"{task}/{algo}{'@' + variant if variant else ''}"
        problems = []
        for run_dir, config, spec in runs:
            if config["hash"] == spec.result_hash():
                problems.append(f"{run_dir.name} already has today's hash")
            elif config["hash"] != old_format_hash(config):
                problems.append(f"{run_dir.name}: its hash is not the old format's hash of its settings")
            today = dataclasses.asdict(spec.settings()[1])
            changed = [k for k, v in config["settings"].items() if json.dumps(today.get(k)) != json.dumps(v)]
            if changed:
                problems.append(f"{run_dir.name}: today's settings differ in {', '.join(changed)}")
        evidence = []
        if not problems:
            cls, _ = spec.settings()
            if cls.result_version(task) != 1 or "task_version" in spec.result_key():
                problems.append("today's code declares a change of what it computes on this task")
        if not problems:
            for run_dir, config, spec in runs:
                recorded = float(rows(run_dir)[0][3])  # det_return_mean at step 0
                now = first_evaluation(spec)
                if abs(now - recorded) > 1e-6 * max(1.0, abs(recorded)):
                    problems.append(f"{run_dir.name}'s first evaluation is {recorded!r}, today's code gives {now!r}")
            if not problems:
                evidence.append(f"step-0 mean-action returns of {len(runs)} seeds agree to 1e-6")
            for run_dir, config, spec in runs if not problems else []:
                for rerun, rerun_dir in reruns:
                    if (rerun.seed, seedless(rerun)) == (spec.seed, seedless(spec)):
                        old, new = rows(run_dir), rows(rerun_dir)
                        common = sorted(set(old) & set(new))
                        differ = [s for s in common if old[s] != new[s]]
                        evidence.append(
                            f"the rerun {rerun_dir} equals {run_dir.name} bit for bit at "
                            f"{len(common) - len(differ)} of {len(common)} steps"
                        )
        evidence = "; ".join(evidence)
        if problems:
            report.append(f"not migrated  {name}: {'; '.join(problems)}")
            continue
        for run_dir, config, spec in runs:
            dest = args.out / spec.run_name
            if dest.exists():
                sys.exit(f"migrate_results: {dest} exists; refusing to overwrite it")
            shutil.copytree(run_dir, dest)
            new_hash = spec.result_hash()
            config.update(hash=new_hash, migrated_from=config["hash"], migration_evidence=evidence)
            results.write_json_atomic(dest / results.CONFIG, config)
            status = json.loads((dest / results.STATUS).read_text())
            status["hash"] = new_hash
            results.write_json_atomic(dest / results.STATUS, status)
            migrated += 1
        report.append(f"migrated      {name} ({len(runs)} runs): {evidence}")
    print("\n".join(report))
    print(f"{migrated} run(s) migrated into {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
