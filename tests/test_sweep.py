"""Sweeps: local processes and a real Dask LocalCluster give the serial numbers."""

import numpy as np
import pytest

from kelvinnet.app.scenes import ModulusTask, paper_spectrum, run_modulus_task
from kelvinnet.app.sweep import sweep

TASKS = [ModulusTask(w, ("device",), paper_spectrum(), rtol=1e-9, periods=3.0,
                     samples_per_period=40) for w in (1e-3, 1e-1, 1.0)]


def _numbers(results):
    return np.array([[r.omega, r.storage, r.loss, r.steps] for r in results])


@pytest.fixture(scope="module")
def serial():
    return _numbers(sweep(run_modulus_task, TASKS, workers=1))


def test_processes_equal_serial(serial):
    assert np.array_equal(_numbers(sweep(run_modulus_task, TASKS, workers=2)), serial)


def test_dask_local_cluster_equals_serial(serial):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            via_client = _numbers(sweep(run_modulus_task, TASKS, client=client))
        via_address = _numbers(sweep(run_modulus_task, TASKS, scheduler=cluster.scheduler_address))
    assert np.array_equal(via_client, serial)
    assert np.array_equal(via_address, serial)


def test_order_is_kept():
    out = sweep(abs, [-3, 1, -2, 5], workers=2)
    assert out == [3, 1, 2, 5]


def test_bad_arguments():
    with pytest.raises(ValueError, match="workers"):
        sweep(abs, [1], workers=-1)
    with pytest.raises(ValueError, match="client or scheduler"):
        sweep(abs, [1], client=object(), scheduler="tcp://127.0.0.1:1")


def _die(x):
    import os
    os._exit(3)  # a worker that ends abruptly, as a crash or a kill does


def test_a_dead_worker_is_a_clear_error():
    from kelvinnet.app.sweep import WorkerDied
    with pytest.raises(WorkerDied, match="worker process of the demo sweep died"):
        sweep(_die, [1, 2], workers=2, desc="demo")
