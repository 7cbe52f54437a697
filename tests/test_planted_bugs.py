"""Planted bugs the suite must catch, so that its tests keep proving what their names claim.

Each case plants one bug in a core piece (resume, the evaluation, the statistics, the TRPO step,
the SAC update, the model loss) and runs the test that guards it: the case passes only if that
test fails. A bug is planted by `plant`: the function's own source with one line changed, compiled
in its module and monkeypatched over every reference to it for the case's duration. If the line is
no longer in the source, the case says so: plant the same bug in the new code.

Fast (a few seconds in all but the resume cases); `make test` runs it."""

from __future__ import annotations

import inspect
import sys
import textwrap

import pytest
import test_analysis
import test_faults_data
import test_harness
import test_sac
import test_sac_v1
import test_slbo
import test_trpo_parts

from algos import dynamics, sac, trpo
from algos.common import gae, trpo_step
from harness.reading import analysis
from harness.record import evaluation, results


def plant(monkeypatch, owner, name: str, old: str, new: str) -> None:
    """Replace `owner.name` (a module's function or a class's method) by its source with `old`
    replaced by `new`, wherever it is referenced (`from m import f` copies the reference)."""
    original = inspect.getattr_static(owner, name)
    source = textwrap.dedent(inspect.getsource(original))
    assert source.count(old) == 1, f"{name} no longer holds {old.strip()!r}: plant this bug in today's code"
    module = sys.modules[original.__module__]
    scope: dict = {}
    exec(compile(source.replace(old, new), f"<{name} with a planted bug>", "exec"), vars(module), scope)  # noqa: S102
    planted = scope[name]
    if inspect.isclass(owner):
        monkeypatch.setattr(owner, name, planted)
        return
    for m in list(sys.modules.values()):
        if getattr(m, name, None) is original:
            monkeypatch.setattr(m, name, planted)


def caught(test, *args, **kwargs) -> None:
    """The guarding test fails (an assertion, not a crash) with the bug planted."""
    try:
        test(*args, **kwargs)
    except (AssertionError, pytest.fail.Exception):
        return
    pytest.fail(f"{test.__name__} passed with the bug planted")


# --- resume ----------------------------------------------------------------------------------
def test_resume_that_compares_row_counts_only(tmp_path, monkeypatch):
    reference = tmp_path / "ref"
    assert test_faults_data._cli(*test_faults_data.GRID, "--out", str(reference)).exit_code == 0
    plant(monkeypatch, results.CsvAppender, "restore", "not current.startswith(text)", 'current.count(b"\\n") - 1 < snap["rows"]')
    caught(
        test_faults_data.test_resume_restores_eval_rows_the_checkpoint_wrote,
        tmp_path / "t",
        monkeypatch,
        reference / test_faults_data.RUN,
        "row changed",
    )


@pytest.mark.parametrize("module", [test_sac, test_sac_v1])
@pytest.mark.heavy
def test_sac_restore_that_restarts_the_episode(monkeypatch, module):
    plant(monkeypatch, sac.SAC, "load_state_dict", 'self.obs = state["obs"].numpy()', "self.obs = self.env.reset()[0]")
    caught(module.test_state_dict_round_trip_continues_identically)


def test_trpo_restore_that_leaves_the_collection_rng_alone(monkeypatch):
    plant(monkeypatch, trpo.TRPO, "load_state_dict", 'self.collect_rng.bit_generator.state = state["collect_rng"]', "pass")
    caught(test_trpo_parts.test_trpo_state_dict_round_trip_continues_identically)


# --- the evaluation --------------------------------------------------------------------------
@pytest.mark.parametrize("bug", ["all stop at the first end", "one reset seed", "deterministic dropped"])
def test_evaluation(monkeypatch, bug):
    old, new = {
        "all stop at the first end": ("                alive[i] = False", "                alive[:] = False"),
        "one reset seed": ("seed * EVAL_SEED_OFFSET % 2**31 + i)", "seed * EVAL_SEED_OFFSET % 2**31)"),
        "deterministic dropped": ("deterministic=deterministic", "deterministic=False"),
    }[bug]
    plant(monkeypatch, evaluation, "evaluate", old, new)
    for deterministic in (True, False):
        caught(test_harness.test_evaluate_sums_each_episode_to_its_own_end, deterministic)
        if bug == "deterministic dropped":
            break  # a flag that is always False passes the False case


# --- the statistics --------------------------------------------------------------------------
@pytest.mark.parametrize("bug", ["CI is (min, max)", "level ignored", "pooled resampling"])
def test_bootstrap(monkeypatch, bug):
    old, new = {
        "CI is (min, max)": (
            "return float(np.percentile(stats, alpha)), float(np.percentile(stats, 100 - alpha))",
            "return float(stats.min()), float(stats.max())",
        ),
        "level ignored": ("alpha = (1 - level) / 2 * 100", "alpha = 2.5"),
        "pooled resampling": (
            "sample = [s[rng.integers(len(s), size=len(s))] for s in scores_by_task]",
            ("pool = np.concatenate(scores_by_task); sample = [pool[rng.integers(len(pool), size=len(pool))]]"),
        ),
    }[bug]
    plant(monkeypatch, analysis, "stratified_bootstrap_ci", old, new)
    caught(test_analysis.test_iqm_and_bootstrap_by_hand)


