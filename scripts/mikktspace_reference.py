"""Blender 5's MikkTSpace tangents as a reference for cdrf_bake.geometry.tangents.

    .venv/bin/python scripts/mikktspace_reference.py compare      # UV sphere, torus, Spot: angle differences
    .venv/bin/python scripts/mikktspace_reference.py store        # regenerate tests/data/mikktspace_blender.npz

Each mesh goes to Blender (bpy in its own venv, .tools/blender, as scripts/interop.py runs it; a
subprocess of this same file with ``--bpy IN OUT``), smooth shaded, and comes back with Blender's
float32 positions, corner normals and UVs and ``Mesh.calc_tangents``' tangent and bitangent sign per
corner.  Ours is computed on Blender's own float32 inputs, so only the algorithm differs.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
BLENDER_PYTHON = Path(os.environ.get("CDRF_BLENDER_PYTHON") or ROOT / ".tools" / "blender" / "bin" / "python")
STORE = ROOT / "tests" / "data" / "mikktspace_blender.npz"


# --- inside Blender -------------------------------------------------------------

def _bpy_main(src: str, dst: str) -> None:
    import bpy

    data = np.load(src)
    me = bpy.data.meshes.new("m")
    me.from_pydata(data["vertices"].tolist(), [], data["faces"].tolist())
    uv = me.uv_layers.new(name="UVMap")
    uv.data.foreach_set("uv", data["corner_uv"].astype(np.float32).ravel())
    me.polygons.foreach_set("use_smooth", [True] * len(me.polygons))
    me.update()
    me.calc_tangents(uvmap="UVMap")
    k = len(me.loops)
    out = {name: np.zeros(k * width, np.float32) for name, width in (("tangent", 3), ("sign", 1), ("normal", 3),
                                                                         ("uv", 2))}
    me.loops.foreach_get("tangent", out["tangent"])
    me.loops.foreach_get("bitangent_sign", out["sign"])
    me.corner_normals.foreach_get("vector", out["normal"])
    me.uv_layers["UVMap"].data.foreach_get("uv", out["uv"])  # the layer object from before goes stale
    co = np.zeros(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", co)
    loops = np.zeros(k, np.int64)
    me.loops.foreach_get("vertex_index", loops)
    np.savez(dst, vertices=co.reshape(-1, 3), faces=loops.reshape(-1, 3), normals=out["normal"].reshape(-1, 3, 3),
             corner_uv=out["uv"].reshape(-1, 3, 2), tangents=out["tangent"].reshape(-1, 3, 3),
             signs=out["sign"].reshape(-1, 3))


# --- the meshes -----------------------------------------------------------------

def uv_sphere(nu: int, nv: int, r: float = 1.0):
    """Latitude-longitude sphere: u = longitude / 2 pi, v = 1 - colatitude / pi; seam at u = 0, one
    pole vertex per column (each with its own u)."""
    iu, iv = np.meshgrid(np.arange(nu + 1), np.arange(1, nv), indexing="ij")
    phi, theta = 2 * np.pi * iu / nu, np.pi * iv / nv
    ring = np.c_[(np.sin(theta) * np.cos(phi)).ravel(), (np.sin(theta) * np.sin(phi)).ravel(), np.cos(theta).ravel()]
    ring_uv = np.c_[(iu / nu).ravel(), (1 - iv / nv).ravel()]
    idx = np.arange((nu + 1) * (nv - 1)).reshape(nu + 1, nv - 1)
    north = len(ring) + np.arange(nu)
    south = north + nu
    v = np.vstack([ring, np.tile([0, 0, 1.0], (nu, 1)), np.tile([0, 0, -1.0], (nu, 1))]) * r
    vuv = np.vstack([ring_uv, np.c_[(np.arange(nu) + 0.5) / nu, np.ones(nu)],
                     np.c_[(np.arange(nu) + 0.5) / nu, np.zeros(nu)]])
    a, b = idx[:-1, :-1], idx[1:, :-1]
    c, d = idx[1:, 1:], idx[:-1, 1:]
    faces = np.vstack([np.c_[a.ravel(), d.ravel(), c.ravel()], np.c_[a.ravel(), c.ravel(), b.ravel()],
                       np.c_[north, idx[:-1, 0], idx[1:, 0]], np.c_[south, idx[1:, -1], idx[:-1, -1]]])
    return v, faces, vuv[faces]


def torus(nu: int, nv: int, ring: float = 1.0, tube: float = 0.375, mirror: bool = False):
    """Torus with u around the ring, v around the tube (seams at u = 0 and v = 0); ``mirror``
    folds u at 0.5 (u' = 1 - |2u - 1|), so one half of the UVs is mirrored."""
    iu, iv = np.meshgrid(np.arange(nu + 1), np.arange(nv + 1), indexing="ij")
    phi, theta = 2 * np.pi * iu / nu, 2 * np.pi * iv / nv
    rr = ring + tube * np.cos(theta)
    v = np.c_[(rr * np.cos(phi)).ravel(), (rr * np.sin(phi)).ravel(), (tube * np.sin(theta)).ravel()]
    u = (iu / nu).ravel()
    uv = np.c_[1 - np.abs(2 * u - 1) if mirror else u, (iv / nv).ravel()]
    idx = np.arange(len(v)).reshape(nu + 1, nv + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    faces = np.vstack([np.c_[a.ravel(), b.ravel(), c.ravel()], np.c_[a.ravel(), c.ravel(), d.ravel()]])
    return v, faces, uv[faces]


def spot():
    sys.path.insert(0, str(ROOT))
    from cdrf_bake.io.meshes import load

    m = load(ROOT / "examples" / "data" / "spot.obj").mesh
    return m.vertices, m.faces, m.corner_uv


# --- driving Blender and comparing ------------------------------------------------

def blender(v, f, uv) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(src, vertices=np.asarray(v, np.float32), faces=np.asarray(f, np.int64),
                 corner_uv=np.asarray(uv, np.float32))
        p = subprocess.run([str(BLENDER_PYTHON), __file__, "--bpy", str(src), str(dst)], capture_output=True, text=True)
        if p.returncode:
            raise SystemExit(f"Blender failed:\n{p.stderr[-2000:]}")
        with np.load(dst) as d:
            return {k: d[k] for k in d.files}


def ours(ref: dict) -> np.ndarray:
    sys.path.insert(0, str(ROOT))
    from cdrf_bake.geometry.tangents import mikktspace

    return mikktspace(ref["vertices"].astype(np.float64), ref["faces"], ref["normals"].astype(np.float64),
                      ref["corner_uv"].astype(np.float64))


def angles_deg(ref: dict, t: np.ndarray) -> np.ndarray:
    a = t[..., :3].reshape(-1, 3)
    b = ref["tangents"].reshape(-1, 3).astype(np.float64)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip((a * b).sum(1), -1.0, 1.0)))


