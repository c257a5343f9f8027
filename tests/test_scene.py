"""Config -> Mitsuba scene (volcone.scene): the scene dict per lighting model, the medium's box and grids,
the camera pose, and the XML + .vol export, which must render exactly like the dict scene."""
import math
import xml.etree.ElementTree as ET

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from volcone.config import ConfigError, load_config
from volcone.scene import camera_pose, integrator_option, medium_grids, scene_dict, write_scene_xml
from volcone.volumes import catalog, read_vol

RES = (16, 16)
MODELS = ("ao", "shadow", "both")


def small(name="vis_male", **tables):
    """A real config on a small grid (vis_male: 128x256x256 voxels / 8, anisotropic spacing)."""
    tables = {"volume": {"downsample": 8}, **tables}
    tables["camera"] = {"resolution": list(RES), **tables.get("camera", {})}
    return load_config(name).replace(**tables)


def kind(obj) -> str:
    """The plugin class: Python plugins report their base class in class_name(), C++ ones their own."""
    name = obj.class_name()
    return type(obj).__name__ if name in ("Emitter", "PhaseFunction", "Integrator", "SamplingIntegrator") else name


def world_of(dataset: str) -> np.ndarray:
    """dims x spacing (x, y, z) straight from catalog.json."""
    e = catalog()[dataset]
    return np.array(e["dims_xyz"], float) * np.array(e["spacing_xyz"], float)


# ---------------------------------------------------------------- scene dict


@pytest.mark.parametrize("model", MODELS)
def test_scene_dict_plugins(model):
    cfg = small(lighting={"model": model, "cone_weight": 0.3, "ambient": 0.7, "sun_irradiance": 2.5,
                          "sun_direction": [1.0, -2.0, -2.0], "ao_half_angle": 25.0},
                cone={"split": 7})
    scene = mi.load_dict(scene_dict(cfg, spp=3, resolution=RES))
    med = scene.shapes()[0].interior_medium()
    phase = med.phase_function()
    params = mi.traverse(scene)
    emitters = sorted(kind(e) for e in scene.emitters())
    assert kind(med) == "HeterogeneousMedium"
    assert kind(scene.shapes()[0]) == "Cube" and len(scene.shapes()) == 1

    if model == "ao":
        assert kind(phase) == "ConePhaseFunction"
        assert params["volume.interior_medium.phase_function.half_angle"] == pytest.approx(25.0)
        assert emitters == ["ConstantBackgroundEmitter"]
    elif model == "shadow":
        assert kind(phase) == "IsotropicPhaseFunction"
        assert emitters == ["ConeLight"]
    else:
        assert kind(phase) == "BlendPhaseFunction"
        # Mitsuba's blendphase: f = (1 - weight) phase_0 + weight phase_1; phase_0 is the cone lobe
        assert params["volume.interior_medium.phase_function.weight.value.value"][0] == pytest.approx(0.7)
        assert params["volume.interior_medium.phase_function.phase_0.half_angle"] == pytest.approx(25.0)
        assert emitters == ["ConeLight", "ConstantBackgroundEmitter"]
    if model != "shadow":
        assert np.allclose(np.array(params["ambient.radiance.value"]).ravel(), 0.7)
    if model != "ao":
        assert np.allclose(np.array(params["sun.direction"]).ravel(), [1 / 3, -2 / 3, -2 / 3], atol=1e-6)
        assert np.allclose(np.array(params["sun.irradiance"]).ravel(), 2.5)
        assert params["sun.half_angle"] == pytest.approx(cfg.lighting["sun_half_angle"])

    sensor = scene.sensors()[0]
    assert tuple(sensor.film().size()) == RES
    assert sensor.sampler().sample_count() == 3
    integ = scene.integrator()
    assert type(integ).__name__ == "GaussianConeIntegrator" and integrator_option(integ, "split") == 7
    assert integ.hide_emitters is True


