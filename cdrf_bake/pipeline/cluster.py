"""``cdrf-bake batch --scheduler``: the batch's assets baked on a Dask distributed cluster.

One task per asset (``bake_task``), submitted to the scheduler at ``tcp://HOST:PORT`` or to a
``LocalCluster`` of N worker processes on 127.0.0.1 (``local:N``).  Workers need no shared
filesystem: a task carries the input file and every file its bake may read (cdrf_bake.io.refs: an
OBJ's .mtl and maps, a glTF's buffers and images, USD layers, inside the input's folder or an
--allow-refs folder; a --lut table), each a task of its own keyed by its content's sha256, so a
file many assets share is sent to a worker once.  The worker writes them into a mirror of the
client's paths in a scratch folder (cdrf_bake.core.mirror), runs the same supervised ``cdrf-bake
bake`` child a local batch runs (batch.run_child), and returns the output files' bytes with the
Result.  The client publishes each OUTDIR as a local bake does (cdrf_bake.pipeline.outdir: lock,
staging folder beside it, one atomic swap), so no OUTDIR is ever half-written, and files a user
put there are carried over; with ``shared_outdir`` (OUTDIR on storage the workers see at the
client's paths) the worker publishes it so, and no output travels.  Each worker's bakes use its
own stage cache, or the ``cache_dir`` they share (a folder on shared storage): the keys are the
client's, so a stage any worker computed is a hit for every other.

Faults: a worker that dies running a task (SIGKILL, OOM) makes the scheduler run it again on
another worker; after ``retries`` such deaths (the scheduler's ``allowed-failures``: set to
``retries`` for ``local:N``; a remote scheduler keeps its own setting, default 3) the asset is
``crashed``.  A bake that fails or crashes natively is a result like any other, never retried;
``retries`` also bounds re-runs of a task that raised on its worker (scratch disk full).

Conventions: the workers must import this cdrf_bake with the same libraries
(scripts/constraints.txt) for the outputs to be byte-identical to a local bake's; the published
manifest.json names the client's input and output paths (the worker's scratch paths replaced),
and its cache keys are those of the client's input (cdrf_bake.core.mirror; the input's path as
given: cdrf_bake.pipeline.current), so a later local bake of that OUTDIR finds it up to date, and so
does the client before it submits (an unchanged asset is sent to no worker).  Times are wall
seconds; ``waited`` is the task's start on its worker minus its submission, two clocks
(NTP-synchronised on a farm).  Paths on the client and the workers are POSIX.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import tempfile
import time
from collections import deque
from dataclasses import replace
from pathlib import Path
from typing import Callable, Iterator

from cdrf_bake.core.errors import InputError
from cdrf_bake.core.threads import cpus
from cdrf_bake.pipeline.batch import Asset, Result

CONNECT_TIMEOUT_S = 10.0  # default seconds to wait for the scheduler to answer (--connect-timeout)
DEFAULT_RETRIES = 2       # default times a task is run again after its worker died (--retries)
MAX_LOCAL_WORKERS = 64
_TCP = re.compile(r"^(tcp|tls)://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.\-]+):(\d{1,5})$")
_LOCAL = re.compile(r"^local:(\d+)$")
RESOURCE = "cdrf-bake"    # the worker resource a bake task takes one of (`dask worker --resources cdrf-bake=1`)
INSTALL_HINT = "install it with: pip install 'cdrf-bake[cluster]' (or pip install distributed)"


def parse_scheduler(text: str, where: str = "--scheduler") -> str:
    """``text`` checked as ``tcp://HOST:PORT`` (or tls://) or ``local:N``; InputError (E108) otherwise."""
    text = text.strip()
    m = _TCP.match(text)
    if m and 0 < int(m[3]) < 65536:
        return text
    m = _LOCAL.match(text)
    if m and 1 <= int(m[1]) <= MAX_LOCAL_WORKERS:
        return text
    raise InputError(f"{where} {text!r} is not a scheduler address: give tcp://HOST:PORT (a running Dask "
                     f"scheduler) or local:N (N worker processes here, 1 to {MAX_LOCAL_WORKERS})", code="E108")


def _distributed():
    try:
        import distributed
    except ImportError:
        raise InputError(f"--scheduler needs the Python package distributed (Dask), which is not installed: "
                         f"{INSTALL_HINT}; without --scheduler the batch bakes here", code="E108") from None
    return distributed


