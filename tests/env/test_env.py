"""The Gymnasium environments: registration, spaces, reward = -eq. (7), dynamics, rendering."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering, chosen before mujoco loads GL

import copy  # noqa: E402
import math  # noqa: E402
import pickle  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import warnings  # noqa: E402
from dataclasses import replace  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from gymnasium.error import ResetNeeded  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

import mybot_env  # noqa: E402, F401  (registers the ids)
from mybot_env.arm_parameters import JOINT_RANGES  # noqa: E402
from mybot_env.cost import trajectory_cost  # noqa: E402
from mybot_env.dynamics import rollout  # noqa: E402
from mybot_env.envs import MyBotArmEnv, MyBotArmReachEnv, MyBotArmReachPortableEnv  # noqa: E402
from mybot_env.envs.mybot_arm import (  # noqa: E402
    DEFAULT_ACTION_SCALE,
    DIVERGENCE_JOINT_SPEED,
    OBSERVATION_DIM,
    OBSERVATION_LAYOUT,
)
from mybot_env.kinematics import ArmKinematics  # noqa: E402
from mybot_env.model import load_model  # noqa: E402
from mybot_env.registration import (  # noqa: E402
    PAPER_ENV_ID,
    PORTABLE_REACH_ENV_ID,
    REACH_ENV_ID,
)
from mybot_env.task import CostWeights, Task  # noqa: E402

ENV_CLASSES = [MyBotArmEnv, MyBotArmReachEnv, MyBotArmReachPortableEnv]
ENV_IDS = {
    MyBotArmEnv: PAPER_ENV_ID,
    MyBotArmReachEnv: REACH_ENV_ID,
    MyBotArmReachPortableEnv: PORTABLE_REACH_ENV_ID,
}
# The only check_env warnings: unbounded observations (as in Gymnasium's own MuJoCo envs: the
# paper bounds neither torques nor velocities) and, for an env built without gym.make, no spec
# from which to build the other render modes.
KNOWN_CHECK_ENV_WARNINGS = (
    "A Box observation space minimum value is -infinity",
    "A Box observation space maximum value is infinity",
    "Not able to test alternative render modes",
    "MyBotArmReach-v0 is out of date",  # gym.make's note that v1 exists
)


def assert_same_task(task, expected):
    """Field by field (Task's dataclass equality cannot compare its arrays)."""
    for name in ("start_pose", "target_pose"):
        np.testing.assert_array_equal(getattr(task, name), getattr(expected, name))
    for name in ("pose", "velocity", "torque_rate"):
        np.testing.assert_array_equal(getattr(task.weights, name), getattr(expected.weights, name))
    for name in ("horizon", "timestep", "ik_damping", "ik_max_iterations", "ik_tolerance", "kp"):
        assert getattr(task, name) == getattr(expected, name)
    assert task.kv == expected.kv


def run_episode(env, actions, seed=0):
    """Reset with ``seed``, apply ``actions``; states (T+1, 21), rewards, infos, flags."""
    env.reset(seed=seed)
    states, rewards, infos = [env.unwrapped.state], [], []
    for action in actions:
        _, reward, terminated, truncated, info = env.step(action)
        states.append(env.unwrapped.state)
        rewards.append(reward)
        infos.append(info)
    return np.array(states), np.array(rewards), infos, terminated, truncated


def episode_cost(env, states, infos):
    """J of the shared cost module for the applied torque rates, on a freshly loaded model."""
    unwrapped = env.unwrapped
    model = load_model(unwrapped.task.timestep)
    torque_rates = np.array([info["torque_rate"] for info in infos])
    model_states = rollout(model, states[0], torque_rates)
    return model_states, trajectory_cost(unwrapped.cost, ArmKinematics(model), states, torque_rates)


@pytest.fixture
def paper_env():
    env = MyBotArmEnv()
    yield env
    env.close()


@pytest.mark.slow
def test_registered_ids_make_from_a_fresh_interpreter():
    script = (
        "import gymnasium as gym, numpy as np\n"
        "for env_id in ('mybot_env:MyBotArm-v0', 'mybot_env:MyBotArmReach-v0'):\n"
        "    env = gym.make(env_id)\n"
        "    obs, _ = env.reset(seed=0)\n"
        "    env.step(np.zeros(7, dtype=np.float32))\n"
        "    print(env.spec.id, env.spec.entry_point, env.spec.max_episode_steps, obs.shape)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines() == [
        "MyBotArm-v0 mybot_env.envs.reference_residual:make_paper_env 200 (46,)",
        "MyBotArmReach-v0 mybot_env.envs.reference_residual:make_reach_env 200 (46,)",
    ]


def test_paper_env_is_the_paper_task(paper_env, paper_reference):
    env = paper_env
    assert_same_task(env.task, Task.paper())
    np.testing.assert_array_equal(env.task.weights.pose, [10, 10, 10, 0.1, 0.1, 0.1])  # eq. 17
    np.testing.assert_array_equal(env.task.weights.velocity, [1, 1, 1, 0.1, 0.1, 0.1])
    np.testing.assert_array_equal(env.task.weights.torque_rate, [0.001] * 7)
    assert env.cost.horizon == env.task.horizon == 200
    assert env.model.opt.timestep == env.dt == 0.01
    assert env.metadata["render_fps"] == 100
    np.testing.assert_array_equal(env.reference.states, paper_reference.states)
    assert env.action_space == gym.spaces.Box(-1, 1, (7,), np.float32)
    assert env.observation_space.shape == (OBSERVATION_DIM,)
    assert env.observation_space.dtype == np.float64

    obs, info = env.reset(seed=0)
    parts = {name: obs[part] for name, part in OBSERVATION_LAYOUT.items()}
    np.testing.assert_array_equal(np.concatenate(list(parts.values())), obs)
    np.testing.assert_array_equal(obs[:21], paper_reference.states[0])
    np.testing.assert_allclose(parts["pose_error"], 0, atol=1e-15)
    np.testing.assert_allclose(parts["pose_velocity_error"], 0, atol=1e-15)
    assert parts["phase"][0] == 0.0
    np.testing.assert_array_equal(parts["start_pose"], [0, 0.1, -0.45, 0, 0, 0])
    np.testing.assert_array_equal(parts["target_pose"], [0.3, 0.1, 0, 0, 0, 0])
    assert info == {"position_error": pytest.approx(0, abs=1e-15)}
    np.testing.assert_array_equal(env.state, paper_reference.states[0])
    assert env.step_index == 0


def test_constructor_keywords_and_own_truncation():
    weights = CostWeights(pose=np.full(6, 2.0), velocity=np.full(6, 0.5), torque_rate=np.ones(7))
    env = gym.make(
        PAPER_ENV_ID,
        horizon=40,
        timestep=0.005,
        pose_weight=2.0,
        velocity_weight=[0.5] * 6,
        torque_rate_weight=np.ones(7),
        action_scale=np.arange(1, 8) * 8.0,
        reset_noise_scale=0.01,
    )
    unwrapped = env.unwrapped
    assert_same_task(
        unwrapped.task, replace(Task.paper(), horizon=40, timestep=0.005, weights=weights)
    )
    assert unwrapped.model.opt.timestep == 0.005
    assert unwrapped.metadata["render_fps"] == 200
    assert len(unwrapped.reference.actions) == 40
    np.testing.assert_array_equal(unwrapped.action_scale, np.arange(1, 8) * 8.0)
    _, rewards, _, terminated, truncated = run_episode(env, np.zeros((40, 7)))
    assert truncated and not terminated and len(rewards) == 40
    with pytest.raises(ResetNeeded, match="call reset"):
        unwrapped.step(np.zeros(7))
    env.close()

    with pytest.raises(ValueError, match="action_scale must be positive"):
        MyBotArmEnv(action_scale=0.0)
    with pytest.raises(ValueError, match="pose_weight must be a number or 6 numbers"):
        MyBotArmEnv(pose_weight=[1.0, 2.0])
    with pytest.raises(ValueError, match="reset_noise_scale"):
        MyBotArmEnv(reset_noise_scale=-1.0)
    with pytest.raises(ValueError, match="render_mode must be None or one of"):
        MyBotArmEnv(render_mode="ascii")
    with pytest.raises(ValueError, match="task must be a mybot_env.Task"):
        MyBotArmEnv(task="paper")


def test_reference_actions_fit_the_box_and_track_exactly(paper_env):
    env = paper_env
    actions = env.action_from_torque_rate(env.reference.actions)
    assert np.abs(actions).max() < 0.1  # 5.1 Nm/s of 64: the bound leaves a 12x margin
    np.testing.assert_array_equal(actions * DEFAULT_ACTION_SCALE, env.reference.actions)
    states, rewards, infos, terminated, truncated = run_episode(env, actions)
    assert truncated and not terminated
    np.testing.assert_allclose(states, env.reference.states, rtol=0, atol=1e-12)
    assert not any(info["action_clipped"] for info in infos)
    assert max(-info["reward_pose"] - info["reward_velocity"] for info in infos) < 1e-20
    torque_term = 0.5 * 0.01 * 0.001 * np.sum(env.reference.actions**2)
    assert -rewards.sum() == pytest.approx(torque_term, rel=1e-12)
    assert max(info["position_error"] for info in infos) < 1e-12


@pytest.mark.parametrize("env_class", ENV_CLASSES)
def test_return_is_minus_cost_and_states_are_the_model_rollout(env_class):
    env = env_class(reset_noise_scale=0.05)
    rng = np.random.default_rng(7)
    for seed in range(3):
        actions = rng.uniform(-1.5, 1.5, (200, 7))  # a third of the entries get clipped
        states, rewards, infos, _, truncated = run_episode(env, actions, seed=seed)
        assert truncated
        model_states, cost = episode_cost(env, states, infos)
        np.testing.assert_array_equal(states, model_states)
        assert -rewards.sum() == pytest.approx(cost.total, rel=1e-9)
        for name in ("pose", "velocity", "torque_rate", "joint_range"):
            total = -sum(info[f"reward_{name}"] for info in infos)
            assert total == pytest.approx(getattr(cost, name), rel=1e-9)
        applied = np.array([info["torque_rate"] for info in infos])
        np.testing.assert_array_equal(applied, np.clip(actions, -1, 1) * env.action_scale)
        for reward, info in zip(rewards, infos, strict=True):
            parts = info["reward_pose"] + info["reward_velocity"] + info["reward_torque_rate"]
            assert reward == parts + info["reward_joint_range"]


def test_info_reports_position_error_and_torque_change(paper_env):
    env = paper_env
    actions = np.random.default_rng(3).uniform(-0.5, 0.5, (30, 7))
    obs, reset_info = env.reset(seed=0)
    kinematics = ArmKinematics(env.model)
    errors = [reset_info["position_error"]]
    previous_torque = env.state[14:]
    for i, action in enumerate(actions):
        obs, _, _, _, info = env.step(action)
        errors.append(info["position_error"])
        state = env.state
        assert info["torque_change"] == pytest.approx(np.linalg.norm(state[14:] - previous_torque))
        previous_torque = state[14:]
        pose, velocity = kinematics.pose_and_velocity(state[:7], state[7:14])
        np.testing.assert_allclose(
            obs[OBSERVATION_LAYOUT["pose_error"]], env.cost.pose_errors(pose, i + 1), atol=1e-14
        )
        np.testing.assert_allclose(
            obs[OBSERVATION_LAYOUT["pose_velocity_error"]],
            velocity - env.reference.pose_velocities[i + 1],
            atol=1e-14,
        )
        assert obs[OBSERVATION_LAYOUT["phase"]][0] == (i + 1) / 200
        assert info["position_error"] == pytest.approx(
            np.linalg.norm(pose[:3] - env.reference.poses[i + 1, :3])
        )
    assert errors[0] == 0 and errors[-1] > 0


def test_action_conversions(paper_env):
    env = paper_env
    rates = np.random.default_rng(0).uniform(-64, 64, (50, 7))  # inside the bound
    actions = env.action_from_torque_rate(rates)
    assert actions.dtype == np.float64 and actions.shape == (50, 7)
    for rate, action in zip(rates, actions, strict=True):
        np.testing.assert_array_equal(env.torque_rate_from_action(action), rate)
    np.testing.assert_array_equal(
        env.torque_rate_from_action([2, -3, 0.5, 0, 0, 0, 1]), [64, -64, 32, 0, 0, 0, 64]
    )
    with pytest.raises(ValueError, match="shape"):
        env.action_from_torque_rate(np.zeros(6))


def test_out_of_bound_actions_are_clipped_and_cost_what_is_applied(paper_env):
    env = paper_env
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.array([3, -2, 0.5, 1, -1, 0, 1e30]))
    applied = np.array([64.0, -64, 32, 64, -64, 0, 64])
    assert info["action_clipped"]
    np.testing.assert_array_equal(info["torque_rate"], applied)
    assert -info["reward_torque_rate"] == pytest.approx(0.5 * 0.01 * 0.001 * applied @ applied)
    _, _, _, _, info = env.step(np.ones(7, dtype=np.float32))  # the bound itself: not clipped
    assert not info["action_clipped"]


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.zeros(6), r"shape \(7,\).*got shape \(6,\)"),
        (np.zeros((1, 7)), r"got shape \(1, 7\)"),
        (0.5, r"got shape \(\)"),
        (["a"] * 7, "real numbers.*dtype <U1"),
        ([None] * 7, "real numbers.*dtype object"),
        (np.zeros(7, dtype=complex), "real numbers.*dtype complex128"),
        (np.ones(7, dtype=bool), "real numbers.*dtype bool"),
        ([[0.0], [0.0, 1.0]], "numeric array of shape"),
        (np.array([0, 0, np.nan, 0, 0, 0, 0]), "finite"),
        (np.array([0, 0, 0, 0, 0, 0, -np.inf], dtype=np.float32), "finite"),
    ],
)
def test_bad_actions_raise_value_error(paper_env, action, message):
    paper_env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        paper_env.step(action)
    assert paper_env.step_index == 0  # nothing was applied


