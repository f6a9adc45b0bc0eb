"""``cdrf-bake view``: the web viewer of a baked asset, served on 127.0.0.1, and its headless screenshot.

The page (``cdrf_bake/web/view.html`` + ``view.js``) loads the asset's GLB with three.js's
GLTFLoader and shades it with ``cdrf_bake/web/cdrf.js`` (the module users import); three.js itself
is the pinned copy ``scripts/vendor_three.py`` put in ``cdrf_bake/web/vendor/three`` (served from
the package: the page works offline).  Routes: ``/`` the page, ``/web/...`` the package's web
folder, ``/three/...`` three.js, ``/asset/<file>`` the files of the asset's folder (that folder
only), ``/config.json`` what the page needs (below); in screenshot mode the page POSTs its canvas
as PNG to ``/screenshot`` (or an error text to ``/error``) and the server stops.

Camera and light: ``page_config`` frames the asset exactly as ``cdrf-bake preview`` does
(:func:`cdrf_bake.render.preview.make_camera` on the asset read back by
:func:`cdrf_bake.io.gltf_read.load_asset`) and hands the page eye, target, up, the projection
(orthographic half extents or perspective tangents, near, far) and the light direction, all in
three.js's world: the GLB's Y-up world, i.e. a Z-up asset's frame turned by the glTF root rotation
(x, y, z) -> (x, z, -y).  The screenshot renders the preview's look: white, no specular, a unit
directional light (intensity pi: three's Lambert BRDF is albedo / pi), no ambient (with ``--env``:
the environment's probe and background, the directional light only with ``--light-dir``), no
tonemap, sRGB output, back faces shaded with the flipped normal; "figure1" is Lambert | CDRF side by side.

Environment light (``--env`` and the option table's ``env_*`` flags, as ``preview --env``; issue 21):
the map's SH radiance coefficients (:func:`cdrf_bake.render.envlight.project`: placed as the preview
places it, the map's up on the asset's up axis, turned by ``--env-rotate``, times
``--env-intensity``), turned into three's world (for a Z-up asset the map's frame is three's world
exactly), go in the config as ``env.sh`` (9 x RGB, three.js's ``SphericalHarmonics3`` order and
signs) and the page lights the asset with a ``THREE.LightProbe`` of them, intensity 1, which cdrf.js
shades through the CDRF (``cdrf_ambient_sh``).  ``/env.bin`` serves the map for the background (the
preview's: the map itself along each camera ray, bilinear, times the intensity; an orthographic
camera's through a 30 degree perspective): RGBA float32, rows bottom-up, at most
ENV_BACKGROUND_WIDTH texels wide.
"""

from __future__ import annotations

import contextlib
import json
import math
import mimetypes
import os
import shutil
import signal
import subprocess
import tempfile
import threading
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import unquote, urlparse

import numpy as np

from cdrf_bake.core.errors import DependencyError, InputError, WriteError
from cdrf_bake.core.supervise import signal_group

WEB_DIR = Path(__file__).resolve().parent.parent / "web"
THREE_DIR = WEB_DIR / "vendor" / "three"
DEFAULT_PORT = 8765
SCREENSHOT_TIMEOUT_S = 120.0
CURVATURE_SOURCES = ("png", "exr")
ENV_BACKGROUND_WIDTH = 4096  # texels: a wider map's background is subsampled (its SH use every texel)
ENV_BANDS = (1, 2)           # three's LightProbe: 9 coefficients
_ZUP_TO_GLTF = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # the glTF root rotation of a Z-up asset
CHROMIUM_FLAGS = ("--headless=new", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                  "--no-sandbox", "--no-first-run", "--no-default-browser-check", "--disable-extensions",
                  "--hide-scrollbars", "--force-device-scale-factor=1", "--mute-audio",
                  "--disable-dev-shm-usage")  # containers often have a small /dev/shm: /tmp instead


@dataclass(frozen=True)
class ViewAsset:
    """A baked asset to view: its folder, the glTF file in it, the LUT to shade with (or None)."""

    folder: Path
    gltf: str
    lut: Path | None  # the asset's lut.exr, or another (view --lut: e.g. a batch's shared table)