def test_scene_dict_integrator_choices():
    cfg = small()
    d = scene_dict(cfg, resolution=RES, integrator="volpath")
    assert d["integrator"] == {"type": "volpath", "hide_emitters": True, "max_depth": 2}
    assert "integrator" not in scene_dict(cfg, resolution=RES, integrator=None)
    # resolution defaults to the config's
    d = scene_dict(cfg.replace(camera={"resolution": [24, 8]}), integrator=None)
    assert (d["sensor"]["film"]["width"], d["sensor"]["film"]["height"]) == (24, 8)


def test_a_point_light_instead_of_the_sun(tmp_path):
    """``[lighting] point_light``: a ``point`` emitter that many box radii from the box's centre, lighting the
    centre with ``sun_irradiance``; written to XML it renders as the dict scene does; gaussian_cone traces it."""
    cfg = small(lighting={"model": "shadow", "point_light": [1.0, -2.0, 2.0], "sun_irradiance": 3.0})
    d = scene_dict(cfg, resolution=RES)
    assert d["sun"]["type"] == "point"
    radius = 0.5 * float(np.linalg.norm(world_of("vis_male")))
    pos = np.array(d["sun"]["to_world"].matrix, float).reshape(4, 4)[:3, 3]
    assert np.allclose(pos, np.array([1.0, -2.0, 2.0]) * radius)
    assert d["sun"]["intensity"]["value"][0] == pytest.approx(3.0 * 9.0 * radius ** 2)
    path = write_scene_xml(cfg, tmp_path / "pt", spp=2, resolution=RES, integrator="volpath")
    a, b = render(mi.load_file(str(path))), render(mi.load_dict(scene_dict(cfg, spp=2, resolution=RES,
                                                                          integrator="volpath")))
    assert a.max() > 0 and np.allclose(a, b)
    img = np.array(mi.render(mi.load_dict(scene_dict(cfg, spp=4, resolution=RES)), spp=4))
    assert np.all(np.isfinite(img)) and img.max() > 0
    with pytest.raises(ConfigError, match=r"point_light.*centre"):
        small(lighting={"point_light": [0, 0, 0]})
    # a key added after the committed references: left out of their key at its default, part of it when set
    from volcone.reference.harness import reference_payload

    assert "point_light" not in reference_payload(small(), RES)["lighting"]
    assert reference_payload(cfg, RES)["lighting"]["point_light"] == [1.0, -2.0, 2.0]


def test_no_emitter_when_switched_off():
    d = scene_dict(small(lighting={"model": "both", "ambient": 0.0, "sun_irradiance": 0.0}), resolution=RES)
    assert "ambient" not in d and "sun" not in d


# ---------------------------------------------------------------- the medium's box and grids


@pytest.mark.parametrize("name,volume", [
    ("vis_male", {"downsample": 8}),            # 16 x 32 x 32, spacing 8 x (1.578, 0.996, 1.008)
    ("vis_male", {"resample": [16, 16, 8]}),    # anisotropic voxels; the world size is kept
    ("engine", {"resample": [16, 16, 8]}),
])
def test_medium_box_is_world_size_centred(name, volume):
    cfg = load_config(name).replace(volume=volume)
    world = world_of(cfg.volume["dataset"])
    sigma_t, albedo, world_size = medium_grids(cfg)
    assert np.allclose(world_size, world, rtol=1e-6)

    scene = mi.load_dict(scene_dict(cfg, resolution=RES, integrator=None))
    shape = scene.shapes()[0]
    bbox = shape.bbox()
    assert np.allclose(np.array(bbox.min).ravel(), -world / 2, rtol=1e-5)
    assert np.allclose(np.array(bbox.max).ravel(), world / 2, rtol=1e-5)
    # the medium's own box (its sigma_t grid's): shoot a ray along each axis through the centre
    med = shape.interior_medium()
    for axis in range(3):
        d = np.zeros(3)
        d[axis] = 1.0
        far = 10.0 * world.max()
        ray = mi.Ray3f(mi.Point3f(*(-far * d).tolist()), mi.Vector3f(*d.tolist()))
        hit, mint, maxt = med.intersect_aabb(ray)
        assert bool(hit[0])
        assert float(maxt[0]) - float(mint[0]) == pytest.approx(world[axis], rel=1e-5)
        assert 0.5 * (float(mint[0]) + float(maxt[0])) == pytest.approx(far, rel=1e-6)
    # the grid is the resampled volume, x fastest
    dims = (np.array(catalog()[name]["dims_xyz"]) + 7) // 8 if "downsample" in volume else volume["resample"]
    assert sigma_t.shape == tuple(dims[::-1]) and albedo.shape == tuple(dims[::-1]) + (3,)
    grid = np.array(mi.traverse(scene)["volume.interior_medium.sigma_t.data"])
    assert np.array_equal(grid[..., 0], sigma_t)
    assert sigma_t.dtype == np.float32 and np.all(np.isfinite(sigma_t)) and sigma_t.min() >= 0
    assert sigma_t.max() > 0 and 0 <= albedo.min() and albedo.max() <= 1