def test_step_before_reset_raises(paper_env):
    with pytest.raises(ResetNeeded):
        paper_env.step(np.zeros(7))


def test_divergence_terminates_with_a_finite_observation():
    env = MyBotArmEnv(action_scale=1e12)  # far beyond any sensible bound
    obs, _ = env.reset(seed=0)
    for _ in range(10):
        previous = obs
        obs, reward, terminated, truncated, info = env.step(np.ones(7))
        assert np.all(np.isfinite(obs)) and math.isfinite(reward)
        if terminated:
            break
    assert terminated and not truncated and info["diverged"]
    np.testing.assert_array_equal(obs, previous)  # the last finite observation
    assert not np.linalg.norm(env.state[7:14]) < DIVERGENCE_JOINT_SPEED  # no silent auto-reset
    with pytest.raises(ResetNeeded):
        env.step(np.zeros(7))
    obs, _ = env.reset(seed=0)
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(env.state))


@pytest.mark.parametrize("env_class", ENV_CLASSES)
def test_reset_is_deterministic_under_seed(env_class):
    env = env_class(reset_noise_scale=0.1)
    actions = np.random.default_rng(0).uniform(-1, 1, (20, 7))
    first = run_episode(env, actions, seed=11)
    again = run_episode(env, actions, seed=11)
    other = run_episode(env, actions, seed=12)
    np.testing.assert_array_equal(first[0], again[0])
    np.testing.assert_array_equal(first[1], again[1])
    assert not np.array_equal(first[0][0], other[0][0])
    obs_a, _ = env.reset(seed=5)
    obs_b, _ = env.reset()  # the generator goes on: a new draw
    assert not np.array_equal(obs_a, obs_b)


