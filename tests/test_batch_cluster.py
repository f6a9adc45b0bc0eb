"""`cdrf-bake batch --scheduler`: the batch on a real Dask cluster (cdrf_bake.pipeline.cluster).

A real ``dask scheduler`` and two real ``dask worker`` processes (one process, one thread each)
on 127.0.0.1, real TCP; ``cdrf-bake batch`` runs as a program.  The oracle is a local batch of the
same manifest: every output file byte-identical, the manifest.json too but for its timings and
the stages it took from the cache (its cache keys included: the worker's bake is keyed as the
client's input, so a local bake of the cluster's OUTDIRs finds them up to date).  Three small
assets: Spot at the SPOT_SMALL options, Spot with another material, and a textured copy of Spot
(OBJ + .mtl + .png) that must travel with its files.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from cdrf_bake.cli.main import main as cli_main  # noqa: E402
from cdrf_bake.core.mirror import MIRROR_PREFIX  # noqa: E402
from cdrf_bake.pipeline import batch as B  # noqa: E402
from cdrf_bake.pipeline import cluster as C  # noqa: E402
from helpers import ROOT, SPOT, assert_one_line_error  # noqa: E402

SMALL = {"quality": "draft", "target_faces": 500, "texture_size": 64, "formats": "glb", "preview_size": "96x48"}
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
START_S = 30.0  # the cluster has this long to come up


def _kill_group(proc: subprocess.Popen) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(10)


def _start_worker(address: str, folder: Path) -> subprocess.Popen:
    folder.mkdir(parents=True, exist_ok=True)
    return subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", "1",
                             "--nthreads", "1", "--host", "127.0.0.1", "--no-dashboard", "--local-directory",
                             str(folder)], cwd=folder, env=ENV, stdout=subprocess.DEVNULL,
                            stderr=open(folder / "worker.log", "wb"), start_new_session=True)


def _start_scheduler(tmp: Path, procs: list) -> str:
    """Start a scheduler on 127.0.0.1 (appended to ``procs``); its address."""
    info = tmp / "scheduler.json"
    procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                                   "--port", "0", "--no-dashboard", "--scheduler-file", str(info)], cwd=tmp,
                                  env=ENV, stdout=subprocess.DEVNULL, stderr=open(tmp / "scheduler.log", "wb"),
                                  start_new_session=True))
    deadline = time.monotonic() + START_S
    while not info.exists() or not info.read_text().strip():
        assert time.monotonic() < deadline and procs[-1].poll() is None, (tmp / "scheduler.log").read_text()
        time.sleep(0.1)
    address = json.loads(info.read_text())["address"]
    assert address.startswith("tcp://127.0.0.1:")
    return address


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """(scheduler address, a Client of it): a scheduler and two workers, killed at the end."""
    tmp = tmp_path_factory.mktemp("cluster")
    procs = []
    client = None
    try:
        address = _start_scheduler(tmp, procs)
        procs += [_start_worker(address, tmp / f"w{i}") for i in range(2)]
        client = distributed.Client(address, timeout=START_S, set_as_default=False)
        client.wait_for_workers(2, timeout=START_S)
        yield address, client, procs
    finally:
        if client is not None:
            client.close()
        for p in reversed(procs):
            _kill_group(p)


def _textured(folder: Path) -> Path:
    """Spot as OBJ + .mtl + a 4x4 .png map, in a folder of its own."""
    from PIL import Image

    folder.mkdir()
    (folder / "spot_tex.obj").write_text("mtllib spot_tex.mtl\nusemtl skin\n" + SPOT.read_text())
    (folder / "maps").mkdir()
    (folder / "spot_tex.mtl").write_text("newmtl skin\nKd 1 1 1\nmap_Kd maps/albedo.png\n")
    rgb = (np.arange(48, dtype=np.uint8).reshape(4, 4, 3) * 5)
    Image.fromarray(rgb).save(folder / "maps" / "albedo.png")
    return folder / "spot_tex.obj"


def _manifest(folder: Path, scheduler: str | None = None) -> Path:
    tex = _textured(folder / "textured")
    text = "[defaults]\n" + B.to_toml(SMALL)
    if scheduler:
        text += "[batch]\n" + B.to_toml({"scheduler": scheduler})
    for a in ({"input": str(SPOT), "name": "spot"}, {"input": str(SPOT), "name": "skin", "material": "skin1"},
              {"input": str(tex.relative_to(folder)), "name": "textured"}):
        text += "\n[[asset]]\n" + B.to_toml(a)
    (folder / "batch.toml").write_text(text)
    return folder / "batch.toml"


def _batch(*args, timeout: float = 300) -> subprocess.CompletedProcess:
    """``python -m cdrf_bake batch ARGS`` (this checkout's cdrf_bake) as a program."""
    return subprocess.run([sys.executable, "-m", "cdrf_bake", "batch", *map(str, args)], capture_output=True,
                          text=True, env=ENV, timeout=timeout)


def _events(stdout: str) -> list[dict]:
    return [json.loads(line) for line in stdout.splitlines() if line.startswith("{")]


def _normalized(manifest: dict) -> dict:
    """manifest.json without what two bakes of one input may differ in: timings and rates, and the
    stages taken from the cache."""
    def strip(x):
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items()
                    if k not in ("timings", "cached") and not k.endswith(("seconds", "_per_second"))}
        if isinstance(x, list):
            return [strip(v) for v in x]
        return x
    return strip(manifest)


