"""gaussian_cone against the volpath ground truth on small versions of real configs (AO, shadows, both).

References: tests/references (volpath max_depth=2, 1024 spp, 32x32, volumes downsampled 4x; gaussian_cone at 64 spp), made by
tests/make_references.py; a missing or stale one is rendered here (a few minutes). The error measure is the
relative RMSE corrected for the reference's own noise. Thresholds were set from measured values (README,
"Accuracy") with a margin of about 15 % for the cone's own pixel noise; they are never to be loosened.
"""
import numpy as np
import pytest

from make_references import ACCURACY_CASES, ACCURACY_RES, reference, small_config

pytestmark = pytest.mark.slow  # gaussian_cone at 64 spp on real configs; a missing reference is rendered (minutes)

# measured relative RMSE (noise-corrected) at the time the thresholds were set, per preset
THRESHOLDS = {  # measured x 1.15 at 64 spp with the configs' multijitter sampler (paper 1.734 / 1.543 / 0.931
    # since it filters the opacity of one voxel (these small configs have voxels of 2-4 world units; 1.332 /
    # 1.085 / 0.682 with the per-world-unit opacity, opacity_length="unit");
    # improved 0.119 / 0.077 / 0.085; sampled 0.055 / 0.063 / 0.021 (0.089 / 0.063 / 0.050 before its Gaussians
    # followed the sampled directions with a near field to 8 sigma_0 and r_c = 8 sigma; bonsai x 1.3, its
    # error being a third of the reference's noise); accurate 0.360 / 0.090 / 0.200)
    ("vis_male", "paper"): 1.99, ("engine", "paper"): 1.77, ("bonsai", "paper"): 1.07,
    ("vis_male", "improved"): 0.137, ("engine", "improved"): 0.089, ("bonsai", "improved"): 0.098,
    ("vis_male", "sampled"): 0.063, ("engine", "sampled"): 0.072, ("bonsai", "sampled"): 0.028,
    ("vis_male", "accurate"): 0.414, ("engine", "accurate"): 0.104, ("bonsai", "accurate"): 0.23,
}


def _errors(name, preset):
    from volcone.reference.metrics import all_metrics
    from volcone.render import render_config

    ref = reference(name)
    img, _, _ = render_config(small_config(name), "gaussian_cone", spp=64, resolution=ACCURACY_RES,
                              params={"preset": preset}, warm_runs=0)
    assert np.all(np.isfinite(img)) and img.min() >= 0
    return all_metrics(img, ref.mean, ref.stderr), ref


@pytest.mark.parametrize("name", list(ACCURACY_CASES))
@pytest.mark.parametrize("preset", ["paper", "improved", "sampled", "accurate"])
def test_relative_rmse_against_volpath(name, preset):
    m, ref = _errors(name, preset)
    print(f"{name} ({ACCURACY_CASES[name]}) {preset}: rel RMSE {m['rel_rmse']:.3f}, corrected "
          f"{m['rel_rmse_corrected']:.3f}, ref noise {m['ref_rel_noise']:.3f}")
    assert m["ref_rel_noise"] < 0.1  # the ground truth's own noise is known and small against the errors
    limit = THRESHOLDS.get((name, preset))
    assert limit is not None, f"no threshold measured yet for {name}/{preset}: {m['rel_rmse_corrected']:.3f}"
    assert m["rel_rmse_corrected"] <= limit