def test_reset_noise_moves_q_and_qdot_only(paper_env, paper_reference):
    env = MyBotArmEnv(reset_noise_scale=0.2)
    x0 = paper_reference.states[0]
    for seed in range(5):
        env.reset(seed=seed)
        state = env.state
        assert np.all(np.abs(state[:14] - x0[:14]) <= 0.2)
        assert np.all((JOINT_RANGES[:, 0] <= state[:7]) & (state[:7] <= JOINT_RANGES[:, 1]))
        assert state[3] <= 0  # ELY never bends backward
        np.testing.assert_array_equal(state[14:], x0[14:])
        np.testing.assert_array_equal(env.reference.states, paper_reference.states)
    with pytest.raises(ValueError, match="takes no options"):
        paper_env.reset(options={"target_pose": np.zeros(6)})


def test_reach_env_draws_reachable_tasks():
    env = gym.make(REACH_ENV_ID)
    unwrapped = env.unwrapped
    targets = []
    for seed in range(6):
        obs, _ = env.reset(seed=seed)
        task, reference = unwrapped.task, unwrapped.reference
        for ik in (reference.start_ik, reference.target_ik):
            assert ik.residual < task.ik_tolerance
        assert np.all(reference.states[:, 3] <= 0)
        assert np.abs(reference.poses[:, 4]).max() < 1.3  # away from the Euler singularity
        np.testing.assert_allclose(reference.poses[0], task.start_pose, atol=1e-5)
        np.testing.assert_array_equal(obs[OBSERVATION_LAYOUT["start_pose"]], task.start_pose)
        np.testing.assert_array_equal(obs[OBSERVATION_LAYOUT["target_pose"]], task.target_pose)
        np.testing.assert_array_equal(obs[:21], reference.states[0])
        assert_same_task(
            task, replace(Task.paper(), start_pose=task.start_pose, target_pose=task.target_pose)
        )
        assert unwrapped.cost.reference_poses is reference.poses
        targets.append(task.target_pose)
    assert len({tuple(target) for target in targets}) == 6
    env.close()


