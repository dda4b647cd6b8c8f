"""Archives that outgrow one machine: ``station batch --scheduler`` analyses on Dask distributed.

The workers analyse videos and hand their analyses back; the coordinating process (the one that
ran ``station batch``) stores each as it arrives, so the run log has one writer and stays
consistent, resumable and free of duplicates, as with local processes. A worker needs the same
station version (checked before any video is sent) and read access to the videos at the paths
this process sees them by; a video a worker cannot read fails alone, named, and the others go on.

Dask is an optional dependency (``pip install 'station[dask]'``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

from station import __version__
from station.errors import StationError

K = TypeVar("K")
R = TypeVar("R")

LOCAL = "local"


def _station_version() -> str:
    import station

    return station.__version__


# How long a scheduler's address is tried before it is called unreachable (Dask's own default).
CONNECT_TIMEOUT_S = 10.0


def on_cluster(scheduler: str, workers: int, fn: Callable[..., R],
               tasks: Sequence[tuple[K, tuple[Any, ...]]]) -> Iterator[tuple[K, R]]:
    """``fn(*args)`` for each (key, args) on the cluster, yielded (key, result) as they finish.

    ``scheduler``: ``"local"`` for a cluster of ``workers`` processes on this machine, else the
    scheduler's address (``tcp://host:8786``). Raises :class:`StationError` when Dask is not
    installed, the scheduler cannot be reached, or a worker runs another station version.
    """
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError as err:
        raise StationError("--scheduler needs Dask distributed: pip install 'station[dask]'") from err
    cluster = None
    try:
        if scheduler == LOCAL:
            cluster = LocalCluster(n_workers=max(1, workers), threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
        else:
            client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
    except (OSError, TimeoutError) as err:
        if cluster is not None:
            cluster.close()
        raise StationError(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({err})") from err
    try:
        versions = client.run(_station_version)
        other = {w: v for w, v in versions.items() if v != __version__}
        if other:
            raise StationError(f"--scheduler {scheduler}: worker(s) run another station version "
                               f"({', '.join(f'{w}: {v}' for w, v in sorted(other.items()))}; this is "
                               f"{__version__}): install the same version on every worker")
        futures = {client.submit(fn, *args, pure=False): key for key, args in tasks}
        for future in as_completed(futures):
            yield futures[future], future.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