@contextlib.contextmanager
def connect(scheduler: str, retries: int = DEFAULT_RETRIES,
            timeout: float = CONNECT_TIMEOUT_S) -> Iterator[object]:
    """A ``distributed.Client`` of ``scheduler`` (parse_scheduler's forms) for the block; ``local:N``
    starts and stops a LocalCluster of N worker processes on 127.0.0.1, each with this machine's CPUs as
    threads and the resource RESOURCE=1 (one bake at a time, on all its threads: as each child of a
    local ``batch -j N`` sizes its pools).  InputError (E108)
    when distributed is missing or the scheduler does not answer within ``timeout`` seconds."""
    distributed = _distributed()
    import dask
    import logging

    local = _LOCAL.match(scheduler)
    with contextlib.ExitStack() as stack:
        # the client's own log (a lost scheduler's tracebacks among it, also from its thread after the
        # block) is no output of the CLI: its errors are coded lines
        for name in ("distributed", "distributed.client", "distributed.core", "distributed.comm", "asyncio",
                     "tornado", *[n for n in logging.root.manager.loggerDict if n.startswith("distributed.")]):
            logging.getLogger(name).setLevel(logging.CRITICAL + 1)
        try:
            if local:
                stack.enter_context(dask.config.set({"distributed.scheduler.allowed-failures": retries}))
                cluster = stack.enter_context(distributed.LocalCluster(
                    n_workers=int(local[1]), threads_per_worker=max(1, cpus()), processes=True,
                    host="127.0.0.1", dashboard_address=None, silence_logs=logging.ERROR, resources={RESOURCE: 1}))
                address = cluster.scheduler_address
            else:
                address = scheduler
            client = stack.enter_context(distributed.Client(address, timeout=timeout))
        except (OSError, TimeoutError, ValueError) as e:
            raise InputError(f"--scheduler {scheduler}: no Dask scheduler answered within {timeout:g} s "
                             f"({type(e).__name__}: {' '.join(str(e).split())[:200]}); start one with "
                             "`dask scheduler` or check the address", code="E108") from None
        yield client


# --- the task ------------------------------------------------------------------------

def payload(asset: Asset, cache_dir: str | None = None, shared_outdir: bool = False) -> tuple[dict, dict[str, bytes]]:
    """(the task's spec, {sha256: bytes} of the files it carries).  spec: name, options, the client's
    input (as given) and output paths, ``files`` [(the client's absolute path, sha256)]: the input
    (in its resolved folder, under its own name: its outputs are named by its stem), the files it
    may read (cdrf_bake.io.refs: inside its folder or an --allow-refs folder) and a --lut table;
    ``cache_dir``: the workers' stage cache (a folder on shared storage; None: each worker's own);
    ``shared_outdir``: the worker publishes OUTDIR itself (the client's path is on storage both
    see).  OSError when a file cannot be read."""
    from cdrf_bake.core.files import sha256
    from cdrf_bake.io.refs import allowed_folders, input_folder, references

    options = dict(asset.options)
    if options.get("allow_refs"):  # (as given, resolved): the worker mirrors both
        given = options["allow_refs"].split(os.pathsep)
        options["allow_refs"] = [(os.path.join(os.getcwd(), g), str(r)) for g, r in zip(given, allowed_folders(given))]
    if options.get("lut"):
        options["lut"] = os.path.join(os.getcwd(), options["lut"])  # a batch's are absolute already
    fit = _profile_file(options.get("profile"))
    if fit is not None:  # --profile FIT.json[#MODEL]: the file travels as a --lut table does
        options["profile"] = os.path.join(os.getcwd(), options["profile"])
        fit = Path(os.path.abspath(_profile_file(options["profile"])))
    paths = [input_folder(asset.input) / Path(asset.input).name]
    paths += [r.path for r in references(asset.input, [r for _, r in options.get("allow_refs") or ()]) if r.readable]
    if options.get("lut") and Path(options["lut"]).is_file():  # a missing one: the bake's E1xx, as here
        paths.append(Path(os.path.abspath(options["lut"])))
    if fit is not None and fit.is_file():  # a missing one: the bake's error, as here
        paths.append(fit)
    files, blobs = [], {}
    for p in dict.fromkeys(paths):
        digest = sha256(p)
        blobs.setdefault(digest, p.read_bytes())
        files.append((str(p), digest))
    spec = {"name": asset.name, "options": options, "files": files, "client_input": str(asset.input),
            "client_output": str(asset.output), "cache_dir": cache_dir, "shared_outdir": shared_outdir}
    return spec, blobs


