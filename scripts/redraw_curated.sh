#!/usr/bin/env bash
# Redraw every curated folder's tables and figures from its own runs, with today's code (no run is
# made or changed): the commands each folder's README gives. `make curated` calls it.
set -euo pipefail
cd "$(dirname "$0")/.."
C=results/curated
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

# Figure 1 at 100k: the figure, its tables and claims; the curve and dotted-line tables.
harness figure figure1 --budget 100k --seeds 3 --draw-only \
    --from $C/figure1-100k/runs --from $C/figure1-100k/dotted --out "$tmp/f100k"
cp "$tmp"/f100k/figure1-100k/* $C/figure1-100k/figure1/
harness compare $C/figure1-100k/runs --at 0,20k,50k,100k --out $C/figure1-100k/tables
harness compare $C/figure1-100k/dotted --at 800k --out $C/figure1-100k/dotted_tables

# Figure 1 at 1M, seed 0: drawn elsewhere, its figure folder copied in.
harness figure figure1 --seeds 1 --draw-only --from $C/figure1-1m/runs --from $C/figure1-1m/dotted --out "$tmp/f1m"
cp "$tmp"/f1m/figure1/* $C/figure1-1m/figure1/
harness compare $C/figure1-1m/runs --at 0,100k,200k,500k,1M --out $C/figure1-1m/tables
harness compare $C/figure1-1m/dotted --at 960k,8M --out $C/figure1-1m/dotted_tables

# SLBO to 1M, TRPO to 8M (and with the stage normaliser), the multi-step figure.
harness compare $C/headline1m/runs --at 0,100k,200k,300k,400k,500k,600k,700k,800k,900k,1M \
    --reach halfcheetah=3950 --reach walker2d=3650 --out $C/headline1m > $C/headline1m/compare.txt
harness plot $C/headline1m/runs --out $C/headline1m/curves
harness compare $C/trpo8m/runs --at 0,960k,2M,4M,6M,8M --out $C/trpo8m > $C/trpo8m/compare.txt
harness plot $C/trpo8m/runs --out $C/trpo8m/curves
harness compare $C/trpo8m/runs_stage_normaliser --at 0,900k,1.8M,4.5M,9M --out $C/trpo8m/stage_normaliser
harness figure multistep --envs halfcheetah --budget 50k --seeds 2 --eval-every 2500 --draw-only \
    --from $C/multistep50k/runs --out "$tmp/ms"
cp "$tmp"/ms/multistep-50k/multistep.png "$tmp"/ms/multistep-50k/multistep.pdf $C/multistep50k/
harness compare $C/multistep50k/runs --at 0,10k,20k,30k,40k,50k --out $C/multistep50k > $C/multistep50k/compare.txt

# SLBO's compiled kernels beside figure 1's PyTorch-kernel runs on halfcheetah.
K=$C/slbo-halfcheetah-50k-compiled-kernels
harness compare $C/figure1-100k/runs $K/runs --at 10k,20k,30k,40k,50k --out $K/compare
mkdir -p "$tmp/f1hc/halfcheetah"
cp -r $C/figure1-100k/runs/halfcheetah/slbo "$tmp/f1hc/halfcheetah/"
harness plot "$tmp/f1hc" $K/runs --out $K/curves
