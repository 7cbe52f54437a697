"""The harness: task suite, grid runner, evaluation, results."""

import os

# The package's version (pyproject.toml reads it from here), recorded in every run's config.json;
# CHANGELOG.md says what changed in each.
__version__ = "0.1.0"

# One BLAS thread per process unless the user says otherwise: set before numpy/torch load their
# BLAS (spawned workers inherit it). Two workers with two threads each on two cores make
# latency-bound small-batch work several times slower.
for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
