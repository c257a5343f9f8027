"""What gaussian_cone skips, caches and does not recompile (issue 4); each skip leaves the image unchanged."""
import math

import numpy as np
import pytest

from helpers import config_scene, render_with

GC = {"type": "gaussian_cone", "hide_emitters": True}  # the integrator of every test here


def _small(name="bonsai", **tables):
    from volcone.config import load_config

    return load_config(name).replace(volume={"downsample": 8}, **tables)


def test_empty_space_leaping_leaves_the_image_unchanged():
    scene = config_scene(_small("engine"))
    a = render_with(GC, scene, empty_space_block=0)
    b = render_with(GC, scene, empty_space_block=8)
    assert a.max() > 0
    np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-6)


def test_no_ao_cones_without_an_ambient_emitter():
    import mitsuba as mi

    cfg = _small("bonsai")
    integ = mi.load_dict({"type": "gaussian_cone", "hide_emitters": True})
    render_with(integ, config_scene(cfg.replace(lighting={"model": "shadow"})))
    assert set(integ.precomputed("tables").specs) == {"sun0"}
    render_with(integ, config_scene(cfg.replace(lighting={"model": "ao"})))
    assert set(integ.precomputed("tables").specs) == {"ao"}


def test_no_shadow_cone_where_the_phase_function_is_zero():
    """cone_phase only sees light within theta_o of the eye: a sun elsewhere adds exactly nothing."""
    cfg = _small("vis_male")
    ao = render_with(GC, config_scene(cfg.replace(lighting={"model": "ao"})))
    both = cfg.replace(lighting={"model": "both", "cone_weight": 1.0})
    np.testing.assert_array_equal(render_with(GC, config_scene(both)), ao)


def test_zero_albedo_does_no_lighting_and_is_black():
    cfg = _small("bonsai").replace(transfer={"color": [0.0, 0.0, 0.0]})
    assert render_with(GC, config_scene(cfg)).max() == 0.0


def test_precomputation_reused_until_its_inputs_change():
    import mitsuba as mi

    cfg = _small("bonsai").replace(lighting={"model": "both"})
    scene = config_scene(cfg)
    integ = mi.load_dict({"type": "gaussian_cone", "hide_emitters": True, "light_cache": 16})
    a = render_with(integ, scene)
    render_with(integ, scene)
    builds = ("pyramid", "tables", "shadow_cache", "ao_cache", "lobes", "alignment")
    assert {k: integ.builds[k] for k in builds} == dict.fromkeys(builds, 1)
    # the camera moves: the shadow cache and the pyramid stay, the AO cache follows the eye
    params = mi.traverse(scene)
    key = [k for k in params.keys() if k.endswith("to_world") and "sensor" in k.lower()][0]
    params[key] = mi.ScalarTransform4f().look_at(origin=[150, 60, 80], target=[0, 0, 0], up=[0, 0, 1])
    params.update()
    b = render_with(integ, scene)
    assert {k: integ.builds[k] for k in builds} == {**dict.fromkeys(builds, 1), "ao_cache": 2}
    assert not np.allclose(a, b)


def test_an_adopted_pyramid_is_used_only_where_its_key_matches():
    """export/adopt hand a pyramid to another integrator of the same scene: not rebuilt there, the same
    image; an integrator with another pyramid mode rebuilds its own."""
    import mitsuba as mi

    scene = config_scene(_small("engine"))
    first = mi.load_dict(GC)
    a = render_with(first, scene)
    second = mi.load_dict(GC)
    second.adopt("pyramid", first.export("pyramid"))
    np.testing.assert_array_equal(render_with(second, scene), a)
    assert "pyramid" not in second.builds
    other = mi.load_dict({**GC, "pyramid_mode": "extinction"})
    other.adopt("pyramid", first.export("pyramid"))
    render_with(other, scene)
    assert other.builds["pyramid"] == 1


@pytest.mark.slow
def test_object_space_cache_approaches_image_space():
    # the camera close enough that the tree fills the 24x24 pixels (at the config's distance 3.2 the cache
    # voxels are larger than its pixels: 0.39 / 0.21)
    scene = config_scene(_small("bonsai").replace(lighting={"model": "both"}, camera={"distance": 2.2}), res=24)
    img = render_with(GC, scene)
    for res, tol in ((32, 0.35), (64, 0.12)):  # measured: 0.282 / 0.083 relative RMS difference
        obj = render_with(GC, scene, light_cache=res)
        rel = np.sqrt(np.mean((obj - img) ** 2)) / img.mean()
        print(f"light_cache {res}: relative RMS difference to image space {rel:.3f}")
        assert rel < tol


def test_no_recompilation_when_a_float_parameter_changes():
    import drjit as dr

    scene = config_scene(_small("bonsai").replace(lighting={"model": "both"}))
    render_with(GC, scene, occlusion_distance=40.0, shadow_distance=60.0)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        render_with(GC, scene, occlusion_distance=55.5, shadow_distance=80.25)
        hist = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert hist and all(k["cache_hit"] for k in hist), [k.get("cache_hit") for k in hist]


def test_emission_absorption_floor_has_no_lighting():
    """EA: in-scattered radiance 1, so a slab gives albedo (1 - e^{-tau d}) exactly (up to the march)."""
    from slab import centre_value, slab_scene

    v = centre_value(render_with(GC, slab_scene(0.2, 10.0, 0.8, "ao", 20.0), emission_absorption=True,
                                 termination=0.0))
    assert v == pytest.approx(0.8 * (1 - math.exp(-2.0)), rel=1e-3)


def test_the_grid_is_read_once_and_again_after_an_update():
    """A warm render does not copy and hash the extinction grid again (0.3-0.7 s for a 256^3 grid); an
    update of sigma_t through mi.traverse (a new Dr.Jit variable) is read, and changes the image."""
    import mitsuba as mi

    scene = config_scene(_small("engine"))
    integ = mi.load_dict(GC)
    a = render_with(integ, scene)
    render_with(integ, scene)
    assert integ.builds["grid"] == 1 and integ.builds["pyramid"] == 1
    params = mi.traverse(scene)
    (key,) = [k for k in params.keys() if k.endswith("sigma_t.data")]
    params[key] = params[key] * 3.0
    params.update()
    b = render_with(integ, scene)
    assert integ.builds["grid"] == 2 and integ.builds["pyramid"] == 2
    assert not np.allclose(a, b)


def test_a_second_render_with_an_envmap_and_a_floor_rebuilds_nothing():
    """The keys of emitters and shapes hash their transforms by value: the prefiltered sky, the surfaces'
    scene and their tables are built once (hashed by address they were rebuilt at every render)."""
    import mitsuba as mi

    from volcone.config import load_config
    from volcone.scene import scene_dict

    d = scene_dict(load_config("engine_floor").replace(volume={"downsample": 8}), spp=2, resolution=(8, 8),
                   integrator=None)
    (sky,) = [k for k, v in d.items() if isinstance(v, dict) and v.get("type") == "constant"]
    d[sky] = {"type": "envmap", "bitmap": mi.Bitmap(np.random.default_rng(1).uniform(0.2, 3, (8, 16, 3))
                                                    .astype(np.float32))}
    scene = mi.load_dict(d)
    integ = mi.load_dict(GC)
    render_with(integ, scene, spp=2)
    render_with(integ, scene, spp=2)
    assert integ.builds["env_surface_sky"] == integ.builds["env_sphere"] == integ.builds["env_sky"] == 1
    assert integ.builds["surface_scene"] == integ.builds["surface_tables"] == 1
