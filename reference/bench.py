"""``volcone bench``: run time against error, for gaussian_cone over its knobs and for volpath at growing spp.

Per config, all in one run on this machine (ratios are what counts; absolute times are noisy):

- the volpath reference (cached, many spp) gives the error of everything else: relative RMSE corrected
  for the reference's own noise;
- gaussian_cone variants (preset, split, step, pyramid resolution, image or object space): first render
  (set-up, precomputation, kernel compilation; the compile time itself from Dr.Jit's kernel history; a
  kernel already in Dr.Jit's on-disk cache from an earlier run counts as compiled) and warm render time
  (best of 3, the least disturbed by other work);
- volpath at growing spp with seeds disjoint from the reference: its error falls as k / sqrt(time); the
  fit gives the time volpath needs to reach each variant's error, and the equal-error speedup;
- emission-absorption alone (the paper's fixed-step march, no lighting) as the floor: AO / EA and
  AO+shadow / EA cost ratios.

Writes ``bench.json`` (resumable: finished configs are kept), ``bench.md`` and ``bench.png`` (log time axis).
"""
from __future__ import annotations

import json
import math
import resource
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"

VARIANTS = [  # (label, gaussian_cone parameters); the sampled rows after the first are its ablations
    ("paper", {"preset": "paper"}),
    ("improved", {"preset": "improved"}),
    ("improved split7", {"preset": "improved", "split": 7}),
    ("sampled", {"preset": "sampled"}),
    ("sampled axes", {"preset": "sampled", "cone_sampling": False}),
    ("sampled r_sigma2", {"preset": "sampled", "r_sigma": 2.0}),
    ("sampled paper-amp", {"preset": "sampled", "amplitude": "paper"}),
    ("sampled 1 point", {"preset": "sampled", "shading_points": 1}),
    ("sampled 4 points", {"preset": "sampled", "shading_points": 4}),
    ("sampled split1", {"preset": "sampled", "split": 1}),
    ("sampled split7", {"preset": "sampled", "split": 7}),
    ("sampled pyr64", {"preset": "sampled", "pyramid_resolution": 64}),
    ("sampled object64", {"preset": "sampled", "light_cache": 64}),
    ("sampled object128", {"preset": "sampled", "light_cache": 128}),
    ("accurate", {"preset": "accurate"}),
]
VOLPATH_SPP = (1, 4, 16, 64)


def _timed_render(scene, integ, spp, seed=0):
    from ..render import render_timed

    t = render_timed(scene, integ, spp, seed, compile_time=True)
    return t.image, t.seconds, t.compile_seconds


def _warm_seconds(scene, integ, spp, repeats=3, moving_camera=False):
    """Best of `repeats` warm renders: the least disturbed by other work on the machine.

    With `moving_camera`, gaussian_cone's AO light cache is dropped before each render, as a camera move
    would: it follows the eye, while the shadow cache (light and medium only) is kept."""
    times = []
    for _ in range(repeats):
        if moving_camera and hasattr(integ, "forget"):
            integ.forget("ao_cache")
        times.append(_timed_render(scene, integ, spp)[1])
    return min(times)


def _fresh_kernels():
    """Forget compiled kernels, so that a 'first render' compiles as a new configuration would."""
    import drjit as dr

    dr.flush_kernel_cache()
    if hasattr(dr, "flush_malloc_cache"):
        dr.flush_malloc_cache()


def equal_error_time(volpath_points, target_err):
    """Time volpath needs for `target_err`, from a fit err = k / sqrt(t) to (t, err) points (err > 0)."""
    pts = [(t, e) for t, e in volpath_points if e > 0 and t > 0]
    if not pts or target_err <= 0:
        return math.inf
    k = float(np.exp(np.mean([math.log(e) + 0.5 * math.log(t) for t, e in pts])))
    return (k / target_err) ** 2