def bake_task(spec: dict, *blobs: bytes, limits: dict | None = None) -> dict:
    """Run on a worker: write the carried files into a mirror of the client's paths in a scratch
    folder (cdrf_bake.core.mirror), bake there with batch.run_child, return {"result": Result fields,
    "files": {relative path: bytes} of OUTDIR (when it baked; empty when the worker published it,
    ``shared_outdir``), "log": the child's stderr, "worker": address, "started": time.time()}; every
    text names the client's paths.  limits: the bake's threads and memory
    (cdrf_bake.pipeline.limits.task_limits)."""
    from cdrf_bake.core.mirror import MIRROR_PREFIX, ROOT_ENV, mirrored, unmirrored
    from cdrf_bake.pipeline.batch import run_child, with_config
    from cdrf_bake.pipeline.cache import CACHE_DIR_ENV
    from cdrf_bake.pipeline.current import KEY_INPUT_ENV
    from cdrf_bake.pipeline.limits import task_limits

    started = time.time()
    worker, cancelled = _this_task()
    with tempfile.TemporaryDirectory(prefix=MIRROR_PREFIX) as tmp:
        tmp = Path(tmp).resolve()
        root = str(tmp / "root")
        for (path, _), data in zip(spec["files"], blobs):
            dest = mirrored(root, path)
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_bytes(data)
        source, out = mirrored(root, spec["files"][0][0]), mirrored(root, spec["client_output"])
        asset = with_config(Asset(spec["name"], source, out, _mirrored_options(spec["options"], root)), tmp)
        limit_env, memory = task_limits(limits, RESOURCE)
        env = {**_not_the_nannys(), **limit_env, KEY_INPUT_ENV: spec["client_input"], ROOT_ENV: root}
        if spec.get("cache_dir"):
            env[CACHE_DIR_ENV] = spec["cache_dir"]
        result, log = run_child(asset, tmp, env, memory, cancelled)
        names = {str(source): spec["client_input"]}  # the input as the client gave it, then any root
        files = _collect(out, names, root) if result.succeeded else {}
        result = Result(**json.loads(unmirrored(json.dumps({**result.__dict__, "output": spec["client_output"]}), root)))
        published = bool(spec.get("shared_outdir") and result.succeeded)
        if published:  # OUTDIR on storage the client sees: published here, nothing travels back
            result, files = published_result(result, Path(spec["client_output"]), files), {}
    return {"result": result.__dict__, "files": files, "published": published, "worker": worker,
            "log": unmirrored(log.decode("utf-8", "replace"), root).encode(), "started": started}


def _not_the_nannys() -> dict[str, None]:
    """The variables a Dask nanny set in its worker's environment (``distributed.nanny.pre-spawn-environ``,
    e.g. MALLOC_TRIM_THRESHOLD_=65536), to unset for the bake child, which is no Dask worker: that trim
    threshold cost a draft bake of cl_dragon 1 s of system time (7.9-8.5 s against 6.4-7.3 s alone)."""
    try:
        import dask

        preset = dask.config.get("distributed.nanny.pre-spawn-environ", {}) or {}
    except ImportError:
        return {}
    return {k: None for k, v in preset.items() if os.environ.get(k) == str(v)}


def _this_task() -> tuple[str, Callable[[], bool] | None]:
    """(this worker's address, a test of whether the client cancelled the task running here: Ctrl-C,
    --fail-fast), or ("?", None) outside a Dask worker."""
    try:
        from distributed import get_worker

        w = get_worker()
        key = w.get_current_task()
    except (ImportError, ValueError):
        return "?", None

    def cancelled() -> bool:  # the worker's own state of the task: "executing" until cancelled
        ts = w.state.tasks.get(key)
        return ts is None or ts.state == "cancelled"
    return w.address, cancelled


def _mirrored_options(options: dict, root: str) -> dict:
    """The bake options with their paths (--lut, --allow-refs: absolute in a batch's assets) in the
    mirror at ``root``, their text kept (``..`` and all: the manifest records it)."""
    options = dict(options)
    if options.get("lut"):
        text = options["lut"]
        options["lut"] = _reachable(root, os.path.dirname(text), os.path.dirname(os.path.abspath(text))) + \
            text[len(os.path.dirname(text)):]
    if options.get("allow_refs"):
        options["allow_refs"] = os.pathsep.join(_reachable(root, given, real) for given, real in options["allow_refs"])
    fit = _profile_file(options.get("profile"))
    if fit is not None:  # FIT.json#MODEL: the file's path mirrored, the model's name kept
        text = options["profile"]
        options["profile"] = _reachable(root, os.path.dirname(fit), os.path.dirname(os.path.abspath(fit))) + \
            text[len(os.path.dirname(fit)):]
    return options


