"""Throughput of ``env.step``, bare and through ``gym.make``, against the raw MuJoCo step.

Run: ``python benchmarks/bench_env_step.py [--env-id MyBotArm-v0] [--reference-residual]
[--episodes 10] [--repeats 7]``.

Each repeat times, on the same model, whole episodes of N steps of the candidates below, in
turn episode by episode (so that a burst of load on the machine hits all of them alike):

- ``mujoco.mj_step`` alone (frame skip 1, as the env; the torque rate in ``ctrl``, MuJoCo's RK4
  integrating ``act``);
- :func:`mybot_env.dynamics.step` (the env's dynamics, eqs. 15-16, from Python);
- ``env.step`` of the env the id's entry point builds (bare: the arm env, or with
  ``--reference-residual`` its ``ReferenceResidual`` wrapper);
- the same through ``gym.make`` (Gymnasium's TimeLimit, OrderEnforcing and PassiveEnvChecker
  around it);
- beside them, Gymnasium's own ``Reacher-v5`` (a 2-link MuJoCo arm, frame skip 2): its raw
  ``mujoco.mj_step(model, data, nstep=2)`` with the action in ``ctrl``, its bare ``env.step``
  and the same through ``gym.make``, on uniform actions in its box, in episodes of its own 50
  steps (resets outside the timed blocks), so that both envs' ratios to their raw step print
  side by side.

Every episode starts from ``reset(seed=...)`` with the same seed, so that a reach env replays
the same task; resets are outside the timed blocks. The reported figure is the median over
repeats of the time per step, and its ratio to the raw ``mj_step``'s. Two action regimes:
uniform in the action box (what a fresh policy sends; the arm hits its joint limits, so MuJoCo's
constraint solver works harder) and the reference's own torque rates u* (the tracking regime of
a trained policy or the DDP expert; a zero residual with ``--reference-residual``).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit

import mybot_env  # noqa: F401  (registers the ids)
from mybot_env.dynamics import set_state, step
from mybot_env.envs import MyBotArmEnv

TARGET_RATIO = 1.5
"""The most ``env.step`` may cost, in raw ``mj_step``s of the same model."""

RAW = "raw mujoco.mj_step"
BARE = "env.step (bare)"
MADE = "env.step (gym.make)"
REACHER = "Reacher-v5"
REACHER_RAW = f"{REACHER} raw mj_step x2"
REACHER_BARE = f"{REACHER} {BARE}"
REACHER_MADE = f"{REACHER} {MADE}"


def time_episode(
    reset: Callable[[], None], step_once: Callable[[np.ndarray], None], episode: np.ndarray
) -> float:
    """Seconds of one episode (the rows of ``episode`` its actions), the reset excluded."""
    reset()
    start = time.perf_counter()
    for action in episode:
        step_once(action)
    return time.perf_counter() - start


def time_episodes(
    reset: Callable[[], None],
    step_once: Callable[[np.ndarray], None],
    actions: np.ndarray,
    length: int,
) -> float:
    """Seconds of the rows of ``actions`` played as episodes of ``length`` steps, each reset
    excluded."""
    return sum(
        time_episode(reset, step_once, actions[start : start + length])
        for start in range(0, len(actions), length)
    )


def bare_env(made: gym.Env) -> gym.Env:
    """The env the id's entry point built: ``made`` without ``gym.make``'s own wrappers."""
    while isinstance(made, TimeLimit | OrderEnforcing | PassiveEnvChecker):
        made = made.env
    return made


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-id", default="MyBotArm-v0", help="registered id to time")
    parser.add_argument(
        "--reference-residual", action="store_true", help="make it with reference_residual=True"
    )
    parser.add_argument("--episodes", type=int, default=10, help="episodes per repeat")
    parser.add_argument("--repeats", type=int, default=7, help="interleaved repeats")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    kwargs = {"reference_residual": True} if args.reference_residual else {}
    made = gym.make(args.env_id, **kwargs)
    arm: MyBotArmEnv = made.unwrapped
    made.reset(seed=args.seed)
    horizon = arm.task.horizon
    rng = np.random.default_rng(args.seed)
    shape = (args.episodes, horizon, made.action_space.shape[0])
    uniform = rng.uniform(-1, 1, shape).astype(np.float32)
    reference = arm.reference.actions
    if args.reference_residual:  # the arm's torque rates u* + scale * residual
        regimes = {
            "uniform actions": (uniform, reference + bare_env(made).residual_scale * uniform),
            "reference actions": (np.zeros(shape, np.float32), np.broadcast_to(reference, shape)),
        }
    else:
        regimes = {
            "uniform actions": (uniform, uniform * arm.action_scale),
            "reference actions": (
                np.broadcast_to(arm.action_from_torque_rate(reference), shape),
                np.broadcast_to(reference, shape),
            ),
        }
    print(
        f"{args.env_id}{' (reference_residual=True)' * args.reference_residual}: "
        f"{args.repeats} repeats x {args.episodes * horizon} steps (N = {horizon}, "
        f"Ts = {arm.model.opt.timestep} s), median time per step"
    )
    for regime, (actions, torque_rates) in regimes.items():
        medians = benchmark(made, args.seed, actions, torque_rates, args.repeats)
        print(regime)
        for name, seconds in medians.items():
            raw = medians[REACHER_RAW if name.startswith(REACHER) else RAW]
            print(
                f"  {name:32s} {seconds * 1e6:8.2f} us   {1 / seconds:10,.0f} steps/s   "
                f"{seconds / raw:5.2f} x raw"
            )
        print(
            f"  ratio to raw mj_step: {medians[BARE] / medians[RAW]:.2f} bare, "
            f"{medians[MADE] / medians[RAW]:.2f} via gym.make (target: at most {TARGET_RATIO}); "
            f"{REACHER}: {medians[REACHER_BARE] / medians[REACHER_RAW]:.2f} bare, "
            f"{medians[REACHER_MADE] / medians[REACHER_RAW]:.2f} via gym.make"
        )


def benchmark(
    made: gym.Env, seed: int, actions: np.ndarray, torque_rates: np.ndarray, repeats: int
) -> dict[str, float]:
    """Median seconds per step of each candidate, interleaved over ``repeats``; the envs take
    ``actions``, the raw steps the ``torque_rates`` (N, 7) per episode that they apply;
    Reacher-v5's candidates as many uniform actions, in episodes of its length."""
    bare, arm = bare_env(made), made.unwrapped
    model = arm.model
    raw = mujoco.MjData(model)

    def raw_reset() -> None:
        mujoco.mj_resetData(model, raw)
        set_state(raw, arm.reference.initial_state)

    def raw_step(torque_rate: np.ndarray) -> None:
        raw.ctrl[:] = torque_rate
        mujoco.mj_step(model, raw)

    reacher_made = gym.make(REACHER)
    reacher_bare, reacher = bare_env(reacher_made), reacher_made.unwrapped
    reacher_raw, frame_skip = mujoco.MjData(reacher.model), reacher.frame_skip
    reacher_made.reset(seed=seed)
    reacher_length = reacher_made.spec.max_episode_steps

    def reacher_raw_step(action: np.ndarray) -> None:
        reacher_raw.ctrl[:] = action
        mujoco.mj_step(reacher.model, reacher_raw, nstep=frame_skip)

    space = reacher_made.action_space
    reacher_actions = np.random.default_rng(seed).uniform(
        space.low, space.high, (*actions.shape[:2], space.shape[0])
    )
    reacher_actions = reacher_actions.astype(space.dtype)
    whole = actions.shape[1]
    candidates = {
        RAW: (raw_reset, raw_step, torque_rates, whole),
        "mybot_env.dynamics.step": (raw_reset, lambda u: step(model, raw, u), torque_rates, whole),
        BARE: (lambda: bare.reset(seed=seed), bare.step, actions, whole),
        MADE: (lambda: made.reset(seed=seed), made.step, actions, whole),
        REACHER_RAW: (
            lambda: mujoco.mj_resetData(reacher.model, reacher_raw),
            reacher_raw_step,
            reacher_actions,
            reacher_length,
        ),
        REACHER_BARE: (
            lambda: reacher_bare.reset(seed=seed),
            reacher_bare.step,
            reacher_actions,
            reacher_length,
        ),
        REACHER_MADE: (
            lambda: reacher_made.reset(seed=seed),
            reacher_made.step,
            reacher_actions,
            reacher_length,
        ),
    }
    samples: dict[str, list[float]] = {name: [] for name in candidates}
    for _ in range(repeats):
        elapsed = dict.fromkeys(candidates, 0.0)
        for episode in range(len(actions)):
            for name, (reset, step_once, inputs, length) in candidates.items():
                elapsed[name] += time_episodes(reset, step_once, inputs[episode], length)
        for name, seconds in elapsed.items():
            samples[name].append(seconds / actions[:, :, 0].size)
    return {name: statistics.median(values) for name, values in samples.items()}


if __name__ == "__main__":
    main()
