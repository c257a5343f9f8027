"""The options of ``gaussian_cone``: one dataclass, its presets as complete instances, and its reading from
Mitsuba properties (every option settable from a scene; a preset only changes the starting values)."""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from .base import Params
from .cone_table import SPLIT_DIVISOR
from .tuning import PILOT_PIXELS


@dataclass(frozen=True)
class GaussianConeOptions:
    """Every knob of the integrator; the class docstring of :class:`~.gaussian_cone.GaussianConeIntegrator`
    says what each one does. The field defaults are the ``sampled`` preset's."""

    # the cones
    split: int = 0  # 0: by the AO cone's half-angle (:func:`ao_split`)
    shadow_split: int = 1
    occlusion_distance: float = -1.0
    shadow_distance: float = -1.0
    shadow_min_angle: float = 0.1
    sphere_cones: int = 16
    sphere_stride: int = 0
    sphere_sub_cones: int = 0  # 0: the pilot's choice (3 without it)
    ambient_selection: str = "radiance"
    sphere_control: bool = False
    sphere_visibility: str = "sub_cone"
    sky_stride: int = 6
    sky_sub_cones: int = 1
    sun_samples: int = 2
    env_prefilter: bool = True
    env_suns: bool = True
    sphere_radiance: str = "sub_cone"
    # the pyramid and the sample tables
    pyramid_mode: str = "opacity"
    opacity_length: str = "voxel"
    pyramid_level0: str = "data"
    pyramid_resolution: int = 0
    amplitude: str = "unit"
    r_sigma: float = 16.0
    sample_spacing: float = 4.0
    sky_r_sigma: float = 16.0
    initial_step: float = 3.0
    analytic_first: bool = False
    # the unfiltered near field at the apex
    near_field: float = 8.0
    near_min: float = 8.0
    near_step: float = 1.0
    split_near_field: bool = True
    cone_sampling: bool = True
    sampled_axes: bool = True
    # the primary ray
    step_size: float = 0.5
    termination: float = 0.01
    max_step_depth: float = 0.5
    shading: str = "sampled"
    shading_points: int = 0
    stratify: bool = True
    empty_space_block: int = 8
    pilot_pixels: int = PILOT_PIXELS
    majorant_step: float = 0.1
    # object space, the benchmark floor, the background
    light_cache: int = 0
    emission_absorption: bool = False
    hide_emitters: bool = False


_SAMPLED = GaussianConeOptions()