def _profile_file(spec) -> str | None:
    """The FIT.json a --profile value names (its text before ``#MODEL``), None for a built-in name or none."""
    from cdrf_bake.model.profiles import is_builtin, split_spec

    if not spec or is_builtin(spec):
        return None
    return split_spec(spec)[0]


def _reachable(root: str, given: str, real: str) -> str:
    """The client's --allow-refs folder ``given`` (its text) in the mirror at ``root``, made so it
    resolves where its files are carried (``real``, its resolved path): the folders its text passes
    through are made (a ``..`` needs the folder before it), and a folder the client reaches through
    a symlink is a symlink there too (a symlink further up the client's path is not mirrored)."""
    from cdrf_bake.core.mirror import mirrored

    target = mirrored(root, real)
    target.mkdir(parents=True, exist_ok=True)
    here = Path(root)
    for part in Path(given).parts[1:]:
        here = here / part
        if part not in (".", "..") and not os.path.lexists(here):
            here.mkdir()
    folder = Path(root + given)
    if folder.resolve() != target and folder.is_dir() and not any(folder.iterdir()):
        folder.rmdir()
        folder.symlink_to(target, target_is_directory=True)
    return root + given


def _collect(outdir: Path, names: dict[str, str], root: str) -> dict[str, bytes]:
    """Every file under ``outdir`` by relative path; in manifest.json the paths ``names`` maps
    (mirror -> client) replaced, then the mirror ``root`` and any other removed
    (cdrf_bake.core.mirror.unmirrored)."""
    from cdrf_bake.core.mirror import unmirrored

    files = {}
    for p in sorted(outdir.rglob("*")):
        if p.is_file():
            data = p.read_bytes()
            if p.relative_to(outdir).as_posix() == "manifest.json":
                text = data.decode("utf-8")
                for old, new in sorted(names.items(), key=lambda kv: -len(kv[0])):
                    text = text.replace(json.dumps(old)[1:-1], json.dumps(new)[1:-1])
                data = unmirrored(text, root).encode("utf-8")
            files[p.relative_to(outdir).as_posix()] = data
    return files


# --- the client ----------------------------------------------------------------------

def publish(outdir: Path, files: dict[str, bytes]) -> None:
    """Make ``files`` (relative path -> bytes) the folder ``outdir``, as a local bake does: under its
    lock, staged beside it, synced, swapped in at once; entries the previous bake did not write kept."""
    from cdrf_bake.core.files import write_bytes
    from cdrf_bake.pipeline import outdir as od
    from cdrf_bake.pipeline.current import ours, previous
    from cdrf_bake.pipeline.run import check_outdir

    outdir = check_outdir(Path(outdir))
    with od.locked(outdir):
        od.clean_leftovers(outdir)
        stage = od.new_stage(outdir)
        try:
            for rel, data in files.items():
                (stage / rel).parent.mkdir(parents=True, exist_ok=True)
                write_bytes(stage / rel, data)
            od.carry_over(outdir, stage, ours(previous(outdir)))
            od.sync(stage)
            od.swap_in(stage, outdir)
        finally:
            shutil.rmtree(stage, ignore_errors=True)


