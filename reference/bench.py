"""``volcone bench``: run time against error, gaussian_cone against the unbiased estimators, at equal error.

Per config, all in one run on this machine (ratios are what counts; absolute times are noisy):

- the reference: the config's committed low-noise reference (box-downsampled at 128x128: 1 % noise on the
  object), or one rendered to ``ref_noise`` on the object; every error is the relative RMSE on the object
  (pixels above 2 % of the reference's 99th percentile), corrected for the reference's own noise;
- the unbiased estimators, volpath (``max_depth`` 2, Mitsuba's) and volpath_grid (volcone's, the same
  expectation with a majorant grid), at growing spp with seeds disjoint from the reference's. Their error is
  their noise, err^2 = s^2 / spp, and their time t = t0 + c spp: the time they need to reach an error e is
  taken as c s^2 / e^2 (s^2 and c fitted to all their points; the fixed cost t0 left out, which favours them);
- gaussian_cone, the default preset at several spp with the config's sampler (multijitter, the one the
  configs use) and with Mitsuba's ``independent`` (a user's own XML may use it), with ``samplers`` under
  Mitsuba's others too (orthogonal, ...: each at the spp it renders), the ``paper`` preset, and
  emission-absorption alone (the same march, no lighting: the floor of any lighting method); with
  ``ablations`` also the knobs of ``ABLATIONS``. Each: the first render (set-up, precomputation, compilation)
  and the warm one (best of two);
- the equal-error speedup: the time an unbiased estimator needs for gaussian_cone's error over gaussian_cone's
  time, in CPU time of the process (all threads: steadier than the wall clock on a shared machine; the wall
  times are recorded too). Per sampler, the best over the spp.

Writes ``bench.json`` (resumable: finished configs are kept), ``bench.md`` and ``bench.png``. With
``--sweep SEED`` the scenes are those ``volcone sweep --seed SEED`` draws from the data sets no config uses
(scenes the method was not tuned on), against references rendered here.
"""
from __future__ import annotations

import json
import math
import resource
from pathlib import Path

import numpy as np

from .sweep import REF_NOISE as SWEEP_REF_NOISE, checked_datasets, draw_for

RESULTS = Path(__file__).resolve().parent / "results"

DEFAULT_SPP = (4, 16, 64)
SAMPLERS = ("config", "independent")
#: the samplers a run may add (``--samplers``): Mitsuba's others; ``orthogonal`` takes squares of primes
EXTRA_SAMPLERS = ("orthogonal", "stratified", "ldsampler")
UNBIASED = {"volpath": (1, 4, 16), "volpath_grid": (4, 16, 64)}  # estimator: spp
ABLATIONS = [  # (label, gaussian_cone parameters, sampler or None for the config's), at the middle spp
    ("improved", {"preset": "improved"}, None),
    ("1 point", {"shading_points": 1}, None),
    ("4 points", {"shading_points": 4}, None),
    ("split 7", {"split": 7}, None),
    ("pyramid base 64", {"pyramid_resolution": 64}, None),
    ("majorant_step 0 (a step_size everywhere)", {"majorant_step": 0.0}, None),
    ("steps of 1 voxel", {"step_size": 1.0}, None),
    ("object space 128", {"light_cache": 128}, None),
    ("not stratified", {"stratify": False}, "independent"),
    ("every sphere and sky cone", {"sphere_stride": 1, "sky_stride": 1}, None),
    ("no pilot (sphere_stride 4, points by the lighting's cost)", {"pilot_pixels": 0}, None),
    ("Gaussians 2.5 sigma apart (the paper's)", {"sample_spacing": 2.5}, None),
    # where the lighting's time goes (biased: the cones' time is the difference to the default)
    ("no occlusion cones (occlusion_distance 0, 2 points)", {"occlusion_distance": 0.0, "shading_points": 2}, None),
    ("no shadow cones (shadow_distance 0)", {"shadow_distance": 0.0}, None),
    ("accurate", {"preset": "accurate"}, None),
]
DEFAULT_LABEL = "default"
#: the references' noise on the object for configs: that of the committed ones (for drawn scenes, ``--sweep``,
#: rendered here: ``volcone sweep``'s, SWEEP_REF_NOISE)
CONFIG_REF_NOISE = 0.02


def _timed(scene, integ, spp, seed=0, compile_time=False):
    from ..render import render_timed

    return render_timed(scene, integ, spp, seed, compile_time=compile_time)


