"""Batches on a real Dask LocalCluster of worker processes (issue 7, item 5): the same bytes as a
bake in one process, a bad asset reported while the others bake, a killed worker's task retried."""

import json
import os
import signal
import threading
import time

import pytest

pytest.importorskip("dask.distributed")

from lightbake import fixtures
from lightbake.cli.main import main
from lightbake.core.settings import Settings
from lightbake.fixtures import analytic
from lightbake.run.bake import bake

DRAFT = ["--quality", "draft", "--resolution", "32", "--seed", "3", "--threads", "1"]


def _assets(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    analytic.two_squares(src / "a.glb", "parallel")
    analytic.closed_box(src / "b.glb", 0.5, 1.0)
    (src / "c.glb").write_bytes(b"not a glb")
    return src


def test_batch_on_a_local_cluster_matches_one_process(tmp_path, capsys):
    src = _assets(tmp_path)
    code = main(["bake", str(src), "-o", str(tmp_path / "dask") + "/", "--scheduler", "local:2", "--json", *DRAFT])
    lines = [json.loads(x) for x in capsys.readouterr().out.strip().splitlines()]
    assert code == 2  # c.glb is bad; the others baked
    by_name = {os.path.basename(r["input"]): r for r in lines}
    assert set(by_name) == {"a.glb", "b.glb", "c.glb"}
    assert not by_name["c.glb"]["ok"] and "c.glb" in by_name["c.glb"]["error"]
    assert by_name["a.glb"]["worker_pid"] != os.getpid()  # baked in a worker process
    code = main(["bake", str(src / "a.glb"), str(src / "b.glb"), "-o", str(tmp_path / "here") + "/", *DRAFT])
    assert code == 0
    for name in ("a", "b"):
        for suffix in (".glb", "_lightmap0.exr"):
            here = (tmp_path / "here" / f"{name}{suffix}").read_bytes()
            assert (tmp_path / "dask" / f"{name}{suffix}").read_bytes() == here, (name, suffix)


def _kill_a_busy_worker(client, killed, busy_with=lambda key: True, after=0.0, polls=600, interval=0.05):
    """In a thread: wait until a worker runs a task whose key busy_with accepts, wait `after`
    seconds more, then SIGKILL that worker's process and note its pid in killed."""
    def kill_one():
        for _ in range(polls):
            busy = [w for w, keys in client.processing().items() if any(busy_with(str(k)) for k in keys)]
            if busy:
                time.sleep(after)
                pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                return
            time.sleep(interval)
    threading.Thread(target=kill_one, daemon=True).start()


def test_a_killed_worker_is_retried(tmp_path):
    from lightbake.run import batch
    settings = Settings(quality="medium", resolution=128, seed=5, threads=1, denoise=False)
    jobs = [(fixtures.CORNELL_BOX, tmp_path / "k" / f"cornell{k}.glb") for k in range(2)]
    (tmp_path / "k").mkdir()
    killed = []
    client_for = batch.client_for

    def client_and_killer(scheduler):
        client, cluster = client_for(scheduler)
        _kill_a_busy_worker(client, killed, after=1.0)  # once a bake is running
        return client, cluster

    batch.client_for = client_and_killer
    try:
        results = list(batch.bake_batch(jobs, settings, "local:2"))
    finally:
        batch.client_for = client_for
    assert killed and all(r["ok"] for r in results) and len(results) == 2
    assert killed[0] not in {r["worker_pid"] for r in results}  # finished elsewhere
    reference = bake(fixtures.CORNELL_BOX, tmp_path / "ref" / "cornell.glb", settings)
    assert reference.report["texels"] == results[0]["texels"]
    ref_exr = (tmp_path / "ref" / "cornell_lightmap0.exr").read_bytes()
    for k in range(2):
        assert (tmp_path / "k" / f"cornell{k}_lightmap0.exr").read_bytes() == ref_exr
    assert not list((tmp_path / "k").glob(".*tmp*"))  # no temporary file of the killed bake


def test_bad_scheduler_is_a_clean_error(tmp_path, capsys):
    code = main(["bake", str(fixtures.CORNELL_BOX), "-o", str(tmp_path / "x.glb"), "--scheduler", "carrier-pigeon"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--scheduler" in err[0] and not (tmp_path / "x.glb").exists()


MEDIUM = ["--quality", "medium", "--resolution", "128", "--seed", "7", "--no-denoise"]


def test_one_scene_sends_its_ray_blocks_to_the_cluster_with_the_same_bytes(tmp_path):
    """One scene with --scheduler: this process bakes it, the form-factor and gather ray blocks
    run in the workers, and the output is byte for byte a bake in one process."""
    code = main(["bake", str(fixtures.CORNELL_BOX), "-o", str(tmp_path / "dask" / "c.glb"), "--scheduler", "local:2",
                 "--threads", "1", *MEDIUM])
    assert code == 0
    report = json.loads((tmp_path / "dask" / "c.report.json").read_text())
    where = report["cluster"]
    assert where["workers"] == 2 and where["stages"] == ["form_factors", "gather"]
    assert where["blocks"] >= 16  # at least 8 a stage (form factors, emitter samples, gather rays)
    pids = {int(p.rsplit(":", 1)[1]) for p in where["processes"]}
    assert pids and os.getpid() not in pids
    assert main(["bake", str(fixtures.CORNELL_BOX), "-o", str(tmp_path / "here" / "c.glb"), "--threads", "2",
                 *MEDIUM]) == 0
    assert json.loads((tmp_path / "here" / "c.report.json").read_text())["cluster"] is None
    for name in ("c.glb", "c_lightmap0.exr"):
        assert (tmp_path / "dask" / name).read_bytes() == (tmp_path / "here" / name).read_bytes(), name


def test_the_ao_and_directional_blocks_run_on_the_cluster_too(tmp_path):
    """--ao and --directional cast their rays in blocks as the gather does: on a cluster they run
    in the workers (the report says which stages did) and give the same bytes."""
    extra = ["--quality", "draft", "--resolution", "160", "--ao", "0.2", "--directional"]
    assert main(["bake", str(fixtures.CORNELL_BOX), "-o", str(tmp_path / "dask" / "c.glb"), "--scheduler", "local:2",
                 "--threads", "1", *extra]) == 0
    where = json.loads((tmp_path / "dask" / "c.report.json").read_text())["cluster"]
    assert where["stages"] == ["form_factors", "gather", "ao", "directional"]
    assert main(["bake", str(fixtures.CORNELL_BOX), "-o", str(tmp_path / "here" / "c.glb"), "--threads", "2",
                 *extra]) == 0
    for name in ("c.glb", "c_lightmap0.exr", "c_lightmap0_dir.exr"):
        assert (tmp_path / "dask" / name).read_bytes() == (tmp_path / "here" / name).read_bytes(), name


def test_a_worker_killed_during_the_gather_blocks_is_retried_with_the_same_bytes(tmp_path):
    from lightbake.run import batch
    settings = Settings(quality="medium", resolution=192, seed=11, threads=1, denoise=False)
    killed = []
    client, cluster = batch.client_for("local:2")
    _kill_a_busy_worker(client, killed, busy_with=lambda key: key.startswith("lightbake-gather_rays_cast"),
                        polls=2400, interval=0.025)
    try:
        result = bake(fixtures.CORNELL_BOX, tmp_path / "k" / "c.glb", settings, cluster=client)
    finally:
        client.close()
        cluster.close()
    assert killed, "no gather block was seen running"
    assert result.report["cluster"]["blocks"] >= 24
    bake(fixtures.CORNELL_BOX, tmp_path / "ref" / "c.glb", Settings(quality="medium", resolution=192, seed=11,
                                                                     threads=2, denoise=False))
    for name in ("c.glb", "c_lightmap0.exr"):
        assert (tmp_path / "k" / name).read_bytes() == (tmp_path / "ref" / name).read_bytes(), name


def test_a_scheduler_without_workers_is_a_clean_error(tmp_path, capsys, monkeypatch):
    from dask.distributed import LocalCluster

    from lightbake.rays import cluster as cluster_mod
    monkeypatch.setattr(cluster_mod, "WORKER_WAIT", 2.0)
    cluster = LocalCluster(n_workers=0, processes=True, dashboard_address=None)  # a tcp:// scheduler, no worker
    try:
        code = main(["bake", str(fixtures.CORNELL_BOX), "-o", str(tmp_path / "x.glb"), "--scheduler",
                     cluster.scheduler_address, *DRAFT])
    finally:
        cluster.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "no worker" in err[0] and not (tmp_path / "x.glb").exists()


def _die(item):
    os._exit(1)


def test_a_block_whose_workers_keep_dying_is_a_clean_error(tmp_path):
    """Every attempt at the block kills its worker: after the retries, a BakeError naming the block."""
    import dask
    from dask.distributed import Client, LocalCluster

    from lightbake.core.errors import BakeError
    from lightbake.io import load
    from lightbake.rays.tracer import Tracer
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
        try:
            tracer = Tracer(load.load(fixtures.CORNELL_BOX))
            tracer.cluster = client
            with pytest.raises(BakeError, match="ray block 0 of 2: the cluster's workers running it died 3 times"):
                list(tracer.map_blocks(_die, [1, 2]))
        finally:
            client.close()
            cluster.close()