def bench_config(name, res=128, spp=8, ref_spp=1024, downsample=1, variants=VARIANTS, progress=True):
    import mitsuba as mi

    from ..config import load_config
    from .harness import reference_for
    from ..scene import integrator_dict, load_scene
    from .metrics import all_metrics, noise_corrected_rmse

    cfg = load_config(name)
    if downsample > 1:
        cfg = cfg.replace(volume={"downsample": downsample})
    ref = reference_for(cfg, resolution=(res, res), max_spp=ref_spp, progress=progress)
    scene = load_scene(cfg, spp=spp, resolution=(res, res), integrator=None)
    from ..scene import medium_grids
    sigma_t, albedo, _ = medium_grids(cfg)
    grid_bytes = sigma_t.nbytes + albedo.nbytes
    image_bytes = res * res * 3 * 4
    out = {"config": name, "model": cfg.lighting["model"], "res": res, "spp": spp,
           "ref_spp": ref.meta["spp"], "ref_rel_noise": ref.meta["rel_noise"], "grid_bytes": grid_bytes,
           "image_bytes": image_bytes, "variants": [], "volpath": []}
    mean_ref = float(ref.mean.mean())

    def err(img):
        return all_metrics(img, ref.mean, ref.stderr)["rel_rmse_corrected"]

    # the floor: emission-absorption only
    # a plain ray caster: the paper's fixed steps, composited, no lighting (the cheapest march there is)
    ea = mi.load_dict(integrator_dict(cfg, "gaussian_cone", preset="paper", emission_absorption=True))
    _timed_render(scene, ea, spp)
    ea_s = _warm_seconds(scene, ea, spp)
    out["ea_warm_s"] = ea_s
    for label, params in variants:
        _fresh_kernels()
        integ = mi.load_dict(integrator_dict(cfg, "gaussian_cone", **params))
        img, first, compile_s = _timed_render(scene, integ, spp)
        warm = _warm_seconds(scene, integ, spp, moving_camera=bool(params.get("light_cache")))
        mem = integ.precompute_bytes()
        row = {"label": label, "params": params, "first_s": first, "compile_s": compile_s, "warm_s": warm,
               "rel_rmse": err(img), "precompute_bytes": mem, "cost_over_ea": warm / max(ea_s, 1e-9)}
        out["variants"].append(row)
        if progress:
            print(f"  {name} {label}: rel RMSE {row['rel_rmse']:.3f}, first {first:.2f} s (compile "
                  f"{compile_s:.2f} s), warm {warm:.3f} s = {row['cost_over_ea']:.1f} x EA", flush=True)
    vp = mi.load_dict({"type": "volpath", "max_depth": 2, "hide_emitters": bool(cfg.lighting["hide_emitters"])})
    # volpath with the independent sampler, as its references: Mitsuba 3.9's volpath returns a few NaN
    # pixels with the stratified samplers (multijitter, stratified) on these scenes
    scene = load_scene(cfg, spp=spp, resolution=(res, res), integrator=None, sampler="independent")
    _timed_render(scene, vp, 1, seed=10 ** 6)
    for s in VOLPATH_SPP:
        img, secs, _ = _timed_render(scene, vp, s, seed=10 ** 6 + s)
        secs = min(secs, _timed_render(scene, vp, s, seed=10 ** 6 + s)[1])
        e = noise_corrected_rmse(img, ref.mean, ref.stderr) / mean_ref
        out["volpath"].append({"spp": s, "seconds": secs, "rel_rmse": e})
    pts = [(r["seconds"], r["rel_rmse"]) for r in out["volpath"]]
    for row in out["variants"]:
        t_eq = equal_error_time(pts, row["rel_rmse"])
        row["volpath_equal_error_s"] = t_eq
        row["equal_error_speedup"] = t_eq / max(row["warm_s"], 1e-9)
    out["peak_rss_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return out


def run(configs, res=128, spp=8, ref_spp=1024, downsample=1, out=RESULTS, resume=True, progress=True):
    from ..images import atomic_write

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    js = out / "bench.json"
    settings = {"res": res, "spp": spp, "ref_spp": ref_spp, "downsample": downsample,
                "variants": [v[0] for v in VARIANTS], "volpath_spp": list(VOLPATH_SPP)}
    rows = []
    if resume and js.is_file():
        old = json.loads(js.read_text())
        if old.get("settings") == settings:
            rows = [r for r in old["rows"] if r["config"] in configs]
    done = {r["config"] for r in rows}
    for name in configs:
        if name in done:
            continue
        if progress:
            print(f"bench {name} ({res}x{res}, {spp} spp):", flush=True)
        rows.append(bench_config(name, res, spp, ref_spp, downsample, progress=progress))
        with atomic_write(js) as tmp:
            Path(tmp).write_text(json.dumps({"settings": settings, "rows": rows}, indent=2))
    with atomic_write(js) as tmp:
        Path(tmp).write_text(json.dumps({"settings": settings, "rows": rows}, indent=2))
    md = format_summary(rows, settings)
    with atomic_write(out / "bench.md") as tmp:
        Path(tmp).write_text(md)
    plot(rows, out / "bench.png")
    return rows, md


def _by_label(row, label):
    return next(v for v in row["variants"] if v["label"] == label)


def format_summary(rows, settings) -> str:
    s = settings
    lines = [f"Settings: {s['res']}x{s['res']}, gaussian_cone {s['spp']} spp, volumes downsampled "
             f"{s['downsample']}x, volpath reference {s['ref_spp']} spp; one run, this machine.", "",
             "| config | model | variant | rel. RMSE | warm (s) | x EA | first (s) | compile (s) | volpath equal-error (s) "
             "| speedup | precompute MB |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        for v in r["variants"]:
            lines.append(f"| {r['config']} | {r['model']} | {v['label']} | {v['rel_rmse']:.3f} | {v['warm_s']:.3f} | "
                         f"{v['cost_over_ea']:.1f} | {v['first_s']:.2f} | {v['compile_s']:.2f} | "
                         f"{v['volpath_equal_error_s']:.2f} | {v['equal_error_speedup']:.1f} | "
                         f"{v['precompute_bytes'] / 2**20:.1f} |")
    lines += ["", "| config | volpath spp | seconds | rel. RMSE |", "|---|---|---|---|"]
    for r in rows:
        for p in r["volpath"]:
            lines.append(f"| {r['config']} | {p['spp']} | {p['seconds']:.2f} | {p['rel_rmse']:.3f} |")
    lines += ["", "| config | grids MB | image MB | peak RSS MB | EA warm (s) |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['config']} | {r['grid_bytes'] / 2**20:.1f} | {r['image_bytes'] / 2**20:.2f} | "
                     f"{r['peak_rss_bytes'] / 2**20:.0f} | {r['ea_warm_s']:.3f} |")
    return "\n".join(lines) + "\n"


def plot(rows, path):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ..images import atomic_write

    n = max(1, len(rows))
    fig = Figure(figsize=(4.2 * n, 3.6))
    FigureCanvasAgg(fig)
    for i, r in enumerate(rows):
        ax = fig.add_subplot(1, n, i + 1)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.plot([p["seconds"] for p in r["volpath"]], [max(p["rel_rmse"], 1e-4) for p in r["volpath"]], "o-",
                color="k", label="volpath")
        for v in r["variants"]:
            ax.plot(v["warm_s"], max(v["rel_rmse"], 1e-4), "s", label=v["label"])
        ax.axvline(r["ea_warm_s"], color="grey", ls=":", label="EA floor")
        ax.set_title(f"{r['config']} ({r['model']})")
        ax.set_xlabel("time (s, warm)")
        ax.set_ylabel("relative RMSE")
        if i == 0:
            ax.legend(fontsize=6)
    fig.tight_layout()
    with atomic_write(path) as tmp:
        fig.savefig(tmp, dpi=110)


def add_parser(sub):
    from ..options import add_resolution, positive_int

    s = sub.add_parser("bench", help="time against error: gaussian_cone knobs vs volpath at growing spp")
    s.add_argument("configs", nargs="*", help="config names (default: all)")
    add_resolution(s, default=128, square=True)
    s.add_argument("--spp", type=positive_int, default=8)
    s.add_argument("--ref-spp", type=positive_int, default=1024)
    s.add_argument("--downsample", type=positive_int, default=1)
    s.add_argument("--out", default=str(RESULTS))
    s.add_argument("--fresh", action="store_true")
    s.set_defaults(func=_cmd)


def _cmd(args) -> int:
    from .. import set_variant
    from ..config import list_configs

    set_variant(args.variant)
    _, md = run(args.configs or list_configs(), res=args.res, spp=args.spp, ref_spp=args.ref_spp,
                downsample=args.downsample, out=args.out, resume=not args.fresh)
    print(md)
    return 0
