"""``cdrf-bake batch MANIFEST.toml -j N``: bake many assets, each with its own options, in parallel.

Every asset runs as its own ``cdrf-bake bake`` child process (``bake_argv``), at most N at a
time, so nothing one asset does -- a bad input, a write error, a native crash (SIGSEGV) in the
child itself -- reaches another or the batch: its result says what happened and the batch
carries on (``--fail-fast`` stops starting new assets after the first failure instead).  A child
bakes exactly what ``cdrf-bake bake INPUT -o OUTPUT --config ASSET.toml`` bakes, with the same
environment, so its outputs are byte-identical to baking the asset alone with those options.

Manifest (TOML; paths are relative to the manifest's folder)::

    [defaults]            # optional: bake options for every asset
    quality = "draft"     # keys = the bake flag names with underscores (cdrf_bake.pipeline.options.OPTIONS)
    formats = "glb"
    [[asset]]
    input = "meshes/spot.obj"
    name = "spot"         # optional, default: the input's stem; unique; names the log and default folder
    output = "out/spot"   # optional, default: ROOT/NAME; ROOT = ``batch -o DIR``, else "out" beside the manifest
    material = "skin1"    # any bake option, overriding [defaults]

    [batch]               # optional: the batch's own options
    shared_lut = "shared" # after the bakes: one LUT + snippets for every asset (cdrf_bake.pipeline.shared_lut)
    scheduler = "tcp://farm:8786"  # bake on a Dask cluster (cdrf_bake.pipeline.cluster); ``--scheduler`` wins
    threads_per_bake = 2           # threads of every pool of each bake; ``--threads-per-bake`` wins
    memory_per_bake = "4GiB"       # a bake above it is killed, crashed (cdrf_bake.pipeline.limits)

Each asset's options are [defaults] overlaid by its own keys.  Everything is checked before any
child starts: TOML syntax, unknown keys, value types (``BakeConfig.from_toml``), values
(``pipeline.resolve``), names, and output folders (two assets may not write one folder, nor one
inside another's); a problem is an InputError naming the manifest and the asset (exit 2, nothing
baked).  A missing or broken *input mesh* is not a manifest problem: that asset fails and the
others bake.

Result of an asset: ``ok``, ``up to date`` (the bake found its outputs current), ``failed`` (an
error exit: its last stderr line, ``cdrf-bake: error[Ennn]: ...``, is kept), ``crashed`` (the
child died by a signal, or exit 6: a native library crashed in its isolated worker) or
``skipped`` (``--fail-fast``).

Output: a table (asset, status, exit code, seconds, warnings, message), a line
``batch: 3 assets, 2 ok, 1 failed in 12.3 s`` and the -j it ran with and why
(cdrf_bake.pipeline.jobs.JobsChoice.line); with ``--json``, one ``{"event": "asset", ...}``
line per asset as it finishes (``Result.as_dict``), then ``{"event": "batch", "assets": [...],
"total", "ok", "up_to_date", "failed", "crashed", "skipped", "exit_code", "jobs", "jobs_choice",
"threads_per_bake", "memory_per_bake", "seconds"}``.
Exit code: 0 when every asset is ok or up to date, 1 otherwise; 2 for a bad manifest (nothing
ran); 130 when interrupted (each running child's process group gets SIGINT, so a bake removes
its staging folder, then SIGKILL after ``STOP_GRACE_S``).

With ``--scheduler`` (or [batch] scheduler) the assets bake on a Dask cluster instead, one task
each, by the same child (``run_child``): cdrf_bake.pipeline.cluster; its Results also carry the
worker, the task's wait and the retries after a worker died.

Conventions: ``-j`` defaults to the CPUs available, at most MAX_DEFAULT_JOBS, and no more than
the free memory holds at the largest input's predicted peak (cdrf_bake.pipeline.jobs; a -j given
that is predicted not to fit is obeyed with one W200 warning).  A child runs with
the batch's environment unchanged (its numeric libraries thread as a lone bake's would), except
that this cdrf_bake comes first on PYTHONPATH, CDRF_BAKE_PARENT_PID names the batch (the child
dies with it: cdrf_bake.core.supervise.watch_parent) and ``threads`` sets its pools' threads
(cdrf_bake.core.threads); it starts in a session of its own, so a Ctrl-C at the terminal reaches
only the batch, which stops the children itself.  ``memory``: a child whose process tree holds
more is killed, ``crashed`` with E502 (cdrf_bake.pipeline.limits).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable

from cdrf_bake.core.errors import InputError, WriteError
from cdrf_bake.core.supervise import PARENT_ENV, signal_group
from cdrf_bake.core.threads import cpus, thread_env
from cdrf_bake.pipeline.limits import MemoryWatch, over_message

ASSET_KEYS = ("name", "input", "output")  # the batch's own keys in [[asset]]; every other key is a bake option
MANIFEST_KEYS = ("defaults", "asset", "batch")
# the [batch] table: options of the batch itself
BATCH_KEYS = ("shared_lut", "scheduler", "threads_per_bake", "memory_per_bake")
STATUSES = ("ok", "up to date", "failed", "crashed", "skipped")
MAX_DEFAULT_JOBS = 4   # the default -j's cap (the free memory may lower it: cdrf_bake.pipeline.jobs)
POLL_S = 0.05          # seconds between polls of the running children
STOP_GRACE_S = 3.0     # seconds an interrupted child gets to clean up (staging folder) before SIGKILL
EXIT_NATIVE_CRASH = 6  # cdrf_bake.core.errors.NativeCrash


def default_jobs() -> int:
    """The CPUs this process may use, at most MAX_DEFAULT_JOBS (a bake is mostly one core): the default
    -j before the memory bound (cdrf_bake.pipeline.jobs.choose_jobs)."""
    return max(1, min(cpus(), MAX_DEFAULT_JOBS))


@dataclass(frozen=True)
class Asset:
    """One [[asset]] of a manifest, validated.

    options: the bake options (BakeConfig field name -> str | int | bool) as ``from_toml``
    returns them, [defaults] overlaid by the asset's own keys.
    config: the TOML file holding ``options`` that the child reads; set by ``run_batch``.
    """

    name: str
    input: Path
    output: Path
    options: dict = field(default_factory=dict)
    config: Path | None = None


@dataclass
class Result:
    """What became of one asset; ``as_dict`` is its ``{"event": "asset"}`` JSON line."""

    name: str
    status: str                 # one of STATUSES
    exit_code: int | None       # the child's; negative: killed by that signal; None: never ran
    seconds: float              # wall time of the child
    warnings: int = 0           # distinct warnings the bake reported
    error: str = ""             # the child's last stderr line without "cdrf-bake: ", or "killed by SIGSEGV"
    output: str = ""
    outputs: dict = field(default_factory=dict)
    up_to_date: bool | None = None  # from the bake's done event, when it reports it
    cached: list | None = None      # stages the bake took from its cache, when it reports them
    worker: str | None = None       # the Dask worker that baked it (batch --scheduler only)
    waited: float | None = None     # seconds from submission to the task's start on its worker (idem)
    retries: int | None = None      # times a worker died running it before this result (idem)
    memory_peak: int | None = None  # bytes: the largest sample of its process tree (--memory-per-bake only)

    @property
    def succeeded(self) -> bool:
        return self.status in ("ok", "up to date")

    @property
    def error_code(self) -> str:
        """'E101' from 'error[E101]: ...', or ''."""
        m = re.match(r"error\[(E\d+)\]", self.error)
        return m[1] if m else ""

    def as_dict(self) -> dict:
        """Every field and ``error_code``; up_to_date, cached and the cluster's fields only when known."""
        d = {**asdict(self), "error_code": self.error_code}
        optional = ("up_to_date", "cached", "worker", "waited", "retries", "memory_peak")
        return {k: v for k, v in d.items() if v is not None or k not in optional}


