"""Residual random-search fine-tuning: the pull to the prior, the fold, the rollouts, resuming."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch as th

from mybot.agents.evaluation import evaluate_policy_cost
from mybot.agents.fine_tuning import (
    CHECKPOINT_FILE,
    PARAMETER_DIM,
    FineTuningConfig,
    LockstepRollouts,
    PriorCorrection,
    ars_update,
    fine_tune,
    fine_tuning_loss,
)
from mybot.agents.residual_policy import (
    PolicyRecord,
    ResidualNetwork,
    ResidualReachPolicy,
    load_residual_policy,
)
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID
from mybot.experiments.cli import main

KWARGS = {"reference_residual": True, "residual_scale": 8.0}
JOINT_RANGE_KWARGS = KWARGS | {"joint_range_observation": True}


def save_prior(directory, env_kwargs):
    """A small random prior: a weak MLP residual on the reference, saved like `mybot distill`'s."""
    th.manual_seed(0)
    record = PolicyRecord(env_id=TASK_FAMILY_ENV_ID, env_kwargs=dict(env_kwargs), hidden=[16])
    network = ResidualNetwork((16,), record.observation_dim)
    with th.no_grad():
        network.label_std.fill_(0.2)
        network.observation_std.uniform_(0.5, 2.0)
        network.feedback.normal_(0.0, 0.05)
    return ResidualReachPolicy(network, record).save(directory)


@pytest.fixture()
def prior_dir(tmp_path):
    return save_prior(tmp_path / "prior", KWARGS)


@pytest.fixture(params=[KWARGS, JOINT_RANGE_KWARGS], ids=["plain", "joint-range-observation"])
def any_prior_dir(request, tmp_path):
    """Priors of both observation sizes (74, and 88 with the joint-range distances)."""
    return save_prior(tmp_path / "prior", request.param)


def test_the_loss_falls_monotonically_as_the_policy_moves_toward_the_prior(prior_dir):
    correction = PriorCorrection(load_residual_policy(prior_dir))
    rng = np.random.default_rng(0)
    observations = rng.standard_normal((64, 74))
    theta = 0.05 * rng.standard_normal(PARAMETER_DIM)
    prior_actions, _ = correction.actions(observations, np.zeros((64, PARAMETER_DIM)))
    losses, distances = [], []
    for t in np.linspace(1.0, 0.0, 6):  # theta interpolated toward 0, the prior
        actions, part = correction.actions(observations, np.tile(t * theta, (64, 1)))
        assert np.allclose(actions - prior_actions, part)
        pull = np.mean(np.sum(part**2, axis=1))
        losses.append(float(fine_tuning_loss(np.array([1.3]), np.array([pull]), 0.5)[0]))
        distances.append(float(np.mean(np.sum((actions - prior_actions) ** 2, axis=1))))
    assert np.all(np.diff(losses) < 0) and np.all(np.diff(distances) < 0)
    assert losses[-1] == pytest.approx(1.3) and distances[-1] == pytest.approx(0.0, abs=1e-24)


def test_with_flat_returns_an_update_moves_the_policy_toward_the_prior(prior_dir):
    correction = PriorCorrection(load_residual_policy(prior_dir))
    rng = np.random.default_rng(1)
    observations = rng.standard_normal((32, 74))

    def pull(theta):
        _, part = correction.actions(observations, np.tile(theta, (32, 1)))
        return float(np.mean(np.sum(part**2, axis=1)))

    theta = 0.05 * rng.standard_normal(PARAMETER_DIM)
    start = pull(theta)
    for _ in range(20):  # the ratio is the same everywhere: only the pull to the prior acts
        deltas = rng.standard_normal((8, PARAMETER_DIM))
        plus = np.array([fine_tuning_loss(1.5, pull(theta + 0.01 * d), 1.0) for d in deltas])
        minus = np.array([fine_tuning_loss(1.5, pull(theta - 0.01 * d), 1.0) for d in deltas])
        theta = ars_update(theta, deltas, plus, minus, 4, 0.005)
    assert pull(theta) < 0.5 * start


def test_ars_update_descends_a_quadratic():
    rng = np.random.default_rng(2)
    target = rng.standard_normal(20)
    theta = np.zeros(20)

    def loss(x):
        return float(np.sum((x - target) ** 2))

    start = loss(theta)
    for _ in range(100):
        deltas = rng.standard_normal((8, 20))
        plus = np.array([loss(theta + 0.05 * d) for d in deltas])
        minus = np.array([loss(theta - 0.05 * d) for d in deltas])
        theta = ars_update(theta, deltas, plus, minus, 4, 0.05)
    assert loss(theta) < 0.2 * start


