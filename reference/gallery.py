"""The gallery: ``volcone render`` of every config with the default preset, as PNGs with a caption.

``python3 -m volcone.reference.gallery [--res 512] [--spp 16] [--out docs/gallery] [CONFIG ...]`` renders
each config through the ``volcone render`` command (so the gallery shows what a user gets), writes
``NAME.png`` and a ``README.md`` with the time and settings of each. A config already rendered at the same
settings (recorded in ``gallery.json``) is skipped: a stopped run resumes.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from volcone.images import atomic_write, read_exr_metadata
from volcone.paths import REPO_ROOT

OUT = REPO_ROOT / "docs" / "gallery"


def render_one(name: str, res: int, spp: int, out: Path) -> dict:
    """``volcone render NAME --res RES --spp SPP``; the PNG is moved to ``out/NAME.png``; returns its caption row."""
    import shutil

    from volcone.cli import main
    from volcone.config import load_config

    with tempfile.TemporaryDirectory() as tmp:
        exr = Path(tmp) / f"{name}.exr"
        argv = ["render", name, "--res", str(res), "--spp", str(spp), "-o", str(exr)]
        rc = main(argv)
        if rc != 0:
            raise RuntimeError(f"volcone {' '.join(argv)} failed with status {rc}")
        meta = read_exr_metadata(exr)
        with atomic_write(out / f"{name}.png") as dst:
            shutil.copyfile(exr.with_suffix(".png"), dst)
    cfg = load_config(name)
    return {"config": name, "description": cfg.description, "model": cfg.lighting["model"], "res": res,
            "spp": spp, "seconds": meta["seconds"], "command": f"volcone render {name} --res {res} --spp {spp}"}


def write_readme(rows: list[dict], out: Path) -> None:
    lines = ["# Gallery", "",
             "Every config of `configs/` rendered by `volcone render` with the `gaussian_cone` integrator and its "
             "default preset (`sampled`). Regenerate with `python3 -m volcone.reference.gallery`. Times are "
             "wall-clock seconds of each config's render, run one after the other in one process (scene set-up, the integrator's "
             "precomputation and kernel compilation included) on the machine that rendered them (2 CPU cores, "
             "LLVM backend, shared with other work while they ran: upper bounds).", ""]
    for r in rows:
        lines += [f"## {r['config']}", "", f"![{r['config']}]({r['config']}.png)", "",
                  f"{r['description']} Lighting model `{r['model']}`; {r['res']}x{r['res']} pixels, {r['spp']} spp, "
                  f"{r['seconds']:.1f} s. `{r['command']}`", ""]
    with atomic_write(out / "README.md") as tmp:
        Path(tmp).write_text("\n".join(lines))


def main(argv=None) -> int:
    from volcone import set_variant
    from volcone.config import list_configs
    from volcone.options import add_resolution, positive_int

    p = argparse.ArgumentParser(prog="python3 -m volcone.reference.gallery", description=__doc__)
    p.add_argument("configs", nargs="*")
    add_resolution(p, default=512, square=True)
    p.add_argument("--spp", type=positive_int, default=16)
    p.add_argument("--out", default=str(OUT))
    args = p.parse_args(argv)
    set_variant()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    state_file = out / "gallery.json"
    state = json.loads(state_file.read_text()) if state_file.is_file() else {}
    for name in args.configs or list_configs():
        row = state.get(name)
        if row and row["res"] == args.res and row["spp"] == args.spp and (out / f"{name}.png").is_file():
            continue
        print(f"gallery: {name} ...", flush=True)
        state[name] = render_one(name, args.res, args.spp, out)
        with atomic_write(state_file) as tmp:
            Path(tmp).write_text(json.dumps(state, indent=2))
    write_readme([state[n] for n in list_configs() if n in state], out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