# --- the manifest ------------------------------------------------------------------

def load_manifest(path: str | os.PathLike, output_root: str | os.PathLike | None = None) -> list[Asset]:
    """The validated assets of a manifest, in its order; InputError naming the manifest and asset.

    output_root: folder of the assets without ``output`` (default: "out" beside the manifest).
    """
    path = Path(path)
    data = _read_toml(path)
    unknown = sorted(set(data) - set(MANIFEST_KEYS))
    if unknown:
        raise InputError(f"manifest {path}: unknown top-level key(s) {', '.join(unknown)} "
                         "(a manifest has an optional [defaults] table and [[asset]] tables)", code="E105")
    defaults, tables = data.get("defaults", {}), data.get("asset", [])
    if not isinstance(defaults, dict):
        raise InputError(f"manifest {path}: defaults must be a table: write [defaults] above its keys", code="E105")
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise InputError(f"manifest {path}: each asset must be an [[asset]] table (double brackets)", code="E105")
    if not tables:
        raise InputError(f"manifest {path}: no assets: add an [[asset]] table with input = \"MESH\" per asset", code="E105")
    folder = path.parent.absolute()  # every path of an asset is absolute, its options' too
    batch_options(path, data)
    root = Path(output_root) if output_root is not None else folder / "out"
    base = _bake_options(defaults, f"manifest {path}: [defaults]", folder=folder)
    assets = [_asset(path, i, t, base, folder, root) for i, t in enumerate(tables)]
    _check_unique(path, assets)
    return assets


