"""reference.results_file: resumable per config, other configs' rows kept, other settings start afresh."""
import json

from volcone.reference.results_file import ConfigRows


def test_rows_of_other_configs_are_kept_in_the_files_order(tmp_path):
    path, settings = tmp_path / "r.json", {"res": 8}
    first = ConfigRows(path, settings, ["b", "a"])
    first.add({"config": "b", "v": 1})
    first.add({"config": "a", "v": 2})
    again = ConfigRows(path, settings, ["a", "c"])
    assert set(again.done) == {"a"}
    again.add({"config": "c", "v": 3})
    assert [r["config"] for r in json.loads(path.read_text())["rows"]] == ["b", "a", "c"]
    fresh = ConfigRows(path, settings, ["a"], resume=False)
    assert fresh.done == {} and [r["config"] for r in fresh.all()] == ["b", "c"]
    fresh.add({"config": "a", "v": 4})
    assert [(r["config"], r["v"]) for r in fresh.write()] == [("b", 1), ("a", 4), ("c", 3)]
    assert ConfigRows(path, {"res": 16}, ["a"]).all() == []  # another setting: nothing of it is reused
