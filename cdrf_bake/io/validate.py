"""Checks on both sides of the exporters: the ExportAsset going in, the files coming out.

* ``check_asset`` validates an ExportAsset at the writers' public boundary (InputError).
* ``validate_gltf`` runs the Khronos glTF-Validator (npm ``gltf-validator``, run by node
  through ``scripts/validate_gltf.mjs``; ``scripts/install.sh`` installs it into ``.tools/``).
* ``check_usd`` runs every registered UsdValidation validator exactly as ``usdchecker``
  (OpenUSD >= 25, C++) does without options: all validators except the root-package-only
  one, errors of type Error fail.  usd-core ships neither ``usdchecker`` nor, since 26.x,
  the old Python ``UsdUtils.ComplianceChecker``, so this is the checker here.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np

from cdrf_bake.core.errors import DependencyError, InputError
from cdrf_bake.io.asset import ExportAsset

REPO = Path(__file__).resolve().parents[2]
GLTF_SCRIPT = REPO / "scripts" / "validate_gltf.mjs"
_MISSING = 3  # exit code of validate_gltf.mjs when the npm package is not installed


def check_asset(asset: ExportAsset) -> None:
    """Raise InputError unless the asset's arrays are consistent, finite and in range."""
    k = len(asset.positions)
    shapes = {"positions": (asset.positions, (k, 3)), "normals": (asset.normals, (k, 3)),
              "uv": (asset.uv, (k, 2)), "curvature": (asset.curvature, (k, len(asset.scales_m)))}
    if k == 0 or len(asset.faces) == 0:
        raise InputError(f"asset {asset.name!r}: no vertices or no faces to export")
    for name, (a, shape) in shapes.items():
        a = np.asarray(a)
        if a.shape != shape:
            raise InputError(f"asset {asset.name!r}: {name} has shape {a.shape}, expected {shape}")
        if not np.isfinite(a).all():
            raise InputError(f"asset {asset.name!r}: {name} has NaN or infinite values")
    if not asset.scales_m:
        raise InputError(f"asset {asset.name!r}: no curvature scales")
    faces = np.asarray(asset.faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= k:
        raise InputError(f"asset {asset.name!r}: faces must be (m, 3) indices below {k}")
    length = np.linalg.norm(asset.normals, axis=1)
    if np.abs(length - 1).max() > 1e-3:
        raise InputError(f"asset {asset.name!r}: normals must be unit length (found {length.min():.3g}..{length.max():.3g})")
    if asset.up_axis not in ("Y", "Z"):
        raise InputError(f"asset {asset.name!r}: up_axis must be Y or Z (got {asset.up_axis!r})")
    if not all(0 <= c < len(asset.scales_m) for c in asset.channel_scale):
        raise InputError(f"asset {asset.name!r}: channel_scale {asset.channel_scale} out of range of {len(asset.scales_m)} scales")
    if asset.uv_material is not None:
        a = np.asarray(asset.uv_material)
        if a.shape != (k, 2) or not np.isfinite(a).all():
            raise InputError(f"asset {asset.name!r}: uv_material must be ({k}, 2) finite values (got shape {a.shape})")
    if (asset.tangents is None) != (asset.normal_map is None):
        raise InputError(f"asset {asset.name!r}: a normal map goes with the tangents it was baked in (one is missing)")
    if asset.tangents is not None:
        t = np.asarray(asset.tangents)
        if t.shape != (k, 4) or not np.isfinite(t).all() or not np.isin(t[:, 3], (-1.0, 1.0)).all():
            raise InputError(f"asset {asset.name!r}: tangents must be ({k}, 4) finite values with w = +-1 "
                             f"(got shape {t.shape})")
        if np.abs(np.linalg.norm(t[:, :3], axis=1) - 1).max() > 1e-3:
            raise InputError(f"asset {asset.name!r}: tangents must be unit length")
    _check_unit(asset, "color", asset.color, 3)
    for m in dict.fromkeys((asset.source_material, *asset.part_materials)):
        if m is None:
            continue
        _check_unit(asset, "source_material.base_color", m.base_color, 4)
        _check_unit(asset, "source_material.metallic", (m.metallic,), 1)
        _check_unit(asset, "source_material.roughness", (m.roughness,), 1)
        if m.base_color_image is not None:
            image_mime(m.base_color_image, m.base_color_mime)
    if asset.scene is not None:
        parts = len(asset.scene.part_nodes())
        if asset.face_part is None or np.shape(asset.face_part) != (len(asset.faces),):
            raise InputError(f"asset {asset.name!r}: a scene graph needs face_part, one part per face")
        if len(asset.faces) and not (0 <= np.min(asset.face_part) and np.max(asset.face_part) < parts):
            raise InputError(f"asset {asset.name!r}: face_part out of range of the scene's {parts} parts")
        if asset.part_materials and len(asset.part_materials) != parts:
            raise InputError(f"asset {asset.name!r}: {len(asset.part_materials)} part materials for {parts} parts")


def _check_unit(asset: ExportAsset, name: str, values, n: int) -> None:
    """InputError unless ``values`` are n finite numbers in [0, 1] (glTF factors, linear colours)."""
    a = np.asarray(values, dtype=float)
    if a.shape != (n,) or not np.isfinite(a).all() or a.min() < 0 or a.max() > 1:
        raise InputError(f"asset {asset.name!r}: {name} must be {n} numbers in [0, 1] (got {values!r})")


# the image formats core glTF and UsdValidation's FileExtensionValidator both accept, by signature
_IMAGE_SIGNATURES = {"image/png": b"\x89PNG\r\n\x1a\n", "image/jpeg": b"\xff\xd8\xff"}
IMAGE_SUFFIX = {"image/png": ".png", "image/jpeg": ".jpg"}


def image_mime(data: bytes, declared: str = "") -> str:
    """The MIME type of an encoded base colour image ("image/png" or "image/jpeg"), from its bytes.

    InputError when the bytes are neither, or when ``declared`` (if given) names the other one.
    """
    found = next((mime for mime, sig in _IMAGE_SIGNATURES.items() if bytes(data[:len(sig)]) == sig), None)
    if found is None:
        raise InputError("the base colour image is neither PNG nor JPEG (glTF and USD take those two; "
                         "convert it, e.g. a WebP to PNG)")
    if declared and declared != found:
        raise InputError(f"the base colour image is {found} but is declared {declared}")
    return found


def plain_params(asset: ExportAsset) -> dict:
    """``asset.cdrf_params()`` with numpy scalars and arrays made plain JSON values; InputError on NaN/inf."""
    def plain(o):
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        raise InputError(f"asset {asset.name!r}: cdrf parameter of type {type(o).__name__} cannot be exported")

    try:
        return json.loads(json.dumps(asset.cdrf_params(), default=plain, allow_nan=False))
    except ValueError:
        raise InputError(f"asset {asset.name!r}: cdrf parameters hold NaN or infinity") from None


def validate_gltf(path: str | os.PathLike) -> dict:
    """Run the Khronos glTF-Validator on a .glb or .gltf (with its external buffers).

    Returns the report's ``issues``: numErrors, numWarnings, numInfos, numHints,
    messages (code, message, severity 0 error .. 3 hint, pointer), truncated; plus
    ``validatorVersion``.  DependencyError when node or the npm package is missing.
    """
    node = shutil.which("node")
    if node is None:
        raise DependencyError("glTF validation needs node (apt-get install nodejs), then run scripts/install.sh")
    if not GLTF_SCRIPT.is_file():
        raise DependencyError(f"glTF validation needs {GLTF_SCRIPT} (run from a checkout of cdrf-bake)")
    p = Path(path)
    if not p.is_file():
        raise InputError(f"cannot validate {p}: no such file")
    run = subprocess.run([node, str(GLTF_SCRIPT), str(p)], capture_output=True, text=True, timeout=300)
    if run.returncode == _MISSING:
        raise DependencyError(run.stderr.strip() or "gltf-validator is not installed: run scripts/install.sh")
    if run.returncode != 0:
        raise InputError(f"glTF-Validator could not read {p}: {run.stderr.strip()}")
    report = json.loads(run.stdout)
    return {**report["issues"], "validatorVersion": report.get("validatorVersion")}


def usd_issues(path: str | os.PathLike) -> dict[str, list[str]]:
    """Every UsdValidation finding on the stage at ``path``, as ``{"errors", "warnings", "infos"}``."""
    from pxr import Tf, Usd, UsdValidation

    p = Path(path)
    if not p.is_file():
        raise InputError(f"cannot check {p}: no such file")
    registry = UsdValidation.ValidationRegistry()
    # usdchecker's default: everything but the root-package-only validator (it runs
    # UsdzPackageValidator, which covers the root package and every nested one)
    names = sorted(m.name for m in registry.GetAllValidatorMetadata() if m.name != "usdUtilsValidators:RootPackageValidator")
    validators = registry.GetOrLoadValidatorsByName(names)
    try:
        stage = Usd.Stage.Open(str(p))
    except Tf.ErrorException as e:
        raise InputError(f"cannot open {p} as a USD stage: {str(e).strip().splitlines()[-1]}") from None
    found = {"errors": [], "warnings": [], "infos": []}
    kinds = {UsdValidation.ValidationErrorType.Error: "errors", UsdValidation.ValidationErrorType.Warn: "warnings"}
    for error in UsdValidation.ValidationContext(validators).Validate(stage):
        found[kinds.get(error.GetType(), "infos")].append(error.GetErrorAsString())
    return found


def check_usd(path: str | os.PathLike) -> list[str]:
    """The errors (as usdchecker prints them) of the USD compliance validators on ``path``; [] = compliant."""
    return usd_issues(path)["errors"]