def _same_outputs(local: Path, remote: Path) -> None:
    names = sorted(p.relative_to(local).as_posix() for p in local.rglob("*") if p.is_file())
    assert names == sorted(p.relative_to(remote).as_posix() for p in remote.rglob("*") if p.is_file())
    assert "manifest.json" in names and any(n.endswith(".glb") for n in names)
    for n in names:
        if n == "manifest.json":
            a, b = (json.loads((f / n).read_text()) for f in (local, remote))
            assert a["input"]["path"] == b["input"]["path"]  # the client's path, not the worker's scratch copy
            assert _normalized(a) == _normalized(b)
        else:
            assert (local / n).read_bytes() == (remote / n).read_bytes(), n


@pytest.fixture(scope="module")
def baked(cluster, tmp_path_factory):
    """The manifest baked here (-j 2) and on the cluster (--scheduler): (folder, local run, cluster run)."""
    address, _, _ = cluster
    folder = tmp_path_factory.mktemp("baked")
    manifest = _manifest(folder)
    local = _batch(manifest, "-j", "2", "-o", folder / "local", "--json")
    remote = _batch(manifest, "--scheduler", address, "-o", folder / "cluster", "--json")
    return folder, local, remote


def test_cluster_outputs_are_byte_identical_to_a_local_batch(baked):
    folder, local, remote = baked
    assert local.returncode == 0, local.stderr
    assert remote.returncode == 0, remote.stderr
    for name in ("spot", "skin", "textured"):
        _same_outputs(folder / "local" / name, folder / "cluster" / name)
    # the material changes the outputs: the comparison can fail
    assert (folder / "cluster" / "spot" / "spot.glb").read_bytes() != \
        (folder / "cluster" / "skin" / "spot.glb").read_bytes()
    # nothing half-written or left beside the OUTDIRs but their locks
    assert sorted(p.name for p in (folder / "cluster").iterdir()) == sorted(
        [".skin.cdrf-lock", ".spot.cdrf-lock", ".textured.cdrf-lock", "skin", "spot", "textured"])


def test_a_local_batch_of_the_cluster_outdirs_is_up_to_date(baked, tmp_path):
    """The cluster's manifests carry the run key of the client's input (not the worker's scratch
    copy): a local batch of the same manifest into the cluster's OUTDIRs does nothing, and a local
    bake of one asset says up to date."""
    folder, _, remote = baked
    assert remote.returncode == 0, remote.stderr
    def files():  # the OUTDIRs' files (not the locks beside them, which name their last holder)
        return {p: p.read_bytes() for p in (folder / "cluster").glob("*/**/*") if p.is_file()}

    before = files()
    assert len(before) > 10
    p = _batch(folder / "batch.toml", "-j", "2", "-o", folder / "cluster", "--json")
    assert p.returncode == 0, p.stderr
    assets = [e for e in _events(p.stdout) if e["event"] == "asset"]
    assert sorted(e["name"] for e in assets) == ["skin", "spot", "textured"]
    assert all(e["status"] == "up to date" for e in assets), assets
    assert files() == before
    config = tmp_path / "spot.toml"
    config.write_text(B.to_toml(SMALL))
    bake = subprocess.run([sys.executable, "-m", "cdrf_bake", "bake", str(SPOT), "-o", str(folder / "cluster" / "spot"),
                           "--config", str(config), "--json"], capture_output=True, text=True, env=ENV, timeout=120)
    assert bake.returncode == 0, bake.stderr
    assert _events(bake.stdout)[-1].get("up_to_date") is True, bake.stdout[-500:]


