"""``volcone sweep``: the default preset on scenes that no config describes, against references made here.

The committed configs are the scenes the method was developed on; a user's are not. A sweep draws, from a
seed, one scene per data set of ``../shared/data`` (by default those no config in ``configs/`` uses): the
transfer function from the volume's histogram (``[transfer] auto``) scaled so that the largest optical depth
across the box is one of :data:`DEPTHS` (the moderate densities where volpath is cheapest and cone tracing
has the least advantage), a camera at a random azimuth, elevation, distance and field of view, the lighting
models in turn (ao, shadow, both; one further on per seed), a random AO half-angle, sun direction and sun
size, and split 3 or 7. With ``skies`` every scene is lit by a clear sky image holding its sun
(:func:`draw_sky`: the ``both`` model, an environment map, the sun's elevation and its share of the light
drawn). With ``wide`` it also draws what else a config may say (:func:`wide_table`): a
floor under the box, a visible background, the ``both`` model's cone weight, the ambient radiance, a film
that is not square, a camera closer in and aimed off the centre, another up axis, and Mitsuba's
``independent`` sampler as well as ``multijitter``. Each scene is rendered by gaussian_cone (the default
preset, the drawn sampler) at several spp
and compared with its volpath reference (max_depth=2; ``volpath_grid``, the same expectation), rendered here
to ``ref_noise`` relative noise on the object and cached.

Per scene and spp it records the relative RMSE on the object corrected for the reference's noise
(:func:`~.metrics.relative_noise_corrected_rmse_on`) and the mean signed error on the object (the bias, as a
fraction of the reference's mean there: :func:`~.metrics.relative_bias_on`). Where the background is seen,
"the object" is that of the same scene with the background hidden, and the reference is rendered on until
its noise there meets ``ref_noise`` (:func:`~.harness.reference_on_object`). Writes
``sweep.json`` (resumable per scene) and ``sweep.md`` under ``reference/results/sweep/seed<seed>/``
(``wide/seed<seed>/`` for the wide draws).
"""
from __future__ import annotations

import math
import random
from pathlib import Path


RESULTS = Path(__file__).resolve().parent / "results" / "sweep"
#: the largest optical depths across the box that a scene is scaled to (moderate density)
DEPTHS = (25.0, 40.0, 60.0, 80.0)
#: the references' relative noise on the object, rendered here (``volcone bench --sweep`` too)
REF_NOISE = 0.012
#: the kinds of draw beside the plain one, in the order of their result folders and command flags
DRAW_FLAGS = ("wide", "bands", "lamps", "skies", "inside")
MODELS = ("ao", "shadow", "both")


def unused_datasets() -> list[str]:
    """The catalog's data sets that no config in ``configs/`` uses, in the catalog's order."""
    from ..config import list_configs, load_config
    from ..volumes import catalog

    used = {load_config(c).volume["dataset"] for c in list_configs()}
    return [d for d in catalog() if d not in used]


def checked_datasets(names) -> list[str]:
    """``names`` (data sets of the catalog, in the order given), or :func:`unused_datasets` if none; an
    unknown name is refused, naming it and what is accepted."""
    from ..volumes import catalog

    known = catalog()
    bad = [d for d in names if d not in known]
    if bad:
        raise ValueError(f"unknown data set(s) {bad}; accepted: {sorted(known)}")
    return list(names) or unused_datasets()


def scene_table(dataset: str, rng: random.Random, model: str, name: str) -> dict:
    """A config table for ``dataset`` drawn with ``rng`` (transfer function at density scale 1)."""
    return {"name": name, "description": f"volcone sweep: {dataset}, {model}",
            "volume": {"dataset": dataset}, "transfer": {"auto": True, "density_scale": 1.0},
            "camera": {"azimuth": rng.uniform(-180.0, 180.0), "elevation": rng.uniform(-40.0, 60.0),
                       "distance": rng.uniform(1.8, 3.0), "fov": rng.uniform(30.0, 45.0)},
            "lighting": {"model": model, "ao_half_angle": rng.choice([15.0, 20.0, 30.0]),
                         "sun_half_angle": rng.choice([0.5, 1.0, 3.0]),
                         "sun_direction": [rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, -0.2)]},
            "cone": {"split": rng.choice([3, 3, 7])}}


