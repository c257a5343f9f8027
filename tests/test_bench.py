"""Tests of ``volcone bench`` (volcone.reference.bench): the unbiased estimators' fit, and a tiny run end to end."""
import json
import math
from pathlib import Path

import numpy as np
import pytest

from volcone.reference import bench


def test_the_fit_of_an_unbiased_estimator_and_its_equal_error_time():
    # err = 0.5 / sqrt(spp), t = 0.1 + 0.01 spp: variance per sample 0.25, cost 0.01 s per spp
    pts = [{"spp": s, "cpu_s": 0.1 + 0.01 * s, "rel_rmse": 0.5 / math.sqrt(s)} for s in (1, 4, 16)]
    s2, c = bench.fit_unbiased(pts)
    assert s2 == pytest.approx(0.25) and c == pytest.approx(0.01)
    assert bench.equal_error_time((s2, c), 0.05) == pytest.approx(1.0)  # 100 spp; t0 left out
    assert bench.equal_error_time((s2, c), 0.0) == math.inf
    assert math.isnan(bench.fit_unbiased([])[0])


def test_a_tiny_bench_writes_its_tables_and_resumes(tmp_path, monkeypatch):
    from test_bad_input import SMALL_TOML

    monkeypatch.setenv("VOLCONE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(bench, "UNBIASED", {"volpath": (1, 4), "volpath_grid": (4, 16)})
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(SMALL_TOML)
    rows, md = bench.run([str(cfg)], res=8, spp_list=(2, 4), ref_noise=0.2, out=tmp_path / "out", progress=False)
    (r,) = rows
    labels = [(v["label"], v["spp"], v["sampler"]) for v in r["variants"]]
    assert labels == [("default", 2, "multijitter"), ("default", 4, "multijitter"), ("default", 2, "independent"),
                      ("default", 4, "independent"), ("paper", 4, "multijitter")]
    for v in r["variants"]:
        assert np.isfinite(v["rel_rmse"]) and v["cpu_s"] > 0
        assert v["speedup_volpath"] > 0 and v["speedup_volpath_grid"] > 0
    assert set(r["best"]) == {f"{s} vs {e}" for s in ("multijitter", "independent") for e in ("volpath", "volpath_grid")}
    assert r["max_optical_depth"] > 0 and r["ea"]["us_per_sample"] > 0
    assert "Equal-error speedup" in md and (tmp_path / "out" / "bench.png").stat().st_size > 0
    saved = json.loads((tmp_path / "out" / "bench.json").read_text())
    assert saved["rows"][0]["config"] == str(cfg)
    monkeypatch.setattr(bench, "bench_config", lambda *a, **k: pytest.fail("a finished config was run again"))
    bench.run([str(cfg)], res=8, spp_list=(2, 4), ref_noise=0.2, out=tmp_path / "out", progress=False)
    # a run over another config keeps this one's row (and its own after it); --fresh re-measures only its own
    other = dict(r, config="other")
    monkeypatch.setattr(bench, "bench_config", lambda name, *a, **k: dict(other, config=name))
    rows, _ = bench.run(["other"], res=8, spp_list=(2, 4), ref_noise=0.2, out=tmp_path / "out", progress=False)
    assert [x["config"] for x in rows] == [str(cfg), "other"]
    rows, _ = bench.run(["other"], res=8, spp_list=(2, 4), ref_noise=0.2, out=tmp_path / "out", progress=False,
                        resume=False)
    assert [x["config"] for x in rows] == [str(cfg), "other"]
    saved = json.loads((tmp_path / "out" / "bench.json").read_text())
    assert [x["config"] for x in saved["rows"]] == [str(cfg), "other"]


def test_a_bench_of_a_drawn_scene_runs_it_under_its_name(tmp_path, monkeypatch):
    """``run`` takes Config objects too (the scenes ``volcone bench --sweep`` draws): each row under the
    config's name, resumed by it; --sweep draws the same scenes as ``volcone sweep`` of that seed."""
    from test_bad_input import SMALL_TOML

    from volcone.config import from_dict
    from volcone.reference import sweep

    import tomllib
    monkeypatch.setenv("VOLCONE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(bench, "UNBIASED", {"volpath": (1, 4)})
    cfg = from_dict({**tomllib.loads(SMALL_TOML), "name": "drawn_s1"}, "a drawn scene")
    rows, md = bench.run([cfg], res=8, spp_list=(2,), ref_noise=0.2, out=tmp_path / "out", progress=False)
    assert [r["config"] for r in rows] == ["drawn_s1"] and "drawn_s1" in md
    assert rows[0]["variants"] and np.isfinite(rows[0]["variants"][0]["rel_rmse"])
    monkeypatch.setattr(bench, "bench_config", lambda *a, **k: pytest.fail("a finished scene was run again"))
    bench.run([cfg], res=8, spp_list=(2,), ref_noise=0.2, out=tmp_path / "out", progress=False)
    drawn = [c.name for c, _ in sweep.draw_for(1, ["fuel", "tooth"])]
    assert drawn == [c.name for c, _ in sweep.draw_configs(1, sweep.unused_datasets())
                     if c.volume["dataset"] in ("fuel", "tooth")]


def test_bench_sweep_skies_benches_the_sky_draws_into_their_own_folder(monkeypatch):
    """``volcone bench --sweep 1 --skies fuel``: the scene ``volcone sweep --skies`` draws (under a sky image),
    written under ``bench_sweep/skies/seed1`` by default."""
    from volcone.cli import main

    seen = {}

    def fake_run(configs, out, **kw):
        seen.update(configs=configs, out=Path(out))
        return [], "table"

    monkeypatch.setattr(bench, "run", fake_run)
    assert main(["bench", "--sweep", "1", "--skies", "fuel"]) == 0
    (cfg,) = seen["configs"]
    assert cfg.name == "fuel_sk1" and cfg.lighting["sky"] == "clear"
    assert seen["out"] == bench.RESULTS / "bench_sweep" / "skies" / "seed1"


def test_a_bench_with_another_sampler_renders_the_spp_it_takes(tmp_path, monkeypatch):
    """``samplers``: the default's rows under Mitsuba's orthogonal sampler too, at the counts it renders
    (squares of primes: 2 and 4 -> 4, 9 -> 9), with a column of their own; an unknown sampler is refused."""
    from test_bad_input import SMALL_TOML

    assert [bench.sampler_spp("orthogonal", n) for n in (2, 4, 9, 16, 64)] == [4, 4, 9, 25, 121]
    monkeypatch.setenv("VOLCONE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(bench, "UNBIASED", {"volpath": (1, 4)})
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(SMALL_TOML)
    rows, md = bench.run([str(cfg)], res=8, spp_list=(2, 9), ref_noise=0.2, out=tmp_path / "out", progress=False,
                         samplers=("orthogonal",))
    (r,) = rows
    orth = [v["spp"] for v in r["variants"] if v["sampler"] == "orthogonal"]
    assert orth == [4, 9] and "orthogonal vs volpath" in r["best"] and "| orthogonal vs volpath |" in md
    saved = json.loads((tmp_path / "out" / "bench.json").read_text())
    assert saved["settings"]["samplers"] == ["config", "independent", "orthogonal"]
    with pytest.raises(ValueError, match="sampler.*no_such.*accepted"):
        bench.run([str(cfg)], res=8, spp_list=(2,), out=tmp_path / "out", progress=False, samplers=("no_such",))


def test_a_bench_with_parameters_renders_every_row_with_them(tmp_path, monkeypatch):
    """``-D NAME=VALUE`` (``params``) goes to every gaussian_cone row (a bad value is refused by name before
    anything is written), is part of the run's settings (a run without it does not resume from it) and is
    named in the summary."""
    from test_bad_input import SMALL_TOML

    from volcone.cli import main

    monkeypatch.setenv("VOLCONE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(bench, "UNBIASED", {"volpath": (1, 4)})
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(SMALL_TOML)
    with pytest.raises(Exception, match="split"):
        bench.run([str(cfg)], res=8, spp_list=(2,), ref_noise=0.2, out=tmp_path / "bad", progress=False,
                  params={"split": 5})
    assert not (tmp_path / "bad" / "bench.json").exists()
    rows, md = bench.run([str(cfg)], res=8, spp_list=(2,), ref_noise=0.2, out=tmp_path / "out", progress=False,
                         params={"split": 7})
    assert "default with split=7" in md and rows[0]["variants"]
    saved = json.loads((tmp_path / "out" / "bench.json").read_text())
    assert saved["settings"]["params"] == {"split": 7}
    seen = {}
    monkeypatch.setattr(bench, "run", lambda configs, **kw: (seen.update(kw), ([], "table"))[1])
    assert main(["bench", "-D", "sky_stride=4", "-D", "pilot_pixels=0", str(cfg)]) == 0
    assert seen["params"] == {"sky_stride": 4, "pilot_pixels": 0}


def test_an_ablation_the_scene_refuses_is_listed_not_fatal(tmp_path, monkeypatch):
    """An ablation the integrator refuses (here a bad light_cache; on a config with surfaces light_cache
    itself) is recorded with its reason and left out; the others are measured."""
    from test_bad_input import SMALL_TOML

    monkeypatch.setenv("VOLCONE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(bench, "UNBIASED", {"volpath": (1, 4)})
    monkeypatch.setattr(bench, "ABLATIONS", [("bad cache", {"light_cache": 1}, None), ("split 7", {"split": 7}, None)])
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(SMALL_TOML)
    rows, md = bench.run([str(cfg)], res=8, spp_list=(2,), ref_noise=0.2, ablations=True, out=tmp_path / "out",
                         progress=False)
    (r,) = rows
    assert [x["label"] for x in r["refused"]] == ["bad cache"] and "light_cache=1" in r["refused"][0]["reason"]
    assert "split 7" in [v["label"] for v in r["variants"]]
    assert "Refused by the scene, not measured" in md and "bad cache" in md


def test_ablations_are_chosen_by_a_part_of_their_label():
    """``--ablations`` alone: all of them; with labels: those whose label holds one; a label that matches
    none is refused, naming the labels."""
    assert bench.selected_ablations(True) == bench.ABLATIONS and bench.selected_ablations(None) == []
    picked = bench.selected_ablations(["no pilot", "split 7"])
    assert [a[0] for a in picked] == [a[0] for a in bench.ABLATIONS if "no pilot" in a[0] or a[0] == "split 7"]
    assert picked[0][1] == {"pilot_pixels": 0} or picked[1][1] == {"pilot_pixels": 0}
    with pytest.raises(ValueError, match="no ablation.*accepted.*split 7"):
        bench.selected_ablations(["nothing like it"])


def test_a_tiny_evaluate_writes_its_table(tmp_path, monkeypatch):
    from test_bad_input import SMALL_TOML

    from volcone.reference.evaluate import evaluate

    monkeypatch.setenv("VOLCONE_CACHE", str(tmp_path / "cache"))
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(SMALL_TOML)
    (row,) = evaluate([str(cfg)], res=8, spp=2, ref_noise=0.2, out=tmp_path / "out", progress=False)
    assert np.isfinite(row["rel_rmse_object"]) and row["ref_rel_noise_fg"] <= 0.2
    assert (tmp_path / "out" / "tiny_compare.png").is_file()
    assert "on the object" in (tmp_path / "out" / "evaluate.md").read_text()
    # another config's row in the file (same settings) outlives a run over this one, resumed or fresh
    js = tmp_path / "out" / "evaluate.json"
    saved = json.loads(js.read_text())
    saved["rows"].append(dict(row, config="other"))
    js.write_text(json.dumps(saved))
    for resume in (True, False):
        rows = evaluate([str(cfg)], res=8, spp=2, ref_noise=0.2, out=tmp_path / "out", progress=False, resume=resume)
        assert sorted(r["config"] for r in rows) == sorted([str(cfg), "other"])
        assert "other" in (tmp_path / "out" / "evaluate.md").read_text()


def test_the_pilot_cell_reads_a_row_s_stride_and_points_and_an_older_row_s_label():
    row = {"tuning": "sphere_stride=2, shading_points=4, sphere_sub_cones=1", "sphere_stride": 2,
           "shading_points": 4, "sphere_sub_cones": 1, "pilot_s": 1.5}
    assert bench._tuning_cell(row) == "stride 2, 4 points, 1 sub-cone (1.5 s)"
    assert bench._tuning_cell(dict(row, sphere_sub_cones=3)) == "stride 2, 4 points (1.5 s)"
    older = {"tuning": "sphere_stride=2, shading_points=2", "pilot_s": 3.0}
    assert bench._tuning_cell(older) == "stride 2, 2 points (3.0 s)"
    assert bench._tuning_cell({"tuning": None}) == "-"