def _tasks_seen(client) -> set[str]:
    """The keys of every cdrf task the scheduler has had (its transition log)."""
    def keys(dask_scheduler):
        return sorted({str(t[0]) for t in dask_scheduler.transition_log if str(t[0]).startswith("cdrf-")})
    return set(client.run_on_scheduler(keys))


def test_a_second_cluster_batch_is_up_to_date_without_a_task(baked, cluster):
    """Nothing changed: every asset is up to date on the client, no task (bake or file) submitted."""
    folder, _, remote = baked
    _, client, _ = cluster
    assert remote.returncode == 0, remote.stderr
    seen = _tasks_seen(client)
    assert any(k.startswith("cdrf-bake-textured-") for k in seen)  # the first run's tasks are in the log
    p = _batch(folder / "batch.toml", "--scheduler", cluster[0], "-o", folder / "cluster", "--json")
    assert p.returncode == 0, p.stderr
    events = _events(p.stdout)
    assets = [e for e in events if e["event"] == "asset"]
    assert sorted(e["name"] for e in assets) == ["skin", "spot", "textured"]
    for e in assets:
        assert e["status"] == "up to date" and "worker" not in e and e["outputs"], e  # no worker baked it
    assert events[-1]["up_to_date"] == 3 and events[-1]["exit_code"] == 0
    assert _tasks_seen(client) == seen  # no task reached the scheduler


def test_cluster_events_name_the_worker_and_the_wait(baked, cluster):
    _, _, remote = baked
    address, client, _ = cluster
    events = _events(remote.stdout)
    assets = [e for e in events if e["event"] == "asset"]
    done = events[-1]
    workers = set(client.scheduler_info()["workers"])
    assert sorted(e["name"] for e in assets) == ["skin", "spot", "textured"]
    for e in assets:
        assert e["status"] == "ok" and e["exit_code"] == 0 and e["worker"] in workers, e
        assert e["retries"] == 0 and 0 <= e["waited"] < 120 and e["seconds"] > 0
    assert done["event"] == "batch" and done["ok"] == 3 and done["exit_code"] == 0
    assert done["scheduler"] == address and done["workers"] == 2 and done["retries"] == 0
    assert done["bakes_per_worker"] == "threads"  # these workers declare no cdrf-bake resource


def test_textured_asset_travels_with_its_mtl_and_png(baked):
    folder, local, remote = baked
    # the texture was read on the worker: no "not read" warning, and the same warnings as here
    by_name = {e["name"]: e for e in _events(remote.stdout) if e["event"] == "asset"}
    here = {e["name"]: e for e in _events(local.stdout) if e["event"] == "asset"}
    assert by_name["textured"]["warnings"] == here["textured"]["warnings"]
    m = json.loads((folder / "cluster" / "textured" / "manifest.json").read_text())
    assert "W105" not in {w["code"] for w in m.get("warnings", [])}
    assert m["input"]["path"] == str((folder / "textured" / "spot_tex.obj").absolute())


def test_the_worker_bakes_its_own_copy_not_the_clients_files(cluster, tmp_path):
    """No shared filesystem: the task's files are taken, then the client's copies are deleted before
    the worker runs it; the bake still reads the .mtl and its map (from the worker's scratch folder)."""
    _, client, _ = cluster
    tex = _textured(tmp_path / "gone")
    asset = B.Asset("gone", tex, tmp_path / "out" / "gone", options=dict(SMALL))
    spec, blobs = C.payload(asset)
    folder = tex.parent.resolve()  # carried at the client's paths, mirrored on the worker
    assert [p for p, _ in spec["files"]] == [str(folder / n) for n in ("spot_tex.obj", "spot_tex.mtl", "maps/albedo.png")]
    shutil.rmtree(tmp_path / "gone")
    out = client.submit(C.bake_task, spec, *[blobs[d] for _, d in spec["files"]], pure=False).result(120)
    assert out["result"]["status"] == "ok", out["result"]
    manifest = json.loads(out["files"]["manifest.json"])
    assert manifest["input"]["path"] == str(tex)  # the client's path, put back in place of the scratch one
    assert "W105" not in {w["code"] for w in manifest.get("warnings", [])}
    assert out["worker"] in client.scheduler_info()["workers"]


