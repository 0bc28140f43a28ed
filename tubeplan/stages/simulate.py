"""The simulation of pairs: each one's closed loops from every start, here, in local processes or on Dask.

Local worker processes each build the FHOCP solver once, in their initializer, and end as soon as
their parent does, even after a ``kill -9``. On an existing Dask distributed cluster
(``--scheduler``) each thread of a worker builds its own solver; a scheduler that does not answer
within the connect timeout, or a cluster that finishes no pair within the stall timeout, ends the
run with :class:`~tubeplan.core.errors.ClusterError`.
"""
from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import logging
import multiprocessing
import os
import queue
import signal
import sys
import threading
import time
from typing import Callable, Optional

import numpy as np

from tubeplan.control.closedloop import simulate_dwell, simulate_transition
from tubeplan.control.missioncontext import MissionContext, build_context
from tubeplan.control.tube import Tube
from tubeplan.core.casadi_calls import deferred_sigint
from tubeplan.core.decimals import decimal_number
from tubeplan.core.errors import ClusterError, InputError
from tubeplan.model.mission import Mission
from tubeplan.model.settings import LoopSettings
from tubeplan.stages.pairs import PairOutcome, PairTask, from_start

__all__ = ["run_pair", "WorkerContexts", "run_local", "run_dask", "Estimate", "CONNECT_TIMEOUT", "STALL_TIMEOUT"]

log = logging.getLogger(__name__)

#: Seconds to wait for a Dask scheduler to answer (``--connect-timeout``).
CONNECT_TIMEOUT = 30.0
#: Seconds without a finished pair after which a Dask run gives up (``--stall-timeout``).
STALL_TIMEOUT = 600.0


# ---------------------------------------------------------------------------------------------
# one pair


def run_pair(ctx: MissionContext, task: PairTask) -> PairOutcome:
    """Simulate ``task`` from each of its starts; accepted only when every start is.

    A numerical failure inside the simulation rejects the pair with the error as its reason.
    """
    t0 = time.perf_counter()
    try:
        outcome = _run_pair(ctx, task)
    except (RuntimeError, ValueError, ArithmeticError) as exc:
        log.warning("%s -> %s: simulation failed: %s", task.source, task.target, exc)
        outcome = PairOutcome(task.source, task.target, False, f"simulation failed: {str(exc).splitlines()[0]}",
                              None, {}, task.key)
    return dataclasses.replace(outcome, wall_s=time.perf_counter() - t0)


def _run_pair(ctx: MissionContext, task: PairTask) -> PairOutcome:
    results = []
    for label, start in task.starts:
        if task.dwell is not None:
            res = simulate_dwell(ctx, np.array(start), task.source, task.dwell)
        else:
            res = simulate_transition(ctx, np.array(start), task.source, task.target)
        results.append((label, res))
    return _combine(task, results)


def _combine(task: PairTask, results: list) -> PairOutcome:
    failed = [(label, r) for label, r in results if not r.accepted]
    several = len(results) > 1
    if failed:
        label, r = failed[0]
        reason = from_start(task, label, r.reason)
        accepted, duration = False, None
    else:
        accepted, reason = True, "accepted"
        duration = max(r.duration for _, r in results)
    main = results[-1][1]
    stats = {label: r.stats() for label, r in results} if several else main.stats()
    if several:  # the totals the WTS's own stats add up over pairs
        stats["solves"] = sum(r.solving.solves for _, r in results)
        stats["solver_fallbacks"] = sum(r.solving.fallbacks for _, r in results)
    stats["duration_by_start"] = {label: None if r.duration is None else decimal_number(r.duration)
                                  for label, r in results} if several else None
    def halves(r, second: bool) -> tuple:
        n = r.nominal.shape[1] // 2
        return tuple(tuple(float(x) for x in p) for p in (r.nominal[:, n:] if second else r.nominal[:, :n]))

    trajectories = tuple(halves(r, False) for _, r in results)
    velocities = tuple(halves(r, True) for _, r in results) if accepted and task.velocities else ()
    solve_ms = tuple(ms for _, r in results for ms in r.solving.solve_ms)
    return PairOutcome(task.source, task.target, accepted, reason, duration, stats, task.key, trajectories,
                       velocities, solve_ms=solve_ms)


# ---------------------------------------------------------------------------------------------
# workers

