"""volcone figures (volcone.reference.paper_figures): its references, cache settings and tables, without renders."""
import pytest

from volcone.config import load_config
from volcone.reference import paper_figures as pf


def test_committed_reference_downsampled_and_missing():
    cfg = load_config("engine")
    ref = pf.committed_reference(cfg, 64)  # the committed 256x256 one, averaged 4x4
    assert ref.mean.shape == (64, 64, 3) and ref.meta["downsampled_from"]["factor"] == 4
    with pytest.raises(ValueError, match=r"no committed reference of config 'engine' at 48x48.*volcone reference "
                                         r"engine --res 48 48 --noise 0.02 --commit"):
        pf.committed_reference(cfg, 48)


def test_settings_key_the_cache_by_resolution_and_spp():
    assert pf._settings(256, None) != pf._settings(64, None)
    assert pf._settings(256, None) != pf._settings(256, 4)
    assert pf._settings(256, None)["methods"]["ao_shadows"][0][3] == pf.FIGURES["ao_shadows"][1][0][3]


def _row(method, plugin, spp, first, warm, err, params=None):
    return {"method": method, "plugin": plugin, "params": params or {}, "spp": spp, "first_s": first,
            "compile_s": 0.5, "warm_s": warm, "rel_rmse": err, "flip": 0.1, "ciede2000": 1.0}


def test_tables_show_spp_skipped_warm_and_over_budget():
    state = {"settings": pf._settings(256, None),
             "rows": {"ao_shadows/foot/cone_mc": _row("cone_mc", "cone_mc", 1, 120.0, None, 0.3, {"rays": 1}),
                      "ao_shadows/foot/ours": _row("ours", "gaussian_cone", 16, 9.0, 4.0, 0.05, {"preset": "sampled"})},
             "equal_time": {"ao_shadows/foot": {
                 "budget_s": 4.0, "volpath": {"spp": 1, "seconds": 5.5, "over_budget": True, "rel_rmse": 2.0},
                 "cone_mc": {"spp": 0, "seconds": 119.5, "over_budget": True, "rel_rmse": None}}}}
    text = pf.format_tables(state)
    assert "| foot | cone_mc (rays=1) | 1 | 120.00 | 0.50 | - | 0.300 |" in text
    assert "| foot | ours | 16 | 9.00 | 0.50 | 4.00 | 0.050 |" in text
    assert "| foot | 4.00 | 1 (over) | 5.50 | 2.000 | over | 119.50 per spp | - | 0.050 |" in text
    assert pf._render_s(state["rows"]["ao_shadows/foot/cone_mc"]) == 119.5
