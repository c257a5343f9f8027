"""1D transfer functions: hand-computed values, the opacity conversion, clamping, configs and refusals."""
import math

import numpy as np
import pytest

from volcone.transfer import ALPHA_MAX, SIGMA_T_MAX_OPACITY, TransferFunction, opacity_to_extinction
from volcone.volumes import Volume

CFG = {"kind": "opacity", "values": [0, 40, 60, 255], "alpha": [0, 0, 0.1, 0.8],
       "color": [[1, 1, 1], [1, 0.5, 0], [0, 0.5, 1], [0.2, 0.4, 0.6]], "name": "bone"}

# value -> (sigma_t per unit, albedo), by hand: alpha interpolated linearly, then sigma_t = -ln(1 - alpha)
EXPECTED = {
    -5.0: (0.0, (1, 1, 1)),                      # clamped to the first point
    0.0: (0.0, (1, 1, 1)),
    20.0: (0.0, (1, 0.75, 0.5)),
    40.0: (0.0, (1, 0.5, 0)),
    50.0: (0.0512932943875505, (0.5, 0.5, 0.5)),  # alpha 0.05: -ln 0.95
    60.0: (0.1053605156578263, (0, 0.5, 1)),      # alpha 0.1:  -ln 0.9
    157.5: (0.5978370007556204, (0.1, 0.45, 0.8)),  # alpha 0.45: -ln 0.55
    255.0: (1.6094379124341003, (0.2, 0.4, 0.6)),   # alpha 0.8:  -ln 0.2 = ln 5
    1000.0: (1.6094379124341003, (0.2, 0.4, 0.6)),  # clamped to the last point
}


