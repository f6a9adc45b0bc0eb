"""``cdrf-bake batch``: the command line of cdrf_bake.pipeline.batch (many bakes in parallel processes)."""

from __future__ import annotations

import contextlib
import json
import os
import time

from cdrf_bake.core.errors import InputError
from cdrf_bake.pipeline.batch import (MAX_DEFAULT_JOBS, Result, batch_options, counts, default_jobs, load_manifest,
                                      run_batch, summary_line, summary_table)


def add_parser(sub) -> None:
    p = sub.add_parser("batch", help="bake many assets, each with its own options, in parallel processes",
                       description="Bake every [[asset]] of a TOML manifest in its own bake process, at most "
                       "-j at a time; a failure or crash in one asset never affects another. Ends with a table "
                       "and exits 0 when every asset baked, 1 otherwise, 2 for a bad manifest (nothing baked). "
                       "Manifest: optional [defaults] of bake options (keys = bake flag names with "
                       "underscores), then per asset [[asset]] with input = \"MESH\", optional name, output, "
                       "and any bake option; paths relative to the manifest.")
    p.add_argument("manifest", metavar="MANIFEST.toml", help="the assets to bake and their options")
    p.add_argument("-j", "--jobs", type=int, default=None,
                   help=f"bakes at a time (default: the CPUs available, at most {MAX_DEFAULT_JOBS}, and no more than "
                   "the free memory holds at the largest input's predicted peak: docs/batch-and-cache.md)")
    p.add_argument("-o", "--output-root", metavar="DIR",
                   help="folder of the assets without an output key, as DIR/NAME (default: out beside the manifest)")
    p.add_argument("--log-dir", metavar="DIR", help="save each asset's stderr as DIR/NAME.log")
    p.add_argument("--shared-lut", metavar="DIR",
                   help="after the assets bake, write one LUT for all of them and its snippets: DIR/cdrf_lut.exr "
                   "(sigma up to the widest asset's range; when every asset bakes one material model, --profile or "
                   "--burley, that model's table, |kappa| up to the widest's), cdrf.glsl, cdrf.hlsl (default: the "
                   "manifest's [batch] shared_lut, relative to it; else none)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--keep-going", dest="fail_fast", action="store_false",
                      help="bake every asset whatever fails (the default)")
    mode.add_argument("--fail-fast", dest="fail_fast", action="store_true",
                      help="start no more assets after the first failure (they are reported skipped)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="bake on a Dask cluster, one task per asset: tcp://HOST:PORT of a running scheduler, or "
                   "local:N to start N worker processes here; workers need no shared filesystem (each task "
                   "carries its input and the files it refers to; the outputs are published here). Needs "
                   "pip install 'cdrf-bake[cluster]' (default: the manifest's [batch] scheduler; else bake here "
                   "with -j)")
    p.add_argument("--retries", type=int, default=None, metavar="N",
                   help="with --scheduler: times an asset's task runs again after its worker died or it raised "
                   "there (default 2; a bake that fails or crashes is not run again)")
    p.add_argument("--connect-timeout", type=float, default=None, metavar="S",
                   help="with --scheduler: seconds to wait for the scheduler to answer (default 10)")
    p.add_argument("--cache-dir", metavar="DIR",
                   help="the bakes' stage cache folder (default: each bake's own, $CDRF_BAKE_CACHE_DIR or "
                   "$XDG_CACHE_HOME/cdrf-bake/stages); with --scheduler a folder on storage every worker sees at "
                   "this path, so a stage any worker computed is reused by the others")
    p.add_argument("--shared-outdir", action="store_true",
                   help="with --scheduler: the workers see the output folders at the same paths (shared "
                   "storage) and publish them there themselves, with the same lock and atomic swap; no output "
                   "travels back through this machine")
    # the limits of each bake (cdrf_bake.pipeline.limits), here and on a cluster
    p.add_argument("--threads-per-bake", type=int, default=None, metavar="T",
                   help="threads of every thread pool of each bake (ours, BLAS/OpenMP, numba); outputs are the same "
                   "for any T (default: the manifest's [batch] threads_per_bake; else here as a lone bake sizes its "
                   "pools, on a Dask worker its threads / the bakes it runs at once)")
    p.add_argument("--memory-per-bake", metavar="SIZE",
                   help="e.g. 4GiB or 1500MB: a bake whose process tree holds more resident memory is killed, "
                   "that asset crashed (E502) and not run again (default: the manifest's [batch] memory_per_bake; "
                   "else no limit)")
    p.add_argument("--json", action="store_true",
                   help="one JSON object per finished asset, then {\"event\": \"batch\", ...}")
    p.set_defaults(func=run, fail_fast=False)


