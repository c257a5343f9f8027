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