def _warm(scene, integ, spp, repeats=2, moving_camera=False, seed=0):
    """The best of ``repeats`` warm renders (the least disturbed by other work): (image, wall s, CPU s).

    With ``moving_camera`` gaussian_cone's AO light cache is dropped before each, as a camera move would."""
    best = None
    for _ in range(repeats):
        if moving_camera and hasattr(integ, "forget"):
            integ.forget("ao_cache")
        t = _timed(scene, integ, spp, seed)
        if best is None or t.cpu_seconds < best.cpu_seconds:
            best = t
    return best


def _fresh_kernels():
    """Forget compiled kernels, so that a 'first render' compiles as a new configuration would."""
    import drjit as dr

    dr.flush_kernel_cache()
    if hasattr(dr, "flush_malloc_cache"):
        dr.flush_malloc_cache()


def fit_unbiased(points):
    """(s2, c): an unbiased estimator's variance per sample, err^2 = s2 / spp, and its cost per spp from
    t = t0 + c spp (least squares; c = t / spp with one point), from ``points`` [{spp, cpu_s, rel_rmse}]."""
    pts = [p for p in points if p["rel_rmse"] > 0 and p["cpu_s"] > 0]
    if not pts:
        return math.nan, math.nan
    s2 = float(np.mean([p["rel_rmse"] ** 2 * p["spp"] for p in pts]))
    n, t = np.array([p["spp"] for p in pts], float), np.array([p["cpu_s"] for p in pts], float)
    c = float(np.polyfit(n, t, 1)[0]) if len(set(n)) > 1 else float(t[0] / n[0])
    return s2, (c if c > 0 else float(np.max(t / n)))


def equal_error_time(fit, target_err):
    """The time c s2 / e^2 an unbiased estimator of :func:`fit_unbiased` ``fit`` needs for error e."""
    s2, c = fit
    if not (target_err > 0 and s2 > 0 and c > 0):
        return math.inf
    return c * s2 / target_err ** 2


def sampler_spp(sampler: str, spp: int) -> int:
    """The sample count Mitsuba's ``sampler`` renders for a requested ``spp`` (orthogonal: the next square
    of a prime, stratified and multijitter: the next square, ldsampler: the next power of two)."""
    import mitsuba as mi

    return int(mi.load_dict({"type": sampler, "sample_count": int(spp)}).sample_count())