def test_opacity_values_by_hand():
    tf = TransferFunction.from_dict(CFG, where="cfg.toml")
    x = np.array(list(EXPECTED), dtype=np.float64)
    s = tf.sigma_t(x)
    a = tf.albedo(x)
    assert s.dtype == np.float32 and a.dtype == np.float32 and a.shape == (len(x), 3)
    np.testing.assert_allclose(s, [v[0] for v in EXPECTED.values()], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(a, [v[1] for v in EXPECTED.values()], rtol=1e-6, atol=1e-7)
    assert tf.max_sigma_t() == pytest.approx(math.log(5), rel=1e-6)


def test_opacity_conversion_transmits_one_minus_alpha():
    """Closed form: a one-unit slab with constant opacity alpha transmits exp(-sigma_t) = 1 - alpha."""
    alpha = np.random.default_rng(0).random(200) * 0.99
    tf = TransferFunction(values=np.arange(200.0), colors=(1, 1, 1), kind="opacity", amounts=alpha)
    np.testing.assert_allclose(np.exp(-tf.sigma_t(np.arange(200.0)).astype(np.float64)), 1 - alpha, rtol=1e-5)
    # ... and a half-unit slab transmits sqrt(1 - alpha): extinction is per world unit
    np.testing.assert_allclose(np.exp(-0.5 * opacity_to_extinction(alpha)), np.sqrt(1 - alpha), rtol=1e-12)


def test_opacity_one_is_capped():
    tf = TransferFunction(values=[0, 10], colors=(0.5, 0.5, 0.5), kind="opacity", amounts=[0.5, 1.0])
    assert SIGMA_T_MAX_OPACITY == pytest.approx(-math.log(1e-6), rel=1e-8)  # ~ 13.8155 per unit
    assert float(tf.sigma_t(10.0)) == pytest.approx(13.815510557964274, rel=1e-6)
    assert float(tf.sigma_t(5.0)) == pytest.approx(-math.log(0.25), rel=1e-6)  # alpha 0.75: not capped
    assert np.isfinite(tf.sigma_t(np.array([10.0, 1e9]))).all()
    assert ALPHA_MAX == 1 - 1e-6


def test_extinction_kind_and_density_scale():
    tf = TransferFunction.from_dict({"kind": "extinction", "values": [10, 20, 30], "extinction": [0, 4, 1],
                                     "color": [0.9, 0.8, 0.7], "density_scale": 2.5})
    x = np.array([0, 10, 12.5, 15, 20, 27.5, 30, 99])
    want = 2.5 * np.array([0, 0, 1, 2, 4, 1.75, 1, 1])
    np.testing.assert_allclose(tf.sigma_t(x), want, rtol=1e-6)
    np.testing.assert_allclose(tf.albedo(x), np.tile([0.9, 0.8, 0.7], (len(x), 1)), rtol=1e-6)
    assert tf.max_sigma_t() == pytest.approx(10.0)
    # density_scale multiplies opacity-derived extinction too
    base = TransferFunction.from_dict(CFG)
    scaled = TransferFunction.from_dict({**CFG, "density_scale": 3.0})
    np.testing.assert_allclose(scaled.sigma_t(x * 8), 3 * base.sigma_t(x * 8), rtol=1e-6)


def test_apply_volume_and_array():
    rng = np.random.default_rng(4)
    data = rng.integers(0, 256, (3, 4, 5), dtype=np.uint8)
    tf = TransferFunction.from_dict(CFG)
    s, a = tf.apply(Volume(data, (1, 1, 1), "r"))
    assert s.shape == (3, 4, 5) and s.dtype == np.float32
    assert a.shape == (3, 4, 5, 3) and a.dtype == np.float32
    s2, a2 = tf.apply(data.astype(np.float32))
    np.testing.assert_array_equal(s, s2)
    np.testing.assert_array_equal(a, a2)
    # independently: voxel (x=3, y=2, z=1) through the closed form
    v = float(data[1, 2, 3])
    alpha = np.interp(v, CFG["values"], CFG["alpha"])
    assert s[1, 2, 3] == pytest.approx(-math.log(1 - alpha), rel=1e-6, abs=1e-7)
    with pytest.raises(ValueError, match="NaN"):
        tf.apply(np.full((1, 1, 2), np.nan))
    with pytest.raises(ValueError, match="shape"):
        tf.apply(np.zeros((2, 2)))


def test_dict_roundtrip_and_defaults():
    tf = TransferFunction.from_dict(CFG)
    d = tf.to_dict()
    assert d["kind"] == "opacity" and d["alpha"] == CFG["alpha"] and "extinction" not in d
    tf2 = TransferFunction.from_dict(d)
    for f in ("values", "colors", "amounts"):
        np.testing.assert_array_equal(getattr(tf2, f), getattr(tf, f))
    assert (tf2.kind, tf2.density_scale, tf2.name) == ("opacity", 1.0, "bone")
    # kind inferred from the amount field; one colour for all points
    e = TransferFunction.from_dict({"values": [0, 1], "extinction": [1, 2], "color": [0.5, 0.5, 0.5]})
    assert e.kind == "extinction" and e.colors.shape == (2, 3)
    one = TransferFunction.from_dict({"values": [7], "alpha": [0.5], "color": [1, 1, 1]})
    np.testing.assert_allclose(one.sigma_t([0, 7, 100]), math.log(2), rtol=1e-6)


@pytest.mark.parametrize("change, field", [
    ({"alpha": [0, 0, 0.1, 1.2]}, "alpha"),
    ({"alpha": [0, -0.1, 0.1, 0.8]}, "alpha"),
    ({"alpha": [0, 0, 0.1]}, "alpha"),                          # mismatched length
    ({"alpha": [0, 0, float("nan"), 0.8]}, "alpha"),
    ({"values": [0, 40, 40, 255]}, "values"),                    # not strictly increasing
    ({"values": [0, 60, 40, 255]}, "values"),
    ({"color": [[1, 1, 1], [1, 1.5, 0], [0, 0, 1], [1, 1, 1]]}, "color"),
    ({"color": [[1, 1, 1], [1, -0.5, 0], [0, 0, 1], [1, 1, 1]]}, "color"),
    ({"color": [[1, 1, 1], [1, 1, 1]]}, "color"),
    ({"color": [1, 1]}, "color"),
    ({"kind": "emission"}, "kind"),
    ({"density_scale": -1}, "density_scale"),
    ({"density_scale": float("inf")}, "density_scale"),
    ({"extinction": [0, 1, 2, 3]}, "extinction"),                # both amounts given
    ({"opacity": [0, 0, 0.1, 0.8]}, "unknown field"),           # typo'd key
])
def test_bad_configs_refused(change, field):
    with pytest.raises(ValueError) as e:
        TransferFunction.from_dict({**CFG, **change}, where="configs/engine.toml")
    msg = str(e.value)
    assert "configs/engine.toml" in msg and field in msg


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="'extinction'.*>= 0"):
        TransferFunction(values=[0, 1], colors=(1, 1, 1), kind="extinction", amounts=[1, -2])
    with pytest.raises(ValueError, match="kind.*accepted: opacity, extinction"):
        TransferFunction(values=[0, 1], colors=(1, 1, 1), kind="alpha", amounts=[0, 1])
    with pytest.raises(ValueError, match="'values'"):
        TransferFunction(values=[], colors=(1, 1, 1), kind="opacity", amounts=[])
    with pytest.raises(ValueError, match="'kind': missing"):
        TransferFunction.from_dict({"values": [0, 1], "color": [1, 1, 1]})
    with pytest.raises(ValueError, match="'color': missing"):
        TransferFunction.from_dict({"values": [0, 1], "alpha": [0, 1]})


# ---------------------------------------------------------------- ParaView JSON and the histogram default


PARAVIEW = [{"Name": "bone", "ColorSpace": "RGB",
             "RGBPoints": [0.0, 0.0, 0.0, 0.0, 100.0, 1.0, 0.5, 0.0, 200.0, 1.0, 1.0, 1.0],
             "Points": [0.0, 0.0, 0.5, 0.0, 50.0, 0.2, 0.5, 0.0, 200.0, 0.8, 0.5, 0.0]},
            {"Name": "grey", "RGBPoints": [0.0, 0.5, 0.5, 0.5, 10.0, 0.5, 0.5, 0.5]}]


