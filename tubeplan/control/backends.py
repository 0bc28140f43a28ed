"""The FHOCP's solver backends: IPOPT, fatrop (compiled or not), the fallback from one to the other.

A backend (:class:`FhocpBackend`: :class:`IpoptBackend`, :class:`FatropBackend`, compiled or not, and
the composition :class:`Fallback`) solves the :class:`~tubeplan.control.fhocp.FhocpNlp` from a state
with a warm start and shifts a solution into the next warm start. :func:`build_backend` makes the
backend a :class:`~tubeplan.model.settings.SolverOptions` names; the compiled fatrop solvers are kept
on disk by :mod:`tubeplan.control.solvercache`.
"""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Optional, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from tubeplan.control.fhocp import FhocpNlp, FhocpResult, OcpData, WarmStart
from tubeplan.control.solvercache import PendingCompile, compiled_solver, have_compiler, solver_cache_dir
from tubeplan.core.casadi_calls import BufferedFunction, deferred_sigint
from tubeplan.model.settings import BACKENDS, SolverOptions

__all__ = [
    "FhocpBackend",
    "IpoptBackend",
    "FatropBackend",
    "Fallback",
    "build_backend",
    "SOLVERS",
]

log = logging.getLogger(__name__)

#: The backend names (``nmpc.solver``).
SOLVERS = BACKENDS

#: IPOPT's linear solver MUMPS keeps global state: threads of one process solve with IPOPT one at a time.
_IPOPT_LOCK = threading.Lock()


@runtime_checkable
class FhocpBackend(Protocol):
    """What the closed loop needs of an FHOCP solver (built by :func:`build_backend`, or a test's fake).

    ``solve`` solves the FHOCP from the state ``x0`` towards ``target`` with the regions
    ``obstacles`` (mask or indices, see :meth:`FhocpNlp.params`), from ``warm`` (None: a cold
    start) and returns a result, failed or not; ``shift`` makes the warm start of the next solve
    from a result. ``compiled`` says whether the solver runs compiled code.
    """

    name: str
    compiled: bool

    def solve(self, x0, target, u_ref, P, obstacles, warm: Optional[WarmStart] = None) -> FhocpResult: ...

    def shift(self, result: FhocpResult, x0) -> WarmStart: ...


class _NlpBackend:
    """A backend made of one CasADi NLP solver over a :class:`FhocpNlp`."""

    name = ""
    compiled = False

    def __init__(self, nlp: FhocpNlp, options: SolverOptions):
        self.nlp = nlp
        self.options = options

    def solve(self, x0, target, u_ref, P, obstacles, warm: Optional[WarmStart] = None) -> FhocpResult:
        """Solve once from ``x0`` (see :class:`FhocpBackend`)."""
        p = self.nlp.params(x0, target, u_ref, P, obstacles)
        return self.solve_nlp(p, warm if warm is not None else self.nlp.cold_start(x0, u_ref))

    def shift(self, result: FhocpResult, x0) -> WarmStart:
        """The warm start of the next solve (see :meth:`FhocpNlp.shift`)."""
        return self.nlp.shift(result, x0)

    def solve_nlp(self, p: np.ndarray, start: WarmStart) -> FhocpResult:
        """Solve the NLP with parameters ``p`` from ``start``."""
        nlp = self.nlp
        args = {"x0": start.w, "p": p, "lbx": nlp.lbw, "ubx": nlp.ubw, "lbg": nlp.lbg, "ubg": nlp.ubg}
        t0 = time.perf_counter()
        out, stats = self._call(args, start)
        ms = (time.perf_counter() - t0) * 1e3
        w = np.array(out["x"], float).ravel()
        g = np.array(out["g"], float).ravel()
        finite = bool(np.all(np.isfinite(w)))
        viol = nlp.violation(w, g) if finite else float("inf")
        ok = bool(stats.get("success", False)) and finite and viol <= self.options.max_violation
        x, u, s = nlp.unpack(w)
        return FhocpResult(ok, str(stats.get("return_status", "unknown")), x, u, float(np.asarray(out["f"]).ravel()[0]),
                           s, max(int(stats.get("iter_count", -1)), 0), ms, self.name, False,
                           viol if np.isfinite(viol) else float("inf"),
                           np.array(out["lam_g"], float).ravel(), np.array(out["lam_x"], float).ravel())

    def _call(self, args: dict, start: WarmStart) -> tuple:
        raise NotImplementedError


