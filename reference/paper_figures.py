"""``volcone figures``: the paper's comparisons, regenerated against the volpath ground truth.

- AO on VisMale, opaque (theta_o 20, split 3) and semi-transparent (theta_o 25, split 7):
  slice-based (slice_dos) / Monte Carlo cones (cone_mc) / ours (gaussian_cone, paper and sampled (default) presets);
- shadows on Engine (theta_s 2): SAT / voxel cone tracing / Monte Carlo / ours;
- AO plus shadows on Bonsai, Backpack and Foot: Monte Carlo / ours.

Each panel has error maps against the volpath reference (max_depth=2). Tables (markdown, in
``docs/figures/``): per method its first and warm times and its errors; and an equal-time table, every method at
gaussian_cone's time budget (volpath and cone_mc get the spp / rays that fit it; the deterministic methods run
once, their time is reported). Finished renders are kept in ``docs/figures/figures.json`` and
``.cache/figures/*.exr``: a stopped run resumes.
"""
from __future__ import annotations

import json
from pathlib import Path

from ..paths import REPO_ROOT, cache_dir

OUT = REPO_ROOT / "docs" / "figures"

FIGURES = {
    "ao_vismale": (["vis_male", "vis_male_t"],
                   [("slice_dos", "slice_dos", {}), ("cone_mc", "cone_mc", {"rays": 16}),
                    ("ours (paper)", "gaussian_cone", {"preset": "paper"}),
                    ("ours", "gaussian_cone", {"preset": "sampled"})]),
    "shadows_engine": (["engine"],
                       [("sat", "sat", {}), ("voxel_cone", "voxel_cone", {}), ("cone_mc", "cone_mc", {"rays": 16}),
                        ("ours (paper)", "gaussian_cone", {"preset": "paper"}),
                        ("ours", "gaussian_cone", {"preset": "sampled"})]),
    "ao_shadows": (["bonsai", "backpack", "foot"],  # cone_mc with 4 rays: its sky term is costly
                   [("cone_mc", "cone_mc", {"rays": 4}), ("ours (paper)", "gaussian_cone", {"preset": "paper"}),
                    ("ours", "gaussian_cone", {"preset": "sampled"})]),
}


def _render(scene, integ, spp, seed=0):
    from ..render import render_timed

    t = render_timed(scene, integ, spp, seed)
    return t.image, t.seconds


def _method_row(cfg, scene, label, plugin, params, spp, ref, img_cache: Path):
    import mitsuba as mi

    from ..images import read_exr, write_exr
    from ..scene import integrator_dict
    from .metrics import all_metrics

    integ = mi.load_dict(integrator_dict(cfg, plugin, **params))
    img, first = _render(scene, integ, spp)
    _, warm = _render(scene, integ, spp)
    write_exr(img_cache, img)
    m = all_metrics(img, ref.mean, ref.stderr)
    return {"method": label, "plugin": plugin, "params": params, "spp": spp, "first_s": first, "warm_s": warm,
            "rel_rmse": m["rel_rmse_corrected"], "flip": m["flip"], "ciede2000": m["ciede2000"],
            "image": str(img_cache)}, read_exr(img_cache)


def _equal_time(cfg, scene, budget_s, ref, plugin, params, unit_spp=4):
    """Render an MC method with the spp that fits `budget_s` (from a timed run at unit_spp)."""
    import mitsuba as mi

    from ..scene import integrator_dict
    from .metrics import all_metrics

    integ = mi.load_dict(integrator_dict(cfg, plugin, **params))
    _render(scene, integ, unit_spp)
    _, t = _render(scene, integ, unit_spp)
    spp = max(1, int(round(budget_s / max(t / unit_spp, 1e-9))))
    img, secs = _render(scene, integ, spp, seed=7)
    m = all_metrics(img, ref.mean, ref.stderr)
    return {"spp": spp, "seconds": secs, "rel_rmse": m["rel_rmse_corrected"]}


