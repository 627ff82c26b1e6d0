"""Independent work units on a local process pool or a Ray cluster, with a progress bar.

One unit is a picklable call ``function(unit)``: a module-level function and plain data. The
unit's result travels back to this process (the driver), which alone writes files, so the
workers need no shared filesystem. Two backends run the units:

- :class:`LocalPool` (the default): ``workers`` processes of this machine, no service to start;
  ``workers=1`` runs everything in this process.
- :class:`~mybot.agents.ray_backend.RayCluster`: Ray tasks, one CPU each, on a running Ray
  cluster (``ray start``); a unit whose worker dies is retried. Needs the ``cluster`` extra.

:func:`run_units` hands each result to a callback as soon as it arrives and skips the units
the caller already has (resuming an interrupted run); :func:`map_units` returns the results in
the order of ``units``. A unit's result depends on the unit alone, never on the backend, the
number of workers or the order units finish in, so every backend gives identical results.

A tuning trial is such a unit too: :func:`map_trials` evaluates ``trial(weights, tasks)`` for
many weight sets.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Collection, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import closing
from dataclasses import dataclass
from multiprocessing import get_context
from types import TracebackType
from typing import Any, Generic, Protocol, TypeVar

from tqdm.auto import tqdm

Unit = TypeVar("Unit")
Result = TypeVar("Result")
Weights = TypeVar("Weights")
Tasks = TypeVar("Tasks")
Metrics = TypeVar("Metrics")

IN_FLIGHT_PER_SLOT = 2
"""Units submitted ahead per unit that can run at once (bounds the driver's memory)."""


def default_workers() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0))


class Backend(Protocol):
    """Runs units somewhere and yields ``(index, result)`` as each finishes.

    ``slots`` is how many units run at once; ``shares_filesystem`` whether the workers see
    this process's files (a local pool) or may not (a cluster). A backend is a context
    manager: ``__enter__`` starts (or connects to) its workers, ``__exit__`` stops them;
    entered again while open, it stays open until the outermost block ends.
    """

    slots: int
    shares_filesystem: bool

    def __enter__(self) -> Backend: ...

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        traceback: TracebackType | None,
    ) -> None: ...

    def completed(
        self, function: Callable[[Any], Any], units: Sequence[tuple[int, Any]]
    ) -> Iterator[tuple[int, Any]]:
        """``(index, function(unit))`` for each ``(index, unit)``, in the order they finish; a
        unit that raises stops the run and its exception propagates."""
        ...


class LocalPool:
    """``workers`` processes of this machine (fresh ``spawn`` interpreters: no thread or OpenMP
    state is inherited); ``workers=1`` runs the units in this process, without pickling.

    Raises
    ------
    ValueError
        For ``workers`` < 1.
    """

    def __init__(self, workers: int | None = None) -> None:
        workers = default_workers() if workers is None else workers
        if not (isinstance(workers, int) and workers >= 1):
            raise ValueError(f"workers must be a positive integer, got {workers!r}")
        self.slots = workers
        self.shares_filesystem = True
        self._pool: ProcessPoolExecutor | None = None
        self._depth = 0

    def __repr__(self) -> str:
        return f"LocalPool(workers={self.slots})"

    def __enter__(self) -> LocalPool:
        self._depth += 1
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._depth -= 1
        if self._depth == 0 and self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def completed(
        self, function: Callable[[Any], Any], units: Sequence[tuple[int, Any]]
    ) -> Iterator[tuple[int, Any]]:
        if self.slots == 1 or len(units) <= 1:
            for index, unit in units:
                yield index, function(unit)
            return
        if self._pool is None:
            self._pool = ProcessPoolExecutor(
                max_workers=self.slots, mp_context=get_context("spawn")
            )
        pending: dict[Future, int] = {}
        queue = iter(units)
        try:
            while True:
                for index, unit in queue:
                    pending[self._pool.submit(function, unit)] = index
                    if len(pending) >= IN_FLIGHT_PER_SLOT * self.slots:
                        break
                if not pending:
                    return
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    yield pending.pop(future), future.result()
        finally:
            for future in pending:
                future.cancel()


