"""Run tasks (objects or scenes: batch/tasks.py) in this process, in a pool of renderer processes, or on Ray.

Every executor yields one TaskResult per task, in completion order; output files do not depend on that order.
Pool workers keep one renderer across tasks of the same renderer spec, each behind a pipe of its own (a worker that dies breaks its own
channel, never another's). A task that runs past its timeout gets its worker killed and is reported; a worker
that dies (the renderer can crash natively) is replaced and its task retried (once by default). Workers ignore
Ctrl-C (the parent stops them) and die with the parent, however it ends.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import pickle
import threading
import time
from collections import deque
from collections.abc import Iterator, Sequence
from multiprocessing.connection import wait

from opdsynth.batch.staging import remove_leftovers
from opdsynth.batch.tasks import Task, close_process_renderer, failed, process_renderer, run_task
from opdsynth.children import live_as_child, start_child, watch_parent
from opdsynth.dataset.runs import TaskResult

STARTUP_S = 300.0  # a renderer process not started (SAPIEN, Vulkan, a first frame) in this long is stuck
_FAILED_STARTS = 10  # this many deaths in a row before any "ready" (at least two a worker): stop replacing


def run_inprocess(tasks: Sequence[Task]) -> Iterator[TaskResult]:
    """Every task in this process with one renderer per spec, closed at the end."""
    try:
        for task in tasks:
            yield run_task(task)
    finally:
        close_process_renderer()


def _worker_main(conn, parent_pid: int, lp_threads: int, warm, die_with_parent: bool) -> None:
    live_as_child(parent_pid, die_with_parent)
    # Before the renderer starts: lavapipe spawns one raster thread per core in every process; N workers
    # on N cores each get their share instead of oversubscribing the machine.
    os.environ.setdefault("LP_NUM_THREADS", str(lp_threads))
    from opdsynth.render.warmup import reuse_freed_memory

    reuse_freed_memory()  # later objects' mesh buffers reuse the first one's pages; pictures cannot change
    watch_parent(parent_pid)  # a thread: started after reuse_freed_memory, which wants to be first
    warmed: float | str | None = None
    if warm is not None:  # started ahead of its tasks: pay the start-up while the parent relabels and plans
        t0 = time.perf_counter()
        try:
            process_renderer(warm).warm_up()
            warmed = time.perf_counter() - t0
        except Exception as e:  # noqa: BLE001 - the first task makes the renderer again and reports the error
            close_process_renderer()
            warmed = f"{type(e).__name__}: {e}"
    try:
        conn.send(("ready", os.getpid(), warmed))
        while (item := conn.recv()) is not None:
            index, task = item
            conn.send(("start", index))  # from here a death costs this task an attempt
            conn.send(("done", index, run_task(task)))
    except (EOFError, OSError):
        pass  # the parent is gone or has closed this channel: nothing is left to do


class _Worker:
    """One renderer process and its own duplex pipe. No lock is shared with any other worker, so a process
    that dies at any moment breaks this channel and nothing else (EOF or an error on receive: its death)."""

    def __init__(self, ctx, lp_threads: int, warm=None):
        self.conn, child_end = ctx.Pipe(duplex=True)
        main = threading.current_thread() is threading.main_thread()
        args = (child_end, os.getpid(), lp_threads, warm, main)
        self.proc = ctx.Process(target=_worker_main, args=args, daemon=True)
        try:
            start_child(self.proc)
        except BaseException:  # a signal held back while it started: this worker is not in any pool yet
            if self.proc.pid is not None:
                self.proc.kill()
                self.proc.join()
            raise
        child_end.close()  # the child's copy is then the only one: its death is EOF here
        self.born = time.monotonic()
        self.ready = False  # it said "ready": started (and warmed up, if asked), waiting for a task
        self.ready_at = 0.0  # monotonic time of that
        self.warm_up: float | str | None = None  # seconds its warm-up took, or the error
        self.index: int | None = None  # the task it holds
        self.task: Task | None = None
        self.handed = 0.0  # monotonic time the task was handed over: its timeout counts from here (or "ready")
        self.started = False  # it said it began the task: from then on a death costs the task an attempt
        self.dead = False

    def hand(self, index: int, task: Task) -> None:
        self.index, self.task, self.handed, self.started = index, task, time.monotonic(), False
        try:
            self.conn.send((index, task))
        except OSError:
            pass  # it has just died: its sentinel says so at the next wait, and the task goes back

    def free(self) -> None:
        self.index, self.task, self.started = None, None, False

    def stop(self, kill: bool = False) -> None:
        """Kill it, or ask it to exit (it is idle); wait for it and remove what a killed task left."""
        if self.dead:
            return
        if not kill:
            try:
                self.conn.send(None)
            except OSError:
                kill = True
        if kill:
            self.proc.kill()
        self.proc.join(timeout=30)
        if self.proc.is_alive():  # asked to exit and did not, or stuck in the kernel: never wait for good
            self.proc.kill()
            self.proc.join(timeout=30)
        self.conn.close()
        self.dead = True
        if self.task is not None:
            remove_leftovers(self.task.out_root, self.task.task_id, self.proc.pid)


class WorkerPool:
    """Renderer processes; started ahead of their tasks with `warm` (a task's renderer spec), each makes that
    renderer and draws one empty frame while the parent is still relabelling and planning."""

    def __init__(self, workers: int, warm=None):
        self.ctx = mp.get_context("spawn")  # a fresh interpreter: no Vulkan state inherited through fork
        self.lp_threads = max(1, len(os.sched_getaffinity(0)) // max(1, workers))  # the cores we may use
        self.warm = warm
        self.workers: list[_Worker] = []
        try:
            for _ in range(max(1, workers)):
                self.workers.append(self._new())
        except BaseException:  # Ctrl-C while starting them: none is left behind
            self.close()
            raise

    def _new(self) -> _Worker:
        return _Worker(self.ctx, self.lp_threads, self.warm)

    def refill(self, wanted: int) -> None:
        """Replace dead workers, as many as `wanted` tasks need beyond the live workers that hold none."""
        wanted -= sum(not w.dead and w.index is None for w in self.workers)
        for i, w in enumerate(self.workers):
            if wanted > 0 and w.dead:
                self.workers[i] = self._new()
                wanted -= 1

    def events(self, timeout: float) -> list[tuple[_Worker, tuple]]:
        """Wait up to `timeout` s for any worker; its messages ("ready", pid, warm-up), ("start", index),
        ("done", index, result), and ("died", exit code) once when its process ended or its channel broke."""
        live = [w for w in self.workers if not w.dead]
        ready = set(wait([w.conn for w in live] + [w.proc.sentinel for w in live], timeout))
        out = []
        for w in live:
            if w.conn not in ready and w.proc.sentinel not in ready:
                continue
            broken = False
            try:
                while w.conn.poll():  # a dead process's last messages are still in the pipe: read them first
                    msg = w.conn.recv()
                    if msg[0] == "ready":
                        w.ready, w.ready_at, w.warm_up = True, time.monotonic(), msg[2]
                    out.append((w, msg))
            except (EOFError, OSError, pickle.UnpicklingError):
                broken = True  # EOF, or a message cut short by its death
            if broken or w.proc.sentinel in ready:
                w.stop(kill=True)  # and removes what its task left; the caller still reads w.task
                out.append((w, ("died", w.proc.exitcode)))
        return out

    def wait_ready(self, timeout: float) -> list[tuple[int, float | str | None]]:
        """Before any task: wait until every live worker has started; (pid, warm-up seconds or error) of each."""
        deadline = time.monotonic() + timeout
        while any(not (w.ready or w.dead) for w in self.workers) and time.monotonic() < deadline:
            self.events(min(1.0, max(0.0, deadline - time.monotonic())))
        return [(w.proc.pid, w.warm_up) for w in self.workers if w.ready]

    def release(self) -> None:
        """Tell idle workers to exit without waiting for them (the parent merges meanwhile); `close` joins."""
        for w in self.workers:
            if not w.dead and w.ready and w.index is None:
                try:
                    w.conn.send(None)
                except OSError:
                    pass  # it has just died: close() joins it all the same, and it held no task

    def close(self) -> None:
        """Stop every worker: an idle one exits, one that holds a task or is still starting is killed."""
        for w in self.workers:
            w.stop(kill=not w.ready or w.index is not None)


def run_pool(
    tasks: Sequence[Task],
    workers: int,
    timeout_s: float | None = None,
    retries: int = 1,
    pool: WorkerPool | None = None,
) -> Iterator[TaskResult]:
    """Tasks over `pool` (closed by its owner), or over a pool of min(workers, tasks) made and closed here.

    A task's timeout counts from its hand-over to the worker, or from the worker's "ready" if it was still
    starting (that start-up has its own bound, STARTUP_S). A worker that dies costs an attempt of the task it
    had begun: the task is tried `retries` more times, then reported. A death before a worker begins a task
    (starting, warming up, idle, or with the task not yet read) costs no task anything.
    """
    own = pool is None
    if own:
        pool = WorkerPool(max(1, min(workers, len(tasks))))
    pending = deque(range(len(tasks)))
    attempts = [0] * len(tasks)
    left = len(tasks)
    failed_starts = 0  # deaths before "ready" with none ready between: a renderer that cannot start at all

    def lost(w: _Worker, exit_code: int | None) -> TaskResult | None:
        """After the death of `w`: its task back in line, or reported once it has used its attempts."""
        nonlocal failed_starts, left
        failed_starts += not w.ready
        index, task, started = w.index, w.task, w.started
        w.free()
        if index is None:
            return None
        if not started or attempts[index] <= retries:
            pending.appendleft(index)
            return None
        left -= 1
        return failed(
            task, f"the worker process died (exit code {exit_code}) {attempts[index]} times on this object"
        )

    try:
        while left:
            if failed_starts < max(_FAILED_STARTS, 2 * len(pool.workers)):
                pool.refill(len(pending))
            elif pending and all(w.dead for w in pool.workers):
                why = f"the renderer processes died {failed_starts} times in a row before they were ready"
                while pending:
                    left -= 1
                    yield failed(tasks[pending.popleft()], f"{why}; `opdsynth doctor` checks the renderer")
                continue
            for w in pool.workers:
                if pending and not w.dead and w.index is None:  # one each, ready or still starting
                    i = pending.popleft()
                    w.hand(i, tasks[i])
            for w, msg in pool.events(0.5):
                if msg[0] == "ready":
                    failed_starts = 0
                elif msg[0] == "start" and msg[1] == w.index:
                    w.started = True
                    attempts[w.index] += 1
                elif msg[0] == "done" and msg[1] == w.index:
                    w.free()
                    left -= 1
                    yield msg[2]
                elif msg[0] == "died" and (result := lost(w, msg[1])) is not None:
                    yield result
            now = time.monotonic()
            for w in pool.workers:
                if w.dead:
                    continue
                if w.ready and w.index is not None and timeout_s is not None:
                    if now - max(w.handed, w.ready_at) > timeout_s:
                        task = w.task
                        w.stop(kill=True)
                        w.free()
                        left -= 1
                        yield failed(task, f"timed out after {timeout_s:.0f} s; the worker was stopped")
                elif not w.ready and now - w.born > STARTUP_S:
                    w.stop(kill=True)
                    if (result := lost(w, w.proc.exitcode)) is not None:
                        yield result
    finally:
        if own:
            pool.close()


def run_ray(tasks: Sequence[Task], address: str | None, workers: int) -> Iterator[TaskResult]:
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
                    yield failed(task, f"ray: {e}")
    finally:
        if started_here:
            ray.shutdown()