def test_vis_male_box_is_anisotropic():
    world = np.array(medium_grids(small())[2])
    assert world[0] == pytest.approx(128 * 1.57774, rel=1e-5)
    assert world[1] == pytest.approx(256 * 0.995861, rel=1e-5)
    assert world[2] == pytest.approx(256 * 1.00797, rel=1e-5)


# ---------------------------------------------------------------- camera


@pytest.mark.parametrize("azimuth,elevation,distance,up,target", [
    (30.0, 20.0, 2.4, [0, 0, 1], [0, 0, 0]),
    (-90.0, 10.0, 2.2, [0, 0, 1], [0, 0, 0]),
    (200.0, -45.0, 3.0, [0, 0, 2], [0.1, -0.2, 0.05]),
    (75.0, 60.0, 1.5, [0, 1, 0], [0, 0, 0]),
    (10.0, 5.0, 2.0, [1, 1, 1], [0, 0, 0]),
])
def test_camera_pose(azimuth, elevation, distance, up, target):
    world = [201.95, 254.94, 258.04]
    cfg = small(camera={"azimuth": azimuth, "elevation": elevation, "distance": distance, "up": up,
                        "target": target})
    origin, tgt, up_out = (np.array(v) for v in camera_pose(cfg, world))
    radius = 0.5 * math.sqrt(sum(x * x for x in world))
    up_n = np.array(up, float) / np.linalg.norm(up)
    assert np.allclose(tgt, np.array(target) * radius)
    assert np.allclose(up_out, up_n)
    view = origin - tgt
    assert np.linalg.norm(view) == pytest.approx(distance * radius, rel=1e-12)
    # the elevation is the angle above the plane normal to up
    assert math.degrees(math.asin(np.dot(view, up_n) / np.linalg.norm(view))) == pytest.approx(elevation)
    if up == [0, 0, 1]:  # azimuth counter-clockwise from +x about +z
        assert math.degrees(math.atan2(view[1], view[0])) % 360 == pytest.approx(azimuth % 360)


def test_camera_pose_azimuth_steps_rotate_about_up():
    """Two azimuths 90 degrees apart give perpendicular horizontal view directions, in the right sense."""
    world = [1.0, 2.0, 3.0]
    for up in ([0, 0, 1], [0, 1, 0], [1, 0, 0], [1, 2, 3]):
        up_n = np.array(up, float) / np.linalg.norm(up)
        a, b = (np.array(camera_pose(small(camera={"azimuth": az, "elevation": 0.0, "up": up}), world)[0])
                for az in (40.0, 130.0))
        assert np.dot(a, up_n) == pytest.approx(0, abs=1e-9) and np.dot(a, b) == pytest.approx(0, abs=1e-9)
        assert np.dot(np.cross(a, b), up_n) > 0