PRESETS = {
    # METHOD.md 1.2-1.12 as published: opacity-space filtering, isolated-Gaussian normalization, gap of
    # 3 sigma_0 before the first sample (nothing sampled there), lighting at every primary step, no darkness
    # knob. The opacity filtered is that of one voxel: the paper's data have unit voxel spacing and its
    # alpha is per unit length, which is the same there and independent of the scene's units elsewhere
    # (opacity_length="unit" keeps the per-world-unit variant).
    "paper": replace(_SAMPLED, pyramid_level0="filtered", amplitude="paper", r_sigma=2.0, sky_r_sigma=2.0,
                     sample_spacing=2.5,
                     sphere_radiance="cone", analytic_first=True, near_field=0.0, near_min=3.0,
                     split_near_field=False, cone_sampling=False, sampled_axes=False, max_step_depth=math.inf,
                     shading="steps", shading_points=1, sphere_cones=8, sphere_stride=1, sky_stride=1,
                     sky_sub_cones=3),
    # The paper, plus (1) an unfiltered march of the medium's own extinction from the apex until the cone's
    # radius reaches 2 sigma_0 (at least 3 sigma_0 out), along each sub-cone's axis: the self-occlusion that
    # the gap drops, without the over-wide sigma_0 blur near the apex; (2) primary and near-field steps of
    # at most 0.5 optical depth, shaded at the expected scattering depth: dense surfaces are thinner than
    # a voxel. Measured against volpath it cuts the paper's error 5-9x (README, Accuracy).
    "improved": replace(_SAMPLED, pyramid_level0="filtered", amplitude="paper", r_sigma=2.0, sky_r_sigma=2.0,
                        sample_spacing=2.5,
                        sphere_radiance="cone",
                        near_field=2.0, near_min=3.0, cone_sampling=False, sampled_axes=False,
                        shading="steps", shading_points=1, sphere_cones=8, sphere_stride=1, sky_stride=1,
                        sky_sub_cones=3),
    # The default. The improved cone with the changes below, which address METHOD 3.1 / 3.2, and the lighting
    # evaluated at up to 2, 4 or 8 points per pixel sample (by the lighting's cost,
    # gaussian_cone.points_per_sample; in proportion to the ray's opacity) at stratified
    # quantiles of the primary ray's scattering distribution T(t) sigma_t(t) instead of at every primary step
    # (unbiased in depth for any number of points; its cost no longer grows with the steps through matter):
    # (1) unit amplitude: a uniform medium gets its own optical depth (the paper's 2 (p_r sigma / r)^2 is
    #     0.46-1.27 of it); (2) r_c = 4 sigma instead of 2 sigma: every Gaussian's 2 sigma support stays
    #     inside its (sub-)cone, so a surface the cone passes by does not leak into it (the darkening of
    #     oblique surfaces); (3) each sub-cone's near field along a random direction of its cell of the
    #     cone, the split pattern turned by a random angle: the unfiltered near field is then an unbiased
    #     estimate and the split's fixed directions become noise; it reaches at least 8 sigma_0 out, so that
    #     a wide cone's paths through the medium around the apex are sampled rather than represented by the
    #     sub-cone axes (a homogeneous slab is then exact at any half-angle); (4) each sub-cone's Gaussian
    #     samples continue along its sampled direction (sampled_axes), the near field runs until the
    #     sub-cone's radius is 8 sigma_0 and r_c = 16 sigma, so that the first Gaussians are as wide as the
    #     finest level allows and no wider: their one-voxel blur no longer reaches a dense surface the
    #     cone only grazes (the half-space at 80 degrees 0.80 -> 0.98 of its closed form; 2-3x lower error
    #     against the 256x256 references on bonsai, foot, backpack, bonsai_moderate at r_c = 8 sigma, and
    #     r_c 16 sigma lower again on 9 of 10 configs at 64 spp, e.g. synthetic's floor 3.3 % -> 2.2 %);
    # (5) two of the sphere's cones per shading point and two sky cones per surface point, the subset
    #     drawn per pixel sample (sphere_stride, sky_stride: unbiased against every cone; 1.2-1.9x lower
    #     error^2 x time on the configs with both lobes, 3-4x with surfaces; the sphere's stride and the
    #     points per sample now chosen per scene by a pilot, sphere_stride 0 and pilot_pixels, tuning.py:
    #     0.40-0.95x the error^2 x time of the fixed 4 and 2 on 23 of 27 scenes), the sky cones at r_c = 16
    #     sigma as the medium's (sky_r_sigma: 8 was 0.8-0.9x the time on the configs' floors, but a floor
    #     under thin matter too dark through it: -1.1 % -> -0.6 % on unseen teapot scenes), two directions
    #     in a sun's disk per surface point (sun_samples), each sky cone one sub-cone along its jittered axis
    #     (sky_sub_cones: the cells' measure kept, 0.73x the error^2 x time of one cone of three at 64 spp);
    #     (6) in thin blocks of the majorant grid, primary steps of up to 0.1 optical depth by the majorant,
    #     at most 4 steps long (majorant_step, march.LONG_STEPS): 0.65-0.97x the time at the same error; (7)
    #     the Gaussians 4 sigma apart instead of 2.5 (sample_spacing): along the sampled directions of (4)
    #     the wider interval's error averages out, 0.81-0.95x the time at the same error; (8) under a sky
    #     image, the subsets of (5) drawn in proportion to the sky's mean radiance over each cone
    #     (ambient_selection) and the AO cone's sub-cones reading the sky along their directions, as the
    #     sphere cones' do (sphere_radiance): bonsai_sky 0.0347 -> 0.0310 at 16 spp and 0.0145 -> 0.0124 at
    #     256 at the same time.
    # (9) the pyramid's finest level the medium's extinction itself (pyramid_level0="data"), the levels above
    #     as before: with (4) the first Gaussians are far narrower than the cone, and their one-voxel blur only
    #     spread dense matter onto the clear lines beside it (an eye inside hydrogen_atom's shells 0.943 ->
    #     1.001 of volpath_grid under AO; the bias floor lower on 7 of 14 configs, e.g. synthetic 0.016 ->
    #     0.010 on the object, backpack 0.015 -> 0.018).
    # (10) a sphere of 16 cones instead of 8 (sphere_cones; 29 degrees each, the strides scaled, as many
    #     cones per point): the mean of `both` on bonsai_moderate 0.996 -> 0.998 of volpath's, error^2 x time
    #     0.71-0.91x on five configs with both lobes; with the pilot's one cone per point, engine_cut's floor
    #     0.75x (README, table of ideas, sessions 27-28).
    "sampled": _SAMPLED,
    # Experimental (METHOD.md 3): extinction-space filtering with unit amplitude (exact for homogeneous
    # media), the near field, and one shading point per pixel sample drawn from the primary ray's own
    # scattering distribution T(t) sigma_t(t), as volpath does.
    "accurate": replace(_SAMPLED, pyramid_mode="extinction", pyramid_level0="filtered", initial_step=0.0,
                        r_sigma=2.0, sky_r_sigma=2.0,
                        sample_spacing=2.5,
                        near_field=2.0, near_min=3.0, cone_sampling=False, sampled_axes=False,
                        termination=1e-3, shading_points=1, sphere_cones=8, sky_sub_cones=3),
}

