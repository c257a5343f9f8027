"""Tests of the Monte Carlo ground-truth store (volcone.reference.groundtruth).

Scene: a cube with a null BSDF around a grey homogeneous medium under a constant emitter, seen by a
small perspective camera with a box filter, so batches are a few milliseconds each.
"""
import json
import os

import numpy as np
import pytest

import mitsuba as mi

from volcone.reference import groundtruth as gt


@pytest.fixture(scope="module", autouse=True)
def _variant_set():
    # conftest normally sets the variant; this keeps the file runnable on its own (pytest --noconftest).
    if mi.variant() is None:
        from volcone.backend import ensure_llvm

        ensure_llvm()
        mi.set_variant(os.environ.get("VOLCONE_VARIANT", "llvm_ad_rgb"))


def cube_scene(res=16, sigma_t=2.0, albedo=0.8):
    return mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent"}},
        "emitter": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "homogeneous", "sigma_t": sigma_t, "albedo": albedo}},
    })


class SceneFn:
    """scene_fn that counts its calls (or fails, to prove it is never called)."""

    def __init__(self, res=16, fail=False):
        self.res, self.fail, self.calls = res, fail, 0

    def __call__(self):
        self.calls += 1
        if self.fail:
            raise AssertionError("scene_fn must not be called on a cache hit")
        return cube_scene(self.res)


def payload(res=16, **extra):
    return {"scene": "test_cube", "sigma_t": 2.0, "albedo": 0.8, "res": res, **extra}


class Recorder:
    """Wraps gt._render_batch: records every batch image (and seed); optionally fails at call `fail_at`."""

    def __init__(self, monkeypatch, fail_at=None, nan_at=None):
        self.inner, self.images, self.seeds = gt._render_batch, [], []
        self.fail_at, self.nan_at = fail_at, nan_at
        monkeypatch.setattr(gt, "_render_batch", self)

    def __call__(self, scene, integrator, spp, seed):
        if self.fail_at is not None and len(self.images) == self.fail_at:
            raise KeyboardInterrupt("simulated kill")
        img = self.inner(scene, integrator, spp, seed)
        if self.nan_at is not None and len(self.images) == self.nan_at:
            img = img.copy()
            img[0, 0, 0] = np.nan
        self.images.append(img)
        self.seeds.append(seed)
        return img


def run(root, res=16, **kw):
    kw.setdefault("spp_per_batch", 4)
    kw.setdefault("progress", False)
    scene_fn = kw.pop("scene_fn", None) or SceneFn(res)
    return gt.render_reference(scene_fn, payload(res), root, **kw), scene_fn


def prefix_stats(images, n):
    """Independent mean / standard error / rel noise of the first n batch images."""
    x = np.stack(images[:n]).astype(np.float64)
    mean, se = x.mean(0), x.std(0, ddof=1) / np.sqrt(n)
    return mean, se, np.sqrt(np.mean(se**2)) / np.mean(mean)


# ------------------------------------------------------------------------------------------------ seeds

def test_seeds_repeat_and_are_independent():
    scene = cube_scene(16)
    integ = mi.load_dict(gt.integrator_dict(True))
    a = gt._render_batch(scene, integ, 4, 0)
    assert a.shape == (16, 16, 3) and a.dtype == np.float32
    assert np.array_equal(a, gt._render_batch(scene, integ, 4, 0)), "same seed must give the same image"
    b = gt._render_batch(scene, integ, 4, 1)
    assert not np.array_equal(a, b), "distinct seeds must give different images"
    # Noise of seeds 0 and 1 about a mean of other seeds is uncorrelated (|rho| ~ 1/sqrt(#pixels)).
    m = np.mean([gt._render_batch(scene, integ, 4, s) for s in range(2, 18)], axis=0)
    ra, rb = (a - m)[..., 0].ravel(), (b - m)[..., 0].ravel()
    inside = m[..., 0].ravel() > 0
    rho = np.corrcoef(ra[inside], rb[inside])[0, 1]
    assert abs(rho) < 0.25, rho


# ------------------------------------------------------------------------------------------------- keys

