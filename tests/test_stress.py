"""Stress tests and properties of gaussian_cone (issue 6): extreme inputs give finite, bounded images or a
clean refusal; adding density never brightens; AO never increases with the occlusion distance; fixed seeds
repeat; thin cones approach the ray-marched transmittance; images do not depend on the units.

Bounds through the image (``hide_emitters``, albedo <= 1):

- ``ao``: a constant emitter of radiance 1 and a ``cone_phase`` lobe. A pixel is
  ``sum T (1 - att) albedo AO <= 1 - T_eye <= 1`` whenever the AO factor lies in [0, 1].
- ``shadow``: a ``cone_light`` of irradiance 4 pi and an isotropic phase. Its radiance times solid angle
  is ``4 pi * 2 / (1 + cos theta_s)``, so a pixel is ``<= (1 - T_eye) 2 / (1 + cos theta_s)`` whenever the
  shadow factor lies in [0, 1].

Every stress case either renders (finite, bounds hold) or is refused (a ValueError that names the
plugin/parameter): the cases in ``REFUSED`` must be refused, all others must render. The outcomes are
recorded in ``RESULTS``; ``pytest -s tests/test_stress.py`` prints
``stress: N cases, R refused cleanly, F rendered finite`` at the end of the module.
"""
from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers import VOLPATH, config_scene, error_chain, exception_chain as chain, render_with
from slab import slab_scene
FLT_MAX = float(np.finfo(np.float32).max)
PRESETS = ("paper", "improved", "sampled", "accurate")
INTEGRATORS = PRESETS + ("volpath",)
#: float32 resolution of 1 - T (a pixel of a nearly transparent medium cannot be below one ulp of 1)
EPS = 1e-6

#: case id -> "finite" | "refused" | "failed"
RESULTS: dict[str, str] = {}

#: the cases that must be refused; every other case must render. Non-finite or negative grids, extinctions
#: of float32 max (float32 cannot divide them; volpath renders them) and infinite distances, for every preset.
REFUSED = {f"{cid}/{preset}" for preset in PRESETS
           for cid in ("grid-nan", "grid-inf", "grid-neg", f"grid-sigma{FLT_MAX:g}-ao", f"grid-sigma{FLT_MAX:g}-shadow",
                       f"slab-sigma{FLT_MAX:g}-ao", f"slab-sigma{FLT_MAX:g}-shadow", "occlusion_distanceinf",
                       "shadow_distanceinf")}

