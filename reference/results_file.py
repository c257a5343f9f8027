"""A results file of one row per config (``{"settings": ..., "rows": [...]}``), shared by ``bench`` and
``evaluate``: resumable per config, and a run over some configs keeps the rows of the others."""
from __future__ import annotations

import json
from pathlib import Path

from ..images import atomic_write


class ConfigRows:
    """The rows of ``path`` measured with ``settings`` (a file with other settings counts as empty).

    ``done``: this run's configs already in the file (empty unless ``resume``); the rows of other configs are
    kept as they are. Rows stay in the file's order, new configs after them in the run's order."""

    def __init__(self, path: Path, settings: dict, configs, resume: bool = True):
        self.path, self.settings = Path(path), settings
        old = []
        if self.path.is_file():
            data = json.loads(self.path.read_text())
            if data.get("settings") == settings:
                old = data["rows"]
        known = [r["config"] for r in old]
        self.order = known + [c for c in configs if c not in known]
        self.rows = {r["config"]: r for r in old if r["config"] not in configs or resume}
        self.done = {c: r for c, r in self.rows.items() if c in configs}

    def add(self, row: dict) -> None:
        """Record a finished config and write the file at once: a stopped run resumes after it."""
        self.rows[row["config"]] = row
        self.write()

    def all(self) -> list:
        return sorted(self.rows.values(), key=lambda r: self.order.index(r["config"]))

    def write(self) -> list:
        rows = self.all()
        with atomic_write(self.path) as tmp:
            Path(tmp).write_text(json.dumps({"settings": self.settings, "rows": rows}, indent=2))
        return rows
