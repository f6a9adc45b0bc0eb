"""Only the input's own files (issue 16): a reference that is absolute, escapes the input's folder or is a URI
with a scheme is not read -- a geometry buffer or USD layer is one E106 line, a texture or material file a
W105 warning naming it -- and is never named in the depfile nor hashed into the cache key, unless
``--allow-refs DIR`` allows its folder (cdrf_bake.io.refs)."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import pytest
import trimesh

from helpers import assert_one_line_error, run

from cdrf_bake.core.errors import InputError, code_of
from cdrf_bake.io.meshes import LoadOptions, load
from cdrf_bake.pipeline.cache import input_dependencies, input_fingerprint

TRI = "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n"


@pytest.fixture
def folders(tmp_path):
    """(the input's folder, a folder beside it holding a secret)."""
    inp, other = tmp_path / "in", tmp_path / "other"
    inp.mkdir()
    other.mkdir()
    (other / "secret.png").write_bytes(b"not yours")
    return inp, other


def _gltf(folder: Path, name="ball.gltf", images=(), move_buffer_to=None) -> Path:
    """A ball as .gltf with two .bin buffers beside it; ``images`` as image URIs; one buffer moved elsewhere."""
    for n, data in trimesh.creation.icosphere(1, radius=0.05).export(file_type="gltf").items():
        if not n.endswith(".gltf"):
            (folder / n).write_bytes(data)
    tree = json.loads(trimesh.creation.icosphere(1, radius=0.05).export(file_type="gltf")["model.gltf"])
    if images:
        tree["images"] = [{"uri": u} for u in images]
    if move_buffer_to is not None:
        b = tree["buffers"][1]
        (move_buffer_to / "moved.bin").write_bytes((folder / b["uri"]).read_bytes())
        b["uri"] = str(move_buffer_to / "moved.bin")
    (folder / name).write_text(json.dumps(tree))
    return folder / name


def _w105(warnings) -> list[str]:
    return [str(w) for w in warnings if code_of(w) == "W105"]


def test_gltf_images_outside_the_folder_are_refused_and_named(folders):
    inp, other = folders
    (inp / "tex.png").write_bytes(b"mine")
    uris = ["/etc/passwd", "file:///etc/passwd", "https://example.com/t.png", "../other/secret.png",
            "%2e%2e/other/secret.png", "tex.png", "data:image/png;base64,AAAA"]
    path = _gltf(inp, images=uris)
    r = load(path)
    warned = _w105(r.info.warnings)
    assert len(warned) == 5 and all(w.startswith("image '") for w in warned), warned
    for uri in uris[:5]:
        assert sum(f"'{uri}'" in w for w in warned) == 1, uri
    assert "pass --allow-refs DIR" in warned[0] and "--allow-refs" not in warned[2]  # no folder lets https: in
    deps = input_dependencies(path)
    assert sorted(p.name for p in deps) == ["gltf_buffer_0.bin", "gltf_buffer_1.bin", "tex.png"]
    assert all(p.parent == inp.resolve() for p in deps)
    # the refused files are not hashed: changing them does not change the key
    key = input_fingerprint(path)
    (other / "secret.png").write_bytes(b"changed")
    assert input_fingerprint(path) == key
    (inp / "tex.png").write_bytes(b"mine, changed")
    assert input_fingerprint(path) != key


def test_a_symlink_out_of_the_folder_is_refused(folders):
    inp, other = folders
    (inp / "link.png").symlink_to(other / "secret.png")
    path = _gltf(inp, images=["link.png"])
    assert len(_w105(load(path).info.warnings)) == 1
    assert "link.png" not in {p.name for p in input_dependencies(path)}


def test_a_gltf_buffer_outside_the_folder_is_one_coded_line(folders, tmp_path):
    inp, other = folders
    path = _gltf(inp, move_buffer_to=other)
    with pytest.raises(InputError) as e:
        load(path)
    assert e.value.code == "E106" and "buffer '" in str(e.value) and "moved.bin" in str(e.value)
    p = run("bake", path, "-o", tmp_path / "o", "--quality", "draft", "--no-preview")
    assert_one_line_error(p, 2)
    assert "error[E106]: " in p.stderr and "--allow-refs DIR" in p.stderr
    # allowed: it loads, and the moved buffer is an input of the depfile and of the key
    opts = LoadOptions(allow_refs=(str(other.resolve()),)).validate()
    assert len(load(path, opts).mesh.faces) == 80
    assert other.resolve() / "moved.bin" in input_dependencies(path, opts.allow_refs)
    assert other.resolve() / "moved.bin" not in input_dependencies(path)
    key = input_fingerprint(path, opts.allow_refs)
    (other / "unrelated.txt").write_text("x")
    assert input_fingerprint(path, opts.allow_refs) == key
    (other / "moved.bin").write_bytes((other / "moved.bin").read_bytes()[:-4] + b"\1\2\3\4")
    assert input_fingerprint(path, opts.allow_refs) != key


def test_obj_mtllib_and_maps_outside_the_folder(folders):
    inp, other = folders
    (other / "x.mtl").write_text("newmtl far\nmap_Kd secret.png\n")
    (inp / "mine.mtl").write_text("newmtl a\nmap_Kd -s 1 1 1 -o 0 0 tex.png\nmap_Ks /etc/passwd\n"
                                  "bump -bm 0.5 ../other/secret.png\nmap_d missing.png\n")
    (inp / "tex.png").write_bytes(b"mine")
    (inp / "m.obj").write_text("mtllib ../other/x.mtl\nmtllib mine.mtl\n" + TRI)
    r = load(inp / "m.obj")
    warned = _w105(r.info.warnings)
    assert len(warned) == 4, warned
    assert "material library '../other/x.mtl'" in warned[0] and "texture (map_Ks) '/etc/passwd'" in warned[1]
    assert "texture (bump) '../other/secret.png'" in warned[2]
    assert "texture (map_d) 'missing.png' not read: no such file" in warned[3]  # allowed but not there: warned too
    assert [p.name for p in input_dependencies(inp / "m.obj")] == ["mine.mtl", "tex.png"]  # missing.png: not there
    allowed = input_dependencies(inp / "m.obj", (str(other.resolve()),))
    assert [p.name for p in allowed] == ["x.mtl", "mine.mtl", "tex.png", "secret.png"]


def test_trimesh_reads_through_the_checking_resolver(folders):
    """Whatever trimesh asks for (a reader that follows materials) goes through the same rules."""
    from cdrf_bake.io.refs import resolver

    inp, other = folders
    (inp / "tex.png").write_bytes(b"mine")
    refused = []
    r = resolver(inp / "m.obj", (), refused)
    assert r.get("tex.png") == b"mine"
    for name in ("/etc/passwd", "../other/secret.png", "file:///etc/passwd", "secret.png/../../other/secret.png"):
        with pytest.raises(ValueError):
            r.get(name)
    assert len(refused) == 4
    assert resolver(inp / "m.obj", (str(other),)).get("../other/secret.png") == b"not yours"


def test_usd_reference_outside_the_folder(folders, tmp_path):
    inp, other = folders
    (other / "part.usda").write_text(textwrap.dedent("""\
        #usda 1.0
        def Mesh "m" {
            int[] faceVertexCounts = [3]
            int[] faceVertexIndices = [0, 1, 2]
            point3f[] points = [(0, 0, 0), (0.1, 0, 0), (0, 0.1, 0)]
        }
        """))
    (inp / "root.usda").write_text(textwrap.dedent(f"""\
        #usda 1.0
        (
            metersPerUnit = 1
        )
        def "r" (
            references = @{other / 'part.usda'}@</m>
        )
        {{
            asset inputs:file = @/etc/passwd@
        }}
        """))
    with pytest.raises(InputError) as e:
        load(inp / "root.usda")
    assert e.value.code == "E106" and "USD layer '" in str(e.value) and "an absolute path" in str(e.value)
    assert input_dependencies(inp / "root.usda") == []
    allow = (str(other.resolve()),)
    r = load(inp / "root.usda", LoadOptions(allow_refs=allow))
    assert len(r.mesh.faces) == 1
    assert _w105(r.info.warnings) == ["USD asset '/etc/passwd' not read: an absolute path; "
                                      "pass --allow-refs DIR to allow a folder"]
    assert input_dependencies(inp / "root.usda", allow) == [other.resolve() / "part.usda"]


def test_allow_refs_flag_is_repeatable_checked_and_in_the_manifest(folders, tmp_path):
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.pipeline.plan import resolve

    inp, other = folders
    path = _gltf(inp, images=["../other/secret.png"])
    p = run("bake", path, "-o", tmp_path / "o", "--allow-refs", tmp_path / "nowhere")
    assert_one_line_error(p, 2)
    assert "error[E100]: --allow-refs " in p.stderr and "no such folder" in p.stderr
    cfg = BakeConfig.from_mapping({"allow_refs": [str(other), str(inp)]}, "test")
    assert resolve(BakeConfig(**cfg)).load.allow_refs == tuple(sorted((str(other.resolve()), str(inp.resolve()))))
    p = run("bake", path, "-o", tmp_path / "o", "--quality", "draft", "--target-faces", "60", "--texture-size", "64",
            "--no-preview", "--formats", "glb", "--sigma0", "5mm", "--allow-refs", other, "--allow-refs", inp,
            "--depfile", tmp_path / "o.d")
    assert p.returncode == 0, p.stderr
    assert "W105" not in p.stderr
    m = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert m["options"]["stages"]["load"]["allow_refs"] == sorted([str(other.resolve()), str(inp.resolve())])
    assert str(other.resolve() / "secret.png") in (tmp_path / "o.d").read_text()


def test_a_refused_image_is_never_in_an_output_nor_the_depfile(folders, tmp_path):
    """A .gltf whose material's image is a real PNG outside its folder bakes with one W105 line; no output
    holds the image's bytes and the depfile does not name it."""
    from PIL import Image

    inp, other = folders
    Image.new("RGB", (4, 4), (201, 13, 77)).save(other / "far.png")
    path = _gltf(inp, images=[str(other / "far.png")])
    tree = json.loads(path.read_text())
    tree["textures"] = [{"source": 0}]
    tree["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
    for prim in tree["meshes"][0]["primitives"]:
        prim["material"] = 0
    path.write_text(json.dumps(tree))
    p = run("bake", path, "-o", tmp_path / "o", "--quality", "draft", "--target-faces", "60", "--texture-size", "64",
            "--no-preview", "--formats", "glb,usda", "--sigma0", "5mm", "--depfile", tmp_path / "o.d")
    assert p.returncode == 0, p.stderr
    lines = [x for x in p.stderr.splitlines() if "W105" in x]
    assert lines == [f"cdrf-bake: warning[W105]: image '{other / 'far.png'}' not read: an absolute path; "
                     "pass --allow-refs DIR to allow a folder"], p.stderr
    secret = (other / "far.png").read_bytes()
    assert all(secret not in f.read_bytes() for f in (tmp_path / "o").iterdir())
    assert "far.png" not in (tmp_path / "o.d").read_text()


def test_a_missing_gltf_image_warns_and_the_load_goes_on(folders):
    path = _gltf(folders[0], images=["absent.png"])
    r = load(path)
    assert len(r.mesh.faces) == 80  # the icosphere, read
    assert _w105(r.info.warnings) == ["image 'absent.png' not read: no such file beside the input; "
                                      "the asset keeps the material's factors without it"]


def test_allow_refs_in_a_config_or_manifest_is_relative_to_that_file(folders, tmp_path, monkeypatch):
    """A relative folder in a TOML config or a batch manifest means the file's neighbour, as a
    manifest's inputs do, wherever the command runs from; a flag's stays the working directory's."""
    from cdrf_bake.pipeline.batch import load_manifest
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.pipeline.plan import resolve

    inp, other = folders
    (inp / "bake.toml").write_text('allow_refs = ["../other"]\n')
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    cfg = BakeConfig.from_toml(inp / "bake.toml")
    assert resolve(BakeConfig(**cfg)).load.allow_refs == (str(other.resolve()),)
    (inp / "batch.toml").write_text('[defaults]\nallow_refs = "../other"\n[[asset]]\ninput = "a.gltf"\n')
    (asset,) = load_manifest(inp / "batch.toml")
    assert resolve(BakeConfig(**asset.options)).load.allow_refs == (str(other.resolve()),)


def _usdz(path: Path, files: dict) -> Path:
    """A .usdz written by hand (stored, 64-byte aligned data), so its layer can name files outside it
    -- usd-core's packager would copy them in and rewrite the paths."""
    import zipfile

    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED) as z:
        for name, data in files.items():
            start = z.fp.tell() + 30 + len(name) + 4  # local header, name, the extra field's own header
            pad = -start % 64
            info = zipfile.ZipInfo(name)
            info.extra = b"\x00\x00" + pad.to_bytes(2, "little") + b"\0" * pad  # aligns the data to 64 bytes
            z.writestr(info, data)
    return path


_TRIANGLE = ('def Mesh "M"\n{\n    int[] faceVertexCounts = [3]\n    int[] faceVertexIndices = [0, 1, 2]\n'
             '    point3f[] points = [(0, 0, 0), (0.1, 0, 0), (0, 0.1, 0)]\n}\n')


def test_a_usdz_is_judged_for_what_it_names_outside_itself(folders, tmp_path):
    """Inside a .usdz a texture path that stays in the package is its own; an absolute one is a W105
    (not read, not in the depfile's dependencies), an absolute layer reference E106."""
    inp, other = folders
    texture = ('def Shader "T"\n{\n    uniform token info:id = "UsdUVTexture"\n'
               '    asset inputs:file = @FILE@\n}\n')
    inside = _usdz(inp / "in.usdz", {"root.usda": ("#usda 1.0\n" + _TRIANGLE + texture.replace("FILE", "tex.png")).encode(),
                                     "tex.png": b"\x89PNG not really"})
    assert [r for r in load(inside).info.warnings if code_of(r) == "W105"] == []
    outside = _usdz(inp / "out.usdz", {"root.usda": ("#usda 1.0\n" + _TRIANGLE + texture.replace("FILE", str(other / "secret.png"))).encode()})
    warned = [w for w in load(outside).info.warnings if code_of(w) == "W105"]
    assert len(warned) == 1 and "secret.png" in warned[0] and "an absolute path" in warned[0]
    assert input_dependencies(outside) == []
    assert [p.name for p in input_dependencies(outside, (str(other.resolve()),))] == ["secret.png"]
    (other / "part.usda").write_text("#usda 1.0\n(\n    defaultPrim = \"M\"\n)\n" + _TRIANGLE)
    layer = _usdz(inp / "layer.usdz", {"root.usda": f'#usda 1.0\ndef "W" (\n    references = @{other / "part.usda"}@\n)\n{{\n}}\n'.encode()})
    with pytest.raises(InputError) as e:
        load(layer)
    assert e.value.code == "E106" and "part.usda" in str(e.value)
    assert len(load(layer, LoadOptions(allow_refs=(str(other.resolve()),)).validate()).mesh.faces) == 1  # the reference composed
