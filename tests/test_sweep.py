"""volcone sweep: scenes drawn from a seed on the unused data sets, scaled to their optical depth; resumable."""
import math
import numpy as np

import pytest


def test_the_sweep_draws_every_unused_data_set_and_none_a_config_uses():
    from volcone.config import list_configs, load_config
    from volcone.reference.sweep import unused_datasets
    from volcone.volumes import catalog

    used = {load_config(c).volume["dataset"] for c in list_configs()} & set(catalog())  # not the procedural ones
    unused = unused_datasets()
    assert unused and not used & set(unused) and set(unused) | used == set(catalog())


def test_a_seed_draws_the_same_scenes_each_scaled_to_its_optical_depth():
    from volcone.reference.bench import max_optical_depth
    from volcone.reference.sweep import DEPTHS, MODELS, draw_configs
    from volcone.scene import medium_grids

    sets = ["marschner_lobb", "fuel", "neghip"]
    a, b, c = draw_configs(7, sets), draw_configs(7, sets), draw_configs(8, sets)
    assert [x.to_dict() for x, _ in a] == [x.to_dict() for x, _ in b]
    assert [x.to_dict() for x, _ in a] != [x.to_dict() for x, _ in c]
    assert [x.lighting["model"] for x, _ in a] == [MODELS[(i + 7) % 3] for i in range(3)]
    assert [x.lighting["model"] for x, _ in c] != [x.lighting["model"] for x, _ in a]  # each seed its own pairs
    for cfg, depth in a:
        assert depth in DEPTHS
        sigma_t, _, world = medium_grids(cfg)
        assert max_optical_depth(sigma_t, world) == pytest.approx(depth, rel=1e-4)


def test_a_sweep_writes_its_rows_and_resumes_without_rendering_again(tmp_path, monkeypatch):
    from volcone.reference import harness
    from volcone.reference.sweep import sweep

    rows = sweep(3, ["marschner_lobb"], res=8, spp_list=(4,), ref_noise=0.2, out=tmp_path, progress=False)
    assert [r["dataset"] for r in rows] == ["marschner_lobb"]
    e = rows[0]["errors"]["4"]
    assert math.isfinite(e["rel_rmse"]) and e["rel_rmse"] >= 0 and abs(e["bias"]) < 1
    assert (tmp_path / "sweep.json").is_file() and "marschner_lobb_s3" in (tmp_path / "sweep.md").read_text()

    def no_render(*a, **k):
        raise AssertionError("a finished scene was rendered again")
    monkeypatch.setattr(harness, "reference_for", no_render)
    again = sweep(3, ["marschner_lobb"], res=8, spp_list=(4,), ref_noise=0.2, out=tmp_path, progress=False)
    assert again == rows
    monkeypatch.undo()  # a sweep of another data set into the folder returns its rows, and keeps the first's
    other = sweep(3, ["neghip"], res=8, spp_list=(4,), ref_noise=0.2, out=tmp_path, progress=False)
    md = (tmp_path / "sweep.md").read_text()
    assert [r["config"] for r in other] == ["neghip_s3"] and "marschner_lobb_s3" in md and "neghip_s3" in md



def test_inside_draws_put_the_camera_in_the_box_and_keep_the_rest():
    """``--inside``: every camera inside its medium's box (whatever the data set's extent, with or without the
    wide draws, whose target it centres), the rest of each scene as drawn without it, and where it writes."""
    from volcone.reference.sweep import draw_configs, results_dir
    from volcone.scene import camera_inside, camera_pose, medium_grids

    sets = ["marschner_lobb", "fuel", "stent", "aneurism"]
    for wide in (False, True):
        plain, inside = draw_configs(9, sets, wide=wide, res=16), draw_configs(9, sets, wide=wide, res=16, inside=True)
        for (a, _), (b, _) in zip(plain, inside):
            assert b.name == a.name.replace("9", "i9") and b.lighting == a.lighting and b.transfer == a.transfer
            world = medium_grids(b)[2]
            assert camera_inside(camera_pose(b, world)[0], [0.5 * x for x in world])
            assert not camera_inside(camera_pose(a, world)[0], [0.5 * x for x in world])
            assert 50.0 <= b.camera["fov"] <= 80.0 and b.camera["target"] == [0.0, 0.0, 0.0]
            assert {k: v for k, v in b.camera.items() if k not in ("distance", "target", "fov")} == \
                   {k: v for k, v in a.camera.items() if k not in ("distance", "target", "fov")}
    assert results_dir(9, wide=True, inside=True).parts[-3:] == ("wide", "inside", "seed9")


