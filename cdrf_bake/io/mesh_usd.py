"""USD (usda, usdc, usdz) through usd-core (pxr), in an isolated worker with a memory cap.

A corrupt file can crash usd-core or ask it for terabytes (usdc states its array sizes), so the
stage is read in a child process (:func:`cdrf_bake.core.isolate.run_isolated`) whose address space
is capped for the read: USD then reports std::bad_alloc, which becomes an InputError, instead of
being killed for memory; native diagnostics on stderr become warnings.  Every visible
UsdGeom.Mesh (instance proxies included; proxy and guide purposes skipped) is taken with its world
transform; polygons are fan-triangulated; ``orientation = leftHanded`` is honoured; UVs come from
``primvars:st`` (or the first texCoord2f primvar), faceVarying or vertex; the bound
UsdPreviewSurface material covering the most faces is the input's material
(:mod:`~cdrf_bake.io.usd_material`: factors, the diffuse texture's image bytes).  Lengths are in stage
units, with ``metersPerUnit`` returned for the conversion to metres.  Before the stage is opened its
sublayers, references, payloads and asset paths are judged (cdrf_bake.io.refs): a layer outside
the input's folder (and the ``--allow-refs`` folders) is E106, such an asset path W105.
"""

from __future__ import annotations

import contextlib
import re
from pathlib import Path

import numpy as np

from cdrf_bake.core.errors import DependencyError, InputError, warning
from cdrf_bake.io.asset import SceneGraph, SceneNode
from cdrf_bake.io.mesh_raw import (RawMesh, library_errors, merge_normals, merge_uvs, partial_uvs, unique,
                                   world_normals)
from cdrf_bake.io.usd_material import usd_material


def read_usd(path: Path, fmt: str, head: bytes, allow=()) -> RawMesh:
    """USD in an isolated worker: a corrupt file can crash usd-core or ask it for terabytes,
    and the address-space cap that turns the latter into an error must not bind the parent.
    ``allow``: the LoadOptions.allow_refs folders its layers and assets may be in besides its own."""
    from cdrf_bake.core.isolate import run_isolated

    return run_isolated(_read_usd_here, path, tuple(map(str, allow)), stage="load", library="usd-core")


def _read_usd_here(path: Path, allow: tuple = ()) -> RawMesh:
    try:
        from pxr import Usd, UsdGeom
    except ImportError:
        raise DependencyError(f"{path}: reading USD needs usd-core (pip install usd-core)") from None
    native: list[str] = []
    budget = _usd_memory_budget(path)
    with library_errors(path, "usd"), _native_stderr(native), _address_space_limit(budget):
        refused = _refused_refs(path, allow)  # before the stage composes (and so reads) them
        stage = Usd.Stage.Open(str(path))
        if stage is None:
            raise InputError(f"{path}: USD could not open the stage", code="E102")
        time_code = Usd.TimeCode.EarliestTime()
        parts, prims, warns, nodes, graph = [], [], [], 0, {}
        for prim in stage.Traverse(Usd.TraverseInstanceProxies()):
            nodes += 1
            if prim.IsA(UsdGeom.PointInstancer):
                warns.append(warning("W102", "skipped PointInstancer prims (instanced geometry is not expanded)"))
            if not prim.IsA(UsdGeom.Mesh):
                continue
            img = UsdGeom.Imageable(prim)
            if img.ComputeVisibility(time_code) == UsdGeom.Tokens.invisible:
                continue
            if img.ComputePurpose() in (UsdGeom.Tokens.proxy, UsdGeom.Tokens.guide):
                continue
            part = _usd_mesh(path, UsdGeom.Mesh(prim), time_code, warns)
            if part is not None:
                parts.append(part)
                prims.append(prim)
                graph = _add_prim(graph, prim, time_code)
        metres = float(UsdGeom.GetStageMetersPerUnit(stage))
        authored = UsdGeom.StageHasAuthoredMetersPerUnit(stage)
        up_axis = str(UsdGeom.GetStageUpAxis(stage))
        material, looks, own = usd_material(path, [(m, len(p[1])) for m, p in zip(prims, parts)], allow)
    warns += [r.warning() for r in refused]
    warns += [warning("W104", f"usd: {line}") for line in native]
    if not authored:
        warns.append(warning("W101", f"metersPerUnit is not authored: using the USD fallback {metres:g}"))
    if not metres > 0:
        raise InputError(f"{path}: metersPerUnit must be > 0 (got {metres})", code="E102")
    if not parts:
        return RawMesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), None, nodes=nodes, warnings=warns)
    offsets = np.cumsum([0] + [len(p[0]) for p in parts[:-1]])
    corner_uv = merge_uvs([p[2] for p in parts], [p[1] for p in parts], warns)
    return RawMesh(
        np.concatenate([p[0] for p in parts]),
        np.concatenate([p[1] + o for p, o in zip(parts, offsets)]),
        corner_uv, metres_per_unit=metres, source_units=f"metersPerUnit={metres:g}",
        file_vertices=sum(len(p[0]) for p in parts), file_faces=sum(p[3] for p in parts),
        polygons_triangulated=sum(p[4] for p in parts), primitives=len(parts), nodes=nodes,
        up_axis=up_axis, warnings=warns + looks, material=material, scene=_scene_graph(graph),
        part_materials=tuple(None if m is None else m.sampled(p[2] is not None) for m, p in zip(own, parts)),
        material_uv=partial_uvs([p[2] for p in parts], [p[1] for p in parts]),
        face_part=np.concatenate([np.full(len(p[1]), i, np.int64) for i, p in enumerate(parts)]),
        corner_normals=merge_normals([p[5] for p in parts], [p[1] for p in parts]))


