"""``volcone figures``: the paper's comparisons, regenerated against the committed volpath ground truth.

- AO on VisMale, opaque (theta_o 20, split 3) and semi-transparent (theta_o 25, split 7):
  slice-based (slice_dos) / Monte Carlo cones (cone_mc) / ours (gaussian_cone, paper and sampled (default) presets);
- shadows on Engine (theta_s 2): SAT / voxel cone tracing / Monte Carlo / ours;
- AO plus shadows on Bonsai, Backpack and Foot: Monte Carlo / ours.

Every figure is at 256x256 by default, shown at native resolution with signed-difference maps against the
committed reference of its config (``reference/references/``: volpath_grid or volpath, max_depth=2, 2 %
relative noise on the object; at 128 or 64 pixels it is box-downsampled, less noisy). A missing committed
reference is an error, never a render: make it with ``volcone reference CONFIG --res 256 256 --noise 0.02
--commit``. Each method has its own spp (:data:`FIGURES`), chosen so that the whole run takes about 15-20
minutes on 2 cores; a method whose first render takes over :data:`WARM_LIMIT_S` is not rendered again for
a warm time (its kernel compilation time is reported instead).

Tables (markdown, in ``docs/figures/README.md``): per method its spp, first and warm times and errors; and an
equal-time table, every Monte Carlo method at gaussian_cone's warm time (volpath and cone_mc get the spp
that fit it, or are marked over budget when one sample per pixel takes longer). Finished renders are kept
in ``docs/figures/figures.json`` and ``.cache/figures/<W>x<H>/*.exr``: a stopped run resumes; a run at
another resolution, with other methods or against another reference starts those rows afresh.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from ..paths import REPO_ROOT, cache_dir

OUT = REPO_ROOT / "docs" / "figures"
RES = 256
REF_NOISE = 0.02     # the committed references' relative noise on the object
WARM_LIMIT_S = 60.0  # a first render longer than this (cone_mc's: its samples, not its set-up) is not repeated
EQUAL_TIME_SEED = 7

# (label, plugin, params, spp). cone_mc at 1 spp with few rays: at 256x256 its cost per sample is 0.1-2 ms
# per pixel (a ray march per ray per primary step), so the paper's 16 rays would take an hour here.
FIGURES = {
    "ao_vismale": (["vis_male", "vis_male_t"],
                   [("slice_dos", "slice_dos", {}, 4), ("cone_mc", "cone_mc", {"rays": 4}, 1),
                    ("ours (paper)", "gaussian_cone", {"preset": "paper"}, 4),
                    ("ours", "gaussian_cone", {"preset": "sampled"}, 16)]),
    "shadows_engine": (["engine"],
                       [("sat", "sat", {}, 4), ("voxel_cone", "voxel_cone", {}, 4),
                        ("cone_mc", "cone_mc", {"rays": 4}, 1),
                        ("ours (paper)", "gaussian_cone", {"preset": "paper"}, 4),
                        ("ours", "gaussian_cone", {"preset": "sampled"}, 16)]),
    "ao_shadows": (["bonsai", "backpack", "foot"],  # cone_mc: 1 ray per cone and 2 sky bands (its sky is costly)
                   [("cone_mc", "cone_mc", {"rays": 1, "sphere_cones": 2}, 1),
                    ("ours (paper)", "gaussian_cone", {"preset": "paper"}, 4),
                    ("ours", "gaussian_cone", {"preset": "sampled"}, 16)]),
}


def committed_reference(cfg, res: int):
    """The committed reference of ``cfg`` at ``res`` x ``res`` (at that size, or box-downsampled from 2x or
    4x; :func:`volcone.reference.harness.reference_for`'s rule); ValueError naming the command that makes
    it when there is none. Never renders: a 256x256 reference takes minutes to hours."""
    from .groundtruth import MIN_BATCHES, committed_downsampled, committed_root
    from .harness import default_estimator, scaled_keys

    keys = scaled_keys(cfg, (res, res), (1, 2, 4), default_estimator(cfg))
    ref = committed_downsampled(committed_root(), keys, 1 << 62, REF_NOISE, MIN_BATCHES, "object")
    if ref is None:
        raise ValueError(f"volcone figures: no committed reference of config {cfg.name!r} at {res}x{res} (or 2x, "
                         f"4x) with {REF_NOISE} relative noise on the object (keys {sorted(keys.values())}); make it "
                         f"with `volcone reference {cfg.name} --res {res} {res} --noise {REF_NOISE} --commit`")
    return ref


def _timed(scene, integ, spp, seed=0, compile_time=False):
    from ..render import render_timed

    return render_timed(scene, integ, spp, seed, compile_time=compile_time)


def _method_row(cfg, scene, label, plugin, params, spp, ref, img_cache: Path):
    import mitsuba as mi

    from ..images import read_exr, write_exr
    from ..scene import integrator_dict
    from .metrics import all_metrics

    integ = mi.load_dict(integrator_dict(cfg, plugin, **params))
    first = _timed(scene, integ, spp, compile_time=True)
    warm = _timed(scene, integ, spp).seconds if first.seconds <= WARM_LIMIT_S else None
    write_exr(img_cache, first.image)
    m = all_metrics(first.image, ref.mean, ref.stderr)
    return {"method": label, "plugin": plugin, "params": params, "spp": spp, "first_s": first.seconds,
            "compile_s": first.compile_seconds, "warm_s": warm, "rel_rmse": m["rel_rmse_corrected"],
            "flip": m["flip"], "ciede2000": m["ciede2000"], "ref_key": ref.key, "image": img_cache.name}, \
        read_exr(img_cache)


def _render_s(row) -> float:
    """A row's render time without compilation: its warm time, else its first minus its compilation."""
    return row["warm_s"] if row["warm_s"] is not None else row["first_s"] - (row["compile_s"] or 0.0)


def _equal_time_volpath(cfg, scene, budget_s, ref):
    """volpath with the spp that fit ``budget_s``, from a 1 spp render's time less its compilation; that
    render is the result when even 1 spp exceeds the budget (``over_budget``)."""
    import mitsuba as mi

    from ..scene import integrator_dict
    from .metrics import all_metrics

    from ..render import render_for_time

    t, spp = render_for_time(scene, mi.load_dict(integrator_dict(cfg, "volpath")), budget_s, seed=EQUAL_TIME_SEED)
    m = all_metrics(t.image, ref.mean, ref.stderr)
    return {"spp": spp, "seconds": t.seconds, "over_budget": t.seconds > budget_s, "rel_rmse": m["rel_rmse_corrected"]}


def _equal_time_cone_mc(cfg, scene, budget_s, ref, row):
    """cone_mc (the figure's rays) with the spp that fit ``budget_s``, from the figure's render time per spp;
    not rendered (``over_budget``, its seconds per spp given) when one spp takes longer."""
    import mitsuba as mi

    from ..scene import integrator_dict
    from .metrics import all_metrics

    per_spp = _render_s(row) / row["spp"]
    spp = int(budget_s // per_spp)
    if spp < 1:
        return {"spp": 0, "seconds": per_spp, "over_budget": True, "rel_rmse": None}
    integ = mi.load_dict(integrator_dict(cfg, "cone_mc", **row["params"]))
    t = _timed(scene, integ, spp, seed=EQUAL_TIME_SEED)
    m = all_metrics(t.image, ref.mean, ref.stderr)
    return {"spp": spp, "seconds": t.seconds, "over_budget": t.seconds > budget_s, "rel_rmse": m["rel_rmse_corrected"]}


def _settings(res, spp):
    # the methods are part of the settings: a changed method definition starts the state afresh
    return {"res": res, "spp": spp, "ref_noise": REF_NOISE, "warm_limit_s": WARM_LIMIT_S,
            "methods": {f: [list(m) for m in methods] for f, (_, methods) in FIGURES.items()}}


def run(figures=None, res=RES, spp=None, out=OUT, progress=True):
    """Render the ``figures`` (default all) at ``res`` x ``res``, each method at its own spp (``spp``: all at
    this one instead); write their PNGs, ``figures.json`` and ``README.md`` into ``out``. Returns the state."""
    from ..config import load_config
    from ..images import atomic_write, read_exr
    from ..scene import load_scene
    from .figures import side_by_side

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    imgs = cache_dir() / "figures" / f"{res}x{res}"
    imgs.mkdir(parents=True, exist_ok=True)
    settings = _settings(res, spp)
    js = out / "figures.json"
    state = {"settings": settings, "rows": {}, "equal_time": {}}
    if js.is_file():
        old = json.loads(js.read_text())
        if old.get("settings") == settings:
            state = old

    def save():
        with atomic_write(js) as tmp:
            Path(tmp).write_text(json.dumps(state, indent=2))

    for fig in figures or list(FIGURES):
        configs, methods = FIGURES[fig]
        for name in configs:
            cfg = load_config(name)
            ref = committed_reference(cfg, res)
            scene = None
            images, labels, times = [], [], []
            for label, plugin, params, own_spp in methods:
                n_spp = spp or own_spp
                key = f"{fig}/{name}/{label}"
                cached = state["rows"].get(key)
                if cached is not None and cached.get("ref_key") == ref.key and (imgs / cached["image"]).is_file():
                    images.append(read_exr(imgs / cached["image"]))  # the file name, in this resolution's folder
                else:
                    scene = scene or load_scene(cfg, spp=1, resolution=(res, res), integrator=None)
                    safe = key.replace("/", "_").replace(" ", "_").replace("(", "").replace(")", "")
                    cached, img = _method_row(cfg, scene, label, plugin, params, n_spp, ref, imgs / f"{safe}.exr")
                    state["rows"][key] = cached
                    state["equal_time"].pop(f"{fig}/{name}", None)  # its budget may have changed
                    images.append(img)
                    save()
                    write_tables(state, out)  # the tables so far: a stopped run still leaves them
                    if progress:
                        print(f"{key}: rel RMSE {cached['rel_rmse']:.3f}, first {cached['first_s']:.2f} s, "
                              f"render {_render_s(cached):.2f} s", flush=True)
                labels.append(f"{label}, {n_spp} spp")
                times.append(_render_s(cached))
            side_by_side(images + [ref.mean], labels + [f"reference ({ref.meta['spp']} spp)"],
                         out / f"{fig}_{name}.png", reference=ref.mean, ref_stderr=ref.stderr,
                         times=times + [ref.meta.get("time_s")])
            ekey = f"{fig}/{name}"
            if state["equal_time"].get(ekey, {}).get("ref_key") != ref.key:
                scene = scene or load_scene(cfg, spp=1, resolution=(res, res), integrator=None)
                budget = _render_s(state["rows"][f"{fig}/{name}/ours"])
                # volpath with the independent sampler, as its references (with multijitter or stratified,
                # Mitsuba 3.9's volpath returns a few NaN pixels on these scenes)
                vp_scene = load_scene(cfg, spp=1, resolution=(res, res), integrator=None, sampler="independent")
                eq = {"budget_s": budget, "ref_key": ref.key,
                      "volpath": _equal_time_volpath(cfg, vp_scene, budget, ref)}
                cm = state["rows"].get(f"{fig}/{name}/cone_mc")
                if cm is not None:
                    eq["cone_mc"] = _equal_time_cone_mc(cfg, scene, budget, ref, cm)
                state["equal_time"][ekey] = eq
                save()
                if progress:
                    print(f"{ekey}: equal time {budget:.2f} s: volpath {eq['volpath']['spp']} spp", flush=True)
    write_tables(state, out)
    return state


def write_tables(state, out=OUT):
    from ..images import atomic_write

    with atomic_write(Path(out) / "README.md") as tmp:
        Path(tmp).write_text(format_tables(state))


def _s(x) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.2f}"


def format_tables(state) -> str:
    s = state["settings"]
    lines = ["# The paper's comparisons, regenerated", "",
             f"`volcone figures` at {s['res']}x{s['res']} pixels against the committed references (max_depth=2, "
             f"{s['ref_noise']} relative noise on the object), each method at the spp in its table row. Figures: "
             "row 1 the renders at native resolution (one image pixel per PNG pixel), titled with the render "
             "time (warm, else first less compilation) and the relative RMSE corrected for the reference's own "
             "noise; row 2 the signed difference (image - reference) / mean(reference) on luminance, one symmetric "
             "scale per figure (stated on its colorbar: the geometric mean of the smallest and the largest of the "
             "methods' 99th percentiles of |difference| on the object, rounded up), and under the reference its own noise (stderr / mean) on that scale. "
             "Times from one run on a shared 2-core machine (LLVM; other jobs' load inflates them unevenly): compare "
             "ratios, not absolute values.", ""]
    for fig, (configs, methods) in FIGURES.items():
        rows = [(k, r) for k, r in state["rows"].items() if k.startswith(fig + "/")]
        if not rows:
            continue
        lines += [f"## {fig}", ""]
        for name in configs:
            if any(k.startswith(f"{fig}/{name}/") for k, _ in rows):
                lines.append(f"![{fig} {name}]({fig}_{name}.png)")
        lines += ["", "| data set | method | spp | first (s) | compile (s) | warm (s) | rel. RMSE | FLIP | CIEDE2000 |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for k, r in rows:
            name = k.split("/")[1]
            params = ", ".join(f"{a}={b}" for a, b in r["params"].items() if a != "preset")
            method = f"{r['method']} ({params})" if params else r["method"]
            lines.append(f"| {name} | {method} | {r['spp']} | {_s(r['first_s'])} | "
                         f"{_s(r.get('compile_s'))} | {_s(r['warm_s'])} | {r['rel_rmse']:.3f} | {r['flip']:.3f} | "
                         f"{r['ciede2000']:.2f} |")
        lines.append("")
        if any(r["warm_s"] is None for _, r in rows):
            lines += [f"warm -: not rendered again (first render over {s['warm_limit_s']:g} s).", ""]
    lines += ["## Equal time", "",
              "volpath and cone_mc (the figure's rays per cone) at gaussian_cone's (default preset, sampled) render "
              "time: the spp that fit the budget, from a 1 spp render's time (volpath) or the figure's render "
              "(cone_mc); 'over' where 1 spp alone takes longer (volpath's 1 spp image is then the one measured; "
              "cone_mc is not rendered, its seconds per spp given). The deterministic methods (sat, voxel_cone, "
              "slice_dos, ours (paper)) are as in the tables above.", "",
              "| data set | budget (s) | volpath spp | volpath (s) | volpath rel. RMSE | cone_mc spp | cone_mc (s) | "
              "cone_mc rel. RMSE | ours rel. RMSE |", "|---|---|---|---|---|---|---|---|---|"]
    def cells(e):
        over = " (over)" if e["over_budget"] else ""
        return f"{e['spp']}{over} | {_s(e['seconds'])} | {e['rel_rmse']:.3f}"

    for k, e in state["equal_time"].items():
        ours = state["rows"].get(f"{k}/ours", {}).get("rel_rmse", float("nan"))
        vp, cm = e["volpath"], e.get("cone_mc")
        if cm is None:
            cm_cells = "- | - | -"
        elif cm["spp"] == 0:
            cm_cells = f"over | {_s(cm['seconds'])} per spp | -"
        else:
            cm_cells = cells(cm)
        vp_cells = cells(vp)
        lines.append(f"| {k.split('/')[1]} | {e['budget_s']:.2f} | {vp_cells} | {cm_cells} | {ours:.3f} |")
    return "\n".join(lines) + "\n"


def add_parser(sub):
    from ..options import add_resolution, positive_int

    s = sub.add_parser("figures", help="regenerate the paper's comparisons and tables into docs/figures/")
    s.add_argument("figures", nargs="*", help=f"which (default all): {', '.join(FIGURES)}")
    add_resolution(s, default=RES, square=True, help=f"image side in pixels (default {RES}; the committed "
                   f"references are {RES}x{RES}, box-downsampled to {RES // 2} or {RES // 4})")
    s.add_argument("--spp", type=positive_int, default=None,
                   help="every method at this spp (default: each method's own, chosen for a 15-20 minute run)")
    s.add_argument("--out", default=str(OUT))
    s.set_defaults(func=_cmd)


def _cmd(args) -> int:
    from .. import set_variant

    bad = [f for f in args.figures if f not in FIGURES]
    if bad:
        raise ValueError(f"volcone figures: unknown figure(s) {bad}; accepted: {list(FIGURES)}")
    set_variant(args.variant)
    state = run(args.figures or None, res=args.res, spp=args.spp, out=args.out)
    print(format_tables(state))
    return 0
