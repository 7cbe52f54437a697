"""Reading finished runs: results as data, `harness compare`, curves, a figure assembled from its
runs, its claims judged, filming an agent. Imports nothing of running/ or the doors."""