HYPO = settings(max_examples=6, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


# ---------------------------------------------------------------- scenes


def _T():
    import mitsuba as mi

    return mi.ScalarTransform4d


def sun_factor(half_angle_deg: float) -> float:
    """cone_light: radiance x solid angle / irradiance = 2 (1 - cos) / sin^2 = 2 / (1 + cos)."""
    return 2.0 / (1.0 + math.cos(math.radians(half_angle_deg)))


def lights(model, ha=20.0, sun_ha=2.0, sun_dir=(0.3, -0.2, -1.0)):
    """(phase dict, emitter dicts) of the two lighting models."""
    if model == "ao":
        return {"type": "cone_phase", "half_angle": ha}, {"sky": {"type": "constant", "radiance": 1.0}}
    return {"type": "isotropic"}, {"sun": {"type": "cone_light", "direction": list(sun_dir), "half_angle": sun_ha,
                                           "irradiance": 4 * math.pi}}


def grid_scene(sigma, albedo=1.0, model="ao", res=8, ha=20.0, sun_ha=2.0, centre=(0, 0, 0), size=1.0,
               cam=(0.0, -1.0, 4.0), target=(0.0, 0.0, 0.0), fov=40.0, unit=1.0, filter_type="trilinear"):
    """A (z, y, x) extinction grid (per unit of the grid's own box) filling the cube centre +- size.

    ``size`` may be a 3-vector (box aspect ratio). ``unit``: world units per scene unit; everything
    (box, camera, clip planes) is scaled by it and the extinction divided by it, so the image must not
    change. The camera sits at centre + unit * cam. ``filter_type``: of both grids (``nearest``: piecewise
    constant, so that sigma_s = albedo sigma_t holds between voxel centres too).
    """
    import mitsuba as mi

    T = _T()
    c = np.asarray(centre, float)
    s = np.broadcast_to(np.asarray(size, float), (3,)) * unit
    sig = np.ascontiguousarray(sigma, np.float32)
    alb = albedo if np.isscalar(albedo) else {
        "type": "gridvolume", "grid": mi.VolumeGrid(np.ascontiguousarray(albedo, np.float32)[..., None]),
        "to_world": T().translate((c - s).tolist()) @ T().scale((2 * s).tolist()), "filter_type": filter_type}
    phase, em = lights(model, ha, sun_ha)
    d = {"type": "scene",
         "sensor": {"type": "perspective", "fov": fov, "near_clip": 1e-3 * unit, "far_clip": 1e4 * unit,
                    "to_world": T().look_at(origin=(c + unit * np.asarray(cam)).tolist(),
                                            target=(c + unit * np.asarray(target)).tolist(), up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                    "sampler": {"type": "independent", "sample_count": 1}},
         "box": {"type": "cube", "bsdf": {"type": "null"},
                 "to_world": T().translate(c.tolist()) @ T().scale(s.tolist()),
                 "interior": {"type": "heterogeneous", "scale": 1.0 / unit, "albedo": alb, "phase": phase,
                              "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(sig[..., None]),
                                          "filter_type": filter_type,
                                          "to_world": T().translate((c - s).tolist()) @ T().scale((2 * s).tolist())}}},
         **em}
    return mi.load_dict(d)


SLAB_D, SLAB_FOV = 10.0, 2.0  # slab.slab_scene's head-on camera; the slabs here have albedo 1


def slab_bound(sigma_t, model="ao", sun_ha=2.0):
    """1 - T_eye of the most oblique pixel ray (the smallest path), times the sun factor."""
    cos_max = math.cos(math.radians(SLAB_FOV / 2 * math.sqrt(2)))
    b = -math.expm1(-min(float(sigma_t) * SLAB_D / cos_max, 700.0))
    return b * (sun_factor(sun_ha) if model == "shadow" else 1.0)


def random_grid(shape, seed=1, scale=3.0):
    return (np.random.default_rng(seed).random(shape) * scale).astype(np.float32)


# ---------------------------------------------------------------- rendering and classification


def integrator(name):
    """A gaussian_cone preset, or volpath as the single-scattering ground truth (emitters hidden)."""
    return VOLPATH if name == "volpath" else {"type": "gaussian_cone", "preset": name, "hide_emitters": True}


def clean_refusal(exc, must_name=None) -> str | None:
    """The message if ``exc`` (or what Mitsuba wrapped in it) is a ValueError that names what it refuses.

    Mitsuba wraps a plugin's exception in a RuntimeError (mi.render: as the cause; mi.load_dict: as text,
    'ValueError: ...'). Clean: a ValueError (subclass) whose message starts with a 'name:' prefix (plugin,
    file or parameter) and, with ``must_name``, mentions that parameter.
    """
    msgs = [str(e) for e in chain(exc) if isinstance(e, ValueError)]
    for e in chain(exc):
        msgs += [m.group(2) for m in re.finditer(r"(\w*(?:ValueError|SceneError|ConfigError)): (.+)", str(e))]
    for m in msgs:
        if re.match(r"^[\w.()\[\]/ '-]+:", m.strip()) and (must_name is None or must_name in m):
            return m
    return None


def run_case(case_id, build, name, bound, spp=1, must_name=None, **params):
    """Render a stress case: refused cleanly if it is in REFUSED, else finite, >= 0 and <= bound (+EPS).
    Records the outcome.

    Returns ("finite", image) or ("refused", message).
    """
    RESULTS[case_id] = "failed"
    try:
        img = render_with(integrator(name), build(), spp=spp, **params)
    except Exception as e:  # noqa: BLE001 - classified below
        msg = clean_refusal(e, must_name)
        assert msg, f"{case_id}: neither rendered nor refused cleanly: " + " <- ".join(
            f"{type(x).__name__}: {str(x)[:300]}" for x in chain(e))
        assert case_id in REFUSED, f"{case_id}: refused, but it should render: {msg}"
        RESULTS[case_id] = "refused"
        return "refused", msg
    assert case_id not in REFUSED, f"{case_id}: rendered, but it should be refused"
    assert np.all(np.isfinite(img)), f"{case_id}: {int(np.sum(~np.isfinite(img)))} non-finite values"
    assert img.min() >= 0, f"{case_id}: negative radiance {img.min()}"
    if bound is not None:
        # volpath is an estimate: its pixels stay below the bound only on average
        top = img.mean() if name == "volpath" else img.max()
        slack = 0.1 * bound if name == "volpath" else 0.0
        assert top <= bound + slack + EPS, f"{case_id}: {top} exceeds the bound {bound}"
    RESULTS[case_id] = "finite"
    return "finite", img


def cases(items, names=INTEGRATORS):
    """pytest params (id, builder, integrator, bound, extra) for each item and integrator."""
    return [pytest.param(f"{cid}/{n}", build, n, bound, extra, id=f"{cid}-{n}")
            for cid, build, bound, extra in items for n in names]


# ---------------------------------------------------------------- 1. stress cases

EXTINCTION = [(f"slab-sigma{s:g}-{m}", (lambda s=s, m=m: slab_scene(s, SLAB_D, 1.0, m)), slab_bound(s, m), {})
              for s in (0.0, 1e-8, 1e6, FLT_MAX) for m in ("ao", "shadow")]
EXTINCTION += [(f"grid-sigma{s:g}-{m}", (lambda s=s, m=m: grid_scene(random_grid((5, 6, 7), scale=s), model=m)),
                1.0 if m == "ao" else sun_factor(2.0), {}) for s in (FLT_MAX,) for m in ("ao", "shadow")]


@pytest.mark.parametrize("cid,build,name,bound,extra", cases(EXTINCTION))
def test_extinction_extremes(cid, build, name, bound, extra):
    run_case(cid, build, name, bound, **extra)


_TF_OPAQUE = {"kind": "opacity", "values": [0, 60, 255], "alpha": [0.0, 1.0, 1.0], "color": [0.8, 0.8, 0.8]}
OPACITY_ONE = [(f"engine-alpha1-{m}", (lambda m=m: config_scene("engine", res=8, volume={"resample": [16, 16, 8]},
                                                                  transfer=_TF_OPAQUE, lighting={"model": m})),
                0.8 * (1.0 if m == "ao" else sun_factor(2.0)), {}) for m in ("ao", "shadow")]


@pytest.mark.parametrize("cid,build,name,bound,extra", cases(OPACITY_ONE))
def test_opacity_one_in_transfer_function(cid, build, name, bound, extra):
    run_case(cid, build, name, bound, **extra)


def _bad_grid(kind):
    g = random_grid((4, 5, 6))
    g[2, 3, 1] = {"nan": np.nan, "inf": np.inf, "neg": -0.5}[kind]  # first bad voxel (x, y, z) = (1, 3, 2)
    return g


BAD_GRIDS = [(f"grid-{k}", (lambda k=k: grid_scene(_bad_grid(k))), 1.0, {}) for k in ("nan", "inf", "neg")]


@pytest.mark.parametrize("cid,build,name,bound,extra", cases(BAD_GRIDS, names=PRESETS))
def test_nan_inf_negative_grid_refused_naming_the_voxel(cid, build, name, bound, extra):
    """A Mitsuba grid given directly (XML / dict): gaussian_cone refuses it and names the first bad voxel."""
    outcome, msg = run_case(cid, build, name, bound, **extra)
    assert outcome == "refused" and "(1, 3, 2)" in msg, msg


@pytest.mark.parametrize("kind", ["nan", "inf", "neg"])
def test_nan_inf_negative_grids_refused_by_scene_dict(kind):
    """volcone.scene.scene_dict(grids=...) checks caller-given grids before Mitsuba sees them."""
    from volcone.config import load_config
    from volcone.scene import scene_dict

    cid = f"scene_dict-{kind}"
    RESULTS[cid] = "failed"
    sig = _bad_grid(kind)
    with pytest.raises(ValueError, match=r"sigma_t.*\(x, y, z\) = \(1, 3, 2\)") as e:
        scene_dict(load_config("engine"), grids=(sig, np.ones(sig.shape + (3,), np.float32), (1.0, 1.0, 1.0)))
    assert "finite" in str(e.value)
    RESULTS[cid] = "refused"


ANGLES = [(f"ao-half{a:g}", (lambda a=a: grid_scene(random_grid((5, 6, 7)), ha=a)), 1.0, {})
          for a in (0.05, 0.5, 89.9)]
ANGLES += [(f"sun-half{a:g}", (lambda a=a: grid_scene(random_grid((5, 6, 7)), model="shadow", sun_ha=a)),
            sun_factor(a), {}) for a in (0.0, 1e-3, 60.0, 89.9)]


@pytest.mark.parametrize("cid,build,name,bound,extra", cases(
    ANGLES))
def test_half_angles_near_0_and_90(cid, build, name, bound, extra):
    run_case(cid, build, name, bound, **extra)


DISTANCES = [(f"{p}{d:g}", (lambda m=m: grid_scene(random_grid((5, 6, 7)), model=m)),
              1.0 if m == "ao" else sun_factor(2.0), {p: d, "must_name": p})
             for p, m in (("occlusion_distance", "ao"), ("shadow_distance", "shadow")) for d in (0.0, math.inf)]


@pytest.mark.parametrize("cid,build,name,bound,extra", cases(
    DISTANCES, names=PRESETS))
def test_occlusion_distance_zero_and_inf(cid, build, name, bound, extra):
    run_case(cid, build, name, bound, **extra)


SHAPES = [(f"grid-{x}x{y}x{z}", (lambda x=x, y=y, z=z: grid_scene(random_grid((z, y, x)))), 1.0, {})
          for x, y, z in ((1, 1, 1), (2, 2, 2), (1, 8, 8), (8, 8, 1), (7, 13, 5), (64, 2, 2), (1, 1, 64))]
SHAPES += [("box-aspect-16x1x0.06", lambda: grid_scene(random_grid((2, 4, 32)), size=(16.0, 1.0, 0.0625),
                                                       cam=(0.0, -0.5, 6.0)), 1.0, {})]


@pytest.mark.parametrize("cid,build,name,bound,extra", cases(SHAPES, names=PRESETS))
def test_degenerate_and_odd_volume_shapes(cid, build, name, bound, extra):
    run_case(cid, build, name, bound, **extra)


ANISO = [("vis_male-16x16x8", lambda: config_scene("vis_male", res=8, volume={"resample": [8, 16, 16]}), 1.0, {}),
         ("engine-spacing-1x1x16", lambda: config_scene("engine", res=8, volume={"resample": [16, 16, 8],
                                                                                 "spacing": [1, 1, 16]},
                                                         lighting={"model": "ao"}), 1.0, {})]  # blue albedo 1


@pytest.mark.parametrize("cid,build,name,bound,extra", cases(ANISO, names=PRESETS))
def test_anisotropic_spacing(cid, build, name, bound, extra):
    run_case(cid, build, name, bound, **extra)


UNITS = [("box-at-1e5", lambda: grid_scene(random_grid((5, 6, 7)), centre=(1e5, 0, 0)), 1.0, {}),
         ("box-scaled-1e-3", lambda: grid_scene(random_grid((5, 6, 7)), unit=1e-3), 1.0, {}),
         ("camera-inside", lambda: grid_scene(random_grid((5, 6, 7)), cam=(0.2, 0.1, 0.3), target=(0, 0, -1),
                                              fov=90.0), 1.0, {}),
         ("camera-on-face", lambda: grid_scene(random_grid((5, 6, 7)), cam=(0.0, 0.0, 1.0), target=(0, 0, -1),
                                               fov=90.0), 1.0, {})]


@pytest.mark.parametrize("cid,build,name,bound,extra", cases(UNITS, names=PRESETS))
def test_units_position_and_camera_inside(cid, build, name, bound, extra):
    run_case(cid, build, name, bound, **extra)


def grazing_rays():
    """Rays along faces, edges and face diagonals, through and touching corners, from inside and on faces,
    axis-aligned (1/0 in the slab test) and nearly so, of the cube [-1, 1]^3: origins, directions (n, 3)."""
    s2, s3 = 1 / math.sqrt(2), 1 / math.sqrt(3)
    rays = [((-3, 0, 1), (1, 0, 0)), ((-3, 1, 1), (1, 0, 0)), ((-3, -1, -1), (1, 0, 0)), ((-3, 0.5, -1), (1, 0, 0)),
            ((0, 2, 1), (s2, -s2, 0)), ((-2, -2, 1), (s2, s2, 0)), ((-3, -3, -3), (s3, s3, s3)),
            ((3, 3, 3), (-s3, -s3, -s3)), ((1, 1, 1), (-s3, -s3, -s3)), ((1, 1, 1), (s3, s3, s3)),
            ((-1, -1, -1), (0, 0, 1)), ((0, 0, 1), (0, 0, -1)), ((0, 0, 1), (0, 0, 1)), ((0, 0, 0), (1, 0, 0)),
            ((1, 0, 0), (0, 1, 0)), ((-3, 1 + 1e-7, 0), (1, 0, 0)), ((-3, 1 - 1e-7, 0), (1, 0, 0)),
            ((0, 0, 5), (1e-30, 0, -1)), ((0, 0, 5), (0, 0, -1)), ((-1, -1, 5), (0, 0, -1))]
    o = np.array([r[0] for r in rays], float)
    d = np.array([r[1] for r in rays], float)
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.parametrize("model", ["ao", "shadow"])
@pytest.mark.parametrize("preset", PRESETS)
def test_rays_grazing_edges_and_corners(preset, model):
    """integrator.sample on crafted rays: finite and bounded; with the sky visible still <= 1 (AO model)."""
    import mitsuba as mi

    cid = f"grazing-rays-{model}/{preset}"
    RESULTS[cid] = "failed"
    scene = grid_scene(random_grid((5, 6, 7)), model=model)
    o, d = grazing_rays()
    for hide in (True, False):
        integ = mi.load_dict({"type": "gaussian_cone", "preset": preset, "hide_emitters": hide})
        sampler = mi.load_dict({"type": "independent"})
        sampler.seed(0, len(o))
        ray = mi.Ray3f(mi.Point3f(*(mi.Float(o[:, k]) for k in range(3))),
                       mi.Vector3f(*(mi.Float(d[:, k]) for k in range(3))))
        L = np.array(integ.sample(scene, sampler, ray)[0], np.float64)
        bound = 1.0 if model == "ao" else sun_factor(2.0)
        assert np.all(np.isfinite(L)) and L.min() >= 0 and L.max() <= bound + EPS, (hide, L)
        if not hide and model == "ao":
            # a ray that touches the box in one edge point sees the sky unattenuated
            assert L[:, 4] == pytest.approx(1.0, abs=1e-6)
    RESULTS[cid] = "finite"


# ---------------------------------------------------------------- known wrong results at the extremes


@pytest.mark.parametrize("preset", PRESETS)
def test_opaque_slab_is_not_black(preset):
    """Closed form of an opaque slab (sigma_t -> inf, albedo 1): int e^{-s} e^{-s/cos} ~ 0.49 at 20 deg.

    Measured at 16 spp, sigma_t = 1e6: paper 0.91, improved 0.36, accurate 0.36 (improved was 0.0 before it
    shaded at the expected scattering depth: the near field then started deeper than the mean free path).
    """
    v = render_with(integrator(preset), slab_scene(1e6, SLAB_D, 1.0, "ao"), spp=16).mean()
    assert 0.25 < v <= 1.0, v


@pytest.mark.parametrize("preset", PRESETS)
def test_largest_float32_extinction_renders_like_any_opaque_slab(preset):
    """1e30 renders like an opaque slab; beyond (float32 cannot divide such values) it is refused by name."""
    opaque = render_with(integrator(preset), slab_scene(1e30, SLAB_D, 1.0, "ao"), spp=16).mean()
    assert opaque > 0.25, opaque
    with pytest.raises(Exception) as e:
        render_with(integrator(preset), slab_scene(FLT_MAX, SLAB_D, 1.0, "ao"), spp=16)
    assert "sigma_t reaches" in error_chain(e.value) and "accepted" in error_chain(e.value)


# ---------------------------------------------------------------- 2. properties


@HYPO
@given(seed=st.integers(0, 2**16), extra=st.floats(0.05, 20.0), frac=st.floats(0.1, 1.0),
       preset=st.sampled_from(["paper", "improved"]), model=st.sampled_from(["ao", "shadow"]))
def test_adding_absorbing_density_never_brightens(seed, extra, frac, preset, model):
    """sigma_t -> sigma_t + delta (delta >= 0 absorbs only: sigma_s kept, albedo = sigma_s / sigma_t').

    Pixel by pixel for the presets that light every primary step (the same seed draws the same jitter);
    nearest-neighbour grids, since the product of two trilinear interpolants is not the interpolant of
    the products.
    """
    rng = np.random.default_rng(seed)
    sig = random_grid((5, 6, 7), seed)
    albedo = rng.uniform(0.2, 1.0, sig.shape).astype(np.float32)
    add = (extra * rng.random(sig.shape) * (rng.random(sig.shape) < frac)).astype(np.float32)
    sig2 = sig + add
    albedo2 = (albedo * sig / np.maximum(sig2, 1e-30)).astype(np.float32)
    a = render_with(integrator(preset), grid_scene(sig, albedo, model, filter_type="nearest"), spp=2, seed=7)
    b = render_with(integrator(preset), grid_scene(sig2, albedo2, model, filter_type="nearest"), spp=2, seed=7)
    assert np.all(b <= a + 1e-5 + 1e-5 * a), float(np.max(b - a))


#: measured largest per-pixel increase over 16 distances in (0, 4]: paper 6e-8, improved 2.3e-4, accurate 6.4e-4
#: (the near field is clipped to the cone length, which moves its steps and the first Gaussian sample)
MONOTONE_TOL = 2e-3


@HYPO
@given(d1=st.floats(1e-3, 4.0), r=st.floats(1.0, 4.0), preset=st.sampled_from(PRESETS))
def test_ao_never_increases_with_the_occlusion_distance(d1, r, preset):
    scene = grid_scene(random_grid((5, 6, 7)))
    near = render_with(integrator(preset), scene, spp=2, seed=3, occlusion_distance=d1)
    far = render_with(integrator(preset), scene, spp=2, seed=3, occlusion_distance=min(d1 * r, 4.0))
    edge = render_with(integrator(preset), scene, spp=2, seed=3)  # negative default: to the box edge (diagonal 3.46)
    assert np.all(far <= near + MONOTONE_TOL), float(np.max(far - near))
    assert np.all(edge <= far + MONOTONE_TOL), float(np.max(edge - far))


@pytest.mark.parametrize("preset", PRESETS)
def test_zero_occlusion_distance_means_no_occlusion(preset):
    scene = grid_scene(random_grid((5, 6, 7)))
    zero = render_with(integrator(preset), scene, spp=2, seed=3, occlusion_distance=0.0)
    tiny = render_with(integrator(preset), scene, spp=2, seed=3, occlusion_distance=1e-4)
    assert tiny.max() > 0.1 and np.all(zero >= tiny - MONOTONE_TOL)


@pytest.mark.parametrize("name", INTEGRATORS)
def test_fixed_seed_gives_the_same_image_twice(name):
    """Fresh integrator objects and a freshly loaded scene: bitwise equal; another seed differs."""
    a = render_with(integrator(name), grid_scene(random_grid((5, 6, 7))), spp=4, seed=11)
    b = render_with(integrator(name), grid_scene(random_grid((5, 6, 7))), spp=4, seed=11)
    c = render_with(integrator(name), grid_scene(random_grid((5, 6, 7))), spp=4, seed=12)
    np.testing.assert_array_equal(a, b)
    assert np.all(np.isfinite(a)) and a.max() > 0
    assert not np.array_equal(a, c)


# -- thin cones: the limit theta -> 0 in a smooth medium

LIM_D, LIM_W, LIM_NZ = 100.0, 200.0, 32  # slab thickness, lateral half-width (world units), voxels along z


def _limit_profile():
    zc = (np.arange(LIM_NZ) + 0.5) / LIM_NZ
    return (0.01 + 0.04 * np.sin(np.pi * zc) ** 2).astype(np.float32)  # per world unit, smooth along z only


def limit_scene(half_angle, res=8):
    """sigma(z) smooth, constant laterally; an orthographic camera looks down -z at the centre."""
    import mitsuba as mi

    T = _T()
    sig = np.ascontiguousarray(np.broadcast_to(_limit_profile()[:, None, None], (LIM_NZ, 2, 2)))
    return mi.load_dict({
        "type": "scene",
        "sensor": {"type": "orthographic",
                   "to_world": T().look_at(origin=[0, 0, LIM_D], target=[0, 0, 0], up=[0, 1, 0]) @ T().scale([5, 5, 1]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent"}},
        "box": {"type": "cube", "bsdf": {"type": "null"}, "to_world": T().scale([LIM_W, LIM_W, LIM_D / 2]),
                "interior": {"type": "heterogeneous", "albedo": 1.0,
                             "phase": {"type": "cone_phase", "half_angle": half_angle},
                             "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(sig[..., None]),
                                         "to_world": T().translate([-LIM_W, -LIM_W, -LIM_D / 2])
                                         @ T().scale([2 * LIM_W, 2 * LIM_W, LIM_D])}}},
        "sky": {"type": "constant", "radiance": 1.0}})


def ray_marched_limit() -> float:
    """theta -> 0: the AO cone toward the eye becomes the primary ray itself, so I_0 = int sigma_s T(s)^2 ds.

    sigma(z) is the gridvolume's linear interpolation between voxel centres (clamped at the ends).
    """
    prof = _limit_profile().astype(np.float64)
    z = np.linspace(0.0, 1.0, 200001)  # local z of the box, camera side at 1
    u = np.clip(z * LIM_NZ - 0.5, 0, LIM_NZ - 1)
    i0 = np.floor(u).astype(int)
    i1 = np.minimum(i0 + 1, LIM_NZ - 1)
    sig = prof[i0] * (1 - (u - i0)) + prof[i1] * (u - i0)
    s, sig = (1 - z)[::-1] * LIM_D, sig[::-1]
    tau = np.concatenate([[0.0], np.cumsum(0.5 * (sig[1:] + sig[:-1]) * np.diff(s))])
    return float(np.trapezoid(sig * np.exp(-2 * tau), s))


#: measured (8x8, 32 spp) ratio to I_0 at 20, 5, 2, 1, 0.5 deg: paper 1.202, 1.083, 1.042, 1.036, 1.034 (the 4/pi
#: amplitude and the level-0 blur remain); improved 1.020, 1.000, 1.000, 1.000, 1.000 (the near field covers
#: the whole thin cone: exactly the ray march); accurate 0.982, 1.003, 1.003, 1.003, 1.003 (sampling noise)
LIMIT_TOL = {"paper": 0.05, "improved": 0.005, "sampled": 0.01, "accurate": 0.01}


@pytest.mark.slow
@pytest.mark.parametrize("preset", PRESETS)
def test_thin_cones_approach_the_ray_marched_transmittance(preset):
    i0 = ray_marched_limit()
    ratios = {ha: render_with(integrator(preset), limit_scene(ha), spp=32).mean() / i0 for ha in (20.0, 2.0, 0.5)}
    print(f"\nhalf-angle limit, {preset}: I/I_0 = " + ", ".join(f"{ha:g} deg {r:.4f}" for ha, r in ratios.items()))
    assert abs(ratios[0.5] - 1) < LIMIT_TOL[preset]
    assert abs(ratios[0.5] - ratios[2.0]) < 0.01  # converged
    assert abs(ratios[0.5] - 1) <= abs(ratios[20.0] - 1) + 0.005  # and approached, not left


@pytest.mark.parametrize("preset", PRESETS)
def test_very_thin_cones_keep_the_limit(preset):
    ratio = render_with(integrator(preset), limit_scene(0.1), spp=32).mean() / ray_marched_limit()
    assert abs(ratio - 1) < LIMIT_TOL[preset] + 0.01, ratio


# -- units and position


def _same_image(a, b, rel=3e-3, atol=0.01):
    assert np.all(np.isfinite(b)) and abs(b.mean() / a.mean() - 1) < rel and np.max(np.abs(a - b)) < atol, \
        (a.mean(), b.mean(), float(np.max(np.abs(a - b))))


@pytest.mark.parametrize("unit,model", [(1e-3, "ao"), (1e3, "shadow")])
@pytest.mark.parametrize("preset", PRESETS)
def test_image_does_not_depend_on_the_units(preset, unit, model):
    """Box x unit, extinction / unit, camera and clip planes x unit: the same image (every preset filters
    the opacity of one base voxel; the paper's per-world-unit opacity is ``opacity_length=unit``).

    Measured mean change: improved <= 8.8e-4 (AO; its opacity pyramid is slightly unit dependent too),
    accurate <= 3e-7.
    """
    sig = random_grid((5, 6, 7))
    a = render_with(integrator(preset), grid_scene(sig, model=model, res=16), spp=4)
    b = render_with(integrator(preset), grid_scene(sig, model=model, res=16, unit=unit), spp=4)
    _same_image(a, b)


@pytest.mark.parametrize("unit", [1e-3, 1e3])
def test_per_unit_opacity_depends_on_the_units(unit):
    """``opacity_length=unit`` (the paper's alpha per world unit) is kept as an option: it is unit dependent."""
    sig = random_grid((5, 6, 7))
    integ = {**integrator("paper"), "opacity_length": "unit"}
    a = render_with(integ, grid_scene(sig, model="ao", res=16), spp=4)
    b = render_with(integ, grid_scene(sig, model="ao", res=16, unit=unit), spp=4)
    assert abs(b.mean() / a.mean() - 1) > 0.02, (a.mean(), b.mean())


@pytest.mark.parametrize("preset", PRESETS)
def test_image_does_not_depend_on_the_position(preset):
    sig = random_grid((5, 6, 7))
    a = render_with(integrator(preset), grid_scene(sig, res=16), spp=4)
    b = render_with(integrator(preset), grid_scene(sig, res=16, centre=(1e5, 0.0, 0.0)), spp=4)
    _same_image(a, b, rel=0.01, atol=0.05)


# ---------------------------------------------------------------- 4. counts


@pytest.fixture(scope="module", autouse=True)
def print_counts():
    """After the module: the counts of the stress cases that ran (shown with ``pytest -s``)."""
    yield
    n = len(RESULTS)
    refused = sum(v == "refused" for v in RESULTS.values())
    finite = sum(v == "finite" for v in RESULTS.values())
    failed = sorted(k for k, v in RESULTS.items() if v == "failed")
    print(f"\nstress: {n} cases, {refused} refused cleanly, {finite} rendered finite"
          + (f"; {len(failed)} failed: {', '.join(failed)}" if failed else ""))
