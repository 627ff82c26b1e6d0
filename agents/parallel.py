"""Independent work units on a local process pool, in order, with a progress bar.

One unit is a picklable call ``function(unit)`` (a module-level function and plain data).
:func:`map_units` returns the results in the order of ``units`` whatever the order they
finish in, so one worker and N workers give identical results.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from typing import TypeVar

from tqdm.auto import tqdm

Unit = TypeVar("Unit")
Result = TypeVar("Result")


def default_workers() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0))


def map_units(
    function: Callable[[Unit], Result],
    units: Sequence[Unit],
    workers: int | None = None,
    progress: bool = True,
    description: str = "units",
) -> list[Result]:
    """``[function(unit) for unit in units]``, spread over ``workers`` processes.

    With ``workers=1`` everything runs in this process (no pickling, easy to debug).
    Otherwise a pool of fresh interpreters (the ``spawn`` start method: no thread or OpenMP
    state is inherited from this process) runs the units. A unit that raises stops the map
    and its exception propagates here.

    Raises
    ------
    ValueError
        For ``workers`` < 1.
    """
    workers = default_workers() if workers is None else workers
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    bar = tqdm(total=len(units), desc=description, disable=not progress, unit="unit")
    with bar:
        return list(_results(function, units, workers, bar))


def _results(
    function: Callable[[Unit], Result], units: Sequence[Unit], workers: int, bar: tqdm
) -> Iterator[Result]:
    if workers == 1 or len(units) <= 1:
        for unit in units:
            yield function(unit)
            bar.update()
        return
    with ProcessPoolExecutor(
        max_workers=min(workers, len(units)), mp_context=get_context("spawn")
    ) as pool:
        futures = [pool.submit(function, unit) for unit in units]
        for future in as_completed(futures):
            future.result()  # raises a unit's exception as soon as it happens
            bar.update()
        yield from (future.result() for future in futures)