@pytest.mark.parametrize("bug", ["se without the root of n", "std with ddof 0"])
def test_band(monkeypatch, bug):
    old, new = {
        "se without the root of n": ("values.std(ddof=1) / np.sqrt(len(values))", "values.std(ddof=1)"),
        "std with ddof 0": ("half = values.std(ddof=1) if len(values) > 1 else 0.0\n", "half = values.std()\n"),
    }[bug]
    plant(monkeypatch, analysis, "band", old, new)
    caught(test_analysis.test_band_by_hand)


# --- the TRPO step ---------------------------------------------------------------------------
def test_one_conjugate_gradient_iteration(monkeypatch):
    plant(monkeypatch, trpo_step, "conjugate_gradient", "    for _ in range(iters):", "    for _ in range(1):")
    caught(test_trpo_parts.test_policy_step_is_the_natural_gradient_step_to_the_trust_region_boundary)


def test_a_quarter_of_the_kl_limit(monkeypatch):
    plant(
        monkeypatch,
        trpo_step,
        "policy_step",
        "step_size = math.sqrt(2 * config.max_kl / shs)",
        "step_size = math.sqrt(2 * config.max_kl / 4 / shs)",
    )
    caught(test_trpo_parts.test_policy_step_is_the_natural_gradient_step_to_the_trust_region_boundary)


def test_gae_bootstrapping_at_terminals(monkeypatch):
    plant(monkeypatch, gae, "gae_advantages", "rewards + gamma * not_terminal * np.asarray", "rewards + gamma * np.asarray")
    caught(test_trpo_parts.test_gae_time_out_bootstraps_and_terminal_does_not)


def test_policy_step_on_raw_observations(monkeypatch):
    plant(
        monkeypatch,
        trpo_step,
        "trpo_update",
        "diagnostics = policy_step(policy, obs_n,",
        "diagnostics = policy_step(policy, batch.obs.float(),",
    )
    caught(test_trpo_parts.test_trpo_update_diagnostics_and_shared_normaliser)


# --- the SAC update --------------------------------------------------------------------------
@pytest.mark.parametrize("bug", ["terminals bootstrapped", "online Qs in the target", "max of the twins"])
def test_sac_critic_step(monkeypatch, bug):
    old, new = {
        "terminals bootstrapped": ("y = td_target(b.reward, b.terminated,", "y = td_target(b.reward, 0 * b.terminated,"),
        "online Qs in the target": ("next_q = self.q_target(", "next_q = self.q("),
        "max of the twins": ("next_action], dim=1)).min(0)", "next_action], dim=1)).max(0)"),
    }[bug]
    plant(monkeypatch, sac.SAC, "_critic_step", old, new)
    caught(test_sac.test_critic_step_regresses_on_the_soft_td_target_of_the_target_qs)


def test_sac_temperature_gradient_of_the_wrong_sign(monkeypatch):
    plant(
        monkeypatch,
        sac.SAC,
        "_actor_step",
        "self.log_alpha * (entropy - self.target_entropy)",
        "self.log_alpha * (self.target_entropy - entropy)",
    )
    caught(test_sac.test_temperature_moves_toward_target_entropy, -10.0, -1)


def test_sac_polyak_weights_swapped(monkeypatch):
    plant(monkeypatch, sac.SAC, "_update", "self._tracked_params, s.tau)", "self._tracked_params, 1 - s.tau)")
    caught(test_sac.test_targets_are_polyak_averages_of_the_updated_qs)


# --- the model loss --------------------------------------------------------------------------
@pytest.mark.parametrize("bug", ["no reset at an episode end", "one-step loss", "error from the real state"])
def test_multi_step_model_loss(monkeypatch, bug):
    old, new = {
        "no reset at an episode end": ("torch.where(ends[:, i : i + 1], obs[:, i + 1], predicted)", "predicted"),
        "one-step loss": ("torch.where(ends[:, i : i + 1], obs[:, i + 1], predicted)", "obs[:, i + 1]"),
        "error from the real state": ("error = ((predicted - s_hat)", "error = ((predicted - obs[:, i])"),
    }[bug]
    plant(monkeypatch, dynamics.DynamicsModel, "multi_step_loss", old, new)
    caught(test_slbo.test_multi_step_rollout_resets_to_the_real_state_at_an_episode_end)


def test_l2_model_loss_squared(monkeypatch):
    plant(monkeypatch, dynamics, "criterion_of", "return error.pow(2).mean(-1).add(1e-12).sqrt()", "return error.pow(2).mean(-1)")
    caught(test_slbo.test_criteria_on_a_known_error)
