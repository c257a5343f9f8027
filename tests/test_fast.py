"""What gaussian_cone skips, caches and does not recompile (issue 4); each skip leaves the image unchanged."""
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))


def _small(name="bonsai", **tables):
    from volcone.config import load_config

    return load_config(name).replace(volume={"downsample": 8}, **tables)


def _scene(cfg, res=16):
    from volcone.scene import load_scene

    return load_scene(cfg, resolution=(res, res), integrator=None)


def _render(scene, integ=None, spp=4, seed=0, **params):
    import mitsuba as mi

    integ = integ or mi.load_dict({"type": "gaussian_cone", "hide_emitters": True, **params})
    return np.array(mi.render(scene, integrator=integ, spp=spp, seed=seed), np.float64)[..., :3]


def test_empty_space_leaping_leaves_the_image_unchanged():
    scene = _scene(_small("engine"))
    a = _render(scene, empty_space_block=0)
    b = _render(scene, empty_space_block=8)
    assert a.max() > 0
    np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-6)


def test_no_ao_cones_without_an_ambient_emitter():
    import mitsuba as mi

    cfg = _small("bonsai")
    integ = mi.load_dict({"type": "gaussian_cone", "hide_emitters": True})
    _render(_scene(cfg.replace(lighting={"model": "shadow"})), integ)
    assert set(integ._caches["tables"][1].specs) == {"sun0"}
    _render(_scene(cfg.replace(lighting={"model": "ao"})), integ)
    assert set(integ._caches["tables"][1].specs) == {"ao"}


def test_no_shadow_cone_where_the_phase_function_is_zero():
    """cone_phase only sees light within theta_o of the eye: a sun elsewhere adds exactly nothing."""
    cfg = _small("vis_male")
    ao = _render(_scene(cfg.replace(lighting={"model": "ao"})))
    both = cfg.replace(lighting={"model": "both", "cone_weight": 1.0})
    np.testing.assert_array_equal(_render(_scene(both)), ao)


def test_zero_albedo_does_no_lighting_and_is_black():
    cfg = _small("bonsai").replace(transfer={"color": [0.0, 0.0, 0.0]})
    assert _render(_scene(cfg)).max() == 0.0


def test_precomputation_reused_until_its_inputs_change():
    import mitsuba as mi

    cfg = _small("bonsai").replace(lighting={"model": "both"})
    scene = _scene(cfg)
    integ = mi.load_dict({"type": "gaussian_cone", "hide_emitters": True, "light_cache": 16})
    a = _render(scene, integ)
    _render(scene, integ)
    assert integ.stats == {"pyramid": 1, "tables": 1, "shadow_cache": 1, "ao_cache": 1}
    # the camera moves: the shadow cache and the pyramid stay, the AO cache follows the eye
    params = mi.traverse(scene)
    key = [k for k in params.keys() if k.endswith("to_world") and "sensor" in k.lower()][0]
    params[key] = mi.ScalarTransform4f().look_at(origin=[150, 60, 80], target=[0, 0, 0], up=[0, 0, 1])
    params.update()
    b = _render(scene, integ)
    assert integ.stats == {"pyramid": 1, "tables": 1, "shadow_cache": 1, "ao_cache": 2}
    assert not np.allclose(a, b)


def test_object_space_cache_approaches_image_space():
    scene = _scene(_small("bonsai").replace(lighting={"model": "both"}), res=24)
    img = _render(scene)
    for res, tol in ((32, 0.35), (64, 0.12)):  # measured: 0.253 / 0.083 relative RMS difference
        obj = _render(scene, light_cache=res)
        rel = np.sqrt(np.mean((obj - img) ** 2)) / img.mean()
        print(f"light_cache {res}: relative RMS difference to image space {rel:.3f}")
        assert rel < tol


def test_no_recompilation_when_a_float_parameter_changes():
    import drjit as dr

    scene = _scene(_small("bonsai").replace(lighting={"model": "both"}))
    _render(scene, occlusion_distance=40.0, shadow_distance=60.0)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        _render(scene, occlusion_distance=55.5, shadow_distance=80.25)
        hist = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert hist and all(k["cache_hit"] for k in hist), [k.get("cache_hit") for k in hist]


def test_emission_absorption_floor_has_no_lighting():
    """EA: in-scattered radiance 1, so a slab gives albedo (1 - e^{-tau d}) exactly (up to the march)."""
    from slab import centre_value, slab_scene

    v = centre_value(_render(slab_scene(0.2, 10.0, 0.8, "ao", 20.0), emission_absorption=True,
                             termination=0.0))
    assert v == pytest.approx(0.8 * (1 - math.exp(-2.0)), rel=1e-3)
