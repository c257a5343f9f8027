"""Small volpath references for the accuracy tests (tests/test_accuracy.py), cached under tests/references/.

Run ``python tests/make_references.py`` to (re)build them; the tests render a missing or stale one
themselves (slower). Each is volpath max_depth=2 on a real config at ACCURACY_RES with a downsampled volume.
"""
from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
REF_ROOT = HERE / "references"
ACCURACY_CASES = {  # name: (config, lighting kind)
    "vis_male": "ao",
    "engine": "shadow",
    "bonsai": "both",
}
ACCURACY_RES = (32, 32)
DOWNSAMPLE = 4
REF_SPP = 1024


def small_config(name: str):
    from volcone.config import load_config

    return load_config(name).replace(volume={"downsample": DOWNSAMPLE})


def reference(name: str, progress: bool = False):
    from volcone.reference.harness import reference_for

    return reference_for(small_config(name), resolution=ACCURACY_RES, max_spp=REF_SPP, spp_per_batch=64,
                         progress=progress, cache_root=REF_ROOT)


if __name__ == "__main__":
    import volcone

    volcone.set_variant()
    for n in (sys.argv[1:] or ACCURACY_CASES):
        r = reference(n, progress=True)
        print(n, r.meta["spp"], r.meta["rel_noise"], r.meta["time_s"], r.path)
