"""Material models a bake can use, by name or from a fit: ``load(spec)`` for ``bake --profile SPEC``.

A *material model* is any object with ``name``, ``reflectance(theta, kappa, domain) -> (..., 3)``
float64, ``is_single`` (one Gaussian per channel, no albedo factor: the generic sigma table
serves it), ``sigma0_m`` (3,) metres (the curvature scale each channel is measured at),
``to_dict()`` (JSON with a ``"kind"``) and ``source``.  cdrf_bake.model.cdrf.Profile (kind
``"gaussians"``) is one; cdrf_bake.model.burley.BurleyProfile (kind ``"burley"``) another.

SPEC is one of

* a built-in name (:data:`BUILTINS`): ``deon-skin`` = d'Eon and Luebke's six-Gaussian skin
  (cdrf_bake.model.cdrf.DEON_SKIN);
* a path to a FIT.json written by ``cdrf-bake fit -o``: its ``"profiles"[doc["best"]]``;
* ``PATH#MODEL``: the model called MODEL in that file's ``"profiles"``;
* a material preset's name (``skin1``; cdrf-bake materials): the best model its fit found, or
  ``NAME#MODEL`` another of its fitted models (scripts/fit_presets.py stores them in presets.json).

Every problem (a missing, unreadable or malformed file, an unknown name or model) is one
InputError naming it and, where it helps, the names known.
"""

from __future__ import annotations

import json
from pathlib import Path

from cdrf_bake.core.errors import InputError
from cdrf_bake.model.cdrf import DEON_SKIN, Profile

#: the built-in models by name
BUILTINS = {DEON_SKIN.name: DEON_SKIN}
#: the "kind" of each model dict, and the module:class that reads it (imported when first used)
KINDS = {"gaussians": "cdrf_bake.model.cdrf:Profile", "burley": "cdrf_bake.model.burley:BurleyProfile"}


def builtin_names() -> tuple[str, ...]:
    return tuple(BUILTINS)


def from_dict(d, where: str = "profile"):
    """The material model a ``to_dict()`` describes, by its ``"kind"`` (absent: "gaussians").

    InputError naming ``where`` for a dict of an unknown kind, of a kind whose module is not
    installed, or that its class refuses."""
    if not isinstance(d, dict):
        raise InputError(f"{where}: a material model is a JSON object with a \"kind\" (got {type(d).__name__})")
    kind = d.get("kind", "gaussians")
    if kind == "gaussians":
        return Profile.from_dict(d, where)
    if kind not in KINDS:
        raise InputError(f"{where}: unknown material model kind {kind!r} (known: {', '.join(KINDS)})")
    module, name = KINDS[kind].split(":")
    try:
        import importlib

        cls = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError):
        raise InputError(f"{where}: material model kind {kind!r} needs {module}, which this cdrf-bake "
                         "does not have") from None
    try:
        return cls.from_dict(d)
    except InputError as e:
        raise InputError(f"{where}: {e}") from None
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise InputError(f"{where}: not a {kind} model ({e})") from None


def split_spec(spec: str) -> tuple[str, str | None]:
    """(path or name, model name or None) of ``PATH#MODEL`` / ``PATH`` / ``NAME``."""
    text = str(spec).strip()
    if "#" in text:
        path, model = text.rsplit("#", 1)
        return path.strip(), model.strip()
    return text, None


def is_builtin(spec: str) -> bool:
    """A name, not a file: a built-in model or a material preset's fitted model (``skin1``, ``skin1#MODEL``)."""
    return str(spec).strip() in BUILTINS or _preset(spec) is not None


def _preset(spec: str):
    """The material preset a spec names (``NAME`` or ``NAME#MODEL``, no such file beside), or None."""
    import os

    from cdrf_bake.model import materials

    name, _ = split_spec(spec)
    return materials.MATERIALS.get(name) if name in materials.MATERIALS and not os.path.exists(name) else None


def spec_path(spec: str) -> Path | None:
    """The FIT.json a spec reads (absolute), or None for a built-in name."""
    import os

    if is_builtin(spec):
        return None
    path, _ = split_spec(spec)
    return Path(os.path.abspath(os.path.expanduser(path)))


def load(spec: str):
    """The material model of ``spec`` (module docstring); InputError for anything wrong with it."""
    text = str(spec).strip()
    if not text:
        raise InputError(f"--profile: give a built-in name ({', '.join(BUILTINS)}), a material preset, FIT.json "
                         "or FIT.json#MODEL")
    if text in BUILTINS:
        return BUILTINS[text]
    path, model = split_spec(text)
    preset = _preset(text)
    if preset is not None:
        return preset.profile(model)
    p = spec_path(text)
    if not p.is_file():
        what = "a folder" if p.is_dir() else "no such file"
        raise InputError(f"--profile {path}: {what}; give a built-in name ({', '.join(BUILTINS)}), "
                         "a FIT.json written by cdrf-bake fit -o, or FIT.json#MODEL")
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except OSError as e:
        raise InputError(f"--profile {p}: cannot read it ({e.strerror or e})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"--profile {p}: not JSON ({e})") from None
    profiles = doc.get("profiles") if isinstance(doc, dict) else None
    if not isinstance(profiles, dict) or not profiles:
        raise InputError(f"--profile {p}: no \"profiles\" in it (a FIT.json of cdrf-bake fit -o holds the "
                         "fitted models there)")
    known = ", ".join(sorted(profiles))
    if model is None:
        model = doc.get("best")
        if not isinstance(model, str) or model not in profiles:
            raise InputError(f"--profile {p}: its \"best\" ({model!r}) names none of its profiles; "
                             f"choose one with {path}#MODEL (known: {known})")
    elif model not in profiles:
        raise InputError(f"--profile {p}: no model {model!r} in it (known: {known})")
    return from_dict(profiles[model], f"--profile {p}#{model}")


def figures(spec: str) -> dict | None:
    """The model's own error against the simulated spheres it was fitted to, where ``spec`` carries it: a
    preset's fit (scripts/fit_presets.py) or a FIT.json's; None for a built-in profile (published, not fitted
    here) or anything unreadable (:func:`load` has reported that already).  {"model", "rms" (3,), "rms_lit"
    (3,), "radii_m", "photons"}: per channel, units of the flat reflectance (cdrf_bake.physics.fit)."""
    text = str(spec).strip()
    if text in BUILTINS:
        return None
    _, model = split_spec(text)
    preset = _preset(text)
    if preset is not None:
        f = preset.fitted or {}
        kind = model or f.get("best")
        rms, lit = (f.get("models_rms") or {}).get(kind), (f.get("models_rms_lit") or {}).get(kind)
        radii, photons = f.get("radii_m"), f.get("photons")
    else:
        try:
            doc = json.loads(spec_path(text).read_text(encoding="utf-8"))
            kind = model or doc.get("best")
            per = doc["models"][kind]
            rms, lit = [c["rms"] for c in per], [c["rms_lit"] for c in per]
            radii, photons = doc.get("radii_m"), (doc.get("reference_info") or {}).get("photons")
        except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError, AttributeError):
            return None
    if rms is None or lit is None:
        return None
    return {"model": kind, "rms": [float(x) for x in rms], "rms_lit": [float(x) for x in lit],
            "radii_m": [float(r) for r in radii or ()], "photons": None if photons is None else int(photons)}
