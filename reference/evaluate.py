"""``volcone evaluate``: every config with gaussian_cone and with volpath, in one table.

For each config: the cached volpath reference (max_depth=2), gaussian_cone's first render (set-up,
precomputation and compilation included) and a warm one, and the errors (relative RMSE, its noise-corrected
value, FLIP, mean CIEDE2000). Writes ``reference/results/evaluate.md`` and ``evaluate.json`` with images and
error maps (``<config>_compare.png``). Finished configs are kept in the JSON, so a stopped run resumes.
"""
from __future__ import annotations

from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def evaluate(configs, res=256, spp=16, ref_spp=65536, ref_noise=0.02, downsample=1, params=None, out=RESULTS,
             progress=True, resume=True) -> list[dict]:
    """``ref_noise``: the references' relative noise on the object (the committed 256x256 references have
    0.02; one that is missing is rendered, with the faster estimator the config allows)."""
    from ..config import load_config
    from ..images import atomic_write, write_png
    from ..render import render_config
    from .harness import reference_on_object
    from .results_file import ConfigRows
    from .figures import side_by_side
    from .metrics import all_metrics, relative_noise_corrected_rmse_on

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    settings = {"res": res, "spp": spp, "ref_spp": ref_spp, "ref_noise": ref_noise, "downsample": downsample,
                "params": params or {}}
    results = ConfigRows(out / "evaluate.json", settings, configs, resume)
    for name in configs:
        if name in results.done:
            continue
        cfg = load_config(name)
        if downsample > 1:
            cfg = cfg.replace(volume={"downsample": downsample})
        ref, mask, ref_noise_on = reference_on_object(cfg, (res, res), ref_noise, progress, max_spp=ref_spp)
        img, first, warm = render_config(cfg, "gaussian_cone", spp=spp, resolution=(res, res), params=params)
        m = all_metrics(img, ref.mean, ref.stderr)
        m["rel_rmse_object"] = relative_noise_corrected_rmse_on(img, ref.mean, ref.stderr, mask)
        side_by_side([img, ref.mean], ["gaussian_cone", f"volpath {ref.meta['spp']} spp"],
                     out / f"{cfg.name}_compare.png", reference=ref.mean, ref_stderr=ref.stderr)
        write_png(out / f"{cfg.name}_gaussian_cone.png", img)
        row = {"config": name, "model": cfg.lighting["model"], "gc_first_s": first, "gc_warm_s": warm,
               "volpath_s": ref.meta["time_s"], "volpath_spp": ref.meta["spp"],
               "ref_rel_noise": m["ref_rel_noise"], "rel_rmse": m["rel_rmse"],
               "rel_rmse_corrected": m["rel_rmse_corrected"], "rel_rmse_object": m["rel_rmse_object"],
               "ref_rel_noise_fg": ref_noise_on, "flip": m["flip"], "ciede2000": m["ciede2000"]}
        results.add(row)
        if progress:
            print(f"{name}: rel RMSE {row['rel_rmse_corrected']:.3f} (corrected), gaussian_cone warm "
                  f"{warm:.2f} s, volpath {row['volpath_s']:.1f} s", flush=True)
    rows = results.write()
    with atomic_write(out / "evaluate.md") as tmp:
        Path(tmp).write_text(format_table(rows, settings))
    return rows


def format_table(rows, settings) -> str:
    s = settings
    head = (f"Settings: {s['res']}x{s['res']} pixels, gaussian_cone {s['spp']} spp (params {s['params'] or 'default'}),"
            f" references (max_depth=2) to {s.get('ref_noise')} relative noise on the object (at most {s['ref_spp']} spp),"
            f" volumes downsampled {s['downsample']}x.\n\n"
            "| config | model | gaussian_cone first (s) | warm (s) | reference (s) | rel. RMSE | corrected | on the object "
            "| FLIP | CIEDE2000 | ref. noise | on the object |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    lines = [f"| {r['config']} | {r['model']} | {r['gc_first_s']:.2f} | {r['gc_warm_s']:.2f} | "
             f"{r['volpath_s']:.1f} | {r['rel_rmse']:.3f} | {r['rel_rmse_corrected']:.3f} | "
             f"{_fmt(r.get('rel_rmse_object'))} | {r['flip']:.3f} | {r['ciede2000']:.2f} | {r['ref_rel_noise']:.3f} | "
             f"{_fmt(r.get('ref_rel_noise_fg'))} |" for r in rows]
    return head + "\n".join(lines) + "\n"


def _fmt(v):
    return "-" if v is None else f"{v:.3f}"


def add_parser(sub):
    from ..options import add_defines, add_resolution, add_results_options, positive_int

    s = sub.add_parser("evaluate", help="every config with gaussian_cone and volpath: times and errors table")
    s.add_argument("configs", nargs="*", help="config names (default: all in configs/)")
    add_resolution(s, default=256, square=True)
    s.add_argument("--spp", type=positive_int, default=16)
    s.add_argument("--ref-spp", type=positive_int, default=65536, help="at most this many reference spp")
    s.add_argument("--downsample", type=positive_int, default=1)
    add_defines(s)
    add_results_options(s, RESULTS, 0.02, ": the committed references")
    s.set_defaults(func=_cmd)


def _cmd(args) -> int:
    from .. import set_variant
    from ..options import check_ref_noise, parse_defines as _defines
    from ..config import list_configs

    set_variant(args.variant)
    check_ref_noise(args.ref_noise)
    rows = evaluate(args.configs or list_configs(), res=args.res, spp=args.spp, ref_spp=args.ref_spp,
                    ref_noise=args.ref_noise, downsample=args.downsample, params=_defines(args.define), out=args.out,
                    resume=not args.fresh)
    print(format_table(rows, {"res": args.res, "spp": args.spp, "ref_spp": args.ref_spp, "ref_noise": args.ref_noise,
                              "downsample": args.downsample, "params": _defines(args.define)}))
    return 0
