"""Time one N = 200 set of step Jacobians F_x, F_u (eq. 13) from each derivative provider.

Along the paper's reference trajectory (Task.paper(), Table II), the finite-difference provider
(MuJoCo rollouts, if ``optimizers.derivatives`` is present) and the analytic one (Pinocchio,
if installed) run in the same process, side by side; the script prints the best and median
wall time of each, their ratio, and the largest relative difference of their F_x, per step
max |F_x^FD - F_x^an| / max |F_x^FD|. That maximum is given over all steps and over the steps
whose finite-difference stencil stays off the joint limits: x_0 of the paper sits exactly on
ELY's upper limit, a kink of MuJoCo's step that a central difference averages across.

Usage: ``python benchmarks/bench_derivatives.py [--repeats 20] [--nthread 2]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from mybot_env.model import load_model
from mybot_env.reference import compute_reference
from mybot_env.task import Task


def wall_times(function: Callable[[], object], repeats: int) -> np.ndarray:
    """Seconds of ``repeats`` calls of ``function`` after one warm-up call."""
    function()
    times = np.empty(repeats)
    for k in range(repeats):
        start = time.perf_counter()
        function()
        times[k] = time.perf_counter() - start
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20, help="timed calls per provider")
    parser.add_argument("--nthread", type=int, default=2, help="threads of the FD rollouts")
    args = parser.parse_args()

    task = Task.paper()
    model = load_model(task.timestep)
    reference = compute_reference(model, task)
    X, U = reference.states, reference.actions
    providers = {}
    try:
        from optimizers.derivatives import FiniteDifferenceProvider
    except ImportError as error:
        print(f"finite differences: not available ({error})")
    else:
        providers["finite differences"] = FiniteDifferenceProvider(model, nthread=args.nthread)
    try:
        from optimizers.analytic_derivatives import AnalyticRK4Provider
    except ImportError as error:
        print(f"analytic: not available ({error})")
    else:
        providers["analytic"] = AnalyticRK4Provider(model)

    print(f"N = {len(U)} steps, {args.repeats} timed calls each")
    results = {}
    for name, provider in providers.items():
        times = wall_times(lambda provider=provider: provider.jacobians(X, U), args.repeats)
        results[name] = provider.jacobians(X, U)[0], times
        print(
            f"{name:>20}: {1e3 * times.min():8.2f} ms best, {1e3 * np.median(times):8.2f} ms median"
        )
    if len(results) < 2:
        return
    (fd, fd_times), (analytic, analytic_times) = results.values()
    print(
        f"{'ratio FD / analytic':>20}: {fd_times.min() / analytic_times.min():8.1f} x best, "
        f"{np.median(fd_times) / np.median(analytic_times):8.1f} x median"
    )
    errors = np.abs(fd - analytic).max(axis=(1, 2)) / np.abs(fd).max(axis=(1, 2))
    margin = providers["finite differences"].step_size
    distance = np.abs(X[:-1, : model.nv, None] - model.jnt_range[None])  # (N, joint, side)
    near_limit = np.any(distance <= margin, axis=(1, 2))
    print(f"max relative difference of F_x: {errors.max():.2e} (step {errors.argmax()}) over all")
    print(
        f"{'':>32}{errors[~near_limit].max():.2e} over the {np.count_nonzero(~near_limit)} steps "
        f"off the limits (excluded: steps {np.flatnonzero(near_limit).tolist()})"
    )


if __name__ == "__main__":
    main()
