"""Parallel sweeps: worker processes on one machine, or a Dask cluster.

The GIL is held during an IDA solve, so parallelism is by processes.  Each task is a
picklable description (a frozen dataclass of numbers and a ``Prony``); the scene is
rebuilt inside the worker, since compiled kernels do not pickle.  Results come back in
the order of the tasks and equal the serial ones: the same deterministic computation
runs on each item, wherever it runs.
"""

from __future__ import annotations

import multiprocessing
import sys
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Iterable, Sequence

__all__ = ["sweep", "show_progress", "WorkerDied"]


class WorkerDied(RuntimeError):
    """A worker process of a local sweep ended abruptly (a crash, a kill, out of memory)."""


def show_progress(quiet: bool = False) -> bool:
    """Progress bars only for a person watching: not quiet and stderr is a terminal."""
    return not quiet and sys.stderr.isatty()


def _bar(total: int, desc: str, enabled: bool):
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, disable=not enabled, leave=False, file=sys.stderr)


def sweep(fn: Callable[[Any], Any], items: Iterable[Any], workers: int | None = 2,
          client=None, scheduler: str | None = None, progress: bool = False,
          desc: str = "sweep") -> list[Any]:
    """Apply ``fn`` to every item, in parallel, and return the results in item order.

    Parameters
    ----------
    fn : callable
        A module-level function (it is pickled by reference).
    items : iterable
        Picklable task descriptions.
    workers : int or None, default 2
        Local worker processes; ``1`` (or ``0``/``None``) runs serially in this process.
    client : dask.distributed.Client, optional
        Run on this Dask cluster instead of local processes.
    scheduler : str, optional
        Address of a Dask scheduler (``tcp://host:port``); a client is opened and
        closed around the sweep.  Needs the ``dask`` extra.
    progress : bool
        Show a tqdm bar (callers pass :func:`show_progress`).
    desc : str
        Label of the bar.

    Returns
    -------
    list
        ``[fn(item) for item in items]``.
    """
    items: Sequence[Any] = list(items)
    if client is not None and scheduler is not None:
        raise ValueError("give either client or scheduler, not both")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 0):
        raise ValueError(f"workers must be a non-negative integer, got {workers!r}")
    if scheduler is not None:
        Client = _dask_client_class()
        try:
            with Client(scheduler, timeout="10s") as own:
                return _dask(fn, items, own, progress, desc)
        except OSError as exc:
            raise OSError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
    if client is not None:
        return _dask(fn, items, client, progress, desc)
    with _bar(len(items), desc, progress) as bar:
        if not workers or workers == 1 or len(items) <= 1:
            out = []
            for item in items:
                out.append(fn(item))
                bar.update()
            return out
        # spawn, not fork: a fork taken after a solve in this process can inherit a
        # held lock of the threaded sparse solver and hang the child.
        ctx = multiprocessing.get_context("spawn")
        try:
            with ProcessPoolExecutor(max_workers=min(workers, len(items)),
                                     mp_context=ctx) as pool:
                futures = [pool.submit(fn, item) for item in items]
                for f in _as_completed(futures):
                    bar.update()
                return [f.result() for f in futures]
        except BrokenProcessPool:
            raise WorkerDied(f"a worker process of the {desc} sweep died abruptly (a crash, "
                             "a kill or out of memory); rerun with --workers 1 to see "
                             "where") from None


def _as_completed(futures):
    from concurrent.futures import as_completed
    for f in as_completed(futures):
        f.result()  # surface the first failure as soon as it happens
        yield f


def _dask_client_class():
    try:
        from dask.distributed import Client
    except ImportError:
        raise ValueError("a Dask scheduler needs the optional extra: "
                         "pip install 'kelvinnet[dask]'") from None
    return Client


def _dask(fn, items, client, progress: bool, desc: str) -> list[Any]:
    from dask.distributed import as_completed
    # pure=False: equal items are still separate runs (no silent result sharing).
    futures = client.map(fn, items, pure=False)
    with _bar(len(items), desc, progress) as bar:
        for _ in as_completed(futures):
            bar.update()
    return client.gather(futures)
