"""Run object tasks in this process, in a pool of renderer processes, or on a Ray cluster.

Every executor yields one ObjectResult per task, in completion order; output files do not depend on that order.
Pool workers keep one renderer across objects. A task that runs past its timeout gets its worker killed and is
reported; a worker that dies (the renderer can crash natively) is replaced and its task retried once.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import socket
import sys
import time
import traceback
from collections.abc import Iterator, Sequence
from dataclasses import replace

from opdsynth.render.pipeline import ObjectResult, ObjectTask, render_object

_WORKER_STATE: dict = {}


def _renderer_for(task: ObjectTask):
    """One renderer and background set per process, made on first use and reused."""
    return _renderer_of(task.config, task.backgrounds_dir)


def _renderer_of(config, backgrounds_dir: str | None):
    from opdsynth.render.backgrounds import load_backgrounds
    from opdsynth.render.sapien_renderer import SapienRenderer

    key = (config, backgrounds_dir)
    if _WORKER_STATE.get("key") != key:
        if "renderer" in _WORKER_STATE:
            _WORKER_STATE["renderer"].close()
        _WORKER_STATE["renderer"] = SapienRenderer(config)
        _WORKER_STATE["backgrounds"] = load_backgrounds(backgrounds_dir, config.size)
        _WORKER_STATE["key"] = key
    return _WORKER_STATE["renderer"], _WORKER_STATE["backgrounds"]


def _inject_fault(model_id: int) -> None:
    """Testing hook: OPDSYNTH_FAULT_INJECT="crash:<id>,hang:<id>" makes a worker die or hang on that object."""
    spec = os.environ.get("OPDSYNTH_FAULT_INJECT", "")
    for item in filter(None, spec.split(",")):
        kind, _, target = item.partition(":")
        if target == str(model_id):
            if kind == "crash":
                os._exit(134)  # what a native crash of the renderer looks like from outside
            if kind == "hang":
                time.sleep(3600)


def run_task(task: ObjectTask) -> ObjectResult:
    """Render one object; any error becomes a failed result so the batch goes on."""
    start = time.time()
    result = _run_task(task)
    lp = os.environ.get("LP_NUM_THREADS", "")
    return replace(
        result,
        pid=os.getpid(),
        node=_node_name(),
        start_unix_s=start,
        end_unix_s=time.time(),
        lavapipe_threads=int(lp) if lp.isdigit() else 0,
    )


def _node_name() -> str:
    """The host, and inside a Ray task the Ray node id: where an object was rendered (report.json)."""
    host = socket.gethostname()
    ray = sys.modules.get("ray")  # never imported here just to ask
    if ray is not None and ray.is_initialized():
        return f"{host}/{ray.get_runtime_context().get_node_id()}"
    return host


def _run_task(task: ObjectTask) -> ObjectResult:
    t0 = time.perf_counter()
    _inject_fault(task.record.model_id)
    try:
        renderer, backgrounds = _renderer_for(task)
        return render_object(renderer, task, backgrounds)
    except Exception as e:  # noqa: BLE001 - one broken object must not stop the batch; the reason is reported
        detail = f"{type(e).__name__}: {e}"
        if not isinstance(e, (ValueError, KeyError, OSError)):
            detail += " | " + traceback.format_exc(limit=3).replace("\n", " ")
        return ObjectResult(
            task.record.model_id, task.record.category, False, error=detail, seconds=time.perf_counter() - t0
        )


def run_inprocess(tasks: Sequence[ObjectTask]) -> Iterator[ObjectResult]:
    for task in tasks:
        yield run_task(task)


def _worker_main(task_q, result_q, lp_threads: int, warm: tuple | None = None) -> None:
    # Before the renderer starts: lavapipe spawns one raster thread per core in every process; N workers
    # on N cores each get their share instead of oversubscribing the machine.
    os.environ.setdefault("LP_NUM_THREADS", str(lp_threads))
    from opdsynth.render.warmup import reuse_freed_memory

    reuse_freed_memory()  # later objects' mesh buffers reuse the first one's pages; pictures cannot change
    if warm is not None:  # started ahead of its tasks: pay the start-up while the parent relabels and plans
        t0 = time.perf_counter()
        try:
            _renderer_of(*warm)[0].warm_up()
            result_q.put(("ready", os.getpid(), time.perf_counter() - t0))
        except Exception as e:  # noqa: BLE001 - the first task makes the renderer again and reports the error
            _WORKER_STATE.clear()
            result_q.put(("ready", os.getpid(), f"{type(e).__name__}: {e}"))
    while True:
        item = task_q.get()
        if item is None:
            return
        index, task = item
        result_q.put(("start", index))
        result_q.put(("done", index, run_task(task)))


class _Worker:
    def __init__(self, ctx, result_q, lp_threads: int, warm: tuple | None = None):
        self.task_q = ctx.Queue()
        args = (self.task_q, result_q, lp_threads, warm)
        self.proc = ctx.Process(target=_worker_main, args=args, daemon=True)
        self.proc.start()
        self.index: int | None = None
        self.started: float | None = None

    def stop(self, kill: bool = False) -> None:
        if kill:
            self.proc.kill()
        else:
            self.task_q.put(None)
        self.proc.join(timeout=30)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join()


class WorkerPool:
    """Renderer processes; started ahead of their tasks with `warm` = (RenderConfig, backgrounds dir), each makes
    its renderer and draws one empty frame while the parent is still relabelling and planning."""

    def __init__(self, workers: int, warm: tuple | None = None):
        self.ctx = mp.get_context("spawn")  # a fresh interpreter: no Vulkan state inherited through fork
        self.result_q = self.ctx.Queue()
        self.lp_threads = max(1, len(os.sched_getaffinity(0)) // max(1, workers))  # the cores we may use
        self.warm = warm
        self.workers = [self._new() for _ in range(max(1, workers))]

    def _new(self) -> _Worker:
        return _Worker(self.ctx, self.result_q, self.lp_threads, self.warm)

    def replace(self, i: int) -> None:
        self.workers[i].stop(kill=True)
        self.workers[i] = self._new()

    def release(self) -> None:
        """Tell idle workers to exit without waiting for them (the parent merges meanwhile); `close` joins."""
        for w in self.workers:
            if w.index is None and w.proc.is_alive():
                w.task_q.put(None)

    def close(self) -> None:
        for w in self.workers:
            w.stop(kill=w.index is not None)


def run_pool(
    tasks: Sequence[ObjectTask],
    workers: int,
    timeout_s: float | None = None,
    retries: int = 1,
    pool: WorkerPool | None = None,
) -> Iterator[ObjectResult]:
    """Tasks over `pool` (closed by its owner), or over a pool of min(workers, tasks) made and closed here."""
    own = pool is None
    if own:
        pool = WorkerPool(max(1, min(workers, len(tasks))))
    result_q = pool.result_q
    pending = list(range(len(tasks)))
    attempts = [0] * len(tasks)
    done = 0
    try:
        while done < len(tasks):
            for w in pool.workers:
                if w.index is None and pending:
                    w.index = pending.pop(0)
                    w.started = None
                    attempts[w.index] += 1
                    w.task_q.put((w.index, tasks[w.index]))
            try:
                msg = result_q.get(timeout=0.5)
            except queue.Empty:
                msg = None
            if msg is not None and msg[0] == "start":
                for w in pool.workers:
                    if w.index == msg[1]:
                        w.started = time.monotonic()
            elif msg is not None and msg[0] == "done":
                for w in pool.workers:
                    if w.index == msg[1]:
                        w.index, w.started = None, None
                done += 1
                yield msg[2]
            for i, w in enumerate(pool.workers):
                if w.index is None:
                    continue
                task = tasks[w.index]
                timed_out = (
                    timeout_s is not None and w.started is not None and time.monotonic() - w.started > timeout_s
                )
                died = not w.proc.is_alive()
                if not (timed_out or died):
                    continue
                pool.replace(i)
                if timed_out:
                    done += 1
                    yield ObjectResult(
                        task.record.model_id,
                        task.record.category,
                        False,
                        error=f"timed out after {timeout_s:.0f} s; the worker was stopped",
                    )
                elif attempts[w.index] <= retries:
                    pending.insert(0, w.index)
                else:
                    done += 1
                    yield ObjectResult(
                        task.record.model_id,
                        task.record.category,
                        False,
                        error=f"the worker process died (exit code {w.proc.exitcode}) "
                        f"{attempts[w.index]} times on this object",
                    )
    finally:
        if own:
            pool.close()


def run_ray(tasks: Sequence[ObjectTask], address: str | None, workers: int) -> Iterator[ObjectResult]:
    try:
        import ray
    except ImportError:
        raise RuntimeError('--executor ray needs Ray: pip install "opdsynth[ray]"') from None
    started_here = not ray.is_initialized()
    if started_here:
        kwargs = {"address": address} if address else {"num_cpus": max(1, workers), "include_dashboard": False}
        ray.init(log_to_driver=False, configure_logging=False, **kwargs)
    try:
        # One CPU per task: lavapipe would otherwise start a raster thread per core of the node in every worker.
        env = {"LP_NUM_THREADS": os.environ.get("LP_NUM_THREADS", "1")}
        remote = ray.remote(num_cpus=1, max_retries=1, runtime_env={"env_vars": env})(run_task)
        refs = {remote.remote(t): t for t in tasks}
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            for ref in ready:
                task = refs.pop(ref)
                try:
                    yield ray.get(ref)
                except ray.exceptions.RayError as e:
                    yield ObjectResult(task.record.model_id, task.record.category, False, error=f"ray: {e}")
    finally:
        if started_here:
            ray.shutdown()
