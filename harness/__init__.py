"""The harness: task suite, grid runner, evaluation, results."""

# The package's version (pyproject.toml reads it from here), recorded in every run's config.json;
# CHANGELOG.md says what changed in each.
__version__ = "0.1.0"