#: the up axes of the wide draws (the camera's roll and the floor's side)
UPS = ([0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0])
#: the wide draws' film aspect ratios (width / height)
ASPECTS = (1.0, 4.0 / 3.0, 3.0 / 4.0)


def _unit(v) -> list:
    n = math.sqrt(sum(x * x for x in v))
    return [x / n for x in v]


def results_dir(seed: int, *, wide: bool = False, bands: bool = False, lamps: bool = False, skies: bool = False,
                inside: bool = False) -> Path:
    """Where the sweep of ``seed`` writes: ``reference/results/sweep/seed<seed>``, under ``wide/`` for the wide
    draws, ``bands/`` for the banded transfer functions, ``lamps/`` for the point lights, ``skies/`` for the
    sky images, ``inside/`` for the cameras inside the box (nested in that order)."""
    parts = [n for n, on in zip(DRAW_FLAGS, (wide, bands, lamps, skies, inside)) if on]
    return RESULTS.joinpath(*parts, f"seed{seed}")


def draw_lamp(rng: random.Random, up) -> list:
    """A point light's position for ``[lighting] point_light``: 1.2-3 box radii from the box's centre, in a
    random direction of the upper half about ``up`` (half the draws within a radius and a half: close
    enough that its 1 / r^2 falls off across the box)."""
    up = _unit(up)
    while True:
        v = [rng.gauss(0.0, 1.0) for _ in range(3)]
        n = math.sqrt(sum(x * x for x in v))
        if n > 1e-6:
            break
    v = [x / n for x in v]
    along = sum(a * b for a, b in zip(v, up))
    if along < 0:
        v = [a - 2 * along * b for a, b in zip(v, up)]
    r = rng.uniform(1.2, 1.5) if rng.random() < 0.5 else rng.uniform(1.5, 3.0)
    return [r * x for x in v]


def draw_sky(rng: random.Random, up) -> dict:
    """``[lighting]`` keys for a clear sky image holding the sun (``sky = "clear"``, volcone/sky.py; the
    ``both`` model, the only one with a sky): the sun 5-75 degrees above the horizon about ``up``, at a random
    azimuth, with an irradiance of 0.25-2 x 4 pi on a plane facing it (bonsai_sky's 4 pi gives about 2.7x the
    sky's irradiance on the ground: from a hazy day to a clear one)."""
    from ..sky import sky_to_world

    x, u, z = sky_to_world(up).T  # the sky's frame: up its local y
    el, az = math.radians(rng.uniform(5.0, 75.0)), rng.uniform(0.0, 2 * math.pi)
    to_sun = math.cos(el) * (math.cos(az) * x - math.sin(az) * z) + math.sin(el) * u
    return {"model": "both", "sky": "clear", "sun_direction": [-float(c) for c in to_sun],
            "sun_irradiance": 4 * math.pi * rng.uniform(0.25, 2.0)}


def draw_inside(rng: random.Random, dataset: str, camera: dict) -> dict:
    """``camera`` moved inside the medium's box (a fly-through): aimed at the box's centre from 15-70 % of
    the way to its nearest face (``distance`` in box radii, from the catalog's extent of ``dataset``), so
    inside whatever the direction, with a field of view of 50-80 degrees."""
    from ..volumes import catalog

    e = catalog()[dataset]
    world = [n * h for n, h in zip(e["dims_xyz"], e["spacing_xyz"])]
    radius = 0.5 * math.sqrt(sum(x * x for x in world))
    return {**camera, "distance": rng.uniform(0.15, 0.7) * 0.5 * min(world) / radius,
            "target": [0.0, 0.0, 0.0], "fov": rng.uniform(50.0, 80.0)}


def sun_elevation_deg(lighting: dict, up) -> float:
    """The sun's elevation above the horizon about ``up`` (degrees) of a ``[lighting]`` table."""
    d, u = _unit(lighting["sun_direction"]), _unit(up)
    return math.degrees(math.asin(max(-1.0, min(1.0, -sum(a * b for a, b in zip(d, u))))))


