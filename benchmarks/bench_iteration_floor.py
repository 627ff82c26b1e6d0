"""The floor of one iLQR iteration on the paper task, estimated from measured primitives.

Each part of an iteration (``benchmarks/bench_fast_ddp.py``'s split) is set beside the least
work it must do, timed on this machine in the same run, on one core:

- backward pass: its floating-point operations per step for nx = 21, nu = 7 (Q_x, Q_u,
  Q_xx = l_xx + F_x' V_xx F_x, Q_ux, Q_uu, the Cholesky factorization of Q_uu with the solves
  for k and K, and the V_x, V_xx update; :func:`backward_flops`), times N, at the rate one core
  multiplies large matrices (numpy's dgemm on one thread): a floor that small matrices do not
  reach;
- Jacobians: per step, the analytic derivatives of the forward dynamics at RK4's four stages
  (Pinocchio's ``computeABADerivatives`` on the arm read from our MJCF, the fastest published
  code for them) and the chain rule through the stages (:func:`rk4_chain_flops`) at that rate;
- cost derivatives: one kinematics pass per state (MuJoCo's ``mj_kinematics``, ``mj_comPos``,
  ``mj_jacSite``), N + 1 of them;
- forward pass: one rollout of N raw ``mj_step`` calls (the least a line search does; the
  converged last iteration does none, so a solve can average less than one).

The Jacobians' and the forward pass's primitives are timed through the Python bindings, so
their floors carry a call's overhead and are upper bounds; the backward pass's and the cost's
are lower bounds (small matrices do not reach dgemm's rate).

Memory traffic is not a floor here: an iteration's arrays (F_x, F_u, l_xx, K, V_xx per step)
are about 2 MB, which a core streams in a fraction of a millisecond. The iteration itself is
timed as ``bench_fast_ddp.py`` times it (analytic Jacobians, one thread), interleaved with the
primitives, ``--repeats`` times; medians are printed. Needs Pinocchio (the ``dev`` extra).

Run from the repository root: ``python benchmarks/bench_iteration_floor.py [--repeats 5]``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core, before numpy loads OpenBLAS
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from mybot.planning.analytic_derivatives import AnalyticRK4Provider  # noqa: E402
from mybot.planning.problem import MyBotProblem  # noqa: E402
from mybot_env.model import END_EFFECTOR_SITE, load_model, model_path  # noqa: E402
from mybot_env.reference import compute_reference  # noqa: E402
from mybot_env.task import Task  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from bench_fast_ddp import timed_solve  # noqa: E402

NX, NU = 21, 7
"""State and control sizes of the augmented state [q, qdot, tau] and the torque rate."""


def backward_flops(nx: int = NX, nu: int = NU) -> int:
    """Floating-point operations of one step of the iLQR backward pass (multiply-adds as 2)."""
    products = (
        2 * nx * nx  # Q_x = l_x + F_x' V_x
        + 2 * nu * nx  # Q_u
        + 2 * 2 * nx**3  # F_x' V_xx, then (F_x' V_xx) F_x
        + 2 * nu * nx * nx  # F_u' V_xx
        + 2 * nu * nx * nu  # Q_uu = (F_u' V_xx) F_u
        + 2 * nu * nx * nx  # Q_ux = (F_u' V_xx) F_x
        + 2 * nx * nu * nu  # K' Q_uu
        + 2 * nx * nu * nx  # (K' Q_uu) K
        + 2 * 2 * nx * nu * nx  # K' Q_ux and its transpose's share
        + 4 * nx * nu  # V_x update
    )
    factor = nu**3 // 3 + 2 * nu * nu * (nx + 1)  # Cholesky of Q_uu, solves for k and K
    return products + factor


def rk4_chain_flops(nx: int = NX) -> int:
    """Operations of composing RK4's four stage Jacobians into F_x (one nx^3 product each)."""
    return 4 * 2 * nx**3


