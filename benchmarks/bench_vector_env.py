"""Throughput of vectorized envs, and MuJoCo's batched ``mujoco.rollout`` replaying a DDP plan.

Run: ``python benchmarks/bench_vector_env.py [--envs 1 2 8] [--steps 1600] [--repeats 3]
[--rollouts 64] [--skip-vector] [--skip-rollout]``.

Vector envs: ``MyBotArm-v0``, ``MyBotArmReach-v1`` with ``reference_residual=True`` and
Gymnasium's ``Reacher-v5``, each as ``--envs`` copies (``gym.make`` of the id) in Gymnasium's
``SyncVectorEnv`` and ``AsyncVectorEnv`` and SB3's ``DummyVecEnv`` and ``SubprocVecEnv`` (both
subprocess kinds forked). Each repeat times at least ``--steps`` env steps of uniform actions,
in blocks of one episode's length - 1 vector steps, each after an untimed reset of all copies
(so that no copy resets inside a timed block: a reach env's reset plans a new reference, which
the table's last line times on its own), then as many steps of one ``gym.make`` env in this
process, in blocks as long: the figure is env steps per second (median over repeats) and its
ratio to that single env's, measured alternately on the same machine.

Open-loop replay: the default plan of the paper task (``mybot.planning.plan``), replayed for
``--rollouts`` envs whose starts are ``reset(seed=k)`` states of ``MyBotArm-v0`` with
``reset_noise_scale`` 0.01, by

- the env loop (the bare env's ``env.step`` of the plan's actions, resets untimed);
- :func:`mybot_env.dynamics.rollout` once per start (the env's dynamics in one compiled loop);
- ``mujoco.rollout`` on a copy of the model whose actuators are plain motors (no activation),
  given the held torques tau_i = tau_0 + sum_k<i u_k Ts as controls: the env's eqs. (15)-(16)
  exactly, on 1 thread and on 2;
- ``mujoco.rollout`` on the env's own model with ctrl = u_i: MuJoCo's integrator actuators then
  ramp the torque inside each RK4 step, which is not the env's dynamics.

Each prints steps per second, its ratio to the env loop's, and the largest difference of its
states from the env's. Repeats interleave the candidates.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time
from collections.abc import Callable

import gymnasium as gym
import mujoco
import mujoco.rollout
import numpy as np
from gymnasium.vector import AsyncVectorEnv, SyncVectorEnv
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import mybot_env  # noqa: F401  (registers the ids)
from mybot.planning.plan import plan
from mybot_env.dynamics import rollout
from mybot_env.model import model_path

ENVS = {
    "MyBotArm-v0": {},
    "MyBotArmReach-v1 (residual)": {"reference_residual": True},
    "Reacher-v5": {},
}
"""Label: gym.make keywords; the id is the label's first word."""

VECTOR_KINDS = ("SyncVectorEnv", "AsyncVectorEnv", "DummyVecEnv", "SubprocVecEnv")

RESET_NOISE = 0.01
"""reset_noise_scale of the replay's starts."""


def make_vector(kind: str, env_id: str, kwargs: dict, n: int):
    """``n`` copies of ``gym.make(env_id, **kwargs)`` in the vector env ``kind``."""
    functions = [functools.partial(gym.make, env_id, **kwargs) for _ in range(n)]
    if kind == "SyncVectorEnv":
        return SyncVectorEnv(functions)
    if kind == "AsyncVectorEnv":
        return AsyncVectorEnv(functions, context="fork")
    if kind == "DummyVecEnv":
        return DummyVecEnv(functions)
    if kind == "SubprocVecEnv":
        return SubprocVecEnv(functions, start_method="fork")
    raise ValueError(f"unknown vector env kind {kind!r}; expected one of {VECTOR_KINDS}")


def reset_vector(vector, seed: int) -> None:
    """Reset every copy of ``vector`` (a Gymnasium or an SB3 vector env) from ``seed``."""
    if isinstance(vector, SyncVectorEnv | AsyncVectorEnv):
        vector.reset(seed=seed)
    else:
        vector.seed(seed)
        vector.reset()


def time_vector(vector, seed: int, blocks: np.ndarray) -> float:
    """Seconds of ``vector.step`` over the actions of ``blocks`` (blocks, steps, n, dim), each
    block after an untimed reset (so that no copy's episode ends inside a block)."""
    seconds = 0.0
    for b, block in enumerate(blocks):
        reset_vector(vector, seed + b)
        start = time.perf_counter()
        for action in block:
            vector.step(action)
        seconds += time.perf_counter() - start
    return seconds


