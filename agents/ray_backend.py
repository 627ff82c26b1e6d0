"""The Ray backend of :mod:`mybot.agents.parallel`: units as Ray tasks on a running cluster.

Start a cluster with ``ray start --head`` on one machine and ``ray start --address
HEAD:6379`` on the others (each with this package installed in the same environment), then
pass ``--cluster auto`` (on a cluster machine) or ``--cluster HEAD:6379`` to the commands. Each
unit is one Ray task asking for ``cpus_per_unit`` CPUs; the task's result comes back to the
driver, which writes it, so the nodes share no filesystem. A task whose worker process or node
dies is run again, up to ``max_retries`` times; an exception raised by the unit itself is not
retried (it would raise again) and stops the run.

Ray is the optional ``cluster`` extra (``pip install mybot-arm[cluster]``); this module imports
it only when a :class:`RayCluster` is made.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from mybot.agents.parallel import IN_FLIGHT_PER_SLOT

INSTALL_HINT = "pip install mybot-arm[cluster] (in a checkout: pip install -e '.[cluster]')"
DEFAULT_MAX_RETRIES = 3


def import_ray() -> Any:
    """The ``ray`` module, or an ImportError that says how to install it."""
    try:
        import ray
    except ImportError as error:
        raise ImportError(f"running on a Ray cluster needs Ray: {INSTALL_HINT}") from error
    return ray


class RayCluster:
    """Units as Ray tasks on the cluster at ``address`` (``"auto"``: the one ``ray start``
    started on this machine; or ``HOST:PORT`` of its head).

    Parameters
    ----------
    address : str
        As Ray's ``ray.init(address=...)``.
    max_retries : int
        How often a unit whose worker died is run again.
    cpus_per_unit : float
        The CPU resource each task requests (1: one unit per core of the cluster).

    Raises
    ------
    ImportError
        If Ray is not installed.
    ValueError
        For ``max_retries`` < 0 or ``cpus_per_unit`` <= 0.
    """

    def __init__(
        self,
        address: str = "auto",
        max_retries: int = DEFAULT_MAX_RETRIES,
        cpus_per_unit: float = 1.0,
    ) -> None:
        self._ray = import_ray()
        if not (isinstance(max_retries, int) and max_retries >= 0):
            raise ValueError(f"max_retries must be a non-negative integer, got {max_retries!r}")
        if not cpus_per_unit > 0:
            raise ValueError(f"cpus_per_unit must be positive, got {cpus_per_unit!r}")
        self.address = address
        self.max_retries = max_retries
        self.cpus_per_unit = float(cpus_per_unit)
        self.slots = 1
        self.shares_filesystem = False
        self._depth = 0
        self._connected_here = False
        self._remote: dict[Callable[[Any], Any], Any] = {}

    def __repr__(self) -> str:
        return f"RayCluster({self.address!r}, max_retries={self.max_retries})"

    def __enter__(self) -> RayCluster:
        ray = self._ray
        if self._depth == 0 and not ray.is_initialized():
            try:
                ray.init(address=self.address, log_to_driver=False, logging_level=logging.WARNING)
            except ConnectionError as error:
                raise ConnectionError(
                    f"no Ray cluster at {self.address!r} ({error}); start one with `ray start "
                    "--head` or pass the head's HOST:PORT to --cluster"
                ) from error
            self._connected_here = True
        self._depth += 1
        cpus = ray.cluster_resources().get("CPU", 0.0)
        self.slots = max(1, int(cpus // self.cpus_per_unit))
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._depth -= 1
        if self._depth == 0 and self._connected_here:
            self._ray.shutdown()
            self._connected_here = False
            self._remote.clear()

    def completed(
        self, function: Callable[[Any], Any], units: Sequence[tuple[int, Any]]
    ) -> Iterator[tuple[int, Any]]:
        if self._depth == 0:
            raise RuntimeError("RayCluster.completed runs inside `with cluster:`")
        ray = self._ray
        if function not in self._remote:
            self._remote[function] = ray.remote(
                num_cpus=self.cpus_per_unit, max_retries=self.max_retries, retry_exceptions=False
            )(function)
        remote = self._remote[function]
        pending: dict[Any, int] = {}
        queue = iter(units)
        try:
            while True:
                for index, unit in queue:
                    pending[remote.remote(unit)] = index
                    if len(pending) >= IN_FLIGHT_PER_SLOT * self.slots:
                        break
                if not pending:
                    return
                (ready,), _ = ray.wait(list(pending), num_returns=1)
                index = pending.pop(ready)
                yield index, ray.get(ready)
        finally:
            for reference in pending:
                ray.cancel(reference)