def test_reach_env_reset_options(paper_reference):
    env = MyBotArmReachEnv()
    paper = Task.paper()
    env.reset(seed=0, options={"start_pose": paper.start_pose, "target_pose": paper.target_pose})
    np.testing.assert_array_equal(env.reference.states, paper_reference.states)
    env.reset(seed=0, options={"target_pose": paper.target_pose.tolist()})
    np.testing.assert_array_equal(env.task.target_pose, paper.target_pose)
    assert not np.array_equal(env.task.start_pose, paper.start_pose)
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"goal": paper.target_pose})
    with pytest.raises(ValueError, match="target_pose must be 6 finite numbers"):
        env.reset(options={"target_pose": [0.3, 0.1, 0.0]})
    with pytest.raises(ValueError, match="start_pose must be 6 finite numbers"):
        env.reset(options={"start_pose": [0, 0.1, np.nan, 0, 0, 0]})
    quick = MyBotArmReachEnv(task=replace(paper, ik_max_iterations=50))
    with pytest.raises(ValueError, match="inverse kinematics did not reach"):
        quick.reset(options={"target_pose": [2.0, 0, 0, 0, 0, 0]})  # out of reach


@pytest.mark.parametrize("env_class", ENV_CLASSES)
def test_gymnasium_check_env(env_class):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env_class(render_mode="rgb_array"))  # checks this render mode too
        spec_env = gym.make(ENV_IDS[env_class])
        check_env(spec_env.unwrapped, skip_render_check=True)  # "human" needs a display
    unexpected = [
        str(w.message)
        for w in caught
        if not any(k in str(w.message) for k in KNOWN_CHECK_ENV_WARNINGS)
    ]
    assert unexpected == []