def test_a_file_shared_by_assets_is_carried_once(tmp_path):
    tex = _textured(tmp_path / "t")
    shutil.copy(tex, tmp_path / "t" / "second.obj")  # same .mtl and map, another mesh file name
    a = C.payload(B.Asset("a", tex, tmp_path / "a", options={}))
    b = C.payload(B.Asset("b", tmp_path / "t" / "second.obj", tmp_path / "b", options={}))
    assert a[1].keys() == b[1].keys() and len(a[1]) == 3  # content-addressed: the OBJs' bytes are equal too
    assert [d for _, d in a[0]["files"]] == [d for _, d in b[0]["files"]]


def test_manifest_scheduler_key_and_the_flag_wins(cluster, tmp_path):
    """[batch] scheduler is used when no --scheduler is given; a bad one is E108 naming the manifest."""
    address, _, _ = cluster
    (tmp_path / "m").mkdir()
    manifest = _manifest(tmp_path / "m", scheduler="tcp://127.0.0.1:1")
    p = _batch(manifest, "--connect-timeout", "1")
    assert_one_line_error(p, 2)
    assert "error[E108]" in p.stderr and "127.0.0.1:1" in p.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text(manifest.read_text().replace("tcp://127.0.0.1:1", "nonsense"))
    p = _batch(bad)
    assert_one_line_error(p, 2)
    assert "error[E108]" in p.stderr and "[batch] scheduler" in p.stderr


def test_an_unreadable_input_fails_its_asset_only(cluster, tmp_path):
    address, _, _ = cluster
    manifest = tmp_path / "b.toml"
    manifest.write_text("[defaults]\n" + B.to_toml(SMALL) + "\n[[asset]]\ninput = \"missing.obj\"\n")
    p = _batch(manifest, "--scheduler", address, "--json")
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
    asset = next(e for e in _events(p.stdout) if e["event"] == "asset")
    assert asset["status"] == "failed" and asset["error_code"] == "E101" and "missing.obj" in asset["error"], asset


def test_bad_scheduler_address_is_one_coded_line(tmp_path):
    manifest = _manifest(tmp_path)
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    p = _batch(manifest, "--scheduler", f"tcp://127.0.0.1:{port}", "--connect-timeout", "1")
    assert_one_line_error(p, 2)
    assert "error[E108]" in p.stderr and "no Dask scheduler answered within 1 s" in p.stderr
    assert not (tmp_path / "out").exists()
    for text in ("udp://127.0.0.1:1", "tcp://127.0.0.1", "local:0", "local:x", "tcp://127.0.0.1:70000"):
        with pytest.raises(B.InputError, match=r"is not a scheduler address") as e:
            C.parse_scheduler(text)
        assert e.value.code == "E108"


