"""The ``volcone`` command line: render, reference, compare, scene, orbit, doctor, main, evaluate, bench, figures,
sweep.

``volcone render`` stands in for Mitsuba's ``mitsuba`` program (which cannot load Python plugins) on scenes
that use volcone's plugins, with the same flags where they exist: ``-m/--mode/--variant`` (anywhere on the
line), ``-D name=value`` (the XML's ``$name`` parameters), ``-o``, ``-s/--sensor``, ``-t/--threads``,
``-a/--append``, ``-v``. Every option is checked when the line is parsed: a bad one is refused with one line
and exit status 2.

This module sits above :mod:`volcone`'s library and :mod:`volcone.reference`; nothing imports it but the
``volcone`` script and ``python3 -m volcone``.
"""
from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

from .options import (DefineError, add_defines, add_resolution, nonnegative_int, parse_defines, positive_float,
                      positive_int)


class CLIError(Exception):
    """A bad command line or input; printed as one line, exit status 2."""


# ---------------------------------------------------------------- helpers


def _set_variant(args) -> str:
    from .backend import set_variant

    return set_variant(getattr(args, "variant", None))


def _write_outputs(img, out: Path, meta: dict) -> None:
    """The EXR (with ``meta``) and its PNG preview, each written atomically."""
    from .images import write_exr, write_png

    out.parent.mkdir(parents=True, exist_ok=True)
    write_exr(out, img, metadata=meta)
    write_png(out.with_suffix(".png"), img)


def available_integrators() -> list[str]:
    """Integrator plugin names this Mitsuba build and volcone provide (for error messages)."""
    import mitsuba as mi

    from .scene import PLUGIN_TAGS

    names = {n for n, tag in PLUGIN_TAGS.items() if tag == "integrator"}
    pm = mi.PluginManager.instance()
    folder = Path(mi.__file__).parent / "plugins"
    for f in list(folder.glob("*.so")) + list(folder.glob("*.dll")) + list(folder.glob("*.dylib")):
        try:
            if str(pm.plugin_type(f.stem)).endswith("Integrator"):
                names.add(f.stem)
        except Exception:  # a plugin that does not load in this variant
            pass
    return sorted(names)


def _mitsuba(what: str, fn, *a, **kw):
    """Run a Mitsuba loader or render; turn its RuntimeError into a one-line CLIError naming what was loaded."""
    try:
        return fn(*a, **kw)
    except RuntimeError as e:
        from .render import error_lines, plugin_errors

        # the innermost Python error a plugin raised (Mitsuba embeds its traceback in the message), else
        # the first line that is not "see above"
        inner = [msg for _, msg in plugin_errors(e)]
        lines = [t for t in error_lines(e) if t and "see above" not in t]
        if inner:
            detail = inner[-1]
        elif lines and lines[0].endswith(":") and len(lines) > 1:  # "Found 1 unreferenced property ...:" + name
            detail = f"{lines[0]} {lines[1]}"
        else:
            detail = lines[0] if lines else str(e)
        m = re.search(r'Plugin "([^"]+)" not found', detail)
        if m and "integrator" in what:
            detail += f"; available integrators: {', '.join(available_integrators())}"
        raise CLIError(f"{what}: {detail}") from None


def _is_volume_target(target: str) -> bool:
    from .volumes import is_volume_path

    return is_volume_path(target)


def _load_config_target(target: str):
    from .config import config_for_volume, load_config

    return config_for_volume(target) if _is_volume_target(target) else load_config(target)


