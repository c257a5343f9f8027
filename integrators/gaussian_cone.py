"""Gaussian cone tracing of directional ambient occlusion and soft shadows (Campagnolo & Celes 2019).

The pieces: :mod:`.gaussian_options` (the options and presets), :mod:`.gaussian_setup` (pyramid, tables and
caches, built on the host), :mod:`.cone_kernels` (the cone itself), :mod:`.lighting` (what the cones light)
and :mod:`.march` (the primary ray). This module only wires them into Mitsuba's ``sample``.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

from .base import VolconeIntegrator
from .cone_kernels import cone_transmittance
from .gaussian_options import PRESETS, read_options
from .gaussian_setup import PILOT, GaussianConeSetup, prepare
from .keys import content_key, plugin_key
from .march import box_span, march_quantiles, march_steps
from .medium import R2, opaque
from .render_loop import render_stratified
from .scene_lighting import UnsupportedSceneError
from .surfaces import in_cone, surface_setup, surface_shapes
from .tuning import Tuning, sphere_candidates, tune


#: the sphere's stride without the pilot (``sphere_stride`` 0 with ``pilot_pixels`` 0) for 8 cones, two per point
#: (times :func:`stride_scale` for a finer sphere)
DEFAULT_SPHERE_STRIDE = 4


def stride_scale(sphere_cones: int) -> int:
    """The factor of the free sphere strides (the default's and the pilot's, set for 8 cones): sphere_cones
    / 8, at least 1, so that a point traces as many cones of a finer sphere as of the 8."""
    return max(1, sphere_cones // 8)


def points_per_sample(lighting) -> int:
    """The most shading points per pixel sample where the scene leaves ``shading_points`` at 0: more points
    cut the noise of where along the ray light scatters, at the cost of a point's lighting, so the dearer
    a point's cones the fewer points: 2 where a point traces the sphere of cones (2 of 16 cones, each split
    3), 4 where it traces the ``cone_phase`` AO cone (split 3 or 7), 8 where it is lit by suns alone (one
    thin cone each). Error^2 x CPU time at 16 spp, 128x128 (README, table of ideas, session 9): against 2
    points, 1.8x lower with 4 on vis_male_moderate and vis_male_t, 1.0-1.2x on vis_male and synthetic; with
    8 instead of 4, 1.3-1.6x lower on engine_moderate and engine, the same on synthetic_bars; with the
    sphere of cones 4 points were 0.8-1.1x as good as 2."""
    if lighting.traces_sphere:
        return 2
    return 4 if lighting.traces_ao else 8


class GaussianConeIntegrator(VolconeIntegrator):
    r"""
    .. _integrator-gaussian_cone:

    Gaussian cone tracing (:monosp:`gaussian_cone`)
    -----------------------------------------------

    .. pluginparameters::

     * - preset
       - |string|
       - ``paper`` (faithful to Campagnolo & Celes 2019, METHOD.md), ``improved`` (the paper plus an
         unfiltered near field at the apex and adaptive primary steps), ``sampled`` (the improved cone with
         unit amplitude, r_c = 4 sigma, a sampled near field and stratified shading points; the most
         accurate and the fastest, see README) or ``accurate`` (experimental). (Default: ``sampled``)
     * - split
       - |int|
       - Cone splitting of the ambient-occlusion cone: 1, 3 or 7 sub-cones; 0: by its half-angle, 3 below
         25 degrees and 7 from 25 (a wider split-3 cone's sub-cones blur thin matter into its far field:
         on unseen scenes with a 30 degree cone 0.011-0.037 -> 0.007-0.022 at 256 spp). (Default: 0)
     * - shadow_split
       - |int|
       - Cone splitting of the shadow cones: 1, 3 or 7. (Default: 1)
     * - occlusion_distance
       - |float|
       - Length of the AO cones in world units; negative: to the edge of the medium's box, which is
         what ``volpath`` computes. The paper uses 0.5 x the box diagonal. (Default: -1)
     * - shadow_distance
       - |float|
       - Length of the shadow cones in world units; negative: to the box edge (paper: 0.75 D). (Default: -1)
     * - step_size
       - |float|
       - Step of the primary ray march, in voxels of the medium grid (smallest spacing). (Default: 0.5)
     * - termination
       - |float|
       - The primary march stops once the transmittance from the eye falls below this. (Default: preset's)
     * - pyramid_resolution
       - |int|
       - Voxels along the longest axis of the base level of the Gaussian pyramid; 0: the medium grid's own
         spacing. sigma_0 is one voxel of this level. (Default: 0)
     * - initial_step
       - |float|
       - Distance from the cone apex to its first sample, in units of sigma_0 (paper: 3). (Default: preset's)
     * - near_field
       - |float|
       - March the unfiltered extinction from the apex until the cone radius reaches this many sigma_0
         (a split-7 cone: until its sub-cones are as wide as a split-3 cone's are there, 1.4x further),
         then continue with the Gaussian samples; 0 disables it (paper). (Default: preset's)
     * - max_step_depth
       - |float|
       - Shorten a primary step so that its optical depth stays below this, and shade it at the expected
         scattering depth inside it; ``inf``: fixed steps shaded at their middle (the paper). (Default: preset's)
     * - split_near_field
       - |bool|
       - For a split cone, march the near field along each sub-cone's axis and trace the table in the final
         split state, instead of along the cone's axis. (Default: preset's)
     * - r_sigma
       - |float|
       - Level threshold of the sample table, r_c = r_sigma sigma (METHOD 1.6): a sample's Gaussian width
         sigma is at least r / r_sigma for a (sub-)cone radius r, in [0.5, 32]. The paper: 2; 4 keeps every
         Gaussian's 2 sigma support inside its cone; the default's 16 makes them thin. 32 for wide AO cones
         over sparse thin matter (vessels), which thicker Gaussians darken: 1.2x the time there, 1.1-1.5x on
         the configs for no gain (README, table of ideas). An AO cone split 3 from 25 degrees (a split the
         scene gives) takes 1.41x it, so that its Gaussians are as wide as split 7's
         (``gaussian_options.ao_r_sigma``). (Default: preset's)
     * - sky_r_sigma
       - |float|
       - r_sigma of the sky cones of a surface point (each prefilters its cell of the hemisphere, whose axis
         is jittered over it). 16, as the medium's cones: 8 is 0.8-0.9x the time at the same error on
         engine_cut's and engine_floor's floors, but a floor under thin matter comes out too dark through
         the wider Gaussians (unseen scenes: -1.1 % -> -0.6 %, -1.3 % -> -0.5 %). (Default: preset's)
     * - sample_spacing
       - |float|
       - Interval between consecutive Gaussian samples of a cone at one level, in units of their sigma
         (METHOD 1.6; across a doubling of sigma the interval is 1.5x this). The paper: 2.5; 4 (the
         ``sampled`` default) has two thirds of the cones' samples, 0.81-0.95x the time at the same error,
         since each sub-cone's samples lie along a random direction of its cell. (Default: preset's)
     * - cone_sampling
       - |bool|
       - With ``shading=sampled``: turn the split pattern by a random angle per evaluation and march each
         sub-cone's near field along a random direction of its cell of the cone (cosine-weighted), instead
         of its axis. (Default: preset's)
     * - sampled_axes
       - |bool|
       - With ``cone_sampling``: continue each sub-cone's Gaussian samples along the direction its near
         field was sampled in, instead of the sub-cone's axis. (Default: preset's)
     * - near_min
       - |float|
       - The near field reaches at least this many sigma_0 from the apex, whatever the half-angle (3: the
         first Gaussian sample does not reach back over the apex). (Default: preset's)
     * - near_step
       - |float|
       - Largest step of the near-field march, in voxels (dense matter shortens it, see max_step_depth). (Default: 1)
     * - shading
       - |string|
       - ``steps``: evaluate the cones at every step of the primary march and composite (the paper);
         ``sampled``: march the primary ray for its optical depth only, then evaluate the cones at
         K scattering points per pixel sample (``shading_points``), at stratified quantiles of
         T(t) sigma_t(t), each weighted (1 - T) / K. (Default: preset's)
     * - shading_points
       - |int|
       - K, the most shading points per pixel sample with ``shading=sampled``: 1..256; a ray of opacity
         1 - T gets ceil(K (1 - T)) of them, at least one (a thin ray contributes little). 0: by what a
         point's lighting costs (:func:`points_per_sample`): 2 where it traces the sphere of cones, 4 where
         it traces the ``cone_phase`` AO cone, 8 where it is lit by suns alone; where it traces the sphere of
         cones and ``pilot_pixels`` is not 0, the pilot chooses between 2 and 4. (Default: 0; ``paper``,
         ``improved``, ``accurate``: 1)
     * - stratify
       - |bool|
       - Under Mitsuba's ``independent`` sampler, stratify each pixel's sample positions (jittered over
         distinct cells of the pixel, multi-jittered within them, :mod:`.render_loop`) and, with
         ``shading=sampled``, the quantile offset over its samples by their index (the ``multijitter`` and
         other stratifying samplers do both themselves; unbiased either way). (Default: true)
     * - opacity_length
       - |string|
       - With ``pyramid_mode=opacity``: filter the opacity of one ``voxel`` of the base level (unit-independent)
         or of one world ``unit`` (the paper's alpha per unit length: the image then depends on the scene's
         units). (Default: preset's)
     * - analytic_first
       - |bool|
       - Weight the first table sample over [0, first sample] as if the medium there were as at the sample
         (the paper); false: the near field, or nothing, covers that interval. (Default: preset's)
     * - pyramid_mode
       - |string|
       - ``opacity`` (the paper: filter 1 - exp(-tau), then -ln(1 - .)), ``extinction`` (filter tau
         itself) or ``geometric`` (per level the geometric mean of the two: for transfer functions of
         narrow bands, whose thin dense shells opacity filtering lets a cone see through; unseen banded
         scenes at 256 spp 0.031-0.054 -> 0.011-0.027, but the configs' ramps 1.0-1.4x the error).
         (Default: preset's)
     * - pyramid_level0
       - |string|
       - ``data``: the pyramid's finest level is the medium's extinction itself, as the near field reads it;
         ``filtered``: filtered by a Gaussian of one voxel like the levels above (the paper). The levels
         above are the same either way. With r_c = 16 sigma the first Gaussians are far narrower than the
         cone: their blur only spreads dense matter into the gaps beside it (an eye inside a dense medium
         saw the far field too dark, -6 %). (Default: ``sampled``: data; the others: filtered)
     * - amplitude
       - |string|
       - Per-sample factor: ``paper`` (2 (p_r sigma / r)^2) or ``unit`` (exact for homogeneous media).
         (Default: preset's)
     * - light_cache
       - |int|
       - Object space (METHOD 1.11): evaluate the cones at the voxel centres of a grid with this many voxels
         along the box's longest axis and read them back trilinearly; 0: image space (every shading point
         traces its own cones). The shadow cache depends on light and medium only and is reused across
         camera moves; the AO cache follows the eye. (Default: 0)
     * - empty_space_block
       - |int|
       - Leap over empty blocks of this many voxels in the primary march; 0 disables. (Default: 8)
     * - majorant_step
       - |float|
       - With ``shading=sampled``: in a block of the empty-space grid whose extinction majorant m is small,
         march steps of up to this optical depth (majorant_step / m long, a whole number of ``step_size``
         steps, at most 4 of them and to the block's exit) instead of one ``step_size``; 0 disables.
         At 0.1 the errors against volpath are unchanged (within 0.0004 at 256 spp on five configs) at
         0.65-0.97x the time. (Default: 0.1)
     * - sphere_cones
       - |int|
       - Number of cones covering the sphere for isotropic / hg lobes under an environment emitter; the
         free strides (``sphere_stride`` 0) scale with it (:func:`stride_scale`: as many cones per point as
         of 8). 16 (29 instead of 41 degrees each) against 8: the mean of bonsai_moderate 0.996 -> 0.998 of
         volpath's (AO and sun alone 1.000), error^2 x CPU time 0.71-0.91x on bonsai_moderate, bonsai_sky,
         bonsai, foot and backpack (README, table of ideas, sessions 27-28). (Default: 16; ``paper``,
         ``improved`` and ``accurate``: 8)
     * - sphere_stride
       - |int|
       - With ``shading=sampled``: trace 1/q of the cones of the sphere of cones at each shading point,
         drawn per pixel sample by ``ambient_selection``, each weighted by its inverse probability, the
         shading points of one sample taking successive subsets (unbiased against all ``sphere_cones``, at
         1/q of their cost); 1 traces them all; 0 lets the pilot choose (``pilot_pixels``; without it 4
         x :func:`stride_scale`, two cones per point).
         (Default: 0; ``paper`` and ``improved``: 1)
     * - sphere_sub_cones
       - |int|
       - With ``cone_sampling``: how many of its 3 sub-cones a sphere cone traces (1, 2, 3), their mean its
         transmittance: with the split pattern turned at random each sub-cone's direction is spread over the
         whole cone, so any of them is unbiased, at about 0.4 of a cone's time each; 0 lets the pilot
         choose (3 without it). (Default: 0)
     * - pilot_pixels
       - |int|
       - Where a scene traces the sphere of cones with ``shading=sampled`` and leaves ``sphere_stride`` or
         ``shading_points`` at 0: before its first render (and again when its medium, emitters, surfaces
         or sampler kind change; a moved camera keeps the choice) a pilot renders a grid of at most this
         many pixels of the film, twice with 8 spp, for each of up to 5 settings (the fixed one: stride 4,
         2 points, 3 sub-cones; then one sub-cone per sphere cone with strides 2 and 1 at 2 points and 4 and
         2 at 4 points, where ``sphere_sub_cones`` is 0; else strides 2, 1 and 8, 4), and keeps the one
         of lowest pixel variance x cost per sample (:mod:`~volcone.integrators.tuning`: reference-free, since
         every setting is unbiased; the cost from a model, so that the choice and the image are the same in
         every run). It costs about 5 x 16 samples per grid pixel, once; the choice and the measurements are
         in :meth:`tuning_report` and Mitsuba's log. 0: no pilot. (Default: 4096)
     * - sphere_control
       - |bool|
       - With ``sphere_stride`` > 1: a control variate for the subsets, every sphere cone's coarse pilot
         (one unsplit cone of the paper's kind along its axis, 5-7 lookups) plus the drawn cones'
         difference to it, weighted by their inverse probabilities: unbiased, 1-25 % lower error at a
         fixed spp for 1.1-1.2x the time with ``pyramid_level0=filtered`` (README, table of ideas); with the
         unfiltered finest level (``data``, the default) the drawn cones stray further from the pilot and it
         no longer lowers the variance (1.01-1.03x on bonsai_sky, 24x24). (Default: false)
     * - ambient_selection
       - |string|
       - How the subsets of ``sphere_stride`` and ``sky_stride`` are drawn, one cone of each q consecutive
         ones (the sphere's run from the eye's side to the far side, a surface's from its normal out), with
         probabilities in proportion to: ``radiance``, the lobe's weight over each cone (for a
         surface's sky cones, their equal cosine-weighted cells) times the environment's mean luminance
         there (9/10 of it; the rest by the weight alone); ``weight``, the weight alone (for an isotropic
         lobe, whose 8 cells hold 0.12-0.13 of it each, about every q-th cone). Under a constant sky the
         two are the same. Under a sky image the subsets' noise then comes from the transmittances alone:
         bonsai_sky 0.0343 -> 0.0304 at 16 spp (128x128, the same time). (Default: ``radiance``)
     * - sky_stride
       - |int|
       - The same for the 12 sky cones of a surface point: 1/q of them, drawn per pixel sample by
         ``ambient_selection``. (Default: 6, two sky cones per surface point and pixel sample; ``paper`` and
         ``improved``: 1)
     * - sky_sub_cones
       - |int|
       - How a surface's sky cone is traced: 3, its three sub-cones about its axis; 1, one sub-cone (the split
         table's narrower Gaussians) along the axis itself, a direction drawn in the cone's cell of the
         hemisphere, so that the directions keep the cells' cosine-weighted measure (the floor under a
         slab exact at depths 0.5 and 2, against -0.2 % / +0.8 % with three). Two cones of one sub-cone
         each cost less than one of three and spread over more of the hemisphere: with ``sky_stride`` 6 against
         one cone of three (12), engine_cut and engine_floor at 64 spp 0.73x / 0.73x the error^2 x CPU time,
         at 16 spp 0.86x / 0.77x, at 256 spp 0.0050 -> 0.0046 / 0.0032 -> 0.0030 (128x128, in one process). With
         ``split_near_field`` (else 3). (Default: 1; ``paper``, ``improved`` and ``accurate``: 3)
     * - sphere_visibility
       - |string|
       - With surfaces beside the medium and ``cone_sampling``: ``sub_cone`` tests each sphere cone's
         sub-cones against the surfaces along their own sampled directions, ``cone`` the whole cone along
         one direction drawn in it (the visibility and the transmittance then averaged apart). A fish lying
         on a floor under ``both`` (unseen, 64 px, 256 spp): 0.033 -> 0.018, its mean -1.9 % -> -0.5 %.
         (Default: ``sub_cone``)
     * - sun_samples
       - |int|
       - With ``cone_sampling``: directions drawn in each sun's disk per surface point (a lattice shift of
         one 2D sample), each a ray test and a cone along it. 2 halves the variance of a soft shadow on
         a surface for about a quarter more time on engine_cut (1.1-1.2x lower error^2 x time on engine_cut and
         engine_floor, scratch). (Default: 2)
     * - env_prefilter
       - |bool|
       - Light each cone with the environment's mean radiance over the cone (an ``envmap`` prefiltered per
         kind of cone, once per scene) instead of its radiance on the axis, which a compact bright region
         (a sun in the sky image) turns into bright speckles. (Default: true)
     * - env_suns
       - |bool|
       - With ``env_prefilter``: an ``envmap``'s compact bright regions (a sun in the sky image: within 15
         degrees, brighter than 20x the sky's median, 2 % of its power or more) are lit as suns, each by a
         shadow cone of its size, and the cones see the rest of the sky (``integrators/env_suns.py``);
         without it such a sun lights through the mean transmittance of its sphere cone's cell, and its
         shadows are lost. (Default: true)
     * - sphere_radiance
       - |string|
       - Under an ``envmap`` whose suns ``env_suns`` took out: ``sub_cone`` reads the sky along each
         sub-cone's sampled direction of a sphere cone of an isotropic lobe and of the AO cone (prefiltered
         over half a sub-cone) and weights that sub-cone's transmittance by it; ``cone`` reads it once per
         cone (its mean over the cone). On ``configs/bonsai_sky.toml`` at 256 spp (64x64, scratch) 0.0205
         -> 0.0144 on the object for the sphere cones, and 0.0145 -> 0.0124 (128x128) for the AO cone as
         well. (Default: preset's; ``sub_cone`` for ``sampled``)
     * - shadow_min_angle
       - |float|
       - Half-angle in degrees of the cone traced toward a ``directional`` (delta) light, a ``point`` or a
         ``spot``. (Default: 0.1)
     * - emission_absorption
       - |bool|
       - No lighting at all (in-scattered radiance 1): the emission-absorption floor of the benchmark. (Default: false)
     * - hide_emitters
       - |bool|
       - Hide the environment seen directly through the medium. (Default: false)

    The integrator reads the scene: the one medium (``heterogeneous`` with a ``gridvolume`` extinction, or
    ``homogeneous``) inside a ``cube`` with a ``null`` BSDF; its phase function (``cone_phase``,
    ``isotropic``, ``hg``, ``blendphase`` of these); and its emitters: ``constant``/``envmap`` (ambient:
    the AO cone toward the eye for a ``cone_phase`` lobe, a sphere of cones for other lobes) and
    ``directional``/``cone_light`` (a shadow cone toward each, weighted by the phase function toward it)
    and ``point``/``spot`` (a thin shadow cone toward the light, ending there; the radiance arriving, the
    intensity x a spot's falloff / r^2, from the emitter itself).
    It computes volpath's single-scattering solution (``max_depth=2``) of that scene, with every
    transmittance toward a light replaced by the paper's Gaussian cone transparency, and refuses what it
    cannot represent with an error that names the plugin. Only what the scene needs is computed: no AO
    cones without an environment emitter, no shadow cone where the phase function is zero toward the light,
    no lighting where the extinction or the albedo is zero, no marching through empty blocks.

    Opaque surfaces beside the medium (:mod:`.surfaces`: any shape whose BSDF reflects diffusely or
    glossily only; delta, transmissive and ``null`` BSDFs are refused by name): the camera ray stops at the
    first one, behind the medium in front of it; a surface point is lit directly, as volpath with
    ``max_depth=2`` does, by each sun through a cone toward it and by the environment through 12 cones of a
    cosine-weighted hemisphere, times the BSDF's ``eval`` toward each cone axis (exact for ``diffuse``, an
    approximation for glossy BSDFs) and a hard ray test against the other surfaces. The surfaces occlude the
    medium's own cones by the same ray test. Not with ``light_cache`` (refused).
    """

    plugin = "gaussian_cone"

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        self.preset, self.options = read_options(self.params)
        self._rendering = None  # (set-up, the pilot's choice) of the render in progress (:meth:`render`)

    def to_string(self):
        o = self.options
        return (f"GaussianConeIntegrator[preset={self.preset}, split={o.split}, shadow_split={o.shadow_split}, "
                f"step_size={o.step_size}, light_cache={o.light_cache}]")

    def precompute_bytes(self) -> int:
        """Device memory of the last render's pyramid and light-cache grid (bytes)."""
        cache = self.precomputed("light_cache_grid", None)
        return self.precomputed("pyramid")[0].nbytes + (cache.nbytes if cache is not None else 0)

    def cone_T(self, b: GaussianConeSetup, kind, p, axis, half_angle_deg, max_dist, active, sample=None,
               visible=None, radiance=None, sphere_sub_cones: int = 3):
        """Transmittance of the cone ``kind`` (its sample table; the half-angle is the table's); with
        ``radiance(d)``, the mean of radiance x transmittance over its sub-cones' directions; a sphere cone
        traces ``sphere_sub_cones`` of its 3 sub-cones."""
        o = self.options
        kappa = opaque(o.max_step_depth) if math.isfinite(o.max_step_depth) else None
        sub = sphere_sub_cones if kind == "sphere" else None
        return cone_transmittance(b.pyr, b.tables, kind, b.lighting.medium, p, axis, max_dist, active, kappa,
                                  o.split_near_field, b.occ, sample, o.sampled_axes, visible=visible,
                                  radiance=radiance, sub_cones=sub)

    def inscattered(self, b: GaussianConeSetup, p, wi, active, sample=None, surfaces=None, subset=None,
                    sphere_sub_cones: int = 3):
        """Radiance scattered toward wi at p per unit albedo (the lighting's S, or 1 for emission-absorption);
        ``surfaces`` (a :class:`~.surfaces.SurfaceLighting`, or None) occlude every cone by a ray test; each
        sphere cone traces ``sphere_sub_cones`` of its sub-cones."""
        if self.options.emission_absorption:
            return mi.Color3f(1.0)
        cache = b.cache
        ambient = sun_T = None
        if cache is not None and "ambient" in cache.textures:
            a = cache.lookup("ambient", p)
            ambient = mi.Color3f(a[0], a[1], a[2])
        if cache is not None and "shadow" in cache.textures:
            shadow, slot = cache.lookup("shadow", p), {i: k for k, i in enumerate(b.cached_suns)}
            sun_T = lambda i: shadow[slot[i]] if i in slot else None  # noqa: E731
        cone_T = lambda *a, **k: self.cone_T(b, *a, sample=sample, sphere_sub_cones=sphere_sub_cones,  # noqa: E731
                                             **k)
        if surfaces is not None:
            cone_T = surfaces.occluding(cone_T, sample, self.options.sphere_visibility == "sub_cone")
        # with a cone sample the sphere of cones turns about wi by a random angle of its own (its fourth value:
        # turned by a value that also places the sub-cones in their cells, the two were correlated): the
        # sphere's fixed directions average out
        rotation = None if sample is None else sample[3] * (2 * math.pi)
        sun_dir = None if sample is None else lambda axis, ha: in_cone(axis, ha, sample)  # noqa: E731
        pilot = None
        if PILOT in b.tables.specs:  # the sphere cones' control variate: the coarse cone along each axis
            L_ao = opaque(b.lighting.L_ao)
            pilot = lambda d: self.cone_T(b, PILOT, p, d, 0.0, L_ao, active)  # noqa: E731
        return b.lighting.inscattered(p, wi, active, cone_T, ambient=ambient, sun_T=sun_T, rotation=rotation,
                                      subset=subset, sun_dir=sun_dir,
                                      by_radiance=self.options.ambient_selection == "radiance", pilot=pilot)

    def stratified_positions(self, sensor) -> bool:
        """Whether :meth:`render` stratifies the pixel positions itself (the ``independent`` sampler with
        ``stratify``)."""
        return self.options.stratify and sensor.sampler().class_name() == "IndependentSampler"

    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        """Mitsuba's render, except under the ``independent`` sampler with ``stratify``: then each pixel's
        sample positions are stratified (:func:`~.render_loop.render_stratified`). Where the scene leaves
        the sampling of its lighting to the pilot, the pilot runs first (once per scene: :meth:`tuned`)."""
        s = scene.sensors()[sensor] if isinstance(sensor, int) else sensor
        b = prepare(self, scene)  # once per render: sample() traces with it (a set-up reads the whole scene)
        try:
            self._rendering = (b, None)  # the pilot's passes trace with it too (each names its candidate)
            self._rendering = (b, self.tuned(scene, s, b))
            if self.stratified_positions(s):
                return render_stratified(self, scene, s, seed, spp, develop, evaluate)
            return mi.SamplingIntegrator.render(self, scene, s, seed, spp, develop, evaluate)
        finally:
            self._rendering = None

    def fixed_tuning(self, lighting) -> Tuning:
        """The sampling of the lighting without the pilot: the options' ``sphere_stride`` (0: 4 x
        :func:`stride_scale`) and ``shading_points`` (0: :func:`points_per_sample`)."""
        o = self.options
        return Tuning(o.sphere_stride or DEFAULT_SPHERE_STRIDE * stride_scale(o.sphere_cones),
                      o.shading_points or points_per_sample(lighting),
                      o.sphere_sub_cones or 3)

    def tuning_candidates(self, lighting) -> list[Tuning]:
        """What the pilot compares for this scene (:func:`~.tuning.sphere_candidates`), or [] where it does
        not run: ``pilot_pixels`` 0, nothing left free (``sphere_stride`` and ``shading_points`` both set),
        no sphere of cones, or a sampling the options do not draw per sample (``shading=steps``,
        ``light_cache``, ``emission_absorption``). The sub-cones are free where ``sphere_sub_cones`` is 0
        and the cones' directions are sampled (``cone_sampling``, ``split_near_field``: fewer sub-cones
        are unbiased only then)."""
        o = self.options
        if (not o.pilot_pixels or o.shading != "sampled" or o.light_cache or o.emission_absorption
                or not lighting.traces_sphere or (o.sphere_stride and o.shading_points)):
            return []
        sub_free = not o.sphere_sub_cones and o.cone_sampling and o.split_near_field
        return sphere_candidates(self.fixed_tuning(lighting), not o.sphere_stride, not o.shading_points, sub_free,
                                 stride_scale(o.sphere_cones))

    def tuned(self, scene, sensor, setup: GaussianConeSetup | None = None) -> Tuning:
        """The sampling of the lighting for ``scene`` seen by ``sensor``: the pilot's choice
        (:func:`~.tuning.tune` through ``sensor``, cached on the content of the medium, the emitters, the
        surfaces, the options and whether the pixel positions are stratified, so that a moved camera or
        another film keeps it) where :meth:`tuning_candidates` has any, else :meth:`fixed_tuning`. ``setup``:
        the scene's :func:`~.gaussian_setup.prepare`, where the caller has it."""
        b = setup if setup is not None else prepare(self, scene)
        candidates = self.tuning_candidates(b.lighting)
        if not candidates:
            self.forget("tuning")
            return self.fixed_tuning(b.lighting)
        lt = b.lighting
        # not the view: the choice follows the volume and its lighting, and a moving camera keeps it
        key = content_key(b.key, repr(self.options), plugin_key(lt.medium.phase_function()), lt.emitters_key,
                          self.stratified_positions(sensor),
                          *[plugin_key(x) for x in surface_shapes(scene, self.plugin)])
        o = self.options
        report = self.cached("tuning", key, lambda: tune(self, scene, sensor, candidates, o.sphere_cones,
                                                         o.pilot_pixels))
        return report["chosen"]

    def tuning_report(self) -> dict | None:
        """The last pilot's measurements and choice (:func:`~.tuning.tune`), or None where none ran for the
        last render's scene."""
        return self.precomputed("tuning", None)

    def subset_uniform(self, sampler, active, q: int, strata=None, dim: int = 1):
        """The uniform sample in [0, 1) that draws a subset of 1/q of the cones (a dimension of the sampler's
        own, which ``multijitter`` stratifies, and :class:`~.render_loop.PixelStrata` ``strata`` under
        ``independent``), or None (q = 1) to trace every cone."""
        if q == 1:
            return None
        u = sampler.next_1d(active)
        return u if strata is None else strata.uniform_1d(u, dim)

    @classmethod
    def cone_sample(cls, sampler, active, strata=None, dim: int = 3) -> list:
        """A cone's uniform values [x, y, turn, sphere turn]: x, y place its directions in their cells (2D
        stratified, dimension ``dim``), turn turns a split cone's pattern (:func:`~.cone_kernels.split_turn`)
        and sphere turn the sphere of cones about wi, from a second 2D sample of the sampler, independent of
        x and y. Under ``strata`` each turn is stratified in 1D by a permutation of its own (dimensions
        ``dim`` + 6 and + 7): as one 2D stratified sample their cells followed x's by a linear map over a
        pixel's samples, and the error under ``independent`` fell only from 0.057 to 0.040 between 16 and 64
        spp on an unseen sky scene (hydrogen_atom_sk2; turned by x and y, as before, 0.042 / 0.023; now
        0.041 / 0.019, scratch)."""
        u = cls.sample_2d(sampler, active, strata, dim)
        v = sampler.next_2d(active)
        if strata is None:
            return [u[0], u[1], v[0], v[1]]
        return [u[0], u[1], strata.uniform_1d(v[0], dim + 6), strata.uniform_1d(v[1], dim + 7)]

    @staticmethod
    def sample_2d(sampler, active, strata=None, dim: int = 3):
        """``sampler.next_2d``, stratified in 2D over the pixel's samples by ``strata`` where given (its grid of
        cells permuted by dimension ``dim``; at 64 spp under ``independent`` on engine_floor 0.0069 against
        0.0077 for a Latin hypercube of dimensions dim and dim + 1, scratch)."""
        u = sampler.next_2d(active)
        if strata is None:
            return u
        return strata.uniform_2d(u, dim)

    def sample(self, scene, sampler, ray, medium=None, active=True, strata=None, tuning=None):
        """Mitsuba's ``sample``; ``strata`` (:class:`~.render_loop.PixelStrata`, from :meth:`render` under the
        ``independent`` sampler, with ``stratify``) stratifies the integrator's own dimensions over each
        pixel's samples: the quantile offset, the subsets of ambient cones, the cones' and the sky's 2D
        samples. ``tuning`` (a :class:`~.tuning.Tuning`, the pilot's candidate) overrides the sampling of
        the lighting: within :meth:`render` the one :meth:`tuned` chose for its scene, outside it (a call
        of its own) :meth:`fixed_tuning`, never another scene's choice."""
        o = self.options
        strata = strata if o.stratify else None
        if self._rendering is not None:
            b, chosen = self._rendering
        else:
            b, chosen = prepare(self, scene), None
        if tuning is None:
            tuning = chosen if chosen is not None else self.fixed_tuning(b.lighting)
        stride = tuning.sphere_stride
        surf = surface_setup(self, scene, b)  # None without surfaces: the volume-only kernel is unchanged
        ray = mi.Ray3f(ray)
        if surf is not None:
            si = surf.first_hit(ray, active)
        active, t0, t1 = box_span(b.lighting.box, ray, active, medium)  # Mitsuba's sensor medium
        if surf is not None:  # the primary march ends at the first surface
            t1 = dr.minimum(t1, si.t)
        if o.shading == "sampled":
            # one stratification offset per pixel sample; the cones' 2D sample follows the R2 sequence over
            # the points of one pixel sample
            xi = sampler.next_1d(active)
            if strata is not None:
                xi = strata.by_index(xi)
            u0 = self.cone_sample(sampler, active, strata, 3) if o.cone_sampling else None
            u_sub = self.subset_uniform(sampler, active, stride, strata, 1)

            def lit_at(p, wi, lit, k):
                u = None if u0 is None else [u0[c] + mi.Float(k) * R2[c % 2] for c in range(4)]
                # the points of one pixel sample take successive subsets of the sphere of cones
                sub = None
                if u_sub is not None:
                    v = u_sub + mi.Float(k) * opaque(1.0 / stride)
                    sub = (v - dr.floor(v), stride)
                return self.inscattered(b, p, wi, lit, u, surf, sub, tuning.sphere_sub_cones)

            kappa = opaque(o.max_step_depth) if math.isfinite(o.max_step_depth) else None
            L, T = march_quantiles(b.lighting.medium, ray, t0, t1, active, xi, lit_at,
                                   n_points=tuning.shading_points,
                                   step=b.step, termination=o.termination, kappa=kappa, occ=b.occ,
                                   majorant_step=o.majorant_step or None)
        else:
            L, T = march_steps(b.lighting.medium, ray, t0, t1, active, sampler,
                               lambda p, wi, lit, _s: self.inscattered(b, p, wi, lit, surfaces=surf),
                               step=b.step, termination=o.termination, max_step_depth=o.max_step_depth,
                               shade_at="expected" if math.isfinite(o.max_step_depth) else "centre", occ=b.occ)
        if surf is not None:  # the surface's direct lighting, seen through the medium in front of it
            hit = si.is_valid()
            u_sky = self.sample_2d(sampler, hit, strata, 5)
            u_cone = self.cone_sample(sampler, hit, strata, 7) if o.cone_sampling else None
            u_sel = self.subset_uniform(sampler, hit, o.sky_stride, strata, 2)
            L += dr.select(active, T, 1.0) * surf.radiance(si, hit, u_sky, u_cone,
                                                           None if u_sel is None else (u_sel, o.sky_stride),
                                                           by_radiance=o.ambient_selection == "radiance")
        if b.lighting.env is not None and not o.hide_emitters:
            bg = b.lighting.env_radiance(ray.d, mi.Bool(True))
            L += dr.select(active, T, 1.0) * (bg if surf is None else dr.select(si.is_valid(), 0.0, bg))
        return L, mi.Bool(True), []


__all__ = ["GaussianConeIntegrator", "PRESETS", "UnsupportedSceneError", "points_per_sample"]