def batch_options(path: str | os.PathLike, data: dict | None = None) -> dict:
    """The manifest's [batch] table checked: {"shared_lut": Path | None (relative to the manifest's
    folder), "scheduler": str | None (checked by cdrf_bake.pipeline.cluster.parse_scheduler),
    "threads_per_bake": int | None, "memory_per_bake": str | None (checked by
    cdrf_bake.pipeline.limits.parse_size)}; InputError (E105) naming the manifest."""
    path = Path(path)
    data = _read_toml(path) if data is None else data
    table = data.get("batch", {})
    if not isinstance(table, dict):
        raise InputError(f"manifest {path}: batch must be a table: write [batch] above its keys", code="E105")
    unknown = sorted(set(table) - set(BATCH_KEYS))
    if unknown:
        raise InputError(f"manifest {path}: [batch]: unknown key(s) {', '.join(unknown)} (known: "
                         f"{', '.join(BATCH_KEYS)}; bake options go in [defaults])", code="E105")
    shared = table.get("shared_lut")
    if shared is not None and not (isinstance(shared, str) and shared.strip()):
        raise InputError(f"manifest {path}: [batch] shared_lut must be a folder name (got {shared!r})", code="E105")
    scheduler = table.get("scheduler")
    if scheduler is not None and not (isinstance(scheduler, str) and scheduler.strip()):
        raise InputError(f"manifest {path}: [batch] scheduler must be \"tcp://HOST:PORT\" or \"local:N\" "
                         f"(got {scheduler!r})", code="E105")
    threads = table.get("threads_per_bake")
    if threads is not None and not (isinstance(threads, int) and not isinstance(threads, bool) and threads >= 1):
        raise InputError(f"manifest {path}: [batch] threads_per_bake must be an integer >= 1 (got {threads!r})",
                         code="E105")
    memory = table.get("memory_per_bake")
    if memory is not None and not (isinstance(memory, str) and memory.strip()):
        raise InputError(f"manifest {path}: [batch] memory_per_bake must be a size like \"4GiB\" (got {memory!r})",
                         code="E105")
    return {"shared_lut": (path.parent / os.path.expanduser(shared.strip())).absolute() if shared else None,
            "scheduler": scheduler.strip() if scheduler else None, "threads_per_bake": threads,
            "memory_per_bake": memory.strip() if memory else None}


def _read_toml(path: Path) -> dict:
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib
    try:
        return tomllib.loads(path.read_text())
    except OSError as e:
        raise InputError(f"cannot read manifest {path}: {e.strerror or e}", code="E105") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"manifest {path}: not valid TOML ({e})", code="E105") from None


