"""Ground-truth references rendered on a Dask cluster, into the cache of :mod:`volcone.reference.groundtruth`.

The batches of a reference are independent (batch ``i`` is ``mi.render(scene, volpath(max_depth=2),
spp=spp_per_batch, seed=seed_base + i)``), so they are the tasks: each worker process builds the scene
once from a picklable description (the config table and the resolution), renders the batches it is
given and returns their images. The client merges the images into the running sums of ``state.npz``
*in index order* (an image that arrives early waits in memory for its predecessors) and saves the state
atomically after every merge. Consequences:

- the cache format and the key are exactly :func:`groundtruth.render_reference`'s for the same payload,
  so a reference started in one process can be finished on the cluster and vice versa;
- the stopping rules (``max_spp``, ``target_rel_noise`` after ``min_batches``) stop at the same batch
  count as a single-process render, which makes the result the same image (up to float summation order);
- a batch index is merged at most once; a worker that dies loses only the batches it held, which Dask
  reschedules on another worker (``retries`` more for exceptions raised by the task);
- an interrupted client keeps every merged batch (the early arrivals still waiting in memory are lost);
  running again continues from there, and a satisfied cache entry is returned without contacting a cluster.

Tasks are submitted in a sliding window of ``max_in_flight`` batches from the first unmerged one (lower
indices first), so the noise rule stops after at most a window of extra work, which is cancelled.

Workers need volcone installed (the same Mitsuba / Dr.Jit / volcone versions as the client: images of
other versions are refused, since the versions are part of the key) and the volume data
(``$VOLCONE_DATA`` or ``../shared/data`` beside the repository; a config's ``[volume] file`` must be a path
valid on the workers). The embedded LocalCluster starts its workers with multiprocessing's "spawn", so a
script that calls :func:`render_reference_distributed` needs the usual ``if __name__ == "__main__":`` guard
(the ``volcone`` command has one).
"""
from __future__ import annotations

import collections
import contextlib
import json
import os
import socket
import threading
import time
from pathlib import Path
from typing import Mapping

import numpy as np

from . import groundtruth as gt

__all__ = ["render_reference_distributed", "add_cli_options", "use_distributed", "run_from_args"]

#: Scenes kept per worker process (a worker usually renders one reference at a time).
_WORKER_SCENES_MAX = 2
_worker_scenes: "collections.OrderedDict[str, tuple]" = collections.OrderedDict()
# Dr.Jit kernels are launched on all cores already; one render at a time per process.
_worker_lock = threading.Lock()


# ------------------------------------------------------------------------------------------ worker side

def _prepare_worker(variant: str, drjit_threads: int | None) -> None:
    import drjit as dr
    import mitsuba as mi

    import volcone

    if mi.variant() != variant:
        volcone.set_variant(variant)
    else:
        volcone.register()
    if drjit_threads is not None and dr.thread_count() != drjit_threads:
        dr.set_thread_count(drjit_threads)


def _worker_scene(desc: Mapping) -> tuple:
    """(scene, integrator) of ``desc``, built once per worker process (small LRU)."""
    from volcone.config import from_dict
    from volcone.scene import load_scene

    tag = json.dumps(desc, sort_keys=True, default=str)
    if tag in _worker_scenes:
        _worker_scenes.move_to_end(tag)
        return _worker_scenes[tag]
    cfg = from_dict(desc["config"], desc["source"])
    res = tuple(desc["resolution"])
    # Exactly volcone.reference.harness.reference_for's scene, so in-process and cluster batches are the same images.
    scene_integ = gt._load_scene(
        lambda: load_scene(cfg, spp=1, resolution=res, integrator=None, sampler="independent"),
        gt.integrator_dict(desc["hide_emitters"], desc.get("estimator", "volpath")))
    _worker_scenes[tag] = scene_integ
    while len(_worker_scenes) > _WORKER_SCENES_MAX:
        _worker_scenes.popitem(last=False)
    return scene_integ


