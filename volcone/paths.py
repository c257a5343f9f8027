"""Where volcone finds the shared data sets and keeps its caches."""
from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent


def data_dir() -> Path:
    """The folder of real volume data sets: ``$VOLCONE_DATA``, else ``../shared/data`` beside the repository."""
    env = os.environ.get("VOLCONE_DATA")
    candidates = [Path(env)] if env else []
    candidates += [REPO_ROOT.parent / "shared" / "data", Path.cwd().parent / "shared" / "data",
                   Path.cwd() / "shared" / "data"]
    for c in candidates:
        if (c / "catalog.json").is_file():
            return c
    tried = ", ".join(str(c) for c in candidates)
    raise FileNotFoundError(f"volume data sets not found (looked for catalog.json in: {tried}); "
                            "set VOLCONE_DATA to the folder that holds catalog.json")


def cache_dir() -> Path:
    """Root of volcone's caches (reference renders, ...): ``$VOLCONE_CACHE`` or ``<repo>/.cache``."""
    p = Path(os.environ.get("VOLCONE_CACHE", REPO_ROOT / ".cache"))
    p.mkdir(parents=True, exist_ok=True)
    return p


def configs_dir() -> Path:
    return REPO_ROOT / "configs"