def seconds_per_call(function: Callable[[], object], calls: int) -> float:
    """The fastest of three timings of ``calls`` calls, per call."""
    best = np.inf
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(calls):
            function()
        best = min(best, (time.perf_counter() - start) / calls)
    return best


def matmul_rate(size: int = 384) -> float:
    """Floating-point operations per second of numpy's dgemm on one thread."""
    a, b = np.random.default_rng(0).normal(size=(2, size, size))
    return 2 * size**3 / seconds_per_call(lambda: a @ b, 20)


def primitives(model: mujoco.MjModel, pin_model, pin_data) -> dict[str, float]:
    """Seconds of each primitive: a raw ``mj_step``, one kinematics pass, one set of ABA
    derivatives, and the dgemm rate."""
    import pinocchio

    data = mujoco.MjData(model)
    site = model.site(END_EFFECTOR_SITE).id
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))

    def kinematics() -> None:
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacSite(model, data, jacp, jacr, site)

    rng = np.random.default_rng(1)
    q, v, tau = rng.normal(size=(3, pin_model.nv))
    return {
        "mj_step": seconds_per_call(lambda: mujoco.mj_step(model, data), 2000),
        "kinematics": seconds_per_call(kinematics, 2000),
        "aba_derivatives": seconds_per_call(
            lambda: pinocchio.computeABADerivatives(pin_model, pin_data, q, v, tau), 2000
        ),
        "rate": matmul_rate(),
    }


def floors(prims: dict[str, float], horizon: int) -> dict[str, float]:
    """Milliseconds per iteration that each part cannot go below (module docstring)."""
    rate = prims["rate"]
    return {
        "jacobians": 1e3 * horizon * (4 * prims["aba_derivatives"] + rk4_chain_flops() / rate),
        "cost_derivatives": 1e3 * (horizon + 1) * prims["kinematics"],
        "backward": 1e3 * horizon * backward_flops() / rate,
        "forward": 1e3 * horizon * prims["mj_step"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="rounds (default 5)")
    args = parser.parse_args()
    try:
        import pinocchio
    except ImportError:
        sys.exit(
            "bench_iteration_floor.py: error: needs Pinocchio, in the dev extra: "
            "pip install -c constraints.txt -e '.[dev]'"
        )
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    task = Task.paper()
    model = load_model(timestep=task.timestep)
    problem = MyBotProblem(
        model, compute_reference(model, task), provider=AnalyticRK4Provider(model, threads=1)
    )
    pin_model = pinocchio.buildModelFromMJCF(str(model_path()))
    pin_data = pin_model.createData()
    timed_solve(problem)  # compile and warm the caches
    parts = ("jacobians", "cost_derivatives", "backward", "forward")
    ours: dict[str, list[float]] = {name: [] for name in (*parts, "per_iteration")}
    floor: dict[str, list[float]] = {name: [] for name in parts}
    rates = []
    for _ in range(args.repeats):
        timing = timed_solve(problem)
        for name in ours:
            ours[name].append(getattr(timing, name))
        prims = primitives(model, pin_model, pin_data)
        rates.append(prims["rate"])
        for name, value in floors(prims, task.horizon).items():
            floor[name].append(value)
    print(
        f"paper task, N = {task.horizon}, one core, medians of {args.repeats} interleaved rounds; "
        f"dgemm rate {statistics.median(rates) / 1e9:.1f} GFlop/s, backward pass "
        f"{backward_flops() * task.horizon / 1e6:.1f} Mflop"
    )
    print(f"{'part':18} {'ours ms':>8} {'floor ms':>9} {'ours / floor':>13}")
    total_floor = 0.0
    for name in parts:
        mine, least = statistics.median(ours[name]), statistics.median(floor[name])
        total_floor += least
        print(f"{name:18} {mine:8.2f} {least:9.2f} {mine / least:13.1f}")
    per_iteration = statistics.median(ours["per_iteration"])
    print(
        f"{'iteration':18} {per_iteration:8.2f} {total_floor:9.2f} "
        f"{per_iteration / total_floor:13.1f}"
    )


if __name__ == "__main__":
    main()