def render_batch_task(desc: Mapping, index: int, seed: int, spp: int, drjit_threads: int | None = None) -> dict:
    """One batch on a worker: ``{"index", "image" (h, w, 3) float32, "seconds" (render only), "versions",
    "worker" (host:pid)}``. ``desc``: ``{"config", "source", "resolution", "hide_emitters", "variant", "estimator"}``."""
    with _worker_lock:
        _prepare_worker(desc["variant"], drjit_threads)
        scene, integrator = _worker_scene(desc)
        t0 = time.perf_counter()
        image = gt._render_batch(scene, integrator, spp, seed)
        seconds = time.perf_counter() - t0
        versions = gt._versions()
    return {"index": int(index), "image": image, "seconds": seconds, "versions": versions,
            "worker": f"{socket.gethostname()}:{os.getpid()}"}


#: The function submitted per batch (module attribute so tests can wrap it, e.g. to kill a worker).
_TASK = render_batch_task


# ------------------------------------------------------------------------------------------ client side

def _as_config(config_or_dict):
    from volcone.config import Config, from_dict, load_config

    if isinstance(config_or_dict, Config):
        return config_or_dict
    if isinstance(config_or_dict, Mapping):
        return from_dict(dict(config_or_dict))
    if isinstance(config_or_dict, (str, os.PathLike)):
        return load_config(config_or_dict)
    raise ValueError(f"render_reference_distributed(config_or_dict): expected a volcone Config, a config table "
                     f"(dict) or a config name/path, got {type(config_or_dict).__name__}")


def _check_resolution(resolution) -> tuple[int, int]:
    ok = (isinstance(resolution, (list, tuple)) and len(resolution) == 2
          and all(isinstance(x, (int, np.integer)) and not isinstance(x, bool) and 1 <= x <= 16384
                  for x in resolution))
    if not ok:
        raise ValueError(f"render_reference_distributed(resolution): expected (width, height), integers in "
                         f"1..16384, got {resolution!r}")
    return int(resolution[0]), int(resolution[1])


def _check_count(name: str, v, allow_none: bool = False) -> None:
    if v is None and allow_none:
        return
    if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
        raise ValueError(f"render_reference_distributed({name}): expected an int >= 1"
                         f"{' or None' if allow_none else ''}, got {v!r}")


@contextlib.contextmanager
def _connect(scheduler, n_workers: int, threads_per_worker: int, connect_timeout_s: float):
    """A Client of ``scheduler`` (an address) or of an embedded LocalCluster; closes what it opened."""
    import dask
    from distributed import Client, LocalCluster

    with contextlib.ExitStack() as stack:
        if scheduler is None:
            # All connections are local: after a worker dies, retrying its address for Dask's default 30 s
            # (a gather that raced the death) only stalls the run.
            stack.enter_context(dask.config.set({"distributed.comm.timeouts.connect": "10s"}))
            # No memory limit: the nanny would kill a worker whose render briefly needs a lot of memory.
            cluster = stack.enter_context(LocalCluster(
                n_workers=n_workers, threads_per_worker=threads_per_worker, processes=True,
                dashboard_address=":0", memory_limit=None))  # any free port: 8787 may be taken
            client = stack.enter_context(Client(cluster))
        else:
            try:
                client = stack.enter_context(Client(scheduler, timeout=connect_timeout_s))
            except (OSError, TimeoutError, ValueError) as e:
                raise ValueError(f"render_reference_distributed(scheduler={scheduler!r}): cannot connect within "
                                 f"{connect_timeout_s:g} s ({type(e).__name__}: {e}); expected the address of a "
                                 f"running `dask scheduler`, e.g. tcp://host:8786") from e
            try:
                client.wait_for_workers(1, timeout=connect_timeout_s)
            except (OSError, TimeoutError) as e:
                raise RuntimeError(f"scheduler {scheduler}: no worker joined within {connect_timeout_s:g} s; start "
                                   f"some with `dask worker {scheduler}`") from e
        yield client


def _window(client, max_in_flight: int | None) -> int:
    if max_in_flight is not None:
        return max_in_flight
    return 2 * max(1, sum(client.nthreads().values()))