def _asset(manifest: Path, i: int, table: dict, base: dict, folder: Path, root: Path) -> Asset:
    """[[asset]] number i (0-based) validated: paths resolved, options merged and resolved."""
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.pipeline.plan import resolve

    label = _label(manifest, i, table)
    for key in ASSET_KEYS:
        if key in table and not (isinstance(table[key], str) and table[key].strip()):
            raise InputError(f"{label}: {key} must be a non-empty string (got {table[key]!r})", code="E105")
    if "input" not in table:
        raise InputError(f"{label}: no input: add input = \"MESH\" (relative to the manifest's folder)", code="E105")
    source = folder / table["input"]
    name = table.get("name", Path(table["input"]).stem)
    if name in (".", "..") or any(c in "/\\" or c < " " for c in name):
        raise InputError(f"{label}: name {name!r} cannot name a file: use letters, digits, - and _", code="E105")
    own = {k: v for k, v in table.items() if k not in ASSET_KEYS}
    options = {**base, **_bake_options(own, label, ASSET_KEYS, folder)}
    try:
        resolve(BakeConfig().with_overrides(options))
    except InputError as e:
        raise InputError(f"{label}: {e} (its options are [defaults] overlaid by its own keys)", code=e.code) from None
    output = folder / table["output"] if "output" in table else root / name
    return Asset(name=name, input=source.absolute(), output=output.absolute(), options=options)


def _label(manifest: Path, i: int, table: dict) -> str:
    """'manifest M: asset 2 (spot)': how errors name [[asset]] number i (0-based)."""
    for key, fmt in (("name", "{}"), ("input", "input {}")):
        if isinstance(table.get(key), str) and table[key]:
            return f"manifest {manifest}: asset {i + 1} ({fmt.format(table[key])})"
    return f"manifest {manifest}: asset {i + 1}"


def _bake_options(table: dict, where: str, also: tuple[str, ...] = (), folder: Path | None = None) -> dict:
    """``table``'s bake options as ``cdrf_bake.pipeline.options.from_mapping`` reads them (its types,
    conversions and "did you mean" for unknown keys; folders relative to the manifest's, ``folder``).

    also: the other keys allowed where ``table`` came from (named in the unknown-key message).
    """
    from cdrf_bake.pipeline.options import from_mapping

    return from_mapping(table, where, also, folder)


def _check_unique(manifest: Path, assets: list[Asset]) -> None:
    """Names (log files, default folders) must differ, and output folders must neither coincide nor nest."""
    seen_name: dict[str, int] = {}
    seen_out: dict[str, int] = {}
    for i, a in enumerate(assets):
        if a.name in seen_name:
            raise InputError(f"manifest {manifest}: assets {seen_name[a.name] + 1} and {i + 1} are both named "
                             f"{a.name!r}: give one a name = \"...\" of its own", code="E105")
        seen_name[a.name] = i
        out = os.path.normcase(os.path.realpath(a.output))
        if out in seen_out:
            j = seen_out[out]
            raise InputError(f"manifest {manifest}: assets {j + 1} ({assets[j].name}) and {i + 1} ({a.name}) both "
                             f"write {a.output}: give one an output = \"...\" of its own", code="E105")
        seen_out[out] = i
    # a bake replaces its whole OUTDIR: no asset may write inside another's
    for out, i in seen_out.items():
        for parent in Path(out).parents:
            j = seen_out.get(str(parent))
            if j is not None:
                raise InputError(f"manifest {manifest}: asset {i + 1} ({assets[i].name}) writes {assets[i].output}, "
                                 f"inside the output of asset {j + 1} ({assets[j].name}), which its bake replaces "
                                 "as a whole: give them folders side by side", code="E105")


def to_toml(options: dict, where: str = "options") -> str:
    """``options`` (key -> str | int | float | bool | list of them) as a flat TOML document."""
    def key(k: str) -> str:
        return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else _toml_value(k, where)
    return "".join(f"{key(k)} = {_toml_value(v, f'{where}: {k}')}\n" for k, v in options.items())


