"""Sweeps and frontiers on a Dask cluster (``dask.distributed``): every chunk is one task.

``cluster`` (``--cluster``, ``bj.run_study(..., cluster=)``, ``bj.frontier(..., cluster=)``) is

* ``local:N``: a ``distributed.LocalCluster`` of N worker processes on this machine, started for
  the run and closed after it (at most one per core: each worker is given ``cores // N`` of them);
* ``tcp://HOST:PORT`` (or ``tls://``): the scheduler of an existing cluster;
* the path of a scheduler file (``dask scheduler --scheduler-file scheduler.json``, the HPC habit);
* from Python also a ``distributed.Client`` (its cluster is left running).

The client (this process) plans the chunks exactly as an in-process run does and submits each as a
task (:func:`_task`); a worker runs it with :func:`compute_lanes`, the very function an in-process
run calls, and returns the arrays; the client alone writes the chunk files and the dataset.  At most
two tasks per worker are in flight (one running, one queued), so a slow worker holds back two
chunks at most and the others keep taking new ones.

**A worker's devices.**  A worker runs one chunk at a time (a lock: a worker of several threads
takes no second chunk while one runs) and splits its lanes over one JAX host device per core it is
given: its Dask ``nthreads`` (``LocalCluster``'s ``threads_per_worker``, ``dask worker --nthreads``,
``SLURMCluster(cores=...)`` with one process), at most the cores its affinity allows.  The count is
set (``jax_num_cpu_devices``) before the worker's first JAX computation, and XLA's thread pools are
sized to those cores too (:func:`_thread_pools_sized`); where ``XLA_FLAGS`` already forces a host
device count (the test suite's two), that count is kept and the chunk uses ``min(cores, count)`` of
the devices.  A GPU worker uses every GPU it sees.

**The same compiled program.**  A worker builds a program once per process (the in-memory cache of
:func:`blfdsc_jax.sim.schemes.compiled`, keyed by the program, which a worker rebuilds from the
study so that its reference is the built-in object itself), loaded from the program store and the
compilation cache (:mod:`blfdsc_jax.cache`; a cluster shares them on a shared path), so only the
first chunk of a fresh worker pays the load; every task reports whether it built the program.

**Identity.**  Before anything is written the client asks one worker what it computes with
(:func:`blfdsc_jax.provenance.identity`): the package, its source hash and JAX must be the
client's, and the chunks carry the client's identity with the workers' device kind, so resume,
``--force`` and the identity checks work as in-process; a task computed by another identity stops
the run (the finished chunks are kept).

**Faults.**  A worker that dies (``kill -9``, a lost node) loses nothing: the scheduler reruns its
tasks on the other workers (a ``LocalCluster``'s nanny also restarts it); a task whose workers died
``distributed.scheduler.allowed-failures`` + 1 times (default 4) ends the run with one line.  Ctrl-C
(or any error) cancels the futures still pending; the chunks already written stay.

Test hook: ``BLFDSC_TEST_KILL_WORKER=<task tag>:<marker path>`` kills the worker running that task
(SIGKILL, after computing it, before returning it) the first time, creating the marker first.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import threading
import time
import uuid
from dataclasses import dataclass

import numpy as np

from .spec import StudyError

RULE = "cluster must be local:N, tcp://HOST:PORT or a scheduler file (scheduler.json)"
IN_FLIGHT_PER_WORKER = 2
"""Tasks submitted per connected worker at a time: one running, one waiting to start at once."""


# ----------------------------------------------------------------------------- one batch of lanes

def compute_lanes(flat, cfg, sensitivities=(), devices=None, progress=None) -> dict:
    """The metrics of the lanes ``flat`` (canonical arrays, leading axis the lanes), NumPy.

    What every chunk of a sweep and every batch of a frontier runs, in this process or in a
    worker's task: :func:`blfdsc_jax.sim.rollout.run_flat` over ``devices``; with ``sensitivities``
    the sensitivity program instead (one device, progress reported once at the end), its invalid
    lanes masked as a plain run's are.
    """
    from ..sim import rollout as R

    if sensitivities:
        from ..sim.sensitivity import run_flat_with_sensitivities

        out = R.mask_invalid(run_flat_with_sensitivities(flat, cfg, tuple(sensitivities)),
                             R.invalid_reasons(flat, cfg.reference))
        if progress is not None:
            units = R.progress_units(cfg)
            progress(units, units)
        return out
    out, _ = R.run_flat(flat, cfg, progress=progress, devices=devices)
    return out


# ----------------------------------------------------------------------------- the spec

@dataclass(frozen=True)
class Spec:
    """A parsed ``cluster`` text: ``kind`` "local" (``value`` the worker count) or "address"
    (``value`` the scheduler's address, also from a scheduler file)."""

    kind: str
    value: object
    text: str


def parse_spec(text) -> Spec:
    """``local:N`` | ``tcp://HOST:PORT`` | a scheduler file; :class:`StudyError` (one line) otherwise."""
    from ..sim.devices import cpu_cores

    if not isinstance(text, str) or not text.strip():
        raise StudyError(f"{RULE}, got {text!r}")
    t = text.strip()
    if t == "local" or t.startswith("local:"):
        n = t[len("local:"):]
        if not n.isdigit() or int(n) < 1:
            raise StudyError(f"cluster: local:N takes a positive number N of worker processes, got {t!r}")
        cores = cpu_cores()
        if int(n) > cores:
            raise StudyError(f"cluster: {t} asks for {int(n)} worker processes, but this process may run on {cores} CPU "
                             f"core(s) and each worker needs one of its own: use local:{cores} or fewer")
        return Spec("local", int(n), t)
    if "://" in t:
        scheme, rest = t.split("://", 1)
        host, sep, port = rest.rpartition(":")
        if scheme not in ("tcp", "tls") or not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
            raise StudyError(f"cluster: a scheduler address is tcp://HOST:PORT (or tls://) with a port from 1 to 65535, "
                             f"got {t!r}")
        return Spec("address", t, t)
    if os.path.isdir(t):
        raise StudyError(f"{RULE}, got {t!r} (a directory, not a scheduler file)")
    if not os.path.isfile(t):
        raise StudyError(f"{RULE}, got {t!r} (no such file)")
    try:
        with open(t) as fh:
            info = json.load(fh)
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise StudyError(f"cluster: {t!r} is not a dask scheduler file (JSON with the scheduler's address): "
                         f"{type(e).__name__}") from None
    address = info.get("address") if isinstance(info, dict) else None
    if not isinstance(address, str) or "://" not in address:
        raise StudyError(f"cluster: {t!r} is not a dask scheduler file (JSON with the scheduler's \"address\")")
    return Spec("address", address, t)


def _no_answer(address: str, timeout, e: BaseException) -> StudyError:
    """The one line for a scheduler that did not answer within ``timeout``."""
    return StudyError(f"cluster: no dask scheduler answered at {address} within {timeout} "
                      f"({type(e).__name__}; distributed.comm.timeouts.connect)")


def _check_scheduler(address: str, timeout) -> None:
    """:class:`StudyError` unless a Dask scheduler answers at ``address`` (tcp:// or tls://) within
    ``timeout`` (``distributed.comm.timeouts.connect``), before ``distributed.Client`` is made:

    * nothing listens (the connection is refused at once): said at once, not after Dask's retries
      for the whole timeout (30 s); a host that does not answer, or an unknown one, goes on;
    * a port that accepts connections but never completes Dask's handshake (another service, a
      stale forward) left ``distributed.Client`` waiting for ever (no timeout covered it): the
      handshake is bounded by ``timeout``.  Skipped where an event loop already runs in this thread
      (a notebook): Dask's own client then decides."""
    import asyncio
    import socket

    import dask.utils
    from distributed.comm import connect

    host, _, port = address.split("://", 1)[1].rpartition(":")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=5).close()
    except ConnectionRefusedError:
        raise StudyError(f"cluster: no dask scheduler listens at {address} (connection refused)") from None
    except (OSError, ValueError):  # no answer, an unknown host: the handshake below says what it finds
        pass
    seconds = dask.utils.parse_timedelta(timeout, "s")

    async def probe():
        comm = await asyncio.wait_for(connect(address, timeout=seconds), seconds + 1)
        await comm.close()

    try:
        asyncio.get_running_loop()
        return
    except RuntimeError:
        pass
    try:
        asyncio.run(probe())
    except (OSError, asyncio.TimeoutError, TimeoutError) as e:
        raise _no_answer(address, timeout, e) from None