def compare() -> None:
    cases = {"UV sphere 64x32": uv_sphere(64, 32), "torus 96x48": torus(96, 48),
             "torus 48x24, mirrored UVs": torus(48, 24, mirror=True), "Spot (examples/data/spot.obj)": spot()}
    for name, (v, f, uv) in cases.items():
        ref = blender(v, f, uv)
        t = ours(ref)
        d = angles_deg(ref, t)
        signs = int((t[..., 3] != ref["signs"]).sum())
        print(f"{name}: {len(f)} faces, {d.size} corners: angle to Blender max {d.max():.2e} deg, "
              f"p99 {np.percentile(d, 99):.2e}, median {np.median(d):.2e}; corners > 0.1 deg: {int((d > 0.1).sum())}; "
              f"sign differs: {signs}")


def store() -> None:
    cases = {"sphere": uv_sphere(12, 8), "mirror": torus(12, 8, mirror=True)}
    out = {}
    for name, (v, f, uv) in cases.items():
        ref = blender(v, f, uv)
        for k in ("vertices", "faces", "normals", "corner_uv", "tangents", "signs"):
            out[f"{name}_{k}"] = ref[k]
    STORE.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(STORE, **out)
    print(f"wrote {STORE.relative_to(ROOT)} ({STORE.stat().st_size} bytes)")


if __name__ == "__main__":
    if sys.argv[1:2] == ["--bpy"]:
        _bpy_main(sys.argv[2], sys.argv[3])
    elif sys.argv[1:2] == ["compare"]:
        compare()
    elif sys.argv[1:2] == ["store"]:
        store()
    else:
        raise SystemExit(__doc__)
