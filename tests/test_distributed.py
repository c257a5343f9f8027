"""Tests of reference rendering on Dask (volcone.reference.distributed).

One LocalCluster of 2 worker processes (1 thread each) serves the module; the scene is the engine config
resampled to 16x16x8 voxels, rendered at 16x16 pixels with 4 spp per batch. Every expectation is computed
independently: the batch images of seeds 0, 1, ... rendered in this process with ``mi.render``.
"""
import argparse
import functools
import os
import sys

import numpy as np
import pytest

import mitsuba as mi

distributed = pytest.importorskip("distributed")
import cloudpickle  # noqa: E402  (a dependency of distributed)
import dask  # noqa: E402

from volcone.config import load_config  # noqa: E402
from volcone.reference import distributed as dist  # noqa: E402
from volcone.reference import groundtruth as gt  # noqa: E402
from volcone.reference.harness import reference_for, reference_payload  # noqa: E402
from volcone.scene import load_scene  # noqa: E402

RES = (16, 16)
SPB = 4  # spp per batch


@pytest.fixture(scope="module")
def cfg():
    return load_config("engine").replace(volume={"resample": [16, 16, 8]}, camera={"resolution": list(RES)})


@pytest.fixture(scope="module")
def cluster():
    # Workers unpickle the batch-killing wrapper below by value (this test module may not import there).
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    # Scheduler and client live in this process. A gather that races the killed worker retries its address
    # until this timeout (Dask's default 30 s stalled about one kill in 20).
    with dask.config.set({"distributed.comm.timeouts.connect": "5s"}):
        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                                      memory_limit=None) as c:
            yield c
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


@pytest.fixture(scope="module")
def batches(cfg):
    """In-process batch images of seeds 0..23 (float32, (16, 16, 3))."""
    scene = load_scene(cfg, spp=1, resolution=RES, integrator=None, sampler="independent")  # as reference_for
    integ = mi.load_dict(gt.integrator_dict(cfg.lighting["hide_emitters"]))
    return [gt._render_batch(scene, integ, SPB, seed) for seed in range(24)]


def stats(images, n):
    """Independent mean, standard error and rel. noise of the first n batch images."""
    x = np.stack(images[:n]).astype(np.float64)
    mean, se = x.mean(0), x.std(0, ddof=1) / np.sqrt(n)
    return mean, se, np.sqrt(np.mean(se**2)) / np.mean(mean)