def run_cluster(assets: list[Asset], client, retries: int = DEFAULT_RETRIES, fail_fast: bool = False,
                log_dir: Path | None = None, on_result: Callable[[Result], None] | None = None,
                progress=None, limits: dict | None = None, cache_dir: str | None = None,
                shared_outdir: bool = False) -> list[Result]:
    """Bake every asset as one task on ``client``'s cluster and publish its OUTDIR here; the Results
    in manifest order (as batch.run_batch, with worker, waited and retries filled in).  An asset
    whose OUTDIR already holds its bake is "up to date" at once, with no task (worker None).

    retries: times a task that raised on its worker runs again (Dask's ``retries=``).
    fail_fast: after the first failure the tasks not finished are cancelled (``skipped``).
    limits: {"threads": T | None, "memory": bytes | None} of each bake (cdrf_bake.pipeline.limits).
    cache_dir, shared_outdir: see payload.
    On KeyboardInterrupt every task of the batch is cancelled, then it is re-raised.
    """
    from distributed import as_completed

    on_result = on_result or (lambda r: None)
    results: dict[str, Result] = {}
    current = [r for r in map(_up_to_date, assets) if r is not None]
    for r in current:  # OUTDIR holds its bake already: no task
        _report(r, results, on_result, progress)
    queue = deque(a for a in assets if a.name not in results)
    tasks = _Tasks(client, retries, limits, lambda a: payload(a, cache_dir, shared_outdir))
    futures, running, done = {}, set(), as_completed()
    failed = False

    def fill() -> None:  # list scheduling: the next asset in manifest order to each free bake slot
        nonlocal failed
        while queue and not (fail_fast and failed) and len(running) < tasks.slots():
            a = queue.popleft()
            fut = tasks.submit(a)
            if isinstance(fut, Result):  # an input that cannot be read fails here, as its bake would (E101)
                failed = True
                _report(fut, results, on_result, progress)
                continue
            futures[fut] = (a, time.time())
            running.add(fut)
            done.add(fut)
    try:
        fill()
        for fut in done:
            running.discard(fut)
            a, submitted = futures[fut]
            if fut.status == "cancelled":  # only the client's losing its scheduler cancels a task here
                _gone(client, assets, results)
            fill()  # the freed slot gets its next asset before this one is published
            r = _finish(client, fut, a, submitted, log_dir)
            failed = failed or not r.succeeded
            _report(r, results, on_result, progress)
            if fail_fast and failed:
                break
    finally:
        if client.status == "running":
            client.cancel(list(futures))  # nothing of this batch keeps running on the cluster
    for a in assets:  # --fail-fast: what had not finished is skipped
        if a.name not in results:
            _report(Result(a.name, "skipped", None, 0.0, output=str(a.output)), results, on_result, progress)
    return [results[a.name] for a in assets]


def _gone(client, assets: list[Asset], results: dict[str, Result]) -> None:
    """The scheduler went away mid-run: InputError (E108) naming the assets published (and kept)."""
    done = [a.name for a in assets if a.name in results and results[a.name].succeeded]
    left = [a.name for a in assets if a.name not in results]
    raise InputError(f"the Dask scheduler {getattr(client.scheduler, 'address', '')} went away "
                     f"mid-run: {len(done)} of {len(assets)} assets published and kept ({', '.join(done) or 'none'}), "
                     f"{len(left)} not baked ({', '.join(left)}); run the batch again to bake the rest", code="E108")


def _up_to_date(asset: Asset) -> Result | None:
    """The "up to date" Result of an asset whose OUTDIR already holds its bake (same input bytes,
    options and code: the check its bake would make, cdrf_bake.pipeline.current), else None."""
    from cdrf_bake.pipeline.current import up_to_date
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.pipeline.plan import resolve

    try:
        old = up_to_date(asset.input, asset.output, resolve(BakeConfig().with_overrides(asset.options)))
    except (InputError, OSError, ValueError):  # the task's bake says what is wrong
        return None
    if old is None:
        return None
    warned = len(dict.fromkeys(map(str, old.get("warnings", []))))
    return Result(asset.name, "up to date", 0, 0.0, warnings=warned, output=str(asset.output),
                  outputs=old["outputs"], up_to_date=True, cached=list(old.get("timings", {})))


class _Tasks:
    """The batch's tasks on ``client``'s cluster.  Each file a task carries is a task of its own keyed
    by the file's sha256 (``cdrf-file-<sha256>``): a file many assets share is one task, so it reaches
    each worker once (from the client, or a peer that holds it), and the scheduler holds its bytes, so
    the file is sent again should the worker holding it die (scattered data would be lost with it,
    and every task needing it cancelled).  A bake task takes one RESOURCE of its worker when every
    worker declares it (one bake per worker), else any worker thread (``bakes_per_worker``).

    The client submits a bake only when a slot is free (``slots``: the workers' RESOURCE, or their
    threads), so no asset waits in one worker's queue while another worker is idle: Dask places a
    task when it is submitted, and it cannot know how long a bake takes."""

    def __init__(self, client, retries: int, limits: dict | None, spec_of=payload):
        self.client, self.retries, self.spec_of = client, retries, spec_of
        self.files: dict[str, object] = {}
        self.per_worker = bakes_per_worker(client) == "resource"
        self.limits = {**(limits or {}), "resource": self.per_worker}
        self._slots = 1

    def slots(self) -> int:
        """The bakes the cluster runs at once now (at least 1: with no worker yet, one task waits for one)."""
        try:
            now = workers(self.client).values()
        except Exception:  # noqa: BLE001 - the scheduler went away: the loop's next result says so
            return self._slots
        if self.per_worker:
            self._slots = sum(int((w.get("resources") or {}).get(RESOURCE, 0)) for w in now)
        else:
            self._slots = sum(int(w.get("nthreads", 1)) for w in now)
        self._slots = max(1, self._slots)
        return self._slots

    def submit(self, a: Asset):
        """The bake task's future of asset ``a``, or its failed Result when its input cannot be read."""
        try:
            spec, blobs = self.spec_of(a)
        except OSError as e:
            return Result(a.name, "failed", None, 0.0, error=f"error[E101]: cannot read {a.input}: "
                          f"{e.strerror or e}", output=str(a.output))
        for digest in blobs.keys() - self.files.keys():
            self.files[digest] = self.client.submit(_file, blobs[digest], key=f"cdrf-file-{digest}", pure=False,
                                                    retries=self.retries)
        return self.client.submit(bake_task, spec, *[self.files[d] for _, d in spec["files"]], pure=False,
                                  limits=self.limits, retries=self.retries,
                                  key=f"cdrf-bake-{a.name}-{os.urandom(4).hex()}",
                                  resources={RESOURCE: 1} if self.per_worker else None)