def _add_prim(graph: dict, prim, time_code) -> dict:
    """``graph`` ({path: [name, parent path, world (4, 4), parts]}, insertion = parents first; its
    "" entry counts the parts) with the mesh prim ``prim`` as the next part and its ancestors;
    worlds are column-vector, stage units."""
    part = graph.setdefault("", [0])[0]
    graph[""][0] += 1
    chain = []
    p = prim
    while p and not p.IsPseudoRoot() and str(p.GetPath()) not in graph:
        chain.append(p)
        p = p.GetParent()
    from pxr import UsdGeom

    for q in reversed(chain):  # parents first
        xf = UsdGeom.Xformable(q)
        world = np.array(xf.ComputeLocalToWorldTransform(time_code), np.float64).T if xf else None
        parent = str(q.GetParent().GetPath()) if not q.GetParent().IsPseudoRoot() else None
        if world is None:  # a Scope: where its parent is
            world = graph[parent][2] if parent else np.eye(4)
        graph[str(q.GetPath())] = [q.GetName(), parent, world, []]
    graph[str(prim.GetPath())][3].append(part)
    return graph


def _scene_graph(graph: dict) -> SceneGraph | None:
    """The SceneGraph of the prims in ``graph`` (see _add_prim): local = parent world^-1 x world."""
    paths = [p for p in graph if p]  # "" counts the parts
    if not paths:
        return None
    index = {p: i for i, p in enumerate(paths)}
    nodes = []
    for path in paths:
        name, parent, world, parts = graph[path]
        local = world if parent is None else np.linalg.solve(graph[parent][2], world)
        nodes.append(SceneNode(name, -1 if parent is None else index[parent],
                               tuple(float(x) for x in local.reshape(-1)), tuple(parts),
                               name if parts else ""))
    return SceneGraph(tuple(nodes))


def _refused_refs(path: Path, allow) -> list:
    """The refused asset paths (textures, ...) of the stage, for a W105 each; InputError (E106) for a
    refused sublayer, reference or payload: that is geometry, and usd-core would compose it."""
    from cdrf_bake.io.refs import usd_refs

    refused = [r for r in usd_refs(path, allow) if r.refused]
    layer = next((r for r in refused if r.kind == "USD layer"), None)
    if layer is not None:
        raise layer.error(path)
    return refused


