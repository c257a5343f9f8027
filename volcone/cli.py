"""The ``volcone`` command line: render, reference, compare, scene, doctor, main, evaluate."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


class CLIError(Exception):
    pass


def _parse_value(s: str):
    low = s.lower()
    if low in ("true", "false"):
        return low == "true"
    for conv in (int, float):
        try:
            return conv(s)
        except ValueError:
            pass
    return s


def _int_at_least(lo: int):
    """An argparse type: an integer >= lo."""
    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{s!r} is not an integer") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"{v} must be >= {lo}")
        return v
    return parse


_positive_int, _nonnegative_int = _int_at_least(1), _int_at_least(0)


def _defines(items) -> dict:
    out = {}
    for it in items or []:
        if "=" not in it:
            raise CLIError(f"-D {it!r}: expected NAME=VALUE (e.g. -D split=7)")
        k, v = it.split("=", 1)
        out[k.strip()] = _parse_value(v.strip())
    return out


def _variant(args) -> str:
    import volcone

    return volcone.set_variant(getattr(args, "variant", None))


def _write_outputs(img, out: Path, meta: dict) -> None:
    from .images import write_exr, write_png

    out.parent.mkdir(parents=True, exist_ok=True)
    write_exr(out, img, metadata=meta)
    write_png(out.with_suffix(".png"), img)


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


def _mitsuba(what: str, fn, *a, **kw):
    """Run a Mitsuba loader; turn its RuntimeError into a one-line CLIError naming what was loaded."""
    import re

    try:
        return fn(*a, **kw)
    except RuntimeError as e:
        text = []
        exc = e
        while exc is not None:
            text.extend(str(exc).strip().splitlines())
            exc = exc.__cause__ or exc.__context__
        # the innermost Python error a plugin raised (Mitsuba embeds its traceback in the message), else
        # the first line that is not "see above"
        inner = [m.group(2) for m in (re.match(r"^(\w+(?:Error|Exception)): (.+)$", t.strip()) for t in text) if m]
        lines = [t.strip() for t in text if t.strip() and "see above" not in t]
        if inner:
            detail = inner[-1]
        elif lines and lines[0].endswith(":") and len(lines) > 1:  # "Found 1 unreferenced property ...:" + name
            detail = f"{lines[0]} {lines[1]}"
        else:
            detail = lines[0] if lines else str(e)
        raise CLIError(f"{what}: {detail}") from None


def _load_target(target: str, spp, res, integrator, defines, hide=None):
    """A config name/path or a Mitsuba XML file -> (scene, integrator object, label)."""
    import mitsuba as mi

    from .config import load_config
    from .scene import integrator_dict, load_scene

    if target.endswith(".xml"):
        if not Path(target).is_file():
            raise CLIError(f"scene file {target!r} does not exist")
        scene = _mitsuba(f"scene {target}", mi.load_file, target)
        integ = (_mitsuba(f"integrator {integrator!r}", mi.load_dict, {"type": integrator, **defines})
                 if integrator else scene.integrator())
        return scene, integ, Path(target).stem
    cfg = load_config(target)
    scene = _mitsuba(f"config {cfg.source}", load_scene, cfg, spp=spp, resolution=res, integrator=None)
    integ = _mitsuba(f"integrator {integrator or 'gaussian_cone'!r}", mi.load_dict,
                     integrator_dict(cfg, integrator or "gaussian_cone", **defines))
    return scene, integ, cfg.name


def cmd_render(args) -> int:
    _variant(args)
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    defines = _defines(args.define)
    scene, integ, label = _load_target(args.target, args.spp, args.res, args.integrator, defines)
    name = args.integrator or ("scene" if args.target.endswith(".xml") else "gaussian_cone")
    t0 = time.perf_counter()
    img = _mitsuba(f"rendering {label} with {name}", mi.render, scene, integrator=integ, spp=args.spp,
                   seed=args.seed)
    dr.eval(img)
    dr.sync_thread()
    t1 = time.perf_counter() - t0
    img = np.array(img, np.float32)[..., :3]
    out = Path(args.output or f"out/{label}_{name}.exr")
    _write_outputs(img, out, {"target": args.target, "integrator": name, "params": defines,
                              "spp": args.spp, "seconds": t1})
    print(f"{label}: {name} {img.shape[1]}x{img.shape[0]} spp={args.spp} "
          f"in {t1:.2f} s (first render, compilation included) -> {out} (+ .png)")
    return 0


def cmd_reference(args) -> int:
    _variant(args)
    from .config import load_config
    from .images import write_exr, write_png
    from .render import reference_for

    from .reference.distributed import run_from_args, use_distributed

    cfg = load_config(args.config)
    res = tuple(args.res) if args.res else tuple(cfg.camera["resolution"])
    if use_distributed(args):
        ref = run_from_args(cfg, args, res)
    else:
        ref = reference_for(cfg, resolution=res, max_spp=args.spp, spp_per_batch=args.batch,
                            target_rel_noise=args.noise, max_time_s=args.max_time, progress=not args.quiet)
    m = ref.meta
    print(f"{cfg.name}: volpath reference {res[0]}x{res[1]}, {m['spp']} spp, rel. noise "
          f"{m['rel_noise']:.4f}, {m['time_s']:.1f} s render time, complete={m['complete']} -> {ref.path}")
    if args.output:
        out = Path(args.output)
        out.parent.mkdir(parents=True, exist_ok=True)
        write_exr(out, ref.mean, metadata=m)
        write_exr(out.with_suffix(".stderr.exr"), ref.stderr)
        write_png(out.with_suffix(".png"), ref.mean)
    return 0


def cmd_compare(args) -> int:
    from .reference.compare import compare_files, format_metrics

    for p in (args.a, args.b):
        if not Path(p).is_file():
            raise CLIError(f"image {p!r} does not exist")
    out_png = args.error_map or str(Path(args.a).with_suffix("")) + ".error.png"
    d = compare_files(args.a, args.b, out_png=out_png, ref_stderr_path=args.stderr)
    print(format_metrics(d))
    return 0


def cmd_scene(args) -> int:
    _variant(args)
    from .config import load_config
    from .scene import write_scene_xml

    cfg = load_config(args.config)
    path = write_scene_xml(cfg, args.folder, spp=args.spp, resolution=args.res)
    print(f"wrote {path} (+ sigma_t.vol, albedo.vol); render with: volcone render {path}")
    return 0


def cmd_main(args) -> int:
    """The README's first command: a real volume, gaussian_cone vs the volpath ground truth."""
    variant = _variant(args)
    import numpy as np

    from .config import load_config
    from .reference.metrics import all_metrics
    from .render import reference_for, render_config

    cfg = load_config(args.config)
    res = (args.res, args.res)
    print(f"volcone {variant}: config {cfg.name} ({cfg.description})")
    print(f"[1/3] volpath reference, {res[0]}x{res[1]}, up to {args.ref_spp} spp (cached) ...", flush=True)
    ref = reference_for(cfg, resolution=res, max_spp=args.ref_spp, progress=not args.quiet)
    img, first, warm = render_config(cfg, "gaussian_cone", spp=args.spp, resolution=res)
    print(f"[2/3] gaussian_cone, {args.spp} spp: first render {first:.2f} s (set-up + compilation), "
          f"warm {warm:.2f} s")
    m = all_metrics(img, ref.mean, ref.stderr)
    out = Path(args.out)
    _write_outputs(img, out / f"{cfg.name}_gaussian_cone.exr", {"config": cfg.name, "spp": args.spp})
    _write_outputs(ref.mean, out / f"{cfg.name}_volpath.exr", ref.meta)
    from .reference.figures import side_by_side
    side_by_side([img, ref.mean], ["gaussian_cone", f"volpath {ref.meta['spp']} spp"],
                 out / f"{cfg.name}_compare.png", reference=ref.mean, ref_stderr=ref.stderr)
    ref_time = ref.meta["time_s"]
    print(f"[3/3] error of gaussian_cone against volpath ({ref.meta['spp']} spp, its own rel. noise "
          f"{m['ref_rel_noise']:.4f}):")
    print(f"      relative RMSE {m['rel_rmse']:.4f} (noise-corrected {m['rel_rmse_corrected']:.4f}), "
          f"FLIP {m['flip']:.4f}, mean CIEDE2000 {m['ciede2000']:.3f}, SSIM {m['ssim']:.4f}")
    print(f"      time: gaussian_cone {warm:.2f} s warm ({first:.2f} s first) vs volpath {ref_time:.1f} s "
          f"for its {ref.meta['spp']} spp")
    print(f"      images: {out}/{cfg.name}_compare.png")
    summary = {"config": cfg.name, "resolution": list(res), "gaussian_cone_first_s": first,
               "gaussian_cone_warm_s": warm, "volpath_s": ref_time, "volpath_spp": ref.meta["spp"],
               **{k: float(v) for k, v in m.items() if isinstance(v, (int, float, np.floating))}}
    from .images import atomic_write
    with atomic_write(out / f"{cfg.name}_summary.json") as tmp:
        Path(tmp).write_text(json.dumps(summary, indent=2))
    return 0