def test_sensor_sits_at_camera_pose():
    cfg = small(camera={"azimuth": 50.0, "elevation": 30.0, "distance": 2.5})
    scene = mi.load_dict(scene_dict(cfg, resolution=RES, integrator=None))
    origin, target, _ = camera_pose(cfg, medium_grids(cfg)[2])
    m = np.array(scene.sensors()[0].world_transform().matrix).reshape(4, 4)
    assert np.allclose(m[:3, 3], origin, rtol=1e-5)
    forward = np.array(target) - np.array(origin)
    assert np.allclose(m[:3, 2], forward / np.linalg.norm(forward), atol=1e-5)  # Mitsuba looks along +z


# ---------------------------------------------------------------- XML + .vol


def render(scene, seed=7):
    img = mi.render(scene, seed=seed)
    dr.eval(img)
    return np.array(img)


@pytest.mark.parametrize("model", MODELS)
def test_xml_renders_like_dict(model, tmp_path):
    cfg = small(lighting={"model": model})
    path = write_scene_xml(cfg, tmp_path / "scene", spp=2, resolution=RES, integrator="volpath")
    assert path == tmp_path / "scene" / "scene.xml"
    assert sorted(p.name for p in path.parent.iterdir()) == ["albedo.vol", "scene.xml", "sigma_t.vol"]
    # the grids written are exactly the dict scene's
    sigma_t, albedo, world = medium_grids(cfg)
    s_vol, lo, hi = read_vol(path.parent / "sigma_t.vol")
    a_vol, _, _ = read_vol(path.parent / "albedo.vol")
    assert np.array_equal(s_vol[..., 0], sigma_t) and np.array_equal(a_vol, albedo)
    assert (lo, hi) == ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))

    xml_scene = mi.load_file(str(path))
    dict_scene = mi.load_dict(scene_dict(cfg, spp=2, resolution=RES, integrator="volpath"))
    assert sorted(kind(e) for e in xml_scene.emitters()) == sorted(kind(e) for e in dict_scene.emitters())
    xml_med, dict_med = (s.shapes()[0].interior_medium() for s in (xml_scene, dict_scene))
    assert kind(xml_med.phase_function()) == kind(dict_med.phase_function())
    assert np.array_equal(np.array(xml_scene.bbox().max), np.array(dict_scene.bbox().max))

    a, b = render(xml_scene), render(dict_scene)
    assert a.shape == (RES[1], RES[0], 3)
    assert np.all(np.isfinite(a)) and a.max() > 0
    assert np.allclose(a, b)
    assert not np.allclose(a, render(dict_scene, seed=8))  # the comparison sees a different seed


def test_xml_default_integrator_and_cone_params(tmp_path):
    cfg = small(cone={"split": 7, "step_size": 0.75}, lighting={"model": "both"})
    path = write_scene_xml(cfg, tmp_path, spp=3, resolution=(12, 10))
    text = path.read_text()
    assert '<integrator type="gaussian_cone">' in text
    root = ET.fromstring(text)  # well-formed
    assert root.tag == "scene"
    film = root.find("sensor/film")
    assert {e.get("name"): e.get("value") for e in film.iter("integer")} == {"width": "$resx", "height": "$resy"}
    assert root.find("sensor/sampler/integer").get("value") == "$spp"
    defaults = {e.get("name"): e.get("value") for e in root.findall("default")}
    assert {k: defaults[k] for k in ("resx", "resy", "spp", "split")} == \
        {"resx": "12", "resy": "10", "spp": "3", "split": "7"}
    assert defaults["preset"] == integrator_option(mi.load_dict({"type": "gaussian_cone"}), "preset")  # its own

    scene = mi.load_file(str(path))
    integ = scene.integrator()
    assert type(integ).__name__ == "GaussianConeIntegrator"
    assert integrator_option(integ, "split") == 7 and integrator_option(integ, "step_size") == pytest.approx(0.75)
    assert integrator_option(integ, "hide_emitters") is True
    assert tuple(scene.sensors()[0].film().size()) == (12, 10)
    # the sun direction is normalized and parses as numbers
    sun = [e for e in scene.emitters() if kind(e) == "ConeLight"]
    assert len(sun) == 1
    d = np.array(cfg.lighting["sun_direction"], float)
    assert np.allclose(np.array(mi.traverse(scene)[[k for k in mi.traverse(scene).keys()
                                                    if k.endswith("direction")][0]]).ravel(),
                       d / np.linalg.norm(d), atol=1e-6)