def find_asset(path, lut=None) -> ViewAsset:
    """OUTDIR (with manifest.json naming a glb/gltf output) or a .glb/.gltf file; InputError E107 otherwise.
    lut: a generic LUT EXR to shade with instead of the asset's own (checked: cdrf_bake.io.lutfile.read_lut)."""
    found = _find_asset(Path(path))
    if lut is None:
        return found
    from cdrf_bake.io.lutfile import read_lut

    if read_lut(lut).v_axis != "sigma":
        raise InputError(f"--lut {lut}: a material table (v axis curvature); the viewer shades with a generic "
                         "(sigma) table")
    return ViewAsset(found.folder, found.gltf, Path(lut).resolve())


def _find_asset(p: Path) -> ViewAsset:
    if p.is_dir():
        manifest = p / "manifest.json"
        try:
            outputs = json.loads(manifest.read_text()).get("outputs", {})
        except (OSError, ValueError, AttributeError):
            raise InputError(f"{p} is not a bake output folder (no readable manifest.json): "
                             "give a cdrf-bake OUTDIR or its .glb", code="E107") from None
        name = next((outputs[r]["file"] for r in ("glb", "gltf") if isinstance(outputs.get(r), dict)), None)
        if name is None or not (p / name).is_file():
            raise InputError(f"{p} has no glTF asset (bake with --formats glb): nothing to view", code="E107")
        lut = outputs.get("lut", {}).get("file") if isinstance(outputs.get("lut"), dict) else None
        return ViewAsset(p.resolve(), name, (p / lut).resolve() if lut and (p / lut).is_file() else None)
    if p.suffix.lower() in (".glb", ".gltf"):
        if not p.is_file():
            raise InputError(f"cannot read {p}: no such file", code="E101")
        lut = p.parent / "lut.exr"
        return ViewAsset(p.parent.resolve(), p.name, lut.resolve() if lut.is_file() else None)
    raise InputError(f"{p} is neither a bake output folder nor a .glb/.gltf asset", code="E107")


def three_dir() -> Path:
    """The vendored three.js; DependencyError naming the fix when it is not there."""
    if not (THREE_DIR / "build" / "three.module.js").is_file():
        raise DependencyError("three.js is not in the package (cdrf_bake/web/vendor/three): run "
                              "`python scripts/vendor_three.py` (scripts/install.sh does)")
    return THREE_DIR


def page_config(asset: ViewAsset, opts, screenshot: bool, curvature: str = "png", env=None) -> dict:
    """The page's /config.json: asset URLs, the preview's camera and light in three's world, mode.
    curvature: "png" (the GLB's embedded 16-bit PNG) or "exr" (the curvature.exr sidecar).
    env: the cdrf_bake.io.envmap.Environment of ``opts.env`` (loaded by the caller), or None; with it
    the directional light shines only if opts.light_dir is given (``opts.light_on``, as ``preview --env``)."""
    from cdrf_bake.io.gltf_read import load_asset
    from cdrf_bake.render.preview import make_camera

    opts.validate()
    if curvature not in CURVATURE_SOURCES:
        raise InputError(f"--curvature must be {' or '.join(CURVATURE_SOURCES)} (got {curvature!r})")
    if env is not None and opts.env_bands not in ENV_BANDS:
        raise InputError(f"--env-bands {opts.env_bands}: three.js's LightProbe holds L2 (9 coefficients): "
                         f"the viewer takes {' or '.join(map(str, ENV_BANDS))}")
    exported, _, _ = load_asset(asset.folder / asset.gltf)
    if curvature == "exr" and not (asset.folder / exported.textures.get("curvature_exr", "curvature.exr")).is_file():
        raise InputError(f"--curvature exr: {asset.folder} has no curvature EXR beside {asset.gltf}")
    camera, light = make_camera(np.asarray(exported.positions, dtype=np.float64), opts, exported.up_axis)
    turn = _ZUP_TO_GLTF if exported.up_axis == "Z" else np.eye(3)

    def world(v) -> list[float]:
        return [float(x) for x in turn @ np.asarray(v, dtype=np.float64)]

    hx, hy = camera.half_extent
    return {
        "mode": "screenshot" if screenshot else "interactive",
        "asset": f"/asset/{asset.gltf}", "lut": "/lut.exr" if asset.lut else None, "curvature": curvature,
        "size": list(opts.size), "layout": opts.layout,
        "camera": {"eye": world(camera.eye), "target": world(camera.centre), "up": world(camera.up),
                   "ortho": camera.ortho, "half_extent": [hx, hy], "near": camera.near, "far": camera.far,
                   "fov_deg": math.degrees(2 * math.atan(hy)) if not camera.ortho else None},
        "light_dir": world(light), "up_axis": exported.up_axis,
        "to_asset_frame": [list(map(float, r)) for r in turn.T],
        "sigma0_m": [float(s) for s in exported.sigma0_m],
        "direct_light": bool(opts.light_on),
        "env": env_config(env, opts, turn @ _map_frame(exported.up_axis, opts.env_rotate)),
    }


