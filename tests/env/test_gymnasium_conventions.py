"""Gymnasium's conventions for MuJoCo envs: the frame at reset, the spec's time limit, and
every render mode of ``MujocoEnv``."""

import copy
import os
import shutil
import signal
import subprocess
import sys

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.wrappers import TimeAwareObservation

import mybot_env  # noqa: F401  (registers the ids)
from mybot_env.envs.mybot_arm import MyBotArmEnv
from mybot_env.envs.mybot_reach import MyBotArmReachEnv

IDS = ("MyBotArm-v0", "MyBotArmReach-v0")
IMAGE_MODES = ("rgb_array", "depth_array")
SIZE = {"width": 96, "height": 72}


def _renders(env: gym.Env) -> None:
    try:
        env.render()
    except Exception as error:  # no EGL/OSMesa on this machine
        env.close()
        pytest.skip(f"no offscreen OpenGL backend: {error}")


def _frame_after_forward(env: MyBotArmEnv) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """The frame of the env's current state rendered from a fresh MjData after mj_forward."""
    data = mujoco.MjData(env.model)
    data.qpos[:], data.qvel[:], data.act[:] = env.data.qpos, env.data.qvel, env.data.act
    mujoco.mj_forward(env.model, data)
    own = env.data
    try:
        env.data = env.mujoco_renderer.data = data
        for viewer in env.mujoco_renderer._viewers.values():
            viewer.data = data
        return copy.deepcopy(env.render())
    finally:
        env.data = env.mujoco_renderer.data = own
        for viewer in env.mujoco_renderer._viewers.values():
            viewer.data = own


@pytest.mark.parametrize("camera_name", ["side", "front"])
@pytest.mark.parametrize("render_mode", IMAGE_MODES)
@pytest.mark.parametrize("env_class", [MyBotArmEnv, MyBotArmReachEnv])
def test_first_frame_after_reset_is_the_forward_pass_of_the_start_state(
    env_class, render_mode, camera_name
):
    env = env_class(render_mode=render_mode, camera_name=camera_name, **SIZE)
    env.reset(seed=3)
    _renders(env)
    at_reset = env.render().copy()
    np.testing.assert_array_equal(at_reset, _frame_after_forward(env))
    env.step(env.action_space.sample())
    np.testing.assert_array_equal(env.render(), _frame_after_forward(env))  # and after a step
    env.close()


@pytest.mark.parametrize("render_mode", IMAGE_MODES)
def test_the_two_cameras_differ_at_reset(render_mode):
    frames = []
    for camera_name in ("side", "front"):
        env = MyBotArmEnv(render_mode=render_mode, camera_name=camera_name, **SIZE)
        env.reset(seed=0)
        _renders(env)
        frames.append(env.render().copy())
        env.close()
    assert np.mean(frames[0] != frames[1]) > 0.05


def test_set_state_runs_the_forward_pass_and_updates_the_observation():
    env = MyBotArmEnv()
    env.reset(seed=0)
    x = env.reference.states[120]
    env.set_state(x[:7], x[7:14], x[14:])
    np.testing.assert_array_equal(env.state, x)
    reference = mujoco.MjData(env.model)
    reference.qpos[:], reference.qvel[:], reference.act[:] = x[:7], x[7:14], x[14:]
    mujoco.mj_forward(env.model, reference)
    for field in ("site_xpos", "cam_xpos", "cam_xmat", "geom_xpos", "qacc"):
        np.testing.assert_array_equal(getattr(env.data, field), getattr(reference, field))
    # the observation follows the new state: its position error to the reference of step 0
    observation = env.unwrapped._obs
    np.testing.assert_array_equal(observation[:21], x)
    expected = env.kinematics.pose(x[:7])[:3] - env.reference.poses[0][:3]
    np.testing.assert_allclose(observation[21:24], expected, atol=1e-12)
    assert np.linalg.norm(expected) > 0.1
    with pytest.raises(ValueError, match=r"qvel must have shape \(7,\)"):
        env.set_state(x[:7], x[:3])
    with pytest.raises(ValueError, match="qpos must be finite"):
        env.set_state(np.full(7, np.nan), x[7:14])
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_spec_declares_the_horizon_as_time_limit(env_id):
    env = gym.make(env_id)
    assert env.spec.max_episode_steps == env.unwrapped.task.horizon == 200
    timed = TimeAwareObservation(gym.make(env_id))
    obs, _ = timed.reset(seed=0)
    assert obs.shape == (47,) and obs[-1] == 0
    steps, truncated = 0, False
    while not truncated:
        obs, _, terminated, truncated, _ = timed.step(np.zeros(7, dtype=np.float32))
        steps += 1
        assert not terminated
    assert steps == 200 and obs[-1] == 200
    # the env's own truncation and the spec's TimeLimit agree with a shorter horizon too
    short = gym.make(env_id, horizon=50, max_episode_steps=50)
    short.reset(seed=0)
    assert short.spec.max_episode_steps == short.unwrapped.task.horizon == 50
    env.close(), timed.close(), short.close()