# how each option is read and what it accepts: (Params method, keyword arguments)
_READERS = {
    "split": ("int", dict(allowed=(0, 1, 3, 7))),
    "shadow_split": ("int", dict(allowed=(1, 3, 7))),
    # a finite length, or negative for "to the edge of the box" (infinity is refused: use -1)
    "occlusion_distance": ("float", dict(hi=1e30)),
    "shadow_distance": ("float", dict(hi=1e30)),
    "shadow_min_angle": ("float", dict(lo=1e-3, hi=45.0)),
    "sphere_cones": ("int", dict(lo=2, hi=64)),
    "sphere_stride": ("int", dict(lo=0, hi=64)),
    "sphere_sub_cones": ("int", dict(allowed=(0, 1, 2, 3))),
    "ambient_selection": ("choice", dict(allowed=("radiance", "weight"))),
    "sphere_control": ("bool", {}),
    "sphere_visibility": ("choice", dict(allowed=("cone", "sub_cone"))),
    "sky_stride": ("int", dict(lo=1, hi=64)),
    "sky_sub_cones": ("int", dict(allowed=(1, 3))),
    "sun_samples": ("int", dict(lo=1, hi=16)),
    "env_prefilter": ("bool", {}),
    "env_suns": ("bool", {}),
    "sphere_radiance": ("choice", dict(allowed=("sub_cone", "cone"))),
    "pyramid_mode": ("choice", dict(allowed=("opacity", "extinction", "geometric"))),
    "opacity_length": ("choice", dict(allowed=("voxel", "unit"))),
    "pyramid_level0": ("choice", dict(allowed=("data", "filtered"))),
    "pyramid_resolution": ("int", dict(lo=0, hi=1 << 14)),
    "amplitude": ("choice", dict(allowed=("paper", "unit"))),
    "r_sigma": ("float", dict(lo=0.5, hi=32.0)),
    "sample_spacing": ("float", dict(lo=0.5, hi=8.0)),
    "sky_r_sigma": ("float", dict(lo=0.5, hi=16.0)),
    "initial_step": ("float", dict(lo=0.0, hi=1e4)),
    "analytic_first": ("bool", {}),
    "near_field": ("float", dict(lo=0.0, hi=64.0)),
    "near_min": ("float", dict(lo=0.0, hi=256.0)),
    "near_step": ("float", dict(lo=1e-2, hi=16.0)),
    "split_near_field": ("bool", {}),
    "cone_sampling": ("bool", {}),
    "sampled_axes": ("bool", {}),
    "step_size": ("float", dict(lo=1e-3, hi=64.0)),
    "termination": ("float", dict(lo=0.0, hi=1.0)),
    "max_step_depth": ("float", dict(lo=1e-3)),
    "shading": ("choice", dict(allowed=("steps", "sampled"))),
    "shading_points": ("int", dict(lo=0, hi=256)),
    "stratify": ("bool", {}),
    "empty_space_block": ("int", dict(lo=0, hi=256)),
    "pilot_pixels": ("int", dict(lo=0, hi=1 << 20)),
    "majorant_step": ("float", dict(lo=0.0, hi=4.0)),
    "light_cache": ("int", dict(lo=0, hi=1024)),
    "emission_absorption": ("bool", {}),
    "hide_emitters": ("bool", {}),
}
assert set(_READERS) == {f.name for f in fields(GaussianConeOptions)}