def _usd_memory_budget(path: Path) -> int:
    """Bytes of address space USD may add while reading ``path``: 2 GiB or 64x the file
    (plus 128 MiB a core), at most the machine's memory. A corrupt usdc can ask for terabytes (it states array
    sizes); with a limit USD reports std::bad_alloc instead of being killed for memory."""
    import os

    # plus thread stacks and malloc arenas, which USD's worker threads reserve per core
    want = max(2 << 30, 64 * path.stat().st_size) + (128 << 20) * (os.cpu_count() or 1)
    try:
        return min(want, os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return want


@contextlib.contextmanager
def _address_space_limit(extra: int):
    """Cap this process's address space at its current size plus ``extra`` bytes, for the block."""
    import os

    try:
        import resource

        soft, hard = resource.getrlimit(resource.RLIMIT_AS)
        with open("/proc/self/statm") as f:
            limit = int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE") + extra
    except (ImportError, OSError, ValueError):  # not Linux: no cap
        yield
        return
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    if soft != resource.RLIM_INFINITY and soft <= limit:  # already capped tighter
        yield
        return
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


@contextlib.contextmanager
def _native_stderr(lines: list):
    """Collect what native code writes to file descriptor 2 (USD's diagnostics) into ``lines``."""
    import os
    import sys
    import tempfile

    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no usable descriptor 2: let it be
        yield
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read(1 << 16).decode("utf-8", "replace")
            # "Warning: in _ReportErrors at line 3326 of .../stage.cpp -- In </m>: ..." -> "In </m>: ..."
            text = re.sub(r"(?m)^(Warning|Error|Coding Error): in \S+ at line \d+ of \S+ -- ", "", text)
            lines += unique([" ".join(ln.split()) for ln in text.splitlines() if ln.strip()])[:5]


def _usd_mesh(path: Path, mesh, time_code, warns: list):
    """(world vertices, triangles, corner UVs or None, polygons, n-gons, corner normals or None) of
    one UsdGeom.Mesh."""
    from pxr import UsdGeom

    points = mesh.GetPointsAttr().Get(time_code)
    counts = mesh.GetFaceVertexCountsAttr().Get(time_code)
    indices = mesh.GetFaceVertexIndicesAttr().Get(time_code)
    if points is None or counts is None or indices is None or len(counts) == 0:
        return None
    v = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    counts = np.asarray(counts, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    name = mesh.GetPath()
    if counts.sum() != len(indices) or (counts < 0).any():
        raise InputError(f"{path}: faceVertexCounts of {name} sum to {counts.sum()}, "
                         f"but it has {len(indices)} faceVertexIndices", code="E102")
    corners = _fan_corners(counts)  # (t, 3) positions into faceVertexIndices
    if (counts < 3).any():
        warns.append(warning("W102", f"{name}: skipped {int((counts < 3).sum())} faces with fewer than 3 vertices"))
    if len(indices) and (indices.min() < 0 or indices.max() >= len(v)):
        raise InputError(f"{path}: faceVertexIndices of {name} are outside 0..{len(v) - 1}", code="E102")
    faces = indices[corners]
    uv = _usd_uv(mesh, time_code, len(v), len(indices), corners, faces, warns)
    world = np.array(mesh.ComputeLocalToWorldTransform(time_code), dtype=np.float64)
    v = v @ world[:3, :3] + world[3, :3]  # Gf matrices act on row vectors
    normals = _usd_normals(mesh, time_code, len(v), len(indices), corners, faces)
    if normals is not None:
        normals = world_normals(normals, world.T)
    left = mesh.GetOrientationAttr().Get(time_code) == UsdGeom.Tokens.leftHanded
    if left != (np.linalg.det(world[:3, :3]) < 0):
        faces = faces[:, [0, 2, 1]]
        uv = None if uv is None else uv[:, [0, 2, 1]]
        normals = None if normals is None else normals[:, [0, 2, 1]]
    return v, faces, uv, len(counts), int((counts > 3).sum()), normals


def _usd_normals(mesh, time_code, n_points, n_corners, corners, faces):
    """(t, 3, 3) corner normals from primvars:normals (else the normals attribute), or None."""
    from pxr import UsdGeom

    pv = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("normals")
    if pv and pv.HasValue():
        values, interp = pv.ComputeFlattened(time_code), pv.GetInterpolation()
    else:
        values, interp = mesh.GetNormalsAttr().Get(time_code), mesh.GetNormalsInterpolation()
    if values is None or len(values) == 0:
        return None
    n = np.asarray(values, dtype=np.float64).reshape(-1, 3)
    if interp == UsdGeom.Tokens.faceVarying and len(n) == n_corners:
        return n[corners]
    if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(n) == n_points:
        return n[faces]
    return None  # uniform or mis-sized: not per corner, fitted normals are used


def _fan_corners(counts: np.ndarray) -> np.ndarray:
    """(t, 3) face-vertex positions of the fan triangulation of polygons with these counts."""
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    ntri = np.maximum(counts - 2, 0)
    poly = np.repeat(np.arange(len(counts)), ntri)
    k = np.arange(ntri.sum()) - np.repeat(np.cumsum(ntri) - ntri, ntri)  # 0.. within a polygon
    s = start[poly]
    return np.column_stack([s, s + k + 1, s + k + 2])


def _usd_uv(mesh, time_code, n_points, n_corners, corners, faces, warns):
    """Corner UVs from primvars:st (or the first texCoord2f primvar), or None."""
    from pxr import Sdf, UsdGeom

    api = UsdGeom.PrimvarsAPI(mesh)
    pv = api.GetPrimvar("st")
    if not (pv and pv.HasValue()):
        pv = next((p for p in api.GetPrimvarsWithValues()
                   if p.GetTypeName() == Sdf.ValueTypeNames.TexCoord2fArray), None)
    if not pv:
        return None
    values = pv.ComputeFlattened(time_code)
    if values is None:
        return None
    st = np.asarray(values, dtype=np.float64)
    interp = pv.GetInterpolation()
    if st.ndim != 2 or st.shape[1] != 2:
        warns.append(warning("W103", f"{mesh.GetPath()}: {pv.GetName()} is {pv.GetTypeName()}, not 2D: not used as UVs"))
        return None
    if interp == UsdGeom.Tokens.faceVarying and len(st) == n_corners:
        return st[corners]
    if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(st) == n_points:
        return st[faces]
    warns.append(warning("W103", f"{mesh.GetPath()}: {pv.GetName()} has {interp} interpolation with "
                         f"{len(st)} values: not used as UVs"))
    return None