def draw_bands(rng: random.Random) -> list:
    """One or two bands of values for :func:`~volcone.transfer.banded_for` (fractions of the tissue range): a
    narrow, fairly opaque one (half-width 2-12 % of the range, opacity 0.1-0.8 per voxel), the shell of a
    material's boundary, and in one scene of two a wider, thin one (half-width 10-30 %, opacity 0.01-0.1),
    a tissue seen through; each with a colour of its own (albedo 0.3-0.95 per channel)."""
    def colour():
        return [round(rng.uniform(0.3, 0.95), 3) for _ in range(3)]

    bands = [(rng.uniform(0.05, 0.9), rng.uniform(0.02, 0.12), rng.uniform(0.1, 0.8), colour())]
    if rng.random() < 0.5:
        bands.append((rng.uniform(0.0, 0.8), rng.uniform(0.1, 0.3), rng.uniform(0.01, 0.1), colour()))
    return bands


def wide_table(table: dict, rng: random.Random, res: int) -> dict:
    """``table`` with the rest of a config drawn too: the camera 1.3-3 box radii out, aimed up to a fifth of
    the box's radius off its centre, about another up axis (x, y or z), a film of ``res`` rows or columns
    and aspect 4:3, 1 or 3:4, the ``independent`` or ``multijitter`` sampler; a floor under the box (one
    scene in three; its albedo and gap; the camera then above it, 5-60 degrees, and under the ``shadow``
    model, lit by the sun alone, the sun above it too), the background seen (one in three), the ambient
    radiance 0.5-2 and the ``both`` model's cone weight 0.2-0.9."""
    cam, li = dict(table["camera"]), dict(table["lighting"])
    aspect = rng.choice(ASPECTS)
    width, height = (res, round(res / aspect)) if aspect >= 1 else (round(res * aspect), res)
    cam.update(distance=rng.uniform(1.3, 3.0), target=[rng.uniform(-0.2, 0.2) for _ in range(3)],
               up=list(rng.choice(UPS)), resolution=[int(width), int(height)],
               sampler=rng.choice(["multijitter", "independent"]))
    li.update(cone_weight=rng.uniform(0.2, 0.9), ambient=rng.uniform(0.5, 2.0),
              hide_emitters=rng.random() >= 1.0 / 3.0)
    floor = rng.random() < 1.0 / 3.0
    surfaces = {"floor": floor, "floor_albedo": rng.uniform(0.3, 0.8), "floor_gap": rng.uniform(0.0, 0.1)}
    if floor:  # a camera below the floor sees its back and nothing else (one-sided, black)
        cam["elevation"] = rng.uniform(5.0, 60.0)
        up, sun = _unit(cam["up"]), _unit(li["sun_direction"])
        along = sum(a * b for a, b in zip(sun, up))
        if li["model"] == "shadow" and along > 0:  # a sun under the floor, no sky: nothing lit to see
            li["sun_direction"] = [a - 2 * along * b for a, b in zip(sun, up)]
    return {**table, "camera": cam, "lighting": li, "surfaces": surfaces if floor else {}}


def _drawn_tables(seed: int, datasets, *, wide: bool, res: int, bands: bool = False, lamps: bool = False,
                  skies: bool = False, inside: bool = False):
    """(data set, config table, optical depth, bands or None) per data set, in the order of the draws: cheap
    (no grids), so that the draws of data sets not wanted can be made just to keep the sequence. The wide
    draws and the bands come from generators of their own: the other draws stay those of earlier sweeps."""
    rng = random.Random(seed)
    rng_wide = random.Random(f"wide {seed}")
    rng_bands = random.Random(f"bands {seed}")
    rng_lamps = random.Random(f"lamps {seed}")
    rng_skies = random.Random(f"skies {seed}")
    rng_inside = random.Random(f"inside {seed}")
    if lamps and skies:
        raise ValueError("volcone sweep: --lamps and --skies together; accepted: one of them (a sky image "
                         "holds its sun, which a point light would replace)")
    tag = (("w" if wide else "s") + ("b" if bands else "") + ("p" if lamps else "") + ("k" if skies else "")
           + ("i" if inside else ""))
    for i, ds in enumerate(datasets):
        depth = rng.choice(DEPTHS)
        table = scene_table(ds, rng, MODELS[(i + seed) % len(MODELS)], f"{ds}_{tag}{seed}")
        if wide:
            table = wide_table(table, rng_wide, res)
        if lamps:  # the sun's place taken by a point light (the ao model has none: drawn all the same)
            lamp = draw_lamp(rng_lamps, table["camera"].get("up", [0.0, 0.0, 1.0]))
            if table["lighting"]["model"] != "ao":
                table = {**table, "lighting": {**table["lighting"], "point_light": lamp}}
        if skies:
            sky = draw_sky(rng_skies, table["camera"].get("up", [0.0, 0.0, 1.0]))
            table = {**table, "lighting": {**table["lighting"], **sky}}
        if inside:
            table = {**table, "camera": draw_inside(rng_inside, ds, table["camera"])}
        yield ds, table, depth, (draw_bands(rng_bands) if bands else None)