def test_wide_draws_keep_the_narrow_ones_and_draw_the_rest_of_a_config():
    from volcone.reference.sweep import ASPECTS, UPS, draw_configs

    sets = ["marschner_lobb", "fuel", "neghip", "tooth", "carp", "stent"]
    narrow, wide = draw_configs(5, sets), draw_configs(5, sets, wide=True, res=40)
    assert [x.to_dict() for x, _ in wide] == [x.to_dict() for x, _ in draw_configs(5, sets, wide=True, res=40)]
    for (n, dn), (w, dw) in zip(narrow, wide):
        assert dn == dw and w.name == n.name.replace("_s5", "_w5")
        assert w.volume == n.volume and w.transfer == n.transfer and w.cone == n.cone
        for k in ("model", "ao_half_angle", "sun_half_angle", "sun_direction"):
            assert w.lighting[k] == n.lighting[k]
        assert w.camera["azimuth"] == n.camera["azimuth"] and w.camera["fov"] == n.camera["fov"]
        width, height = w.camera["resolution"]
        assert max(width, height) == 40 and any(abs(width / height - a) < 0.03 for a in ASPECTS)
        assert w.camera["up"] in UPS and w.camera["sampler"] in ("multijitter", "independent")
        assert 1.3 <= w.camera["distance"] <= 3.0 and max(abs(x) for x in w.camera["target"]) <= 0.2
        assert 0.2 <= w.lighting["cone_weight"] <= 0.9 and 0.5 <= w.lighting["ambient"] <= 2.0
    # over a few seeds each of the drawn choices turns up
    drawn = [c for s in range(1, 5) for c, _ in draw_configs(s, sets, wide=True)]
    assert {c.surfaces["floor"] for c in drawn} == {True, False}
    assert {c.lighting["hide_emitters"] for c in drawn} == {True, False}
    assert {c.camera["sampler"] for c in drawn} == {"multijitter", "independent"}
    assert len({tuple(c.camera["resolution"]) for c in drawn}) == 3
    for c in drawn:  # a floor is seen from above, and a sun alone lights it from above
        if c.surfaces["floor"]:
            assert c.camera["elevation"] >= 5.0
            if c.lighting["model"] == "shadow":
                assert sum(a * b for a, b in zip(c.lighting["sun_direction"], c.camera["up"])) < 0


def test_a_wide_sweep_renders_its_drawn_film_and_names_its_draws(tmp_path):
    from volcone.reference.sweep import sweep

    rows = sweep(3, ["marschner_lobb"], res=8, spp_list=(4,), ref_noise=0.2, out=tmp_path, progress=False, wide=True)
    r = rows[0]
    assert r["config"] == "marschner_lobb_w3" and max(r["film"]) == 8
    assert {"sampler", "floor", "background", "cone_weight"} <= set(r)
    assert math.isfinite(r["errors"]["4"]["rel_rmse"])
    md = (tmp_path / "sweep.md").read_text()
    assert "--wide" in md and f"{r['film'][0]}x{r['film'][1]}" in md


def test_a_seen_background_is_left_out_of_the_object_and_of_its_references_noise():
    """The error region of a scene whose background is seen is the object of the same scene with the
    background hidden, and the reference is rendered on until its noise there meets the target: over its
    own image's mask (the background's bright, exact pixels in it) two scenes of ``--wide --seed 14`` read
    0.0000 at 64 spp."""
    from volcone.reference.groundtruth import object_mask, rel_noise_on
    from volcone.reference.harness import REGION_NOISE, default_estimator, reference_for, reference_on_object
    from volcone.reference.sweep import draw_configs

    cfg = next(c for s in range(1, 9) for c, _ in draw_configs(s, ["marschner_lobb"], wide=True, res=12)
               if not c.lighting["hide_emitters"] and c.lighting["model"] != "shadow")  # a sky to see
    film = tuple(cfg.camera["resolution"])
    ref, mask, noise = reference_on_object(cfg, film, 0.1, use_committed=False)
    hidden = reference_for(cfg.replace(lighting={"hide_emitters": True}), resolution=film, max_spp=1 << 16,
                           target_rel_noise=REGION_NOISE, noise_region="object", estimator=default_estimator(cfg),
                           progress=False, use_committed=False)
    background = hidden.mean.mean(axis=-1) == 0  # no medium on the ray: the background alone
    own = object_mask(ref.mean)
    assert (own & background).any() and not (mask & background).any() and mask.any()
    assert noise == rel_noise_on(ref.mean, ref.stderr, mask) and noise <= 0.1
    # a hidden background keeps its own image's mask
    shown = cfg.replace(lighting={"hide_emitters": True})
    r2, m2, _ = reference_on_object(shown, film, 0.1, use_committed=False)
    assert np.array_equal(m2, object_mask(r2.mean))


def test_a_wide_floor_under_a_sun_alone_has_the_sun_above_it():
    """Under the ``shadow`` model (a sun, no sky) a sun below the floor leaves nothing lit to see (the floor
    hides the box from it; a black reference): the wide draw mirrors such a sun about the floor's plane."""
    import random

    from volcone.reference.sweep import wide_table

    base = {"camera": {"elevation": -20.0}, "lighting": {"model": "shadow", "sun_direction": [0.2, -0.3, 0.9]}}
    floors = 0
    for k in range(40):
        t = wide_table(base, random.Random(k), 32)
        if not t["surfaces"]:
            continue
        floors += 1
        up, sun = t["camera"]["up"], t["lighting"]["sun_direction"]
        assert sum(a * b for a, b in zip(sun, up)) < 0 and t["camera"]["elevation"] >= 5.0
    assert floors >= 5