class WorkerContexts:
    """The mission contexts of one worker process: one per thread, rebuilt when the mission changes.

    A FHOCP backend has memory, so each thread (of a Dask worker) keeps its own; threads build
    theirs one at a time. A local worker process builds its context once, in its initializer.
    """

    def __init__(self):
        self._local = threading.local()
        self._lock = threading.Lock()
        self.prepared: Optional[tuple] = None  # (mission, tube, settings) of a local worker

    def get(self, mission: Mission, tube: Tube, settings: LoopSettings) -> MissionContext:
        """This thread's context for ``mission``, built on first need.

        Parameters
        ----------
        mission, tube : Mission, Tube
        settings : LoopSettings

        Returns
        -------
        MissionContext
        """
        key = (mission.sha256, tube, settings)  # the tube is an argument, not read from the mission file
        if getattr(self._local, "key", None) != key:
            with self._lock:
                self._local.ctx = build_context(mission, tube, settings=settings)
            self._local.key = key
        return self._local.ctx


#: The contexts of this process when it is a worker (the pool calls module functions, which find them here).
_CONTEXTS = WorkerContexts()

#: Seconds between two looks of a local worker at its parent, where no parent-death signal exists.
PARENT_POLL = 0.5


def _die_with(parent: int) -> None:
    """End this worker process as soon as its parent ``parent`` is gone, even after a ``kill -9``.

    On Linux the kernel sends SIGKILL when the parent dies (``prctl(PR_SET_PDEATHSIG)``); elsewhere,
    and as a second line, a daemon thread looks at the parent pid (an orphan is adopted by another
    process). A worker has nothing to save: the parent writes the pair cache.
    """
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None).prctl(1, int(signal.SIGKILL))  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # the parent died before the request above
        os._exit(1)

    def watch():
        while os.getppid() == parent:
            time.sleep(PARENT_POLL)
        os._exit(1)

    threading.Thread(target=watch, name="tubeplan-parent-watch", daemon=True).start()


