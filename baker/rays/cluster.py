"""A Dask distributed client for `--scheduler`: the plumbing the ray stages' blocks
(rays.tracer.Tracer.map_blocks) and a batch of assets (run.batch) share.

`--scheduler local:N` starts a LocalCluster of N worker processes on this machine (one thread
each); `--scheduler tcp://HOST:PORT` uses a running scheduler, whose workers must have lightbake
installed. A task whose worker dies is run again on another (RETRIES).
"""

from __future__ import annotations

import asyncio
import logging

from lightbake.core.errors import SettingsError

RETRIES = 2


WORKER_WAIT = 60.0  # seconds a running scheduler may take to have a worker


def client_for(scheduler: str):
    """(client, cluster or None) for 'local:N' or a scheduler address."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise SettingsError("settings", "--scheduler needs dask[distributed] (pip install 'lightbake[dask]')") from None
    if logging.getLogger().getEffectiveLevel() > logging.INFO:  # distributed logs every task at INFO (-v shows it)
        logging.getLogger("distributed").setLevel(logging.WARNING)
    if scheduler.startswith("local:"):
        try:
            n = int(scheduler.split(":", 1)[1])
        except ValueError:
            n = 0
        if not 1 <= n <= 256:
            raise SettingsError("settings", f"--scheduler local:N needs N in 1..256, not {scheduler!r}")
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=max(logging.getLogger().getEffectiveLevel(), logging.INFO))
        return Client(cluster), cluster
    if not scheduler.startswith(("tcp://", "tls://", "ws://", "wss://")):
        raise SettingsError("settings", f"--scheduler must be local:N or a scheduler address (tcp://HOST:PORT), "
                                        f"not {scheduler!r}")
    # Python 3.10's asyncio raises its own TimeoutError (from 3.11 it is the built-in one).
    timeouts = (OSError, TimeoutError, asyncio.TimeoutError)
    try:
        client = Client(scheduler, timeout=30)
    except timeouts as e:
        raise SettingsError("settings", f"--scheduler {scheduler}: cannot reach the scheduler ({e})") from None
    try:  # a scheduler with no worker would leave every task waiting
        client.wait_for_workers(1, timeout=WORKER_WAIT)
    except timeouts:
        client.close()
        raise SettingsError("settings", f"--scheduler {scheduler}: no worker joined the scheduler within "
                                        f"{WORKER_WAIT:.0f} s") from None
    return client, None