def _load_xml(args, defines: dict):
    """An XML scene with ``-D`` parameters and ``--res``: (scene, integrator, label, params given to the scene)."""
    import mitsuba as mi

    from .scene import load_xml_scene, xml_parameters

    path = Path(args.target)
    if not path.is_file():
        raise CLIError(f"scene file {args.target!r} does not exist")
    declared = xml_parameters(path)
    scene_params = {k: v for k, v in defines.items() if k in declared}
    rest = {k: v for k, v in defines.items() if k not in declared}
    if rest and not args.integrator:
        listed = ", ".join(f"{k}={v}" if v is not None else k for k, v in declared.items())
        raise CLIError(f"-D {', '.join(rest)}: not a parameter of {path} (its parameters: "
                       f"{listed or 'none: it declares no <default> and uses no $name'}); to pass integrator "
                       "parameters, name the integrator with -i")
    need = [k for k, v in declared.items() if v is None and k not in scene_params]
    if need:
        raise CLIError(f"{path} uses ${', $'.join(need)} without a <default>: give -D {need[0]}=VALUE")
    scene = _mitsuba(f"scene {path}", load_xml_scene, path, scene_params, args.res)
    integ = (_mitsuba(f"integrator {args.integrator!r}", mi.load_dict, {"type": args.integrator, **rest})
             if args.integrator else scene.integrator())
    return scene, integ, path.stem, scene_params


# ---------------------------------------------------------------- commands


def cmd_doctor(args) -> int:
    import platform

    from . import backend

    ok = True
    print(f"python      {platform.python_version()} ({sys.executable})")
    try:
        import drjit as dr
        import mitsuba as mi
        print(f"mitsuba     {mi.__version__}\ndrjit       {dr.__version__}")
    except ImportError as e:
        print(f"MISSING     {e.name}: run `bash setup.sh` (pip install -e '.[test]')")
        return 1
    libs = backend.find_libllvm()
    print("libLLVM     " + (", ".join(f"{m} ({p})" for m, p in libs) or "none found"))
    try:
        chosen = backend.ensure_llvm()
        print(f"DRJIT_LIBLLVM_PATH {chosen or '(left to Dr.Jit)'}")
        variant = backend.set_variant(args.variant)
        print(f"variant     {variant}")
        if variant.startswith("llvm"):
            print(f"LLVM        {'.'.join(str(x) for x in dr.detail.llvm_version())}")
        print(f"threads     {dr.thread_count()}")
        x = dr.arange(mi.Float, 16)
        val = float(dr.sum(dr.minimum(x, 3.0) * dr.sqrt(x)).numpy().ravel()[0])
        print(f"kernel      ok ({val:.3f})")
    except backend.BackendError as e:
        print(f"PROBLEM     {e}")
        ok = False
    try:
        from .paths import data_dir
        print(f"data        {data_dir()}")
    except FileNotFoundError as e:
        print(f"PROBLEM     {e}")
        ok = False
    print("status      " + ("ok" if ok else "NOT OK (see PROBLEM lines)"))
    return 0 if ok else 1


def _output_path(arg: str | None, default: str) -> Path:
    out = Path(arg or default)
    if out.suffix.lower() not in (".exr", ".png"):
        raise CLIError(f"-o {str(out)!r}: the output must end in .exr or .png (the EXR and a PNG preview are "
                       "written side by side)")
    return out.with_suffix(".exr")