def _scaled(ds: str, table: dict, depth: float, seed: int, bands=None):
    """(the config of ``table``, depth): its transfer function (the bands', if given) scaled to the largest
    optical depth ``depth``."""
    from ..config import from_dict
    from ..scene import medium_grids
    from ..transfer import banded_for
    from ..volumes import load_dataset
    from .bench import max_optical_depth

    if bands is not None:
        tf = banded_for(load_dataset(ds), bands).to_dict()
        table = {**table, "transfer": {k: v for k, v in tf.items() if k != "name"}}
    cfg = from_dict(table, f"sweep seed {seed}")
    sigma_t, _, world = medium_grids(cfg)
    od = max_optical_depth(sigma_t, world)
    if not od > 0:
        raise ValueError(f"volcone sweep: data set {ds!r}: its {'banded' if bands else 'default'} transfer "
                         "function is empty (largest optical depth 0); accepted: data sets whose histogram "
                         "gives a visible volume")
    return cfg.replace(transfer={"density_scale": depth / od}), depth


def draw_configs(seed: int, datasets, *, wide: bool = False, res: int = 64, bands: bool = False,
                 lamps: bool = False, skies: bool = False, inside: bool = False) -> list:
    """One :class:`~volcone.config.Config` per data set, drawn from ``seed`` (the same seed, the same scenes);
    with ``wide`` the rest of the config too (:func:`wide_table`, films of ``res`` pixels), with ``bands``
    a banded transfer function (:func:`draw_bands`) instead of the histogram's default, with ``lamps`` a point
    light (:func:`draw_lamp`) instead of the sun, with ``skies`` a sky image holding the sun (:func:`draw_sky`),
    with ``inside`` the camera inside the box (:func:`draw_inside`)."""
    return [_scaled(ds, table, depth, seed, b) for ds, table, depth, b in
            _drawn_tables(seed, datasets, wide=wide, res=res, bands=bands, lamps=lamps, skies=skies,
                          inside=inside)]


def draw_for(seed: int, datasets, *, wide: bool = False, res: int = 64, bands: bool = False,
             lamps: bool = False, skies: bool = False, inside: bool = False) -> list:
    """The scenes of ``datasets`` as the whole sweep of ``seed`` draws them: the draws run over the unused
    data sets in the catalog's order, then over the configs' data sets in the catalog's order, so that a
    sweep of some of them renders the same scenes under the same names as a sweep of all, and resumes or
    replaces its rows, not other scenes'; only the wanted ones load their grids."""
    from ..volumes import catalog

    unused = unused_datasets()
    order = unused + [d for d in catalog() if d not in unused]
    wanted = set(datasets)
    return [_scaled(ds, table, depth, seed, b) for ds, table, depth, b in
            _drawn_tables(seed, order, wide=wide, res=res, bands=bands, lamps=lamps, skies=skies,
                          inside=inside) if ds in wanted]