class IpoptBackend(_NlpBackend):
    """IPOPT (robust, exact Hessians), warm-started from the shifted primal-dual solution; built on first use."""

    name = "ipopt"

    def __init__(self, nlp: FhocpNlp, options: SolverOptions, fallback: bool = False):
        super().__init__(nlp, options)
        self.fallback = fallback  # behind fatrop: SolverOptions.fallback_max_iter applies
        self._solver: Optional[ca.Function] = None

    def _call(self, args: dict, start: WarmStart) -> tuple:
        if self._solver is None:
            opts: dict = {"print_time": False, "expand": True, "ipopt": self.options.ipopt_options(self.fallback),
                    "error_on_fail": False}
            with deferred_sigint():
                self._solver = ca.nlpsol("fhocp_ipopt", "ipopt", self.nlp.nlp, opts)
        solver = self._solver
        if start.lam_g is not None:
            args["lam_g0"], args["lam_x0"] = start.lam_g, start.lam_x
        with _IPOPT_LOCK, deferred_sigint():
            raw = solver(**args)
            out = {k: np.array(v).ravel() for k, v in raw.items()}
        return out, solver.stats()


class FatropBackend(_NlpBackend):
    """fatrop, the structure-exploiting interior-point solver bundled with CasADi; compiled to C when it can be.

    With ``options.compile`` and a C compiler, the problem functions are compiled once per problem
    and cached on disk under ``cache_dir`` (keyed by a hash of the problem, the options and the
    compiler flags). Raises ``RuntimeError`` when fatrop does not recognise the problem's structure.
    Duals of a warm start are not used.

    The compile takes seconds. With ``background``, and whenever another process is already
    compiling the same problem, the backend solves with the uncompiled solver meanwhile and
    switches to the compiled one as soon as it is on disk (:attr:`compiled` says which one runs;
    :meth:`finish_compile` waits for it). Both solve with the same arithmetic: on the recorded
    FHOCPs of ``missions/paper-feasible.yaml`` their iterates agree to the last bit, so a pair's
    result does not depend on when the switch happens.
    """

    name = "fatrop"

    def __init__(self, nlp: FhocpNlp, options: SolverOptions, cache_dir: Optional[Path] = None,
                 background: bool = False):
        super().__init__(nlp, options)
        self.cache_dir = Path(cache_dir) if cache_dir is not None else solver_cache_dir()
        self._pending: Optional[PendingCompile] = None
        opts = self._solver_options()
        solver = None
        if options.compile and have_compiler():
            solver, self._pending = compiled_solver(nlp.nlp, opts, tuple(options.jit_flags), self.cache_dir,
                                                    background)
        self.compiled = solver is not None
        if solver is None:
            with deferred_sigint():
                solver = ca.nlpsol("fhocp_fatrop", "fatrop", nlp.nlp, opts)
        self._solver = BufferedFunction(solver)

    def _solver_options(self) -> dict:
        return {"print_time": False, "expand": True, "structure_detection": "auto",
                "equality": [bool(a == b) for a, b in zip(self.nlp.lbg, self.nlp.ubg)],
                "fatrop": self.options.fatrop_options(), "error_on_fail": False}

    def _call(self, args: dict, start: WarmStart) -> tuple:
        if self._pending is not None:
            self._adopt(wait=False)
        return self._solver(**args), self._solver.stats()

    def last_stats(self) -> dict:
        """CasADi's statistics of the last solve, fatrop's own (its clock, its iterations) under ``fatrop``."""
        return self._solver.stats()

    def finish_compile(self) -> bool:
        """Wait for a compile under way (this process's or another's) and switch to it; whether compiled."""
        if self._pending is not None:
            self._adopt(wait=True)
        return self.compiled

    def _adopt(self, wait: bool) -> None:
        pending = self._pending
        if pending is None:
            return
        solver = pending.result(wait)
        if solver is None:  # not yet
            return
        self._pending = None
        if solver is not False:
            self._solver = BufferedFunction(solver)
            self.compiled = True


