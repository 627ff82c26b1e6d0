"""Random reaches against the joint ranges: convergence, margins, solve times, replay.

Plans the task of each reset of ``MyBotArmReach-v0`` (or ``--env-id``; one seed per reset) with
``plan(task=env.unwrapped.task, preset="default")``, the way every command that plans does,
and prints

- the solver's status counts (every one should be a convergence status),
- the joint margins of the planned states (min over steps and tasks of the distance to the
  nearest range end; negative = outside), beside the reference's,
- the solve-time distribution (median / p90 / p99 / max, each solve timed alone) beside the
  paper task's solve time, measured in the same workers, interleaved with the reaches,
- the replay check: the plan's controls stepped through ``env.step``, minus the return
  against the plan's J (relative difference),
- with ``--compare-costs FILE``: the largest relative increase of each reach's converged J
  over the J saved in FILE by an earlier run's ``--save-costs FILE`` (a change to the solver
  must not degrade the optimum). ``--solver-option KEY=VALUE`` (repeatable) passes a
  :class:`DDPOptions` field to ``plan``, e.g. ``overshoot_ratio=0`` for the line search
  without the interpolated step, ``step_to_bounds=False`` for the one that only halves toward
  the joint-range thresholds, or ``reg_min_relative=0`` for the absolute ``reg_min``.

Each worker process is pinned to one core (so the derivative provider runs one thread) and
solves the paper task after every ``--paper-every`` reaches. Run:

    python benchmarks/bench_joint_ranges.py --first-seed 2000 --count 240 --repeats 3

and, to compare the optima of two solver versions, run it with ``--save-costs before.json``
on the earlier one (e.g. ``git checkout <commit> -- optimizers``, then back) and with
``--compare-costs before.json`` on the later one.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import statistics
import time
from collections import Counter
from functools import partial
from multiprocessing import Pool, Value
from multiprocessing.sharedctypes import Synchronized

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import mybot_env  # noqa: F401  (registers the ids)
from mybot.optimizers.ddp import DDPResult
from mybot.planning.plan import plan
from mybot_env.arm_parameters import JOINT_RANGES
from mybot_env.cost import trajectory_cost
from mybot_env.envs.mybot_arm import MyBotArmEnv
from mybot_env.task import Task

PAPER = -1
"""Work item of the paper task (seeds are >= 0)."""
WARM_UP_REACH = 1354
"""A reach planned before anything is timed: its line search takes the step to the joint-range
thresholds (on ``MyBotArmReach-v1``), whose kernel the paper task never compiles."""

_worker_envs: dict[str, gym.Env] = {}


def joint_margin(states: np.ndarray) -> float:
    """min over steps and joints of the distance of q to the nearest end of its range (rad)."""
    q = states[:, : len(JOINT_RANGES)]
    return float(np.min(np.minimum(q - JOINT_RANGES[:, 0], JOINT_RANGES[:, 1] - q)))


def _pin(cores: list[int], started: Synchronized, env_id: str) -> None:
    """Pool initializer: pin the n-th worker started to core ``cores[n]``."""
    with started.get_lock():
        identity = started.value
        started.value += 1
    os.sched_setaffinity(0, {cores[identity % len(cores)]})
    plan(task=Task.paper())  # compile and warm the caches before anything is timed
    env = gym.make(env_id)
    env.reset(seed=WARM_UP_REACH)
    plan(task=env.unwrapped.task)


def _timed_plans(task: Task, repeats: int, variants: list[dict[str, object]]) -> list[tuple]:
    """``(result, seconds)`` of each variant's ``plan``, the variants solved in turn
    ``repeats`` times (interleaved, so that a change of load hits them alike); the fastest
    solve of each counts."""
    seconds = [np.inf] * len(variants)
    results = [None] * len(variants)
    for _ in range(repeats):
        for v, options in enumerate(variants):
            begin = time.perf_counter()
            results[v] = plan(task=task, preset="default", **options)
            seconds[v] = min(seconds[v], time.perf_counter() - begin)
    return list(zip(results, seconds, strict=True))


def _run(
    item: int, repeats: int, options: dict[str, object], baseline: dict | None, env_id: str
) -> dict:
    """Plan one task (a reach seed, or the paper task for :data:`PAPER`) ``repeats`` times,
    each solve timed alone (the fastest counts: the least disturbed by other load), and replay
    its controls through the env; with ``baseline`` options also plan it with those,
    interleaved (:func:`_timed_plans`)."""
    env_id = "mybot_env:MyBotArm-v0" if item == PAPER else env_id
    env = _worker_envs.get(env_id)
    if env is None:
        env = _worker_envs[env_id] = gym.make(env_id)
    env.reset(seed=max(item, 0))
    task = env.unwrapped.task
    variants = [options] + ([options | baseline] if baseline is not None else [])
    (result, seconds), *others = _timed_plans(task, repeats, variants)
    episode_return = 0.0
    for u in result.U:
        episode_return += env.step(env.unwrapped.action_from_torque_rate(u))[1]
    record = {
        "item": item,
        "status": str(result.status),
        "iterations": result.iterations,
        "rollouts": sum(entry.rollouts for entry in result.log),
        **_warm_start_record(result, env.unwrapped),
        "seconds": seconds,
        "margin": joint_margin(result.X[1:]),
        "reference_margin": joint_margin(env.unwrapped.reference.states),
        "excess": float(np.max(np.abs(env.unwrapped.cost.joint_range.excess(result.X[:, :7])))),
        "replay": abs(-episode_return - result.cost) / result.cost,
        "cost": result.cost,
    }
    if others:
        ((other, other_seconds),) = others
        record["baseline"] = {
            "status": str(other.status),
            "iterations": other.iterations,
            "rollouts": sum(entry.rollouts for entry in other.log),
            **_warm_start_record(other, env.unwrapped),
            "seconds": other_seconds,
            "cost": other.cost,
            "margin": joint_margin(other.X[1:]),
        }
    return record


def _warm_start_record(result: DDPResult, env: MyBotArmEnv) -> dict:
    """The coarse-grid solve behind ``result`` (:attr:`DDPResult.warm_start`): its iterations
    and rollouts, and whether its plan was refused (the solve then started from eq. 9, so its
    first cost is the reference's)."""
    coarse = result.warm_start
    if coarse is None:
        return {}
    reference = env.reference
    reference_cost = trajectory_cost(env.cost, env.kinematics, reference.states, reference.actions)
    return {
        "coarse_iterations": coarse.iterations,
        "coarse_rollouts": sum(entry.rollouts for entry in coarse.log),
        "coarse_refused": bool(
            abs(result.cost_history[0] - reference_cost.total) <= 1e-12 * reference_cost.total
        ),
    }


def _print_warm_starts(reaches: list[dict], indent: str = "") -> None:
    """The coarse-grid warm starts' work, where the solves had them."""
    coarse = [r for r in reaches if "coarse_iterations" in r]
    if not coarse:
        return
    iterations = _counts([r["coarse_iterations"] for r in coarse])
    print(
        f"{indent}coarse-grid warm start: iterations {iterations}"
        f"; rollouts total {sum(r['coarse_rollouts'] for r in coarse)}; its plan refused "
        f"(start from eq. 9) on {sum(r['coarse_refused'] for r in coarse)} of {len(coarse)}"
    )


def _solver_option(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` (VALUE a Python literal) as ``(KEY, VALUE)``."""
    key, separator, value = text.partition("=")
    if not separator:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key.strip(), ast.literal_eval(value.strip())
    except (ValueError, SyntaxError) as error:
        raise argparse.ArgumentTypeError(f"VALUE of {text!r} is not a literal") from error


def _compare_costs(reaches: list[dict], path: str) -> None:
    """Print the largest relative increase of the reaches' J over those saved in ``path``."""
    with open(path) as file:
        before = {int(seed): cost for seed, cost in json.load(file).items()}
    common = [r for r in reaches if r["item"] in before]
    if not common:
        print(f"J comparison: no seed of this run is in {path}")
        return
    change = {r["item"]: (r["cost"] - before[r["item"]]) / before[r["item"]] for r in common}
    worst = max(change, key=change.get)
    best = min(change, key=change.get)
    print(
        f"J against {path} ({len(common)} seeds): max relative increase {change[worst]:.2e} "
        f"(seed {worst}), max relative decrease {-change[best]:.2e} (seed {best}), "
        f"{sum(c > 0 for c in change.values())} seeds higher"
    )


def _counts(values: list[int]) -> str:
    v = np.asarray(values)
    return (
        f"median {np.median(v):.0f}  p90 {np.quantile(v, 0.9):.0f}  p99 {np.quantile(v, 0.99):.0f}"
        f"  max {v.max()}  total {v.sum()}"
    )


def _print_baseline(reaches: list[dict], paper: list[dict], baseline: dict) -> None:
    """The same tasks planned with the ``--baseline-option`` options, side by side."""
    others = [r["baseline"] for r in reaches]
    paper_time = statistics.median(r["baseline"]["seconds"] for r in paper)
    p99 = float(np.quantile([o["seconds"] for o in others], 0.99))
    statuses = Counter(o["status"] for o in others)
    ratios = [r["seconds"] / r["baseline"]["seconds"] for r in reaches]
    change = [(r["cost"] - r["baseline"]["cost"]) / r["baseline"]["cost"] for r in reaches]
    print(f"baseline, options {baseline}, solved interleaved with each task's solves above:")
    print("  status counts: " + ", ".join(f"{s} {n}" for s, n in statuses.most_common()))
    worst = min(others, key=lambda o: o["margin"])
    print(
        f"  joint margin of planned states, min over tasks: {1e3 * worst['margin']:.4f} mrad; "
        f"states outside a range by > 1e-6 rad: {sum(o['margin'] < -1e-6 for o in others)} tasks"
    )
    print(f"  reach solve: {_quantiles([o['seconds'] for o in others])}")
    print(f"  iterations: {_counts([o['iterations'] for o in others])}")
    print(f"  line-search rollouts per solve: {_counts([o['rollouts'] for o in others])}")
    _print_warm_starts(others, indent="  ")
    print(
        f"  paper task solve: median {1e3 * paper_time:.1f} ms; p99 reach / paper task solve: "
        f"{p99 / paper_time:.2f}x; the first options' p99 reach / this paper task solve: "
        f"{np.quantile([r['seconds'] for r in reaches], 0.99) / paper_time:.2f}x"
    )
    print(
        f"  solve time / baseline's, per reach: median {np.median(ratios):.3f}, "
        f"p90 {np.quantile(ratios, 0.9):.3f}; J / baseline's - 1: "
        f"{min(change):.1e} to {max(change):.1e}"
    )


def _quantiles(values: list[float]) -> str:
    v = np.asarray(values)
    return (
        f"median {1e3 * np.median(v):7.1f} ms  p90 {1e3 * np.quantile(v, 0.9):7.1f} ms  "
        f"p99 {1e3 * np.quantile(v, 0.99):7.1f} ms  max {1e3 * v.max():7.1f} ms"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-id", default="mybot_env:MyBotArmReach-v0", help="the reach env")
    parser.add_argument("--first-seed", type=int, default=2000)
    parser.add_argument("--count", type=int, default=240, help="number of reaches (seeds)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--paper-every", type=int, default=10)
    parser.add_argument(
        "--repeats", type=int, default=3, help="solves per task; the fastest is its time"
    )
    parser.add_argument(
        "--solver-option",
        type=_solver_option,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a DDPOptions field passed to plan (repeatable)",
    )
    parser.add_argument(
        "--baseline-option",
        type=_solver_option,
        action="append",
        default=None,
        metavar="KEY=VALUE",
        help="also plan every task with these options (repeatable), interleaved, and compare",
    )
    parser.add_argument("--save-costs", metavar="FILE", help="write each reach's J (JSON)")
    parser.add_argument(
        "--compare-costs", metavar="FILE", help="compare each reach's J with a --save-costs FILE"
    )
    args = parser.parse_args()
    options = dict(args.solver_option)
    baseline = dict(args.baseline_option) if args.baseline_option else None
    seeds = list(range(args.first_seed, args.first_seed + args.count))
    items: list[int] = []
    for start in range(0, len(seeds), args.paper_every):
        items += [PAPER] + seeds[start : start + args.paper_every]
    items.append(PAPER)
    cores = sorted(os.sched_getaffinity(0))
    workers = min(args.workers, len(cores))
    records = []
    with Pool(workers, initializer=_pin, initargs=(cores, Value("i", 0), args.env_id)) as pool:
        run = partial(
            _run, repeats=args.repeats, options=options, baseline=baseline, env_id=args.env_id
        )
        runs = pool.imap_unordered(run, items)
        for record in tqdm(runs, total=len(items), desc="plans"):
            records.append(record)
    paper = [r for r in records if r["item"] == PAPER]
    reaches = [r for r in records if r["item"] != PAPER]
    statuses = Counter(r["status"] for r in reaches)
    worst = min(reaches, key=lambda r: r["margin"])
    slowest = max(reaches, key=lambda r: r["seconds"])
    paper_time = statistics.median(r["seconds"] for r in paper)
    p99 = float(np.quantile([r["seconds"] for r in reaches], 0.99))
    print(
        f"{len(reaches)} reaches of {args.env_id}, seeds {seeds[0]}-{seeds[-1]}, "
        f"{workers} workers (one core each), plan(preset='default'), fastest of "
        f"{args.repeats} solves per task" + (f", options {options}" if options else "")
    )
    print("status counts: " + ", ".join(f"{s} {n}" for s, n in statuses.most_common()))
    print(
        f"joint margin of planned states, min over tasks: {1e3 * worst['margin']:.4f} mrad "
        f"(seed {worst['item']}; its reference's {1e3 * worst['reference_margin']:.1f} mrad); "
        f"states outside a range by > 1e-6 rad: "
        f"{sum(r['margin'] < -1e-6 for r in reaches)} tasks"
    )
    deepest = max(reaches, key=lambda r: r["excess"])
    print(
        f"deepest planned state beyond the joint-range term's threshold: "
        f"{1e3 * deepest['excess']:.4f} mrad (seed {deepest['item']}; the margin: "
        f"{1e3 * Task().joint_range_margin:.0f} mrad)"
    )
    print(
        f"joint margin of the references, min over tasks: "
        f"{1e3 * min(r['reference_margin'] for r in reaches):.4f} mrad"
    )
    print(f"reach solve: {_quantiles([r['seconds'] for r in reaches])}")
    print(
        f"iterations: {_counts([r['iterations'] for r in reaches])} (slowest solve: seed "
        f"{slowest['item']}, {slowest['iterations']} iterations)"
    )
    print(f"line-search rollouts per solve: {_counts([r['rollouts'] for r in reaches])}")
    _print_warm_starts(reaches)
    print(
        f"paper task solve ({len(paper)} solves interleaved): median {1e3 * paper_time:.1f} ms "
        f"(min {1e3 * min(r['seconds'] for r in paper):.1f}), status {paper[0]['status']}, "
        f"{paper[0]['iterations']} iterations"
    )
    print(f"p99 reach / paper task solve: {p99 / paper_time:.2f}x")
    slowest_five = sorted(reaches, key=lambda r: -r["seconds"])[:5]
    print(
        "slowest reaches (seed: iterations, ms): "
        + ", ".join(
            f"{r['item']}: {r['iterations']}, {1e3 * r['seconds']:.0f}" for r in slowest_five
        )
    )
    print(
        f"replay through env.step, |(-return) - J| / J: max {max(r['replay'] for r in records):.1e}"
        f" over {len(records)} plans (paper task included)"
    )
    print(f"paper task J: {paper[0]['cost']!r}")
    if baseline is not None:
        _print_baseline(reaches, paper, baseline)
    if args.save_costs:
        with open(args.save_costs, "w") as file:
            json.dump({r["item"]: r["cost"] for r in reaches}, file, indent=0)
    if args.compare_costs:
        _compare_costs(reaches, args.compare_costs)


if __name__ == "__main__":
    main()
