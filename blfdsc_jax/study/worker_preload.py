"""Imported by every worker process of a ``local:N`` cluster at its start (Dask's ``preload``).

Ctrl-C in a terminal sends SIGINT to the whole process group, the workers included: each then
died with a ``KeyboardInterrupt`` traceback (two dozen lines per worker) under the client's own
one-line "interrupted" message.  A worker ignores SIGINT instead; the client cancels its tasks
and closes the cluster, which ends the workers (:mod:`blfdsc_jax.study.cluster`).  A worker
restarted by its nanny (after ``kill -9``) imports this again.  Workers of a cluster joined by
address are the cluster owner's to configure.
"""

import signal

try:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
except ValueError:  # pragma: no cover - not the process's main thread: leave it as it is
    pass
