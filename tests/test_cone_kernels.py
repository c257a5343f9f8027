"""cone_kernels: the near-field march integrates the medium's own extinction accurately at coarse steps."""
import math

import numpy as np
import pytest


def _layer_medium(n=16, sigma=30.0):
    """A [-1, 1]^3 cube whose extinction is a two-voxel-thick dense layer (trilinear: ramps one voxel wide)."""
    import mitsuba as mi

    sig = np.zeros((n, n, n), np.float32)  # (z, y, x)
    sig[n // 2: n // 2 + 2] = sigma
    to_grid = mi.ScalarTransform4f().translate([-1, -1, -1]) @ mi.ScalarTransform4f().scale(2)
    scene = mi.load_dict({
        "type": "scene",
        "box": {"type": "cube", "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous",
                             "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(sig[..., None]),
                                         "to_world": to_grid},
                             "albedo": 0.5}}})
    return scene.shapes()[0].interior_medium()


def _near_tau(medium, axis, n_near, kappa=None):
    import drjit as dr
    import mitsuba as mi
    from volcone.integrators.cone_kernels import TableSpec, near_field_depth

    length = 1.6
    spec = TableSpec(half_angle_deg=10.0, split=1, length=length, start=0, s3=0, s7=0, end=0, near=length,
                     n_near=n_near)
    p = mi.Point3f(0.013, -0.021, -0.6)  # below the layer (z in [0, 0.25])
    d = mi.Vector3f(*axis)
    tau = near_field_depth(medium, p, dr.normalize(d), spec, mi.Float(length), mi.Bool(True),
                           None if kappa is None else dr.opaque(mi.Float, kappa))
    return float(tau[0])


@pytest.mark.parametrize("axis", [(0.0, 0.0, 1.0), (0.5, 0.3, 1.0), (0.6, -0.5, 1.0)])
def test_near_field_depth_is_accurate_at_coarse_steps(axis):
    """Through a dense layer along straight and diagonal axes (where the trilinear extinction is a cubic),
    Simpson steps of one or two voxels give the optical depth of a 4000-step march within 2.5 %, and within
    1 % with steps of at most 0.5 optical depth (measured: 2.1 % and 0.9 %; the midpoint rule that was
    there before: 12 % and 3.6 %)."""
    medium = _layer_medium()
    exact = _near_tau(medium, axis, 4000)
    cos = abs(axis[2]) / math.sqrt(sum(a * a for a in axis))
    assert exact == pytest.approx(30.0 * 2 * (2 / 16) / cos, rel=0.05)  # two voxels of sigma 30, slanted
    for n_near in (7, 13):  # steps of 0.23 and 0.12 world units; a voxel is 0.125
        assert _near_tau(medium, axis, n_near) == pytest.approx(exact, rel=0.025)
    adaptive = _near_tau(medium, axis, 13, kappa=0.5)
    assert adaptive == pytest.approx(exact, rel=0.01)


def test_cell_directions_of_a_whole_cone_are_uniform_on_its_disk_and_keep_the_strata():
    """n = 1: u in [0, 1)^2 maps to the cone's disk of directions (cosine-weighted: uniform in the projected
    disk of radius sin theta) by the concentric map; ``rotation`` is not applied (a turn by u[0] as well
    would fold the strata), and the 16 cells of a 4 x 4 grid of u land in 16 disjoint regions of the disk."""
    import mitsuba as mi

    from volcone.integrators.cone_kernels import cell_directions

    theta = math.radians(20.0)
    rng = np.random.default_rng(5)
    u = rng.uniform(0, 1, (2, 40000)).astype(np.float32)
    frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    d = cell_directions(frame, theta, 1, [mi.Float(u[0]), mi.Float(u[1])], mi.Float(u[0]) * (2 * math.pi))[0]
    x, y, z = (np.array(c) for c in (d.x, d.y, d.z))
    r2 = (x * x + y * y) / math.sin(theta) ** 2
    assert r2.max() <= 1 + 1e-5 and np.allclose(x * x + y * y + z * z, 1, atol=1e-5)
    # uniform on the disk: r^2 uniform, quadrants equal, within 5 standard errors
    assert abs(r2.mean() - 0.5) < 5 * np.sqrt(1 / 12 / r2.size)
    quad = np.bincount((x > 0).astype(int) * 2 + (y > 0), minlength=4) / r2.size
    assert np.all(np.abs(quad - 0.25) < 5 * np.sqrt(0.25 * 0.75 / r2.size))
    # the strata of u stay apart: the cells' centroids on the disk are distinct (folded, as with a turn by
    # u[0], two cells of u would share one region)
    cell = (np.floor(u[0] * 4) * 4 + np.floor(u[1] * 4)).astype(int)
    cx = np.array([x[cell == c].mean() for c in range(16)])
    cy = np.array([y[cell == c].mean() for c in range(16)])
    gaps = np.hypot(cx[:, None] - cx[None], cy[:, None] - cy[None]) + np.eye(16)
    assert gaps.min() > 0.1 * math.sin(theta)