def test_paraview_preset_points_and_unit_distance(tmp_path):
    import json

    from volcone.transfer import from_paraview

    p = tmp_path / "tf.json"
    p.write_text(json.dumps(PARAVIEW))
    tf = from_paraview(p)
    assert tf.name == "bone" and tf.kind == "opacity"
    assert tf.values.tolist() == [0.0, 50.0, 100.0, 200.0]  # the union of both maps' points
    # colour at 50: halfway from black to (1, 0.5, 0); opacity at 100: 0.2 + (0.8 - 0.2) * 50 / 150 = 0.4
    assert tf.colors[1].tolist() == pytest.approx([0.5, 0.25, 0.0])
    assert tf.amounts.tolist() == pytest.approx([0.0, 0.2, 0.4, 0.8])
    # ParaView's opacity of a slab of 2 world units: 1 - sqrt(1 - a) for one unit
    tf2 = from_paraview(p, unit_distance=2.0)
    assert tf2.amounts[3] == pytest.approx(1 - math.sqrt(0.2))
    # no opacity map: a linear ramp over the colour map's range
    grey = from_paraview(p, name="grey")
    assert grey.values.tolist() == [0.0, 10.0] and grey.amounts.tolist() == [0.0, 1.0]
    with pytest.raises(ValueError, match=r"no preset named 'nope'.*bone"):
        from_paraview(p, name="nope")
    (tmp_path / "bad.json").write_text(json.dumps([{"RGBPoints": [0, 1, 1]}]))
    with pytest.raises(ValueError, match="groups of 4"):
        from_paraview(tmp_path / "bad.json")


def test_default_transfer_function_from_the_histogram():
    from volcone.transfer import default_for, otsu_threshold

    rng = np.random.default_rng(0)
    # CT-like: air around -1000, tissue around 40, bone around 1000 (a third of the voxels each)
    x = np.concatenate([rng.normal(-1000, 20, 4000), rng.normal(40, 20, 4000), rng.normal(1000, 30, 4000)])
    t = otsu_threshold(x)
    assert np.mean(x[:4000] < t) > 0.99 and np.all(x[4000:] > t)  # splits the air from the rest
    vol = Volume(data=x.reshape(12, 10, 100).astype(np.float32), spacing_xyz=(0.5, 0.5, 0.5))
    tf = default_for(vol)
    assert tf.values[0] == pytest.approx(np.percentile(x, 0.5)) and tf.values[-1] == pytest.approx(np.percentile(x, 99.5))
    sigma_air, sigma_bone = tf.sigma_t(np.array([-1000.0, 1000.0]))
    assert sigma_air == 0 and sigma_bone > 0
    # opacity per voxel 0.5 at the top, per world unit with spacing 0.5: 1 - 0.5^2
    assert tf.amounts[-1] == pytest.approx(0.75)
    const = default_for(Volume(data=np.full((2, 2, 2), 7.0, np.float32)))  # a constant volume still works
    assert np.all(np.diff(const.values) > 0)


def test_banded_transfer_function_is_opaque_only_in_its_bands():
    from volcone.transfer import banded_for, histogram_points

    rng = np.random.default_rng(1)
    x = np.concatenate([rng.normal(-1000, 20, 4000), rng.normal(40, 20, 4000), rng.normal(1000, 30, 4000)])
    vol = Volume(data=x.reshape(12, 10, 100).astype(np.float32), spacing_xyz=(1.0, 1.0, 1.0))
    lo, t, hi = histogram_points(vol)
    at = lambda f: t + f * (hi - t)  # noqa: E731 (a fraction of the tissue range as a value)
    red, blue = [0.9, 0.2, 0.2], [0.2, 0.3, 0.9]
    tf = banded_for(vol, [(0.5, 0.05, 0.6, red), (0.1, 0.2, 0.05, blue)], n_points=401)
    sigma = tf.sigma_t(np.array([at(0.5), at(0.53), at(0.7), at(0.1), at(0.35), lo]))
    peak = opacity_to_extinction(0.6)  # spacing 1: the opacity per voxel is the opacity per world unit
    assert sigma[0] == pytest.approx(peak, rel=0.02) and sigma[2] == 0 and sigma[4] == 0 and sigma[5] == 0
    assert 0 < sigma[1] < peak and sigma[3] == pytest.approx(opacity_to_extinction(0.05), rel=0.02)
    # each band its own colour; where the bands overlap the more opaque one's
    assert np.allclose(tf.albedo(np.array([at(0.5), at(0.1)])), [red, blue], atol=1e-6)
    assert np.allclose(tf.albedo(np.array([at(0.47)])), [red], atol=1e-6)