def time_single(env: gym.Env, seed: int, blocks: np.ndarray) -> float:
    """Seconds of ``env.step`` over the actions of ``blocks`` (blocks, steps, dim), each block
    after an untimed reset."""
    seconds = 0.0
    for b, block in enumerate(blocks):
        env.reset(seed=seed + b)
        start = time.perf_counter()
        for action in block:
            env.step(action)
        seconds += time.perf_counter() - start
    return seconds


def vector_table(counts: list[int], steps: int, repeats: int, seed: int) -> None:
    """Print env steps per second of every env, count and vector kind, and the ratio to one
    env in this process, measured alternately; and each env's reset."""
    print(
        f"vector envs: at least {steps} env steps per repeat in blocks of an episode's length - 1 "
        f"after an untimed reset, median of {repeats} repeats, uniform actions; x single: over "
        "one gym.make env.step in this process, alternately"
    )
    print(f"  {'env':28s} {'vector env':15s} {'n':>2s} {'steps/s':>10s} {'x single':>8s}")
    rng = np.random.default_rng(seed)
    resets = {}
    for label, kwargs in ENVS.items():
        env_id = label.split()[0]
        single = gym.make(env_id, **kwargs)
        single.reset(seed=seed)
        start = time.perf_counter()
        for k in range(3):
            single.reset(seed=seed + k)
        resets[label] = (time.perf_counter() - start) / 3
        space, length = single.action_space, single.spec.max_episode_steps - 1
        for kind in VECTOR_KINDS:
            for n in counts:
                vector = make_vector(kind, env_id, kwargs, n)
                shape = (-(-steps // (n * length)), length, n, space.shape[0])
                blocks = rng.uniform(space.low, space.high, shape).astype(space.dtype)
                singles = blocks.transpose(0, 2, 1, 3).reshape(-1, length, space.shape[0])
                time_vector(vector, seed, blocks[:1, : max(length // 10, 1)])  # warm up
                rates, single_rates = [], []
                for _ in range(repeats):
                    rates.append(blocks[..., 0].size / time_vector(vector, seed, blocks))
                    single_rates.append(singles[..., 0].size / time_single(single, seed, singles))
                vector.close()
                rate, single_rate = statistics.median(rates), statistics.median(single_rates)
                print(f"  {label:28s} {kind:15s} {n:2d} {rate:10,.0f} {rate / single_rate:8.2f}")
        single.close()
    print(
        "  reset of one env (untimed above): "
        + ", ".join(f"{label} {seconds * 1e3:.2f} ms" for label, seconds in resets.items())
    )


def motor_model(timestep: float) -> mujoco.MjModel:
    """The arm with plain motor actuators (ctrl is the torque, no activation): stepping it
    with ctrl = tau_i is the env's step with tau_i held (eq. 15)."""
    spec = mujoco.MjSpec.from_file(str(model_path()))
    for actuator in spec.actuators:
        actuator.dyntype = mujoco.mjtDyn.mjDYN_NONE
    model = spec.compile()
    model.opt.timestep = timestep
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
    return model


def physics_states(model: mujoco.MjModel, states: np.ndarray) -> np.ndarray:
    """MuJoCo's full physics states [time, qpos, qvel, act] of the env's states x = [q, qdot,
    tau] (..., 21), at time 0; act left out for a model without activations."""
    nq, na = model.nq, model.na
    columns = [np.zeros((*states.shape[:-1], 1)), states[..., : 2 * nq]]
    if na:
        columns.append(states[..., 2 * nq : 2 * nq + na])
    full = np.concatenate(columns, axis=-1)
    assert full.shape[-1] == mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    return full


def rollout_table(rollouts: int, repeats: int) -> None:
    """Print the open-loop replay of the paper task's plan for ``rollouts`` starts."""
    env = gym.make("MyBotArm-v0", reset_noise_scale=RESET_NOISE).unwrapped
    result = plan()
    U, actions = result.U, env.action_from_torque_rate(result.U)
    horizon, timestep = len(U), env.model.opt.timestep
    starts = []
    for k in range(rollouts):
        env.reset(seed=k)
        starts.append(env.state)
    starts = np.array(starts)
    torques = np.empty((horizon + 1, U.shape[1]))  # tau_i, the same from every start
    torques[0] = starts[0, 2 * env.model.nq :]
    for i in range(horizon):
        torques[i + 1] = torques[i] + U[i] * timestep
    model, motor = env.model, motor_model(timestep)
    env_states = np.empty((rollouts, horizon + 1, starts.shape[1]))
    for k in range(rollouts):  # the env's states, untimed
        env.reset(seed=k)
        env_states[k, 0] = env.state
        for i, action in enumerate(actions):
            env.step(action)
            env_states[k, i + 1] = env.state

    def env_loop() -> tuple[float, np.ndarray]:
        seconds = 0.0
        for k in range(rollouts):
            env.reset(seed=k)
            start = time.perf_counter()
            for action in actions:
                env.step(action)
            seconds += time.perf_counter() - start
        return seconds, env_states

    def compiled_rollouts() -> tuple[float, np.ndarray]:
        start = time.perf_counter()
        states = np.array([rollout(model, x0, U) for x0 in starts])
        return time.perf_counter() - start, states

    def mujoco_rollout(
        rollout_model: mujoco.MjModel, controls: np.ndarray, threads: int
    ) -> Callable[[], tuple[float, np.ndarray]]:
        data = [mujoco.MjData(rollout_model) for _ in range(threads)]
        initial = physics_states(rollout_model, starts)
        controls = np.ascontiguousarray(np.broadcast_to(controls, (rollouts, *controls.shape)))
        nq = rollout_model.nq

        def run() -> tuple[float, np.ndarray]:
            with mujoco.rollout.Rollout(nthread=threads) as batch:
                start = time.perf_counter()
                physics, _ = batch.rollout(rollout_model, data, initial, controls)
                seconds = time.perf_counter() - start
            states = np.empty((rollouts, horizon + 1, starts.shape[1]))
            states[:, 0] = starts
            states[:, 1:, : 2 * nq] = physics[:, :, 1 : 1 + 2 * nq]
            if rollout_model.na:  # act after each step
                states[:, 1:, 2 * nq :] = physics[:, :, 1 + 2 * nq :]
            else:  # the held torques, tau_{i+1} after step i
                states[:, 1:, 2 * nq :] = torques[1:]
            return seconds, states

        return run

    candidates = {
        "env.step loop (bare)": env_loop,
        "mybot_env.dynamics.rollout": compiled_rollouts,
        "mujoco.rollout, held tau, 1 thread": mujoco_rollout(motor, torques[:-1], 1),
        "mujoco.rollout, held tau, 2 threads": mujoco_rollout(motor, torques[:-1], 2),
        "mujoco.rollout, ctrl = u, 1 thread": mujoco_rollout(model, U, 1),
    }
    samples: dict[str, list[float]] = {name: [] for name in candidates}
    differences = {}
    for _ in range(repeats):
        for name, run in candidates.items():
            seconds, states = run()
            samples[name].append(seconds)
            differences[name] = np.abs(states - env_states).max()
    steps = rollouts * horizon
    medians = {name: statistics.median(values) for name, values in samples.items()}
    env_seconds = medians["env.step loop (bare)"]
    print(
        f"open-loop replay of the paper task's plan (N = {horizon}, J = {result.cost:.6f}) "
        f"from {rollouts} reset(seed=k) starts (reset_noise_scale={RESET_NOISE}), "
        f"median of {repeats} repeats"
    )
    print(f"  {'':38s} {'ms':>8s} {'steps/s':>10s} {'x env loop':>10s} {'max |x - env|':>13s}")
    differences["env.step loop (bare)"] = "-"
    for name, seconds in medians.items():
        difference = differences[name]
        difference = difference if isinstance(difference, str) else f"{difference:.3g}"
        print(
            f"  {name:38s} {seconds * 1e3:8.2f} {steps / seconds:10,.0f} "
            f"{env_seconds / seconds:10.2f} {difference:>13s}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 2, 8], help="copies")
    parser.add_argument("--steps", type=int, default=1600, help="env steps per repeat")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rollouts", type=int, default=64, help="starts replayed at once")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--skip-vector", action="store_true", help="only the replay")
    parser.add_argument("--skip-rollout", action="store_true", help="only the vector envs")
    args = parser.parse_args()
    if not args.skip_vector:
        vector_table(args.envs, args.steps, args.repeats, args.seed)
    if not args.skip_rollout:
        rollout_table(args.rollouts, args.repeats)


if __name__ == "__main__":
    main()
