"""Real-time MPC of the DDP expert on MyBotArm-v0: re-plan wall times and closed-loop cost J.

For each scenario (reset noise 0.01 and 0.05 via the env kwarg ``reset_noise_scale``, and a
mid-motion push: reset noise 0.01 plus, right after the step that reaches step
``--push-step`` (default 100), ``--push`` rad/s (default 0.5) added to the joint velocities of
SHY and ELY in the env's ``data.qvel``), it runs ``--seeds`` episodes (the same reset seeds
for every mode) of

- ``closed_loop``: the nominal DDP plan with its feedback gains;
- ``mpc full``: MPC re-planning every step over the whole remaining horizon i..N;
- ``mpc H=... stage`` and ``mpc H=... value``: MPC re-planning every step over the window
  i..min(i + H, N) for each H of ``--horizons`` (:class:`agents.expert.DDPExpert`,
  ``mpc_horizon``), the window ending with eq. 7's terminal form alone (``stage``, myopic) or
  with the nominal plan's cost-to-go beyond it as well (``value``, the default;
  ``window_terminal``), for each of ``--window-terminals``,

all MPC with one warm-started iteration per re-plan (``replan_every=1``, ``mpc_iterations=1``)
and the analytic RK4 Jacobians (:class:`mybot.planning.analytic_derivatives.AnalyticRK4Provider`)
with ``--on-limit`` (default ``finite_differences``, the expert's own default: the reset noise
starts ELY, whose upper limit the paper's x_0 touches, past it, so the first few steps of the
early re-plans have MuJoCo's limit constraint active, and those steps take MuJoCo's finite
differences; ``ignore`` keeps the unconstrained arm's Jacobian there, which the line search on
the true dynamics tolerates). It prints the mean and standard
deviation of J (eq. 7: minus the return) per scenario and mode, then, per MPC mode over all its
episodes, the distribution of re-plan wall times: the time of each ``predict`` call of steps
1..N-1 (problem set-up, closed-loop warm-start rollout and the solve: everything the controller
does within one control period Ts = 10 ms; step 0 is left out, since it also solves the nominal
plan once per reference, which a controller does before the motion starts), with median, p90,
p99, max and the fraction over Ts; and the solver's share alone (``SolveRecord.seconds``) for
comparison.

The push acts on the state from which step ``--push-step`` is taken: the benchmark adds the
impulse to ``env.unwrapped.data.qvel`` and to the observation's qvel entries (what the expert
reads). The env's cached pose-velocity error of that one step is the pre-push one, so
l_{push-step}'s velocity term is evaluated before the push; that affects every mode alike.

Run it on one core, single-threaded, from the repository root:
``NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 taskset -c 0
python benchmarks/bench_mpc.py [--seeds 5] [--horizons 30 50 80] [--window-terminals stage
value] [--on-limit finite_differences|ignore]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

import mybot_env  # noqa: F401  (registers the ids)
from mybot.agents.expert import DDPExpert
from mybot.agents.expert_mpc import WINDOW_TERMINALS
from mybot.planning.analytic_derivatives import AnalyticRK4Provider
from mybot_env.envs.mybot_arm import OBSERVATION_LAYOUT

ENV_ID = "mybot_env:MyBotArm-v0"
CONTROL_PERIOD = 0.01
"""Ts of the paper task (s): the budget of one re-plan."""
PUSHED_JOINTS = ("SHY", "ELY")


@dataclass
class Timings:
    """Per-step controller wall times (s) and solver-only times of one MPC mode."""

    steps: list[float] = field(default_factory=list)
    solves: list[float] = field(default_factory=list)


def episode(
    env: gym.Env, expert: DDPExpert, seed: int, push: float, push_step: int, timings: list[float]
) -> float:
    """J of one episode; appends the wall time of each ``predict`` of steps 1.. to ``timings``."""
    unwrapped = env.unwrapped
    dofs = [int(unwrapped.model.joint(name).dofadr[0]) for name in PUSHED_JOINTS]
    qvel = np.arange(OBSERVATION_LAYOUT["qvel"].start, OBSERVATION_LAYOUT["qvel"].stop)
    observation, _ = env.reset(seed=seed)
    cost, step = 0.0, 0
    while True:
        if push and step == push_step:
            unwrapped.data.qvel[dofs] += push
            observation[qvel[dofs]] += push
        begin = time.perf_counter()
        action, _ = expert.predict(observation, episode_start=np.array([step == 0]))
        if step > 0:
            timings.append(time.perf_counter() - begin)
        observation, reward, terminated, truncated, _ = env.step(action)
        cost, step = cost - reward, step + 1
        if terminated or truncated:
            return cost


def percentiles(values: list[float]) -> str:
    """Median, p90, p99 and max in ms, and the fraction over the control period."""
    data = np.asarray(values)
    p50, p90, p99 = np.percentile(data, [50, 90, 99]) * 1e3
    over = np.mean(data > CONTROL_PERIOD)
    return f"{p50:7.2f} {p90:7.2f} {p99:7.2f} {data.max() * 1e3:7.2f} {over:8.2%}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5, help="episodes per scenario and mode")
    parser.add_argument("--horizons", type=int, nargs="+", default=[30, 50, 80], help="MPC windows")
    parser.add_argument(
        "--window-terminals",
        nargs="+",
        choices=WINDOW_TERMINALS,
        default=["stage", "value"],
        help="terminal costs of the MPC windows",
    )
    parser.add_argument(
        "--on-limit",
        choices=["finite_differences", "ignore"],
        default="finite_differences",
        help="AnalyticRK4Provider's treatment of the joint-limit steps",
    )
    parser.add_argument("--push", type=float, default=0.5, help="joint-velocity push (rad/s)")
    parser.add_argument("--push-step", type=int, default=100, help="step of the push")
    args = parser.parse_args()

    scenarios = {"noise 0.01": (0.01, 0.0), "noise 0.05": (0.05, 0.0), "push": (0.01, args.push)}
    modes: dict[str, tuple[str, int | None, str]] = {
        "closed_loop": ("closed_loop", None, "value"),
        "mpc full": ("mpc", None, "value"),
    }
    modes |= {
        f"mpc H={horizon} {terminal}": ("mpc", horizon, terminal)
        for horizon in args.horizons
        for terminal in args.window_terminals
    }
    timings = {label: Timings() for label, (mode, *_) in modes.items() if mode == "mpc"}
    print(f"{'scenario':<11} {'mode':<16} {'seeds':>5} {'mean J':>12} {'std J':>10}")
    for scenario, (noise, push) in scenarios.items():
        env = gym.make(ENV_ID, reset_noise_scale=noise)
        provider = AnalyticRK4Provider(env.unwrapped.model, on_limit=args.on_limit)
        for label, (mode, horizon, terminal) in modes.items():
            expert = DDPExpert(
                env,
                mode=mode,
                replan_every=1,
                mpc_iterations=1,
                mpc_horizon=horizon,
                window_terminal=terminal,
                provider=provider,
            )
            steps: list[float] = []
            costs = [
                episode(env, expert, seed, push, args.push_step, steps)
                for seed in range(args.seeds)
            ]
            expert.close()
            if label in timings:
                timings[label].steps += steps
                timings[label].solves += [r.seconds for r in expert.solves if r.step > 0]
            std = statistics.stdev(costs) if len(costs) > 1 else 0.0
            print(
                f"{scenario:<11} {label:<16} {len(costs):>5} {statistics.mean(costs):>12.6g} "
                f"{std:>10.3g}"
            )
        provider.close()
        env.close()
    print(
        f"\nMPC re-plan wall times, steps 1..N-1 of all episodes (replan_every=1, 1 iteration, "
        f"AnalyticRK4Provider, on_limit={args.on_limit}); budget Ts = {CONTROL_PERIOD * 1e3:g} ms"
    )
    print(f"{'mode':<16} {'part':<8} {'count':>6} {'median':>7} {'p90':>7} {'p99':>7} ", end="")
    print(f"{'max':>7} {'> Ts':>8}")
    for label, record in timings.items():
        for part, values in (("predict", record.steps), ("solve", record.solves)):
            print(f"{label:<16} {part:<8} {len(values):>6} {percentiles(values)}")


if __name__ == "__main__":
    main()