def _toml_value(v, where: str) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)  # TOML reads Python's int and float reprs, inf and nan included
    if isinstance(v, str):  # a JSON string is a TOML basic string, except that TOML also escapes DEL
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x, where) for x in v) + "]"
    raise InputError(f"{where} must be a string, a number, true/false or a list (got {type(v).__name__} {v!r})", code="E105")


# --- running -----------------------------------------------------------------------

def bake_argv(asset: Asset) -> list[str]:
    """The command line of the child that bakes ``asset`` (tests replace this to make children misbehave)."""
    assert asset.config is not None, "run_batch writes the asset's config first"
    return [sys.executable, "-m", "cdrf_bake", "bake", str(asset.input), "-o", str(asset.output),
            "--config", str(asset.config), "--json"]


@dataclass
class _Child:
    asset: Asset
    proc: subprocess.Popen | None
    stdout: Path
    stderr: Path
    t0: float
    over: tuple[int, int] | None = None  # (limit, peak) bytes: killed for its memory (cdrf_bake.pipeline.limits)
    peak: int | None = None              # bytes: the largest sample of its tree (MemoryWatch), None: not sampled


def run_batch(assets: list[Asset], jobs: int, fail_fast: bool = False, log_dir: str | os.PathLike | None = None,
              on_result: Callable[[Result], None] | None = None, progress=None, threads: int | None = None,
              memory: int | None = None) -> list[Result]:
    """Bake every asset in a child process, at most ``jobs`` at a time; their results in manifest order.

    fail_fast: after the first failure start no more assets (they are ``skipped``); running ones finish.
    log_dir: write each finished asset's stderr there as NAME.log (created if needed).
    on_result: called with each Result as its asset finishes (or is skipped).
    progress: a cdrf_bake.core.progress.Progress over the assets, or None.
    threads: each bake's threads in every pool (cdrf_bake.core.threads), None: as a lone bake's.
    memory: bytes a bake's process tree may hold; above, it is killed (crashed, E502), None: no limit.
    On KeyboardInterrupt every running child's process group is stopped, then it is re-raised.
    """
    if jobs < 1:
        raise InputError(f"-j/--jobs must be >= 1 (got {jobs})")
    logs = _log_folder(log_dir)
    on_result = on_result or (lambda r: None)
    results: dict[str, Result] = {}
    with tempfile.TemporaryDirectory(prefix="cdrf-batch-") as tmp:
        queue = [with_config(a, Path(tmp)) for a in assets]
        running: list[_Child] = []
        try:
            _schedule(queue, running, jobs, fail_fast, Path(tmp), logs, results, on_result, progress,
                      thread_env(threads) if threads else None, MemoryWatch(memory) if memory else None)
        except BaseException:
            _stop(running)
            raise
    return [results[a.name] for a in assets]


def _schedule(queue, running, jobs, fail_fast, tmp: Path, logs, results, on_result, progress, env, watch) -> None:
    """Start children while slots are free (with ``env`` added), collect those that exit, until the queue
    is done; ``watch``: a MemoryWatch killing those above the memory limit, or None."""
    failed = False
    last_note = 0.0
    while queue or running:
        while queue and len(running) < jobs and not (fail_fast and failed):
            running.append(_start(queue.pop(0), tmp, env))
        if watch is not None:
            watch.check(running)
        if fail_fast and failed:
            for a in queue:
                _finish(Result(a.name, "skipped", None, 0.0, output=str(a.output)), results, on_result, progress)
            queue.clear()
        for child in [c for c in running if c.proc is None or c.proc.poll() is not None]:
            running.remove(child)
            r = _result(child)
            if logs is not None:
                _save_log(logs, child)
            failed = failed or not r.succeeded
            _finish(r, results, on_result, progress)
        if progress is not None and time.monotonic() - last_note > 0.5:
            progress.note("running " + ", ".join(c.asset.name for c in running))
            last_note = time.monotonic()
        if running:
            time.sleep(POLL_S)


def with_config(asset: Asset, tmp: Path) -> Asset:
    """``asset`` with its options written to ``tmp``/NAME.toml, the config its child reads."""
    config = tmp / f"{asset.name}.toml"
    config.write_text(to_toml(asset.options, f"asset {asset.name}"))
    return replace(asset, config=config)