@pytest.mark.parametrize("half_angle", [5.0, 15.0, 30.0])
def test_near_field_ends_where_the_sub_cones_of_split_3_and_7_are_equally_wide(half_angle):
    """A split-7 cone's sub-cones are a third of its width: its near field runs on until they are as wide as a
    split-3 cone's sub-cones at the end of its own (so its first Gaussians, sigma_0 wide, fill no more of the
    sub-cone); an unsplit cone's ends where the cone's radius is near_field sigma_0."""
    from volcone.integrators.cone_kernels import DeviceTables
    from volcone.integrators.cone_table import SPLIT_DIVISOR

    t = DeviceTables()
    for split in (1, 3, 7):
        t.add(f"s{split}", half_angle, split, 1e4, 1.0, 12, 3.0, 8.0, "unit", False, 1.0, 16.0, 3.0)
    theta = math.radians(half_angle)

    def sub_radius(split):
        return t.specs[f"s{split}"].near * math.tan(theta / SPLIT_DIVISOR[split])

    assert t.specs["s1"].near * math.tan(theta) == pytest.approx(8.0)
    assert sub_radius(7) == pytest.approx(sub_radius(3), rel=0.02)
    assert t.specs["s7"].near > 1.3 * t.specs["s3"].near


@pytest.mark.parametrize("spacing", [2.5, 4.0])
def test_device_table_rows_are_spacing_sigma_apart_within_a_level(spacing):
    """DeviceTables.add(spacing=s): consecutive Gaussians s sigma apart at one level, s / 2 (sigma_a +
    sigma_b) across a doubling (METHOD 1.6 with the paper's 2.5); the wider spacing has fewer rows."""
    from volcone.integrators.cone_kernels import DeviceTables

    t = DeviceTables()
    for name, s in (("paper", 2.5), ("this", spacing)):
        t.add(name, 20.0, 3, 443.0, 1.0, 12, 3.0, 8.0, "unit", False, 1.0, 16.0, 8.0, spacing=s)
    t.upload()
    spec = t.specs["this"]
    pos = np.asarray(t.rows["pos"][spec.start:spec.end])
    sigma = 2.0 ** np.asarray(t.rows["level"][spec.start:spec.end], float)
    np.testing.assert_allclose(np.diff(pos), spacing / 2 * (sigma[:-1] + sigma[1:]), rtol=1e-6)
    if spacing > 2.5:
        assert spec.n_samples < 0.75 * t.specs["paper"].n_samples


@pytest.mark.parametrize("split", [3, 7])
def test_the_sub_cones_sampled_directions_cover_the_cone_as_its_lobe_does(split):
    """A split cone's sampled sub-cone directions (x, y place them in their cells, a third value turns the
    pattern), weighted by their cells' weights, are distributed over the cone as its cosine-weighted lobe:
    the azimuth about the axis uniform and sin^2 of the polar angle uniform in [0, sin^2 theta]. Turned by x
    itself (as before), the azimuths were not: 0.75-1.26x their mean density for split 3."""
    import mitsuba as mi

    from volcone.integrators.cone_kernels import SPLIT_TILT, cell_directions, sampled_sub_directions

    theta = math.radians(30.0)
    rng = np.random.default_rng(11)
    u = rng.uniform(0, 1, (3, 60000)).astype(np.float32)
    frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    c7 = math.cos(SPLIT_TILT[7] * theta)
    weights = [1.0 / 3] * 3 if split == 3 else [1 / (1 + 6 * c7)] + [c7 / (1 + 6 * c7)] * 6

    def histograms(dirs):
        az, s2 = [], []
        for d, w in zip(dirs, weights):
            x, y, z = (np.array(c) for c in (d.x, d.y, d.z))
            az.append((np.histogram(np.arctan2(y, x) % (2 * math.pi), 12, (0, 2 * math.pi))[0], w))
            s2.append((np.histogram((x * x + y * y) / math.sin(theta) ** 2, 4, (0, 1 + 1e-6))[0], w))
        return [sum(w * h for h, w in hs) / u.shape[1] for hs in (az, s2)]

    sample = [mi.Float(u[0]), mi.Float(u[1]), mi.Float(u[2])]
    az, s2 = histograms(sampled_sub_directions(frame, theta, split, sample))
    se = 5 * np.sqrt(1 / 12 / u.shape[1])
    assert np.all(np.abs(az - 1 / 12) < se), az * 12
    assert np.all(np.abs(s2 - 1 / 4) < 5 * np.sqrt(1 / 4 / u.shape[1])), s2 * 4
    if split == 3:  # the turn by x itself: the test sees the difference
        old_az, _ = histograms(cell_directions(frame, theta, 3, sample[:2], sample[0] * (2 * math.pi)))
        assert np.max(np.abs(old_az * 12 - 1)) > 0.15
    with pytest.raises(ValueError, match="third value"):
        sampled_sub_directions(frame, theta, split, sample[:2])