class Fallback:
    """``primary``, and ``secondary`` from the same start (without duals) whenever ``primary`` fails.

    The result of a fallback says so (``fallback``), names the solver that gave it, and counts the
    iterations and time of both. Both backends must share one :class:`FhocpNlp`.

    Parameters
    ----------
    primary, secondary : backend
        Backends with ``solve_nlp`` (:class:`IpoptBackend`, :class:`FatropBackend`, a Fallback).
    """

    def __init__(self, primary, secondary):
        if primary.nlp is not secondary.nlp:
            raise ValueError("the backends of a Fallback must solve the same NLP")
        self.primary, self.secondary = primary, secondary
        self.nlp = primary.nlp

    @property
    def name(self) -> str:
        return self.primary.name

    @property
    def compiled(self) -> bool:
        return self.primary.compiled

    def solve(self, x0, target, u_ref, P, obstacles, warm: Optional[WarmStart] = None) -> FhocpResult:
        """Solve once from ``x0`` (see :class:`FhocpBackend`)."""
        p = self.nlp.params(x0, target, u_ref, P, obstacles)
        return self.solve_nlp(p, warm if warm is not None else self.nlp.cold_start(x0, u_ref))

    def shift(self, result: FhocpResult, x0) -> WarmStart:
        """The warm start of the next solve (see :meth:`FhocpNlp.shift`)."""
        return self.nlp.shift(result, x0)

    def finish_compile(self) -> bool:
        """Wait for the primary's compile under way, if any (see :meth:`FatropBackend.finish_compile`)."""
        finish = getattr(self.primary, "finish_compile", None)
        return finish() if finish is not None else self.compiled

    def solve_nlp(self, p: np.ndarray, start: WarmStart) -> FhocpResult:
        """Solve with ``primary``; if that fails, with ``secondary`` from the same primal start."""
        first = self.primary.solve_nlp(p, start)
        if first.success:
            return first
        log.debug("%s failed (%s); falling back to %s", self.primary.name, first.status, self.secondary.name)
        second = self.secondary.solve_nlp(p, start.primal())
        return replace(second, fallback=True, iterations=first.iterations + second.iterations,
                       solve_ms=first.solve_ms + second.solve_ms)


def build_backend(data: OcpData, options: SolverOptions = SolverOptions(), cache_dir: Optional[Path] = None,
                  *, background: bool = False):
    """The FHOCP backend ``options.backend`` names, built for ``data``.

    ``ipopt``: :class:`IpoptBackend`. ``auto`` and ``fatrop``: ``Fallback(fatrop, ipopt)``, fatrop
    compiled when ``options.compile`` and a C compiler allow; IPOPT alone when fatrop does not
    recognise the problem's structure.

    Measured on closed loops of this problem (2 shared cores; median time per solve): IPOPT built
    once with parameters, warm start and its options, about 4.6 ms; fatrop uncompiled 1.7 ms;
    fatrop compiled 0.9-1.0 ms, with about one fallback per thousand solves; ``sqpmethod`` with
    ``qrqp`` 7.3 ms and 29 % failures on a recorded sequence of these problems. Hence fatrop,
    compiled when possible, with IPOPT behind it.

    Parameters
    ----------
    data : OcpData
        The problem.
    options : SolverOptions
        Which backend (None counts as ``auto``) and its options.
    cache_dir : path, optional
        Where compiled solvers are kept (default: the user's cache, ``TUBEPLAN_CACHE`` moves it).
    background : bool
        Compile (when the solver is not in the cache) while solving uncompiled, see
        :class:`FatropBackend`.

    Returns
    -------
    FhocpBackend
    """
    name = options.backend or "auto"
    if name not in BACKENDS:
        raise ValueError(f"unknown FHOCP backend {name!r} (one of {', '.join(BACKENDS)})")
    nlp = FhocpNlp(data)
    if name == "ipopt":
        return IpoptBackend(nlp, options)
    try:
        fatrop = FatropBackend(nlp, options, cache_dir, background=background)
    except RuntimeError as exc:  # structure not recognised: IPOPT only
        log.info("fatrop unavailable for this problem (%s); using IPOPT", exc)
        return IpoptBackend(nlp, options)
    return Fallback(fatrop, IpoptBackend(nlp, options, fallback=True))
