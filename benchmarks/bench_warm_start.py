"""Three first guesses for the DDP solver, side by side on the test reaches: a learned policy's
rollout, the coarse-grid optimum (``plan``'s default) and eq. (9)'s controls.

Each reach of the test split (``MyBotArmReach-v1``, seeds 200,000 on; this evaluates the
solver, nothing is chosen on it) is solved three times in one worker, the starts in an order
that rotates from reach to reach:

- ``learned``: the policy's rollout (:func:`mybot.agents.policy_warm_start.policy_warm_start`,
  whose ``env.reset`` computes the reach's reference), then ``plan(initial_controls=...)`` on
  that reference; its time counts both, and the rollout's is also reported alone,
- ``coarse``: ``plan()``, which computes the reference and starts from the coarse-grid optimum,
- ``eq9``: ``plan(coarse_factor=None)``, which computes the reference and starts from it.

It prints, per start, how many reaches converged and ended at J <= (1 + 1e-6) x the stored
optimum (``agents/data/optimum-test.json``), the median and p90 of the fine iterations and of
the solve time, every reach where a start ends more than 1e-6 (relative) below the stored
optimum (another basin), and the ratios of the learned start's times to the others'. Each
worker is pinned to one core (the derivatives run one thread) and warms up (numba's compiled
kernels, the policy) before it times anything; that warm-up is reported on its own line.

Usage: ``python benchmarks/bench_warm_start.py [--count 1000] [--workers 2]
[--policy experiments/policies/reach-best]``.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import mybot_env  # noqa: F401  (registers the ids)
from mybot.agents.optimum import load_optimum
from mybot.agents.parallel import LocalPool, run_units
from mybot.agents.policies import RunPolicy
from mybot.agents.policy_warm_start import policy_warm_start
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID, split_seeds
from mybot.planning.plan import plan

ROOT = Path(__file__).resolve().parents[1]
STARTS = ("learned", "coarse", "eq9")
OPTIMUM_TOLERANCE = 1e-6
"""Relative J within which a solve counts as ending at the stored optimum (above it) or in
another basin (below it)."""
WARM_UP_REACH = 1123
"""A train reach solved from every start before anything is timed."""


@dataclass(frozen=True)
class Reach:
    """One work unit: test reach ``seed``, the ``position``-th of the run."""

    seed: int
    position: int
    policy: str


_worker: dict[str, Any] = {}


def _warm_up(unit: Reach) -> float:
    """Pin this process to one core, load the policy and solve :data:`WARM_UP_REACH` from
    every start (numba compiles or loads its kernels); the seconds it took."""
    begin = time.perf_counter()
    cores = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cores[unit.position % len(cores)]})
    factory = RunPolicy(unit.policy)
    policy, normalize = factory()
    _worker.update(
        env=gym.make(TASK_FAMILY_ENV_ID, **factory.env_kwargs()),
        policy=policy,
        normalize=normalize,
        optimum=load_optimum("test"),
    )
    _solve(WARM_UP_REACH, STARTS)
    return time.perf_counter() - begin


def _solve(seed: int, order: tuple[str, ...]) -> dict[str, dict[str, Any]]:
    """Reach ``seed`` solved from each start in ``order``, each timed alone."""
    env = _worker["env"]
    records = {}
    for start in order:
        rollout_seconds = None
        if start == "learned":
            begin = time.perf_counter()
            controls = policy_warm_start(env, seed, _worker["policy"], _worker["normalize"])
            rollout_seconds = time.perf_counter() - begin
            arm = env.unwrapped
            result = plan(
                arm.task, model=arm.model, reference=arm.reference, initial_controls=controls
            )
        else:
            env.reset(seed=seed)  # untimed: plan computes the reference itself
            arm = env.unwrapped
            begin = time.perf_counter()
            factor = {} if start == "coarse" else {"coarse_factor": None}
            result = plan(arm.task, model=arm.model, **factor)
        records[start] = {
            "seconds": time.perf_counter() - begin,
            "rollout_seconds": rollout_seconds,
            "iterations": int(result.iterations),
            "coarse_iterations": None
            if result.warm_start is None
            else result.warm_start.iterations,
            "converged": bool(result.converged),
            "cost": float(result.cost),
            "first_cost": float(result.cost_history[0]),
        }
    return records


def _run(unit: Reach) -> dict[str, Any]:
    """The three solves of one reach, against its stored optimum."""
    warm_up = None if "env" in _worker else _warm_up(unit)
    shift = unit.position % len(STARTS)
    records = _solve(unit.seed, STARTS[shift:] + STARTS[:shift])
    optimum = _worker["optimum"].check_task(unit.seed, _worker["env"])
    return {"seed": unit.seed, "optimum": optimum.cost, "warm_up": warm_up, **records}


def _quantiles(values: list[float], scale: float = 1.0) -> tuple[float, float]:
    return scale * float(np.median(values)), scale * float(np.quantile(values, 0.9))


def _report(records: list[dict[str, Any]], workers: int) -> None:
    count = len(records)
    seeds = [r["seed"] for r in records]
    warm_ups = [r["warm_up"] for r in records if r["warm_up"] is not None]
    print(
        f"{count} test reaches of {TASK_FAMILY_ENV_ID} (seeds {min(seeds)}-{max(seeds)}), "
        f"{workers} workers, one core each; each reach solved from every start, order rotated"
    )
    print(
        f"warm-up per worker (numba compile or cache load, policy load, one reach from every "
        f"start; not timed below): {', '.join(f'{s:.1f} s' for s in warm_ups)}"
    )
    print(
        f"{'start':<8} {'converged':>9} {'J<=opt':>7} {'iter med':>8} {'iter p90':>8} "
        f"{'ms med':>8} {'ms p90':>8}"
    )
    for start in STARTS:
        rows = [r[start] for r in records]
        at_optimum = sum(
            s["cost"] <= (1 + OPTIMUM_TOLERANCE) * r["optimum"]
            for s, r in zip(rows, records, strict=True)
        )
        iterations = _quantiles([s["iterations"] for s in rows])
        seconds = _quantiles([s["seconds"] for s in rows], 1e3)
        print(
            f"{start:<8} {sum(s['converged'] for s in rows):>9} {at_optimum:>7} "
            f"{iterations[0]:>8.0f} {iterations[1]:>8.0f} {seconds[0]:>8.1f} {seconds[1]:>8.1f}"
        )
    rollout = _quantiles([r["learned"]["rollout_seconds"] for r in records], 1e3)
    solve = _quantiles(
        [r["learned"]["seconds"] - r["learned"]["rollout_seconds"] for r in records], 1e3
    )
    coarse = _quantiles([r["coarse"]["coarse_iterations"] for r in records])
    first = _quantiles([r["learned"]["first_cost"] / r["optimum"] for r in records])
    print(
        f"learned: the policy's rollout alone (its reset computes the reference) median "
        f"{rollout[0]:.1f} ms, p90 {rollout[1]:.1f} ms; the solve after it alone median "
        f"{solve[0]:.1f} ms, p90 {solve[1]:.1f} ms; the rollout's J / optimum's median "
        f"{first[0]:.4f}, p90 {first[1]:.4f}"
    )
    print(f"coarse: the coarse-grid solve's iterations median {coarse[0]:.0f}, p90 {coarse[1]:.0f}")
    for other in ("coarse", "eq9"):
        ratios = [r["learned"]["seconds"] / r[other]["seconds"] for r in records]
        learned = _quantiles([r["learned"]["seconds"] for r in records])
        theirs = _quantiles([r[other]["seconds"] for r in records])
        change = [r["learned"]["cost"] / r[other]["cost"] - 1 for r in records]
        print(
            f"learned / {other} time: median {learned[0] / theirs[0]:.3f}, "
            f"p90 {learned[1] / theirs[1]:.3f}; per reach median {np.median(ratios):.3f}, "
            f"p90 {np.quantile(ratios, 0.9):.3f}; J learned / {other} - 1: "
            f"{min(change):.1e} to {max(change):.1e}, higher by > {OPTIMUM_TOLERANCE:.0e} on "
            f"{sum(c > OPTIMUM_TOLERANCE for c in change)}, lower on "
            f"{sum(c < -OPTIMUM_TOLERANCE for c in change)}"
        )
    basins = [
        f"{r['seed']} {start} {r[start]['cost'] / r['optimum'] - 1:.2e}"
        for r in records
        for start in STARTS
        if r[start]["cost"] < (1 - OPTIMUM_TOLERANCE) * r["optimum"]
    ]
    print(
        f"below the stored optimum by > {OPTIMUM_TOLERANCE:.0e} (another basin; seed start "
        f"J/opt - 1): {', '.join(basins) if basins else 'none'}"
    )
    for start in STARTS:
        excess = [(r[start]["cost"] / r["optimum"] - 1, r["seed"]) for r in records]
        above = sorted((e for e in excess if e[0] > OPTIMUM_TOLERANCE), reverse=True)
        print(
            f"{start}: above the stored optimum by > {OPTIMUM_TOLERANCE:.0e} on {len(above)}"
            + (f" (largest: {', '.join(f'{s} {e:.2e}' for e, s in above[:5])})" if above else "")
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=1000, help="first test reaches")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--policy", default=str(ROOT / "experiments" / "policies" / "reach-best"),
        help="policy directory (RunPolicy) acting on its run's env keywords",
    )  # fmt: skip
    args = parser.parse_args()
    workers = min(args.workers, len(os.sched_getaffinity(0)))
    seeds = split_seeds("test", args.count)
    units = [Reach(seed, k, args.policy) for k, seed in enumerate(seeds)]
    records: dict[int, dict[str, Any]] = {}
    run_units(_run, units, records.__setitem__, LocalPool(workers), description="reaches")
    _report([records[k] for k in range(len(units))], workers)


if __name__ == "__main__":
    main()
