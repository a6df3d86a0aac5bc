"""Bakes on a Dask distributed cluster (`lightbake bake --scheduler`).

`--scheduler local:N` starts a LocalCluster of N worker processes on this machine (one thread
each); `--scheduler tcp://HOST:PORT` uses a running scheduler, whose workers must have lightbake
installed.

- A batch of assets: each asset is one task. The worker bakes it (same settings, same seed: the
  same bytes as a bake in one process; the bake's own ray threads run inside) and returns its
  summary, or the clean error of a bad asset. The workers must see the same file paths. Results
  come back as each task finishes, and the temporary files a killed bake left beside its output
  are removed before a retry.
- One scene: this process bakes it, and the blocks of its form-factor and gather ray stages are
  the tasks (`Tracer.map_blocks`): the stage's closure, with the tracer's triangles and the
  stage's arrays, goes to every worker once; each block carries its own random stream, so the
  result is the same bytes as a bake in one process, whichever worker casts which block.

A task whose worker dies is run again on another (rays.cluster.RETRIES).
"""

from __future__ import annotations

import os
from pathlib import Path

from lightbake.core.errors import BakeError
from lightbake.rays.cluster import RETRIES, client_for


def summary(src, result) -> dict:
    """The one-line summary of a finished bake (the CLI's --json line)."""
    rep = result.report
    return {"input": str(src), "ok": True, "output": str(result.report_path.parent / rep["output"]),
            "report": str(result.report_path), "seconds": round(rep["seconds_total"], 3),
            "triangles": rep["triangles"], "patches": rep["patches"], "texels": rep["texels"],
            "rays": rep["rays"]["total"], "solver_error_bound": rep["solver"]["error_bound"],
            "gather_relative_std_error": rep["error"]["gather_relative_rms_std_error"],
            "texel_error_p95": rep["error"]["texel_half_width"]["p95"],
            "texel_error_p95_total": rep["error"].get("texel_half_width_total", {}).get("p95"),
            "texel_error_not_covered": sorted(rep["error"].get("not_monte_carlo", {})),
            "warnings": rep["warnings"], "worker_pid": os.getpid()}


def bake_task(src: str, out: str, settings) -> dict:
    """One asset, in a worker: its summary, or {"ok": False, "error"} for a clean error."""
    from lightbake.run.bake import bake
    _remove_stale_temporaries(Path(out))
    try:
        return summary(src, bake(src, out, settings))
    except BakeError as e:
        return {"input": str(src), "ok": False, "error": str(e)}


def _remove_stale_temporaries(out: Path) -> None:
    """Temporary files of an earlier attempt at this output (a worker killed mid-write)."""
    folder = out.parent
    if not folder.is_dir():
        return
    for p in folder.glob(f".{out.name}.tmp*"):
        p.unlink(missing_ok=True)
    for p in folder.glob(f"{out.stem}_lightmap*.exr.tmp*.exr"):
        p.unlink(missing_ok=True)


def bake_batch(jobs, settings, scheduler: str):
    """Yield each job's result dict (see bake_task) as it finishes; jobs: [(src, out)]."""
    from dask.distributed import as_completed
    client, cluster = client_for(scheduler)
    try:
        futures = [client.submit(bake_task, str(src), str(out), settings, retries=RETRIES, pure=False,
                                 key=f"lightbake-{k}-{Path(src).name}")
                   for k, (src, out) in enumerate(jobs)]
        for future in as_completed(futures):
            yield future.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