@pytest.mark.parametrize("env_class", ENV_CLASSES)
def test_stable_baselines3_check_env(env_class):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_checker.check_env(env_class(), warn=True)
    assert [str(w.message) for w in caught] == []


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec(mode):
    envs = gym.make_vec(f"mybot_env:{REACH_ENV_ID}", num_envs=2, vectorization_mode=mode)
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (2, OBSERVATION_DIM)
    assert not np.array_equal(obs[0], obs[1])  # two different tasks
    for _ in range(3):
        obs, rewards, terminated, truncated, infos = envs.step(np.zeros((2, 7), np.float32))
    assert np.all(np.isfinite(obs)) and rewards.shape == (2,) and not terminated.any()
    assert infos["position_error"].shape == (2,)
    envs.close()


def test_stable_baselines3_subproc_vec_env():
    subproc = pytest.importorskip("stable_baselines3.common.vec_env")
    envs = subproc.SubprocVecEnv([lambda: gym.make(f"mybot_env:{PAPER_ENV_ID}")] * 2)
    obs = envs.reset()
    for _ in range(3):
        obs, rewards, dones, infos = envs.step(np.zeros((2, 7), np.float32))
    assert obs.shape == (2, OBSERVATION_DIM) and np.all(np.isfinite(obs)) and not dones.any()
    assert infos[0]["diverged"] is False
    envs.close()