def _distributed():
    try:
        import distributed
    except ImportError:
        raise StudyError("cluster: needs dask.distributed: pip install 'blfdsc_jax[cluster]' "
                         "(or pip install 'dask[distributed]')") from None
    return distributed


# ----------------------------------------------------------------------------- the client side

class Pool:
    """A connected cluster: its ``client``, what this process started (closed by :meth:`close`)
    and how to run batches of lanes there (:meth:`run`)."""

    def __init__(self, client, cluster=None, text: str = "a dask client"):
        self.client, self.cluster, self.text = client, cluster, text
        self.expected = {}  # dtype -> the identity a chunk must carry
        self.worker_devices = None

    @classmethod
    def open(cls, spec: Spec) -> "Pool":
        """Start (``local:N``) or join (an address) the cluster of ``spec``."""
        distributed = _distributed()
        import dask

        if spec.kind == "local":
            from ..sim.devices import cpu_cores

            try:
                lc = distributed.LocalCluster(n_workers=spec.value,
                                              threads_per_worker=max(1, cpu_cores() // spec.value), processes=True,
                                              host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                              silence_logs=logging.ERROR,  # a lost worker is said by Pool.run
                                              preload=["blfdsc_jax.study.worker_preload"])  # Ctrl-C: no tracebacks
            except RuntimeError as e:  # "Nanny failed to start": most often a script without the main guard
                raise StudyError(f"cluster: {spec.text} could not start its worker processes ({e}); a script "
                                 "that starts one needs the if __name__ == \"__main__\": guard (they are spawned "
                                 "and import the main module)") from None
            try:
                return cls(distributed.Client(lc), lc, spec.text)
            except BaseException:
                lc.close()
                raise
        timeout = dask.config.get("distributed.comm.timeouts.connect")
        _check_scheduler(spec.value, timeout)
        try:
            client = distributed.Client(spec.value, timeout=timeout)
        except (OSError, TimeoutError) as e:
            raise _no_answer(spec.value, timeout, e) from None
        return cls(client, None, spec.text if spec.text == spec.value else f"{spec.value} (from {spec.text})")

    def close(self) -> None:
        """Close the client, and the cluster if this process started it."""
        with contextlib.suppress(Exception):
            self.client.close()
        if self.cluster is not None:
            with contextlib.suppress(Exception):
                self.cluster.close()

    def _talk(self, call, *args, **kwargs):
        """``call(*args, **kwargs)``, a request to the scheduler: losing it is one line."""
        from concurrent.futures import CancelledError

        try:
            return call(*args, **kwargs)
        except (OSError, CancelledError) as e:  # CommClosedError is an OSError
            raise StudyError(f"cluster: lost the scheduler of {self.text} ({type(e).__name__}); the finished "
                             "chunks are kept: run the same command again to resume") from None

    def workers(self) -> dict:
        """Worker address -> the threads (cores) it was given, as the scheduler knows them now."""
        return dict(self.client.nthreads())

    @property
    def dashboard(self) -> str:
        """The dashboard's address ("" when the scheduler serves none)."""
        try:
            return self.client.dashboard_link or ""
        except Exception:  # noqa: BLE001 - no dashboard service, or no scheduler info yet
            return ""

    def describe(self) -> str:
        """``dask cluster local:2 (2 workers, 1 core each; dashboard http://...)``."""
        workers = self.workers()
        cores, n = sorted(set(workers.values())), len(workers)
        each = (f", {cores[0]} core{'s' if cores[0] > 1 else ''}{' each' if n > 1 else ''}" if len(cores) == 1 else
                f", {'-'.join(str(c) for c in (cores[0], cores[-1]))} cores each" if cores else "")
        link = self.dashboard
        return (f"dask cluster {self.text} ({n} worker{'s' if n != 1 else ''}{each}"
                + (f"; dashboard {link}" if link else "") + ")")

    def identity(self, dtype: str) -> dict:
        """The identity chunks computed here carry: this process's, with the workers' device kind.

        Asks one worker (a task: it waits for a worker to join); :class:`StudyError` when the
        workers cannot run blfdsc or run other code than this process."""
        if dtype in self.expected:
            return self.expected[dtype]
        from ..provenance import identity

        from .outdir import differences

        fut = self.client.submit(_probe, str(dtype), key=f"blfdsc-probe-{uuid.uuid4().hex[:8]}", pure=False)
        try:
            theirs, devices = self._talk(fut.result)
        except StudyError:
            raise
        except Exception as e:  # noqa: BLE001 - e.g. blfdsc_jax missing on the workers (the task cannot load)
            raise StudyError(f"cluster: the workers cannot run blfdsc ({type(e).__name__}: "
                             f"{str(e).splitlines()[0] if str(e) else ''}); install blfdsc_jax on every worker") from None
        ours = identity(dtype)
        if {**theirs, "device_kind": ""} != {**ours, "device_kind": ""}:
            raise StudyError(f"cluster: the workers run other code than this process "
                             f"({differences(theirs, ours)}); install the same blfdsc_jax and JAX on every worker")
        self.worker_devices = devices
        self.expected[dtype] = theirs
        return theirs

    def device_text(self, dtype: str) -> str:
        """The dataset's ``device`` attribute for a run here: ``cpu:cpu x1 per worker, dask``."""
        kind = self.identity(dtype)["device_kind"]
        return f"{kind} x{self.worker_devices} per worker, dask cluster"

    def run(self, st, jobs, on_result, sensitivities=(), what: str = "chunk", say=None) -> None:
        """Run every ``(tag, flat)`` of ``jobs`` (an iterable, consumed as tasks are submitted) as a
        task on the cluster with study ``st``'s settings; ``on_result(tag, arrays, meta)`` is called
        here, in this thread, as each one completes (in any order).  ``meta``: the worker, its
        device count, its seconds, whether it built the program first (``built``), and the XLA
        programs it loaded from the compilation cache or compiled meanwhile (``xla``: hits,
        misses, seconds).  ``say(line)`` is told when a worker leaves the cluster (its tasks are
        rerun elsewhere).

        Whatever ends the loop early (Ctrl-C, an error, ``on_result`` raising) cancels the tasks
        still pending.  :class:`StudyError` when a task's workers kept dying or a task was
        computed with another identity."""
        distributed = _distributed()
        from .outdir import differences

        expected = self.identity(st.dtype)
        jobs, pending, token = iter(jobs), {}, uuid.uuid4().hex[:8]
        seen = set(self._talk(self.workers))
        try:
            while True:
                workers = set(self._talk(self.workers))
                if say is not None and seen - workers:
                    say(f"cluster: worker {', '.join(sorted(seen - workers))} left; its {what}s run on the others")
                seen = workers
                limit = max(IN_FLIGHT_PER_WORKER, IN_FLIGHT_PER_WORKER * len(workers))
                while len(pending) < limit:
                    job = next(jobs, None)
                    if job is None:
                        break
                    tag, flat = job
                    fut = self.client.submit(_task, st, flat, tuple(sensitivities), f"{what}-{tag}",
                                             key=f"blfdsc-{what}-{tag}-{token}", pure=False)
                    pending[fut] = tag
                if not pending:
                    return
                done, _ = self._talk(distributed.wait, list(pending), return_when="FIRST_COMPLETED")
                for fut in done:
                    tag = pending.pop(fut)
                    if fut.status == "cancelled":  # not by this loop: the scheduler went away
                        self._talk(fut.result)
                    try:
                        meta, arrays = fut.result()
                    except distributed.KilledWorker:
                        import dask

                        raise StudyError(
                            f"cluster: {what} {tag}: every worker that ran it died "
                            f"({int(dask.config.get('distributed.scheduler.allowed-failures')) + 1} tries, "
                            "distributed.scheduler.allowed-failures); the finished chunks are kept") from None
                    if meta["identity"] != expected:
                        raise StudyError(f"cluster: worker {meta['worker']} computed {what} {tag} with other code or "
                                         f"devices ({differences(meta['identity'], expected)}); every worker must run "
                                         "the same blfdsc_jax, JAX and device kind")
                    on_result(tag, arrays, meta)
        finally:
            if pending:
                with contextlib.suppress(Exception):
                    self.client.cancel(list(pending), force=True)



def idle_note(workers: int, chunks: int, lanes: int, chunk: int) -> str:
    """The note that a cluster of ``workers`` has more of them than the run has ``chunks`` ('' when
    it has not): a chunk is one task, so the rest would wait idle; it names the ``--chunk`` that
    gives each worker one (``lanes`` in all, ``chunk`` per chunk now)."""
    if chunks >= workers:
        return ""
    idle, each = workers - chunks, -(-lanes // workers)
    return (f"note: {chunks} chunk{'s' if chunks > 1 else ''} of {min(chunk, lanes)} lanes for {workers} workers: "
            f"a chunk is one task, so {idle} worker{'s' if idle > 1 else ''} will wait idle; chunk = {each} "
            f"(--chunk {each}) gives each worker one")


def open_pool(cluster) -> Pool | None:
    """The :class:`Pool` of ``cluster``: None for None, a spec text started or joined (close it),
    a ``distributed.Client`` or a :class:`Pool` used as it is."""
    if cluster is None or isinstance(cluster, Pool):
        return cluster
    if isinstance(cluster, str):
        return Pool.open(parse_spec(cluster))
    distributed = _distributed()
    if isinstance(cluster, distributed.Client):
        address = getattr(cluster.scheduler, "address", None)
        return Pool(cluster, None, f"at {address}" if address else "of a dask client")
    raise StudyError(f"{RULE}, or a distributed.Client; got a {type(cluster).__name__}")


@contextlib.contextmanager
def session(cluster):
    """``with session(cluster) as pool``: :func:`open_pool`, closing what it started at the end."""
    pool = open_pool(cluster)
    try:
        yield pool
    finally:
        if isinstance(cluster, str):  # started or joined here
            pool.close()


# ----------------------------------------------------------------------------- the worker side

_LOCK = threading.Lock()
"""One chunk at a time per worker process: its devices are all the cores it was given."""
_WORKER: dict = {}
"""Per worker process: its device count, its identity per dtype, the configs of the studies it ran."""


def _worker_devices():
    """This worker's device count for a chunk (None: every local accelerator), set up once: one
    host device per core it was given (its Dask ``nthreads``, at most its affinity's cores)."""
    if "devices" in _WORKER:
        return _WORKER["devices"]
    from ..model.params import ParameterError
    from ..sim.devices import cpu_cores, use_cpu_devices

    cores = cpu_cores()
    try:
        import distributed

        cores = max(1, min(cores, int(distributed.get_worker().state.nthreads)))
    except (ImportError, ValueError, AttributeError):  # not inside a worker's task: this process's cores
        pass
    if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        with contextlib.suppress(ParameterError):  # JAX already runs in this process: keep its devices
            use_cpu_devices(cores)
    import jax

    with _thread_pools_sized(cores):
        backend = jax.default_backend()  # creates the backends (and their thread pools)
    _WORKER["devices"] = min(cores, jax.local_device_count()) if backend == "cpu" else None
    return _WORKER["devices"]


@contextlib.contextmanager
def _thread_pools_sized(cores: int):
    """Create JAX's backends inside this block with thread pools of ``cores`` threads, not one per
    core of the machine: XLA sizes its CPU pools by the creating thread's affinity mask, so the mask
    is narrowed to ``cores`` CPUs meanwhile, then every thread of the process (the pools' included)
    gets the whole mask back, free to run on any core.  Without it two one-core workers on two
    cores each ran a two-thread pool: stiff 512-cell sweep, one worker's process, 23-28 s of CPU
    against 17.6-18.8 s with the pool sized (wall = CPU then), measured on this 2-core machine."""
    try:
        allowed = os.sched_getaffinity(0)
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        yield
        return
    if cores >= len(allowed):
        yield
        return
    try:
        os.sched_setaffinity(0, set(sorted(allowed)[:cores]))  # this thread only (Linux: per task)
        yield
    finally:
        for tid in os.listdir("/proc/self/task"):
            with contextlib.suppress(OSError):
                os.sched_setaffinity(int(tid), allowed)


def _xla_counts() -> dict:
    """This worker's running counts of XLA programs loaded from the persistent compilation cache
    (``hits``), compiled because it had no entry (``misses``; programs that compile in under
    :data:`blfdsc_jax.cache.MIN_COMPILE_S` are never stored, so they count here every time a
    process builds them) and the seconds both took, from JAX's monitoring events (listening
    from the first call on)."""
    if "xla" not in _WORKER:
        import jax

        counts = _WORKER["xla"] = {"requests": 0, "hits": 0, "seconds": 0.0}

        def on_event(event, **_):
            if event == "/jax/compilation_cache/compile_requests_use_cache":
                counts["requests"] += 1
            elif event == "/jax/compilation_cache/cache_hits":
                counts["hits"] += 1

        def on_duration(event, duration, **_):
            if event == "/jax/core/compile/backend_compile_duration":  # a compile or a cache load
                counts["seconds"] += duration

        jax.monitoring.register_event_listener(on_event)
        jax.monitoring.register_event_duration_secs_listener(on_duration)
    c = _WORKER["xla"]
    return {"hits": c["hits"], "misses": c["requests"] - c["hits"], "seconds": c["seconds"]}


def _identity(dtype: str) -> dict:
    """This worker's identity (of the code it imported, read once)."""
    key = ("identity", dtype)
    if key not in _WORKER:
        from ..provenance import identity

        _WORKER[key] = identity(dtype)
    return _WORKER[key]


def _probe(dtype: str):
    """A task: (this worker's identity, its device count), after setting its devices up."""
    with _LOCK:
        devices = _worker_devices()
        return _identity(dtype), devices


def _config(st):
    """The study's SimConfig, rebuilt here (its reference then is the built-in object, which keys
    the compiled program), once per study and worker."""
    key = json.dumps(st.config_json(), sort_keys=True)
    configs = _WORKER.setdefault("configs", {})
    if key not in configs:
        if len(configs) >= 8:
            configs.clear()
        configs[key] = st.sim_config()
    return configs[key]


def _task(st, flat, sensitivities, tag: str):
    """A task: the metrics of the lanes ``flat`` with study ``st``'s settings, and what computed them."""
    from ..sim.schemes import compiled

    with _LOCK:
        t0 = time.perf_counter()
        devices = _worker_devices()
        cfg = _config(st)
        built, xla = compiled.cache_info().misses, _xla_counts()
        out = compute_lanes(flat, cfg, sensitivities, devices=devices)
        built = compiled.cache_info().misses > built
        xla = {k: v - xla[k] for k, v in _xla_counts().items()}
        _test_kill(tag)
        try:
            import distributed

            worker = distributed.get_worker().address
        except (ImportError, ValueError):
            worker = f"pid {os.getpid()}"
        meta = {"identity": _identity(cfg.dtype), "devices": devices, "worker": worker, "built": built,
                "xla": xla, "seconds": time.perf_counter() - t0}
        return meta, {k: np.asarray(v) for k, v in out.items()}


def _test_kill(tag: str) -> None:
    hook = os.environ.get("BLFDSC_TEST_KILL_WORKER", "")
    want, _, marker = hook.partition(":")
    if hook and want == tag and marker and not os.path.exists(marker):
        with open(marker, "w") as fh:
            fh.write(str(os.getpid()))
        os.kill(os.getpid(), 9)
