"""A turntable of a config that reuses the pyramid, the tables and the shadow cache across frames.

The ``volcone orbit`` command (in :mod:`volcone.cli`) calls :func:`orbit`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["orbit", "write_animation"]


def orbit(cfg, frames=24, res=256, spp=1, params=None, out=None, progress=True):
    """Render ``frames`` views around the volume with one integrator.

    ``res``: an int (square) or (W, H). Returns (images, seconds per frame, the integrator's ``builds``: how
    often each precomputation ran).
    With ``out`` the frames are written as an animated GIF (atomically, after the last frame).
    """
    import mitsuba as mi
    from tqdm.auto import tqdm

    from .render import render_timed
    from .scene import camera_inside, camera_pose, integrator_dict, load_scene, medium_grids

    if int(frames) < 1:
        raise ValueError(f"orbit: frames must be >= 1, got {frames!r}")
    wh = (res, res) if np.isscalar(res) else tuple(res)
    scene = load_scene(cfg, spp=spp, resolution=wh, integrator=None)
    integ = mi.load_dict(integrator_dict(cfg, "gaussian_cone", **(params or {})))
    sparams = mi.traverse(scene)
    key = next(k for k in sparams.keys() if k.endswith("to_world") and "sensor" in k.lower())
    _, _, world = medium_grids(cfg)
    half = [0.5 * x for x in world]
    az0 = cfg.camera["azimuth"]
    poses = [camera_pose(cfg.replace(camera={"azimuth": az0 + 360.0 * i / frames}), world) for i in range(frames)]
    if len({camera_inside(p[0], half) for p in poses}) > 1:  # the scene's sensor is in the medium or is not
        raise ValueError(f"orbit: at camera.distance {cfg.camera['distance']!r} box radii the orbit passes "
                         "into and out of the medium's box; accepted: a distance that keeps every frame "
                         "outside the box (or every frame inside it)")
    images, times = [], []
    with tqdm(total=frames, desc=f"orbit {cfg.name}", unit="frame", disable=not progress, leave=True) as bar:
        for i in range(frames):
            origin, target, up = poses[i]
            sparams[key] = mi.ScalarTransform4f().look_at(origin=origin, target=target, up=up)
            sparams.update()
            t = render_timed(scene, integ, spp, seed=i)
            times.append(t.seconds)
            images.append(t.image)
            bar.set_postfix(s_per_frame=f"{t.seconds:.3f}", refresh=False)
            bar.update(1)
    if out is not None:
        write_animation(images, out)
    return images, times, dict(getattr(integ, "builds", {}))


def write_animation(images, path, fps=12):
    """Write linear RGB frames as an 8-bit sRGB animated GIF (Pillow), looping, atomically."""
    from PIL import Image

    from .images import atomic_write, to_srgb8

    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"write_animation: {str(path)!r} must end in .gif")
    frames = [Image.fromarray(to_srgb8(im)) for im in images]
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as tmp:
        frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:], duration=round(1000 / fps),
                       loop=0)
