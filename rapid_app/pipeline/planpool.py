"""Map planning ahead of the fleet in worker processes (``generate.plan_workers``).

Planning a map (scene, privileged ESDF, 5-10 start-goal pairs, topological classes,
guided kinodynamic A* and B-spline refinement per class) is host Python and takes
seconds to tens of seconds a map (docs/planner.md), while a GPU flies a fleet of maps'
episodes in about the same time. The pool plans the next maps while the current fleet
flies: ``workers`` spawned processes, each planning whole maps on the CPU (no CUDA
context: the planner is host code), results consumed in work-plan order. A plan does
not depend on the worker count (plan_map always plans on the CPU), so a dataset is the
same with any ``plan_workers``; the flight's privileged map is rebuilt on the run's
device from the plan's scene (milliseconds on a GPU).

``workers = 0`` plans in the calling process, when asked (no prefetch). Spawned, not
forked: a forked child of a process that has initialised CUDA or Warp's threads is not
safe. A worker dies with its parent (a killed generate leaves no planning orphans).
"""

from __future__ import annotations

import os
from collections import OrderedDict


def default_workers() -> int:
    """generate.plan_workers = -1: one fewer than the cores (the flight keeps one), at most 8."""
    return max(1, min(8, (os.cpu_count() or 2) - 1))


def _exit_with_parent():
    """A killed generate must not leave workers planning orphaned maps: on Linux the
    kernel kills this process with its parent (PR_SET_PDEATHSIG); elsewhere, and as a
    backstop, a thread exits when the parent process is gone."""
    import signal
    import sys
    import threading
    import time

    parent = os.getppid()
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
        except OSError:
            pass
    if os.getppid() != parent:  # died before the call above took effect
        os._exit(1)

    def watch():
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


def _init_worker():
    _exit_with_parent()
    # Before Warp is imported in this process: no GPU context per planning worker.
    os.environ["CUDA_VISIBLE_DEVICES"] = ""
    import warp as wp

    wp.config.quiet = True


def _plan_job(job, cfg):
    from .loop import plan_map

    return plan_map(job, cfg, device=None, log=lambda m: None)


class MapPlanner:
    """plans(jobs) -> MapPlans in order, with the flight's map on ``device``; prefetch(jobs)
    queues maps to plan ahead (workers > 0), and plans() plans in this process too while
    it waits. Use as a context manager (close() cancels
    what is queued and stops the workers)."""

    def __init__(self, cfg, device: str, workers: int):
        self.cfg, self.device = cfg, device
        self.workers = default_workers() if workers < 0 else int(workers)
        self._pool = None
        self._futures: OrderedDict = OrderedDict()  # job.index -> Future
        if self.workers > 0:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"),
                                             initializer=_init_worker)

    def prefetch(self, jobs) -> None:
        if self._pool is None:
            return
        for job in jobs:
            if job.index not in self._futures:
                self._futures[job.index] = self._pool.submit(_plan_job, job, self.cfg)

    def plan(self, job):
        from .loop import attach_map, plan_map

        if self._pool is None:
            return plan_map(job, self.cfg, device=self.device, log=lambda m: None)
        self.prefetch([job])
        plan = self._futures.pop(job.index).result()
        return attach_map(plan, self.cfg, self.device)

    def plans(self, jobs) -> list:
        """MapPlans of ``jobs`` (one fleet's maps) in order. While the workers take the
        queued maps from the front, this process plans from the back those no worker has
        started (a cancelled future), so no core waits idle while the fleet is planned."""
        from .loop import plan_map

        if self._pool is None:
            return [self.plan(job) for job in jobs]
        self.prefetch(jobs)
        done = {}
        for job in reversed(jobs):
            fut = self._futures.get(job.index)
            if fut is not None and fut.cancel():
                del self._futures[job.index]
                done[job.index] = plan_map(job, self.cfg, device=self.device, log=lambda m: None)
        return [done[job.index] if job.index in done else self.plan(job) for job in jobs]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
        self._futures.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
