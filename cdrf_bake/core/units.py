"""Lengths and curvatures given on the command line; everything inside is metres and 1/m."""

from __future__ import annotations

import math
import re
from decimal import Decimal

from cdrf_bake.core.errors import InputError

LENGTH_UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6, "in": 0.0254}
LOAD_UNITS = ("m", "cm", "mm", "in")  # what --units accepts: the unit of OBJ/PLY/STL/OFF numbers
DEFAULT_LOAD_UNITS = "m"
_NUMBER_UNIT = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([a-zA-Z]*)\s*$")

PRECISIONS = ("half", "float")  # storage of EXR channels and LUTs: float16 or float32


def parse_length(text: str, what: str = "length") -> float:
    """'2.2mm' -> 0.0022 (metres).  A unit is required: m, cm, mm, um or in."""
    m = _NUMBER_UNIT.match(text)
    if not m:
        raise InputError(f"{what}: cannot read {text!r} as a length such as 2.2mm")
    value, unit = float(m.group(1)), m.group(2).lower()
    if not unit:
        raise InputError(f"{what}: {text!r} needs a unit ({', '.join(LENGTH_UNITS)}), e.g. {text}mm")
    if unit not in LENGTH_UNITS:
        raise InputError(f"{what}: unknown unit {unit!r} in {text!r} (use {', '.join(LENGTH_UNITS)})")
    # exact decimal product, rounded once: "0.2165cm" and "2.165mm" are the same float (and key)
    metres = float(Decimal(m.group(1)) * Decimal(repr(LENGTH_UNITS[unit]))) if math.isfinite(value) else value
    if not math.isfinite(metres):
        raise InputError(f"{what}: {text!r} is not finite")
    return metres


def parse_lengths(text: str, what: str, count: int = 3) -> tuple[float, ...]:
    """'2.2mm,1.8mm,1.5mm' -> 3 lengths in metres; one value is repeated ``count`` times."""
    parts = [p for p in text.split(",")]
    if len(parts) not in (1, count):
        raise InputError(f"{what}: give 1 or {count} comma-separated lengths (got {len(parts)})")
    values = tuple(parse_length(p, what) for p in parts)
    if any(v < 0 for v in values):
        raise InputError(f"{what}: lengths must be >= 0 (got {text!r})")
    return values * count if len(values) == 1 else values


def parse_size(text: str, what: str = "--size") -> tuple[int, int]:
    """'256x128' -> (256, 128); '256' -> (256, 256)."""
    m = re.fullmatch(r"\s*(\d+)\s*(?:[xX]\s*(\d+))?\s*", text)
    if not m:
        raise InputError(f"{what}: expected WxH such as 256x256 (got {text!r})")
    w = int(m.group(1))
    return w, int(m.group(2) or w)


def parse_scales(text: str, what: str = "--scales") -> tuple[float, ...]:
    """'0,1mm,4mm' -> (0.0, 0.001, 0.004) metres; 0 (no unit) is the finest scale."""
    out = []
    for part in text.split(","):
        part = part.strip()
        out.append(0.0 if part in ("0", "0.0", "finest") else parse_length(part, what))
    if any(s < 0 for s in out):
        raise InputError(f"{what} must be >= 0")
    return tuple(out)


def parse_vector(text: str, what: str, n: int = 3) -> tuple[float, ...]:
    """'1,0,0' -> (1.0, 0.0, 0.0): n finite comma-separated numbers (a direction flag)."""
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise InputError(f"{what}: expected {n} comma-separated numbers such as 1,0,0 (got {text!r})") from None
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise InputError(f"{what}: expected {n} finite comma-separated numbers (got {text!r})")
    return values


def parse_coefficients(text: str, what: str) -> tuple[float, float, float]:
    """'2.19,2.62,3.0' or '2.19/mm,...' -> 3 coefficients in 1/m (no unit: 1/mm, as in the
    published tables); one value is repeated.  Units: /m, /cm, /mm."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) not in (1, 3):
        raise InputError(f"{what}: give 1 or 3 comma-separated coefficients (got {len(parts)})")
    out = []
    for p in parts:
        m = re.fullmatch(r"([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(?:/\s*(m|cm|mm))?", p)
        if not m:
            raise InputError(f"{what}: cannot read {p!r} as a coefficient such as 2.19 or 2.19/mm (1/mm)")
        v = float(m.group(1)) / LENGTH_UNITS[m.group(2) or "mm"]
        if not (math.isfinite(v) and v >= 0):
            raise InputError(f"{what}: coefficients must be finite and >= 0 (got {p!r})")
        out.append(v)
    return tuple(out * 3 if len(out) == 1 else out)