def test_key_stable_and_sensitive(monkeypatch):
    p = {"a": 1, "b": [1.5, 2], "c": {"x": "y"}}
    k = gt.reference_key(p)
    assert len(k) == 16 and all(c in "0123456789abcdef" for c in k)
    assert gt.reference_key({"c": {"x": "y"}, "b": (1.5, 2), "a": 1}) == k  # order, tuple vs list
    assert gt.reference_key({"a": np.float64(1.0), "b": np.array([1.5, 2.0]), "c": {"x": "y"}}) == k
    others = {gt.reference_key({**p, "a": 2}), gt.reference_key({**p, "d": None}),
              gt.reference_key(p, hide_emitters=False), gt.reference_key(p, seed_base=1),
              gt.reference_key(p, spp_per_batch=32)}
    assert k not in others and len(others) == 5
    import volcone

    monkeypatch.setattr(mi, "__version__", "0.0.0")
    k_mi = gt.reference_key(p)
    monkeypatch.setattr(volcone, "__version__", "0.0.0")
    assert len({k, k_mi, gt.reference_key(p)}) == 3, "versions must be part of the key"
    with pytest.raises(ValueError, match="JSON"):
        gt.reference_key({"t": object()})
    with pytest.raises(ValueError, match="JSON"):
        gt.reference_key({"nan": float("nan")})
    with pytest.raises(ValueError, match="dict"):
        gt.reference_key([1, 2])


def test_key_names_the_cache_folder(tmp_path):
    ref, _ = run(tmp_path, max_spp=8)
    assert ref.path == tmp_path / gt.reference_key(payload(), spp_per_batch=4)
    assert ref.key == ref.path.name


# ---------------------------------------------------------------------------------- statistics

def test_stderr_shrinks_and_matches_spread(tmp_path):
    res, spb = 32, 4
    a8, fn = run(tmp_path, res, max_spp=8 * spb)
    a32, fn2 = run(tmp_path, res, max_spp=32 * spb)  # continues the same key
    assert fn.calls == fn2.calls == 1 and a32.meta["n_batches"] == 32 and a32.spp == 128
    rms = lambda x: float(np.sqrt(np.mean(np.square(x, dtype=np.float64))))
    ratio = rms(a8.stderr) / rms(a32.stderr)
    assert 1.9 < ratio < 2.1, f"stderr should shrink as 1/sqrt(n): 8 -> 32 batches gave ratio {ratio}"
    abs_noise = lambda r: r.rel_noise * float(np.mean(r.mean, dtype=np.float64))  # rel_noise's definition
    assert abs_noise(a8) / abs_noise(a32) == pytest.approx(ratio, rel=1e-5)
    b32, _ = run(tmp_path, res, max_spp=32 * spb, seed_base=10_000)  # disjoint seeds: independent
    assert b32.path != a32.path
    spread = rms(a32.mean - b32.mean) / np.sqrt(np.mean(a32.stderr.astype(np.float64) ** 2
                                                        + b32.stderr.astype(np.float64) ** 2))
    assert 0.85 < spread < 1.15, f"difference of independent references / predicted stderr = {spread}"