def sweep(seed=1, datasets=None, res=64, spp_list=(16, 64, 256), ref_noise=REF_NOISE, params=None, out=None,
          *, resume=True, progress=True, wide=False, bands=False, lamps=False, skies=False,
          inside=False) -> list[dict]:
    """Draw the scenes of ``seed`` on ``datasets`` (default: :func:`unused_datasets`) and measure them; ``out``
    defaults to ``reference/results/sweep/seed<seed>`` (``.../wide/seed<seed>`` with ``wide``). Returns the
    rows of these scenes."""
    import mitsuba as mi

    from ..images import atomic_write
    from ..render import render_timed
    from ..scene import integrator_dict, load_scene
    from .harness import reference_on_object
    from .metrics import relative_bias_on, relative_noise_corrected_rmse_on
    from .results_file import ConfigRows

    datasets = list(datasets or unused_datasets())
    flags = dict(wide=wide, bands=bands, lamps=lamps, skies=skies, inside=inside)
    drawn = draw_for(seed, datasets, res=res, **flags)  # refuses bad draws first
    out = Path(out) if out is not None else results_dir(seed, **flags)
    out.mkdir(parents=True, exist_ok=True)
    settings = {"seed": seed, "res": res, "spp": list(spp_list), "ref_noise": ref_noise, "params": params or {},
                **{f: True for f in DRAW_FLAGS if flags[f]}}
    results = ConfigRows(out / "sweep.json", settings, [c.name for c, _ in drawn], resume)
    for cfg, depth in drawn:
        if cfg.name in results.done:
            continue
        film = tuple(cfg.camera["resolution"]) if wide else (res, res)
        ref, mask, ref_noise_on = reference_on_object(cfg, film, ref_noise, progress, use_committed=False)
        if not mask.any():
            raise ValueError(f"volcone sweep: scene {cfg.name}: its reference is black (nothing lit is seen "
                             f"from camera {cfg.camera}); accepted: scenes whose object is visible")
        scene = load_scene(cfg, spp=1, resolution=film, integrator=None)
        integ = mi.load_dict(integrator_dict(cfg, "gaussian_cone", **(params or {})))
        render_timed(scene, integ, min(spp_list))  # compilation
        errs = {}
        for spp in spp_list:
            t = render_timed(scene, integ, spp, seed=1)
            errs[str(spp)] = {"rel_rmse": relative_noise_corrected_rmse_on(t.image, ref.mean, ref.stderr, mask),
                              "bias": relative_bias_on(t.image, ref.mean, mask), "cpu_s": t.cpu_seconds}
        li = cfg.lighting
        row = {"config": cfg.name, "dataset": cfg.volume["dataset"], "model": li["model"], "max_optical_depth": depth,
               "split": cfg.cone.get("split"), "ao_half_angle": li["ao_half_angle"],
               "sun_half_angle": li["sun_half_angle"], "camera": {k: cfg.camera[k] for k in
                                                                  ("azimuth", "elevation", "distance", "fov")},
               "ref_spp": ref.meta["spp"], "ref_rel_noise_fg": ref_noise_on, "errors": errs}
        if li.get("point_light") is not None:
            row["point_light"] = li["point_light"]
        if li.get("sky", "constant") != "constant":
            row["sky"] = {"kind": li["sky"], "sun_elevation": sun_elevation_deg(li, cfg.camera["up"]),
                          "sun_irradiance": li["sun_irradiance"]}
        if wide:
            row.update(film=list(film), sampler=cfg.camera["sampler"], floor=bool(cfg.surfaces["floor"]),
                       background=not li["hide_emitters"], cone_weight=li["cone_weight"],
                       camera={**row["camera"], "up": cfg.camera["up"], "target": cfg.camera["target"]})
        results.add(row)
        if progress:
            print(f"{cfg.name} ({row['model']}, depth {depth:.0f}): " + ", ".join(
                f"{s} spp {e['rel_rmse']:.4f} (bias {e['bias']:+.4f})" for s, e in errs.items()), flush=True)
    every = results.write()  # the file's rows: a sweep of some data sets keeps the others' in sweep.md too
    with atomic_write(out / "sweep.md") as tmp:
        Path(tmp).write_text(format_table(every, settings))
    return [r for r in every if r["config"] in {c.name for c, _ in drawn}]


