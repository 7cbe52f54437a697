#!/usr/bin/env bash
# One benchmark on two code revisions at the same time, one per core, then again with the cores
# swapped: both revisions see the same host load, which on a VM whose speed drifts by tens of per
# cent from one minute to the next is the only fair before/after. Running together makes both
# slower than alone; compare the two columns, not these numbers with a solo run.
#
#   benchmarks/revisions_side_by_side.sh REV_BEFORE REV_AFTER bench_slbo.py
#   benchmarks/revisions_side_by_side.sh 059e84b HEAD bench_trpo.py --samples 40000
#
# Each revision is exported with `git archive` into a temporary folder and run with this
# checkout's .venv and PYTHONPATH set to the export. Needs 2 cores and `taskset`.
set -euo pipefail
if [ $# -lt 3 ]; then
    echo "usage: $0 REV_BEFORE REV_AFTER BENCHMARK.py [ARGS...]" >&2
    exit 2
fi
before=$1 after=$2 bench=$3
shift 3
root=$(git -C "$(dirname "$0")" rev-parse --show-toplevel)
python=${PYTHON:-$root/.venv/bin/python}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for rev in "$before" "$after"; do
    git -C "$root" rev-parse --verify --quiet "$rev^{commit}" > /dev/null || { echo "$0: unknown revision $rev" >&2; exit 2; }
    mkdir -p "$work/$rev"
    git -C "$root" archive "$rev" | tar -x -C "$work/$rev"
    [ -f "$work/$rev/benchmarks/$bench" ] || { echo "$0: $rev has no benchmarks/$bench" >&2; exit 2; }
done
for pass in 1 2; do
    if [ $pass = 1 ]; then cpu_before=0 cpu_after=1; else cpu_before=1 cpu_after=0; fi
    echo "=== pass $pass: $bench $*: $before on cpu $cpu_before, $after on cpu $cpu_after ($(date +%T))"
    (cd "$work/$before" && PYTHONPATH=$PWD taskset -c $cpu_before "$python" "benchmarks/$bench" "$@" 2>&1 \
        | sed "s/^/$before: /") > "$work/out_before" &
    (cd "$work/$after" && PYTHONPATH=$PWD taskset -c $cpu_after "$python" "benchmarks/$bench" "$@" 2>&1 \
        | sed "s/^/$after: /") > "$work/out_after" &
    wait
    cat "$work/out_before" "$work/out_after"
done