class _Parser(argparse.ArgumentParser):
    """Bad arguments raise (one line, exit 2, in main) instead of printing the usage and exiting."""

    def error(self, message):
        raise CLIError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="volcone", description=__doc__)
    p.add_argument("--variant", default=None, help="Mitsuba variant (default $VOLCONE_VARIANT or llvm_ad_rgb)")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("doctor", help="check the Mitsuba/Dr.Jit/LLVM set-up and say what to fix")
    s.set_defaults(func=cmd_doctor)

    s = sub.add_parser("render", help="render a config or a scene XML with any integrator")
    s.add_argument("target", help="config name (configs/NAME.toml), config path, or a Mitsuba .xml scene")
    s.add_argument("--integrator", "-i", default=None,
                   help="integrator plugin name (default: gaussian_cone for configs, the scene's own for XML)")
    s.add_argument("--spp", type=_positive_int, default=4)
    s.add_argument("--res", type=_positive_int, nargs=2, metavar=("W", "H"), default=None)
    s.add_argument("--seed", type=_nonnegative_int, default=0)
    s.add_argument("-D", "--define", action="append", metavar="NAME=VALUE",
                   help="integrator parameter passed through to Mitsuba, e.g. -D split=7 -D max_depth=2")
    s.add_argument("-o", "--output", default=None, help="output EXR (a PNG preview is written beside it)")
    s.set_defaults(func=cmd_render)

    s = sub.add_parser("reference", help="render (or continue) the cached volpath ground truth of a config")
    s.add_argument("config")
    s.add_argument("--res", type=_positive_int, nargs=2, metavar=("W", "H"), default=None)
    s.add_argument("--spp", type=_positive_int, default=None, help="stop at this many spp")
    s.add_argument("--noise", type=float, default=None, help="stop at this relative noise (RMS stderr / mean)")
    s.add_argument("--batch", type=_positive_int, default=None, help="spp per batch (default: the config's)")
    s.add_argument("--max-time", type=float, default=None, help="stop this run after so many seconds (resumable)")
    s.add_argument("-o", "--output", default=None, help="also write mean (+ .stderr.exr, .png) here")
    s.add_argument("--quiet", action="store_true")
    from .reference.distributed import add_cli_options
    add_cli_options(s)
    s.set_defaults(func=cmd_reference)

    s = sub.add_parser("compare", help="error metrics of image A against reference B, and an error map")
    s.add_argument("a")
    s.add_argument("b")
    s.add_argument("--stderr", default=None, help="B's standard-error EXR (default: B.stderr.exr if present)")
    s.add_argument("--error-map", default=None, help="error map PNG (default: A.error.png)")
    s.set_defaults(func=cmd_compare)

    s = sub.add_parser("scene", help="write a config as Mitsuba scene XML + .vol grids")
    s.add_argument("config")
    s.add_argument("folder")
    s.add_argument("--spp", type=_positive_int, default=4)
    s.add_argument("--res", type=_positive_int, nargs=2, metavar=("W", "H"), default=None)
    s.set_defaults(func=cmd_scene)

    s = sub.add_parser("main", help="render a real volume with gaussian_cone and volpath; print time and error")
    s.add_argument("config", nargs="?", default="engine")
    s.add_argument("--res", type=_positive_int, default=64)
    s.add_argument("--spp", type=_positive_int, default=16, help="gaussian_cone samples per pixel")
    s.add_argument("--ref-spp", type=_positive_int, default=512)
    s.add_argument("--out", default="out")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_main)

    from .orbit import add_parser as add_orbit
    from .reference.bench import add_parser as add_bench
    from .reference.evaluate import add_parser as add_eval
    from .reference.paper_figures import add_parser as add_figures

    add_eval(sub)
    add_figures(sub)
    add_bench(sub)
    add_orbit(sub)
    return p


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args([str(a) for a in argv])
    except CLIError as e:
        skip = {"--variant"}
        cmd = next((a for i, a in enumerate(map(str, argv)) if not a.startswith("-")
                    and (i == 0 or str(argv[i - 1]) not in skip)), "")
        print(f"volcone {cmd}: error: {e}".replace("volcone : ", "volcone: "), file=sys.stderr)
        return 2
    from .backend import BackendError
    from .config import ConfigError
    try:
        return args.func(args) or 0
    except (CLIError, ConfigError, BackendError, OSError, ValueError) as e:
        print(f"volcone {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"volcone {args.command}: interrupted; finished work is kept (reference batches resume)",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
