"""The fast numpy path of the shipped residual policies acts as SB3's predict does."""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from mybot.agents.learning.inference import FastResidualPolicy  # noqa: E402
from mybot.agents.learning.policy import ResidualEnsemble, load_policy  # noqa: E402
from mybot.agents.policies import RunPolicy  # noqa: E402
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID, split_seeds  # noqa: E402
from mybot.agents.training.loading import TrainedAgent  # noqa: E402

POLICIES = Path(__file__).resolve().parents[3] / "experiments" / "policies"
RESIDUAL = ("reach-best", "reach-distilled-2000")
# The MLP runs in float32 with its sums in another order than torch's: its terms, up to ~10 Nm/s
# divided by residual_scale 8, differ by float32 round-off, well below this (actions in [-1, 1]).
ROUND_OFF = 1e-5


@pytest.fixture(scope="module", params=RESIDUAL)
def model(request):
    return load_policy(POLICIES / request.param)


def _sb3(model, observations: np.ndarray) -> np.ndarray:
    return model.predict(observations, deterministic=True)[0]


def _real_observations(model, steps: int = 40) -> np.ndarray:
    """The observations of the first ``steps`` steps of a validation reach, SB3 acting."""
    env = gym.make(TASK_FAMILY_ENV_ID, reference_residual=True, residual_scale=8.0)
    observation, _ = env.reset(seed=split_seeds("validation", 1)[0])
    observations = []
    for _ in range(steps):
        observations.append(observation)
        observation, *_ = env.step(_sb3(model, observation))
    env.close()
    return np.array(observations)


def _near_data(model, count: int = 64) -> np.ndarray:
    """Random observations spread as the (first) network's training data."""
    network = model.policy.network
    first = network.members[0] if isinstance(network, ResidualEnsemble) else network
    noise = np.random.default_rng(0).standard_normal((count, first.observation_dim))
    return first.observation_mean.numpy() + first.observation_std.numpy() * noise


def test_fast_batch_equals_sb3_on_real_and_random_observations(model):
    fast = FastResidualPolicy(model.policy)
    for observations in (_real_observations(model), _near_data(model)):
        actions, state = fast.predict(observations)
        assert actions.shape == (len(observations), 7) and actions.dtype == np.float64
        assert state is None
        np.testing.assert_allclose(actions, _sb3(model, observations), rtol=0, atol=ROUND_OFF)
        assert np.abs(actions).max() > 1000 * ROUND_OFF  # the tolerance is no trivial bound


def test_fast_single_calls_equal_sb3_and_the_batch_rows(model):
    fast = FastResidualPolicy(model.policy)
    observations = np.concatenate([_real_observations(model, 10), _near_data(model, 10)])
    batch, _ = fast.predict(observations)
    for observation, row in zip(observations, batch, strict=True):
        action, _ = fast.predict(observation, episode_start=np.array([True]))
        assert action.shape == (7,)
        np.testing.assert_allclose(action, _sb3(model, observation), rtol=0, atol=ROUND_OFF)
        np.testing.assert_allclose(action, row, rtol=0, atol=ROUND_OFF)


def test_fast_actions_are_clipped_to_the_action_space_as_sb3_clips_them(model):
    far = 5.0 * _near_data(model, 32)  # far outside the data: most actions saturate
    actions, _ = FastResidualPolicy(model.policy).predict(far)
    reference = _sb3(model, far)
    assert np.mean(np.abs(reference) == 1.0) > 0.5
    np.testing.assert_array_equal(np.abs(actions) == 1.0, np.abs(reference) == 1.0)
    assert np.abs(actions).max() == 1.0


def test_a_wrong_observation_shape_or_a_stochastic_call_is_a_value_error(model):
    fast = FastResidualPolicy(model.policy)
    for shape in [(73,), (2, 75), (1, 2, 74), ()]:
        with pytest.raises(ValueError, match=r"\(74,\) or \(n, 74\), got"):
            fast.predict(np.zeros(shape))
    with pytest.raises(ValueError, match="deterministic"):
        fast.predict(np.zeros(74), deterministic=False)


def test_run_policy_hands_out_the_fast_path_for_a_residual_policy_only():
    policy, normalize = RunPolicy(POLICIES / "reach-best")()
    assert isinstance(policy, FastResidualPolicy) and normalize is None
    other, normalize = RunPolicy(POLICIES / "reach-ppo-scratch")()
    assert isinstance(other, TrainedAgent) and normalize is None


def test_a_policy_other_than_a_residual_one_is_a_value_error():
    with pytest.raises(ValueError, match="ResidualPolicy"):
        FastResidualPolicy(load_policy(POLICIES / "reach-ppo-scratch").policy)