def test_missing_distributed_is_one_coded_line(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    manifest = _manifest(tmp_path)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli_main(["batch", str(manifest), "--scheduler", "local:2"])
    p = subprocess.CompletedProcess([], code, out.getvalue(), err.getvalue())
    assert_one_line_error(p, 2)
    assert "error[E108]" in p.stderr and "cdrf-bake[cluster]" in p.stderr
    assert not (tmp_path / "out").exists()


def test_killed_worker_retries_and_result_is_identical(cluster, baked, tmp_path):
    """SIGKILL the worker (and its bake) running the one asset: the scheduler runs it again on a
    worker, the retry is counted, the OUTDIR is byte-identical to the local bake's."""
    import psutil

    address, client, procs = cluster
    folder, _, _ = baked
    manifest = tmp_path / "one.toml"
    manifest.write_text("[defaults]\n" + B.to_toml(SMALL) + "\n[[asset]]\n" + B.to_toml(
        {"input": str(SPOT), "name": "spot"}))
    run = subprocess.Popen([sys.executable, "-m", "cdrf_bake", "batch", str(manifest), "--scheduler", address,
                            "-o", str(tmp_path / "out"), "--json"], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        deadline, victim = time.monotonic() + 60, None
        while victim is None:
            assert time.monotonic() < deadline and run.poll() is None, run.communicate()
            busy = [w for w, keys in client.processing().items() if any("cdrf-bake-spot" in str(k) for k in keys)]
            if busy:
                victim = client.run(os.getpid, workers=busy[:1])[busy[0]]
            time.sleep(0.05)
        time.sleep(0.5)  # its bake child has started
        worker = psutil.Process(victim)
        bakes = worker.children(recursive=True)
        argv = bakes[0].cmdline()
        scratch_out = Path(argv[argv.index("-o") + 1])  # where that bake, left running, would publish
        worker.send_signal(signal.SIGKILL)  # the worker alone: its bake child must follow it (watch_parent)
        stdout, stderr = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
    left = [p for p in bakes if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
    assert left == [], [p.cmdline() for p in left]  # no orphan bake of the dead worker ...
    assert not scratch_out.exists()  # ... and none ran to its end meanwhile (the retry takes longer)
    scratch = next(p for p in scratch_out.parents if p.name.startswith(MIRROR_PREFIX))
    shutil.rmtree(scratch, ignore_errors=True)  # the dead worker's scratch folder
    assert run.returncode == 0, (stdout, stderr)
    events = _events(stdout)
    asset = next(e for e in events if e["event"] == "asset")
    assert asset["status"] == "ok" and asset["retries"] == 1, asset
    assert events[-1]["retries"] == 1
    _same_outputs(folder / "local" / "spot", tmp_path / "out" / "spot")


def test_local_cluster_and_a_failed_bake_is_not_retried(tmp_path):
    """``local:1`` starts its own worker on 127.0.0.1; a bake that fails (NaN coordinates: E103) is
    that asset's failed result with the bake's own error line, run once, and the batch exits 1."""
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 2 4\nf 2 3 4\n")
    manifest = tmp_path / "b.toml"
    manifest.write_text("[defaults]\n" + B.to_toml(SMALL) + "\n[[asset]]\ninput = \"nan.obj\"\n")
    p = _batch(manifest, "--scheduler", "local:1", "--json", "--log-dir", tmp_path / "logs")
    assert p.returncode == 1, p.stderr
    asset = next(e for e in _events(p.stdout) if e["event"] == "asset")
    assert asset["status"] == "failed" and asset["exit_code"] == 2 and asset["error_code"] == "E103", asset
    assert asset["retries"] == 0 and asset["worker"].startswith("tcp://127.0.0.1:")
    assert "error[E103]" in (tmp_path / "logs" / "nan.log").read_text()  # the worker's bake log came back
    assert not (tmp_path / "out" / "nan").exists()


def test_scheduler_gone_mid_run_is_one_coded_line_and_keeps_what_was_published(tmp_path):
    """A scheduler and one worker of its own; four assets, one at a time.  Once the first OUTDIR is
    published the scheduler is SIGKILLed: the batch exits 2 with one E108 line naming the assets
    published, whose OUTDIRs are kept whole, and no OUTDIR is half-written."""
    procs = []
    try:
        address = _start_scheduler(tmp_path, procs)
        procs.append(_start_worker(address, tmp_path / "w"))
        manifest = tmp_path / "four.toml"
        manifest.write_text("[defaults]\n" + B.to_toml(SMALL) + "".join(
            "\n[[asset]]\n" + B.to_toml({"input": str(SPOT), "name": f"a{i}", "sigma0": f"{i + 2}mm"})
            for i in range(4)))
        run = subprocess.Popen([sys.executable, "-m", "cdrf_bake", "batch", str(manifest), "--scheduler", address,
                                "-o", str(tmp_path / "out"), "--json", "--connect-timeout", "5"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
                               start_new_session=True)
        procs.append(run)
        deadline = time.monotonic() + 90
        while not list((tmp_path / "out").glob("a*/manifest.json")):
            assert time.monotonic() < deadline and run.poll() is None, run.communicate()
            time.sleep(0.05)
        _kill_group(procs[0])  # the scheduler
        stdout, stderr = run.communicate(timeout=60)
    finally:
        for p in reversed(procs):
            _kill_group(p)
    assert "Traceback" not in stderr, stderr
    assert_one_line_error(subprocess.CompletedProcess([], run.returncode, stdout, stderr), 2)
    assert "error[E108]" in stderr and "went away mid-run" in stderr and "run the batch again" in stderr
    published = sorted(p.parent.name for p in (tmp_path / "out").glob("a*/manifest.json"))
    ok = [e["name"] for e in _events(stdout) if e["event"] == "asset" and e["status"] == "ok"]
    assert 1 <= len(published) < 4 and sorted(ok) == published, (published, stdout)
    assert f"{len(published)} of 4 assets published and kept ({', '.join(ok)})" in stderr
    from cdrf_bake.core.files import sha256

    for name in published:  # kept whole: every output the manifest lists, with its sha256
        m = json.loads((tmp_path / "out" / name / "manifest.json").read_text())
        assert m["outputs"] and all(sha256(tmp_path / "out" / name / o["file"]) == o["sha256"]
                                    for o in m["outputs"].values())
    # nothing half-written: the published OUTDIRs and the locks beside them
    assert sorted(p.name for p in (tmp_path / "out").iterdir() if not p.name.endswith(".cdrf-lock")) == published


def _project(folder: Path) -> Path:
    """A project whose mesh reads files outside its own folder: meshes/spot_ref.obj names
    ../materials/spot.mtl (relative), whose map is an absolute path into textures/; the manifest
    allows both folders and names a project LUT (luts/generic.exr, from ``cdrf-bake lut``)."""
    from PIL import Image

    for sub in ("meshes", "materials", "textures", "luts"):
        (folder / sub).mkdir(parents=True)
    (folder / "meshes" / "spot_ref.obj").write_text("mtllib ../materials/spot.mtl\nusemtl skin\n" + SPOT.read_text())
    albedo = (folder / "textures" / "albedo.png").absolute()
    (folder / "materials" / "spot.mtl").write_text(f"newmtl skin\nKd 1 1 1\nmap_Kd {albedo}\n")
    Image.fromarray((np.arange(48, dtype=np.uint8).reshape(4, 4, 3) * 5)).save(albedo)
    with contextlib.redirect_stdout(io.StringIO()):
        assert cli_main(["lut", "-o", str(folder / "luts" / "generic.exr"), "--size", "65x33", "--sigma-max", "2"]) == 0
    manifest = folder / "meshes" / "batch.toml"  # the other folders named with ..
    manifest.write_text("[defaults]\n" + B.to_toml({**SMALL, "lut": "../luts/generic.exr",
                                                    "allow_refs": ["../materials", "../textures"]})
                        + "\n[[asset]]\n" + B.to_toml({"input": "spot_ref.obj", "name": "ref"}))
    return manifest


def test_allow_refs_folders_and_a_project_lut_travel(cluster, tmp_path):
    """Files outside the input's folder (an --allow-refs .mtl named relatively, its map named by an
    absolute path) and the --lut table are carried and read on the worker from its mirror of the
    client's paths: the outputs are byte-identical to a local batch's, no reference is refused or
    missing, no scratch path is published, and a local batch of the cluster's OUTDIR is up to date
    (the worker keyed the bake with the client's paths)."""
    address, _, _ = cluster
    manifest = _project(tmp_path / "proj")
    spec, _ = C.payload(B.load_manifest(manifest)[0])
    carried = {Path(p).relative_to((tmp_path / "proj").resolve()).as_posix() for p, _ in spec["files"]}
    assert carried == {"meshes/spot_ref.obj", "materials/spot.mtl", "textures/albedo.png", "luts/generic.exr"}
    local = _batch(manifest, "-o", tmp_path / "local", "--json")
    remote = _batch(manifest, "--scheduler", address, "-o", tmp_path / "cluster", "--json")
    assert local.returncode == 0 and remote.returncode == 0, (local.stderr, remote.stderr)
    _same_outputs(tmp_path / "local" / "ref", tmp_path / "cluster" / "ref")
    text = (tmp_path / "cluster" / "ref" / "manifest.json").read_text()
    assert "W105" not in text and MIRROR_PREFIX not in text  # the map was read; the client's paths only
    assert (tmp_path / "cluster" / "ref" / "lut.exr").read_bytes() == (tmp_path / "proj" / "luts" / "generic.exr").read_bytes()
    again = _batch(manifest, "-o", tmp_path / "cluster", "--json")
    assert [e["status"] for e in _events(again.stdout) if e["event"] == "asset"] == ["up to date"], again.stdout


def test_a_cache_dir_on_shared_storage_serves_every_task(cluster, tmp_path):
    """--cache-dir: every task's bake (each in a scratch mirror of its own, on either worker) uses
    the one folder, keyed by the client's paths: a second batch that changes only the texture size
    takes load, curvature and simplify from what the first batch's task stored."""
    address, _, _ = cluster
    shared = tmp_path / "shared-cache"
    manifest = tmp_path / "b.toml"
    for i, size in enumerate((64, 32)):
        manifest.write_text("[defaults]\n" + B.to_toml({**SMALL, "texture_size": size}) + "\n[[asset]]\n"
                            + B.to_toml({"input": str(SPOT), "name": "spot"}))
        p = _batch(manifest, "--scheduler", address, "-o", tmp_path / f"out{i}", "--cache-dir", shared, "--json")
        assert p.returncode == 0, p.stderr
        asset = next(e for e in _events(p.stdout) if e["event"] == "asset")
        if i == 0:
            assert "curvature" not in (asset.get("cached") or []), asset  # a fresh folder: computed
            assert len(list(shared.glob("*.pkl"))) >= 4
        else:
            assert {"load", "curvature", "simplify"} <= set(asset["cached"]), asset
            assert "bake" not in asset["cached"]  # the texture size changed: baked again


def test_shared_outdir_and_a_shared_lut_on_the_cluster(baked, cluster, tmp_path):
    """--shared-outdir: the worker publishes the OUTDIR itself (nothing travels back) with the same
    bytes; --shared-lut works with --scheduler as here: the same table and snippets a local batch
    writes from the same OUTDIRs."""
    from cdrf_bake.pipeline.shared_lut import SHARED_FILES, write_shared_lut

    folder, _, _ = baked
    address, client, _ = cluster
    asset = B.Asset("spot", SPOT, tmp_path / "direct" / "spot", options=dict(SMALL))
    spec, blobs = C.payload(asset, shared_outdir=True)
    out = client.submit(C.bake_task, spec, *[blobs[d] for _, d in spec["files"]], pure=False).result(120)
    assert out["result"]["status"] == "ok" and out["published"] and out["files"] == {}, out["result"]
    _same_outputs(folder / "local" / "spot", tmp_path / "direct" / "spot")

    manifest = folder / "batch.toml"
    p = _batch(manifest, "--scheduler", address, "--shared-outdir", "-o", tmp_path / "out",
               "--shared-lut", tmp_path / "lut", "--json")
    assert p.returncode == 0, p.stderr
    for name in ("spot", "skin", "textured"):
        _same_outputs(folder / "local" / name, tmp_path / "out" / name)
    assets = B.load_manifest(manifest, folder / "local")
    write_shared_lut(assets, tmp_path / "here")  # what a local batch writes after its bakes
    for f in SHARED_FILES.values():
        assert (tmp_path / "lut" / f).read_bytes() == (tmp_path / "here" / f).read_bytes(), f
    assert _events(p.stdout)[-1]["shared_lut"]["written"]


def test_shared_outdir_without_a_scheduler_is_one_coded_line(tmp_path):
    manifest = tmp_path / "b.toml"
    manifest.write_text("[[asset]]\ninput = \"x.obj\"\n")
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        code = cli_main(["batch", str(manifest), "--shared-outdir"])
    assert_one_line_error(subprocess.CompletedProcess([], code, "", err.getvalue()), 2)
    assert "--shared-outdir needs --scheduler" in err.getvalue()


def test_ctrl_c_stops_the_bakes_running_on_the_workers(cluster, tmp_path):
    """Ctrl-C (SIGINT) during a cluster batch: exit 130, the batch's tasks are cancelled, and the
    bake child already running on a worker is stopped there too (its task sees itself cancelled),
    not left to bake to its end; nothing is published."""
    import psutil

    address, client, _ = cluster
    manifest = tmp_path / "one.toml"
    manifest.write_text("[defaults]\n" + B.to_toml({**SMALL, "texture_size": 2048, "supersample": 4}) + "\n[[asset]]\n" + B.to_toml(
        {"input": str(SPOT), "name": "stopme"}))
    run = subprocess.Popen([sys.executable, "-m", "cdrf_bake", "batch", str(manifest), "--scheduler", address,
                            "-o", str(tmp_path / "out"), "--json"], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        deadline, bakes = time.monotonic() + 60, []
        while not bakes:  # the bake child of this asset, running under a worker
            assert time.monotonic() < deadline and run.poll() is None, run.communicate()
            for p in psutil.process_iter(["cmdline"]):
                argv = p.info["cmdline"] or []
                if "bake" in argv and any(str(tmp_path / "out" / "stopme") in a for a in argv):
                    bakes.append(p)
            time.sleep(0.05)
        run.send_signal(signal.SIGINT)
        stdout, stderr = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 130 and "Traceback" not in stderr, (run.returncode, stderr)
    gone_by = time.monotonic() + 8  # the bake alone takes longer
    while any(p.is_running() and p.status() != psutil.STATUS_ZOMBIE for p in bakes):
        assert time.monotonic() < gone_by, [p.cmdline() for p in bakes]
        time.sleep(0.1)
    assert not (tmp_path / "out" / "stopme").exists()


def test_the_client_submits_a_bake_only_to_a_free_slot(cluster):
    """List scheduling: the slots are the workers' threads (these two declare no cdrf-bake resource,
    one thread each), or their cdrf-bake resources when every worker declares it."""
    _, client, _ = cluster
    tasks = C._Tasks(client, 0, None)
    assert not tasks.per_worker and tasks.slots() == 2

    class Fake:
        def __init__(self, workers):
            self.workers = workers

        def scheduler_info(self, n_workers=5):
            return {"workers": self.workers}
    fake = Fake({"a": {"nthreads": 4, "resources": {C.RESOURCE: 1}}, "b": {"nthreads": 8, "resources": {C.RESOURCE: 2}}})
    assert C._Tasks(fake, 0, None).slots() == 3
    fake.workers = {"a": {"nthreads": 4, "resources": {C.RESOURCE: 1}}, "b": {"nthreads": 8}}
    assert C._Tasks(fake, 0, None).slots() == 12  # one worker declares none: a bake per thread
    fake.workers = {}
    assert C._Tasks(fake, 0, None).slots() == 1  # no worker yet: one task waits for one


def test_the_bake_child_is_not_given_the_nannys_malloc_trim(cluster, tmp_path):
    """A `dask worker` (with its nanny) runs with distributed.nanny.pre-spawn-environ set
    (MALLOC_TRIM_THRESHOLD_=65536, which cost a draft bake ~1 s of system time); its bake child has
    them unset, as a local bake has."""
    def probe(folder: str) -> tuple[dict, dict]:  # nested: sent by value to the worker
        """Run on a Dask worker: (the worker's environment, the one a bake child of it gets from the
        cluster task's variables: a stand-in child dumps it)."""
        import json as j
        from pathlib import Path as P

        from cdrf_bake.pipeline import batch as b, cluster as c

        dump = P(folder) / "env.json"
        old = b.bake_argv
        b.bake_argv = lambda a: [sys.executable, "-c", f"import json, os; open({str(dump)!r}, 'w').write(json.dumps(dict(os.environ)))"]
        try:
            asset = b.with_config(b.Asset("probe", P(folder) / "x.obj", P(folder) / "out", {}), P(folder))
            b.run_child(asset, P(folder), c._not_the_nannys())
        finally:
            b.bake_argv = old
        return dict(os.environ), j.loads(dump.read_text())

    _, client, _ = cluster
    worker, child = client.submit(probe, str(tmp_path), pure=False).result(60)
    assert worker.get("MALLOC_TRIM_THRESHOLD_") == "65536"  # the nanny's
    assert "MALLOC_TRIM_THRESHOLD_" not in child and child["CDRF_BAKE_PARENT_PID"]
