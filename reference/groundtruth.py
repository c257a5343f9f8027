"""Monte Carlo ground truth: progressive, resumable ``volpath`` single-scattering references on disk.

A reference is the average of independent batch renders ``mi.render(scene, integrator=volpath(max_depth=2),
spp=spp_per_batch, seed=seed_base + i)`` for ``i = 0, 1, 2, ...``. Batch ``i`` is fully determined by
the key (below) and ``i``, so a reference of ``n`` batches is the same image whether it was rendered in
one go or over several interrupted sessions. Mitsuba 3.9's ``independent`` sampler gives bitwise
identical images for equal seeds and uncorrelated ones for distinct seeds (checked in the tests).

Per-pixel statistics, from running float64 sums ``S = sum_i X_i`` and ``Q = sum_i X_i^2`` of the
``n`` batch images ``X_i``::

    mean   = S / n
    var    = (Q - S^2 / n) / (n - 1)        (sample variance of one batch image, n >= 2)
    stderr = sqrt(var / n)                  (standard error of ``mean``, same units: radiance)
    rel_noise = sqrt(mean(stderr^2)) / mean(mean)    (over all pixels and channels; a scalar)

Cache layout, ``<cache_root>/<key>/``:

===================  =====================================================================================
``state.npz``        sums ``S``, ``Q`` (float64, (h, w, 3)), finished batch indices, spp, render seconds;
                     rewritten atomically after every batch, so a killed run resumes from the last batch.
``mean.exr``         ``mean`` (float32 RGB), written when a session stops.
``stderr.exr``       ``stderr`` (float32 RGB; NaN while fewer than 2 batches exist).
``meta.json``        spp, n_batches, spp_per_batch, time_s (render seconds summed over sessions),
                     rel_noise, complete, stop_reason, key payload, versions, created/updated (UTC).
                     Written last: it marks the EXR files as finished.
===================  =====================================================================================

The estimator (``estimator``): ``"volpath"`` (Mitsuba's ``volpath``, ``max_depth = 2``: the ground truth of
record) or ``"volpath_grid"`` (alias ``"grid"``: volcone's ``volpath_grid``, the same expectation with a
majorant grid, 10-300x cheaper per unit of noise on the project's configs,
``reference/results/estimators.md``). It is part of the key and recorded in ``meta.json``.

Noise on the object: ``rel_noise_fg`` is ``rel_noise`` over the pixels whose mean (over RGB) is above 2 % of
the image's 99th percentile (:func:`object_mask`); the stopping rule can use it (``noise_region="object"``).

The key (:func:`reference_key`) hashes the caller's payload (scene config, resolution, ...) together
with the integrator definition, ``spp_per_batch``, ``seed_base``, the Mitsuba / Dr.Jit / volcone versions
and the variant: anything that changes the batch images. Changing ``spp_per_batch`` therefore starts a new
reference instead of mixing batches of different sizes.

Damaged cache policy: a ``state.npz`` that cannot be read, is internally inconsistent, belongs to another
key or does not match the scene's film size is *discarded with a* :class:`CacheWarning` (renamed to
``state.npz.bad``, together with a ``meta.json`` that described it) and the reference restarts from
batch 0. Images of different keys are never mixed: the key stored inside ``state.npz`` must match the
folder's. :func:`load_reference` does not repair anything; it raises :class:`CacheError` naming the file.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import math
import os
import re
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import numpy as np

from ..images import _json_default  # numpy scalars/arrays and paths as JSON

__all__ = ["Reference", "CacheError", "CacheWarning", "reference_key", "render_reference", "load_reference",
           "integrator_dict", "default_cache_root", "committed_root", "commit_reference", "list_references",
           "object_mask", "rel_noise_on", "rel_noise_object", "estimator_name", "downsample_reference",
           "committed_downsampled",
           "ESTIMATORS",
           "STATE_FILE", "MEAN_FILE", "STDERR_FILE", "META_FILE"]

STATE_FILE = "state.npz"
MEAN_FILE = "mean.exr"
STDERR_FILE = "stderr.exr"
META_FILE = "meta.json"
LOCK_FILE = ".lock"
#: Bump when the meaning of the stored files changes (part of the key).
FORMAT_VERSION = 1
#: ``mi.render`` seeds are 32-bit unsigned integers.
MAX_SEED = 2**32 - 1
_KEY_RE = re.compile(r"^[0-9a-f]{16}$")
#: Accepted estimator names -> integrator plugin.
ESTIMATORS = {"volpath": "volpath", "grid": "volpath_grid", "volpath_grid": "volpath_grid"}
#: The object: pixels above this fraction of the 99th percentile of the mean (over RGB).
OBJECT_THRESHOLD, OBJECT_PERCENTILE = 0.02, 99.0
NOISE_REGIONS = ("image", "object")
#: Batches needed before a noise-based stopping rule applies.
MIN_BATCHES = 8
#: A noise target is left once this many batches came out black in every pixel (stop reason ``"black"``):
#: an image with no light in it has no relative noise to reach, and would otherwise render to ``max_spp``.
BLACK_BATCHES = 8


class CacheError(ValueError):
    """A reference folder is missing, unreadable or inconsistent (the message names the file)."""


class CacheWarning(UserWarning):
    """A damaged or mismatched cache entry was discarded and the reference restarted."""


@dataclass(frozen=True)
class Reference:
    """A ground-truth image: ``mean`` and per-pixel standard error ``stderr`` ((h, w, 3) float32 linear RGB),
    ``meta`` (the contents of ``meta.json``) and ``path`` (the cache folder)."""

    mean: np.ndarray
    stderr: np.ndarray
    meta: dict
    path: Path

    @property
    def key(self) -> str:
        return self.meta["key"]

    @property
    def spp(self) -> int:
        return int(self.meta["spp"])

    @property
    def complete(self) -> bool:
        return bool(self.meta["complete"])

    @property
    def rel_noise(self) -> float | None:
        return self.meta["rel_noise"]


# ---------------------------------------------------------------------------------------------- keys

def estimator_name(estimator: str) -> str:
    """The integrator plugin of an estimator name (``volpath``, ``grid`` / ``volpath_grid``); ValueError else."""
    if estimator not in ESTIMATORS:
        raise ValueError(f"reference estimator {estimator!r} is unknown; accepted: 'volpath' (Mitsuba's volpath, the "
                         "ground truth of record) or 'grid' (volpath_grid: the same expectation, faster)")
    return ESTIMATORS[estimator]


def integrator_dict(hide_emitters: bool = True, estimator: str = "volpath") -> dict:
    """The ``mi.load_dict`` description of the reference integrator (single scattering: ``max_depth = 2``)."""
    return {"type": estimator_name(estimator), "max_depth": 2, "hide_emitters": bool(hide_emitters)}


def _versions() -> dict:
    import drjit as dr
    import mitsuba as mi

    import volcone

    variant = mi.variant()
    if variant is None:
        raise RuntimeError("groundtruth: no Mitsuba variant is set; call volcone.set_variant() first")
    return {"mitsuba": mi.__version__, "drjit": dr.__version__, "volcone": volcone.__version__,
            "variant": variant}




def _normalize(obj: Any) -> Any:
    """Numbers by value (``2.0`` -> ``2``, so a config's ``2`` and ``2.0`` give one key), tuples as lists."""
    if isinstance(obj, np.generic):
        obj = obj.item()
    elif isinstance(obj, np.ndarray):
        obj = obj.tolist()
    if isinstance(obj, float) and obj.is_integer() and abs(obj) < 2.0**53:
        return int(obj)
    if isinstance(obj, Mapping):
        return {k: _normalize(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_normalize(v) for v in obj]
    return obj


def _canonical_json(obj: Any, what: str) -> str:
    """Sorted-key, whitespace-free JSON of :func:`_normalize`'d ``obj``; ValueError if not JSON-like."""
    try:
        return json.dumps(_normalize(obj), sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False,
                          default=_json_default)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what} must be JSON-like (dicts with str keys, lists, str, int, finite float, "
                         f"bool, None, numpy scalars/arrays, paths): {e}") from e


def _key_document(payload: Mapping, hide_emitters: bool, spp_per_batch: int, seed_base: int,
                  estimator: str = "volpath") -> dict:
    if not isinstance(payload, Mapping):
        raise ValueError(f"reference_key(payload): payload must be a dict, got {type(payload).__name__}")
    return {"format": FORMAT_VERSION, "payload": dict(payload), "integrator": integrator_dict(hide_emitters, estimator),
            "spp_per_batch": int(spp_per_batch), "seed_base": int(seed_base), "versions": _versions()}


def reference_key(payload: Mapping, *, hide_emitters: bool = True, spp_per_batch: int = 64,
                  seed_base: int = 0, estimator: str = "volpath") -> str:
    """Stable 16-hex-digit key (sha256 of canonical JSON) of everything that changes the reference images.

    ``payload`` is the caller's description of the scene (config, resolution, camera, ...); added to it
    are the integrator definition, ``spp_per_batch``, ``seed_base``, the Mitsuba, Dr.Jit and volcone
    versions and the current variant. The keyword defaults equal :func:`render_reference`'s, so
    ``reference_key(p)`` is the folder name of ``render_reference(scene_fn, p)``.
    """
    doc = _key_document(payload, hide_emitters, spp_per_batch, seed_base, estimator)
    return hashlib.sha256(_canonical_json(doc, "reference_key(payload)").encode("ascii")).hexdigest()[:16]


# --------------------------------------------------------------------------------------------- state

@dataclass(frozen=True)
class _State:
    """Running sums of ``n`` batch images; batch ``i`` was rendered with seed ``seed_base + i``."""

    key: str
    total: np.ndarray      # (h, w, 3) float64, sum of batch images
    total_sq: np.ndarray   # (h, w, 3) float64, sum of squared batch images
    n: int
    spp_per_batch: int
    seed_base: int
    time_s: float          # render seconds, all sessions
    created: str

    @property
    def spp(self) -> int:
        return self.n * self.spp_per_batch

    @property
    def shape(self) -> tuple:
        return tuple(self.total.shape)

    def add(self, image: np.ndarray, seconds: float) -> "_State":
        x = image.astype(np.float64)
        return _State(self.key, self.total + x, self.total_sq + x * x, self.n + 1, self.spp_per_batch,
                      self.seed_base, self.time_s + seconds, self.created)


def _empty_state(key: str, shape: tuple, spp_per_batch: int, seed_base: int) -> _State:
    z = np.zeros(shape, np.float64)
    return _State(key, z, z.copy(), 0, spp_per_batch, seed_base, 0.0, _utc_now())


def _mean_stderr(total: np.ndarray, total_sq: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean of ``n`` batch images and the standard error of that mean (NaN for n < 2), float64."""
    mean = total / n
    if n < 2:
        return mean, np.full_like(mean, np.nan)
    var = np.maximum(total_sq - total * mean, 0.0) / (n - 1)  # clamp float cancellation
    return mean, np.sqrt(var / n)


def _rel_noise(mean: np.ndarray, stderr: np.ndarray) -> float | None:
    """sqrt(mean(stderr^2)) / mean(mean); None while undefined (n < 2 or a black image)."""
    m = float(np.mean(mean))
    if not np.all(np.isfinite(stderr)) or not m > 0.0:
        return None
    return float(np.sqrt(np.mean(stderr * stderr)) / m)


def object_mask(mean: np.ndarray) -> np.ndarray:
    """(h, w) bool: the object, pixels whose mean over RGB exceeds 2 % of the image's 99th percentile."""
    v = np.asarray(mean, np.float64).mean(axis=-1)
    return v > OBJECT_THRESHOLD * np.percentile(v, OBJECT_PERCENTILE)


def rel_noise_on(mean: np.ndarray, stderr: np.ndarray, mask: np.ndarray) -> float | None:
    """:func:`_rel_noise` over the pixels of ``mask`` ((h, w) bool; None while undefined or empty)."""
    m = np.asarray(mask, bool)
    return _rel_noise(np.asarray(mean)[m], np.asarray(stderr)[m]) if m.any() else None


def rel_noise_object(mean: np.ndarray, stderr: np.ndarray) -> float | None:
    """:func:`_rel_noise` over the pixels of :func:`object_mask` (None while undefined)."""
    return rel_noise_on(mean, stderr, object_mask(mean))


def _state_rel_noise(state: _State, region: str = "image") -> float | None:
    if state.n < 2:
        return None
    mean, stderr = _mean_stderr(state.total, state.total_sq, state.n)
    return rel_noise_object(mean, stderr) if region == "object" else _rel_noise(mean, stderr)


def _write_state(path: Path, state: _State) -> None:
    from volcone.images import atomic_write

    with atomic_write(path) as tmp, open(tmp, "wb") as f:  # a file object: np.savez would append ".npz"
        np.savez(f, format_version=np.int64(FORMAT_VERSION), key=np.str_(state.key), total=state.total,
                 total_sq=state.total_sq, batches=np.arange(state.n, dtype=np.int64),
                 spp=np.int64(state.spp), spp_per_batch=np.int64(state.spp_per_batch),
                 seed_base=np.int64(state.seed_base), time_s=np.float64(state.time_s),
                 created=np.str_(state.created))


def _read_state(path: Path, key: str, spp_per_batch: int, seed_base: int) -> _State:
    """Load and validate ``state.npz``; raise CacheError (naming the file and the problem) if unusable."""
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except Exception as e:  # zip, pickle and format errors all mean "damaged"
        raise CacheError(f"{path}: cannot read reference state ({type(e).__name__}: {e})") from e
    need = ("format_version", "key", "total", "total_sq", "batches", "spp", "spp_per_batch", "seed_base",
            "time_s", "created")
    missing = [k for k in need if k not in d]
    if missing:
        raise CacheError(f"{path}: reference state lacks {missing}")
    if int(d["format_version"]) != FORMAT_VERSION:
        raise CacheError(f"{path}: state format {int(d['format_version'])}, expected {FORMAT_VERSION}")
    if str(d["key"]) != key:
        raise CacheError(f"{path}: state belongs to key {str(d['key'])!r}, not {key!r}")
    total, total_sq, batches = d["total"], d["total_sq"], d["batches"]
    if (total.dtype != np.float64 or total_sq.dtype != np.float64 or total.ndim != 3 or total.shape[2] != 3
            or total.shape != total_sq.shape or 0 in total.shape):
        raise CacheError(f"{path}: sums must be float64 arrays of one shape (h, w, 3), got total "
                         f"{total.dtype}{total.shape}, total_sq {total_sq.dtype}{total_sq.shape}")
    n = int(batches.size)
    if batches.ndim != 1 or not np.array_equal(batches, np.arange(n)):
        raise CacheError(f"{path}: finished batch indices must be 0..n-1, got {batches[:10].tolist()}...")
    if int(d["spp_per_batch"]) != spp_per_batch or int(d["seed_base"]) != seed_base:
        raise CacheError(f"{path}: spp_per_batch/seed_base {int(d['spp_per_batch'])}/{int(d['seed_base'])} "
                         f"do not match the key's {spp_per_batch}/{seed_base}")
    if n < 1 or int(d["spp"]) != n * spp_per_batch:
        raise CacheError(f"{path}: spp {int(d['spp'])} is not {n} batches x {spp_per_batch} spp")
    if not (np.all(np.isfinite(total)) and np.all(np.isfinite(total_sq)) and np.all(total_sq >= 0)):
        raise CacheError(f"{path}: sums contain non-finite or negative values")
    return _State(key, total, total_sq, n, spp_per_batch, seed_base, float(d["time_s"]), str(d["created"]))


def _discard(folder: Path, reason: str) -> None:
    """Set a damaged state (and the meta.json describing it) aside as ``*.bad`` and warn."""
    for name in (STATE_FILE, META_FILE):
        p = folder / name
        if p.exists():
            os.replace(p, p.with_name(p.name + ".bad"))
    warnings.warn(CacheWarning(f"{reason}; discarded it (kept as {STATE_FILE}.bad) and restarting the "
                               "reference from batch 0"), stacklevel=3)


def _load_or_discard(folder: Path, key: str, spp_per_batch: int, seed_base: int) -> _State | None:
    path = folder / STATE_FILE
    if not path.exists():
        return None
    try:
        return _read_state(path, key, spp_per_batch, seed_base)
    except CacheError as e:
        _discard(folder, str(e))
        return None


@contextlib.contextmanager
def _locked(folder: Path) -> Iterator[None]:
    """Exclusive advisory lock on the folder, so two processes never extend one reference at once.

    ``flock`` is released by the kernel if the process dies, so a killed run leaves no stale lock.
    """
    try:
        import fcntl
    except ImportError:  # not POSIX: no locking
        yield
        return
    with open(folder / LOCK_FILE, "a") as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


# -------------------------------------------------------------------------------------------- output

def _utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _make_meta(state: _State, doc: dict, rel_noise: float | None, mean_value: float, complete: bool,
               stop_reason: str, rel_noise_fg: float | None = None) -> dict:
    return {
        "key": state.key, "complete": complete, "stop_reason": stop_reason,
        "spp": state.spp, "n_batches": state.n, "spp_per_batch": state.spp_per_batch,
        "seed_base": state.seed_base, "seeds": [state.seed_base, state.seed_base + state.n - 1],
        "time_s": state.time_s, "rel_noise": rel_noise, "rel_noise_fg": rel_noise_fg, "mean_value": mean_value,
        "shape": list(state.shape), "integrator": doc["integrator"], "estimator": doc["integrator"]["type"],
        "payload": json.loads(json.dumps(doc["payload"], default=_json_default)),  # as given, not normalized
        "versions": doc["versions"], "format_version": FORMAT_VERSION,
        "created": state.created, "updated": _utc_now(),
    }


def _write_outputs(folder: Path, state: _State, doc: dict, complete: bool, stop_reason: str) -> Reference:
    from volcone.images import atomic_write, write_exr

    mean, stderr = _mean_stderr(state.total, state.total_sq, state.n)
    meta = _make_meta(state, doc, _rel_noise(mean, stderr), float(np.mean(mean)), complete, stop_reason,
                      rel_noise_object(mean, stderr) if state.n >= 2 else None)
    mean32, stderr32 = mean.astype(np.float32), stderr.astype(np.float32)
    tag = {"key": state.key, "n_batches": state.n, "spp": state.spp}
    write_exr(folder / MEAN_FILE, mean32, {**tag, "image": "mean"})
    write_exr(folder / STDERR_FILE, stderr32, {**tag, "image": "stderr"})
    with atomic_write(folder / META_FILE) as tmp:  # last: marks the EXR files as finished
        tmp.write_text(json.dumps(meta, indent=2, sort_keys=True, allow_nan=False) + "\n")
    return Reference(mean32, stderr32, meta, folder)


def _read_meta(path: Path) -> dict:
    try:
        meta = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CacheError(f"{path}: cannot read reference metadata ({type(e).__name__}: {e})") from e
    if not isinstance(meta, dict) or not {"key", "n_batches", "spp", "complete", "shape"} <= meta.keys():
        raise CacheError(f"{path}: not a reference meta.json (needs key, n_batches, spp, complete, shape)")
    return meta


def _outputs_current(folder: Path, state: _State, complete: bool) -> dict | None:
    """The stored meta if meta.json and the EXR files describe exactly ``state`` (and ``complete``)."""
    p = folder / META_FILE
    if not (p.is_file() and (folder / MEAN_FILE).is_file() and (folder / STDERR_FILE).is_file()):
        return None
    try:
        meta = _read_meta(p)
    except CacheError:
        return None
    ok = meta["key"] == state.key and meta["n_batches"] == state.n and bool(meta["complete"]) == complete
    return meta if ok else None


# -------------------------------------------------------------------------------------------- render

def default_cache_root() -> Path:
    """``<volcone cache>/reference`` (see :func:`volcone.paths.cache_dir`; the folder volcone.render uses)."""
    from volcone.paths import cache_dir

    return cache_dir() / "reference"


def _render_batch(scene, integrator, spp: int, seed: int) -> np.ndarray:
    """One independent estimate: ``mi.render`` with ``seed``, as a float32 (h, w, 3) numpy array."""
    import mitsuba as mi

    from volcone.images import as_rgb

    image = mi.render(scene, integrator=integrator, spp=spp, seed=seed)
    return np.ascontiguousarray(as_rgb(np.array(image), "mi.render() output"), dtype=np.float32)


def _film_shape(scene) -> tuple:
    w, h = (int(v) for v in scene.sensors()[0].film().crop_size())
    return (h, w, 3)


def _stop_reason(state: _State | None, max_spp: int, target_rel_noise: float | None,
                 min_batches: int, noise_region: str = "image") -> str | None:
    """Which stopping rule ``state`` satisfies ("max_spp", "black", "target_rel_noise") or None."""
    if state is None:
        return None
    if state.spp >= max_spp:
        return "max_spp"
    if target_rel_noise is not None and state.n >= max(min_batches, BLACK_BATCHES) and not np.any(state.total):
        return "black"  # no noise to reach: every sample of every batch was zero
    if target_rel_noise is not None and state.n >= min_batches:
        rn = _state_rel_noise(state, noise_region)
        if rn is not None and rn <= target_rel_noise:
            return "target_rel_noise"
    return None


def _check_args(spp_per_batch, max_spp, target_rel_noise, min_batches, max_time_s, seed_base) -> None:
    def is_int(v):
        return isinstance(v, (int, np.integer)) and not isinstance(v, bool)

    if not is_int(spp_per_batch) or spp_per_batch < 1:
        raise ValueError(f"render_reference: spp_per_batch must be an int >= 1, got {spp_per_batch!r}")
    if not is_int(max_spp) or max_spp < 1:
        raise ValueError(f"render_reference: max_spp must be an int >= 1, got {max_spp!r}")
    if not is_int(min_batches) or min_batches < 2:
        raise ValueError(f"render_reference: min_batches must be an int >= 2 (the standard error needs two "
                         f"batches), got {min_batches!r}")
    if target_rel_noise is not None and not (isinstance(target_rel_noise, (int, float))
                                             and math.isfinite(target_rel_noise) and target_rel_noise > 0):
        raise ValueError(f"render_reference: target_rel_noise must be None or a float > 0, got {target_rel_noise!r}")
    if max_time_s is not None and not (isinstance(max_time_s, (int, float)) and max_time_s >= 0):
        raise ValueError(f"render_reference: max_time_s must be None or a number >= 0 (seconds), got {max_time_s!r}")
    last_seed = seed_base + -(-max_spp // spp_per_batch) - 1 if is_int(seed_base) else None
    if last_seed is None or seed_base < 0 or last_seed > MAX_SEED:
        raise ValueError(f"render_reference: seed_base must be an int >= 0 with seed_base + batches - 1 <= "
                         f"{MAX_SEED} (mi.render seeds are uint32), got {seed_base!r}")


def render_reference(scene_fn: Callable[[], Any], key_payload: Mapping, cache_root: str | os.PathLike | None = None,
                     spp_per_batch: int = 64, max_spp: int = 4096, target_rel_noise: float | None = None,
                     min_batches: int = MIN_BATCHES, max_time_s: float | None = None, hide_emitters: bool = True,
                     progress: bool = True, seed_base: int = 0, estimator: str = "volpath",
                     noise_region: str = "image", committed: str | os.PathLike | None = None) -> Reference:
    """Render (or load, or continue) the single-scattering (``max_depth = 2``) reference of a scene.

    ==================  ====================================================================================
    Parameter           Meaning
    ==================  ====================================================================================
    scene_fn            Zero-argument callable returning the ``mi.Scene``; called at most once, and only when
                        a batch must be rendered (a satisfied cache entry never loads the scene).
    key_payload         JSON-like dict describing the scene (config, resolution, ...); see :func:`reference_key`.
    cache_root          Folder holding one sub-folder per key (default :func:`default_cache_root`).
    spp_per_batch       Samples per pixel of one batch (one independent estimate). Part of the key.
    max_spp             Stop once ``spp >= max_spp`` (rounded up to whole batches).
    target_rel_noise    Also stop once ``n >= min_batches`` and ``rel_noise <= target_rel_noise``.
    min_batches         Batches needed before the noise rule applies (>= 2).
    max_time_s          Stop this session after the batch that exceeds this many wall-clock seconds (state
                        saved, ``meta['complete'] = False``); at least one batch is rendered per session.
    hide_emitters       ``volpath``'s ``hide_emitters``. Part of the key.
    progress            Show a tqdm bar (batches, spp, rel noise).
    seed_base           Batch ``i`` uses seed ``seed_base + i``; disjoint ranges give independent references.
                        Part of the key.
    estimator           ``"volpath"`` or ``"grid"`` (``volpath_grid``): the integrator of the batches. Key.
    noise_region        Where ``target_rel_noise`` is measured: ``"image"`` (all pixels) or ``"object"``
                        (:func:`object_mask`).
    committed           A folder of committed references (:func:`commit_reference`); one of this key that
                        satisfies the stopping rule is returned when the cache has none.
    ==================  ====================================================================================

    A stored reference that already satisfies the stopping rule (possibly with more spp than asked) is
    returned without rendering; otherwise rendering continues from the stored batches. Each finished batch
    is saved at once; an exception in a batch propagates and leaves the last saved state intact.
    """
    _check_args(spp_per_batch, max_spp, target_rel_noise, min_batches, max_time_s, seed_base)
    _check_noise_region(noise_region)
    spp_per_batch, max_spp, seed_base = int(spp_per_batch), int(max_spp), int(seed_base)
    doc = _key_document(key_payload, hide_emitters, spp_per_batch, seed_base, estimator)
    key = reference_key(key_payload, hide_emitters=hide_emitters, spp_per_batch=spp_per_batch,
                        seed_base=seed_base, estimator=estimator)
    folder = Path(cache_root) / key if cache_root is not None else default_cache_root() / key
    rule = (max_spp, target_rel_noise, min_batches, noise_region)

    hit = _cached_reference(folder, key, spp_per_batch, seed_base, *rule)
    if hit is None and not (folder / STATE_FILE).is_file():
        hit = _committed_reference(committed, key, *rule)
    if hit is not None:
        return hit
    folder.mkdir(parents=True, exist_ok=True)
    with _locked(folder):
        for stale in folder.glob(".*.tmp*"):  # temp files of a killed run: under the lock, nobody else writes
            stale.unlink(missing_ok=True)
        state = _load_or_discard(folder, key, spp_per_batch, seed_base)  # again: another process may have added
        return _extend(scene_fn, folder, key, doc, state, spp_per_batch, max_spp, target_rel_noise,
                       min_batches, max_time_s, progress, seed_base, noise_region)


def _check_noise_region(noise_region) -> None:
    if noise_region not in NOISE_REGIONS:
        raise ValueError(f"render_reference: noise_region {noise_region!r}; accepted: 'image' (all pixels) or "
                         "'object' (pixels above 2 % of the 99th percentile)")


def _extend(scene_fn, folder, key, doc, state, spp_per_batch, max_spp, target_rel_noise, min_batches,
            max_time_s, progress, seed_base, noise_region="image") -> Reference:
    """Render batches onto ``state`` until a stopping rule holds; save after each; write the outputs."""
    from tqdm.auto import tqdm

    t_start = time.perf_counter()
    reason = _stop_reason(state, max_spp, target_rel_noise, min_batches, noise_region)
    scene = integrator = None
    bar = None
    try:
        while reason is None:
            if scene is None:
                scene, integrator = _load_scene(scene_fn, doc["integrator"])
                shape = _film_shape(scene)
                if state is not None and state.shape != shape:
                    _discard(folder, f"{folder / STATE_FILE}: sums have shape {state.shape} but the scene's "
                                     f"film renders {shape}; the key payload should describe the resolution")
                    state = None
                if state is None:
                    state = _empty_state(key, shape, spp_per_batch, seed_base)
                bar = tqdm(total=-(-max_spp // spp_per_batch), initial=state.n, unit="batch",
                           desc=f"reference {key}", disable=not progress, leave=False)
            seed = seed_base + state.n
            t0 = time.perf_counter()
            image = _render_batch(scene, integrator, spp_per_batch, seed)
            seconds = time.perf_counter() - t0
            if image.shape != state.shape:
                raise RuntimeError(f"batch {state.n} (seed {seed}) rendered shape {image.shape}, expected "
                                   f"{state.shape}; {folder / STATE_FILE} left at {state.n} batches")
            if not np.all(np.isfinite(image)):
                raise RuntimeError(f"batch {state.n} (seed {seed}) has {int(np.sum(~np.isfinite(image)))} "
                                   f"non-finite pixel values; {folder / STATE_FILE} left at {state.n} batches")
            state = state.add(image, seconds)
            _write_state(folder / STATE_FILE, state)
            rn = _state_rel_noise(state, noise_region)
            bar.update(1)
            bar.set_postfix(spp=state.spp, rel_noise="n/a" if rn is None else f"{rn:.3g}", refresh=False)
            reason = _stop_reason(state, max_spp, target_rel_noise, min_batches, noise_region)
            if reason is None and max_time_s is not None and time.perf_counter() - t_start >= max_time_s:
                reason = "max_time_s"
    finally:
        if bar is not None:
            bar.close()
    return _finish(folder, state, doc, reason)


def _cached_reference(folder: Path, key: str, spp_per_batch: int, seed_base: int, max_spp: int,
                      target_rel_noise: float | None, min_batches: int,
                      noise_region: str = "image") -> Reference | None:
    """Fast path, no lock and no writes: the finished entry in ``folder`` if it satisfies this request."""
    if not (folder / STATE_FILE).is_file():
        return None
    state = _load_or_discard(folder, key, spp_per_batch, seed_base)
    if _stop_reason(state, max_spp, target_rel_noise, min_batches, noise_region) is None:
        return None
    meta = _outputs_current(folder, state, complete=True)
    if meta is None:
        return None
    mean, stderr = _mean_stderr(state.total, state.total_sq, state.n)
    return Reference(mean.astype(np.float32), stderr.astype(np.float32), meta, folder)


def _finish(folder: Path, state: _State, doc: dict, reason: str) -> Reference:
    """The outputs of a stopped session (written unless they already describe ``state``)."""
    complete = reason != "max_time_s"
    meta = _outputs_current(folder, state, complete)
    if meta is not None:  # killed after the outputs were written, or a lock-waiting duplicate call
        mean, stderr = _mean_stderr(state.total, state.total_sq, state.n)
        return Reference(mean.astype(np.float32), stderr.astype(np.float32), meta, folder)
    return _write_outputs(folder, state, doc, complete, reason)


def _load_scene(scene_fn, integrator: dict):
    """(scene, integrator) of a batch render; ``integrator`` is the key's :func:`integrator_dict`."""
    import mitsuba as mi

    scene = scene_fn()
    if not isinstance(scene, mi.Scene):
        raise ValueError(f"render_reference: scene_fn() must return a mitsuba.Scene, got {type(scene).__name__}")
    sampler = scene.sensors()[0].sampler().class_name()
    if sampler != "IndependentSampler":
        # batches are independent estimates only with independent samples (and the cache key assumes it)
        raise ValueError(f"render_reference: the scene's sampler is {sampler}; accepted: 'independent' (a "
                         "reference averages independent batches; volcone.scene.load_scene(..., "
                         "sampler='independent'))")
    return scene, mi.load_dict(dict(integrator))


# ---------------------------------------------------------------------------------------------- load

def load_reference(path_or_key: str | os.PathLike, cache_root: str | os.PathLike | None = None) -> Reference:
    """Read a finished reference: a cache folder path, or a 16-hex key under ``cache_root``.

    Reads ``meta.json``, ``mean.exr`` and ``stderr.exr``; raises :class:`CacheError` naming the file if one
    is missing, unreadable, or written for a different batch count than ``meta.json`` says.
    """
    from volcone.images import read_exr, read_exr_metadata

    p = Path(path_or_key)
    if not p.is_dir() and isinstance(path_or_key, str) and _KEY_RE.match(path_or_key):
        p = (Path(cache_root) if cache_root is not None else default_cache_root()) / path_or_key
    if not p.is_dir():
        raise CacheError(f"load_reference: {os.fspath(p)!r} is not a reference folder (pass a folder or a "
                         "16-hex key with its cache_root)")
    meta_path = p / META_FILE
    if not meta_path.is_file():
        hint = " (a render was started: call render_reference to finish it)" if (p / STATE_FILE).exists() else ""
        raise CacheError(f"{meta_path}: missing{hint}")
    meta = _read_meta(meta_path)
    images = []
    for name in (MEAN_FILE, STDERR_FILE):
        f = p / name
        try:
            img, tag = read_exr(f), read_exr_metadata(f)
        except (OSError, ValueError) as e:
            raise CacheError(f"{f}: cannot read ({e})") from e
        if tag.get("key") != meta["key"] or tag.get("n_batches") != meta["n_batches"]:
            raise CacheError(f"{f}: written for key {tag.get('key')!r} with {tag.get('n_batches')} batches, but "
                             f"{meta_path} says {meta['key']!r} with {meta['n_batches']}")
        if list(img.shape) != list(meta["shape"]):
            raise CacheError(f"{f}: shape {img.shape}, {meta_path} says {meta['shape']}")
        images.append(img)
    return Reference(images[0], images[1], meta, p)


# ----------------------------------------------------------------------------------------- committed

def committed_root() -> Path:
    """The repository's folder of committed references (``reference/references/<key>/``)."""
    return Path(__file__).resolve().parent / "references"


def _satisfies(meta: dict, max_spp: int, target_rel_noise: float | None, min_batches: int,
               noise_region: str) -> bool:
    if int(meta["spp"]) >= max_spp:
        return True
    noise = meta.get("rel_noise_fg") if noise_region == "object" else meta.get("rel_noise")
    return (target_rel_noise is not None and int(meta["n_batches"]) >= min_batches and noise is not None
            and noise <= target_rel_noise)


def _committed_reference(committed, key: str, max_spp: int, target_rel_noise: float | None, min_batches: int,
                         noise_region: str = "image") -> Reference | None:
    """The committed reference of ``key`` if there is one and it satisfies the stopping rule."""
    if committed is None or not (Path(committed) / key / META_FILE).is_file():
        return None
    ref = load_reference(Path(committed) / key)
    return ref if _satisfies(ref.meta, max_spp, target_rel_noise, min_batches, noise_region) else None


def downsample_reference(ref: Reference, factor: int) -> Reference:
    """``ref`` at 1/``factor`` of its resolution: the mean of each ``factor`` x ``factor`` block of pixels.

    Exact for the box reconstruction filter every volcone scene uses: a pixel of the coarse image is the
    average of the radiance over its area, which is the average of its sub-pixels' averages. The standard
    error of a block mean is sqrt(sum stderr^2) / factor^2 (the sub-pixels' estimates are independent), so
    the relative noise falls by about ``factor``. ``meta``: ``shape``, ``spp`` (samples per coarse pixel),
    the noise figures and ``downsampled_from`` ({"key", "factor", "shape"}) updated; ``path`` is the source's.
    """
    f = int(factor)
    h, w = ref.mean.shape[:2]
    if f < 1 or h % f or w % f:
        raise ValueError(f"downsample_reference: factor {factor!r} must be an int >= 1 dividing the "
                         f"reference's {w}x{h} pixels")
    if f == 1:
        return ref

    def blocks(a):
        return np.asarray(a, np.float64).reshape(h // f, f, w // f, f, -1)

    mean = blocks(ref.mean).mean(axis=(1, 3))
    stderr = np.sqrt((blocks(ref.stderr) ** 2).sum(axis=(1, 3))) / (f * f)
    meta = dict(ref.meta)
    meta.update({"shape": [h // f, w // f, int(mean.shape[-1])], "spp": int(ref.meta["spp"]) * f * f,
                 "rel_noise": _rel_noise(mean, stderr), "rel_noise_fg": rel_noise_object(mean, stderr),
                 "mean_value": float(np.mean(mean)),
                 "downsampled_from": {"key": ref.key, "factor": f, "shape": [h, w]}})
    return Reference(mean.astype(np.float32), stderr.astype(np.float32), meta, ref.path)


def committed_downsampled(committed, keys_by_factor: Mapping[int, str], max_spp: int,
                          target_rel_noise: float | None, min_batches: int,
                          noise_region: str = "image") -> Reference | None:
    """Of the committed references of ``{factor: key}``, box-downsampled by their factor
    (:func:`downsample_reference`), the least noisy on ``noise_region`` that satisfies the stopping rule;
    else None."""
    found = []
    for factor, key in sorted(keys_by_factor.items()):
        if committed is None or not (Path(committed) / key / META_FILE).is_file():
            continue
        ref = downsample_reference(load_reference(Path(committed) / key), factor)
        noise = ref.meta["rel_noise_fg" if noise_region == "object" else "rel_noise"]
        if noise is not None and _satisfies(ref.meta, max_spp, target_rel_noise, min_batches, noise_region):
            found.append((noise, factor, ref))
    return min(found, key=lambda t: t[:2])[2] if found else None


def _write_exr_half(path: Path, rgb: np.ndarray, tag: dict) -> None:
    """A half-float RGB OpenEXR (Mitsuba's writer compresses it) with the JSON ``tag`` of :func:`write_exr`."""
    import mitsuba as mi

    from volcone.images import METADATA_ATTRIBUTE, atomic_write

    bmp = mi.Bitmap(np.ascontiguousarray(rgb, np.float32), mi.Bitmap.PixelFormat.RGB)
    bmp = bmp.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.Float16, False)
    bmp.metadata()[METADATA_ATTRIBUTE] = json.dumps(tag, sort_keys=True)
    with atomic_write(path) as tmp:
        bmp.write(str(tmp), mi.Bitmap.FileFormat.OpenEXR)


def commit_reference(ref: Reference, root: str | os.PathLike | None = None) -> Path:
    """Copy a finished reference into ``root/<key>/`` (default :func:`committed_root`) as the repository keeps
    it: half-float ``mean.exr`` and ``stderr.exr`` (relative rounding 5e-4, far below a reference's noise) and
    ``meta.json`` (no ``state.npz``: a committed reference is read, not continued). Returns the folder."""
    from volcone.images import atomic_write

    if not ref.complete:
        raise ValueError(f"commit_reference: {ref.path} is not complete (stop reason "
                         f"{ref.meta.get('stop_reason')!r}); finish it first")
    folder = Path(root if root is not None else committed_root()) / ref.key
    folder.mkdir(parents=True, exist_ok=True)
    meta = dict(ref.meta)
    if meta.get("rel_noise_fg") is None:
        meta["rel_noise_fg"] = rel_noise_object(ref.mean, ref.stderr)
    meta["stored_as"] = "float16"
    tag = {"key": ref.key, "n_batches": meta["n_batches"], "spp": meta["spp"]}
    _write_exr_half(folder / MEAN_FILE, ref.mean, {**tag, "image": "mean"})
    _write_exr_half(folder / STDERR_FILE, ref.stderr, {**tag, "image": "stderr"})
    with atomic_write(folder / META_FILE) as tmp:
        tmp.write_text(json.dumps(meta, indent=2, sort_keys=True, allow_nan=False) + "\n")
    return folder


def list_references(roots: Mapping[str, str | os.PathLike] | None = None) -> list[dict]:
    """One row per finished reference under ``roots`` ({label: folder}; default the cache and the committed
    folder): ``config``, ``width``, ``height``, ``spp``, ``rel_noise_fg``, ``estimator``, and ``where``
    (the label), ``complete``, ``time_s``, ``key``, ``path``. Unreadable folders are skipped."""
    if roots is None:
        roots = {"cache": default_cache_root(), "committed": committed_root()}
    rows = []
    for label, root in roots.items():
        root = Path(root)
        if not root.is_dir():
            continue
        for meta_path in sorted(root.glob(f"*/{META_FILE}")):
            try:
                meta = _read_meta(meta_path)
                noise = meta.get("rel_noise_fg")
                if noise is None and int(meta["n_batches"]) >= 2:  # written before the object noise existed
                    ref = load_reference(meta_path.parent)
                    noise = rel_noise_object(ref.mean, ref.stderr)
            except CacheError:
                continue
            payload = meta.get("payload") or {}
            h, w = meta["shape"][:2]
            rows.append({"config": payload.get("name"), "width": w, "height": h, "spp": meta["spp"],
                         "rel_noise_fg": noise,
                         "estimator": meta.get("estimator") or (meta.get("integrator") or {}).get("type", "volpath"),
                         "where": label, "complete": bool(meta["complete"]), "time_s": meta.get("time_s"),
                         "key": meta["key"], "path": str(meta_path.parent)})
    return rows
