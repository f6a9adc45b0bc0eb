"""Code that only moves changes no output: ten real commands (bakes of Spot and a corpus scan, a grey,
a textures-only and a batch bake, the generic and a material LUT, both shader languages, a fit) give
files byte-identical to the sha256s recorded before the layout of issue 15 (tests/unchanged.py), on one of
the machines recorded."""

import contextlib
import io
import json

import pytest

import unchanged as U
from cdrf_bake.cli.main import main


def test_outputs_are_byte_identical_to_the_recorded_ones(tmp_path, monkeypatch):
    want = json.loads(U.GOLDEN.read_text())
    drift = {k: (v, want["versions"].get(k)) for k, v in U.versions().items() if want["versions"].get(k) != v}
    if drift:
        pytest.fail(f"library versions differ from the recording ({drift}): the hashes cannot be compared; "
                    "re-record with `python tests/unchanged.py --record` on a tree whose outputs you trust")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))

    def runner(argv):
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            return main(argv)

    got = U.run(tmp_path / "out", runner)
    machine, bad = U.compare(want, got)  # one recording per machine (tests/unchanged.py)
    assert bad == [], f"{len(bad)} files differ from the recording of {machine} (this machine: {U.machine()})"


def test_a_tree_matches_one_machines_recording_in_every_file():
    golden = {"recordings": [{"machine": "a", "files": {"x": "1", "y": "2"}},
                             {"machine": "b", "files": {"x": "1", "y": "3"}}]}
    assert U.compare(golden, {"x": "1", "y": "3"}) == ("b", [])
    assert U.compare(golden, {"x": "1", "y": "4"})[1] == ["y"]           # neither machine's
    assert U.compare(golden, {"x": "9", "y": "3"}) == ("b", ["x"])       # closest: b
    assert U.compare(golden, {"x": "1"})[1] == ["y"]                     # a file missing
    assert U.recordings({"files": {"x": "1"}})[0]["files"] == {"x": "1"}  # the one-recording layout