def cmd_render(args) -> int:
    _set_variant(args)
    import drjit as dr
    import mitsuba as mi

    from .render import render_timed

    if args.threads:
        dr.set_thread_count(args.threads)
    if args.verbose:
        mi.set_log_level(mi.LogLevel.Debug if args.verbose > 1 else mi.LogLevel.Info)
    for folder in args.append or []:
        for p in folder.split(";"):
            if p:
                mi.Thread.thread().file_resolver().prepend(p)
    defines = parse_defines(args.define)
    if args.target.lower().endswith(".xml"):
        scene, integ, label, _ = _load_xml(args, defines)
        name = args.integrator or "scene"
    else:
        from .scene import integrator_dict, load_scene

        cfg = _load_config_target(args.target)
        name = args.integrator or "gaussian_cone"
        scene = _mitsuba(f"config {cfg.source}", load_scene, cfg, spp=args.spp or 4, resolution=args.res,
                         integrator=None)
        integ = _mitsuba(f"integrator {name!r}", mi.load_dict, integrator_dict(cfg, name, **defines))
        label = cfg.name
    n_sensors = len(scene.sensors())
    if not 0 <= args.sensor < n_sensors:
        raise CLIError(f"-s/--sensor {args.sensor}: the scene has {n_sensors} sensor(s) (index 0..{n_sensors - 1})")
    sensor = scene.sensors()[args.sensor]
    spp = args.spp or (4 if not args.target.lower().endswith(".xml") else sensor.sampler().sample_count())
    out = _output_path(args.output, f"out/{label}_{name}.exr")
    t = _mitsuba(f"rendering {label} with {name}", render_timed, scene, integ, spp, args.seed, args.sensor)
    img = t.image
    _write_outputs(img, out, {"target": args.target, "integrator": name, "params": defines, "spp": spp,
                              "seconds": t.seconds, "sensor": args.sensor})
    print(f"{label}: {name} {img.shape[1]}x{img.shape[0]} spp={spp} "
          f"in {t.seconds:.2f} s (first render, compilation included) -> {out} (+ .png)")
    return 0


def _list_references(as_json: bool) -> int:
    """``volcone reference --list [--json]``: the cached and committed references."""
    from .reference.groundtruth import list_references

    rows = list_references()
    keys = ("config", "width", "height", "spp", "rel_noise_fg", "estimator", "time_s")
    if as_json:
        print(json.dumps([{**{k: r[k] for k in keys}, "where": r["where"], "path": r["path"]} for r in rows], indent=1))
        return 0
    for r in rows:
        noise = "n/a" if r["rel_noise_fg"] is None else f"{r['rel_noise_fg']:.4f}"
        print(f"{r['where']:9s} {str(r['config']):18s} {r['width']}x{r['height']} {r['spp']:6d} spp  noise on the "
              f"object {noise}  {r['estimator']:12s} {r['time_s'] or 0:7.1f} s  {r['path']}")
    return 0


#: The spp limit of `volcone reference --noise X` without --spp (the config's largest allowed max_spp).
NOISE_MAX_SPP = 1 << 24


def cmd_reference(args) -> int:
    _set_variant(args)
    from .config import load_config
    from .images import write_exr, write_png
    from .reference.distributed import run_from_args, use_distributed
    from .reference.harness import default_estimator, reference_for

    from .reference import groundtruth as gt

    if args.list:
        return _list_references(args.json)
    if args.config is None:
        raise CLIError("volcone reference: give a CONFIG (a name in configs/ or a path), or --list")
    cfg = load_config(args.config)
    res = tuple(args.res) if args.res else tuple(cfg.camera["resolution"])
    args.estimator = args.estimator or default_estimator(cfg)
    if use_distributed(args):
        ref = run_from_args(cfg, args, res)
    else:
        # --noise alone: the noise decides (bounded by --max-time), not the config's max_spp
        max_spp = args.spp or (NOISE_MAX_SPP if args.noise is not None else None)
        ref = reference_for(cfg, resolution=res, max_spp=max_spp, spp_per_batch=args.batch,
                            target_rel_noise=args.noise, max_time_s=args.max_time, progress=not args.quiet,
                            estimator=args.estimator, noise_region=args.noise_region)
    m = ref.meta
    fmt = lambda v: f"{v:.4f}" if v is not None else "n/a (one batch: the noise needs two or more)"  # noqa: E731
    print(f"{cfg.name}: {m.get('estimator', 'volpath')} reference {res[0]}x{res[1]}, {m['spp']} spp, rel. noise "
          f"{fmt(m.get('rel_noise'))} (on the object {fmt(m.get('rel_noise_fg'))}), {m['time_s']:.1f} s render "
          f"time, complete={m['complete']} -> {ref.path}")
    if args.commit and not ref.complete:
        print("not committed: the run stopped at --max-time before its --noise/--spp; run the same command "
              "again to continue")
    elif args.commit:
        print(f"committed: {gt.commit_reference(ref)}")
    if args.output:
        out = Path(args.output).with_suffix(".exr")
        out.parent.mkdir(parents=True, exist_ok=True)
        write_exr(out, ref.mean, metadata=m)
        write_exr(out.with_suffix(".stderr.exr"), ref.stderr)
        write_png(out.with_suffix(".png"), ref.mean)
    return 0


