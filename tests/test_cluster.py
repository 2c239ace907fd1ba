"""Sweeps and frontiers on a Dask cluster (study/cluster.py, ``--cluster``): a real 2-worker
``LocalCluster`` on this machine, a worker killed with SIGKILL mid-sweep, Ctrl-C, joining by address
and by scheduler file, bad specs.

Every run here uses the sweep tests' grid and chunks (tests/test_sweep.py: 3 lanes, 0.02 s, RK4),
so the workers (one core each, of the suite's two host devices: conftest.py) load the 8-lane
single-device program the in-process tests compile, from the session's compilation cache and
program store, instead of compiling their own.
"""

import json
import logging
import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
import xarray as xr

import blfdsc_jax as bj
from blfdsc_jax.cli import main
from blfdsc_jax.study import cluster as C, spec as S
from blfdsc_jax.study.engine import RunReport

AXES = ["--axis", "k_zeta=4:10:3", "--axis", "theta0=0,0.6,1.2"]
FAST = ["--horizon", "0.02", "--chunk", "3", "--quiet"]
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def client():
    """Two worker processes of one thread (core) each, as ``--cluster local:2`` starts them."""
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR) as lc, Client(lc) as c:
        yield c


@pytest.fixture(scope="module")
def in_process(tmp_path_factory):
    out = tmp_path_factory.mktemp("inproc") / "full"
    assert main(["sweep", *AXES, *FAST, "--out", str(out)]) == 0
    return out


def study(k_zeta="4:10:3"):
    st = S.Study(name="cli")
    st.axes = [S.parse_axis("k_zeta", k_zeta), S.parse_axis("theta0", "0,0.6,1.2")]
    st.horizon, st.chunk = 0.02, 3
    return st


def assert_same_results(a, b):
    """Every variable and coordinate identical (values, dtypes, attributes), and the dataset's
    attributes but ``device``, which says where the chunks ran."""
    a = a if isinstance(a, xr.Dataset) else bj.load_results(str(a))
    b = b if isinstance(b, xr.Dataset) else bj.load_results(str(b))
    assert sorted(a.data_vars) == sorted(b.data_vars) and len(a.data_vars) > 50
    xr.testing.assert_identical(a.drop_attrs(deep=False), b.drop_attrs(deep=False))
    assert {k: v for k, v in a.attrs.items() if k != "device"} == {k: v for k, v in b.attrs.items() if k != "device"}


def built_per_worker(client):
    """How many programs each worker process built (schemes.compiled's cache misses)."""
    def misses():
        from blfdsc_jax.sim.schemes import compiled

        return compiled.cache_info().misses

    return client.run(misses)


