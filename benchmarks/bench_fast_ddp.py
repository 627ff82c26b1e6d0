"""The default iLQR on the paper task with finite-difference and analytic Jacobians, side by side.

One run solves the paper task (Task.paper(): N = 200, Ts = 0.01 s, eq. 17 weights) with the
robust default iLQR (:class:`optimizers.ddp.DDPOptions`) from the reference's controls (eq. 9),
with :class:`~mybot.planning.derivatives.FiniteDifferenceProvider` (batched MuJoCo rollouts,
eq. 13) and with :class:`~mybot.planning.analytic_derivatives.AnalyticRK4Provider` (compiled
rigid-body derivatives through RK4, on all cores), alternating the two
``--repeats`` times so that both see the same machine load (with a pause before each solve:
the rollout threads of the finite differences keep a core busy for a moment after their work
and would slow the next solve; the pause busy-waits, since a core that sleeps for it runs the
next tens of milliseconds about 40 % slower on this machine, which a controller that plans
continuously never sees). It prints, as medians over the repeats:

- ms per iteration: the solve's wall time over its iterations (initial rollout included; also
  the best solve's, the least disturbed by other load on a shared machine), and its split into
  dynamics Jacobians, cost derivatives (kinematics and l_x ... l_ux), backward pass and forward
  pass (line-search rollouts and their costs), each summed over the solve and divided by the
  iterations;
- the iterations, the solve's wall time, the converged cost J and the status;

then the relative difference of the two converged costs (target <= 1e-6) and the FD / analytic
time ratios.

Run from the repository root:
``python benchmarks/bench_fast_ddp.py [--repeats 5] [--threads 2] [--pause 2]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import dataclass

from mybot.optimizers.ddp import DDPOptions, DDPResult, solve
from mybot.planning.analytic_derivatives import AnalyticRK4Provider
from mybot.planning.derivatives import DynamicsDerivativeProvider, FiniteDifferenceProvider
from mybot.planning.problem import MyBotProblem
from mybot_env.model import load_model
from mybot_env.reference import compute_reference
from mybot_env.task import Task


@dataclass(frozen=True)
class SolveTiming:
    """One solve's result and its milliseconds per iteration, by phase."""

    result: DDPResult
    per_iteration: float
    jacobians: float
    cost_derivatives: float
    backward: float
    forward: float


def timed_solve(problem: MyBotProblem) -> SolveTiming:
    """Solve ``problem`` with the default iLQR from eq. (9) and split its time per iteration."""
    problem.derivative_times.clear()
    result = solve(problem, problem.initial_state, problem.initial_controls(), DDPOptions())
    scale = 1e3 / result.iterations
    return SolveTiming(
        result=result,
        per_iteration=scale * result.timings["total"],
        jacobians=scale * sum(t.jacobians for t in problem.derivative_times),
        cost_derivatives=scale * sum(t.cost for t in problem.derivative_times),
        backward=scale * result.timings["backward"],
        forward=scale * result.timings["forward"],
    )


def busy_wait(seconds: float) -> None:
    """Spin for ``seconds`` on this thread (keeps the core out of its idle states)."""
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def median(runs: list[SolveTiming], field: str) -> float:
    return statistics.median(getattr(run, field) for run in runs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="solves per provider (default 5)")
    parser.add_argument("--threads", type=int, default=2, help="FD rollout threads (default 2)")
    parser.add_argument("--pause", type=float, default=2.0, help="seconds before each solve")
    args = parser.parse_args()

    task = Task.paper()
    model = load_model(timestep=task.timestep)
    reference = compute_reference(model, task)
    fd = FiniteDifferenceProvider(model, threads=args.threads)
    providers: dict[str, DynamicsDerivativeProvider] = {
        "finite differences": fd,
        "analytic (compiled)": AnalyticRK4Provider(model),
    }
    problems = {
        name: MyBotProblem(model, reference, provider=provider)
        for name, provider in providers.items()
    }
    for problem in problems.values():  # warm-up: caches, lazily built objects
        timed_solve(problem)
    runs: dict[str, list[SolveTiming]] = {name: [] for name in problems}
    for _ in range(args.repeats):
        for name, problem in problems.items():
            busy_wait(args.pause)
            runs[name].append(timed_solve(problem))
    fd.close()

    print(
        f"paper task, N = {task.horizon}, default iLQR, {args.repeats} solves per provider "
        f"(medians), FD on {args.threads} threads"
    )
    print(
        f"{'provider':22} {'ms/iter':>8} {'best':>7} {'jac':>7} {'cost':>7} {'back':>7} {'fwd':>7}"
        f" {'iter':>5} {'solve ms':>9} {'J final':>22}  status"
    )
    for name, timings in runs.items():
        result = timings[-1].result
        print(
            f"{name:22} {median(timings, 'per_iteration'):8.2f}"
            f" {min(t.per_iteration for t in timings):7.2f}"
            f" {median(timings, 'jacobians'):7.2f} {median(timings, 'cost_derivatives'):7.2f}"
            f" {median(timings, 'backward'):7.2f} {median(timings, 'forward'):7.2f}"
            f" {statistics.median(t.result.iterations for t in timings):5.0f}"
            f" {1e3 * statistics.median(t.result.timings['total'] for t in timings):9.1f}"
            f" {result.cost:22.16e}  {result.status}"
        )
    fd_runs, fast_runs = runs.values()
    fd_cost, fast_cost = fd_runs[-1].result.cost, fast_runs[-1].result.cost
    difference = abs(fd_cost - fast_cost) / fd_cost
    print(f"relative difference of the converged costs, FD vs analytic: {difference:.2e}")
    for field, label in (("per_iteration", "ms per iteration"), ("jacobians", "Jacobians")):
        ratio = median(fd_runs, field) / median(fast_runs, field)
        print(f"ratio FD / analytic, {label}: {ratio:.1f}")
    solve_ratio = statistics.median(t.result.timings["total"] for t in fd_runs) / statistics.median(
        t.result.timings["total"] for t in fast_runs
    )
    print(f"ratio FD / analytic, solve time: {solve_ratio:.1f}")


if __name__ == "__main__":
    main()
