"""Marches through the medium, written once: the primary ray's step march, and the Simpson optical-depth
march that the quantile shading, the cones' near field and the references use.

Every march here shares three devices:

- empty-space leaping over the blocks of an :class:`~.occupancy.Occupancy` grid, by whole steps, so that a
  jittered march keeps its phase (landing on block faces would align the samples of every pixel sample,
  which biases a coarse march);
- step shortening by optical depth (``kappa``): a step's optical depth stays below kappa, probed at its
  start (and its middle), since dense surfaces are thinner than a voxel;
- opaque scalars for every float, so that a new value does not recompile.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

from .medium import coefficients, extinction, one_minus_exp, opaque


def leap(occ, ray, t, active, h):
    """(t moved on by whole steps h toward the exit of the block of ``occ`` it is in if that block is empty,
    else unchanged; whether it is empty; the block's majorant; where the ray leaves the block)."""
    m, t_exit = occ.block(ray, t, active)
    empty = active & (m <= 0)
    return dr.select(empty, t + dr.floor((t_exit - t) / h) * h, t), empty, m, t_exit


def skip_unless(cond, true_fn, false_fn, *args):
    """true_fn(*args) where cond, else false_fn(*args), as a branch: on the CPU a masked lookup costs what an
    active one does, and a branch skips it for every packet of lanes that has no lane needing it (the
    long steps of thin blocks need no probe: emission-absorption 0.88 -> 0.70 s on engine_moderate at
    128x128, 64 spp, scratch)."""
    return dr.if_stmt(args=args, cond=cond, true_fn=true_fn, false_fn=false_fn)


def shorten(seg, kappa, sigma_t):
    """seg, shortened so that seg * sigma_t stays below kappa."""
    return dr.minimum(seg, kappa / dr.maximum(sigma_t, 1e-30))


#: box_span's ``medium`` when the caller does not say which medium its rays start in
UNSAID = object()


def starts_in_medium(medium) -> mi.Bool:
    """Per lane, whether rays start in a medium: ``medium`` as Mitsuba's render loop passes it to ``sample``
    (the sensor's; None or a null pointer for none)."""
    return mi.Bool(False) if medium is None else (mi.MediumPtr(medium) != None)  # noqa: E711


def box_span(box, ray, active, medium=UNSAID):
    """(active, t0, t1): where the ray is inside the box (t0 >= 0).

    ``medium``: the medium the ray starts in, as Mitsuba's render loop passes it to ``sample`` (the
    sensor's; None or a null pointer for none). A ray that starts inside the box then sees the medium only
    if it starts in one: Mitsuba's convention, by which volpath sees nothing of a cube's interior from a
    sensor inside it without a ``medium`` (its rays leave the cube through a face). Not given: every ray
    inside the box sees the medium from its origin."""
    hit, t0, t1 = box.bbox().ray_intersect(ray)
    active = mi.Bool(active) & hit
    if medium is not UNSAID:
        active &= starts_in_medium(medium) | (t0 >= 0)
    t0 = dr.maximum(t0, 0.0)
    return active & (t1 > t0), t0, t1


#: Where a primary step is shaded: its centre (the paper), the expected scattering depth inside it with the
#: extinction constant across the step, or a point drawn from the step's own scattering density with the
#: extinction linear across the step (what a Monte Carlo reference needs; see :func:`march_steps`).
SHADE_AT = ("centre", "expected", "sampled")


def march_steps(medium, ray, t0, t1, active, sampler, inscattered, *, step: float, termination: float,
                shade_at: str = "centre", max_step_depth: float = math.inf, occ=None):
    """The paper's march: L = sum_k T_k (1 - e^{-tau_k}) albedo_k S(x_k), composited front to back (METHOD 1.10).

    Steps of ``step`` (world) from a jittered grid tile [t0, t1] (the first ends at t0 + u step, u from the
    sampler). With a finite ``max_step_depth`` a step is shortened so that its optical depth stays below
    that value (sigma_t probed at its start and middle), and the next step continues toward the same grid
    point. The march stops once T < ``termination``. ``inscattered(p, wi, active, sampler)`` is the radiance
    scattered toward wi per unit albedo at the shading point x_k; the sampler is part of the loop state, so
    it may draw from it.

    ``shade_at`` (:data:`SHADE_AT`): ``centre`` and ``expected`` read sigma_t and albedo at the step centre
    (tau_k = sigma_t h_k) and light the centre or the mean scattering depth of that constant-extinction
    step. ``sampled`` reads sigma_t at the step ends, takes it linear in between (trapezoid tau_k) and
    lights a point drawn from that step's scattering density sigma(t) T(t), with the albedo there: in dense
    media the scattering point then stays near the material's front, where a constant-extinction step
    misplaces it (measured: +15 % on a coarse opaque volume at 0.5 voxel steps).
    Returns (L (Color3f), T (Float): the transmittance of [t0, t1], 0 where the march stopped at the
    termination before t1: what lies behind is then hidden, as the light scattered there is left out).
    """
    h = opaque(step)
    h_min = opaque(1e-3 * step)
    thr = opaque(termination)
    adaptive = math.isfinite(max_step_depth)
    kappa = opaque(max_step_depth if adaptive else 1.0)
    sampled = shade_at == "sampled"
    wi = -ray.d

    def cond(a, grid, sig_a, T, L, sampler):
        return active & (a < t1) & (T > thr)

    def body(a, grid, sig_a, T, L, sampler):
        if occ is not None:
            a_leap = leap(occ, ray, a, active, h)[0]
            leapt = a_leap > a
            grid = dr.select(leapt, a_leap + h, grid)
            if sampled:
                sig_a = dr.select(leapt, extinction(medium, ray(a_leap), active), sig_a)
            a = a_leap
        end = dr.minimum(grid, t1)
        seg = end - a
        if adaptive:
            seg = shorten(seg, kappa, sig_a if sampled else extinction(medium, ray(a), active))
            seg = shorten(seg, kappa, extinction(medium, ray(a + 0.5 * seg), active))
            seg = dr.maximum(seg, dr.minimum(h_min, end - a))
        e = dr.select(seg >= end - a, end, a + seg)
        seg = e - a
        if sampled:
            sig_b = extinction(medium, ray(e), active)
            tau = 0.5 * (sig_a + sig_b) * seg
            one_minus = one_minus_exp(tau)
            lit = active & (tau > 0)
            # invert the optical depth sig_a x + k x^2 / 2 = tau*, tau* ~ e^{-tau} on [0, tau]
            tau_s = -dr.log(dr.maximum(1 - sampler.next_1d(lit) * one_minus, 1e-30))
            k = (sig_b - sig_a) / dr.maximum(seg, 1e-30)
            den = sig_a + dr.safe_sqrt(sig_a * sig_a + 2 * k * tau_s)
            x = dr.select(den > 0, 2 * tau_s / dr.maximum(den, 1e-30), 0.5 * seg)
            p_shade = ray(a + dr.clip(x, 0.0, seg))
            sigma_s, st = coefficients(medium, p_shade, lit)
        else:
            sig_b = sig_a
            sigma_s, st = coefficients(medium, ray(0.5 * (a + e)), active)
            tau = st * seg
            one_minus = one_minus_exp(tau)
            lit = active & (tau > 0)
            if shade_at == "centre":
                p_shade = ray(0.5 * (a + e))
            else:  # mean scattering depth in a step of constant extinction, from its start
                depth = dr.select(tau > 1e-3, 1 / dr.maximum(st, 1e-30)
                                  - seg * dr.exp(-tau) / dr.maximum(one_minus, 1e-30), 0.5 * seg)
                p_shade = ray(a + depth)
        albedo = dr.select(st > 0, sigma_s / dr.maximum(st, 1e-30), 0.0)
        lit &= dr.max(albedo) > 0  # no lighting where nothing scatters
        S = inscattered(p_shade, wi, lit, sampler)
        L = L + dr.select(lit, T * one_minus * albedo * S, 0.0)
        grid = dr.select(e >= grid, grid + h, grid)
        return e, grid, sig_b, T * dr.exp(-tau), L, sampler

    first = t0 + sampler.next_1d(active) * h
    sig0 = extinction(medium, ray(t0), active) if sampled else mi.Float(0.0)
    state = (mi.Float(t0), first, sig0, mi.Float(1.0), mi.Color3f(0.0), sampler)
    a, _, _, T, L, _ = dr.while_loop(state, cond, body, labels=("a", "grid", "sig_a", "T", "L", "sampler"),
                                     label="primary")
    return L, dr.select(a < t1, 0.0, T)  # the rest of a terminated ray is unknown, at most the termination


def primary_radiance(lighting, sampler, ray, active, inscattered, *, step, termination, shade_at="centre",
                     max_step_depth=math.inf, hide_emitters=False, occ=None, medium=UNSAID):
    """The radiance of a camera ray: :func:`march_steps` through the lighting's box, plus the environment
    seen through it unless ``hide_emitters``; ``medium``: the one the ray starts in (:func:`box_span`).
    Returns Color3f."""
    ray = mi.Ray3f(ray)
    active, t0, t1 = box_span(lighting.box, ray, active, medium)
    L, T = march_steps(lighting.medium, ray, t0, t1, active, sampler, inscattered, step=step,
                       termination=termination, shade_at=shade_at, max_step_depth=max_step_depth, occ=occ)
    if lighting.env is not None and not hide_emitters:
        L += dr.select(active, T, 1.0) * lighting.env_radiance(ray.d, mi.Bool(True))
    return L


def read_march_params(obj, p, *, shade_at: str, max_step_depth: float | None = 0.5,
                      sphere_cones_min: int = 1) -> None:
    """Set the parameters every step-marching peer shares on ``obj``, read from Params ``p``: cone lengths,
    primary march, sky cones, background."""
    obj.occlusion_distance = p.float("occlusion_distance", -1.0)
    obj.shadow_distance = p.float("shadow_distance", -1.0)
    obj.step_size = p.float("step_size", 0.5, lo=1e-3, hi=64.0)
    obj.termination = p.float("termination", 0.01, lo=0.0, hi=1.0)
    if max_step_depth is not None:
        obj.max_step_depth = p.float("max_step_depth", max_step_depth, lo=1e-3, hi=math.inf)
    obj.shade_at = p.choice("shade_at", shade_at, SHADE_AT)
    obj.sphere_cones = p.int("sphere_cones", 8, lo=sphere_cones_min, hi=64)
    obj.hide_emitters = p.bool("hide_emitters", False)


#: The longest step ``majorant_step`` allows, in steps. Against volpath on engine_moderate at 128x128 and 256 spp
#: (scratch): the default's error 0.0046, with majorant_step 0.1 uncapped 0.0061 (steps ending on block faces,
#: many voxels long), capped at 2 / 4 / 8 steps kept on the grid 0.0049 / 0.0050 / 0.0051 at 0.8 / 0.7 / 0.65x
#: the time.
LONG_STEPS = 4


def optical_depth(medium, ray, t0, t1, active, *, step, tau_max, kappa=None, probe_mid=True, occ=None,
                  tau_star=None, tau0=None, majorant_step=None, checkpoints: int | None = None):
    """March the optical depth from t0 (where it is tau0) toward t1; with tau_star, stop where it is reached.

    Simpson steps of ``step`` (world, a Float or a Python float) from t0, two extinction lookups a step (the
    end value is carried into the next): along a ray the trilinear extinction is a cubic inside a voxel,
    which the midpoint rule misses by a large fraction where a dense surface rises. With ``kappa`` a step
    is shortened so that its optical depth stays below kappa, probed at its start (and, with
    ``probe_mid``, its middle); empty blocks of ``occ`` are leapt over by whole steps. With
    ``majorant_step`` (an optical depth), a step in a block of ``occ`` whose majorant m says that even a
    step of length majorant_step / m gathers at most that depth runs that long, rounded down to whole
    steps, to the block's exit and :data:`LONG_STEPS` steps at most: thin matter is marched by optical
    depth, not by voxels. The march stops once the depth reaches ``tau_max``.

    Returns (t, tau, x, found): the start of the step in which tau_star is reached, the optical depth there,
    the point inside the step where it is reached (the extinction taken as the parabola through the step's
    three values), and whether it was; or the end of the march (x = t0, found False). Resuming from the
    returned start repeats the same steps. With ``checkpoints`` C (and no tau_star) it also returns the
    checkpoints: the start (t, tau) of the first step past each of C marks that divide [t0, t1] into C + 1
    equal parts (t = t0, tau = tau0 where the march never got there); resuming from one repeats the same
    steps too, so a later march to a depth can start from the last checkpoint below it instead of from t0."""
    h = step if isinstance(step, mi.Float) else opaque(step)
    h_min = 1e-3 * h
    tau_lim = opaque(tau_max)
    maj_step = None if majorant_step is None else opaque(majorant_step)

    def sig(t, act=active):
        return extinction(medium, ray(t), act)

    n_marks = checkpoints or 0
    marks = [t0 + (t1 - t0) * opaque((j + 1) / (n_marks + 1)) for j in range(n_marks)]

    def cond(t, tau, s_a, x_t, done, cp_t, cp_tau):
        return active & ~done & (t < t1) & (tau < tau_lim)

    def body(t, tau, s_a, x_t, done, cp_t, cp_tau):
        # a step starting past mark j whose predecessor did not: the checkpoint of mark j (whole-step leaps
        # included, since a leap moves t before the step is taken)
        for j in range(n_marks):
            first = active & (t >= marks[j]) & (cp_t[j] < marks[j])
            cp_t[j], cp_tau[j] = dr.select(first, t, cp_t[j]), dr.select(first, tau, cp_tau[j])
        return (*_step(t, tau, s_a, x_t, done), cp_t, cp_tau)

    def _step(t, tau, s_a, x_t, done):
        h_t = h
        if occ is not None:
            t_leap, empty, m, t_exit = leap(occ, ray, t, active, h)
            # inside an empty block (its majorant covers the trilinear reach past its faces) sigma_t is 0
            s_a = dr.select(empty, 0.0, s_a)
            t = t_leap
            if majorant_step is not None:
                # a whole number of steps, at most LONG_STEPS: the march keeps its grid, and a thin block's
                # structure is still sampled (longer steps: a bias, measured)
                long_h = dr.minimum(dr.minimum(t_exit - t, maj_step / dr.maximum(m, 1e-30)), LONG_STEPS * h)
                h_t = dr.select(empty, h, dr.maximum(h, dr.floor(long_h / h) * h))
        seg = dr.maximum(dr.minimum(h_t, t1 - t), 0.0)
        # lookups the majorant makes unnecessary are masked off (exact: the step stays within the block's reach)
        within = None if occ is None else active & (t + seg - t_exit <= occ.reach)
        if kappa is not None:
            seg = shorten(seg, kappa, s_a)
            if probe_mid and within is None:
                seg = shorten(seg, kappa, sig(t + 0.5 * seg))
            elif probe_mid:  # s_t <= m: no shortening possible where m seg <= kappa
                need = active & ~(within & (m * seg <= kappa))
                seg = skip_unless(need, lambda seg, t: shorten(seg, kappa, sig(t + 0.5 * seg, need)),
                                  lambda seg, t: seg, seg, t)
            seg = dr.maximum(seg, dr.minimum(h_min, t1 - t))
        if within is None:
            s_m, s_b = sig(t + 0.5 * seg), sig(t + seg)
        else:
            look = active & ~(empty & within)
            s_m, s_b = skip_unless(look, lambda seg, t: (sig(t + 0.5 * seg, look), sig(t + seg, look)),
                                   lambda seg, t: (mi.Float(0.0), mi.Float(0.0)), seg, t)
        d_tau = seg * (s_a + 4 * s_m + s_b) / 6
        if tau_star is None:
            return t + seg, tau + d_tau, s_b, x_t, mi.Bool(False)
        done = (tau + d_tau >= tau_star) & (seg > 0)
        # invert tau(x) = int_0^x q, q the parabola through (0, s_a), (seg/2, s_m), (seg, s_b): Newton
        inv = 1 / dr.maximum(seg, 1e-30)
        c = 2 * (s_a + s_b - 2 * s_m) * inv * inv
        bq = (s_b - s_a) * inv - c * seg
        want = tau_star - tau
        x = seg * dr.clip(want / dr.maximum(d_tau, 1e-30), 0.0, 1.0)
        for _ in range(2):
            f = x * (s_a + x * (0.5 * bq + x * c / 3)) - want
            q = s_a + x * (bq + x * c)
            x = dr.clip(x - f / dr.maximum(q, 1e-6 * (s_a + s_m + s_b) + 1e-30), 0.0, seg)
        return dr.select(done, t, t + seg), dr.select(done, tau, tau + d_tau), \
            dr.select(done, s_a, s_b), t + x, done

    tau_init = mi.Float(0.0) if tau0 is None else mi.Float(tau0)
    state = (mi.Float(t0), tau_init, sig(mi.Float(t0)), mi.Float(t0), mi.Bool(False),
             [mi.Float(t0) for _ in range(n_marks)], [mi.Float(tau_init) for _ in range(n_marks)])
    t, tau, _, x_t, done, cp_t, cp_tau = dr.while_loop(
        state, cond, body, labels=("t", "tau", "s_a", "x_t", "done", "cp_t", "cp_tau"), label="optical_depth")
    if checkpoints is not None:
        return t, tau, x_t, done, list(zip(cp_t, cp_tau))
    return t, tau, x_t, done


#: Checkpoints of the march to T_tot (at each eighth of the span) from which the march to each shading
#: point resumes.
QUANTILE_CHECKPOINTS = 7


def march_quantiles(medium, ray, t0, t1, active, xi, inscattered, *, n_points: int, step: float,
                    termination: float, kappa=None, occ=None, majorant_step=None):
    """Lighting evaluations along the ray, at depths drawn from its scattering distribution: K =
    ceil(``n_points`` (1 - T_tot)) of them, at least 1, T_tot the ray's transmittance.

    The ray's scattering distribution in [t0, t1] has the CDF (1 - T(t)) / (1 - T_tot); the K points sit at
    its quantiles (k + xi) / K (``xi`` uniform, one per pixel sample: stratified), each weighted
    (1 - T_tot) / K: an unbiased estimate of the single-scattering integral for any K, whose points follow
    the opacity rather than a fixed step, so that a dense surface is lit where light scatters in it and
    empty or transparent stretches cost nothing. The march toward each quantile resumes where the previous
    one stopped, or from the first march's last checkpoint below it (:data:`QUANTILE_CHECKPOINTS`): the same
    steps, so the same points, for about 1 / (QUANTILE_CHECKPOINTS + 1) of a march per point instead of the
    stretch from the previous point. ``inscattered(p, wi, active, k)`` is the radiance scattered toward wi
    per unit albedo at the k-th point. Returns (L (Color3f), T (Float)): T the transmittance of [t0, t1] for
    what lies behind the ray's span (a background, a surface), 0 where the march stopped at the
    termination: there the rest of the ray is unknown, and e^{-tau} at the stop, the termination itself, lit
    the background behind a dense volume by that fraction (an unseen scene, AO, its background seen: +1.5 %
    on the whole image)."""
    tau_max = -math.log(max(termination, 1e-12))
    march = dict(step=step, tau_max=tau_max, kappa=kappa, occ=occ, majorant_step=majorant_step)
    t_end, tau_tot, _, _, cps = optical_depth(medium, ray, t0, t1, active, checkpoints=QUANTILE_CHECKPOINTS,
                                              **march)
    T_tot = dr.exp(-tau_tot)
    opacity = 1 - T_tot
    # K = ceil(n_points * opacity) points, at least 1: a ray through thin matter contributes little, and its
    # depth estimate is as stratified with one point (Neyman's allocation, points in proportion to the
    # weight 1 - T_tot); unbiased for any K
    n = dr.clip(mi.UInt32(dr.ceil(opacity * opaque(n_points))), 1, dr.opaque(mi.UInt32, n_points))
    inv_n = 1.0 / mi.Float(n)
    wi = -ray.d
    go = active & (T_tot < 1)

    def cond(k, t, tau, L):
        return go & (k < n)

    def body(k, t, tau, L):
        u = dr.minimum((mi.Float(k) + xi) * inv_n, 0.99999994)  # a stratified sampler may give xi = 1
        tau_star = -dr.log(dr.maximum(1 - u * opacity, 1e-30))
        for t_c, tau_c in cps:  # the first pass's last checkpoint below tau_star, if past where we are
            later = (t_c > t) & (tau_c < tau_star)
            t, tau = dr.select(later, t_c, t), dr.select(later, tau_c, tau)
        t, tau, t_s, found = optical_depth(medium, ray, t, t1, go, tau_star=tau_star, tau0=tau, **march)
        sigma_s, sigma_t = coefficients(medium, ray(t_s), go)
        albedo = sigma_s / dr.maximum(sigma_t, 1e-30)
        lit = go & found & (sigma_t > 0) & (dr.max(albedo) > 0)
        S = inscattered(ray(t_s), wi, lit, k)
        return k + 1, t, tau, L + dr.select(lit, opacity * inv_n * albedo * S, 0.0)

    state = (mi.UInt32(0), mi.Float(t0), mi.Float(0.0), mi.Color3f(0.0))
    _, _, _, L = dr.while_loop(state, cond, body, labels=("k", "t", "tau", "L"), label="shading_points")
    return L, dr.select((tau_tot >= opaque(tau_max)) & (t_end < t1), 0.0, T_tot)


__all__ = ["SHADE_AT", "UNSAID", "leap", "skip_unless", "shorten", "box_span", "march_steps", "primary_radiance",
           "read_march_params", "optical_depth", "march_quantiles"]
