"""Code that only moves changes no output: ten real commands (bakes of Spot and a corpus scan, a grey,
a textures-only and a batch bake, the generic and a material LUT, both shader languages, a fit) give
files byte-identical to the sha256s recorded before the layout of issue 15 (tests/unchanged.py)."""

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
    assert sorted(got) == sorted(want["files"])
    assert {k for k in got if got[k] != want["files"][k]} == set()
