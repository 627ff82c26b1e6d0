"""Time one N = 200 set of step Jacobians F_x, F_u (eq. 13) from each derivative provider.

Along the paper's reference trajectory (Task.paper(), Table II), the finite-difference provider
(MuJoCo rollouts on ``--threads`` threads) and the analytic one (compiled rigid-body
derivatives through RK4, on 2 threads and on one) run in the same process, side by
side, interleaved call by call so that they see the same machine load; the script prints the
best and median wall time of each, the ratios, and the largest relative difference of F_x, per
step
max |F_x^FD - F_x^an| / max |F_x^FD|. That maximum is given over all steps and over the steps
whose finite-difference stencil stays off the joint limits: x_0 of the paper sits exactly on
ELY's upper limit, a kink of MuJoCo's step that a central difference averages across.

Usage: ``python benchmarks/bench_derivatives.py [--repeats 20] [--threads 2]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from mybot.planning.analytic_derivatives import AnalyticRK4Provider
from mybot.planning.derivatives import FiniteDifferenceProvider
from mybot_env.model import load_model
from mybot_env.reference import compute_reference
from mybot_env.task import Task


def interleaved_wall_times(
    functions: dict[str, Callable[[], object]], repeats: int
) -> dict[str, np.ndarray]:
    """Seconds of ``repeats`` calls of each function, one call of each in turn, after a warm-up
    call of each."""
    for function in functions.values():
        function()
    times = {name: np.empty(repeats) for name in functions}
    for k in range(repeats):
        for name, function in functions.items():
            start = time.perf_counter()
            function()
            times[name][k] = time.perf_counter() - start
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20, help="timed calls per provider")
    parser.add_argument("--threads", type=int, default=2, help="threads of the FD rollouts")
    args = parser.parse_args()

    task = Task.paper()
    model = load_model(task.timestep)
    reference = compute_reference(model, task)
    X, U = reference.states, reference.actions
    fd = FiniteDifferenceProvider(model, threads=args.threads)
    analytic, serial = AnalyticRK4Provider(model, threads=2), AnalyticRK4Provider(model, threads=1)
    functions = {
        f"finite differences ({args.threads} threads)": lambda: fd.jacobians(X, U),
        "analytic (2 threads)": lambda: analytic.jacobians(X, U),
        "analytic (1 thread)": lambda: serial.jacobians(X, U),
    }
    print(f"N = {len(U)} steps, {args.repeats} timed calls each, interleaved")
    times = interleaved_wall_times(functions, args.repeats)
    for name, seconds in times.items():
        print(
            f"{name:>30}: {1e3 * seconds.min():8.2f} ms best, "
            f"{1e3 * np.median(seconds):8.2f} ms median"
        )
    fd_times = next(iter(times.values()))
    for name, seconds in list(times.items())[1:]:
        print(
            f"{'ratio FD / ' + name:>30}: {fd_times.min() / seconds.min():8.1f} x best, "
            f"{np.median(fd_times) / np.median(seconds):8.1f} x median"
        )
    fd_jacobian, analytic_jacobian = fd.jacobians(X, U)[0], analytic.jacobians(X, U)[0]
    fd.close()
    errors = np.abs(fd_jacobian - analytic_jacobian).max(axis=(1, 2)) / np.abs(fd_jacobian).max(
        axis=(1, 2)
    )
    margin = fd.step_size
    distance = np.abs(X[:-1, : model.nv, None] - model.jnt_range[None])  # (N, joint, side)
    near_limit = np.any(distance <= margin, axis=(1, 2))
    print(f"max relative difference of F_x: {errors.max():.2e} (step {errors.argmax()}) over all")
    print(
        f"{'':>32}{errors[~near_limit].max():.2e} over the {np.count_nonzero(~near_limit)} steps "
        f"off the limits (excluded: steps {np.flatnonzero(near_limit).tolist()})"
    )


if __name__ == "__main__":
    main()