def _map_frame(up_axis: str, rotate_deg: float) -> np.ndarray:
    from cdrf_bake.render.envlight import frame

    return frame(up_axis, rotate_deg)


def env_config(env, opts, world_from_map: np.ndarray) -> dict | None:
    """The page's ``env``: ``sh`` (9, 3) radiance coefficients in three's world and SphericalHarmonics3
    order (cdrf_bake.render.envlight.project, times --env-intensity; band 2 zero for --env-bands 1),
    ``map_from_world`` (3, 3) for the background's lookup, its intensity, size and whether it shows."""
    if env is None:
        return None
    from cdrf_bake.render.envlight import project

    coeffs = np.zeros((9, 3))
    coeffs[:(opts.env_bands + 1) ** 2] = project(env.image, world_from_map, opts.env_bands, opts.env_intensity)
    return {"name": str(env.name), "sh": coeffs.tolist(), "bands": opts.env_bands,
            "intensity": float(opts.env_intensity), "rotate_deg": float(opts.env_rotate),
            "map_from_world": world_from_map.T.tolist(), "show_background": bool(opts.env_background),
            "background": "/env.bin", "background_size": list(_background(env.image).shape[1::-1])}


def _background(image: np.ndarray) -> np.ndarray:
    """The map the page's background samples: the whole map up to ENV_BACKGROUND_WIDTH texels wide, else
    every k-th texel (k = ceil(W / ENV_BACKGROUND_WIDTH)); the lighting's SH always use the whole map."""
    k = max(1, -(-image.shape[1] // ENV_BACKGROUND_WIDTH))
    return image[::k, ::k] if k > 1 else image


def env_background(image: np.ndarray) -> bytes:
    """``/env.bin``: the background as RGBA float32, rows bottom-up (a DataTexture, flipY false)."""
    rgb = _background(np.asarray(image, dtype=np.float32))[::-1]
    rgba = np.concatenate([rgb, np.ones(rgb.shape[:2] + (1,), np.float32)], axis=-1)
    return np.ascontiguousarray(rgba, dtype="<f4").tobytes()


class _Server(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self, port: int, asset: ViewAsset, config: dict, env=None):
        self.asset, self.config, self.env = asset, config, env
        self.result: tuple[str, bytes] | None = None
        self.info: dict = {}  # what the page reports of itself (cdrf.js's info: curvature, LUT)
        self.done = threading.Event()
        super().__init__(("127.0.0.1", port), _Handler)


class _Handler(BaseHTTPRequestHandler):
    server: _Server

    def log_message(self, *args) -> None:  # quiet: the CLI prints what matters
        pass

    def do_GET(self) -> None:
        path = unquote(urlparse(self.path).path)
        if path in ("/", "/index.html"):
            return self._file(WEB_DIR / "view.html")
        if path == "/favicon.ico":
            return self._send(204, b"", "image/x-icon")
        if path == "/lut.exr" and self.server.asset.lut is not None:
            return self._file(self.server.asset.lut)
        if path == "/env.bin" and self.server.env is not None:
            return self._send(200, env_background(self.server.env.image), "application/octet-stream")
        if path == "/config.json":
            return self._send(200, json.dumps(self.server.config).encode(), "application/json")
        for prefix, root in (("/web/", WEB_DIR), ("/three/", THREE_DIR), ("/asset/", self.server.asset.folder)):
            if path.startswith(prefix):
                return self._file(_inside(root, path[len(prefix):]))
        self._send(404, b"not found", "text/plain")

    def do_POST(self) -> None:
        path = urlparse(self.path).path
        if path not in ("/screenshot", "/error", "/info") or self.server.config.get("mode") != "screenshot":
            return self._send(404, b"not found", "text/plain")
        body = self.rfile.read(int(self.headers.get("Content-Length") or 0))
        self._send(200, b"ok", "text/plain")
        if path == "/info":
            self.server.info = json.loads(body or b"{}")
            return
        if self.server.result is None:  # the first word counts: an error after the image changes nothing
            self.server.result = (path[1:], body)
        self.server.done.set()

    def _file(self, path: Path | None) -> None:
        if path is None or not path.is_file():
            return self._send(404, b"not found", "text/plain")
        kind = {".js": "text/javascript", ".mjs": "text/javascript", ".glb": "model/gltf-binary",
                ".gltf": "model/gltf+json", ".exr": "image/x-exr"}.get(path.suffix.lower())
        self._send(200, path.read_bytes(), kind or mimetypes.guess_type(path.name)[0] or "application/octet-stream")

    def _send(self, status: int, body: bytes, kind: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)


def _inside(root: Path, rel: str) -> Path | None:
    """root/rel when it stays inside root (no ../ or absolute escapes), else None."""
    target = (root / rel).resolve()
    return target if target == root.resolve() or root.resolve() in target.parents else None


def serve(asset: ViewAsset, config: dict, port: int, env=None) -> _Server:
    """A started server (a daemon thread) on 127.0.0.1:port (0: any free port); WriteError E302 if taken.
    env: the Environment whose map ``/env.bin`` serves (the config's env), or None."""
    three_dir()
    try:
        server = _Server(port, asset, config, env)
    except OSError as e:
        raise WriteError(f"cannot serve on 127.0.0.1:{port}: {e.strerror or e} (choose another --port)",
                         code="E302") from None
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


def find_chromium() -> str:
    """The Chromium binary ($CDRF_BAKE_CHROMIUM, else chromium / chromium-browser on PATH)."""
    for name in (os.environ.get("CDRF_BAKE_CHROMIUM"), "chromium", "chromium-browser", "google-chrome"):
        if name and (found := shutil.which(name)):
            return found
    raise DependencyError("no Chromium for --screenshot: install Debian's chromium (scripts/install.sh does) "
                          "or set CDRF_BAKE_CHROMIUM")


def screenshot(asset: ViewAsset, opts, port: int = 0, timeout: float = SCREENSHOT_TIMEOUT_S,
               curvature: str = "png", env=None) -> tuple[np.ndarray, dict]:
    """Render the page headless in Chromium: the (H, W, 3) uint8 sRGB image the page's canvas held, and
    what the page reported (cdrf.js's ``info``: how it read the curvature and which shader it used).
    env: light with this Environment's SH (no background: the preview's black)."""
    import io

    from PIL import Image

    browser = find_chromium()
    server = serve(asset, page_config(asset, opts, screenshot=True, curvature=curvature, env=env), port, env)
    url = f"http://127.0.0.1:{server.server_address[1]}/"
    w, h = opts.size
    # stderr to a file, not a pipe: the browser's own children hold it too, and a pipe's reader would wait
    # for the last of them; the whole process group is killed, then waited for (bounded)
    with tempfile.TemporaryDirectory(prefix="cdrf-view-") as profile, tempfile.TemporaryFile() as log:
        argv = [browser, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size={w},{h}", url]
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=log,
                                start_new_session=True)
        try:
            finished = _wait(server, proc, timeout)
        finally:
            signal_group(proc, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(10)
            server.shutdown()
            server.server_close()
        log.seek(0)
        err = log.read()
    if not finished:
        tail = err.decode(errors="replace").strip().splitlines()[-1:] or ["no output"]
        how = f"exited with status {proc.returncode}" if finished is None else f"did not render in {timeout:.0f} s"
        raise DependencyError(code="E201", message=f"the viewer page {how} in {browser} ({tail[0][:200]})")
    kind, body = server.result
    if kind == "error":
        raise DependencyError(code="E201", message=f"the viewer page failed in {Path(browser).name}: {body.decode(errors='replace')[:300]}")
    image = np.asarray(Image.open(io.BytesIO(body)).convert("RGB"))
    if image.shape[:2] != (h, w):
        raise DependencyError(code="E201", message=f"the page returned a {image.shape[1]}x{image.shape[0]} image, not {w}x{h}")
    return image, server.info


def _wait(server: _Server, proc: subprocess.Popen, timeout: float) -> bool | None:
    """True once the page has reported; None if the browser exited first; False after ``timeout``."""
    import time

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if server.done.wait(0.2):
            return True
        if proc.poll() is not None:
            return True if server.done.wait(1.0) else None
    return False


def snippet_module() -> str:
    """The text of cdrf_bake/web/cdrf_snippet.js: the GLSL snippet (ranges as uniforms), line and circle
    domains, from the same templates as ``cdrf-bake shader`` (a test keeps the file equal to this), the
    snippet's cdrf_transmission for a material model with that term (its values: uniforms in cdrf.js), and its
    cdrf_ambient_sh_profile / cdrf_ambient_env_profile / cdrf_profile_albedo for a model that is a sum of
    Gaussians (its CDRF_PROFILE_* / CDRF_ALBEDO_* constants: cdrf.js's define CDRF_AMBIENT_PROFILE, the text
    ambient_profile.js builds from extras.cdrf.profile as cdrf_bake.model.ambient_profile.const_block does), and
    Burley's six-Gaussian form (cdrf_bake.model.burley.GAUSSIANS_PER_D) that ambient_profile.js takes for kind
    burley."""
    from cdrf_bake.core.files import shader_dir
    from cdrf_bake.model.burley import GAUSSIANS_PER_D
    from cdrf_bake.model.lut import LutOptions, bake_generic
    from cdrf_bake.model.shaders import PROFILE_AMBIENT, ShaderOptions, generate, render_template

    opts = ShaderOptions("glsl", uniforms=True)
    circle = bake_generic(LutOptions(width=2, height=2, domain="circle").validate(), measure=False)
    line = generate(opts)
    note = "// (tau, ell_m, power: cdrf.js's uniforms, from extras.cdrf.profile.transmission)"
    transmission = render_template((shader_dir() / "cdrf_transmission.in").read_text(), "glsl", {"const_block": note})
    consts = ("// the model's constants: cdrf.js's define CDRF_AMBIENT_PROFILE (ambient_profile.js's constBlock of "
              "extras.cdrf.profile)\nCDRF_AMBIENT_PROFILE")
    ambient = render_template((shader_dir() / f"{PROFILE_AMBIENT[0]}.in").read_text(), "glsl", {"const_block": consts})
    return ("// Generated by cdrf_bake.render.view.snippet_module (python scripts/web_snippet.py); do not edit.\n"
            "// The GLSL ES 300 CDRF snippet with the table ranges as uniforms (cdrf-bake shader --uniforms).\n"
            f"export const CDRF_GLSL = {json.dumps(line)};\n"
            f"export const CDRF_GLSL_CIRCLE = {json.dumps(generate(opts, (circle,)))};\n"
            f"export const CDRF_GLSL_TRANSMISSION = {json.dumps(transmission)};\n"
            f"export const CDRF_GLSL_AMBIENT_PROFILE = {json.dumps(ambient)};\n"
            "// Burley's marginal as six Gaussians (sigma / d, weight): cdrf_bake.model.burley.GAUSSIANS_PER_D\n"
            f"export const CDRF_BURLEY_GAUSSIANS_PER_D = {json.dumps([list(g) for g in GAUSSIANS_PER_D])};\n")
