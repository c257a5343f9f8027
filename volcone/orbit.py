"""``volcone orbit CONFIG``: a turntable that reuses the pyramid, the tables and the shadow cache across frames."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np


def orbit(cfg, frames=24, res=256, spp=1, params=None, out=None, progress=True):
    """Render `frames` views around the volume with one integrator; return (frames, seconds per frame)."""
    import drjit as dr
    import mitsuba as mi

    from .scene import camera_pose, integrator_dict, load_scene, medium_grids

    scene = load_scene(cfg, spp=spp, resolution=(res, res), integrator=None)
    integ = mi.load_dict(integrator_dict(cfg, "gaussian_cone", **(params or {})))
    sparams = mi.traverse(scene)
    key = next(k for k in sparams.keys() if k.endswith("to_world") and "sensor" in k.lower())
    _, _, world = medium_grids(cfg)
    images, times = [], []
    az0 = cfg.camera["azimuth"]
    for i in range(frames):
        c = cfg.replace(camera={"azimuth": az0 + 360.0 * i / frames})
        origin, target, up = camera_pose(c, world)
        sparams[key] = mi.ScalarTransform4f().look_at(origin=origin, target=target, up=up)
        sparams.update()
        t0 = time.perf_counter()
        img = mi.render(scene, integrator=integ, spp=spp, seed=i)
        dr.eval(img)
        dr.sync_thread()
        times.append(time.perf_counter() - t0)
        images.append(np.array(img, np.float32)[..., :3])
        if progress:
            print(f"\rframe {i + 1}/{frames}: {times[-1]:.3f} s", end="", flush=True)
    if progress:
        print()
    if out is not None:
        write_animation(images, out)
    return images, times, integ.stats


def write_animation(images, path, fps=12):
    import imageio.v3 as iio

    from .images import atomic_write, to_srgb8

    frames = np.stack([to_srgb8(im) for im in images])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as tmp:
        iio.imwrite(tmp, frames, extension=path.suffix, duration=1000 / fps, loop=0)


def add_parser(sub):
    s = sub.add_parser("orbit", help="turntable of a config; prints frames per second")
    s.add_argument("config")
    s.add_argument("--frames", type=int, default=24)
    s.add_argument("--res", type=int, default=256)
    s.add_argument("--spp", type=int, default=1)
    s.add_argument("-D", "--define", action="append", metavar="NAME=VALUE", help="gaussian_cone parameter")
    s.add_argument("-o", "--output", default=None, help="GIF (default out/<config>_orbit.gif)")
    s.set_defaults(func=_cmd)


def _cmd(args) -> int:
    from . import set_variant
    from .cli import _defines
    from .config import load_config

    set_variant(args.variant)
    cfg = load_config(args.config)
    out = args.output or f"out/{cfg.name}_orbit.gif"
    _, times, stats = orbit(cfg, args.frames, args.res, args.spp, _defines(args.define), out)
    warm = times[1:] or times
    print(f"{cfg.name}: {args.frames} frames at {args.res}x{args.res}, {args.spp} spp: first frame "
          f"{times[0]:.2f} s, then {1 / np.mean(warm):.2f} frames/s ({np.mean(warm):.3f} s/frame); "
          f"precomputations run: {stats} -> {out}")
    return 0