def workers(client) -> dict:
    """{address: info} of every worker of ``client``'s cluster (the scheduler's answer, one round trip)."""
    try:
        info = client.scheduler_info(n_workers=-1)  # distributed >= 2025 lists 5 workers unless asked for all
    except TypeError:
        info = client.scheduler_info()
    return info.get("workers", {})


def bakes_per_worker(client) -> str:
    """"resource" when every worker of ``client``'s cluster declares RESOURCE (a bake takes one: one bake
    at a time on a worker of RESOURCE=1), else "threads" (Dask runs a task on every worker thread)."""
    declared = [RESOURCE in (w.get("resources") or {}) for w in workers(client).values()]
    return "resource" if declared and all(declared) else "threads"


def _file(data: bytes) -> bytes:
    """A carried file's task: its bytes (the scheduler keeps them to run it again elsewhere)."""
    return data


def _finish(client, fut, asset: Asset, submitted: float, log_dir: Path | None) -> Result:
    """The Result of a finished task; its OUTDIR published when it baked."""
    from distributed import KilledWorker

    retries = _deaths(client, fut.key)
    try:
        out = fut.result()
    except KilledWorker as e:
        return Result(asset.name, "crashed", None, 0.0, error=f"its worker died {retries or 'too many'} times "
                      f"running it ({type(e).__name__}); not run again", output=str(asset.output), retries=retries)
    except Exception as e:  # noqa: BLE001 - the task raised on its worker (after its retries)
        return Result(asset.name, "failed", None, 0.0, error=f"the task failed on its worker: {type(e).__name__}: "
                      f"{' '.join(str(e).split())[:200]}", output=str(asset.output), retries=retries)
    r = replace(Result(**out["result"]), worker=out["worker"], retries=retries,
                waited=round(max(0.0, out["started"] - submitted), 3))
    if log_dir is not None:
        from cdrf_bake.core.files import write_bytes

        write_bytes(Path(log_dir) / f"{asset.name}.log", out["log"])
    return published_result(r, asset.output, out["files"]) if r.succeeded and not out.get("published") else r


def published_result(r: Result, outdir: Path, files: dict[str, bytes]) -> Result:
    """``r`` once ``files`` are published as ``outdir`` (publish); ``failed`` with the error line
    when they cannot be (an unwritable folder, a locked one): that asset failed, the others go on."""
    try:
        publish(outdir, files)
    except InputError as e:
        return replace(r, status="failed", error=f"error[{e.code}]: {e}")
    except Exception as e:  # noqa: BLE001 - a WriteError
        return replace(r, status="failed", error=f"error[{getattr(e, 'code', 'E300')}]: {e}")
    return r


def _deaths(client, key: str) -> int | None:
    """How many workers died running task ``key`` (the scheduler's count); None if it cannot say."""
    def count(dask_scheduler, key=key):
        ts = dask_scheduler.tasks.get(key)
        return None if ts is None else ts.suspicious

    try:
        return client.run_on_scheduler(count)
    except Exception:  # noqa: BLE001 - a scheduler refusing run_on_scheduler: the count is unknown
        return None


def _report(r: Result, results: dict, on_result, progress) -> None:
    results[r.name] = r
    on_result(r)
    if progress is not None:
        progress.step(f"{r.name} {r.status} on {r.worker or '-'}")
