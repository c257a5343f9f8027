"""What a scene may hold: anything the integrators cannot render is refused by name, never dropped."""
from __future__ import annotations

import pytest

from helpers import error_chain

PEERS = ("gaussian_cone", "cone_mc", "voxel_cone", "sat", "slice_dos")
#: the peers that do not render surfaces (gaussian_cone does: tests/test_surfaces.py)
REFUSE_SURFACES = ("cone_mc", "voxel_cone", "sat", "slice_dos", "volpath_grid")


def _scene_with(extra: dict):
    import mitsuba as mi

    return mi.load_dict({
        "type": "scene", "sky": {"type": "constant"},
        "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4}},
        "vol": {"type": "cube", "bsdf": {"type": "null"},
                "interior": {"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.5,
                             "phase": {"type": "cone_phase", "half_angle": 20.0}}}, **extra})


@pytest.mark.parametrize("plugin", REFUSE_SURFACES)
def test_a_surface_beside_the_volume_is_refused_by_name(plugin):
    import mitsuba as mi

    T = mi.ScalarTransform4f
    scene = _scene_with({"floor": {"type": "rectangle", "bsdf": {"type": "diffuse"},
                                   "to_world": T().translate([0, 0, -1.5]).scale(5)}})
    with pytest.raises(Exception) as e:
        mi.render(scene, integrator=mi.load_dict({"type": plugin}), spp=1)
    msg = error_chain(e.value)
    assert f"{plugin}: the scene has 1 shape(s) besides the medium's box" in msg
    assert "'floor' (Rectangle)" in msg and "volpath" in msg


@pytest.mark.parametrize("plugin", PEERS)
def test_the_volume_alone_renders(plugin):
    import mitsuba as mi
    import numpy as np

    img = np.array(mi.render(_scene_with({}), integrator=mi.load_dict({"type": plugin}), spp=1))
    assert np.all(np.isfinite(img)) and img.max() > 0