def _json_safe(d: dict) -> dict:
    """Metrics as JSON: numpy numbers as floats, infinite / NaN values as null (JSON has no inf)."""
    out = {}
    for k, v in d.items():
        if hasattr(v, "item") and not isinstance(v, (str, bytes)):
            v = v.item()
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        out[k] = v
    return out


def cmd_compare(args) -> int:
    from .reference.compare import compare_files, format_metrics

    for p in (args.a, args.b):
        if not Path(p).is_file():
            raise CLIError(f"image {p!r} does not exist")
    out_png = args.error_map or str(Path(args.a).with_suffix("")) + ".error.png"
    d = compare_files(args.a, args.b, out_png=out_png, ref_stderr_path=args.stderr)
    print(json.dumps(_json_safe(d), sort_keys=True) if args.json else format_metrics(d))
    return 0


def cmd_scene(args) -> int:
    _set_variant(args)
    from .scene import write_scene_xml

    cfg = _load_config_target(args.config)
    folder = Path(args.folder)
    if folder.exists() and not folder.is_dir():
        raise CLIError(f"scene folder {str(folder)!r} exists and is not a folder")
    path = write_scene_xml(cfg, folder, spp=args.spp, resolution=args.res, integrator=args.integrator)
    print(f"wrote {path} (+ sigma_t.vol, albedo.vol); render with: volcone render {path} [-D spp=64 ...]")
    return 0


def cmd_orbit(args) -> int:
    _set_variant(args)
    import numpy as np

    from .orbit import orbit

    cfg = _load_config_target(args.config)
    out = args.output or f"out/{cfg.name}_orbit.gif"
    if not str(out).lower().endswith(".gif"):
        raise CLIError(f"-o {out!r}: the turntable is written as an animated GIF; the name must end in .gif")
    _, times, stats = orbit(cfg, args.frames, args.res, args.spp, parse_defines(args.define), out,
                            progress=not args.quiet)
    warm = times[1:] or times
    w, h = args.res
    print(f"{cfg.name}: {args.frames} frames at {w}x{h}, {args.spp} spp: first frame "
          f"{times[0]:.2f} s, then {1 / np.mean(warm):.2f} frames/s ({np.mean(warm):.3f} s/frame); "
          f"precomputations run: {stats} -> {out}")
    return 0