def _plan(spp_list, ablations, samplers=SAMPLERS, config_sampler="multijitter"):
    """The gaussian_cone rows: (label, params, spp, sampler or None for the config's ``config_sampler``);
    ``samplers``: the default's rows under each (``config``: the config's own), each at the spp it renders
    for the requested ones (:func:`sampler_spp`)."""
    def counts(smp):
        return sorted({sampler_spp(smp, s) for s in spp_list})

    rows = [(DEFAULT_LABEL, {}, s, None) for s in counts(config_sampler)]
    rows += [(DEFAULT_LABEL, {}, s, "independent") for s in spp_list]
    for smp in samplers:
        if smp not in SAMPLERS and smp != config_sampler:
            rows += [(DEFAULT_LABEL, {}, n, smp) for n in counts(smp)]
    mid = spp_list[len(spp_list) // 2]
    rows.append(("paper", {"preset": "paper"}, mid, None))
    rows += [(label, p, mid, smp) for label, p, smp in selected_ablations(ablations)]
    return rows


def selected_ablations(ablations) -> list:
    """The :data:`ABLATIONS` a run renders: all (``True``), none (``False``, ``None``), or those whose label
    holds one of the strings in ``ablations`` (a ValueError naming the labels where none does)."""
    if isinstance(ablations, bool) or ablations is None:
        return list(ABLATIONS) if ablations else []
    picked = [a for a in ABLATIONS if any(t in a[0] for t in ablations)]
    if not picked:
        raise ValueError(f"volcone bench: --ablations {list(ablations)} matches no ablation; accepted: parts of "
                         f"{[a[0] for a in ABLATIONS]}")
    return picked


def bench_config(name, res=256, spp_list=DEFAULT_SPP, ref_noise=0.02, ablations=False, progress=True,
                 samplers=SAMPLERS, cfg=None, params=None):
    """One config's rows (see the module docstring): ``name`` a config's name or TOML path, or with ``cfg``
    (a :class:`~volcone.config.Config`, e.g. a scene `volcone sweep` draws) that config, under ``name``;
    ``params`` (gaussian_cone parameters, ``-D``) under every gaussian_cone row, an ablation's over them."""
    import mitsuba as mi

    from ..config import load_config
    from ..scene import integrator_dict, load_scene, medium_grids
    from .groundtruth import integrator_dict as unbiased_dict
    from .harness import default_estimator, reference_on_object
    from .metrics import relative_noise_corrected_rmse, relative_noise_corrected_rmse_on

    cfg = load_config(name) if cfg is None else cfg
    ref, mask, ref_noise_on = reference_on_object(cfg, (res, res), ref_noise, progress, max_spp=1 << 20)
    sigma_t, albedo, world = medium_grids(cfg)
    hide = bool(cfg.lighting["hide_emitters"])
    out = {"config": name, "model": cfg.lighting["model"], "res": res, "sampler": cfg.camera["sampler"],
           "ref_spp": ref.meta["spp"], "ref_estimator": ref.meta.get("estimator"),
           "ref_rel_noise_fg": ref_noise_on, "ref_downsampled": bool(ref.meta.get("downsampled_from")),
           "max_optical_depth": max_optical_depth(sigma_t, world), "grid_bytes": sigma_t.nbytes + albedo.nbytes,
           "variants": [], "unbiased": {}, "refused": []}

    def errors(img):
        return (relative_noise_corrected_rmse_on(img, ref.mean, ref.stderr, mask),
                relative_noise_corrected_rmse(img, ref.mean, ref.stderr))

    scenes = {}

    def scene_for(sampler):
        if sampler not in scenes:
            scenes[sampler] = load_scene(cfg, spp=1, resolution=(res, res), integrator=None, sampler=sampler)
        return scenes[sampler]

    for est, spps in UNBIASED.items():
        if est == "volpath_grid" and default_estimator(cfg) != "grid":
            continue  # volpath_grid renders the medium's cube only
        integ = mi.load_dict(unbiased_dict(hide, est))
        scene = scene_for("independent")
        _timed(scene, integ, 1, seed=10 ** 6)  # compilation
        pts = []
        for s in spps:
            t = _timed(scene, integ, s, seed=10 ** 6 + s)
            e_obj, e_img = errors(t.image)
            pts.append({"spp": s, "cpu_s": t.cpu_seconds, "wall_s": t.seconds, "rel_rmse": e_obj, "rel_rmse_image": e_img})
        s2, c = fit_unbiased(pts)
        out["unbiased"][est] = {"points": pts, "s2": s2, "cpu_per_spp": c,
                                "us_per_sample": c / (res * res) * 1e6}
        if progress:
            print(f"  {name} {est}: " + ", ".join(f"{p['spp']} spp {p['rel_rmse']:.3f} in {p['cpu_s']:.1f} s CPU"
                                                  for p in pts), flush=True)

    mid = spp_list[len(spp_list) // 2]
    given = dict(params or {})
    ea = mi.load_dict(integrator_dict(cfg, "gaussian_cone", **{**given, "emission_absorption": True}))
    _timed(scene_for(None), ea, mid)
    t = _warm(scene_for(None), ea, mid)
    out["ea"] = {"spp": mid, "cpu_s": t.cpu_seconds, "wall_s": t.seconds,
                 "us_per_sample": t.cpu_seconds / (res * res * mid) * 1e6}
    integs = {}
    for label, params, spp, sampler in _plan(list(spp_list), ablations, samplers, cfg.camera["sampler"]):
        key = json.dumps(params, sort_keys=True)
        try:
            if key not in integs:
                _fresh_kernels()
                integs[key] = mi.load_dict(integrator_dict(cfg, "gaussian_cone", **{**given, **params}))
            integ, scene = integs[key], scene_for(sampler)
            first = _timed(scene, integ, spp, compile_time=True)
        except Exception as e:  # an ablation this scene refuses (e.g. light_cache with surfaces): listed, skipped
            reason = _refusal(e)
            if label == DEFAULT_LABEL or reason is None:
                raise
            out["refused"].append({"label": label, "params": params, "reason": reason})
            if progress:
                print(f"  {name} {label}: refused: {reason}", flush=True)
            continue
        warm = _warm(scene, integ, spp, moving_camera=bool(params.get("light_cache")))
        e_obj, e_img = errors(warm.image)
        row = {"label": label, "params": params, "spp": spp, "sampler": sampler or cfg.camera["sampler"],
               "first_s": first.seconds, "compile_s": first.compile_seconds, "cpu_s": warm.cpu_seconds,
               "wall_s": warm.seconds, "rel_rmse": e_obj, "rel_rmse_image": e_img,
               "us_per_sample": warm.cpu_seconds / (res * res * spp) * 1e6,
               "cost_over_ea": (warm.cpu_seconds / spp) / (out["ea"]["cpu_s"] / mid),
               "precompute_bytes": integ.precompute_bytes()}
        report = integ.tuning_report() if hasattr(integ, "tuning_report") else None
        chosen = None if report is None else report["chosen"]  # the pilot's, once per scene
        row["tuning"] = None if chosen is None else chosen.label()
        for f in ("sphere_stride", "shading_points", "sphere_sub_cones"):
            row[f] = None if chosen is None else getattr(chosen, f)
        row["pilot_s"] = None if report is None else report["seconds"]
        for est, u in out["unbiased"].items():
            t_eq = equal_error_time((u["s2"], u["cpu_per_spp"]), e_obj)
            row[f"speedup_{est}"] = t_eq / max(warm.cpu_seconds, 1e-9)
        out["variants"].append(row)
        if progress:
            sp = ", ".join(f"{row[f'speedup_{e}']:.0f}x {e}" for e in out["unbiased"])
            print(f"  {name} {label} {spp} spp {row['sampler']}: error {e_obj:.3f} on the object, "
                  f"{warm.cpu_seconds:.2f} s CPU ({warm.seconds:.2f} s wall), {row['cost_over_ea']:.2f} x EA; "
                  f"equal-error speedup {sp}", flush=True)
    out["best"] = _best(out)
    out["peak_rss_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return out


def _refusal(exc) -> str | None:
    """The message of the integrator's refusal (an UnsupportedSceneError or a ValueError) in the cause chain
    of ``exc`` (``mi.render`` wraps it; ``mi.load_dict`` quotes it), or None if ``exc`` is something else."""
    from ..integrators.scene_lighting import UnsupportedSceneError
    from ..render import cause_chain, plugin_errors

    for e in cause_chain(exc):
        if isinstance(e, (UnsupportedSceneError, ValueError)):
            return str(e)
    quoted = [msg for name, msg in plugin_errors(exc) if name in ("UnsupportedSceneError", "ValueError")]
    return quoted[-1] if quoted else None


def max_optical_depth(sigma_t, world):
    """The largest optical depth across the medium's box along a grid axis: sigma_t (z, y, x) in 1 / world
    unit, ``world`` the box's (x, y, z) size."""
    return max(float(np.max(sigma_t.sum(axis=a))) * world[2 - a] / sigma_t.shape[a] for a in range(3))


def _best(out):
    """Per sampler of the default rows, the best equal-error speedup over the spp, per unbiased estimator."""
    best = {}
    for row in out["variants"]:
        if row["label"] != DEFAULT_LABEL:
            continue
        for est in out["unbiased"]:
            k = f"{row['sampler']} vs {est}"
            if row[f"speedup_{est}"] > best.get(k, {"speedup": -1})["speedup"]:
                best[k] = {"speedup": row[f"speedup_{est}"], "spp": row["spp"], "rel_rmse": row["rel_rmse"]}
    return best


def run(configs, res=256, spp_list=DEFAULT_SPP, ref_noise=0.02, ablations=False, out=RESULTS, resume=True,
        progress=True, samplers=SAMPLERS, params=None):
    """Bench ``configs`` (names or TOML paths, or :class:`~volcone.config.Config` objects, each under its
    name) into ``out``, with the gaussian_cone parameters ``params`` (``-D``) under every row of it."""
    from ..config import Config
    from ..images import atomic_write
    from .results_file import ConfigRows

    bad = [x for x in samplers if x not in SAMPLERS + EXTRA_SAMPLERS]
    if bad:
        raise ValueError(f"volcone bench: sampler(s) {bad}; accepted: {list(SAMPLERS + EXTRA_SAMPLERS)}")
    samplers = tuple(dict.fromkeys(SAMPLERS + tuple(samplers)))
    chosen = selected_ablations(ablations)  # refused before any render or folder
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    settings = {"res": res, "spp": list(spp_list), "ref_noise": ref_noise,
                "ablations": ablations if isinstance(ablations, bool) else [a[0] for a in chosen],
                "unbiased": {k: list(v) for k, v in UNBIASED.items()}, "format": 2}
    if samplers != SAMPLERS:  # the files of runs without extra samplers stay valid
        settings["samplers"] = list(samplers)
    if params:  # as are those of runs without -D
        settings["params"] = dict(params)
    given = {(c.name if isinstance(c, Config) else c): (c if isinstance(c, Config) else None) for c in configs}
    results = ConfigRows(out / "bench.json", settings, list(given), resume)
    for name, cfg in given.items():
        if name in results.done:
            continue
        if progress:
            print(f"bench {name} ({res}x{res}):", flush=True)
        results.add(bench_config(name, res, spp_list, ref_noise, ablations, progress=progress, samplers=samplers,
                                 cfg=cfg, params=params))
    rows = results.write()
    md = format_summary(rows, settings)
    with atomic_write(out / "bench.md") as tmp:
        Path(tmp).write_text(md)
    plot(rows, out / "bench.png")
    return rows, md


def _x(v, fmt="{:.0f}"):
    return "-" if v is None or not math.isfinite(v) else fmt.format(v)


def _tuning_cell(v) -> str:
    """The pilot's choice of a row (its stride and points) and its seconds; a row of a run before the rows held
    the two numbers is read by its label (``sphere_stride=q, shading_points=n``)."""
    if not v.get("tuning"):
        return "-"
    q, n, m = v.get("sphere_stride"), v.get("shading_points"), v.get("sphere_sub_cones") or 3
    if q is None or n is None:
        q, n = (part.split("=")[1] for part in v["tuning"].split(", ")[:2])
    sub = "" if int(m) == 3 else f", {m} sub-cone{'s' if int(m) > 1 else ''}"
    return f"stride {q}, {n} points{sub} ({v['pilot_s']:.1f} s)"


def format_summary(rows, settings) -> str:
    s = settings
    ests = list(UNBIASED)
    extra = [x for x in s.get("samplers", SAMPLERS) if x not in SAMPLERS]
    names = ["config sampler", "independent"] + extra
    given = "".join(f" {k}={v}" for k, v in s.get("params", {}).items())
    lines = [f"Settings: {s['res']}x{s['res']}; gaussian_cone default{' with' + given if given else ''} at {s['spp']} "
             "spp; errors on the object against "
             f"references with at most {s['ref_noise']} relative noise there, corrected for it; times are CPU "
             "seconds of the process (all threads), one run on this machine.", "",
             "Equal-error speedup of the default preset over each unbiased estimator (best over the spp; "
             "its spp and error in brackets):", "",
             "| config | model | max optical depth | " + " | ".join(f"{smp} vs {e}" for smp in names for e in ests)
             + " | EA / volpath per sample | default / EA |",
             "|---|---|---|" + "---|" * (len(names) * len(ests)) + "---|---|"]
    for r in rows:
        cells = []
        for smp in [r["sampler"], "independent"] + extra:
            for e in ests:
                b = r["best"].get(f"{smp} vs {e}")
                cells.append("-" if b is None else f"{b['speedup']:.0f}x ({b['spp']} spp, {b['rel_rmse']:.3f})")
        vp = r["unbiased"].get("volpath", {}).get("us_per_sample")
        mid = [v for v in r["variants"] if v["label"] == DEFAULT_LABEL and v["spp"] == r["ea"]["spp"]
               and v["sampler"] == r["sampler"]]
        lines.append(f"| {r['config']} | {r['model']} | {r['max_optical_depth']:.0f} | " + " | ".join(cells) +
                     f" | {_x(r['ea']['us_per_sample'] / vp if vp else None, '{:.2f}')} | "
                     f"{_x(mid[0]['cost_over_ea'] if mid else None, '{:.2f}')} |")
    lines += ["", "| config | variant | spp | sampler | error (object) | error (image) | CPU (s) | wall (s) | first (s) "
              "| us / sample | x EA | " + " | ".join(f"speedup vs {e}" for e in ests) + " | precompute MB | pilot's choice "
              "(its wall s, in first) |",
              "|---|---|---|---|---|---|---|---|---|---|---|" + "---|" * len(ests) + "---|---|"]
    for r in rows:
        for v in r["variants"]:
            lines.append(f"| {r['config']} | {v['label']} | {v['spp']} | {v['sampler']} | {v['rel_rmse']:.3f} | "
                         f"{v['rel_rmse_image']:.3f} | {v['cpu_s']:.2f} | {v['wall_s']:.2f} | {v['first_s']:.2f} | "
                         f"{v['us_per_sample']:.2f} | {v['cost_over_ea']:.2f} | " +
                         " | ".join(_x(v.get(f"speedup_{e}"), "{:.1f}") for e in ests) +
                         f" | {v['precompute_bytes'] / 2**20:.1f} | {_tuning_cell(v)} |")
    refused = [(r["config"], x) for r in rows for x in r.get("refused", [])]
    if refused:
        lines += [""] + [f"Refused by the scene, not measured: {c} {x['label']} ({x['reason']})" for c, x in refused]
    lines += ["", "| config | estimator | spp | error (object) | CPU (s) | wall (s) | us / sample (fit) |",
              "|---|---|---|---|---|---|---|"]
    for r in rows:
        for e, u in r["unbiased"].items():
            for p in u["points"]:
                lines.append(f"| {r['config']} | {e} | {p['spp']} | {p['rel_rmse']:.3f} | {p['cpu_s']:.2f} | "
                             f"{p['wall_s']:.2f} | {u['us_per_sample']:.2f} |")
    lines += ["", "| config | reference | its noise on the object | EA us / sample | grids MB | peak RSS MB |",
              "|---|---|---|---|---|---|"]
    for r in rows:
        how = f"{r['ref_estimator']}, {r['ref_spp']} spp" + (", box-downsampled" if r["ref_downsampled"] else "")
        lines.append(f"| {r['config']} | {how} | {_x(r['ref_rel_noise_fg'], '{:.4f}')} | "
                     f"{r['ea']['us_per_sample']:.2f} | {r['grid_bytes'] / 2**20:.1f} | {r['peak_rss_bytes'] / 2**20:.0f} |")
    return "\n".join(lines) + "\n"


_MARKERS = {"paper": ("tab:red", "v"), "ablation": ("tab:grey", "x")}
_ESTIMATOR_STYLE = {"volpath": ("k", "-"), "volpath_grid": ("tab:brown", "--")}


def plot(rows, path):
    """One panel per config: error against CPU time, log-log; the unbiased estimators as their fitted lines
    e = sqrt(c s2 / t) through their points; the default preset per sampler as connected points over its
    spp (highlighted), the paper and ablations as single markers; the legend outside the panels."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ..images import atomic_write

    n = max(1, len(rows))
    cols = min(n, 4)
    nrows = -(-n // cols)
    fig = Figure(figsize=(3.3 * cols + 2.2, 2.9 * nrows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(nrows, cols, squeeze=False)).ravel()
    handles = {}
    for ax, r in zip(axes, rows):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ts = [v["cpu_s"] for v in r["variants"]]
        for e, u in r["unbiased"].items():
            color, ls = _ESTIMATOR_STYLE[e]
            pts = u["points"]
            ax.plot([p["cpu_s"] for p in pts], [p["rel_rmse"] for p in pts], "o", color=color, ms=3)
            t = np.geomspace(min(ts + [p["cpu_s"] for p in pts]) / 2, max(ts + [p["cpu_s"] for p in pts]) * 50, 50)
            handles[e], = ax.plot(t, np.sqrt(u["cpu_per_spp"] * u["s2"] / t), ls, color=color, lw=1, label=e)
        others = sorted({v["sampler"] for v in r["variants"]} - {r["sampler"], "independent"})
        styles = [(r["sampler"], "tab:blue", "o"), ("independent", "tab:cyan", "s")]
        styles += [(x, c, "^") for x, c in zip(others, ("tab:green", "tab:olive", "tab:pink"))]
        for smp, color, mk in styles:
            d = sorted((v for v in r["variants"] if v["label"] == DEFAULT_LABEL and v["sampler"] == smp),
                       key=lambda v: v["spp"])
            lbl = f"default, {'config sampler' if smp == r['sampler'] else smp}"
            handles[lbl], = ax.plot([v["cpu_s"] for v in d], [v["rel_rmse"] for v in d], "-" + mk, color=color,
                                    lw=2, ms=5, label=lbl)
            for v in d:
                ax.annotate(str(v["spp"]), (v["cpu_s"], v["rel_rmse"]), fontsize=6, xytext=(3, 3),
                            textcoords="offset points")
        for v in r["variants"]:
            if v["label"] == DEFAULT_LABEL:
                continue
            color, mk = _MARKERS["paper" if v["label"] == "paper" else "ablation"]
            lbl = "paper" if v["label"] == "paper" else "ablations"
            handles[lbl], = ax.plot(v["cpu_s"], v["rel_rmse"], mk, color=color, ms=5, label=lbl)
        best = r["best"].get(f"{r['sampler']} vs volpath")
        ax.set_title(f"{r['config']} ({r['model']})" + (f": {best['speedup']:.0f}x" if best else ""), fontsize=8)
        ax.set_xlabel("CPU time (s)", fontsize=7)
        ax.set_ylabel("relative RMSE on the object", fontsize=7)
        ax.tick_params(labelsize=6)
    for ax in axes[len(rows):]:
        ax.set_axis_off()
    fig.legend(list(handles.values()), list(handles), loc="outside right center", fontsize=7)
    with atomic_write(path) as tmp:
        fig.savefig(tmp, dpi=110)


def add_parser(sub):
    from ..options import add_defines, add_resolution, add_results_options, positive_int

    s = sub.add_parser("bench", help="equal-error speedup: gaussian_cone against volpath and volpath_grid")
    s.add_argument("configs", nargs="*", help="config names (default: all); with --sweep, data set names "
                   "(default: those no config uses)")
    s.add_argument("--sweep", type=int, metavar="SEED", default=None,
                   help="bench the scenes `volcone sweep --seed SEED` draws (scenes no config describes) "
                        "instead of configs; results in results/bench_sweep/seed<SEED> by default")
    s.add_argument("--skies", action="store_true", help="with --sweep: the scenes `volcone sweep --skies` draws "
                   "(a clear sky image holding the sun); results in results/bench_sweep/skies/seed<SEED>")
    add_resolution(s, default=256, square=True)
    s.add_argument("--spp", type=positive_int, nargs="+", default=list(DEFAULT_SPP),
                   help="gaussian_cone's spp (default 4 16 64)")
    s.add_argument("--ablations", nargs="*", metavar="LABEL", default=None,
                   help="also the knobs of the default preset: all, or those whose label holds one of the "
                        "LABELs (e.g. --ablations 'no pilot'; the configs before it)")
    s.add_argument("--samplers", nargs="+", default=[], choices=EXTRA_SAMPLERS, metavar="SAMPLER",
                   help="the default's rows under these Mitsuba samplers too, at the spp each renders "
                        f"(beside the config's and independent; one of {list(EXTRA_SAMPLERS)})")
    add_defines(s, "gaussian_cone parameter, under every row (an ablation's own over it)")
    add_results_options(s, RESULTS, CONFIG_REF_NOISE,
                        f": the committed ones; {SWEEP_REF_NOISE} with --sweep, rendered here")
    s.set_defaults(func=_cmd, ref_noise=None)  # None: by --sweep


def _cmd(args) -> int:
    from .. import set_variant
    from ..config import list_configs
    from ..options import check_ref_noise, parse_defines

    ref_noise = args.ref_noise
    if ref_noise is None:
        ref_noise = CONFIG_REF_NOISE if args.sweep is None else SWEEP_REF_NOISE
    check_ref_noise(ref_noise)
    params = parse_defines(args.define)
    set_variant(args.variant)
    configs, out = args.configs or list_configs(), args.out
    if args.skies and args.sweep is None:
        raise ValueError("volcone bench: --skies without --sweep SEED; accepted: --skies with --sweep (the "
                         "configs say their own sky)")
    if args.sweep is not None:
        configs = [cfg for cfg, _ in draw_for(args.sweep, checked_datasets(args.configs), skies=args.skies)]
        if Path(out) == RESULTS:
            out = RESULTS.joinpath("bench_sweep", *(["skies"] if args.skies else []), f"seed{args.sweep}")
    _, md = run(configs, res=args.res, spp_list=sorted(set(args.spp)),
                ref_noise=ref_noise, out=out, resume=not args.fresh,
                # --ablations alone: all of them; with labels: those; absent: none
                ablations=True if args.ablations == [] else (args.ablations or False),
                samplers=tuple(args.samplers), params=params)
    print(md)
    return 0