def make_backend(workers: int | None = None, cluster: str | None = None) -> Backend:
    """The backend of the command-line options ``--workers N`` and ``--cluster ADDRESS``.

    ``cluster`` (``"auto"``: the cluster started on this machine with ``ray start``, or a
    ``HOST:PORT``) selects a :class:`~mybot.agents.ray_backend.RayCluster`, which ignores
    ``workers``; otherwise a :class:`LocalPool` of ``workers`` processes (default: the cores).

    Raises
    ------
    ImportError
        For a cluster without Ray installed (its message says ``pip install
        mybot-arm[cluster]``).
    """
    if cluster is not None:
        from mybot.agents.ray_backend import RayCluster

        return RayCluster(cluster)
    return LocalPool(workers)


def as_backend(backend: Backend | int | None) -> Backend:
    """``backend`` itself, or a :class:`LocalPool` of that many workers (None: the cores)."""
    return LocalPool(backend) if backend is None or isinstance(backend, int) else backend


def run_units(
    function: Callable[[Unit], Result],
    units: Sequence[Unit],
    on_result: Callable[[int, Result], None],
    backend: Backend | int | None = 1,
    finished: Collection[int] = (),
    progress: bool = True,
    description: str = "units",
) -> None:
    """Call ``on_result(i, function(units[i]))`` here, in the driver, for each ``i`` not in
    ``finished``, as the units finish (in any order).

    ``on_result`` is where the caller writes a unit's result (atomically, under a name given
    by ``i``), so an interrupted run keeps every finished unit and a rerun passes their indices
    as ``finished``. ``backend`` is a :class:`Backend` or a number of local workers. A unit
    that raises stops the run and its exception propagates after the backend is stopped.
    """
    backend = as_backend(backend)
    finished = set(finished)
    todo = [(index, unit) for index, unit in enumerate(units) if index not in finished]
    bar = tqdm(
        total=len(units),
        initial=len(units) - len(todo),
        desc=description,
        disable=not progress,
        unit="unit",
    )
    with bar, backend, closing(backend.completed(function, todo)) as results:
        for index, result in results:
            on_result(index, result)
            bar.update()


def map_units(
    function: Callable[[Unit], Result],
    units: Sequence[Unit],
    backend: Backend | int | None = None,
    progress: bool = True,
    description: str = "units",
) -> list[Result]:
    """``[function(unit) for unit in units]`` on ``backend`` (a :class:`Backend`, or a number
    of local workers; None: one per core).

    Raises
    ------
    ValueError
        For a number of workers below 1.
    """
    results: dict[int, Result] = {}
    run_units(function, units, results.__setitem__, backend, (), progress, description)
    return [results[index] for index in range(len(units))]


@dataclass(frozen=True)
class TrialUnit(Generic[Weights, Tasks, Metrics]):
    """One tuning trial: ``trial(weights, tasks)`` as a unit."""

    trial: Callable[[Weights, Tasks], Metrics]
    weights: Weights
    tasks: Tasks


def run_trial(unit: TrialUnit[Weights, Tasks, Metrics]) -> Metrics:
    """The unit function of :func:`map_trials`."""
    return unit.trial(unit.weights, unit.tasks)


def map_trials(
    trial: Callable[[Weights, Tasks], Metrics],
    weights: Sequence[Weights],
    tasks: Tasks,
    backend: Backend | int | None = 1,
    progress: bool = True,
) -> list[Metrics]:
    """``[trial(w, tasks) for w in weights]`` on ``backend``, one unit per weight set.

    ``trial`` is a plain module-level function of (weights, tasks) returning the trial's
    metrics; weights, tasks and metrics are picklable data.
    """
    units = [TrialUnit(trial, w, tasks) for w in weights]
    return map_units(run_trial, units, backend, progress, "trials")
