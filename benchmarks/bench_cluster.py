"""Scale-out of the demonstrations study: 1 local worker, 2 local workers, a 2-node Ray cluster.

Starts a throwaway Ray cluster of two one-CPU nodes on 127.0.0.1
(:class:`mybot.agents.local_cluster.LocalRayCluster`) and runs, interleaved, the same
``python -m mybot.experiments.studies.demonstrations --env mybot_env:MyBotArmReach-v0`` command
with ``--workers 1``, ``--workers 2`` and ``--cluster ADDRESS``, each at two sizes (``--small`` and
``--episodes`` episodes, fresh output directories), ``--rounds`` times. Prints each command's
fastest wall time, the marginal throughput (episodes per second between the two sizes; the
fixed start-up cost is what remains), and the ratios to one local worker. Then the per-unit
costs: one episode rolled out in this process, one episode file written by the driver, and the
round trip of an empty unit and of one carrying an episode's bytes back, on the local pool and
on the Ray cluster (per slot: wall time x slots / units). Last, the wall time these give for
``--target`` reach episodes on ``--nodes`` nodes of ``--cores`` cores.

Run from the repository root: ``python benchmarks/bench_cluster.py [--episodes 72 --rounds 2]``.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mybot.agents.collection import MAX_EPISODES_PER_UNIT, Shard, roll_out_shard
from mybot.agents.demonstrations import DemonstrationWriter
from mybot.agents.local_cluster import LocalRayCluster
from mybot.agents.parallel import LocalPool, map_units
from mybot.agents.ray_backend import RayCluster

REACH = "mybot_env:MyBotArmReach-v0"
ROUND_TRIPS = 200


def empty_unit(size: int) -> np.ndarray:
    """A unit that does nothing but send ``size`` bytes back."""
    return np.zeros(size, dtype=np.uint8)


def demos_wall(backend: list[str], episodes: int, out: Path) -> float:
    command = [sys.executable, "-m", "mybot.experiments.studies.demonstrations", "--out", str(out)]
    command += ["--env", REACH, "--episodes", str(episodes), "--no-progress", *backend]
    start = time.perf_counter()
    subprocess.run(command, check=True, capture_output=True)
    return time.perf_counter() - start


def round_trip(backend, size: int) -> tuple[float, int]:
    """Wall seconds per unit that returns ``size`` bytes, and the backend's slots."""
    with backend:
        map_units(empty_unit, [size] * 8, backend, progress=False)  # workers started
        start = time.perf_counter()
        map_units(empty_unit, [size] * ROUND_TRIPS, backend, progress=False)
        return (time.perf_counter() - start) / ROUND_TRIPS, backend.slots


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=72, help="episodes of the large run")
    parser.add_argument("--small", type=int, default=8, help="episodes of the small run")
    parser.add_argument("--rounds", type=int, default=2, help="runs of each command (fastest)")
    parser.add_argument("--target", type=int, default=100_000, help="episodes to estimate")
    parser.add_argument("--nodes", type=int, default=32, help="nodes of the estimate")
    parser.add_argument("--cores", type=int, default=16, help="cores per node of the estimate")
    args = parser.parse_args()

    shard = Shard(REACH, {}, "closed_loop", {}, 0, list(range(4)))
    roll_out_shard(Shard(REACH, {}, "closed_loop", {}, 0, [0]))  # kernels compiled or loaded
    start = time.perf_counter()
    episodes = roll_out_shard(shard)
    episode_s = (time.perf_counter() - start) / len(shard.indices)
    episode_bytes = sum(getattr(episodes[0], n).nbytes for n in ("observations", "actions")) * 2
    with tempfile.TemporaryDirectory() as scratch:
        writer = DemonstrationWriter(Path(scratch), {"env_id": REACH, "env_kwargs": {}})
        start = time.perf_counter()
        for k in range(40):
            writer.write(episodes[k % len(episodes)], index=k)
        write_s = (time.perf_counter() - start) / 40

    with LocalRayCluster(nodes=2, cpus_per_node=1) as cluster, tempfile.TemporaryDirectory() as t:
        backends = {
            "1 local worker": ["--workers", "1"],
            "2 local workers": ["--workers", "2"],
            "Ray, 2 nodes x 1 CPU": ["--cluster", cluster.address],
        }
        walls: dict[tuple[str, int], float] = {}
        for run in range(args.rounds * 2 * len(backends)):
            size = (args.small, args.episodes)[run // len(backends) % 2]
            name, option = list(backends.items())[run % len(backends)]
            wall = demos_wall(option, size, Path(t) / f"{run}")
            walls[name, size] = min(wall, walls.get((name, size), math.inf))
        trips = {}
        pool, ray = LocalPool(2), RayCluster(cluster.address)
        for name, backend in (("local pool of 2", pool), ("Ray, 2 nodes", ray)):
            trips[name] = [round_trip(backend, size) for size in (0, episode_bytes)]

    print(f"demonstrations study on {REACH}, {args.small} and {args.episodes} episodes per command")
    print(f"{'backend':<22} {'wall small s':>12} {'wall large s':>12} {'episodes/s':>10} "
          f"{'ratio':>6} {'fixed s':>8}")  # fmt: skip
    base = None
    for name in backends:
        small, large = walls[name, args.small], walls[name, args.episodes]
        rate, fixed = backends_rate_and_fixed(walls, name, args)
        base = base or rate
        print(f"{name:<22} {small:>12.2f} {large:>12.2f} {rate:>10.2f} {rate / base:>6.2f} "
              f"{fixed:>8.2f}")  # fmt: skip
    print(f"one episode in this process: {1e3 * episode_s:.0f} ms; the driver writes one "
          f"({episode_bytes / 1e3:.0f} kB) in {1e3 * write_s:.2f} ms")  # fmt: skip
    for name, ((empty, slots), (loaded, _)) in trips.items():
        print(f"per-unit overhead, {name}: empty unit {1e3 * empty:.2f} ms wall per unit "
              f"({1e3 * empty * slots:.2f} ms per slot), returning one episode's bytes "
              f"{1e3 * loaded:.2f} ms ({1e3 * loaded * slots:.2f} ms per slot)")  # fmt: skip

    (_, _), (ray_wall, ray_slots) = trips["Ray, 2 nodes"]
    ray = backends_rate_and_fixed(walls, "Ray, 2 nodes x 1 CPU", args)
    slots = args.nodes * args.cores
    per_unit = min(MAX_EPISODES_PER_UNIT, math.ceil(args.target / (4 * slots)))
    units = math.ceil(args.target / per_unit)
    workers = units * (per_unit * episode_s + ray_wall * ray_slots) / slots
    driver = args.target * write_s + units * ray_wall
    total = max(workers, driver) + ray[1]
    print(
        f"estimate, {args.target} episodes on {args.nodes} x {args.cores} cores "
        f"({per_unit} episodes per unit, {units} units): workers {workers:.0f} s, driver "
        f"(receiving and writing, serial) {driver:.0f} s, start-up {ray[1]:.0f} s "
        f"-> about {total:.0f} s ({total / 60:.1f} min)"
    )


def backends_rate_and_fixed(
    walls: dict[tuple[str, int], float], name: str, args: argparse.Namespace
) -> tuple[float, float]:
    """Marginal episodes per second between the two sizes, and the fixed seconds."""
    small, large = walls[name, args.small], walls[name, args.episodes]
    rate = (args.episodes - args.small) / (large - small)
    return rate, small - args.small / rate


if __name__ == "__main__":
    main()