def test_a_worker_killed_mid_sweep_loses_nothing(in_process, tmp_path):
    """`blfdsc sweep --cluster local:2` with one worker SIGKILLed while it holds chunk 1 (after
    computing it, before returning it): the scheduler reruns the chunk on a live worker (the nanny
    restarts the dead one), and the dataset is identical to the in-process run's, every variable.
    The opening line names the cluster, its workers and the dashboard; the chunks carry the
    in-process identity: an in-process rerun reuses all of them."""
    out, marker = tmp_path / "killed", tmp_path / "killed-worker.pid"
    env = dict(os.environ, BLFDSC_TEST_KILL_WORKER=f"chunk-1:{marker}")
    proc = subprocess.run([sys.executable, "-m", "blfdsc_jax.cli", "sweep", *AXES, *FAST[:-1], "--out", str(out),
                           "--cluster", "local:2"], env=env, capture_output=True, text=True, timeout=300, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    killed = int(marker.read_text())  # the worker wrote its pid, then killed itself
    assert not os.path.exists(f"/proc/{killed}")  # really gone (the command itself exited 0)
    assert "chunks of 3 lanes on dask cluster local:2 (2 workers, 1 core each; dashboard http://127.0.0.1:" in proc.stderr
    assert sorted(os.listdir(out / "chunks")) == [f"chunk_0000{c}.npz" for c in range(3)]
    assert_same_results(out, in_process)
    assert bj.load_results(str(out)).attrs["device"] == "cpu:cpu x1 per worker, dask cluster"
    report = RunReport()
    bj.run_study(study(), str(out), progress=False, heatmaps=False, report=report)
    assert (report.reused, report.computed, report.rejected) == (3, 0, [])


def test_run_study_on_a_client_equals_in_process(client, in_process, tmp_path):
    """bj.run_study(cluster=Client): the workers run the chunks on one device each (the core each
    was given), the client writes them.  A worker's first chunk loads the program the in-process
    run compiled (the three programs init/advance/finalize are compilation-cache hits, not
    compiles); its later chunks reuse it in memory (nothing loaded or compiled); each worker
    builds the program once, whatever it ran."""
    out = tmp_path / "api"
    report = RunReport()
    ds = bj.run_study(study(), str(out), progress=False, heatmaps=False, cluster=client, report=report)
    assert_same_results(ds, in_process)
    assert_same_results(out, in_process)
    assert sorted(t["chunk"] for t in report.tasks) == [0, 1, 2] and report.computed == 3
    assert {t["devices"] for t in report.tasks} == {1}
    first = [t for t in report.tasks if t["built"]]
    assert first and all(t["xla"]["hits"] >= 3 for t in first), report.tasks
    assert all(t["xla"]["hits"] == t["xla"]["misses"] == 0 for t in report.tasks if not t["built"]), report.tasks
    assert all(n <= 1 for n in built_per_worker(client).values())  # 3 chunks, 2 workers: one reused it
    assert client.status == "running" and len(client.nthreads()) == 2  # the caller's cluster is left running


def test_ctrl_c_cancels_the_futures_and_keeps_the_finished_chunks(client, in_process, tmp_path, monkeypatch):
    """Ctrl-C while the chunks run (all 3 in flight on 2 workers) as the second one arrives: the
    first is kept, every task still pending is cancelled on the scheduler, and the rerun computes
    only the other two."""
    from blfdsc_jax.study.chunks import ChunkStore

    out = tmp_path / "int"
    save = ChunkStore.save

    def save_then_interrupt(self, c, cells, arrays):
        if os.listdir(self.dir):
            raise KeyboardInterrupt
        save(self, c, cells, arrays)

    monkeypatch.setattr(ChunkStore, "save", save_then_interrupt)
    report = RunReport()
    with pytest.raises(KeyboardInterrupt):
        bj.run_study(study(), str(out), progress=False, heatmaps=False, cluster=client, report=report)
    monkeypatch.undo()
    assert report.computed == 1 and len(os.listdir(out / "chunks")) == 1 and not (out / "results.nc").exists()

    def ours(dask_scheduler):
        return [str(k) for k in dask_scheduler.tasks if str(k).startswith("blfdsc-chunk")]

    deadline = time.monotonic() + 60  # cancel() returns once the scheduler was told; it forgets them then
    while client.run_on_scheduler(ours) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert client.run_on_scheduler(ours) == []
    again = RunReport()
    ds = bj.run_study(study(), str(out), progress=False, heatmaps=False, cluster=client, report=again)
    assert (again.reused, again.computed) == (1, 2)
    assert_same_results(ds, in_process)


def test_joining_a_cluster_by_scheduler_file_and_by_address(client, in_process, tmp_path):
    """`cluster=` a scheduler file (what `dask scheduler --scheduler-file` writes) or the
    scheduler's tcp:// address joins the running cluster (and leaves it running)."""
    import io

    info = tmp_path / "scheduler.json"
    info.write_text(json.dumps({"address": client.scheduler.address, "type": "Scheduler"}))
    for spec, name in ((str(info), f"{client.scheduler.address} (from {info})"),
                       (client.scheduler.address, client.scheduler.address)):
        out, err = tmp_path / f"joined{len(name)}", io.StringIO()
        bj.run_study(study(), str(out), heatmaps=False, cluster=spec, stream=err)
        assert f"cluster: dask cluster {name} (2 workers, 1 core each; dashboard http://" in err.getvalue()
        assert "wait idle" not in err.getvalue()  # 3 chunks for 2 workers
        assert_same_results(out, in_process)
    assert client.status == "running" and len(client.nthreads()) == 2


def test_a_frontier_on_the_cluster_equals_in_process(client, tmp_path):
    """`blfdsc frontier --cluster tcp://...`: the scan (2 chunks of 3 lanes) and every bisection
    iteration run as tasks; the frontier is identical to the in-process one, every variable."""
    from blfdsc_jax.study import frontier as F

    st = S.Study(name="fr", horizon=0.02)
    st.chunk = 3
    fs = F.FrontierSpec(along="theta0", lo=0.0, hi=1.2, study=st, outcome="max_abs_pitch<0.5", tol=1e-2, scan=5)
    here = F.run_frontier(fs, str(tmp_path / "here"), plots=False)
    assert main(["frontier", "--along", "theta0=0:1.2", "--outcome", "max_abs_pitch<0.5", "--scan", "5", "--tol", "1e-2",
                 "--horizon", "0.02", "--chunk", "3", "--quiet", "--out", str(tmp_path / "there"),
                 "--cluster", client.scheduler.address]) == 0
    there = bj.load_frontier(str(tmp_path / "there"))
    assert int(there.attrs["iterations"]) >= 4 and bool(there["resolved"].isel(crossing=0))
    xr.testing.assert_identical(here, there)
    assert all(n <= 1 for n in built_per_worker(client).values())


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _bad_specs(tmp_path, silent_port):
    garbage, nameless = tmp_path / "garbage.json", tmp_path / "nameless.json"
    garbage.write_text("{not json")
    nameless.write_text(json.dumps({"type": "Scheduler"}))
    return [
        (["--cluster", "local:0"], "cluster: local:N takes a positive number N of worker processes, got 'local:0'"),
        (["--cluster", "local:two"], "local:N takes a positive number N"),
        (["--cluster", "local"], "local:N takes a positive number N"),
        (["--cluster", "local:99"], "cluster: local:99 asks for 99 worker processes, but this process may run on"),
        (["--cluster", "tcp://host"], "cluster: a scheduler address is tcp://HOST:PORT (or tls://) with a port"),
        (["--cluster", "tcp://:8786"], "a scheduler address is tcp://HOST:PORT"),
        (["--cluster", "tcp://h:99999"], "a scheduler address is tcp://HOST:PORT"),
        (["--cluster", "udp://h:1"], "a scheduler address is tcp://HOST:PORT"),
        (["--cluster", "nowhere.json"], "cluster must be local:N, tcp://HOST:PORT or a scheduler file (scheduler.json), "
                                        "got 'nowhere.json' (no such file)"),
        (["--cluster", str(garbage)], "is not a dask scheduler file (JSON with the scheduler's address)"),
        (["--cluster", str(nameless)], "is not a dask scheduler file"),
        (["--cluster", "local:1", "--devices", "1"], "--devices applies to a run in this process; with --cluster"),
        (["--cluster", str(tmp_path)], f"got {str(tmp_path)!r} (a directory, not a scheduler file)"),
        # nothing listens: refused at once, not after Dask's connect timeout
        (["--cluster", f"tcp://127.0.0.1:{_free_port()}"], "cluster: no dask scheduler listens at tcp://127.0.0.1:"),
        # something listens but never answers as a scheduler: Dask's connect timeout (1 s here)
        (["--cluster", f"tcp://127.0.0.1:{silent_port}"], "cluster: no dask scheduler answered at tcp://127.0.0.1:"),
    ]


@pytest.mark.parametrize("command", ["sweep", "frontier"])
def test_bad_cluster_specs_one_line_exit_2_nothing_written(command, tmp_path, capsys):
    import dask

    extra = ["--along", "theta0=0:1"] if command == "frontier" else AXES
    silent = socket.socket()
    silent.bind(("127.0.0.1", 0))
    silent.listen(8)  # connections complete in the backlog; nothing ever reads or answers them
    with silent, dask.config.set({"distributed.comm.timeouts.connect": "1s"}):  # the unanswered address
        for argv, msg in _bad_specs(tmp_path, silent.getsockname()[1]):
            out = tmp_path / "o"
            code = main([command, *extra, *argv, "--horizon", "0.02", "--quiet", "--out", str(out)])
            err = capsys.readouterr().err.strip().splitlines()
            assert code == 2 and len(err) == 1 and err[0].startswith("blfdsc: error: ") and msg in err[0], (argv, err)
            assert not out.exists(), argv


def test_distributed_is_gone(tmp_path, capsys):
    """--distributed (jax.distributed, a fixed split, polling) was replaced by --cluster."""
    assert main(["sweep", *AXES, *FAST, "--distributed", "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.strip() == "blfdsc: error: unrecognized arguments: --distributed"
    assert not (tmp_path / "o").exists()


def test_the_api_checks_its_cluster_argument(tmp_path):
    for cluster, msg in ((42, "or a distributed.Client; got a int"), ("local:0", "local:N takes a positive number")):
        with pytest.raises(bj.StudyError, match=msg):
            bj.run_study(study(), str(tmp_path / "o"), cluster=cluster, progress=False)
        with pytest.raises(bj.StudyError, match=msg):
            bj.frontier("theta0", 0.0, 1.0, horizon=0.02, cluster=cluster)
    with pytest.raises(bj.StudyError, match="devices: with a cluster each worker"):
        bj.run_study(study(), str(tmp_path / "o"), cluster="local:1", devices=1, progress=False)
    assert not (tmp_path / "o").exists()


def test_a_run_with_fewer_chunks_than_workers_says_how_to_use_them():
    """A chunk is one task: the default study (64 cells, chunks of 1,024) on local:2 is one task, and
    one worker would wait idle unseen; the note names the chunk that gives each worker one."""
    assert C.idle_note(2, 1, 64, 1024) == ("note: 1 chunk of 64 lanes for 2 workers: a chunk is one task, so 1 worker "
                                           "will wait idle; chunk = 32 (--chunk 32) gives each worker one")
    assert C.idle_note(8, 3, 2500, 1024).startswith("note: 3 chunks of 1024 lanes for 8 workers: a chunk is one task, "
                                                    "so 5 workers will wait idle; chunk = 313 ")
    assert C.idle_note(2, 2, 64, 32) == "" and C.idle_note(2, 5, 9, 2) == ""


def test_local_workers_ignore_ctrl_c_and_one_worker_is_described_as_one():
    """Ctrl-C in a terminal reaches the whole process group: a local:N worker ignores it (the
    client cancels and closes the cluster) instead of dying with a KeyboardInterrupt traceback
    under the client's one-line message; a worker restarted by its nanny too (the preload)."""
    import signal

    pool = C.open_pool("local:1")
    try:
        def disposition():
            import signal as sg

            return sg.getsignal(sg.SIGINT) == sg.SIG_IGN

        assert list(pool.client.run(disposition).values()) == [True]
        cores = next(iter(pool.workers().values()))
        assert pool.describe().startswith(f"dask cluster local:1 (1 worker, {cores} core{'s' if cores > 1 else ''}; ")
        pool.client.restart()  # the nanny starts a new worker process: the preload runs there too
        assert list(pool.client.run(disposition).values()) == [True]
    finally:
        pool.close()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the client's own is left alone