def _merge_results(client, desc, drjit_threads, folder, doc, state, spp_per_batch, max_spp,
                   target_rel_noise, min_batches, max_time_s, max_in_flight, seed_base, bar, noise_region="image"):
    """Submit batches from ``state.n`` on, merge them in index order, stop by the rules; return (state, reason)."""
    from distributed import as_completed

    t_start = time.perf_counter()
    n_max = -(-max_spp // spp_per_batch)
    reason = gt._stop_reason(state, max_spp, target_rel_noise, min_batches, noise_region)
    futures: dict = {}            # future -> batch index, in flight
    early: dict[int, tuple] = {}  # batch index -> (image, seconds), waiting for its predecessors
    stream = as_completed()
    next_index = n_start = state.n
    try:
        while reason is None:
            limit = state.n + _window(client, max_in_flight)
            while next_index < min(n_max, limit):
                f = client.submit(_TASK, desc, next_index, seed_base + next_index, spp_per_batch, drjit_threads,
                                  retries=2, pure=False, priority=-next_index)  # lower index first
                futures[f] = next_index
                stream.add(f)
                next_index += 1
            future = next(stream)
            i = futures.pop(future)
            try:
                out = future.result()
            except Exception as e:
                raise RuntimeError(f"batch {i} (seed {seed_base + i}) failed on the cluster after retries "
                                   f"({type(e).__name__}: {e}); {folder / gt.STATE_FILE} left at {state.n} "
                                   "batches") from e
            image = _checked_image(out, i, seed_base + i, doc, state, folder)
            if i >= state.n and i not in early:  # idempotent by index
                early[i] = (image, float(out["seconds"]))
            merged = 0
            while reason is None and state.n in early:
                image, seconds = early.pop(state.n)
                state = state.add(image, seconds)
                merged += 1
                reason = gt._stop_reason(state, max_spp, target_rel_noise, min_batches, noise_region)
            if merged:
                gt._write_state(folder / gt.STATE_FILE, state)
                rn = gt._state_rel_noise(state, noise_region)
                bar.set_postfix(spp=state.spp, rel_noise="n/a" if rn is None else f"{rn:.3g}",
                                running=len(futures), refresh=False)
                bar.update(merged)
            if (reason is None and max_time_s is not None and state.n > n_start
                    and time.perf_counter() - t_start >= max_time_s):  # at least one merged batch per session
                reason = "max_time_s"
    finally:
        if futures:
            client.cancel(list(futures))
    return state, reason


def _checked_image(out: Mapping, i: int, seed: int, doc: dict, state, folder: Path) -> np.ndarray:
    where = f"batch {i} (seed {seed}) from worker {out.get('worker')}"
    left = f"{folder / gt.STATE_FILE} left at {state.n} batches"
    if out.get("versions") != doc["versions"]:
        raise RuntimeError(f"{where} was rendered with {out.get('versions')}, but this reference's key is for "
                           f"{doc['versions']}; install the same versions on every worker; {left}")
    image = np.asarray(out["image"], dtype=np.float32)
    if image.shape != state.shape:
        raise RuntimeError(f"{where} has shape {image.shape}, expected {state.shape}; {left}")
    if not np.all(np.isfinite(image)):
        raise RuntimeError(f"{where} has {int(np.sum(~np.isfinite(image)))} non-finite pixel values; {left}")
    return image


def render_reference_distributed(config_or_dict, resolution=None, key_payload: Mapping | None = None,
                                 cache_root: str | os.PathLike | None = None, spp_per_batch: int | None = None,
                                 max_spp: int | None = None, target_rel_noise: float | None = None,
                                 min_batches: int = 8, max_time_s: float | None = None,
                                 scheduler: str | None = None, n_workers: int = 2, threads_per_worker: int = 1,
                                 progress: bool = True, seed_base: int = 0, hide_emitters: bool | None = None,
                                 max_in_flight: int | None = None,
                                 connect_timeout_s: float = 30.0, estimator: str = "volpath",
                                 noise_region: str = "image", committed=None) -> gt.Reference:
    """Render (or load, or continue) a config's volpath reference with its batches as Dask tasks.

    ==================  ====================================================================================
    Parameter           Meaning
    ==================  ====================================================================================
    config_or_dict      A :class:`volcone.config.Config`, a config table (dict) or a config name/path.
    resolution          (width, height) in pixels (default: the config's camera resolution).
    key_payload         The cache key's payload (default ``harness.reference_payload(cfg, resolution)``, the one
                        :func:`volcone.reference.harness.reference_for` uses).
    cache_root          Folder of the references (default :func:`groundtruth.default_cache_root`).
    spp_per_batch       Samples per pixel of one batch / task (default: the config's ``[reference]``). Key.
    max_spp             Stop once ``spp >= max_spp`` (default: the config's).
    target_rel_noise    Also stop once ``n >= min_batches`` and ``rel_noise <= target`` (default: the
                        config's; 0 or None: off).
    min_batches         Batches needed before the noise rule applies (>= 2).
    max_time_s          Stop this session once this many wall-clock seconds have passed at a merge (state
                        saved, ``meta['complete'] = False``; batches in flight are cancelled).
    scheduler           None: an embedded LocalCluster of ``n_workers`` processes; else the address of a
                        running scheduler (``tcp://host:8786``), whose workers are used as they are.
    n_workers           Worker processes of the embedded LocalCluster (each Dr.Jit pool gets
                        ``cpu_count // n_workers`` threads).
    threads_per_worker  Dask threads per embedded worker; renders are serialized per process, so 1.
    progress            tqdm bar of merged batches (with spp, rel noise, tasks running).
    seed_base           Batch ``i`` uses seed ``seed_base + i``. Key.
    hide_emitters       volpath's ``hide_emitters`` (default: the config's ``[lighting]``). Key.
    max_in_flight       Batches submitted ahead of the first unmerged one (default 2 x the cluster's threads).
    connect_timeout_s   Seconds to wait for the scheduler and its first worker.
    estimator           ``"volpath"`` or ``"grid"`` (``volpath_grid``), as :func:`groundtruth.render_reference`. Key.
    noise_region        ``"image"`` or ``"object"``: where ``target_rel_noise`` is measured.
    committed           A folder of committed references, consulted when the cache has none of this key.
    ==================  ====================================================================================

    The defaults make the key equal to ``reference_for(cfg, resolution)``'s. A stored reference that
    satisfies the stopping rule is returned without starting or contacting a cluster. The cache folder's
    lock is held while batches are merged, so a concurrent in-process render of the same key waits.
    """
    import mitsuba as mi

    import volcone
    from .harness import reference_payload

    cfg = _as_config(config_or_dict)
    res = _check_resolution(tuple(resolution) if resolution is not None else tuple(cfg.camera["resolution"]))
    r = cfg.reference
    spp_per_batch = r["spp_per_batch"] if spp_per_batch is None else spp_per_batch
    max_spp = r["max_spp"] if max_spp is None else max_spp
    if target_rel_noise is None:
        target_rel_noise = r["target_rel_noise"] or None
    hide = bool(cfg.lighting["hide_emitters"]) if hide_emitters is None else bool(hide_emitters)
    try:
        gt._check_args(spp_per_batch, max_spp, target_rel_noise, min_batches, max_time_s, seed_base)
        gt._check_noise_region(noise_region)
        gt.estimator_name(estimator)
    except ValueError as e:
        raise ValueError(str(e).replace("render_reference:", "render_reference_distributed:", 1)) from None
    for name, v, none_ok in (("n_workers", n_workers, False), ("threads_per_worker", threads_per_worker, False),
                             ("max_in_flight", max_in_flight, True)):
        _check_count(name, v, none_ok)
    if scheduler is not None and (not isinstance(scheduler, str) or not scheduler):
        raise ValueError(f"render_reference_distributed(scheduler): expected None (embedded LocalCluster) or a "
                         f"scheduler address such as 'tcp://host:8786', got {scheduler!r}")
    spp_per_batch, max_spp, seed_base = int(spp_per_batch), int(max_spp), int(seed_base)
    if mi.variant() is None:
        volcone.set_variant()
    payload = reference_payload(cfg, res) if key_payload is None else key_payload
    doc = gt._key_document(payload, hide, spp_per_batch, seed_base, estimator)
    key = gt.reference_key(payload, hide_emitters=hide, spp_per_batch=spp_per_batch, seed_base=seed_base,
                           estimator=estimator)
    folder = (Path(cache_root) if cache_root is not None else gt.default_cache_root()) / key
    rule = (max_spp, target_rel_noise, min_batches, noise_region)

    hit = gt._cached_reference(folder, key, spp_per_batch, seed_base, *rule)
    if hit is None and not (folder / gt.STATE_FILE).is_file():
        hit = gt._committed_reference(committed, key, *rule)
    if hit is not None:
        return hit
    folder.mkdir(parents=True, exist_ok=True)
    with gt._locked(folder):
        state = gt._load_or_discard(folder, key, spp_per_batch, seed_base)
        shape = (res[1], res[0], 3)
        if state is not None and state.shape != shape:
            gt._discard(folder, f"{folder / gt.STATE_FILE}: sums have shape {state.shape} but the scene's film "
                                f"renders {shape}; the key payload should describe the resolution")
            state = None
        reason = gt._stop_reason(state, max_spp, target_rel_noise, min_batches, noise_region)
        if reason is None:  # batches to render: only now start or contact a cluster
            state = state or gt._empty_state(key, shape, spp_per_batch, seed_base)
            state, reason = _render_on_cluster(cfg, res, hide, folder, key, doc, state, spp_per_batch, max_spp,
                                               target_rel_noise, min_batches, max_time_s, scheduler, n_workers,
                                               threads_per_worker, progress, seed_base, max_in_flight,
                                               connect_timeout_s, estimator, noise_region)
        return gt._finish(folder, state, doc, reason)


def _render_on_cluster(cfg, res, hide, folder, key, doc, state, spp_per_batch, max_spp, target_rel_noise,
                       min_batches, max_time_s, scheduler, n_workers, threads_per_worker, progress, seed_base,
                       max_in_flight, connect_timeout_s, estimator="volpath", noise_region="image"):
    import mitsuba as mi
    from tqdm.auto import tqdm

    desc = {"config": cfg.to_dict(), "source": cfg.source, "resolution": list(res), "hide_emitters": hide,
            "variant": mi.variant(), "estimator": estimator}
    # Embedded workers share this machine's cores; remote workers keep Dr.Jit's default (all cores).
    drjit_threads = max(1, (os.cpu_count() or 1) // n_workers) if scheduler is None else None
    with _connect(scheduler, n_workers, threads_per_worker, connect_timeout_s) as client:
        where = scheduler or f"LocalCluster({n_workers})"
        bar = tqdm(total=-(-max_spp // spp_per_batch), initial=state.n, unit="batch",
                   desc=f"reference {key} on {where}", disable=not progress, leave=False)
        try:
            return _merge_results(client, desc, drjit_threads, folder, doc, state, spp_per_batch, max_spp,
                                  target_rel_noise, min_batches, max_time_s, max_in_flight, seed_base, bar,
                                  noise_region)
        finally:
            bar.close()


# ------------------------------------------------------------------------------------------------- CLI

def add_cli_options(parser) -> None:
    """Add ``--distributed``, ``--scheduler ADDRESS`` and ``--workers N`` to a ``volcone reference`` parser."""
    g = parser.add_argument_group("distributed rendering (Dask)")
    g.add_argument("--distributed", action="store_true",
                   help="render the batches as Dask tasks (an embedded LocalCluster unless --scheduler is given)")
    g.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="use the running Dask scheduler at ADDRESS (e.g. tcp://host:8786; implies --distributed)")
    g.add_argument("--workers", metavar="N", type=int, default=None,
                   help="worker processes of the embedded LocalCluster (default 2; implies --distributed)")


def use_distributed(args) -> bool:
    """Whether the parsed ``args`` ask for a distributed render."""
    return bool(getattr(args, "distributed", False) or getattr(args, "scheduler", None)
                or getattr(args, "workers", None))


def run_from_args(cfg, args, resolution) -> gt.Reference:
    """``volcone reference`` on Dask: the reference subparser's ``--spp/--noise/--batch/--max-time/--quiet``
    plus :func:`add_cli_options`' options."""
    scheduler, workers = getattr(args, "scheduler", None), getattr(args, "workers", None)
    if scheduler and workers is not None:
        raise ValueError(f"--workers {workers} sizes the embedded LocalCluster; with --scheduler {scheduler} the "
                         "cluster's own workers are used (start more with `dask worker ADDRESS`)")
    return render_reference_distributed(
        cfg, tuple(resolution), spp_per_batch=getattr(args, "batch", None), max_spp=getattr(args, "spp", None),
        target_rel_noise=getattr(args, "noise", None), max_time_s=getattr(args, "max_time", None),
        scheduler=scheduler, n_workers=2 if workers is None else workers, progress=not getattr(args, "quiet", False),
        estimator=getattr(args, "estimator", "volpath"), noise_region=getattr(args, "noise_region", "image"),
        committed=gt.committed_root())
