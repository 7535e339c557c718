"""What a sweep's own LocalCluster workers run besides the samples (imported once dask is there)."""
from __future__ import annotations

import logging

from distributed import WorkerPlugin
from distributed.core import Status

_CLOSING = (Status.closing, Status.closing_gracefully, Status.closed)


class _ShutdownHeartbeat(logging.Filter):
    """Drops the traceback of a heartbeat that failed because its worker is closing: a worker tells
    the scheduler that it closes before it stops its heartbeat, and the scheduler may drop the
    connection of one already on its way (a Ctrl-C's traceback from Dask, not from the sweep). A
    heartbeat that fails on a running worker still shows."""

    def __init__(self, worker):
        super().__init__()
        self.worker = worker

    def filter(self, record: logging.LogRecord) -> bool:
        return not (str(record.msg).startswith("Failed to communicate with scheduler during heartbeat")
                    and self.worker.status in _CLOSING)


class QuietShutdown(WorkerPlugin):
    """Installs that filter in each worker process of the cluster."""
    name = "hemsmc-quiet-shutdown"

    def setup(self, worker):
        logging.getLogger("distributed.worker").addFilter(_ShutdownHeartbeat(worker))
