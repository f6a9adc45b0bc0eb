"""One exception hierarchy and the stable message codes; the CLI maps each class to an exit code.

Every error a user can cause is one line ``cdrf-bake: error[Ennn]: message`` and every warning
``cdrf-bake: warning[Wnnn]: message``.  The codes below are stable: scripts and build logs may
match on them, docs/codes.md lists them (a test keeps the two equal) and tests/test_codes.py
triggers each one.  The class sets the exit code and the default code; a raise site passes a
finer ``code=`` from the same family.
"""

from __future__ import annotations

# code -> what it means (docs/codes.md is this table)
ERRORS = {
    "E001": "usage: unknown flag, missing argument, bad choice (exit 64)",
    "E100": "bad option value or argument (exit 2)",
    "E101": "the input file cannot be read: missing, a folder, no permission (exit 2)",
    "E102": "the input is not a readable mesh: unsupported format, corrupt or truncated file (exit 2)",
    "E103": "the input has NaN or infinite coordinates (exit 2)",
    "E104": "the input has no surface to bake: no faces, or nothing left after repair (exit 2)",
    "E105": "a config or batch manifest file is invalid: TOML syntax, unknown key, wrong type (exit 2)",
    "E106": "the input refers to a file its geometry needs that is not read: absolute, outside its folder, "
            "or a URI (allow a folder with --allow-refs) (exit 2)",
    "E107": "not a bake: the folder has no manifest.json naming a glTF asset, or the file is not one (exit 2)",
    "E108": "--scheduler cannot be used: the Python package distributed is not installed (pip install cdrf-bake[cluster]), the address is not tcp://HOST:PORT or local:N, no scheduler answered in time, or the scheduler went away mid-run (the assets published by then are kept and named; exit 2)",
    "E109": "an environment map (--env) cannot be read: missing, empty, truncated, not .hdr/.exr, no R,G,B or Y channels (exit 2)",
    "E110": "an environment map is not a 2:1 latitude-longitude image (exit 2)",
    "E111": "an environment map holds NaN or infinite radiance (exit 2)",
    "E112": "an environment map holds negative radiance beyond a lossy codec's noise (exit 2)",
    "E200": "a tool or library the requested work needs is missing or broken (exit 3)",
    "E201": "the browser did not render the viewer page: a page error, no WebGL2, or a timeout (exit 3)",
    "E300": "an output cannot be written: permissions, disk full, bad path (exit 4)",
    "E301": "another cdrf-bake kept OUTDIR locked past --lock-timeout (exit 4)",
    "E302": "the viewer cannot listen on its port: in use or not allowed (exit 4)",
    "E400": "a generated shader failed to compile or link (exit 5)",
    "E500": "a native library crashed in an isolated worker; the message names the stage (exit 6)",
    "E501": "the bake process itself died by a signal; the message names the stage (exit 6)",
    "E502": "cdrf-bake batch killed a bake whose process tree held more resident memory than --memory-per-bake; its asset is crashed and not run again (the batch exits 1)",
    "E900": "internal error: a bug in cdrf-bake (exit 70)",
}

WARNINGS = {
    "W100": "a warning without a finer code",
    "W101": "units: the declared unit looks wrong for the mesh's size, or the file's own units win",
    "W102": "input content skipped: lines, points, instancers, faces with fewer than 3 vertices",
    "W103": "input UVs dropped or not used",
    "W104": "a message of the mesh reader (trimesh, usd-core), passed on",
    "W105": "an input's texture or material file not read: absolute, outside its folder, a URI (--allow-refs), or missing",
    "W106": "input material: a USD mesh binding several (it keeps its largest), or a texture without UVs to sample it",
    "W107": "input normals not used: zero, NaN or infinite, or OBJ smoothing groups not matching its faces",
    "W110": "curvature: a scale fell back to a smaller neighbourhood on some vertices",
    "W120": "simplify: budget not reached, UVs dropped, or seam vertices locked",
    "W130": "unwrap: input UVs not kept, zero-area or overlapping charts, padding lowered, xatlas retried",
    "W140": "bake: texels outside the UV square, rays missing the source, overlapping texels",
    "W150": "export: the curvature range needs 32-bit float storage",
    "W160": "material: one Gaussian fits the preset poorly (--profile NAME bakes its fitted model)",
    "W165": "a material model's transmission term reads the thickness map, which --outputs leaves out",
    "W170": "--error-budget not met: the best rung is baked",
    "W175": "the asset's normals shade far from the source's (geometric p99 over 0.4): hard edges smoothed (--crease-angle), the input's normals unused (--normals fitted), or too coarse a simplification (--target-faces)",
    "W180": "fit: spheres too small for the diffusion regime, curved-surface brightening, large RMS",
    "W190": "sigma too small to see at this size: the result equals Lambert (check --units, --scale, --sigma0)",
    "W200": "batch: the -j given is predicted to need more memory than is available",
}


class Warn(str):
    """A warning's text, carrying its stable code (``.code``); compares and prints as the text."""

    code = "W100"

    def __new__(cls, code: str, text: str) -> "Warn":
        if code not in WARNINGS:
            raise ValueError(f"unknown warning code {code}")
        w = super().__new__(cls, text)
        w.code = code
        return w

    def __reduce__(self):
        return (Warn, (self.code, str(self)))


def warning(code: str, text: str) -> Warn:
    """``text`` as a warning with the stable ``code`` (one of WARNINGS)."""
    return Warn(code, text)


def code_of(message) -> str:
    """The code of a warning (W100 when it has none)."""
    return getattr(message, "code", "W100")


class CdrfError(Exception):
    """Base of every error cdrf-bake reports to a user as one line."""

    exit_code = 1
    code = "E900"

    def __init__(self, message: str = "", code: str | None = None):
        super().__init__(message)
        if code is not None:
            if code not in ERRORS:
                raise ValueError(f"unknown error code {code}")
            self.code = code

    def __reduce__(self):
        return (type(self), (str(self), self.code))


class InputError(CdrfError, ValueError):
    """Bad input: unreadable or invalid file, bad option value, out-of-range argument."""

    exit_code = 2
    code = "E100"


class DependencyError(CdrfError):
    """A tool or library the requested work needs is missing or broken."""

    exit_code = 3
    code = "E200"


class WriteError(CdrfError):
    """An output could not be written (permissions, disk full, bad path)."""

    exit_code = 4
    code = "E300"


class ShaderError(CdrfError):
    """A generated shader failed to compile or link; the message carries the compiler's log."""

    exit_code = 5
    code = "E400"


class NativeCrash(CdrfError):
    """A native library (pymeshlab, libigl, xatlas) crashed or aborted in an isolated worker.

    The message names the stage and the signal; the parent process and its outputs are intact.
    """

    exit_code = 6
    code = "E500"