def _start(asset: Asset, tmp: Path, extra_env: dict[str, str] | None = None) -> _Child:
    """Start the child of ``asset`` in a session of its own (Ctrl-C reaches only the batch, which stops it),
    told to die with this process (PARENT_ENV: should this one be killed, no bake of it runs on)."""
    out, err = tmp / f"{asset.name}.stdout", tmp / f"{asset.name}.stderr"
    env = {k: v for k, v in {**os.environ, **(extra_env or {}), PARENT_ENV: str(os.getpid())}.items()
           if v is not None}  # an extra variable of None: unset
    # the child imports this very cdrf_bake, wherever the parent found it
    here = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join([here, *filter(None, [env.get("PYTHONPATH")])])
    t0 = time.monotonic()
    with open(out, "wb") as fo, open(err, "wb") as fe:
        try:
            proc = subprocess.Popen(bake_argv(asset), stdin=subprocess.DEVNULL, stdout=fo, stderr=fe, env=env,
                                    start_new_session=True)
        except OSError as e:
            fe.write(f"cdrf-bake: error[E300]: cannot start the bake of {asset.name}: {e.strerror or e}\n".encode())
            proc = None
    return _Child(asset, proc, out, err, t0)


def run_child(asset: Asset, tmp: Path, env: dict[str, str] | None = None, memory: int | None = None,
              cancelled: Callable[[], bool] | None = None) -> tuple[Result, bytes]:
    """Bake ``asset`` (its config written) in one supervised child, waiting for it: (its Result, its
    stderr).  What a Dask worker runs for each task (cdrf_bake.pipeline.cluster); an interrupt or a
    cancelled task stops the child's process group as the batch does.  env: more environment variables
    for the child (cdrf_bake.core.threads.thread_env; None unsets one).  memory: bytes its process tree
    may hold; above, it is killed and the Result is crashed (E502); None: no limit.  cancelled: asked
    every POLL_S; True stops the child as an interrupt does (its Dask task was cancelled)."""
    child = _start(asset, tmp, env)
    watch = MemoryWatch(memory) if memory else None
    try:
        while child.proc is not None and (watch or cancelled) is not None and child.proc.poll() is None:
            if watch is not None:
                watch.check([child])
            if cancelled is not None and cancelled():
                _stop([child])
                break
            time.sleep(POLL_S)
        if child.proc is not None:
            child.proc.wait()
    except BaseException:
        _stop([child])
        raise
    try:
        log = child.stderr.read_bytes()
    except OSError:
        log = b""
    return _result(child), log


def _stop(running: list[_Child]) -> None:
    """Interrupt each running child's process group (its isolated workers too); SIGKILL the stubborn."""
    live = [c.proc for c in running if c.proc is not None and c.proc.poll() is None]
    for p in live:
        signal_group(p, signal.SIGINT)
    deadline = time.monotonic() + STOP_GRACE_S
    for p in live:
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            signal_group(p, signal.SIGKILL)
            p.wait()


def _finish(r: Result, results: dict, on_result, progress) -> None:
    results[r.name] = r
    on_result(r)
    if progress is not None:
        progress.step(f"{r.name} {r.status}")


def _result(child: _Child) -> Result:
    """The Result of a child that has exited, from its exit code, JSON events and stderr."""
    seconds = round(time.monotonic() - child.t0, 3)
    code = child.proc.returncode if child.proc is not None else None
    done, warned = _events(child.stdout)
    error = _last_line(child.stderr)
    if child.over is not None:
        status, error = "crashed", over_message(*child.over)
    elif code is not None and code < 0:
        status, error = "crashed", f"killed by {_signal_name(-code)}"
    elif code == 0:
        status = "up to date" if done.get("up_to_date") else "ok"
        error = ""
    else:
        status = "crashed" if code == EXIT_NATIVE_CRASH else "failed"
        error = error or f"exit status {code} without a message"
    warnings = done.get("warnings", warned)
    return Result(child.asset.name, status, code, seconds, warnings=len(dict.fromkeys(map(str, warnings))),
                  error=error.removeprefix("cdrf-bake: "), output=str(child.asset.output),
                  outputs=done.get("outputs", {}), up_to_date=done.get("up_to_date"), cached=done.get("cached"),
                  memory_peak=child.peak)


