"""The batch engine on a Dask cluster: the same rows as on local processes. The test starts its own
``distributed.LocalCluster`` (two single-threaded worker processes) and skips where dask is absent."""

from __future__ import annotations

import pytest

from pneumo_cli.errors import PneumoError
from pneumo_cli.study import parse, run_study

distributed = pytest.importorskip("distributed")

from pneumo_cli.batch_dask import DaskExecutor, scheduler_address  # noqa: E402

STUDY = {
    "name": "dask", "controllers": ["backstepping", "inverse-dynamics"], "gain_sets": ["experiment"],
    "trajectories": ["sine-1hz"], "sensors": ["full"], "repetitions": 1, "duration": 0.3,
    "random": {"samples": 2, "seed": 3, "parameters": {"load.moving_mass": {"uniform": [1.2, 2.4], "unit": "kg", "applies": "plant"}}},
}


def _comparable(rows):
    return [{k: v for k, v in r.items() if k not in ("seconds", "folder")} for r in rows]


@pytest.mark.slow
def test_a_dask_cluster_gives_the_rows_of_local_processes(tmp_path):
    definition = parse(STUDY, "dask.yaml")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        address = cluster.scheduler_address.replace("tcp://", "dask://")
        on_dask = run_study(definition, out=tmp_path / "dask", executor=address, plots=False)
        assert cluster.scheduler_info["workers"]  # still up: the study does not stop a cluster it did not start
    local = run_study(definition, out=tmp_path / "local", executor="local:2", plots=False)
    assert len(on_dask.rows) == 4 and all(r["status"] == "ok" for r in on_dask.rows)
    assert _comparable(on_dask.rows) == _comparable(local.rows)
    assert all(r["folder"].startswith(str(tmp_path / "dask")) for r in on_dask.rows)


def test_addresses():
    assert scheduler_address("dask://10.0.0.5:8786") == "tcp://10.0.0.5:8786"
    assert scheduler_address("tls://head:8786") == "tls://head:8786"
    with pytest.raises(PneumoError, match="dask://HOST:PORT"):
        scheduler_address("dask://nohostport")


def test_no_scheduler_is_a_one_line_error():
    with pytest.raises(PneumoError, match="no Dask scheduler answered at tcp://127.0.0.1:9"):
        DaskExecutor("dask://127.0.0.1:9", timeout_s=1.0)


@pytest.mark.slow
def test_run_batch_on_dask_returns_outcomes_in_spec_order_whatever_order_they_finish(tmp_path):
    """Runs of very unequal lengths (the longest first) finish out of order on two workers; the
    outcomes come back in spec order, each with its own run's tick count."""
    import functools

    from pneumo_cli.batch import RunSpec, run_batch, run_spec

    durations = [2.0, 0.05, 1.0, 0.1, 0.5, 0.2]
    specs = [RunSpec(key=f"run-{i}", ctrl="backstepping", traj="sine-1hz", duration=d) for i, d in enumerate(durations)]
    plain = functools.partial(run_spec)  # not run_spec itself: every run goes to the cluster, none to the local kernel
    finished = []
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        executor = DaskExecutor(cluster.scheduler_address.replace("tcp://", "dask://"))
        try:
            outcomes = run_batch(specs, executor, on_outcome=lambda o: finished.append(o.key), fn=plain)
        finally:
            executor.close()
    assert [o.key for o in outcomes] == [s.key for s in specs]
    assert [o.metrics["ticks"] for o in outcomes] == [round(d * 1000) for d in durations]
    assert sorted(finished) == sorted(s.key for s in specs)