def test_the_folded_network_acts_like_prior_plus_correction(any_prior_dir):
    prior = load_residual_policy(any_prior_dir)
    correction = PriorCorrection(prior)
    rng = np.random.default_rng(3)
    observations = rng.standard_normal((10, prior.network.observation_dim))
    theta = 0.1 * rng.standard_normal(PARAMETER_DIM)
    folded = correction.policy(theta, {"method": "test"})
    actions, _ = correction.actions(observations, np.tile(theta, (10, 1)))
    assert np.allclose(folded.residual(observations) / 8.0, actions, atol=1e-5)
    unchanged = correction.policy(np.zeros(PARAMETER_DIM), {})
    assert np.allclose(unchanged.residual(observations), prior.residual(observations))


def test_lockstep_costs_are_the_sequential_evaluations(any_prior_dir):
    prior = load_residual_policy(any_prior_dir)
    rollouts = LockstepRollouts(PriorCorrection(prior))
    cost, pull, steps = rollouts.run([5, 6], np.zeros((2, PARAMETER_DIM)))
    rollouts.close()
    reference = evaluate_policy_cost(prior, TASK_FAMILY_ENV_ID, [5, 6], prior.record.env_kwargs)
    assert np.allclose(cost, reference.cost, rtol=1e-6)  # float32 MLP, batched
    assert steps == reference.steps.sum() and np.all(pull == 0)


def test_a_tiny_run_saves_a_loadable_policy_and_resumes(prior_dir, tmp_path):
    config = FineTuningConfig(
        timesteps=400, directions=1, top_directions=1, tasks_per_iteration=1,
        validation_tasks=1, validation_every=1,
    )  # fmt: skip
    out = tmp_path / "tuned"
    args = ([0, 1], [1e-3, 1e-3], [100_000], [1e-3])
    state = fine_tune(prior_dir, out, config, *args, progress=False)
    assert state["iteration"] == 1 and state["env_steps"] == 400
    assert [e["env_steps"] for e in state["history"]] == [0, 400]
    policy = load_residual_policy(out)
    assert policy.record.training["method"] == "residual ARS fine-tuning"
    best = min(e["mean_ratio"] for e in state["history"])
    assert policy.record.training["validation_mean_ratio"] == pytest.approx(best)
    load_residual_policy(out / "last")
    longer = FineTuningConfig(**{**config.__dict__, "timesteps": 800})
    state = fine_tune(prior_dir, out, longer, *args, progress=False)
    assert state["iteration"] == 2 and [e["iteration"] for e in state["history"]] == [0, 1, 2]
    stored = json.loads((out / CHECKPOINT_FILE).read_text())
    assert stored["theta"] == state["theta"] and stored["env_steps"] == 800
    other = FineTuningConfig(**{**config.__dict__, "noise": 0.05})
    with pytest.raises(ValueError, match="noise: 0.03 there, 0.05 now"):
        fine_tune(prior_dir, out, other, *args, progress=False)


def test_bad_arguments_raise_clear_errors(prior_dir, tmp_path):
    with pytest.raises(ValueError, match="top_directions"):
        FineTuningConfig(directions=4, top_directions=5)
    with pytest.raises(ValueError, match="noise"):
        FineTuningConfig(noise=0.0)
    with pytest.raises(ValueError, match="timesteps"):
        FineTuningConfig(timesteps=0)
    config = FineTuningConfig(tasks_per_iteration=1, validation_tasks=1)
    with pytest.raises(ValueError, match="same lengths"):
        fine_tune(prior_dir, tmp_path / "a", config, [0, 1], [1e-3], [100_000], [1e-3])
    with pytest.raises(ValueError, match="positive"):
        fine_tune(prior_dir, tmp_path / "a", config, [0], [0.0], [100_000], [1e-3])
    with pytest.raises(ValueError, match="holds no residual reach policy"):
        fine_tune(tmp_path, tmp_path / "a", config, [0], [1e-3], [100_000], [1e-3])
    with pytest.raises(SystemExit, match="holds no policy.pt"):
        main(["finetune", "--prior", str(tmp_path), "--out", str(tmp_path / "b")])
    with pytest.raises(SystemExit, match="top_directions"):
        main(["finetune", "--prior", str(prior_dir), "--out", str(tmp_path / "b"),
              "--top-directions", "99"])  # fmt: skip


def test_learning_curve_plot_needs_a_scored_iteration(tmp_path):
    from mybot.experiments.fine_tuning_curve import plot_fine_tuning_curve

    with pytest.raises(ValueError, match="no scored iteration"):
        plot_fine_tuning_curve([], tmp_path / "curve.png")
    history = [
        {"env_steps": 0, "mean_ratio": 3.0, "median_ratio": 1.4, "max_ratio": 18.0},
        {"env_steps": 9600, "mean_ratio": 2.5, "median_ratio": 1.3, "max_ratio": 9.0},
    ]
    path = plot_fine_tuning_curve(history, tmp_path / "curve.png")
    assert path.stat().st_size > 5_000