@pytest.mark.parametrize("env_id", IDS)
def test_make_from_the_spec_reproduces_the_env(env_id):
    env = gym.make(env_id, reset_noise_scale=0.01)
    again = gym.make(env.spec)
    assert again.spec == env.spec
    assert again.spec.max_episode_steps == 200
    actions = [np.full(7, 0.01 * k, dtype=np.float32) for k in range(-3, 4)]
    runs = []
    for e in (env, again):
        observation, _ = e.reset(seed=11)
        runs.append([observation, *[e.step(a)[0] for a in actions]])
        e.close()
    np.testing.assert_array_equal(np.array(runs[0]), np.array(runs[1]))


def test_every_render_mode_of_mujoco_env():
    assert set(MyBotArmEnv.metadata["render_modes"]) >= {
        "human",
        "rgb_array",
        "depth_array",
        "rgbd_tuple",
    }
    shapes = {}
    for mode in ("rgb_array", "depth_array", "rgbd_tuple"):
        env = MyBotArmEnv(render_mode=mode, **SIZE)
        env.reset(seed=0)
        _renders(env)
        shapes[mode] = env.render()
        env.close()
    rgb, depth = shapes["rgb_array"], shapes["depth_array"]
    assert rgb.shape == (72, 96, 3) and rgb.dtype == np.uint8
    assert depth.shape == (72, 96) and depth.dtype == np.float32
    assert 0 < depth.min() < depth.max() <= 1
    rgbd_rgb, rgbd_depth = shapes["rgbd_tuple"]
    np.testing.assert_array_equal(rgbd_rgb, rgb)
    np.testing.assert_array_equal(rgbd_depth, depth)


@pytest.fixture
def virtual_display():
    """A private X display (Xvfb, no TCP listener) for the test; stopped by its pid."""
    if shutil.which("Xvfb") is None:
        if os.environ.get("CI"):
            pytest.fail("Xvfb is missing: .ci/run installs Debian's xvfb for the human mode test")
        pytest.skip("Xvfb is not installed (Debian's xvfb)")
    read_end, write_end = os.pipe()
    server = subprocess.Popen(
        ["Xvfb", "-displayfd", str(write_end), "-nolisten", "tcp", "-screen", "0", "640x480x24"],
        pass_fds=(write_end,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(write_end)
    try:
        with os.fdopen(read_end) as announcement:
            display = announcement.readline().strip()
        assert display, "Xvfb did not announce its display"
        yield f":{display}"
    finally:
        os.kill(server.pid, signal.SIGTERM)
        server.wait(timeout=10)


def test_human_render_mode_opens_a_window_on_a_display(virtual_display):
    script = (
        "import gymnasium as gym, numpy as np, mybot_env\n"
        "env = gym.make('MyBotArm-v0', render_mode='human', width=96, height=72)\n"
        "env.reset(seed=0)\n"
        "for _ in range(3):\n"
        "    env.step(np.zeros(7, dtype=np.float32))\n"
        "env.close()\n"
        "print('rendered')\n"
    )
    environment = {
        key: value for key, value in os.environ.items() if key not in ("MUJOCO_GL", "DISPLAY")
    }
    result = subprocess.run(
        [sys.executable, "-c", script],
        env={**environment, "DISPLAY": virtual_display},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip().endswith("rendered")
