"""volpath against volpath_grid on the project's configs: unbiasedness (z-scores) and efficiency, in one run.

For each config both estimators render the same scene (``max_depth = 2``, the independent sampler) as
``batches`` independent batches (distinct seeds) after one untimed warm-up render (compilation). From the
batches, per pixel: the mean and its standard error. Reported per config:

- ``rel_var_spp``: the relative variance of one sample per pixel, ``mean(var_pixel) x spp / mean(image)^2``
  (the variance of a batch image, from the spread of the batches);
- ``us_per_sample``: warm render seconds per sample (width x height x spp);
- ``efficiency``: ``1 / (rel_var_spp x us_per_sample)``, and ``efficiency_ratio`` = grid / volpath: how many
  times less time volpath_grid needs for the same noise;
- ``z``: per-pixel ``(grid - volpath) / sqrt(se_grid^2 + se_volpath^2)``: its mean, standard deviation and the
  fraction beyond 3 (about 0.3 % for a t-distribution of many degrees of freedom; more with few batches);
- ``mean_rel_diff`` and ``mean_rel_diff_se``: the image means' relative difference and its standard error
  from the per-pixel standard errors; ``mean_rel_diff_se_batch``: the same from the spread of each
  estimator's per-batch image means (no assumption about pixels; with many batches the test for a global
  bias: a 0.3 % bias shows at 3 standard errors where it is below 0.1 %), and ``mean_z`` = diff / it.

``python3 -m volcone.reference.estimators [CONFIG ...] --res 48 --spp 32 --batches 8`` writes
``reference/results/estimators.{json,md}``: one table per command line, a rerun of the same command
replacing its own table.
"""
from __future__ import annotations

import argparse
import json
import sys
import math
import time
from pathlib import Path

import numpy as np

ESTIMATORS = ("volpath", "volpath_grid")


def _integrator(name: str, hide_emitters: bool, **params):
    import mitsuba as mi

    d = {"type": name, "max_depth": 2, "hide_emitters": bool(hide_emitters)}
    d.update(params)
    return mi.load_dict(d)


def _batches(scene, integrator, spp: int, batches: int, seed0: int) -> tuple[np.ndarray, float]:
    """(batches, h, w, 3) float64 images with seeds seed0..seed0+batches-1 and their warm render seconds."""
    import drjit as dr
    import mitsuba as mi

    mi.render(scene, integrator=integrator, spp=spp, seed=seed0 + 10**6)  # warm-up: compilation
    images, seconds = [], 0.0
    for i in range(batches):
        t0 = time.perf_counter()
        img = mi.render(scene, integrator=integrator, spp=spp, seed=seed0 + i)
        dr.eval(img)
        dr.sync_thread()
        seconds += time.perf_counter() - t0
        images.append(np.array(img, np.float64)[..., :3])
    return np.stack(images), seconds


def _stats(images: np.ndarray, spp: int, seconds: float) -> dict:
    n, h, w, _ = images.shape
    mean = images.mean(0)
    var = images.var(0, ddof=1)  # of one batch image
    m = float(mean.mean())
    rel_var_spp = float(var.mean() * spp / m**2) if m > 0 else math.nan
    us = seconds / (n * h * w * spp) * 1e6
    batch_means = images.mean(axis=(1, 2, 3))
    return {"spp": spp * n, "seconds": seconds, "us_per_sample": us, "mean": m, "rel_var_spp": rel_var_spp,
            "efficiency": 1.0 / (rel_var_spp * us) if rel_var_spp > 0 else math.inf,
            "mean_se_batch": float(batch_means.std(ddof=1) / math.sqrt(n)),
            "_mean": mean, "_se": np.sqrt(var / n), "_se_pixel": np.sqrt(images.mean(-1).var(0, ddof=1) / n)}


def compare_config(cfg, res: int, spp: int, batches: int, grid_spp: int | None = None, seed: int = 0,
                   **grid_params) -> dict:
    """Both estimators on ``cfg`` at ``res`` x ``res``; the dict described in the module docstring. ``seed``
    picks disjoint seed ranges (the same seeds in every config make the configs' errors correlated)."""
    from volcone.scene import load_scene

    scene = load_scene(cfg, spp=spp, resolution=(res, res), integrator=None, sampler="independent")
    hide = bool(cfg.lighting["hide_emitters"])
    out = {"config": cfg.name, "res": res, "batches": batches}
    for name, s, params in (("volpath", spp, {}), ("volpath_grid", grid_spp or spp, grid_params)):
        seed0 = seed * 10**5 + (1000 if name == "volpath" else 0)
        imgs, sec = _batches(scene, _integrator(name, hide, **params), s, batches, seed0=seed0)
        out[name] = _stats(imgs, s, sec)
    a, b = out["volpath_grid"], out["volpath"]
    se = np.sqrt(a["_se"] ** 2 + b["_se"] ** 2)
    ok = se > 0
    z = (a["_mean"] - b["_mean"])[ok] / se[ok]
    # the image mean's standard error: pixels are independent, so the sum of their variances; the channels of
    # a pixel are not (one path carries all three), so the variance per pixel is that of its channel mean
    npx = a["_se_pixel"].size
    mean_se = math.sqrt(float(np.sum(a["_se_pixel"] ** 2) + np.sum(b["_se_pixel"] ** 2))) / npx
    out["z"] = {"mean": float(z.mean()), "std": float(z.std()), "frac_above_3": float(np.mean(np.abs(z) > 3)),
                "max_abs": float(np.abs(z).max()), "n": int(z.size), "dof": 2 * (batches - 1)}
    out["mean_rel_diff"] = (a["mean"] - b["mean"]) / b["mean"]
    out["mean_rel_diff_se"] = mean_se / b["mean"]
    out["mean_rel_diff_se_batch"] = math.hypot(a["mean_se_batch"], b["mean_se_batch"]) / b["mean"]
    out["mean_z"] = out["mean_rel_diff"] / out["mean_rel_diff_se_batch"]
    out["efficiency_ratio"] = a["efficiency"] / b["efficiency"]
    for k in ESTIMATORS:
        out[k] = {key: v for key, v in out[k].items() if not key.startswith("_")}
    return out


