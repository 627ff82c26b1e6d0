"""``env.step`` returns the numbers it returned when ``tests/env/data/step_episodes.npz`` was
recorded: observations, rewards, episode ends and every ``info`` value, over whole episodes of
random actions (clipped ones among them) on the paper env, the residual reaches, the
via-point reaches and a perturbed plant. Flags and counts must match exactly, floats to 1e-9
relative: on one machine the env's numbers repeat bit for bit, but another CPU's kernels (FMA,
BLAS paths) may move the last bits of MuJoCo's step.

Regenerate the file (only after a deliberate change of what the env computes) with
``python tests/env/test_step_fidelity.py``.
"""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import mybot_env  # noqa: F401  (registers the ids)

DATA = Path(__file__).parent / "data" / "step_episodes.npz"

EPISODES = {
    "paper": ("MyBotArm-v0", {}),
    "reach_residual": ("MyBotArmReach-v1", {"reference_residual": True}),
    "via_point": ("MyBotArmViaPoint-v1", {}),
    "perturbed": (
        "MyBotArm-v0",
        {
            "plant": {
                "mass_scale": 0.1,
                "com_offset": 0.005,
                "damping": 0.05,
                "frictionloss": 0.02,
                "action_delay": 1,
                "torque_rate_noise": 0.5,
                "observation_noise": 1e-3,
            }
        },
    ),
}
"""Name: (id, gym.make keywords) of each recorded episode."""

SEED = 3


def actions(name: str, steps: int) -> np.ndarray:
    """The episode's actions: uniform in [-1.1, 1.1] (a tenth of the entries clipped), float32
    on even steps and float64 on odd ones (both dtypes the env takes at full precision)."""
    rng = np.random.default_rng(sorted(EPISODES).index(name))
    return rng.uniform(-1.1, 1.1, (steps, 7))


def play(name: str, check_every_speed: bool = False) -> dict[str, np.ndarray]:
    """One seeded episode of :func:`actions` on ``EPISODES[name]``: what reset and each step
    returned, stacked (one row per step; reset's observation first). ``check_every_speed``
    sends every step through the env's exact divergence test, which the compiled step leaves
    to it only for joint speeds near the bound."""
    env_id, kwargs = EPISODES[name]
    env = gym.make(env_id, **kwargs)
    if check_every_speed:
        env.unwrapped._kernels.work["checked_speed"] = 0.0
    observation, info = env.reset(seed=SEED)
    rows: dict[str, list] = {"observation": [observation]}
    rows["reset_position_error"] = [info["position_error"]]
    for k, action in enumerate(actions(name, env.spec.max_episode_steps)):
        action = action.astype(np.float32) if k % 2 == 0 else action
        observation, reward, terminated, truncated, info = env.step(action)
        for key, value in [
            ("observation", observation),
            ("reward", reward),
            ("terminated", terminated),
            ("truncated", truncated),
            *sorted(info.items()),
        ]:
            rows.setdefault(key, []).append(value)
        if terminated or truncated:
            break
    return {key: np.array(values) for key, values in rows.items()}


@pytest.fixture(scope="module")
def recorded():
    with np.load(DATA) as data:
        return {key: data[key] for key in data.files}


@pytest.mark.parametrize(
    ("name", "check_every_speed"),
    [(name, False) for name in sorted(EPISODES)] + [("paper", True), ("perturbed", True)],
)
def test_step_returns_the_recorded_episode(recorded, name, check_every_speed):
    played = play(name, check_every_speed)
    expected = {
        key[len(name) + 1 :]: value for key, value in recorded.items() if key.startswith(f"{name}/")
    }
    assert sorted(played) == sorted(expected), "the info keys changed"
    assert played["truncated"][-1], "the recorded episode runs to the horizon"
    for key, value in expected.items():
        assert played[key].dtype == value.dtype, key
        assert played[key].shape == value.shape, key
        if np.issubdtype(value.dtype, np.floating):
            np.testing.assert_allclose(played[key], value, rtol=1e-9, atol=1e-9, err_msg=key)
        else:
            np.testing.assert_array_equal(played[key], value, err_msg=key, strict=True)


if __name__ == "__main__":
    DATA.parent.mkdir(exist_ok=True)
    np.savez_compressed(
        DATA,
        **{f"{name}/{key}": value for name in EPISODES for key, value in play(name).items()},
    )
    print(f"wrote {DATA}")