def _events(stdout: Path) -> tuple[dict, list[str]]:
    """(the bake's done event or {}, the messages of its warning events) from its JSON lines."""
    done, warned = {}, []
    try:
        lines = stdout.read_text("utf-8", "replace").splitlines()
    except OSError:
        return done, warned
    for line in lines:
        try:
            event = json.loads(line)
        except ValueError:
            continue
        if not isinstance(event, dict):
            continue
        if event.get("event") == "done":
            done = event
        elif event.get("event") == "warning":
            warned.append(str(event.get("message", "")))
    return done, warned


def _last_line(path: Path, limit: int = 300) -> str:
    try:
        lines = [ln.strip() for ln in path.read_text("utf-8", "replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    line = " ".join(lines[-1].split()) if lines else ""
    return line if len(line) <= limit else line[: limit - 3] + "..."


def _signal_name(n: int) -> str:
    try:
        return signal.Signals(n).name
    except ValueError:
        return f"signal {n}"


def _log_folder(log_dir) -> Path | None:
    if log_dir is None:
        return None
    folder = Path(log_dir)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise WriteError(f"cannot create --log-dir {folder}: {e.strerror or e}") from None
    if not os.access(folder, os.W_OK):
        raise WriteError(f"cannot write --log-dir {folder}: folder is not writable")
    return folder


def _save_log(folder: Path, child: _Child) -> None:
    from cdrf_bake.core.files import write_bytes

    try:
        data = child.stderr.read_bytes()
    except OSError:
        data = b""
    write_bytes(folder / f"{child.asset.name}.log", data)


# --- the summary -------------------------------------------------------------------

def counts(results: list[Result]) -> dict[str, int]:
    """Assets per status: {"ok": 2, "up to date": 0, "failed": 1, ...} (every status present)."""
    return {s: sum(r.status == s for r in results) for s in STATUSES}


def summary_table(results: list[Result]) -> str:
    """Plain-text table, one row per asset in manifest order, columns aligned; the last column holds
    a failure's error line."""
    head = ("asset", "status", "exit", "seconds", "warnings", "message")
    rows = [(r.name, r.status, "-" if r.exit_code is None else str(r.exit_code), f"{r.seconds:.1f}",
             str(r.warnings), _message(r)) for r in results]
    right = (False, False, True, True, True)
    if any(r.worker is not None for r in results):  # batch --scheduler: where each asset ran, and its wait
        head = (*head[:5], "worker", "waited", "retries", head[5])
        rows = [(*row[:5], r.worker or "-", "-" if r.waited is None else f"{r.waited:.1f}",
                 "-" if r.retries is None else str(r.retries), row[5]) for row, r in zip(rows, results)]
        right = (*right, False, True, True)
    widths = [max(len(row[c]) for row in [head, *rows]) for c in range(len(head) - 1)]

    def line(row) -> str:
        cells = [cell.rjust(w) if r else cell.ljust(w) for cell, w, r in zip(row, widths, right)]
        return "  ".join(cells + [row[-1]]).rstrip()
    return "\n".join(line(row) for row in [head, *rows])


def _message(r: Result) -> str:
    """The error of a failure; which stages came from the cache for a fresh bake that used it."""
    if not r.succeeded:
        return r.error
    return f"cached: {', '.join(r.cached)}" if r.cached and r.status == "ok" else ""


def summary_line(results: list[Result], seconds: float) -> str:
    """'batch: 3 assets, 2 ok, 1 failed in 12.3 s' (statuses other than ok only when present)."""
    n = counts(results)
    parts = [f"{n['ok']} ok"] + [f"{n[s]} {s}" for s in STATUSES[1:] if n[s]]
    return f"batch: {len(results)} asset{'s' if len(results) != 1 else ''}, {', '.join(parts)} in {seconds:.1f} s"