def cmd_main(args) -> int:
    """The README's first command: gaussian_cone and volpath at equal time on a real volume, against a committed
    low-noise reference (volpath_grid: volpath's expectation, cheaper per unit of noise)."""
    variant = _set_variant(args)
    import tempfile

    import numpy as np

    from .config import load_config
    from .images import atomic_write
    from .reference.figures import side_by_side
    from .reference.groundtruth import estimator_name
    from .reference.harness import default_estimator, reference_for
    from .reference.metrics import all_metrics
    from .render import render_config

    cfg = load_config(args.config)
    res = (args.res, args.res)
    estimator = default_estimator(cfg)
    print(f"volcone {variant}: config {cfg.name} ({cfg.description})")
    print(f"[1/4] reference {res[0]}x{res[1]} ({estimator_name(estimator)}, noise on the object <= "
          f"{args.ref_noise}; {'rendered now' if args.fresh_reference else 'committed or cached, else rendered'}) ...",
          flush=True)
    with tempfile.TemporaryDirectory() as fresh:
        ref = reference_for(cfg, resolution=res, max_spp=args.ref_spp or NOISE_MAX_SPP, target_rel_noise=args.ref_noise,
                            noise_region="object", estimator=estimator, progress=not args.quiet,
                            cache_root=fresh if args.fresh_reference else None,
                            use_committed=not args.fresh_reference)
    img, first, warm = render_config(cfg, "gaussian_cone", spp=args.spp, resolution=res)
    print(f"[2/4] gaussian_cone, {args.spp} spp: first render {first:.2f} s (set-up + compilation), "
          f"warm {warm:.2f} s")
    vp, vp_spp, vp_s = _volpath_equal_time(cfg, res, warm)
    print(f"[3/4] volpath (max_depth 2) for gaussian_cone's warm time: {vp_spp} spp in {vp_s:.2f} s")
    m, mv = all_metrics(img, ref.mean, ref.stderr), all_metrics(vp, ref.mean, ref.stderr)
    fg = ref.meta.get("rel_noise_fg")
    print(f"[4/4] error against the reference ({ref.meta['spp']} spp, {ref.meta['time_s']:.0f} s of render; its own "
          f"noise {m['ref_rel_noise']:.4f} over the image, {fg if fg is None else round(fg, 4)} on the object):")
    for name, x, t in (("gaussian_cone", m, warm), (f"volpath {vp_spp} spp", mv, vp_s)):
        print(f"      {name:<16} {t:6.2f} s: relative RMSE {x['rel_rmse']:.4f} (noise-corrected "
              f"{x['rel_rmse_corrected']:.4f}; reference noise {x['ref_rel_noise']:.4f}), FLIP {x['flip']:.4f}, "
              f"SSIM {x['ssim']:.4f}")
    out = Path(args.out)
    _write_outputs(img, out / f"{cfg.name}_gaussian_cone.exr", {"config": cfg.name, "spp": args.spp})
    _write_outputs(vp, out / f"{cfg.name}_volpath.exr", {"config": cfg.name, "spp": vp_spp, "seconds": vp_s})
    _write_outputs(ref.mean, out / f"{cfg.name}_reference.exr", ref.meta)
    side_by_side([img, vp, ref.mean], ["gaussian_cone", f"volpath, equal time ({vp_spp} spp)",
                                       f"reference ({ref.meta['spp']} spp)"],
                 out / f"{cfg.name}_compare.png", reference=ref.mean, ref_stderr=ref.stderr,
                 times=[warm, vp_s, ref.meta["time_s"]])
    print(f"      images: {out}/{cfg.name}_compare.png")
    summary = {"config": cfg.name, "resolution": list(res), "gaussian_cone_first_s": first,
               "gaussian_cone_warm_s": warm, "volpath_equal_time_s": vp_s, "volpath_equal_time_spp": vp_spp,
               "reference_spp": ref.meta["spp"], "reference_estimator": ref.meta.get("estimator"),
               "reference_rel_noise_fg": fg,
               **{k: float(v) for k, v in m.items() if isinstance(v, (int, float, np.floating))},
               "volpath": {k: float(v) for k, v in mv.items() if isinstance(v, (int, float, np.floating))}}
    with atomic_write(out / f"{cfg.name}_summary.json") as tmp:
        Path(tmp).write_text(json.dumps(summary, indent=2))
    return 0


def _volpath_equal_time(cfg, res, seconds: float):
    """volpath (max_depth 2, the config's hide_emitters) with as many spp as fit in ``seconds``
    (:func:`~volcone.render.render_for_time`): (image, spp, render seconds)."""
    import mitsuba as mi

    from .reference.groundtruth import integrator_dict
    from .render import render_for_time
    from .scene import load_scene

    scene = load_scene(cfg, spp=1, resolution=res, integrator=None, sampler="independent")
    integ = mi.load_dict(integrator_dict(bool(cfg.lighting["hide_emitters"]), "volpath"))
    t, spp = render_for_time(scene, integ, seconds, seed=1)
    return t.image, spp, t.seconds