def format_table(rows, settings) -> str:
    spps = [str(s) for s in settings["spp"]]
    wide = bool(settings.get("wide"))
    cmd = (f"volcone sweep --seed {settings['seed']} --res {settings['res']}"
           + "".join(f" --{f}" for f in DRAW_FLAGS if settings.get(f)))
    extra = ["film", "sampler", "floor", "background", "cone weight"] if wide else []
    head = (f"`{cmd}`: gaussian_cone (params {settings['params'] or 'default'}, "
            f"{'the drawn sampler' if wide else 'multijitter'}) on scenes drawn from seed {settings['seed']}, "
            f"against references rendered to {settings['ref_noise']} relative noise on the object. Error: "
            "relative RMSE on the object, corrected for the reference's noise; bias: the mean signed error there.\n\n"
            "| scene | model | max optical depth | split | AO / sun half-angle | "
            + "".join(f"{e} | " for e in extra)
            + " | ".join(f"{s} spp error (bias)" for s in spps) + " |\n|" + "---|" * (5 + len(extra) + len(spps)) + "\n")
    lines = []
    for r in rows:
        cells = [f"{r['errors'][s]['rel_rmse']:.4f} ({r['errors'][s]['bias']:+.4f})" if s in r["errors"] else "-"
                 for s in spps]
        if wide:
            cells = [f"{r['film'][0]}x{r['film'][1]}", r["sampler"], "yes" if r["floor"] else "no",
                     "seen" if r["background"] else "hidden",
                     f"{r['cone_weight']:.2f}" if r["model"] == "both" else "-"] + cells
        sun = f"{r['sun_half_angle']:g}" if r.get("point_light") is None else \
            f"point at {math.sqrt(sum(x * x for x in r['point_light'])):.1f} radii"
        if r.get("sky"):  # the sun's elevation and its irradiance over 4 pi
            k = r["sky"]
            sun += f" in the sky at {k['sun_elevation']:.0f} deg, {k['sun_irradiance'] / (4 * math.pi):.2f}"
        lines.append(f"| {r['config']} | {r['model']} | {r['max_optical_depth']:.0f} | {r['split']} | "
                     f"{r['ao_half_angle']:g} / {sun} | " + " | ".join(cells) + " |")
    worst = {s: max((r["errors"][s]["rel_rmse"] for r in rows if s in r["errors"]), default=math.nan) for s in spps}
    tail = "\nLargest error per spp: " + ", ".join(f"{s} spp {v:.4f}" for s, v in worst.items()) + "\n"
    return head + "\n".join(lines) + "\n" + tail


def add_parser(sub):
    from ..options import add_defines, add_results_options, positive_int

    s = sub.add_parser("sweep", help="the default preset on random scenes of unused data sets, against "
                                     "references rendered here")
    s.add_argument("datasets", nargs="*", help="data set names (default: those no config uses)")
    s.add_argument("--seed", type=int, default=1, help="draws the scenes (default 1)")
    s.add_argument("--res", type=positive_int, default=64, help="square image size (default 64; with --wide the "
                   "film's longer side)")
    s.add_argument("--wide", action="store_true", help="draw the rest of a config too: floor, background, film "
                   "aspect, sampler, camera aim and up axis, ambient, cone weight")
    s.add_argument("--bands", action="store_true", help="a transfer function of one or two narrow bands of "
                   "values (a material's boundary as a thin shell) instead of the histogram's default ramp")
    s.add_argument("--lamps", action="store_true", help="a point light instead of the sun, 1.2-3 box radii out")
    s.add_argument("--skies", action="store_true", help="every scene under a clear sky image holding its sun "
                   "(model both), the sun 5-75 degrees up, 0.25-2x 4 pi")
    s.add_argument("--inside", action="store_true", help="the camera inside the medium's box (a fly-through), "
                   "aimed at its centre from 15-70 %% of the way to its nearest face, 50-80 degrees wide")
    s.add_argument("--spp", type=positive_int, nargs="+", default=[16, 64, 256])
    add_defines(s)
    add_results_options(s, None, REF_NOISE, ", rendered here", what="scenes")
    s.set_defaults(func=_cmd)


def _cmd(args) -> int:
    from .. import set_variant
    from ..options import check_ref_noise, parse_defines

    set_variant(args.variant)
    check_ref_noise(args.ref_noise)
    datasets = checked_datasets(args.datasets)
    params = parse_defines(args.define)
    flags = {f: getattr(args, f) for f in DRAW_FLAGS}
    out = Path(args.out) if args.out else results_dir(args.seed, **flags)
    rows = sweep(args.seed, datasets, args.res, tuple(args.spp), args.ref_noise, params, out,
                 resume=not args.fresh, **flags)
    print(format_table(rows, {"seed": args.seed, "res": args.res, "spp": list(args.spp), "ref_noise": args.ref_noise,
                              "params": params, **flags}))
    return 0