def test_a_sweep_of_some_data_sets_draws_the_full_sweeps_scenes(monkeypatch):
    """``volcone sweep tooth --seed 2`` renders tooth_s2 as the full sweep of seed 2 drew it (the draws run in
    sequence over all unused data sets), so its row is that scene's, resumed or replaced, not another's."""
    from volcone.reference.sweep import draw_configs, draw_for, unused_datasets

    full = {c.name: c.to_dict() for c, _ in draw_configs(2, unused_datasets(), wide=True)}
    some = draw_for(2, ["tooth", "stent"], wide=True)
    assert [c.name for c, _ in some] == ["tooth_w2", "stent_w2"]
    assert all(c.to_dict() == full[c.name] for c, _ in some)
    # the configs' data sets, after the unused ones: the same draw named alone or with others (the tables
    # compared, their grids not loaded)
    from volcone.reference import sweep as sw

    monkeypatch.setattr(sw, "_scaled", lambda ds, table, depth, seed, bands=None: (table, depth))
    (alone, _), = sw.draw_for(2, ["foot"], wide=True)
    assert alone == {t["name"]: t for t, _ in sw.draw_for(2, ["bonsai", "foot"], wide=True)}["foot_w2"]


def test_banded_draws_change_the_transfer_function_alone():
    """``--bands`` draws a transfer function of narrow bands (a thin shell at a material's boundary) from a
    generator of its own: the scene is otherwise the wide draw's, under its own name and results folder."""
    from volcone.reference.sweep import draw_configs, results_dir

    sets = ["marschner_lobb", "tooth", "neghip"]
    wide, banded = draw_configs(4, sets, wide=True), draw_configs(4, sets, wide=True, bands=True)
    assert [c.to_dict() for c, _ in banded] == [c.to_dict() for c, _ in draw_configs(4, sets, wide=True, bands=True)]
    for (w, dw), (b, db) in zip(wide, banded):
        assert b.name == w.name.replace("_w4", "_wb4") and dw == db
        assert b.camera == w.camera and b.lighting == w.lighting and b.surfaces == w.surfaces
        assert "auto" not in b.transfer or not b.transfer["auto"]
        alpha = np.asarray(b.transfer["alpha"])
        assert alpha[0] == 0 and alpha.max() > 0 and np.mean(alpha > 0) < 0.5  # bands, not a ramp
    assert results_dir(4, wide=True, bands=True).parts[-3:] == ("wide", "bands", "seed4")


def test_lamp_draws_put_a_point_light_where_the_sun_was():
    """``--lamps``: a point light 1.2-3 box radii out, above the box's centre about the up axis, instead of the
    sun of the scenes that have one; the rest of the draw is the wide one's."""
    from volcone.reference.sweep import draw_configs, results_dir

    sets = ["marschner_lobb", "tooth", "neghip", "fuel"]
    wide, lamps = draw_configs(6, sets, wide=True), draw_configs(6, sets, wide=True, lamps=True)
    for (w, _), (l, _) in zip(wide, lamps):
        assert l.name == w.name.replace("_w6", "_wp6") and l.camera == w.camera and l.transfer == w.transfer
        p = l.lighting["point_light"]
        if w.lighting["model"] == "ao":
            assert p is None
            continue
        r = math.sqrt(sum(x * x for x in p))
        assert 1.2 <= r <= 3.0 and sum(a * b for a, b in zip(p, w.camera["up"])) >= 0
    assert any(c.lighting["point_light"] is not None for c, _ in lamps)
    assert results_dir(6, wide=True, lamps=True).parts[-3:] == ("wide", "lamps", "seed6")


def test_sky_draws_light_every_scene_by_a_clear_sky_holding_its_sun():
    """``--skies``: the ``both`` model under the clear sky image, the sun 5-75 degrees above the horizon about
    the camera's up axis (the wide draws' too) and 0.25-2 x 4 pi; the rest of the draw is the plain one's.
    The drawn tables pass the config's own checks (which refuse a sun under the horizon). With ``--lamps``
    it is refused, naming both."""
    from volcone.reference.sweep import draw_configs, results_dir, sun_elevation_deg

    sets = ["marschner_lobb", "tooth", "neghip", "fuel"]
    for wide in (False, True):
        plain, skies = draw_configs(3, sets, wide=wide), draw_configs(3, sets, wide=wide, skies=True)
        for (p, dp), (k, dk) in zip(plain, skies):
            assert k.name == p.name.replace("3", "k3") and k.camera == p.camera and dk == dp
            li = k.lighting
            assert li["model"] == "both" and li["sky"] == "clear"
            assert 5.0 <= sun_elevation_deg(li, k.camera["up"]) <= 75.0
            assert 0.25 * 4 * math.pi <= li["sun_irradiance"] <= 2 * 4 * math.pi
            assert li["sun_half_angle"] == p.lighting["sun_half_angle"]
    assert results_dir(3, skies=True).parts[-2:] == ("skies", "seed3")
    with pytest.raises(ValueError, match="--lamps and --skies"):
        draw_configs(3, sets, lamps=True, skies=True)
