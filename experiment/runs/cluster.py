"""Where a sweep's chunks run: this process, local worker processes, or a Dask cluster.

:func:`map_chunks` calls ``fn(*args)`` for every tuple of ``args`` and hands
each result to ``on_result`` as it comes (in any order; the callers' results
do not depend on it). Three engines, one call:

* ``jobs == 1`` and no cluster: in this process, one after the other;
* ``jobs > 1``: a pool of ``jobs`` local worker processes (``spawn``);
* ``cluster="tcp://host:8786"``: the scheduler of a running Dask
  distributed cluster (``dask scheduler`` and ``dask worker ADDRESS`` on the
  machines, each with this package installed at the same version). Dask is
  the optional extra ``cluster`` (``pip install 'dyrac-bench[cluster]'``);
  without it only the local engines exist.

Why Dask distributed, not Ray: the work is a flat map of independent pure
function calls on small picklable arguments, which Dask's ``Client.map`` and
``as_completed`` do with a pure-Python package (no daemon written in another
language, no object store to size, wheels for every Python the project
supports), and a cluster is two commands on machines that have Python.
Ray's actors, object store and autoscaler serve workloads this one does not
have.

On Ctrl-C (or SIGTERM made KeyboardInterrupt) the local pool is terminated
and the cluster's pending futures are cancelled; every result handed to
``on_result`` before that is kept by the caller.
"""

from __future__ import annotations

import multiprocessing
from typing import Any, Callable, Sequence

from dyrac.harness.config import ConfigError


def _call(packed: tuple[Callable[..., Any], tuple]) -> Any:
    fn, args = packed
    return fn(*args)


def have_dask() -> bool:
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


def map_chunks(fn: Callable[..., Any], args: Sequence[tuple], jobs: int = 1, cluster: str | None = None,
               on_result: Callable[[Any], None] | None = None) -> None:
    """Run ``fn(*a)`` for every ``a`` in ``args`` on the chosen engine (see the module)."""
    take = on_result or (lambda r: None)
    if cluster is not None:
        _on_dask(fn, args, cluster, take)
        return
    if jobs < 1:
        raise ConfigError(f"jobs must be at least 1, got {jobs}")
    if jobs == 1 or len(args) == 1:
        for a in args:
            take(fn(*a))
        return
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(min(jobs, len(args))) as pool:
        for result in pool.imap_unordered(_call, [(fn, a) for a in args], chunksize=1):
            take(result)


def _on_dask(fn: Callable[..., Any], args: Sequence[tuple], address: str,
             take: Callable[[Any], None]) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ConfigError("--cluster needs Dask distributed: pip install 'dyrac-bench[cluster]'") from None
    try:
        client = Client(address, timeout="5s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"--cluster {address}: cannot reach the scheduler ({exc})") from None
    futures = []
    try:
        futures = [client.submit(fn, *a, pure=False) for a in args]
        for fut in as_completed(futures):
            take(fut.result())
    finally:
        for f in futures:
            if not f.done():
                f.cancel()
        client.close()