def run(args) -> int:
    if args.jobs is not None and args.jobs < 1:
        raise InputError(f"-j/--jobs must be >= 1 (got {args.jobs})")
    assets = load_manifest(args.manifest, args.output_root)
    scheduler = _scheduler(args)
    limits = _limits(args)
    if args.shared_outdir and scheduler is None:
        raise InputError("--shared-outdir needs --scheduler (or [batch] scheduler in the manifest): a batch here "
                         "publishes each OUTDIR itself")
    shared = args.shared_lut or batch_options(args.manifest)["shared_lut"]
    if shared is not None:
        from cdrf_bake.pipeline.shared_lut import check_shared_lut

        check_shared_lut(assets, shared)
    t0 = time.monotonic()
    with _cache_folder(args.cache_dir) as cache_dir:
        results, extra, lines = (_run_cluster(args, assets, scheduler, cache_dir, limits) if scheduler is not None
                                 else _run_local(args, assets, limits))
    code = 0 if all(r.succeeded for r in results) else 1
    record, problem = None, None
    if shared is not None:  # one LUT for all: only from a batch whose every asset baked (published here)
        failed = sum(not r.succeeded for r in results)
        if failed:
            record = {"folder": str(shared), "written": [], "skipped": f"{failed} of {len(results)} assets did not bake"}
        else:
            from cdrf_bake.pipeline.shared_lut import write_shared_lut

            try:
                record = write_shared_lut(assets, shared)
            except InputError as e:
                problem = e
    seconds = round(time.monotonic() - t0, 3)
    if args.json:
        n = counts(results)
        extra = {**extra, "shared_lut": record} if shared is not None else extra
        print(json.dumps({"event": "batch", "assets": [r.as_dict() for r in results],
                          "threads_per_bake": limits["threads"], "memory_per_bake": limits["memory"], "seconds": seconds, "exit_code": 2 if problem else code, "total": len(results),
                          **extra, **{s.replace(" ", "_"): k for s, k in n.items()}}, sort_keys=True))
    else:
        print(summary_table(results))
        print("\n".join(lines))
        print(summary_line(results, seconds))
        if record is not None:
            from cdrf_bake.pipeline.shared_lut import shared_lut_line

            print(shared_lut_line(record) if "skipped" not in record else
                  f"shared LUT: not written ({record['skipped']})")
    if problem is not None:
        raise problem
    return code


@contextlib.contextmanager
def _cache_folder(folder: str | None):
    """--cache-dir for the bakes of the block (absolute; None: each bake's default): the local
    children read it from the environment (cdrf_bake.pipeline.cache.CACHE_DIR_ENV), restored after."""
    from cdrf_bake.pipeline.cache import CACHE_DIR_ENV

    if folder is None:
        yield None
        return
    folder = os.path.abspath(os.path.expanduser(folder))
    old = os.environ.get(CACHE_DIR_ENV)
    os.environ[CACHE_DIR_ENV] = folder
    try:
        yield folder
    finally:
        if old is None:
            os.environ.pop(CACHE_DIR_ENV, None)
        else:
            os.environ[CACHE_DIR_ENV] = old


def _run_local(args, assets, limits: dict) -> tuple[list[Result], dict, list[str]]:
    """The batch here (cdrf_bake.pipeline.batch): (its Results, its JSON fields, the summary's lines:
    the -j it ran with, the limits when there are)."""
    from cdrf_bake.cli.common import warn
    from cdrf_bake.core.errors import code_of
    from cdrf_bake.core.progress import StageDisplay
    from cdrf_bake.pipeline.jobs import asset_sizes, available_memory, choose_jobs

    sizes = asset_sizes(assets)
    choice = choose_jobs(sizes, default_jobs(), available_memory(), args.jobs, limits["memory"])
    if choice.warning:  # before anything runs: the user may stop it and pass a smaller -j
        warn(args, [choice.warning])
        if args.json:
            print(json.dumps({"event": "warning", "code": code_of(choice.warning), "message": str(choice.warning)},
                             sort_keys=True), flush=True)
    t0 = time.monotonic()
    with StageDisplay(1) as display:
        bar = _Progress(display, sizes)
        results = run_batch(assets, choice.jobs, fail_fast=args.fail_fast, log_dir=args.log_dir,
                            on_result=_on_result(args, bar), progress=bar, threads=limits["threads"],
                            memory=limits["memory"])
        display.finish("batch", time.monotonic() - t0)
    lines = [choice.line()] + ([_limits_line(limits)] if limits["threads"] or limits["memory"] else [])
    return results, {"jobs": choice.jobs, "jobs_choice": choice.as_dict()}, lines


def _on_result(args, bar):
    def on_result(r: Result) -> None:
        bar.finished(r.name)
        if args.json:
            print(json.dumps({"event": "asset", **r.as_dict()}, sort_keys=True), flush=True)
    return on_result


def _scheduler(args) -> str | None:
    """--scheduler, else the manifest's [batch] scheduler, checked; None: bake here."""
    from cdrf_bake.pipeline.cluster import parse_scheduler

    for name in ("retries", "connect_timeout"):
        value = getattr(args, name)
        if value is not None and not value >= (0 if name == "retries" else 0.1):
            raise InputError(f"--{name.replace('_', '-')} must be >= {0 if name == 'retries' else 0.1} (got {value})")
    if args.scheduler is not None:
        return parse_scheduler(args.scheduler)
    text = batch_options(args.manifest)["scheduler"]
    if text is None:
        if args.retries is not None or args.connect_timeout is not None:
            raise InputError("--retries and --connect-timeout need --scheduler (or [batch] scheduler in the manifest)")
        return None
    return parse_scheduler(text, f"manifest {args.manifest}: [batch] scheduler")


