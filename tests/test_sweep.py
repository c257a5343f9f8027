"""volcone sweep: scenes drawn from a seed on the unused data sets, scaled to their optical depth; resumable."""
import math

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