def test_stored_statistics_match_batches(monkeypatch, tmp_path):
    rec = Recorder(monkeypatch)
    ref, _ = run(tmp_path, max_spp=6 * 4, seed_base=7)
    assert rec.seeds == list(range(7, 13))
    mean, se, rn = prefix_stats(rec.images, 6)
    np.testing.assert_allclose(ref.mean, mean, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(ref.stderr, se, rtol=1e-4, atol=1e-7)
    assert ref.rel_noise == pytest.approx(rn, rel=1e-5)
    m = ref.meta
    assert (m["spp"], m["n_batches"], m["spp_per_batch"], m["seeds"]) == (24, 6, 4, [7, 12])
    assert m["complete"] and m["stop_reason"] == "max_spp" and m["time_s"] > 0
    assert m["payload"] == payload() and m["versions"]["mitsuba"] == mi.__version__
    assert m["integrator"] == {"type": "volpath", "max_depth": 2, "hide_emitters": True}


# ------------------------------------------------------------------------------------------- cache

def test_cache_hit_does_no_work(tmp_path):
    ref, fn = run(tmp_path, max_spp=16)
    files = {p.name: p.stat().st_mtime_ns for p in ref.path.iterdir()}
    again = gt.render_reference(SceneFn(fail=True), payload(), tmp_path, spp_per_batch=4, max_spp=16,
                                progress=False)
    fewer = gt.render_reference(SceneFn(fail=True), payload(), tmp_path, spp_per_batch=4, max_spp=8,
                                progress=False)  # more spp than asked is fine
    assert {p.name: p.stat().st_mtime_ns for p in ref.path.iterdir()} == files, "a cache hit must not write"
    for r in (again, fewer):
        assert np.array_equal(r.mean, ref.mean) and np.array_equal(r.stderr, ref.stderr) and r.spp == 16
    for loaded in (gt.load_reference(ref.key, tmp_path), gt.load_reference(ref.path)):
        assert np.array_equal(loaded.mean, ref.mean) and np.array_equal(loaded.stderr, ref.stderr)
        assert loaded.meta == ref.meta


def test_more_spp_continues_and_equals_fresh_run(tmp_path):
    run(tmp_path / "a", max_spp=12)
    cont, fn = run(tmp_path / "a", max_spp=24)
    fresh, _ = run(tmp_path / "b", max_spp=24)
    assert fn.calls == 1 and cont.meta["n_batches"] == 6
    np.testing.assert_allclose(cont.mean, fresh.mean, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(cont.stderr, fresh.stderr, rtol=1e-4, atol=1e-7)


def test_killed_run_resumes_and_equals_uninterrupted(monkeypatch, tmp_path):
    rec = Recorder(monkeypatch, fail_at=3)
    with pytest.raises(KeyboardInterrupt):
        run(tmp_path / "a", max_spp=32)
    folder = tmp_path / "a" / gt.reference_key(payload(), spp_per_batch=4)
    assert not (folder / gt.META_FILE).exists()
    with np.load(folder / gt.STATE_FILE) as z:  # last good state: exactly the 3 finished batches
        assert z["batches"].tolist() == [0, 1, 2] and int(z["spp"]) == 12
        np.testing.assert_allclose(z["total"], np.sum(rec.images, axis=0, dtype=np.float64), rtol=1e-12)
    rec.fail_at = None
    resumed, _ = run(tmp_path / "a", max_spp=32)
    assert rec.seeds == list(range(8)), "resume must continue with the next seed, not restart"
    monkeypatch.undo()
    fresh, _ = run(tmp_path / "b", max_spp=32)
    np.testing.assert_allclose(resumed.mean, fresh.mean, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(resumed.stderr, fresh.stderr, rtol=1e-4, atol=1e-7)


def test_max_time_stops_sessions_then_completes(tmp_path):
    sessions = []
    while not sessions or not sessions[-1].complete:
        ref, fn = run(tmp_path / "a", max_spp=16, max_time_s=0)
        sessions.append(ref)
        assert len(sessions) <= 4
    assert [r.meta["n_batches"] for r in sessions] == [1, 2, 3, 4]
    assert [r.meta["stop_reason"] for r in sessions] == ["max_time_s"] * 3 + ["max_spp"]
    assert sessions[0].rel_noise is None and np.all(np.isnan(sessions[0].stderr))
    assert gt.load_reference(sessions[1].path).meta["n_batches"] == 4
    fresh, _ = run(tmp_path / "b", max_spp=16)
    np.testing.assert_allclose(sessions[-1].mean, fresh.mean, rtol=1e-6, atol=1e-7)
    assert sessions[-1].meta["time_s"] > sessions[0].meta["time_s"]


def test_target_rel_noise_stop(monkeypatch, tmp_path):
    rec = Recorder(monkeypatch)
    run(tmp_path / "all", max_spp=24 * 4)
    noise = {n: prefix_stats(rec.images, n)[2] for n in range(2, 25)}
    target = 0.5 * (noise[10] + noise[14])
    expect = next(n for n in range(4, 25) if noise[n] <= target)  # first n >= min_batches meeting it
    assert 4 < expect < 24
    ref, _ = run(tmp_path / "t", max_spp=24 * 4, target_rel_noise=target, min_batches=4)
    assert ref.meta["n_batches"] == expect and ref.meta["stop_reason"] == "target_rel_noise"
    assert ref.rel_noise == pytest.approx(noise[expect], rel=1e-5) and ref.rel_noise <= target
    # Looser target: satisfied by the store, nothing rendered. Tighter: continues.
    hit = gt.render_reference(SceneFn(fail=True), payload(), tmp_path / "t", spp_per_batch=4, max_spp=96,
                              target_rel_noise=2 * target, min_batches=4, progress=False)
    assert hit.meta["n_batches"] == expect
    tighter, _ = run(tmp_path / "t", max_spp=24 * 4, target_rel_noise=noise[expect] * 0.9, min_batches=4)
    assert tighter.meta["n_batches"] > expect
    # A target every estimate meets: min_batches decides.
    easy, _ = run(tmp_path / "easy", max_spp=24 * 4, target_rel_noise=100.0, min_batches=5)
    assert easy.meta["n_batches"] == 5


def test_a_black_image_leaves_its_noise_target_after_a_few_batches(monkeypatch, tmp_path):
    """Nothing lit in view: no relative noise to reach, so a target stops after BLACK_BATCHES batches (stop
    reason "black", a mean of zero) instead of rendering to max_spp; without a target max_spp decides."""
    monkeypatch.setattr(gt, "_render_batch", lambda scene, integ, spp, seed: np.zeros((16, 16, 3), np.float32))
    ref, _ = run(tmp_path / "t", max_spp=4 * 1000, target_rel_noise=0.01, min_batches=2)
    assert ref.meta["n_batches"] == gt.BLACK_BATCHES and ref.meta["stop_reason"] == "black"
    assert not ref.mean.any()
    ref, _ = run(tmp_path / "no_target", max_spp=4 * 12)
    assert ref.meta["n_batches"] == 12 and ref.meta["stop_reason"] == "max_spp"


# ---------------------------------------------------------------------------------- damaged cache

def test_corrupt_state_is_discarded_with_warning(tmp_path):
    ref, _ = run(tmp_path, max_spp=8)
    (ref.path / gt.STATE_FILE).write_bytes(b"not a zip file")
    with pytest.warns(gt.CacheWarning, match="state.npz"):
        again, fn = run(tmp_path, max_spp=8)
    assert fn.calls == 1 and (ref.path / (gt.STATE_FILE + ".bad")).exists()
    np.testing.assert_allclose(again.mean, ref.mean, rtol=1e-6, atol=1e-7)


def test_state_of_other_key_or_shape_is_not_mixed(tmp_path):
    a, _ = run(tmp_path, max_spp=8)
    b = gt.render_reference(SceneFn(), payload(tag="other"), tmp_path, spp_per_batch=4, max_spp=8, progress=False)
    os.replace(b.path / gt.STATE_FILE, a.path / gt.STATE_FILE)  # a state of another key in a's folder
    with pytest.warns(gt.CacheWarning, match="belongs to key"):
        a2, fn = run(tmp_path, max_spp=8)
    assert fn.calls == 1
    np.testing.assert_allclose(a2.mean, a.mean, rtol=1e-6, atol=1e-7)
    # Same payload, different film size (a payload that forgot the resolution): restarted, not mixed.
    scene24 = SceneFn(res=24)
    with pytest.warns(gt.CacheWarning, match="film renders"):
        c = gt.render_reference(scene24, payload(), tmp_path, spp_per_batch=4, max_spp=16, progress=False)
    assert c.mean.shape == (24, 24, 3) and c.meta["n_batches"] == 4


def test_non_finite_batch_keeps_last_good_state(monkeypatch, tmp_path):
    rec = Recorder(monkeypatch, nan_at=2)
    with pytest.raises(RuntimeError, match="non-finite"):
        run(tmp_path, max_spp=16)
    folder = tmp_path / gt.reference_key(payload(), spp_per_batch=4)
    with np.load(folder / gt.STATE_FILE) as z:
        assert z["batches"].tolist() == [0, 1] and np.all(np.isfinite(z["total"]))


def test_load_reference_errors(tmp_path):
    with pytest.raises(gt.CacheError, match="not a reference folder"):
        gt.load_reference("0123456789abcdef", tmp_path)
    ref, _ = run(tmp_path, max_spp=8)
    meta = json.loads((ref.path / gt.META_FILE).read_text())
    meta["n_batches"] = 99
    (ref.path / gt.META_FILE).write_text(json.dumps(meta))
    with pytest.raises(gt.CacheError, match="mean.exr"):
        gt.load_reference(ref.path)
    (ref.path / gt.META_FILE).unlink()
    with pytest.raises(gt.CacheError, match="meta.json"):
        gt.load_reference(ref.key, tmp_path)


def test_bad_arguments_and_quiet_mode(tmp_path, capsys):
    for kw in ({"min_batches": 1}, {"spp_per_batch": 0}, {"target_rel_noise": -1.0}, {"max_time_s": -1},
               {"seed_base": -1}, {"seed_base": 2**32 - 1, "max_spp": 8}):
        with pytest.raises(ValueError):
            run(tmp_path, **kw)
    with pytest.raises(ValueError, match="mitsuba.Scene"):
        run(tmp_path, max_spp=4, scene_fn=lambda: "not a scene")

    stratified = {"type": "scene", "sensor": {"type": "perspective", "sampler": {"type": "multijitter"},
                                              "film": {"type": "hdrfilm", "width": 4, "height": 4}}}
    with pytest.raises(ValueError, match="sampler is MultijitterSampler.*accepted: 'independent'"):
        run(tmp_path, max_spp=4, scene_fn=lambda: mi.load_dict(stratified))
    capsys.readouterr()
    run(tmp_path, max_spp=8)
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""


# ------------------------------------------------------------------------------------ estimators, object noise

def test_the_estimator_is_part_of_the_key_and_the_metadata(tmp_path):
    p = payload(16)
    assert gt.reference_key(p) == gt.reference_key(p, estimator="volpath")  # volpath caches stay valid
    assert gt.reference_key(p, estimator="grid") == gt.reference_key(p, estimator="volpath_grid") != gt.reference_key(p)
    ref, _ = run(tmp_path, estimator="grid", max_spp=8)
    assert ref.meta["estimator"] == "volpath_grid" and ref.meta["integrator"]["type"] == "volpath_grid"
    assert ref.path.name == gt.reference_key(p, spp_per_batch=4, estimator="grid")
    with pytest.raises(ValueError, match="estimator 'mc' is unknown; accepted: 'volpath'"):
        run(tmp_path, estimator="mc")


def test_grid_and_volpath_references_agree(tmp_path):
    """The two estimators' references of one scene: equal within their standard errors (image mean)."""
    a, _ = run(tmp_path, estimator="volpath", max_spp=256, spp_per_batch=32)
    b, _ = run(tmp_path, estimator="grid", max_spp=256, spp_per_batch=32)
    se = np.sqrt(np.sum(a.stderr.astype(np.float64) ** 2) + np.sum(b.stderr.astype(np.float64) ** 2)) / a.mean.size
    assert abs(float(np.mean(b.mean)) - float(np.mean(a.mean))) < 4 * se


def test_object_noise_uses_the_pixels_of_the_object():
    mean = np.zeros((10, 10, 3))
    mean[:5] = 1.0
    mean[5:, :1] = 0.01  # below 2 % of the 99th percentile: background
    stderr = np.full_like(mean, 0.05)
    assert gt.object_mask(mean).sum() == 50
    assert gt.rel_noise_object(mean, stderr) == pytest.approx(0.05)
    assert gt._rel_noise(mean, stderr) == pytest.approx(0.05 / mean.mean())


def test_noise_on_the_object_stops_the_render(tmp_path):
    ref, _ = run(tmp_path, res=16, max_spp=4096, target_rel_noise=0.05, noise_region="object", min_batches=2)
    assert ref.meta["stop_reason"] == "target_rel_noise"
    assert ref.meta["rel_noise_fg"] <= 0.05 < ref.meta["rel_noise"]  # the background dilutes the image noise
    with pytest.raises(ValueError, match="noise_region 'all'"):
        run(tmp_path, noise_region="all")


def test_committed_references_are_listed_and_used(tmp_path):
    ref, _ = run(tmp_path / "cache", estimator="grid", max_spp=16)
    folder = gt.commit_reference(ref, tmp_path / "committed")
    assert sorted(f.name for f in folder.iterdir()) == [gt.MEAN_FILE, gt.META_FILE, gt.STDERR_FILE]
    back = gt.load_reference(folder)
    np.testing.assert_allclose(back.mean, ref.mean, rtol=1e-3, atol=1e-6)  # half floats
    assert back.meta["rel_noise_fg"] == pytest.approx(gt.rel_noise_object(ref.mean, ref.stderr))
    # an empty cache takes the committed reference without rendering
    hit = gt.render_reference(SceneFn(fail=True), payload(16), tmp_path / "empty", spp_per_batch=4, max_spp=16,
                              progress=False, estimator="grid", committed=tmp_path / "committed")
    assert hit.path == folder
    rows = gt.list_references({"cache": tmp_path / "cache", "committed": tmp_path / "committed"})
    assert [(r["where"], r["estimator"], r["width"], r["height"], r["spp"]) for r in rows] == \
        [("cache", "volpath_grid", 16, 16, 16), ("committed", "volpath_grid", 16, 16, 16)]
    assert rows[0]["rel_noise_fg"] == pytest.approx(rows[1]["rel_noise_fg"])
    with pytest.raises(ValueError, match="not complete"):
        gt.commit_reference(run(tmp_path / "cache2", max_spp=4096, max_time_s=0)[0], tmp_path / "committed")



def test_downsampling_averages_blocks_and_their_standard_errors():
    rng = np.random.default_rng(1)
    mean = rng.uniform(0.5, 1.5, (8, 12, 3)).astype(np.float32)
    stderr = np.full_like(mean, 0.1)
    meta = {"key": "k" * 16, "spp": 16, "shape": [8, 12, 3], "rel_noise": gt._rel_noise(mean, stderr)}
    ref = gt.Reference(mean, stderr, meta, None)
    half = gt.downsample_reference(ref, 2)
    assert half.mean.shape == (4, 6, 3) and half.meta["shape"] == [4, 6, 3] and half.meta["spp"] == 64
    np.testing.assert_allclose(half.mean[1, 2], mean[2:4, 4:6].mean(axis=(0, 1)), rtol=1e-6)
    np.testing.assert_allclose(half.stderr, 0.05, rtol=1e-6)  # sqrt(4 x 0.1^2) / 4
    assert half.meta["rel_noise"] == pytest.approx(meta["rel_noise"] / 2, rel=0.05)
    assert half.meta["downsampled_from"] == {"key": "k" * 16, "factor": 2, "shape": [8, 12]}
    assert gt.downsample_reference(ref, 1) is ref
    with pytest.raises(ValueError, match="factor 3 .* dividing the reference's 12x8"):
        gt.downsample_reference(ref, 3)


def test_a_downsampled_reference_is_the_coarse_render(tmp_path):
    """With the box filter, the 2x2 block means of a 16x16 reference estimate the same image as an 8x8 render:
    per-pixel z-scores of their difference are standard normal (a 1 % bias on these 64 pixels would not
    be: the noise is 0.4 %)."""
    fine, _ = run(tmp_path / "fine", res=16, max_spp=2048, spp_per_batch=128)
    coarse, _ = run(tmp_path / "coarse", res=8, max_spp=1024, spp_per_batch=128)
    half = gt.downsample_reference(fine, 2)
    z = (half.mean - coarse.mean) / np.sqrt(half.stderr ** 2 + coarse.stderr ** 2)
    assert abs(float(z.mean())) < 4 / np.sqrt(z.size) and 0.6 < float(z.std()) < 1.4
    ratio = half.mean.mean() / coarse.mean.mean()
    assert abs(ratio - 1) < 3 * np.sqrt(np.mean(half.stderr ** 2 + coarse.stderr ** 2) / z.size) / coarse.mean.mean()


def test_committed_references_at_twice_the_size_are_averaged_down(tmp_path, monkeypatch):
    """reference_for takes a committed reference at 2x or 4x the asked size, box-downsampled, the least noisy
    one that meets the noise asked, without rendering."""
    from test_bad_input import SMALL_TOML

    from volcone.config import load_config
    from volcone.reference.harness import reference_for

    monkeypatch.setenv("VOLCONE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(gt, "committed_root", lambda: tmp_path / "committed")
    (tmp_path / "tiny.toml").write_text(SMALL_TOML)
    cfg = load_config(tmp_path / "tiny.toml")
    for res in (8, 16):
        gt.commit_reference(reference_for(cfg, resolution=(res, res), max_spp=64, spp_per_batch=8, progress=False),
                            tmp_path / "committed")
    monkeypatch.setattr(gt, "_render_batch", lambda *a: pytest.fail("rendered instead of averaging down"))
    ref = reference_for(cfg, resolution=(4, 4), max_spp=64, spp_per_batch=8, progress=False)
    assert ref.mean.shape == (4, 4, 3) and ref.meta["downsampled_from"]["factor"] == 4  # less noisy than 2x
    assert ref.meta["spp"] == 64 * 16


def test_cli_reference_estimator_and_list_json(tmp_path, monkeypatch, capsys):
    """`volcone reference CONFIG --estimator grid` records its estimator; `--list --json` prints one object per
    reference with the keys config, width, height, spp, rel_noise_fg, estimator."""
    from test_bad_input import SMALL_TOML  # an 8x8 AO config of a 16x16x8 engine

    from volcone.cli import main

    monkeypatch.setenv("VOLCONE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(gt, "committed_root", lambda: tmp_path / "committed")
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(SMALL_TOML)
    for est in ("grid", "volpath"):
        assert main(["reference", cfg, "--spp", "8", "--batch", "4", "--estimator", est, "--quiet"]) == 0
    assert "volpath_grid reference 8x8, 8 spp" in capsys.readouterr().out
    assert main(["reference", "--list", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert sorted(r["estimator"] for r in rows) == ["volpath", "volpath_grid"]
    for r in rows:
        assert {"config", "width", "height", "spp", "rel_noise_fg", "estimator"} <= r.keys()
        assert (r["config"], r["width"], r["height"], r["spp"]) == ("tiny", 8, 8, 8)
    assert main(["reference"]) == 2  # neither a config nor --list


def test_cli_main_against_a_committed_reference(tmp_path, monkeypatch, capsys):
    """`volcone main` compares gaussian_cone and volpath at its time against a committed reference of at most
    --ref-noise on the object (no render of one when it is committed), prints the reference's noise beside the
    errors; --fresh-reference renders one without consulting the committed references."""
    import shutil

    from test_bad_input import SMALL_TOML

    from volcone.cli import main

    monkeypatch.setenv("VOLCONE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(gt, "committed_root", lambda: tmp_path / "committed")
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(SMALL_TOML)
    assert main(["reference", cfg, "--res", "8", "8", "--noise", "0.05", "--commit", "--quiet"]) == 0
    assert "committed: " in capsys.readouterr().out
    shutil.rmtree(tmp_path / "cache")
    argv = ["main", cfg, "--res", "8", "--spp", "2", "--ref-noise", "0.05", "--out", tmp_path / "out", "--quiet"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "reference noise" in out and "volpath" in out and "spp in" in out
    assert not (tmp_path / "cache" / "reference").exists()  # the committed one, not rendered
    s = json.loads((tmp_path / "out" / "tiny_summary.json").read_text())
    assert s["reference_estimator"] == "volpath_grid" and s["reference_rel_noise_fg"] <= 0.05
    assert s["volpath_equal_time_spp"] >= 1 and np.isfinite(s["volpath"]["rel_rmse"])
    monkeypatch.setattr(gt, "committed_root", lambda: pytest.fail("--fresh-reference consulted the committed ones"))
    assert main(argv + ["--fresh-reference"]) == 0
    assert "rendered now" in capsys.readouterr().out


def test_the_default_estimator_is_grid_where_it_can_render_the_config():
    """volpath_grid renders only the medium's cube: a config with a floor or a mesh gets volpath."""
    from volcone.config import load_config
    from volcone.reference.harness import default_estimator

    cfg = load_config("engine")
    assert default_estimator(cfg) == "grid"
    assert default_estimator(cfg.replace(surfaces={"floor": True})) == "volpath"