def test_xml_overwrites_atomically(tmp_path):
    cfg = small()
    write_scene_xml(cfg, tmp_path, resolution=RES)
    write_scene_xml(cfg.replace(lighting={"model": "shadow"}), tmp_path, resolution=RES)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["albedo.vol", "scene.xml", "sigma_t.vol"]
    assert 'type="cone_light"' in (tmp_path / "scene.xml").read_text()


def test_xml_refuses_unwritable_parameter(tmp_path):
    with pytest.raises(ConfigError, match="bad_param"):
        write_scene_xml(small(cone={"bad_param": [1, 2]}), tmp_path, resolution=RES)
    assert not (tmp_path / "scene.xml").exists()


def test_sampler_of_the_config_and_of_the_references():
    """Approximations render with the config's sampler (multijitter by default); references always with
    the independent one, and the sampler is not part of a reference's key."""
    from volcone.config import load_config
    from volcone.reference.harness import reference_payload
    from volcone.scene import load_scene

    cfg = load_config("engine").replace(volume={"resample": [8, 8, 4]})
    assert load_scene(cfg, resolution=(4, 4), integrator=None).sensors()[0].sampler().class_name() == \
        "MultijitterSampler"
    ind = cfg.replace(camera={"sampler": "independent"})
    assert load_scene(ind, resolution=(4, 4), integrator=None).sensors()[0].sampler().class_name() == \
        "IndependentSampler"
    assert load_scene(cfg, resolution=(4, 4), integrator=None, sampler="independent").sensors()[0] \
        .sampler().class_name() == "IndependentSampler"
    assert reference_payload(cfg, (4, 4)) == reference_payload(ind, (4, 4))


def test_a_camera_inside_the_box_sees_the_medium(tmp_path):
    """A camera inside the medium's box (a fly-through): the sensor names the medium it is in, as Mitsuba
    requires (without it every estimator's rays start in vacuum and leave the cube: a black image); volpath,
    volpath_grid and gaussian_cone then agree on the mean, the XML renders as the dict does, and the
    reference's cache key tells it from the black image cached before."""
    from volcone.reference.harness import reference_payload

    cfg = small(lighting={"model": "shadow"}, camera={"distance": 0.4, "fov": 70.0})
    d = scene_dict(cfg, resolution=RES, integrator=None)
    assert d["sensor"]["medium"] == {"type": "ref", "id": "medium"} == d["volume"]["interior"]
    assert d["medium"]["type"] == "heterogeneous"
    assert "medium" not in scene_dict(small(), resolution=RES, integrator=None)["sensor"]
    means = {}
    for integ, spp in (("volpath", 1024), ("volpath_grid", 1024), ("gaussian_cone", 64)):
        # independent for volpath, as the references: under multijitter it gives a few NaN pixels here
        sampler = "independent" if integ.startswith("volpath") else None
        scene = mi.load_dict(scene_dict(cfg, spp=spp, resolution=RES, integrator=integ, sampler=sampler))
        means[integ] = float(render(scene).mean())
    assert means["volpath"] > 0.01
    assert means["volpath_grid"] == pytest.approx(means["volpath"], rel=0.03)
    assert means["gaussian_cone"] == pytest.approx(means["volpath"], rel=0.05)
    path = write_scene_xml(cfg, tmp_path / "inside", spp=4, resolution=RES)
    a = render(mi.load_file(str(path)))
    b = render(mi.load_dict(scene_dict(cfg, spp=4, resolution=RES)))
    assert a.max() > 0 and np.allclose(a, b)
    assert reference_payload(cfg, RES)["camera"]["inside_medium"] is True
    assert "inside_medium" not in reference_payload(small(), RES)["camera"]