def _worker_init(parent: int, mission: Mission, tube: Tube, settings: LoopSettings) -> None:
    _die_with(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the pool
    _CONTEXTS.prepared = (mission, tube, settings)
    _CONTEXTS.get(mission, tube, settings)


def _worker_run(task: PairTask) -> PairOutcome:
    prepared = _CONTEXTS.prepared
    if prepared is None:
        raise RuntimeError("a worker process ran a pair before its initializer")
    return run_pair(_CONTEXTS.get(*prepared), task)


def _dask_run(mission: Mission, tube: Tube, settings: LoopSettings, task: PairTask) -> PairOutcome:
    """One pair on a Dask worker; each of the worker's threads keeps its own mission context."""
    return run_pair(_CONTEXTS.get(mission, tube, settings), task)


def run_local(n_workers, mission, tube, settings, todo, done) -> None:
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    pool = cf.ProcessPoolExecutor(max_workers=min(n_workers, len(todo)), mp_context=multiprocessing.get_context(method),
                                  initializer=_worker_init, initargs=(os.getpid(), mission, tube, settings))
    futures = [pool.submit(_worker_run, task) for task in todo]
    handled = set()
    try:
        for fut in cf.as_completed(futures):
            handled.add(fut)
            done(fut.result())
    except BaseException:
        # Ctrl-C (the workers ignore it): drop the pending pairs, let the running ones finish and
        # keep them, then stop
        for fut in futures:
            fut.cancel()
        for fut in futures:
            if fut not in handled and not fut.cancelled():
                try:
                    done(fut.result())
                except Exception:  # noqa: BLE001 - best effort while stopping
                    pass
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


# ---------------------------------------------------------------------------------------------
# the estimate


class Estimate:
    """Says, when the first pair has been simulated, how many there are and about how long they take.

    The estimate is the first pair's simulation time times the pairs to simulate, over the workers
    that run them at once: rough (pairs differ, workers share cores), hence "about".
    """

    def __init__(self, say: Optional[Callable[[str], None]], todo: int, cached: int, slots: int):
        self.say, self.todo, self.cached, self.slots = say, todo, cached, slots
        self.said = say is None or todo < 2

    def __call__(self, outcome: PairOutcome, bar=None) -> None:
        if self.said or outcome.cached:
            return
        self.said = True
        if self.say is None:
            return
        slots = max(self.slots, 1)
        seconds = outcome.wall_s * self.todo / slots
        line = (f"abstract: {self.todo} pairs to simulate ({self.cached} from cache); about {_duration(seconds)} "
                f"with {slots} worker{'s' if slots > 1 else ''}")
        if bar is None:
            self.say(line)
        else:
            with bar.external_write_mode(file=sys.stderr):
                self.say(line)


def _duration(seconds: float) -> str:
    if seconds < 10:
        return f"{seconds:.1f} s"
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


# ---------------------------------------------------------------------------------------------
# a Dask cluster


def _check_address(address: str) -> None:
    """A malformed ``--scheduler`` address raises InputError before any connection.

    Checked here because ``Client()`` on such an address fails and then hangs 20 s on exit.
    """
    from distributed.comm import get_address_host_port, parse_address
    from distributed.comm.registry import get_backend

    try:
        scheme = parse_address(address)[0]
        get_backend(scheme)
        if scheme in ("tcp", "tls"):
            get_address_host_port(address)
    except ValueError as exc:
        raise InputError(f"`scheduler`: {exc} (expected tcp://HOST:PORT)") from None


def _probe(address: str, timeout: float) -> None:
    """Connect to the scheduler once and read its greeting, all within ``timeout`` seconds.

    ``Client()`` waits forever for the greeting of a server that accepts connections and never
    answers; this probe runs in a thread of its own (with its own event loop) and gives up in time.
    """
    import asyncio

    from distributed.comm import connect
    from distributed.security import Security

    failure: list = []
    arguments = Security().get_connection_args("client")  # TLS settings of the Dask configuration, as Client's

    async def attempt():
        comm = await asyncio.wait_for(connect(address, timeout=timeout, **arguments), timeout)
        await comm.close()

    def run():
        try:
            asyncio.run(attempt())
        except BaseException as exc:  # noqa: BLE001 - reported by the caller
            failure.append(exc)

    thread = threading.Thread(target=run, name="tubeplan-scheduler-probe", daemon=True)
    thread.start()
    thread.join(timeout + 5)
    if thread.is_alive() or (failure and isinstance(failure[0], asyncio.TimeoutError)):
        raise InputError(f"`scheduler`: {address} did not answer within {timeout:g} s (`connect_timeout`)")
    if failure:
        raise InputError(f"`scheduler`: cannot connect to {address}: {_first_line(failure[0])}")


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def run_dask(address, mission, tube, settings, todo, done, *, connect_timeout: float, stall_timeout: float,
              estimate: Estimate, cached: bool) -> None:
    try:
        from distributed import Client
    except ModuleNotFoundError:
        raise InputError("`scheduler` needs Dask distributed: pip install 'tubeplan[dask]'") from None
    _check_address(address)
    _probe(address, connect_timeout)
    # Ctrl-C is held back during the client's own calls, which are bounded by a timeout: interrupted,
    # a call can leave the client unable to close (then it waits a minute at exit) or make Dask
    # print a traceback of its own. It is taken while the pairs are awaited.
    try:
        with deferred_sigint():
            client = Client(address, timeout=connect_timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError(f"`scheduler`: cannot connect to {address}: {_first_line(exc)}") from None
    futures = []
    try:
        finished: queue.Queue = queue.Queue()
        with deferred_sigint():
            estimate.slots = _threads(client, connect_timeout) or estimate.slots
            futures = [client.submit(_dask_run, mission, tube, settings, task, pure=False) for task in todo]
            for fut in futures:
                fut.add_done_callback(finished.put)
        for count in range(len(futures)):
            try:
                fut = finished.get(timeout=stall_timeout)
                with deferred_sigint():  # the future is done: its result comes at once
                    outcome = fut.result(timeout=stall_timeout)
            except (queue.Empty, TimeoutError):
                raise ClusterError(_stalled(client, stall_timeout, count, len(futures), cached)) from None
            except Exception as exc:  # noqa: BLE001 - a task that failed or a lost scheduler
                kept = _kept(cached, count)
                if isinstance(exc, cf.CancelledError):
                    raise ClusterError(f"`scheduler`: lost the connection to the scheduler; {count} of "
                                       f"{len(futures)} pairs finished{kept}") from None
                raise ClusterError(f"`scheduler`: a pair failed on the cluster ({_first_line(exc)}); {count} of "
                                   f"{len(futures)} pairs finished{kept}") from None
            done(outcome)
    except BaseException:
        try:
            with deferred_sigint():
                client.cancel(futures)
        except Exception:  # noqa: BLE001 - best effort while stopping
            pass
        raise
    finally:
        try:
            with deferred_sigint():
                client.close(timeout=min(connect_timeout, 10))
        except Exception:  # noqa: BLE001 - the scheduler may be gone
            pass


def _threads(client, timeout: float) -> Optional[int]:
    """Worker threads of the cluster now (None when the scheduler does not say)."""
    try:
        return int(sum(client.nthreads(callback_timeout=min(timeout, 10)).values()))
    except Exception:  # noqa: BLE001 - only for the estimate and the messages
        return None


def _kept(cached: bool, finished: int) -> str:
    if not finished:
        return ""
    return " (kept in the pair cache)" if cached else " (not kept: no pair cache)"


def _stalled(client, stall_timeout: float, finished: int, total: int, cached: bool) -> str:
    threads = _threads(client, 5)
    why = ("the scheduler does not answer" if threads is None else "the cluster has no workers" if threads == 0
           else f"the cluster has {threads} worker threads")
    return (f"`scheduler`: no pair finished in {stall_timeout:g} s (`stall_timeout`); {why}; "
            f"{finished} of {total} pairs finished{_kept(cached, finished)}")
