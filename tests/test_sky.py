"""The clear sky image (volcone/sky.py) and a config's ``[lighting] sky = "clear"``."""
from __future__ import annotations

import math

import numpy as np
import pytest

from volcone.config import ConfigError, from_dict
from volcone.sky import clear_sky, sky_to_world, texel_directions

UP = np.array([0.0, 0.0, 1.0])
SUN = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
LUMA = np.array([0.2126, 0.7152, 0.0722])


def test_the_sky_holds_the_sun_s_power_its_mean_radiance_and_a_ground_lit_by_both():
    img = clear_sky(UP, SUN, 256, 128, sky_radiance=2.0, sun_half_angle_deg=1.0, sun_irradiance=10.0)
    d, om = texel_directions(256, 128, sky_to_world(UP))
    Y = img.astype(float) @ LUMA
    near_sun = (d @ SUN) > math.cos(math.radians(3.0))
    th = math.radians(1.0)
    sun_power = (Y * om)[near_sun].sum() - 2.0 * om[near_sun].sum()  # the sky around it is about 2 there
    assert sun_power == pytest.approx(10.0 * 2 * (1 - math.cos(th)) / math.sin(th) ** 2, rel=0.03)
    upper = (d @ UP > 0) & ~near_sun
    assert (Y * om)[upper].sum() / om[upper].sum() == pytest.approx(2.0, rel=0.08)
    ground = Y[d @ UP < -0.05]
    assert np.ptp(ground) < 1e-4 and 0.1 < ground.mean() < 2.0
    zenith, horizon = img[0].mean(0), img[int(0.47 * 128)].mean(0)
    assert zenith[2] > zenith[0] and horizon[0] / horizon[2] > zenith[0] / zenith[2]  # blue above, whiter low


def test_mitsuba_s_envmap_sees_the_sun_where_it_was_put():
    """The map's convention is Mitsuba's: its envmap turned by sky_to_world returns the sun's disk along
    the sun's direction, and volcone's sun finder (env_suns) finds it there with its power."""
    import drjit as dr
    import mitsuba as mi

    from volcone.integrators.env_suns import env_without_suns

    up = np.array([0.0, 1.0, 0.2]) / np.linalg.norm([0.0, 1.0, 0.2])
    sun = np.array([0.6, 0.7, -0.2]) / np.linalg.norm([0.6, 0.7, -0.2])
    img = clear_sky(up, sun, 1024, 512, sun_half_angle_deg=1.0, sun_irradiance=10.0)
    m = np.eye(4)
    m[:3, :3] = sky_to_world(up)
    env = mi.load_dict({"type": "envmap", "bitmap": mi.Bitmap(img), "to_world": mi.ScalarTransform4f(m.tolist())})
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.wi = -mi.Vector3f(*[float(x) for x in sun])
    disk = 10.0 / (math.pi * math.sin(math.radians(1.0)) ** 2)
    assert float(np.array(env.eval(si)).ravel() @ LUMA) == pytest.approx(disk, rel=0.1)
    _, suns = env_without_suns(env)
    assert len(suns) == 1
    assert float(np.dot(suns[0].to_light, sun)) > math.cos(math.radians(0.2))
    assert float(np.asarray(suns[0].power) @ LUMA) == pytest.approx(10.0, rel=0.03)
    assert 0.8 < suns[0].half_angle_deg < 1.3


@pytest.mark.parametrize("change,words", [
    ({"sky": "overcast"}, "accepted: ['constant', 'clear']"),
    ({"sky": "clear", "model": "ao"}, 'model = "both"'),
    ({"sky": "clear", "sun_direction": [0.0, 0.0, 1.0]}, "above the horizon"),
    ({"sky": "clear", "sun_half_angle": 0.0}, "sun_half_angle in (0, 30)"),
    ({"sky": "clear", "point_light": [0.0, 0.0, 2.0]}, "no point_light"),
])
def test_a_bad_sky_is_refused_by_name(change, words):
    li = {"model": "both", "sun_direction": [0.3, 0.2, -1.0], **change}
    with pytest.raises(ConfigError, match=r"lighting.*sky") as e:
        from_dict({"volume": {"dataset": "engine"}, "lighting": li})
    assert words in str(e.value)


def test_a_clear_sky_config_is_an_envmap_in_the_dict_and_in_the_xml(tmp_path):
    import mitsuba as mi

    from volcone.config import load_config
    from volcone.scene import scene_dict, write_scene_xml

    cfg = load_config("bonsai_sky").replace(volume={"downsample": 16})
    d = scene_dict(cfg, spp=1, resolution=(8, 8))
    envs = [v for v in d.values() if isinstance(v, dict) and v.get("type") == "envmap"]
    assert len(envs) == 1 and not [v for v in d.values() if isinstance(v, dict) and v.get("type") == "cone_light"]
    path = write_scene_xml(cfg, tmp_path, spp=1, resolution=(8, 8))
    assert (tmp_path / "ambient.exr").is_file() and 'filename" value="ambient.exr"' in path.read_text()
    a = np.array(mi.render(mi.load_dict(d), spp=1, seed=0))
    b = np.array(mi.render(mi.load_file(str(path)), spp=1, seed=0))
    np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-5)
