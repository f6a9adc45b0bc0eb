"""Results memoised by key, each computed once: in turn, from the content-hash cache, or in a
background thread beside the caller (:meth:`Memo.ahead`).

:class:`cdrf_bake.pipeline.stages.Stages` is one: its methods name each stage's key (``_k_NAME``)
and compute it through :meth:`Memo._get`.  ``seconds[key]`` is the time of the call that computed
it, without the upstream results computed inside it; ``computed`` counts the results computed (not
memoised, not from the cache) by the calling thread, so a stage that computed none was cached.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import Future


class Memo:
    """Memoised results; subclasses give CACHED (the key kinds kept in the disk cache) and
    ``disk_key(key)``."""

    CACHED: tuple[str, ...] = ()

    def __init__(self, cache=None):
        self._memo: dict = {}
        self.seconds: dict = {}
        self._local = threading.local()  # per thread: .inner, seconds spent in upstream stages computed inside
        # the running one; .fresh, results computed by a background thread (Memo.ahead)
        self._ahead: dict = {}  # key -> Future of (result, results computed) of a stage running in the background
        self.cache = cache  # a cdrf_bake.pipeline.cache.StageCache: results of the kinds in CACHED kept across runs
        self.computed = 0  # results computed (not memoised, not from the cache): a stage with none was cached

    def disk_key(self, key) -> str:
        raise NotImplementedError

    def _get(self, key, compute):
        if key in self._memo:
            return self._memo[key]
        fut = self._ahead.get(key)
        background = getattr(self._local, "fresh", None) is not None
        if fut is not None and (fut.done() or not background):
            return self._collect(key, fut, background)
        try:
            value, fresh = self._compute(key, compute)
        except BaseException as e:
            if fut is not None:
                fut.set_exception(e)
            raise
        if fut is not None:  # the background thread's own result: the thread that asks for it collects it
            fut.set_result((value, fresh))
            return value
        self._memo[key] = value
        if background:
            self._local.fresh += fresh
        else:
            self.computed += fresh
        return value

    def _compute(self, key, compute):
        """(value, 1 if computed or 0 from the disk cache) of one stage; its seconds in ``seconds``."""
        disk = self.cache is not None and key[0] in self.CACHED
        if disk:
            hit, value = self.cache.get(self.disk_key(key))
            if hit:
                self.seconds.setdefault(key, 0.0)
                return value, 0
        inner = self._local.__dict__.setdefault("inner", [])
        t0 = time.perf_counter()
        inner.append(0.0)
        try:
            value = compute()
        finally:
            below = inner.pop()
        total = time.perf_counter() - t0
        self.seconds[key] = round(total - below, 4)  # the stage's own time, not its upstream's
        if inner:
            inner[-1] += total
        if disk:
            self.cache.put(self.disk_key(key), value)
        return value, 1

    def _collect(self, key, fut: Future, background: bool):
        """The result of a stage computed in the background, once it is done (its exception raised
        here).  The foreground takes it into the memo and counts what it computed as its own."""
        value, fresh = fut.result()
        if not background and self._ahead.pop(key, None) is not None:
            self._memo[key] = value
            self.computed += fresh
        return value

    def ahead(self, plan, names: tuple[str, ...]) -> threading.Thread:
        """Compute the stages ``names`` of ``plan`` (in order, e.g. ("simplify", "unwrap")) in a
        background thread while the caller computes others: a later call of one of them waits for the
        thread's result instead of computing it again, raises its exception, and counts it as
        computed by the caller (the run's "cached" bookkeeping).  The stages must read only results
        already memoised (the load); they get no progress callback.  Returns the thread: join it
        before the run ends (an error in the foreground leaves it running to its end)."""
        keys = [getattr(self, f"_k_{n}")(plan) for n in names]
        for k in keys:
            if k not in self._memo and k not in self._ahead:
                self._ahead[k] = Future()

        def work() -> None:
            self._local.fresh = 0
            try:
                for n in names:
                    getattr(self, n)(plan)
            except BaseException as e:  # noqa: BLE001 -- kept in the futures, raised where they are read
                for k in keys:
                    f = self._ahead.get(k)
                    if f is not None and not f.done():
                        f.set_exception(e)

        t = threading.Thread(target=work, name="cdrf-bake-ahead", daemon=True)
        t.start()
        return t