def _limits(args) -> dict:
    """{"threads": --threads-per-bake | [batch] threads_per_bake | None, "memory": bytes of
    --memory-per-bake | [batch] memory_per_bake | None}, checked."""
    from cdrf_bake.pipeline.limits import check_memory_limit, parse_size

    table = batch_options(args.manifest)
    threads = args.threads_per_bake if args.threads_per_bake is not None else table["threads_per_bake"]
    if threads is not None and threads < 1:
        raise InputError(f"--threads-per-bake must be >= 1 (got {threads})")
    if args.memory_per_bake is not None:
        memory = parse_size(args.memory_per_bake)
    else:
        text = table["memory_per_bake"]
        memory = None if text is None else parse_size(text, f"manifest {args.manifest}: [batch] memory_per_bake")
    if memory is not None:
        check_memory_limit()
    return {"threads": threads, "memory": memory}


def _limits_line(limits: dict, per_worker: str | None = None) -> str:
    """'limits: 2 threads per bake, 4.00 GiB of memory per bake[, one bake per worker ...]' (the summary's
    line; per_worker: cluster.bakes_per_worker's answer on a cluster)."""
    from cdrf_bake.pipeline.limits import human

    threads = limits["threads"]
    parts = [f"{threads} thread{'s' if threads != 1 else ''} per bake" if threads else
             ("threads per bake: the worker's threads / its bakes at once" if per_worker else
              "threads per bake: as a lone bake")]
    parts.append(f"{human(limits['memory'])} of memory per bake" if limits["memory"] else "no memory limit")
    if per_worker == "resource":
        parts.append("one bake per worker (its resource cdrf-bake)")
    elif per_worker == "threads":
        parts.append("one bake per worker thread (no worker declares --resources cdrf-bake=1)")
    return "limits: " + ", ".join(parts)


def _run_cluster(args, assets, scheduler: str, cache_dir: str | None,
                 limits: dict) -> tuple[list[Result], dict, list[str]]:
    """The batch on a Dask cluster (cdrf_bake.pipeline.cluster): (its Results, its JSON fields, the
    summary's lines: the cluster's, the limits')."""
    from cdrf_bake.core.progress import StageDisplay
    from cdrf_bake.pipeline.batch import _log_folder
    from cdrf_bake.pipeline.cluster import CONNECT_TIMEOUT_S, DEFAULT_RETRIES, bakes_per_worker, connect, run_cluster, workers
    from cdrf_bake.pipeline.jobs import asset_sizes

    retries = DEFAULT_RETRIES if args.retries is None else args.retries
    timeout = CONNECT_TIMEOUT_S if args.connect_timeout is None else args.connect_timeout
    logs = _log_folder(args.log_dir)
    t0 = time.monotonic()
    with connect(scheduler, retries, timeout) as client, StageDisplay(1) as display:
        bar = _Progress(display, asset_sizes(assets))
        per_worker = bakes_per_worker(client)
        results = run_cluster(assets, client, retries, args.fail_fast, logs, _on_result(args, bar), bar,
                              limits=limits, cache_dir=cache_dir, shared_outdir=args.shared_outdir)
        count = len(workers(client))
        display.finish("batch", time.monotonic() - t0)
    died = sum(r.retries or 0 for r in results)
    line = f"cluster: {scheduler}, {count} worker{'s' if count != 1 else ''}, {died} retries after a worker died"
    extra = {"scheduler": scheduler, "workers": count, "retries": died, "bakes_per_worker": per_worker}
    return results, extra, [line, _limits_line(limits, per_worker)]


class _Progress:
    """run_batch's progress on the terminal (cdrf_bake.core.progress.StageDisplay): the assets finished,
    counted in their inputs' faces (cdrf_bake.pipeline.jobs.asset_sizes), so the ETA is the batch's
    measured rate in faces per second; the label names the assets running."""

    def __init__(self, display, sizes):
        from cdrf_bake.core.progress import StageMeter

        self.display, self.meter = display, StageMeter()
        self.faces = {name: max(faces, 1) for name, faces, _ in sizes}
        self.total, self.done, self.finished_n = sum(self.faces.values()), 0, 0
        self.meter.start("batch")
        self._report(label=f"0/{len(self.faces)} assets")

    def _report(self, label=None) -> None:
        if self.meter.update(label, self.done, self.total, fine=True):
            self.display.show(self.meter)

    def finished(self, name: str) -> None:
        self.done += self.faces.get(name, 0)
        self.finished_n += 1

    def step(self, label: str = "") -> None:
        self._report(label=f"{self.finished_n}/{len(self.faces)} assets, {label}")

    def note(self, label: str) -> None:
        self._report(label=f"{self.finished_n}/{len(self.faces)} assets, {label}")