@pytest.mark.parametrize("env_id", [PAPER_ENV_ID, REACH_ENV_ID])
def test_pickle_and_deepcopy_resume_the_episode(env_id):
    env = gym.make(env_id, reset_noise_scale=0.05)
    env.reset(seed=2)
    actions = np.random.default_rng(1).uniform(-1, 1, (10, 7))
    for action in actions[:5]:
        env.step(action)
    clones = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    for clone in clones:
        assert clone.unwrapped.step_index == 5
        np.testing.assert_array_equal(clone.unwrapped.state, env.unwrapped.state)
        np.testing.assert_array_equal(
            clone.unwrapped.task.target_pose, env.unwrapped.task.target_pose
        )
    outcomes = [[e.step(a)[:2] for a in actions[5:]] for e in [env, *clones]]
    for outcome in outcomes[1:]:
        for (obs, reward), (obs_ref, reward_ref) in zip(outcome, outcomes[0], strict=True):
            np.testing.assert_array_equal(obs, obs_ref)
            assert reward == reward_ref
    first_reset = [e.reset()[0] for e in [env, *clones]]  # the generators were copied too
    np.testing.assert_array_equal(first_reset[1], first_reset[0])


def test_rgb_array_render_headless():
    env = MyBotArmEnv(render_mode="rgb_array", width=160, height=120)
    env.reset(seed=0)
    try:
        first = env.render()
    except Exception as error:  # no EGL/OSMesa on this machine
        env.close()
        pytest.skip(
            f"no offscreen OpenGL backend (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {error}"
        )
    for action in env.action_from_torque_rate(env.reference.actions[:150]):
        env.step(action)
    moved = env.render()
    env.close()
    assert first.shape == moved.shape == (120, 160, 3) and first.dtype == np.uint8
    assert first.min() < first.max()
    assert np.mean(first != moved) > 0.01  # the arm moved in the picture


def test_human_render_without_display_raises_instead_of_aborting():
    script = (
        "import gymnasium as gym, mybot_env\n"
        "try:\n"
        "    gym.make('MyBotArm-v0', render_mode='human')\n"
        "except RuntimeError as error:\n"
        "    print('RuntimeError:', error)\n"
    )
    for display in (None, ":99"):  # unset, and set to a display nobody serves
        environment = {
            k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")
        }
        if display is not None:
            environment["DISPLAY"] = display
        result = subprocess.run(
            [sys.executable, "-c", script],
            capture_output=True,
            text=True,
            env=environment,
            timeout=120,
        )
        assert result.returncode == 0, result.stderr
        assert result.stdout.startswith('RuntimeError: render_mode="human"')