# ---------------------------------------------------------------- parser


class _Parser(argparse.ArgumentParser):
    """Bad arguments raise (one line, exit 2, in main) instead of printing the usage and exiting."""

    def error(self, message):
        raise CLIError(message)


_VARIANT_FLAGS = ("-m", "--mode", "--variant")


def _add_variant(parser, top: bool = False) -> None:
    parser.add_argument(*_VARIANT_FLAGS, dest="variant", metavar="VARIANT",
                        default=None if top else argparse.SUPPRESS,
                        help="Mitsuba variant (default $VOLCONE_VARIANT or llvm_ad_rgb); accepted anywhere on the line")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="volcone", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_variant(p, top=True)
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("doctor", help="check the Mitsuba/Dr.Jit/LLVM set-up and say what to fix")
    s.set_defaults(func=cmd_doctor)

    s = sub.add_parser("render", help="render a config, a volume file or a scene XML (like the mitsuba program)")
    s.add_argument("target", help="config name (configs/NAME.toml), config path, a volume file (.nii.gz, .mhd, "
                                  ".nrrd, a DICOM folder, ...; default transfer function) or a Mitsuba .xml scene")
    s.add_argument("--integrator", "-i", default=None,
                   help="integrator plugin name (default: gaussian_cone for configs, the scene's own for XML)")
    s.add_argument("--spp", type=positive_int, default=None,
                   help="samples per pixel (default: the XML scene's sampler; 4 for configs)")
    add_resolution(s, help="film width and height (one value: square); applied to XML scenes too")
    s.add_argument("--seed", type=nonnegative_int, default=0)
    add_defines(s, "XML scene: set its $NAME parameter (as mitsuba -D); config: an integrator parameter "
                   "(e.g. -D split=7 -D max_depth=2)")
    s.add_argument("-o", "--output", default=None, help="output EXR (a PNG preview is written beside it)")
    s.add_argument("-s", "--sensor", type=nonnegative_int, default=0, help="index of the sensor to render with")
    s.add_argument("-t", "--threads", type=positive_int, default=None, help="number of render threads")
    s.add_argument("-a", "--append", action="append", metavar="PATHS",
                   help="add ';'-separated folders to the search path of the scene's files")
    s.add_argument("-v", "--verbose", action="count", default=0, help="more of Mitsuba's log (repeatable)")
    s.set_defaults(func=cmd_render)

    s = sub.add_parser("reference", help="render (or continue) the cached volpath ground truth of a config")
    s.add_argument("config", nargs="?", default=None)
    add_resolution(s)
    s.add_argument("--spp", type=positive_int, default=None,
                   help="stop at this many spp (default: the config's max_spp; with --noise, no limit)")
    s.add_argument("--noise", type=positive_float, default=None,
                   help="stop at this relative noise (RMS stderr / mean) on the object (see --noise-on)")
    s.add_argument("--noise-on", dest="noise_region", choices=("object", "image"), default="object",
                   help="where --noise is measured: the object (pixels above 2 %% of the 99th percentile) or the image")
    s.add_argument("--estimator", choices=("volpath", "grid"), default=None,
                   help="grid (volpath_grid: the same expectation as volpath with a majorant grid, validated "
                        "against it and far cheaper per unit of noise, see reference/results/estimators.md; the "
                        "default, except for configs with [surfaces], which it cannot render) or volpath "
                        "(Mitsuba's, the ground truth of record)")
    s.add_argument("--list", action="store_true", help="list the cached and committed references and exit")
    s.add_argument("--json", action="store_true", help="with --list: one JSON object per reference")
    s.add_argument("--commit", action="store_true",
                   help="copy the finished reference into reference/references/ (half-float EXR + meta.json)")
    s.add_argument("--batch", type=positive_int, default=None, help="spp per batch (default: the config's)")
    s.add_argument("--max-time", type=positive_float, default=None, help="stop this run after so many seconds (resumable)")
    s.add_argument("-o", "--output", default=None, help="also write mean (+ .stderr.exr, .png) here")
    s.add_argument("--quiet", action="store_true")
    from .reference.distributed import add_cli_options
    add_cli_options(s)
    s.set_defaults(func=cmd_reference)

    s = sub.add_parser("compare", help="error metrics of image A against reference B, and an error map")
    s.add_argument("a", help="test image (OpenEXR, PNG, HDR, PFM, ...: anything mi.Bitmap reads)")
    s.add_argument("b", help="reference image")
    s.add_argument("--stderr", default=None, help="B's standard-error EXR (default: B.stderr.exr if present)")
    s.add_argument("--error-map", default=None, help="error map PNG (default: A.error.png)")
    s.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    s.set_defaults(func=cmd_compare)

    s = sub.add_parser("scene", help="write a config as Mitsuba scene XML + .vol grids")
    s.add_argument("config")
    s.add_argument("folder")
    s.add_argument("--spp", type=positive_int, default=4)
    add_resolution(s)
    s.add_argument("--integrator", "-i", default="gaussian_cone", help="the scene's integrator")
    s.set_defaults(func=cmd_scene)

    s = sub.add_parser("orbit", help="turntable of a config; prints frames per second")
    s.add_argument("config")
    s.add_argument("--frames", type=positive_int, default=24)
    add_resolution(s, default=(256, 256))
    s.add_argument("--spp", type=positive_int, default=1)
    add_defines(s)
    s.add_argument("-o", "--output", default=None, help="GIF (default out/<config>_orbit.gif)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_orbit)

    s = sub.add_parser("main", help="gaussian_cone and volpath at equal time on a real volume, against a committed "
                                    "reference; print times and errors")
    s.add_argument("config", nargs="?", default="engine")
    add_resolution(s, default=128, square=True)
    s.add_argument("--spp", type=positive_int, default=16, help="gaussian_cone samples per pixel")
    s.add_argument("--ref-noise", type=positive_float, default=0.03,
                   help="the reference's largest relative noise on the object (default 0.03)")
    s.add_argument("--ref-spp", type=positive_int, default=None,
                   help="stop a reference rendered here at this many spp (default: when it reaches --ref-noise)")
    s.add_argument("--fresh-reference", action="store_true",
                   help="render a new reference instead of using the committed or cached one")
    s.add_argument("--out", default="out")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_main)

    from .reference.bench import add_parser as add_bench
    from .reference.evaluate import add_parser as add_eval
    from .reference.paper_figures import add_parser as add_figures
    from .reference.sweep import add_parser as add_sweep

    add_eval(sub)
    add_figures(sub)
    add_bench(sub)
    add_sweep(sub)
    for sp in sub.choices.values():
        _add_variant(sp)
    return p


def _command_of(argv) -> str:
    """The subcommand named on a command line (for the error prefix), skipping the variant option's value."""
    argv = [str(a) for a in argv]
    for i, a in enumerate(argv):
        if not a.startswith("-") and (i == 0 or argv[i - 1] not in _VARIANT_FLAGS):
            return a
    return ""


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args([str(a) for a in argv])
    except CLIError as e:
        print(f"volcone {_command_of(argv)}: error: {e}".replace("volcone : ", "volcone: "), file=sys.stderr)
        return 2
    from .backend import BackendError, check_variant
    from .config import ConfigError
    try:
        if args.command != "doctor":
            check_variant(args.variant)  # before anything is loaded: refused in one line, not a traceback
        return args.func(args) or 0
    except (CLIError, ConfigError, BackendError, DefineError, OSError, ValueError) as e:
        msg = " ".join(str(e).split("\n"))
        print(f"volcone {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"volcone {args.command}: interrupted; finished work is kept (reference batches resume)",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