def assert_matches(ref, images, n):
    mean, se, rn = stats(images, n)
    assert ref.meta["n_batches"] == n and ref.spp == n * SPB and ref.meta["seeds"] == [0, n - 1]
    np.testing.assert_allclose(ref.mean, mean, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(ref.stderr, se, rtol=1e-4, atol=1e-7)
    assert ref.rel_noise == pytest.approx(rn, rel=1e-4)
    with np.load(ref.path / gt.STATE_FILE) as z:  # every batch summed exactly once
        np.testing.assert_allclose(z["total"], np.sum(images[:n], axis=0, dtype=np.float64), rtol=1e-5, atol=1e-6)
        assert z["batches"].tolist() == list(range(n))


def on_cluster(cluster, cfg, root, **kw):
    kw.setdefault("spp_per_batch", SPB)
    kw.setdefault("progress", False)
    return dist.render_reference_distributed(cfg, RES, cache_root=root, scheduler=cluster.scheduler_address, **kw)


def _kill_once(marker, kill_index, desc, index, seed, spp, drjit_threads=None):
    """The batch task, except that batch ``kill_index`` kills its worker process on its first attempt."""
    if index == kill_index and not os.path.exists(marker):
        open(marker, "w").close()
        os._exit(1)
    return dist.render_batch_task(desc, index, seed, spp, drjit_threads)


# ---------------------------------------------------------------------------------------------- tests

def test_killed_worker_batch_is_retried_and_merge_equals_single_process(cluster, cfg, batches, tmp_path,
                                                                        monkeypatch):
    marker = tmp_path / "killed"
    monkeypatch.setattr(dist, "_TASK", functools.partial(_kill_once, str(marker), 5))
    ref = on_cluster(cluster, cfg, tmp_path / "cache", max_spp=8 * SPB)
    assert marker.exists(), "the worker rendering batch 5 should have died"
    assert ref.complete and ref.meta["stop_reason"] == "max_spp" and ref.meta["time_s"] > 0
    assert ref.path == tmp_path / "cache" / gt.reference_key(reference_payload(cfg, RES), spp_per_batch=SPB)
    assert_matches(ref, batches, 8)
    loaded = gt.load_reference(ref.path)
    assert np.array_equal(loaded.mean, ref.mean) and loaded.meta == ref.meta


def test_second_run_does_no_work(cluster, cfg, tmp_path):
    ref = on_cluster(cluster, cfg, tmp_path, max_spp=4 * SPB)
    files = {p.name: p.stat().st_mtime_ns for p in ref.path.iterdir()}
    # Nothing listens there: a cache hit must not even connect.
    again = dist.render_reference_distributed(cfg, RES, cache_root=tmp_path, spp_per_batch=SPB, max_spp=4 * SPB,
                                              scheduler="tcp://127.0.0.1:9", connect_timeout_s=1, progress=False)
    fewer = on_cluster(cluster, cfg, tmp_path, max_spp=2 * SPB)
    assert {p.name: p.stat().st_mtime_ns for p in ref.path.iterdir()} == files, "a cache hit must not write"
    for r in (again, fewer):
        assert np.array_equal(r.mean, ref.mean) and np.array_equal(r.stderr, ref.stderr) and r.spp == 4 * SPB


def test_cache_interchangeable_with_groundtruth(cluster, cfg, batches, tmp_path):
    # Started in one process, finished on the cluster ...
    first = reference_for(cfg, RES, max_spp=3 * SPB, spp_per_batch=SPB, progress=False, cache_root=tmp_path / "a")
    finished = on_cluster(cluster, cfg, tmp_path / "a", max_spp=8 * SPB)
    assert finished.path == first.path
    assert_matches(finished, batches, 8)
    # ... and the other way round; a finished cluster reference is a cache hit for render_reference.
    on_cluster(cluster, cfg, tmp_path / "b", max_spp=3 * SPB)
    calls = []

    def scene_fn():
        calls.append(1)
        return load_scene(cfg, spp=1, resolution=RES, integrator=None, sampler="independent")

    cont = gt.render_reference(scene_fn, reference_payload(cfg, RES), tmp_path / "b", spp_per_batch=SPB,
                               max_spp=8 * SPB, progress=False)
    assert calls == [1] and cont.path.name == finished.path.name
    assert_matches(cont, batches, 8)
    hit = gt.render_reference(lambda: pytest.fail("cache hit expected"), reference_payload(cfg, RES),
                              tmp_path / "a", spp_per_batch=SPB, max_spp=8 * SPB, progress=False)
    assert np.array_equal(hit.mean, finished.mean)


def test_noise_rule_stops_where_single_process_does(cluster, cfg, batches, tmp_path):
    noise = {n: stats(batches, n)[2] for n in range(2, 25)}
    target = 0.5 * (noise[8] + noise[12])
    expect = next(n for n in range(4, 25) if noise[n] <= target)
    assert 4 < expect < 24
    ref = on_cluster(cluster, cfg, tmp_path / "d", max_spp=24 * SPB, target_rel_noise=target, min_batches=4)
    assert ref.meta["stop_reason"] == "target_rel_noise" and ref.rel_noise <= target
    assert_matches(ref, batches, expect)  # groundtruth's sequential rule stops there too (its tests)


def test_max_time_stops_session_and_resumes(cluster, cfg, batches, tmp_path):
    part = on_cluster(cluster, cfg, tmp_path, max_spp=6 * SPB, max_time_s=0)
    assert not part.complete and part.meta["stop_reason"] == "max_time_s" and 1 <= part.meta["n_batches"] < 6
    done = on_cluster(cluster, cfg, tmp_path, max_spp=6 * SPB)
    assert done.complete
    assert_matches(done, batches, 6)


def test_cli_options_and_embedded_cluster(cfg, batches, tmp_path, monkeypatch):
    p = argparse.ArgumentParser()
    for opt, typ in (("--spp", int), ("--batch", int), ("--noise", float), ("--max-time", float)):
        p.add_argument(opt, type=typ, default=None)  # as the `volcone reference` subparser
    p.add_argument("--quiet", action="store_true")
    dist.add_cli_options(p)
    assert not dist.use_distributed(p.parse_args([]))
    assert all(dist.use_distributed(p.parse_args(a)) for a in (["--distributed"], ["--workers", "3"],
                                                               ["--scheduler", "tcp://h:8786"]))
    with pytest.raises(ValueError, match="--workers"):
        dist.run_from_args(cfg, p.parse_args(["--scheduler", "tcp://h:8786", "--workers", "2"]), RES)
    monkeypatch.setenv("VOLCONE_CACHE", str(tmp_path))
    args = p.parse_args(["--workers", "1", "--spp", str(2 * SPB), "--batch", str(SPB), "--quiet"])
    ref = dist.run_from_args(cfg, args, RES)  # the default: an embedded LocalCluster
    assert ref.path.parent == tmp_path / "reference"
    assert_matches(ref, batches, 2)


def test_bad_arguments(cfg, tmp_path):
    run = functools.partial(dist.render_reference_distributed, cfg, cache_root=tmp_path, progress=False)
    for kw, what in (({"resolution": (16,)}, "resolution"), ({"resolution": (0, 16)}, "resolution"),
                     ({"n_workers": 0}, "n_workers"), ({"spp_per_batch": 0}, "spp_per_batch"),
                     ({"max_in_flight": 0}, "max_in_flight"), ({"scheduler": 8786}, "scheduler")):
        with pytest.raises(ValueError, match=what):
            run(**{"resolution": RES, **kw})
    with pytest.raises(ValueError, match="config_or_dict"):
        dist.render_reference_distributed(42, RES)
    with pytest.raises(ValueError, match=r"scheduler='tcp://127.0.0.1:9'.*dask scheduler"):
        run(resolution=RES, spp_per_batch=SPB, max_spp=SPB, scheduler="tcp://127.0.0.1:9", connect_timeout_s=1)