def run(figures=None, res=96, spp=8, ref_spp=512, downsample=2, out=OUT, progress=True):
    from ..config import load_config
    from ..images import atomic_write, read_exr
    from .harness import reference_for
    from ..scene import load_scene
    from .figures import side_by_side

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    imgs = cache_dir() / "figures"
    imgs.mkdir(parents=True, exist_ok=True)
    # the methods are part of the settings: a changed method definition starts the state afresh
    settings = {"res": res, "spp": spp, "ref_spp": ref_spp, "downsample": downsample,
                "methods": {f: [list(m) for m in methods] for f, (_, methods) in FIGURES.items()}}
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
            if downsample > 1:
                cfg = cfg.replace(volume={"downsample": downsample})
            ref = reference_for(cfg, resolution=(res, res), max_spp=ref_spp, progress=progress)
            scene = None
            images, labels = [], []
            for label, plugin, params in methods:
                key = f"{fig}/{name}/{label}"
                cached = state["rows"].get(key)
                if cached is not None and Path(cached["image"]).is_file():
                    images.append(read_exr(cached["image"]))
                else:
                    scene = scene or load_scene(cfg, spp=spp, resolution=(res, res), integrator=None)
                    safe = key.replace("/", "_").replace(" ", "_").replace("(", "").replace(")", "")
                    row, img = _method_row(cfg, scene, label, plugin, params, spp, ref, imgs / f"{safe}.exr")
                    state["rows"][key] = row
                    images.append(img)
                    save()
                    write_tables(state, out)  # the tables so far: a stopped run still leaves them
                    if progress:
                        print(f"{key}: rel RMSE {row['rel_rmse']:.3f}, warm {row['warm_s']:.2f} s", flush=True)
                labels.append(label)
            side_by_side(images + [ref.mean], labels + [f"volpath {ref.meta['spp']} spp"],
                         out / f"{fig}_{name}.png", reference=ref.mean, ref_stderr=ref.stderr)
            ekey = f"{fig}/{name}"
            if ekey not in state["equal_time"]:
                scene = scene or load_scene(cfg, spp=spp, resolution=(res, res), integrator=None)
                budget = state["rows"][f"{fig}/{name}/ours"]["warm_s"]
                # volpath with the independent sampler, as its references (with multijitter or stratified,
                # Mitsuba 3.9's volpath returns a few NaN pixels on these scenes)
                vp_scene = load_scene(cfg, spp=spp, resolution=(res, res), integrator=None, sampler="independent")
                eq = {"budget_s": budget,
                      "volpath": _equal_time(cfg, vp_scene, budget, ref, "volpath", {})}
                if any(p == "cone_mc" for _, p, _ in methods):
                    eq["cone_mc"] = _equal_time(cfg, scene, budget, ref, "cone_mc", {"rays": 4})
                state["equal_time"][ekey] = eq
                save()
    write_tables(state, out)
    return state


def write_tables(state, out=OUT):
    from ..images import atomic_write

    with atomic_write(Path(out) / "README.md") as tmp:
        Path(tmp).write_text(format_tables(state))


def format_tables(state) -> str:
    s = state["settings"]
    lines = ["# The paper's comparisons, regenerated", "",
             f"`volcone figures` at {s['res']}x{s['res']} pixels, {s['spp']} spp per method, volumes downsampled "
             f"{s['downsample']}x, against volpath (max_depth=2, {s['ref_spp']} spp). Errors: relative RMSE "
             "corrected for the reference's own noise. Times from one run on this machine (2 cores, LLVM): "
             "compare ratios, not absolute values.", ""]
    for fig, (configs, methods) in FIGURES.items():
        rows = [(k, r) for k, r in state["rows"].items() if k.startswith(fig + "/")]
        if not rows:
            continue
        lines += [f"## {fig}", ""]
        for name in configs:
            if any(k.startswith(f"{fig}/{name}/") for k, _ in rows):
                lines.append(f"![{fig} {name}]({fig}_{name}.png)")
        lines += ["", "| data set | method | first (s) | warm (s) | rel. RMSE | FLIP | CIEDE2000 |",
                  "|---|---|---|---|---|---|---|"]
        for k, r in rows:
            name = k.split("/")[1]
            lines.append(f"| {name} | {r['method']} | {r['first_s']:.2f} | {r['warm_s']:.2f} | {r['rel_rmse']:.3f} | "
                         f"{r['flip']:.3f} | {r['ciede2000']:.2f} |")
        lines.append("")
    lines += ["## Equal time", "",
              "Every method at gaussian_cone's (default preset, sampled) warm time: volpath and cone_mc get the spp that fit the "
              "budget; the deterministic methods (sat, voxel_cone, slice_dos, ours) are as in the tables above.", "",
              "| data set | budget (s) | volpath spp | volpath rel. RMSE | cone_mc spp | cone_mc rel. RMSE | ours rel. RMSE |",
              "|---|---|---|---|---|---|---|"]
    for k, e in state["equal_time"].items():
        ours = state["rows"].get(f"{k}/ours", {}).get("rel_rmse", float("nan"))
        cm = e.get("cone_mc")
        cm_cells = f"{cm['spp']} | {cm['rel_rmse']:.3f}" if cm else "- | -"
        lines.append(f"| {k.split('/')[1]} | {e['budget_s']:.2f} | {e['volpath']['spp']} | "
                     f"{e['volpath']['rel_rmse']:.3f} | {cm_cells} | {ours:.3f} |")
    return "\n".join(lines) + "\n"


def add_parser(sub):
    from ..options import add_resolution, positive_int

    s = sub.add_parser("figures", help="regenerate the paper's comparisons and tables into docs/figures/")
    s.add_argument("figures", nargs="*", help=f"which (default all): {', '.join(FIGURES)}")
    add_resolution(s, default=96, square=True)
    s.add_argument("--spp", type=positive_int, default=8)
    s.add_argument("--ref-spp", type=positive_int, default=512)
    s.add_argument("--downsample", type=positive_int, default=2)
    s.add_argument("--out", default=str(OUT))
    s.set_defaults(func=_cmd)


def _cmd(args) -> int:
    from .. import set_variant

    bad = [f for f in args.figures if f not in FIGURES]
    if bad:
        raise ValueError(f"volcone figures: unknown figure(s) {bad}; accepted: {list(FIGURES)}")
    set_variant(args.variant)
    state = run(args.figures or None, res=args.res, spp=args.spp, ref_spp=args.ref_spp,
                downsample=args.downsample, out=args.out)
    print(format_tables(state))
    return 0