#: the AO cone's half-angle (degrees) from which ``split`` 0 means 7 sub-cones instead of 3
WIDE_AO_DEG = 25.0


def ao_split(split: int, half_angle_deg: float) -> int:
    """The AO cone's split: ``split`` if given (1, 3, 7), else (0) 3 below :data:`WIDE_AO_DEG` and 7 from it.
    A split-3 cone of 30 degrees has sub-cones of 14 degrees, whose Gaussians far out average thin matter
    over a width where its exponential is far from linear (too dark: unseen scenes at 256 spp, 64x64,
    scratch: aneurism 0.037 -> 0.022, lobster 0.014 -> 0.0068, fuel 0.0107 -> 0.0070 with 7)."""
    return split if split else (7 if half_angle_deg >= WIDE_AO_DEG else 3)


def ao_r_sigma(o: GaussianConeOptions, half_angle_deg: float, split: int) -> float:
    """The AO cone's r_c / sigma under the options ``o``: ``o.r_sigma``, or for a cone split 3 from
    :data:`WIDE_AO_DEG` (a split the scene gave, where :func:`ao_split` would take 7) with ``sampled_axes``
    ``o.r_sigma`` x tan(theta / 2.15) / tan(theta / 3.01) (1.41 at 30 degrees): its Gaussians as wide as the
    split-7 cone's. The far field averages the extinction over each Gaussian before the exponential, which
    darkens thin matter by the Gaussian's width, not by the number of sub-cones; their sampled directions
    average over the cone's width either way (unseen scenes, a 30 degree cone split 3 at 256 spp, 128x128:
    aneurism_s2 0.038 -> 0.029, aneurism_sk2 0.034 -> 0.029 on the object at 1.06-1.08x the time; no change
    where the cone leaves the matter within its near field). The rule rests on the sampled directions:
    ``paper``'s fixed sub-cone axes keep its r_sigma."""
    if not (o.sampled_axes and split == 3 and half_angle_deg >= WIDE_AO_DEG):
        return o.r_sigma
    t = math.radians(half_angle_deg)
    return o.r_sigma * math.tan(t / SPLIT_DIVISOR[3]) / math.tan(t / SPLIT_DIVISOR[7])


def read_options(p: Params) -> tuple[str, GaussianConeOptions]:
    """(preset name, options): the preset's instance with every property the scene sets read over it."""
    preset = p.choice("preset", "sampled", tuple(PRESETS))
    base = PRESETS[preset]
    values = {}
    for name, (kind, kw) in _READERS.items():
        if kind == "choice":
            values[name] = p.choice(name, getattr(base, name), kw["allowed"])
        else:
            values[name] = getattr(p, kind)(name, getattr(base, name), **kw)
    o = replace(base, **values)
    if 0 < o.pyramid_resolution < 2:
        raise ValueError(f"{p.plugin}: pyramid_resolution={o.pyramid_resolution}; accepted: 0 (native) or an "
                         "integer >= 2")
    if 0 < o.light_cache < 2:
        raise ValueError(f"{p.plugin}: light_cache={o.light_cache}; accepted: 0 (image space) or 2..1024")
    return preset, o


__all__ = ["GaussianConeOptions", "PRESETS", "WIDE_AO_DEG", "ao_r_sigma", "ao_split", "read_options"]
