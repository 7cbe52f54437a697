"""Running runs: the plan (one decision per run), the grid, the executors and their supervision,
one run (`runner`), its checkpoints and its live logs, `harness check`. Imports nothing of
reading/ or the doors."""
