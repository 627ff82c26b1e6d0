"""Timing of the MyBot DDP expert on the paper task (N = 200, Ts = 0.01 s).

Prints the time of one batched finite-difference Jacobian set (eq. 13), then, for the default
iLQR, full DDP with the default options and the paper preset (DDP, 10 iterations at eps =
0.7), the time per iteration split into derivatives (dynamics Jacobians, dynamics Hessians,
cost derivatives), backward pass and forward pass, the total solve time and the cost
reduction from the reference (eq. 9 start).

Run from the repository root: ``python benchmarks/bench_ddp.py [--threads 2]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

from mybot.optimizers.ddp import DDPOptions, solve
from mybot.planning.derivatives import FiniteDifferenceProvider
from mybot.planning.presets import preset_options
from mybot.planning.problem import MyBotProblem
from mybot_env.model import load_model
from mybot_env.reference import compute_reference
from mybot_env.task import Task


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2, help="rollout threads (default 2)")
    parser.add_argument("--repeat", type=int, default=10, help="Jacobian timing repeats")
    args = parser.parse_args()

    task = Task.paper()
    model = load_model(timestep=task.timestep)
    reference = compute_reference(model, task)
    provider = FiniteDifferenceProvider(model, threads=args.threads)
    X, U = reference.states, reference.actions
    times = []
    for _ in range(args.repeat):
        start = time.perf_counter()
        provider.jacobians(X, U)
        times.append(time.perf_counter() - start)
    start = time.perf_counter()
    provider.second_order(X, U)
    second_order = time.perf_counter() - start
    print(f"N = {task.horizon}, {args.threads} rollout threads")
    median, fastest = 1e3 * statistics.median(times), 1e3 * min(times)
    print(
        f"FD Jacobians (central, 42 N one-step rollouts): median {median:.1f} ms, "
        f"min {fastest:.1f} ms over {args.repeat}"
    )
    print(f"FD second order (463 N one-step rollouts): {1e3 * second_order:.0f} ms\n")

    configurations = {
        "default iLQR": DDPOptions(),
        "default DDP": DDPOptions(method="ddp"),
        "paper preset (DDP, 10 x eps 0.7)": preset_options("paper"),
    }
    header = (
        f"{'solver':34} {'iter':>4} {'deriv':>7} {'jac':>7} {'hess':>7} {'cost':>7}"
        f" {'back':>7} {'fwd':>7} {'total s':>8} {'J ref':>10} {'J final':>10}"
        f" {'reduction':>9}  status"
    )
    print(
        "ms per iteration: deriv (solver's derivative phase), back, fwd; split of one "
        "derivative evaluation: jac (FD F_x, F_u), hess (FD F_xx), cost (l_x ... l_ux)"
    )
    print(header)
    for name, options in configurations.items():
        problem = MyBotProblem(model, reference, provider=provider)
        result = solve(problem, problem.initial_state, problem.initial_controls(), options)
        evaluations = problem.derivative_times
        iterations = result.iterations
        reduction = 1 - result.cost / result.cost_history[0]
        print(
            f"{name:34} {iterations:4d}"
            f" {1e3 * result.timings['derivatives'] / iterations:7.1f}"
            f" {1e3 * statistics.mean(e.jacobians for e in evaluations):7.1f}"
            f" {1e3 * statistics.mean(e.second_order for e in evaluations):7.1f}"
            f" {1e3 * statistics.mean(e.cost for e in evaluations):7.1f}"
            f" {1e3 * result.timings['backward'] / iterations:7.1f}"
            f" {1e3 * result.timings['forward'] / iterations:7.1f}"
            f" {result.timings['total']:8.2f} {result.cost_history[0]:10.4e} {result.cost:10.4e}"
            f" {100 * reduction:8.2f}%  {result.status}"
        )
    provider.close()


if __name__ == "__main__":
    main()