def optical_depth(cfg) -> float:
    """Largest optical depth across the box along an axis: max over rays parallel to x, y, z of the sum of
    sigma_t x spacing (the moderate/dense distinction of the configs)."""
    from volcone.scene import medium_grids

    sigma_t, _, world = medium_grids(cfg)
    nz, ny, nx = sigma_t.shape
    sp = (world[0] / nx, world[1] / ny, world[2] / nz)
    return float(max(sigma_t.sum(axis=2).max() * sp[0], sigma_t.sum(axis=1).max() * sp[1],
                     sigma_t.sum(axis=0).max() * sp[2]))


def to_markdown(rows: list[dict]) -> str:
    lines = ["| config | max optical depth | volpath us/sample | grid us/sample | volpath rel. var x spp | "
             "grid rel. var x spp | efficiency ratio | mean rel. diff (se; se of batch means) | z mean / std / >3 |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        v, g, z = r["volpath"], r["volpath_grid"], r["z"]
        lines.append(f"| {r['config']} | {r.get('optical_depth', float('nan')):.0f} | {v['us_per_sample']:.2f} | "
                     f"{g['us_per_sample']:.3f} | {v['rel_var_spp']:.3g} | {g['rel_var_spp']:.3g} | "
                     f"{r['efficiency_ratio']:.1f} | {100 * r['mean_rel_diff']:+.2f} % "
                     f"({100 * r['mean_rel_diff_se']:.2f} %; "
                     f"{100 * r.get('mean_rel_diff_se_batch', math.nan):.2f} %) "
                     f"| {z['mean']:+.3f} / {z['std']:.3f} / {100 * z['frac_above_3']:.2f} % |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python3 -m volcone.reference.estimators", description=__doc__.split("\n")[0])
    p.add_argument("configs", nargs="*", help="config names (default: all in configs/)")
    p.add_argument("--res", type=int, default=48)
    p.add_argument("--spp", type=int, default=32, help="spp per batch (both estimators)")
    p.add_argument("--grid-spp", type=int, default=None, help="spp per batch of volpath_grid (default --spp)")
    p.add_argument("--batches", type=int, default=8)
    p.add_argument("--seed", type=int, default=0, help="another seed range (independent batches)")
    p.add_argument("--downsample", type=int, default=1, help="downsample the volumes (faster, for tests)")
    p.add_argument("--out", default="reference/results/estimators", help="output stem (.json, .md)")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = p.parse_args(argv)

    import volcone
    from volcone.config import load_config
    from volcone.images import atomic_write
    from volcone.paths import configs_dir

    from .harness import default_estimator

    volcone.set_variant()
    names = args.configs or sorted(f.stem for f in Path(configs_dir()).glob("*.toml"))
    rows = []
    for name in names:
        cfg = load_config(name)
        if default_estimator(cfg) != "grid":
            print(f"{name}: skipped (surfaces beside the medium: volpath_grid cannot render it)", flush=True)
            continue
        if args.downsample > 1:
            cfg = cfg.replace(volume={"downsample": args.downsample})
        r = compare_config(cfg, args.res, args.spp, args.batches, args.grid_spp, args.seed)
        r["optical_depth"] = optical_depth(cfg)
        rows.append(r)
        print(to_markdown([r]).splitlines()[-1], flush=True)
    run = {"command": "python3 -m volcone.reference.estimators " + " ".join(argv), "args": vars(args), "rows": rows}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    runs = [r for r in _read_runs(out.with_suffix(".json")) if r["command"] != run["command"]] + [run]
    with atomic_write(out.with_suffix(".json")) as tmp:
        Path(tmp).write_text(json.dumps({"runs": runs}, indent=2) + "\n")
    with atomic_write(out.with_suffix(".md")) as tmp:
        Path(tmp).write_text("\n".join(f"`{r['command']}`\n\n" + to_markdown(r["rows"]) for r in runs))
    print(to_markdown(rows))
    return 0


def _read_runs(path: Path) -> list[dict]:
    """The runs already in a results file (one per command line); a file of the older one-run form is one."""
    if not path.is_file():
        return []
    doc = json.loads(path.read_text())
    return doc["runs"] if "runs" in doc else [doc]


if __name__ == "__main__":
    raise SystemExit(main())
