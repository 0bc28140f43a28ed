"""The tube: the set around the nominal trajectory that the real robot provably stays in.

Three constructions share one :class:`Tube`:

- ``lmi`` (:mod:`tubeplan.control.lmi`): a quadratic incremental Lyapunov function ``delta^T M delta <= c^2``
  and a gain matrix ``K``, certified by LMIs at the vertices of a rigorous interval enclosure of the
  Jacobians of ``f`` over workspace x velocity box x input box (:mod:`tubeplan.control.enclosure`).
- ``lemma``: Lemma 1 of the paper (:mod:`tubeplan.control.lemma1`), with the scalar feedback
  ``-k (e - e_bar) - k (v - v_bar)``.
- ``given``: radii stated in the mission, with the same scalar feedback; nothing certifies them.

``mode: auto`` (the default) takes the LMI tube when it is certified, else Lemma 1's, else the less
conservative of the two with the reasons neither is certified. A tube is ``certified`` only when it
has a certificate and every premise of it is proven; a premise estimated by sampling is not a proof.
Every tube carries its gain matrix (``kappa = K delta``), its radii and its per-input tightening.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Optional, Union

import numpy as np

from tubeplan.control.enclosure import Enclosure, entry_name, jacobian_enclosure
from tubeplan.control.lemma1 import (
    JacobianBounds,
    best_k_for_rho,
    best_rho_for_k,
    enclosure_bounds,
    estimate_bounds,
    lemma1_alphas,
    lemma1_k_min,
    lemma1_radii,
    optimal_gains,
)
from tubeplan.control.lmi import LmiResult, synthesize_cached
from tubeplan.core.decimals import finite_or_none
from tubeplan.model.mission import AUTO, Auto, Box, Mission

__all__ = [
    "Tube",
    "Premise",
    "mission_enclosure",
    "lmi_tube",
    "lemma_tube",
    "TubeAdvice",
    "tube_advice",
    "scalar_gain",
    "domain_of",
    "TightenedSets",
    "compute_tube",
    "tightened_sets",
]

#: The LMI tube's level is this much above the invariant level c = d~/lambda (a fraction of c).
ENTRY_MARGIN = 0.01


@dataclass(frozen=True)
class Premise:
    """One fact a certificate rests on, and whether it is proven or only estimated or stated."""

    statement: str
    proven: bool
    basis: str

    def to_dict(self) -> dict:
        return {"statement": self.statement, "proven": self.proven, "basis": self.basis}


@dataclass(frozen=True)
class Tube:
    """The tube used by the controller: its feedback, its size, and what certifies it.

    ``gain`` is the matrix ``K`` (n rows of 2n) of the ancillary feedback ``kappa = K delta`` with
    ``delta = (chi - chi_bar, v - v_bar)``; ``tightening`` says how far each input bound moves
    inward. ``certificate`` is ``"lmi"``, ``"lemma1"`` or None (a ``given`` tube, or no certificate
    found); ``metric`` (M), ``rate`` (lambda) and ``level`` (c) are the LMI certificate's.
    """

    mode: str
    gain: tuple
    e_radius: float
    v_radius: float
    tightening: tuple
    disturbance_bound: float
    certificate: Optional[str] = None
    premises: tuple = ()
    k: Optional[float] = None
    rho: Optional[float] = None
    L: Optional[float] = None
    J_lower: Optional[float] = None
    alpha1: Optional[float] = None
    alpha2: Optional[float] = None
    metric: Optional[tuple] = None
    rate: Optional[float] = None
    level: Optional[float] = None
    method: Optional[str] = None  # of the LMI certificate: "vertices" or "norm-bounded"
    residual: Optional[float] = None
    enclosure: Optional[Enclosure] = None
    L_estimated: bool = False
    J_estimated: bool = False
    samples: int = 0
    notes: tuple = ()
    #: why the tube is not certified (empty when it is)
    problems: tuple = ()
    #: the level is ``(1 + entry_margin)`` times the invariant level ``d~/lambda``: room for the
    #: offset at which a transition's nominal ends from rest at its target's centre (docs/method.md)
    entry_margin: float = 0.0

    @property
    def certified(self) -> bool:
        """A certificate whose every premise is proven."""
        return self.certificate is not None and not self.problems and all(p.proven for p in self.premises)

    @property
    def input_tightening(self) -> float:
        """The largest per-input tightening (``k (e_radius + v_radius)`` for the scalar feedback)."""
        return max(self.tightening) if self.tightening else math.inf

    @property
    def gain_norm(self) -> float:
        """``|K|_2``."""
        K = np.asarray(self.gain, float)
        return float(np.linalg.norm(K, 2)) if K.size and np.all(np.isfinite(K)) else math.inf

    @property
    def finite(self) -> bool:
        """Whether the radii, tightening and gain are all finite (a tube one can pose an FHOCP with)."""
        values = [self.e_radius, self.v_radius, *self.tightening, *np.ravel(self.gain)]
        return bool(values) and all(math.isfinite(x) for x in values)

    def ratio(self, delta) -> np.ndarray:
        """How full the tube is at each error ``delta`` (rows of 2n): 1 on its boundary.

        ``delta^T M delta / c^2`` for an LMI tube; ``max(|e|/e_radius, |e_v|/v_radius)^2`` otherwise.
        """
        delta = np.atleast_2d(np.asarray(delta, float))
        n = delta.shape[1] // 2
        if self.metric is not None:
            assert self.level is not None, "an LMI tube has its level c"
            M = np.asarray(self.metric, float)
            return np.einsum("ij,jk,ik->i", delta, M, delta) / self.level ** 2
        return self.box_ratio(np.linalg.norm(delta[:, :n], axis=1), np.linalg.norm(delta[:, n:], axis=1))

    def box_ratio(self, e, v):
        """How full a tube without a metric is at position and velocity deviations ``e`` and ``v``.

        ``max(e/e_radius, v/v_radius)^2``, with ``0/0`` read as 0. Monotone in both, so the largest
        ratio over substeps is the ratio of the largest deviations.
        """
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            r = np.nan_to_num(np.maximum(np.divide(e, self.e_radius), np.divide(v, self.v_radius)),
                              nan=0.0, posinf=math.inf)
            return r * r  # not ** 2: a numpy scalar's power and an array's square may differ in the last bit

    def push_metric(self) -> np.ndarray:
        """The quadratic form whose growth an adversary maximises: ``M / c^2``, or the radii's box."""
        if self.metric is not None:
            assert self.level is not None, "an LMI tube has its level c"
            return np.asarray(self.metric, float) / self.level ** 2
        n = len(self.tightening)
        return np.diag([1 / self.e_radius ** 2] * n + [1 / self.v_radius ** 2] * n)

    @property
    def guarantee_scope(self) -> str:
        return "all admissible disturbances" if self.certified else "the simulated disturbance only"

    def to_dict(self) -> dict:
        num = finite_or_none

        def rows(a):
            return None if a is None else [[num(x) for x in r] for r in a]

        out = {
            "mode": self.mode, "certified": self.certified, "certificate": self.certificate,
            "gain": rows(self.gain), "gain_norm": num(self.gain_norm),
            "e_radius": num(self.e_radius), "v_radius": num(self.v_radius),
            "tightening": [num(x) for x in self.tightening], "input_tightening": num(self.input_tightening),
            "disturbance_bound": self.disturbance_bound,
            "premises": [p.to_dict() for p in self.premises],
            "k": num(self.k), "rho": num(self.rho), "L": num(self.L), "J_lower": num(self.J_lower),
            "alpha1": num(self.alpha1), "alpha2": num(self.alpha2),
            "M": rows(self.metric), "lambda": num(self.rate), "c": num(self.level),
            "method": self.method, "residual": num(self.residual),
            "L_estimated": self.L_estimated, "J_estimated": self.J_estimated, "samples": self.samples,
            "notes": list(self.notes), "problems": list(self.problems),
        }
        if self.enclosure is not None:
            out["enclosure"] = enclosure_dict(self.enclosure)
        return out


def enclosure_dict(enc: Enclosure) -> dict:
    """The enclosure for a report: domain, every non-zero entry's interval, the vertex count."""
    num = finite_or_none
    entries = []
    n = len(enc.lo)
    for i in range(n):
        for j in range(3 * n):
            lo, hi = enc.lo[i][j], enc.hi[i][j]
            if lo == 0.0 and hi == 0.0:
                continue
            entries.append({"row": i, "column": j, "interval": [num(lo), num(hi)], "constant": lo == hi})
    varying = sum(not e["constant"] for e in entries)
    return {"domain": {"lower": [num(x) for x in enc.lower], "upper": [num(x) for x in enc.upper]},
            "columns": "df_i/dchi (n), df_i/dv (n), df_i/du (n)", "entries": entries,
            "varying_entries": varying, "vertices": 2 ** varying, "boxes": enc.boxes}


def scalar_gain(k: float, n: int) -> tuple:
    """``K = -k [I I]``: the paper's feedback ``-k (e - e_bar) - k (v - v_bar)`` as a matrix."""
    return tuple(tuple(-float(k) if j in (i, n + i) else 0.0 for j in range(2 * n)) for i in range(n))


# ------------------------------------------------------------------------------------------------
# The tube


#: Sub-boxes the interval enclosure may evaluate per component of f.
ENCLOSURE_BUDGET = 4096


def domain_of(mission: Mission) -> tuple:
    """``(lower, upper)`` of workspace x velocity box x input box: where the enclosure must hold."""
    boxes = [mission.workspace, mission.velocity, mission.input]
    return (tuple(float(x) for b in boxes for x in b.lower), tuple(float(x) for b in boxes for x in b.upper))


@functools.lru_cache(maxsize=32)
def _enclosure(dynamics, lower: tuple, upper: tuple, budget: int) -> Enclosure:
    return jacobian_enclosure(dynamics, lower, upper, budget=budget)


def mission_enclosure(mission: Mission, budget: int = ENCLOSURE_BUDGET) -> Enclosure:
    """The interval enclosure of the Jacobians of ``f`` over the mission's domain (cached per process)."""
    lower, upper = domain_of(mission)
    return _enclosure(mission.dynamics, lower, upper, budget)


def compute_tube(mission: Mission, estimate: Optional[JacobianBounds] = None) -> Tube:
    """The tube of ``mission.tube``; Lemma 1's bounds from ``mission.bounds``, else proven or estimated.

    Never raises on an infeasible combination: the result is then not ``certified`` (radii may be
    infinite) and ``problems`` says why. ``estimate`` is a sampled :class:`JacobianBounds` to reuse.
    """
    mode = mission.tube.mode
    if mode == "given":
        return _given_tube(mission)
    if mode == "lemma":
        return lemma_tube(mission, estimate)
    lmi = lmi_tube(mission)
    if mode == "lmi" or lmi.certified:
        if mode == "auto":
            lmi = dataclasses.replace(lmi, notes=lmi.notes + ("mode auto: the LMI tube is certified",))
        return lmi
    lemma = lemma_tube(mission, estimate)
    if lemma.certified:
        why = "; ".join(lmi.problems)
        return dataclasses.replace(lemma, notes=lemma.notes + (
            f"mode auto: Lemma 1's tube, since the LMI tube is not certified ({why})",))
    # neither is certified: keep the less conservative, with both reasons
    best = lmi if (lmi.finite and lmi.input_tightening <= lemma.input_tightening) or not lemma.finite else lemma
    problems = tuple(f"LMI: {p}" for p in lmi.problems) + tuple(f"Lemma 1: {p}" for p in lemma.problems)
    return dataclasses.replace(best, problems=problems, notes=best.notes + (
        "mode auto: neither the LMI nor Lemma 1 certifies a tube",))


def _given_tube(mission: Mission) -> Tube:
    st = mission.tube
    n = mission.n
    if st.k is AUTO or st.e_radius is None or st.v_radius is None:
        raise ValueError("mode: given states k, e_radius and v_radius")
    return Tube("given", scalar_gain(st.k, n), st.e_radius, st.v_radius,
                (st.k * (st.e_radius + st.v_radius),) * n, mission.dynamics.disturbance_bound,
                certificate=None, k=st.k,
                notes=("tube stated in the mission (mode: given); nothing certifies it",),
                problems=("the tube is given (mode: given), not certified",))


def lmi_tube(mission: Mission) -> Tube:
    """The LMI tube of :mod:`tubeplan.control.lmi` on the mission's Jacobian enclosure."""
    n = mission.n
    d = mission.dynamics.disturbance_bound
    enc = mission_enclosure(mission)
    nan_gain = tuple((math.nan,) * (2 * n) for _ in range(n))

    def failed(problem: str, result: Optional[LmiResult] = None) -> Tube:
        return Tube("lmi", nan_gain, math.inf, math.inf, (math.inf,) * n, d, enclosure=enc,
                    notes=(f"LMI tube: {problem}",), problems=(problem,))

    if not enc.finite:
        bad = ", ".join(entry_name(mission.dynamics, i, j) for i, j, *_ in enc.unbounded_entries()[:3])
        return failed(f"the interval enclosure of the Jacobians is unbounded ({bad}): f is not "
                      "continuously differentiable with bounded derivatives on workspace x velocity x input")
    half = (np.array(mission.input.upper, float) - np.array(mission.input.lower, float)) / 2
    e_room, v_room = tube_room(mission)
    result = _synthesize(enc, tuple(half), d, mission.tube.max_gain, e_room, v_room)
    cert = result.certificate
    if not result.success or cert is None:
        return failed(result.reason, result)
    premises = (
        Premise("every Jacobian of f over workspace x velocity box x input box lies in the interval box",
                True, f"interval arithmetic with outward rounding on {enc.boxes} sub-boxes"),
        Premise((f"the LMI conditions hold at all {cert.vertices} vertices of that box" if cert.vertices > 1 else
                 "the LMI conditions hold at the one Jacobian of that box (it is constant)")
                if cert.method == "vertices"
                else "the norm-bounded LMI condition (S-procedure) holds for the whole box",
                True, f"checked in floating point with margins: largest eigenvalue {cert.residual:.3g} < 0"),
    )
    gain = f", |K| <= {mission.tube.max_gain:g}" if mission.tube.max_gain is not None else ""
    note = (f"LMI tube: lambda = {cert.rate:.4g}, d~/lambda = {cert.level:.4g}, |K|_2 = {cert.gain_norm:.4g}"
            f"{gain}; {cert.method} form, {cert.vertices} vertices; {result.solves} SDPs")
    # the tube used is the sublevel set of level (1 + ENTRY_MARGIN) c: invariant as every level above c
    # is, and the room above c absorbs where a docked transition's nominal ends (docs/method.md)
    grow = 1.0 + ENTRY_MARGIN
    note += f"; the tube's level is {grow:g} c = {grow * cert.level:.4g} (room for the transitions' entry offsets)"
    return Tube("lmi", cert.K, grow * cert.e_radius, grow * cert.v_radius, tuple(grow * t for t in cert.tightening), d,
                certificate="lmi", premises=premises, metric=cert.M, rate=cert.rate, level=grow * cert.level,
                method=cert.method, residual=cert.residual, enclosure=enc, notes=(note,), entry_margin=ENTRY_MARGIN)


def tube_room(mission: Mission) -> tuple:
    """``(e_room, v_room)``: what the position and velocity radii may take at most.

    The position radius shares the smallest region with the robot and Algorithm 1's terminal
    ball (``r + eps / sqrt(lambda_min(P)) + e_radius <= p_min``); the velocity radius must leave the
    velocity box's half-width. Used to weigh the radii against the input tightening.
    """
    terminal = mission.nmpc.terminal_epsilon / math.sqrt(mission.nmpc.lambda_min_P)
    p_min = min(r.radius for r in mission.regions)
    e_room = max(p_min - mission.robot.radius - terminal, 1e-9)
    v_room = min((hi - lo) / 2 for lo, hi in zip(mission.velocity.lower, mission.velocity.upper))
    return float(e_room), float(max(v_room, 1e-9))


@functools.lru_cache(maxsize=64)
def _synthesize(enc: Enclosure, half: tuple, d: float, max_gain: Optional[float], e_room: float,
                v_room: float) -> LmiResult:
    return synthesize_cached(enc.lo, enc.hi, half, d, max_gain=max_gain, e_bound=e_room, v_bound=v_room)


def lemma_tube(mission: Mission, estimate: Optional[JacobianBounds] = None) -> Tube:
    """Lemma 1's tube with the gains of ``mission.tube`` (``lemma`` settings; ``auto`` where absent)."""
    settings = mission.tube
    d = mission.dynamics.disturbance_bound
    n = mission.n
    notes, problems = [], []

    def problem(text):
        notes.append(text)
        problems.append(text)

    enc = mission_enclosure(mission)
    L_enc, J_enc = enclosure_bounds(enc)
    stated_L, stated_J = mission.bounds.lipschitz, mission.bounds.J_lower
    use_enc_L = stated_L is None and math.isfinite(L_enc)
    use_enc_J = stated_J is None and J_enc > 0
    if (stated_L is None and not use_enc_L) or (stated_J is None and not use_enc_J):
        estimate = estimate if estimate is not None else estimate_bounds(mission)
    samples = estimate.samples if estimate is not None else 0
    premises = []

    def bound(name, stated, enc_value, use_enc, sampled, relation):
        confirmed = stated is not None and ((enc_value <= stated) if relation == "<=" else (stated <= enc_value))
        what = "Lipschitz constants of f in chi and v" if name == "L" else "lambda_min(sym df/du)"
        if stated is not None:
            basis = (f"stated in the mission, confirmed by the interval enclosure ({name} {relation} "
                     f"{enc_value:.6g} there)" if confirmed else
                     f"stated in the mission; the interval enclosure gives only {enc_value:.6g}")
            premises.append(Premise(f"{name} = {stated:g} bounds the {what}", bool(confirmed), basis))
            return float(stated), False
        if use_enc:
            premises.append(Premise(f"{name} = {enc_value:.6g} bounds the {what}", True, "interval enclosure"))
            return float(enc_value), False
        notes.append(f"{name} = {sampled:.6g} estimated from the Jacobians of f at {samples} sampled points "
                     "(not a proof)")
        premises.append(Premise(f"{name} = {sampled:.6g} bounds the {what}", False,
                                f"estimated at {samples} sampled points"))
        return float(sampled), True

    L, L_est = bound("L", stated_L, L_enc, use_enc_L, estimate.L if estimate else math.nan, "<=")
    J, J_est = bound("J_lower", stated_J, J_enc, use_enc_J, estimate.J_lower if estimate else math.nan, ">=")
    flags = dict(L_estimated=L_est, J_estimated=J_est, samples=samples if (L_est or J_est) else 0,
                 enclosure=enc, premises=tuple(premises))
    k: Union[float, Auto] = settings.k if settings.mode == "lemma" else AUTO
    rho: Union[float, Auto] = AUTO
    if settings.mode == "lemma" and settings.rho is not None:
        rho = settings.rho

    def tube(k: float, rho: Optional[float], alpha1: Optional[float], alpha2: Optional[float], e: float, v: float,
             certificate: Optional[str]) -> Tube:
        return Tube("lemma", scalar_gain(k, n) if math.isfinite(k) else tuple((math.nan,) * (2 * n) for _ in range(n)),
                    e, v, (k * (e + v) if math.isfinite(e) else math.inf,) * n, d, certificate=certificate,
                    k=float(k), rho=None if rho is None else float(rho), L=L, J_lower=J, alpha1=alpha1,
                    alpha2=alpha2, notes=tuple(notes), problems=tuple(problems), **flags)

    if not (J > 0 and math.isfinite(L)):
        why = (f"J_lower = {J:.6g} is not positive (Assumption 3 fails)" if not J > 0
               else "L is not finite")
        problem(f"Lemma 1 cannot be applied: {why}")
        return tube(math.nan if k is AUTO else k, math.nan if rho is AUTO else rho, None, None,
                    math.inf, math.inf, None)

    if k is AUTO:
        if rho is AUTO:
            k, rho = optimal_gains(L, J)
            notes.append(f"k = {k:.6g}, rho = {rho:.6g} chosen to minimise the input tightening k "
                         "(e_radius + v_radius)")
        elif rho > L / 2:
            k = best_k_for_rho(L, J, rho)
            notes.append(f"k = {k:.6g} chosen for rho = {rho:.6g} to minimise the input tightening")
        else:
            k = lemma1_k_min(L, J, rho) + 1.0
            notes.append(f"k = {k:.6g} set 1 above ((1 + 2 rho) L + 5/4)/J; rho is not admissible")
    elif rho is AUTO:
        found = best_rho_for_k(L, J, k)
        if found is None:
            rho = L / 2 if L > 0 else 1.0
            problem(f"no rho > L/2 = {L / 2:.6g} makes k = {k:.6g} admissible; rho set to L/2")
        else:
            rho = found
            notes.append(f"rho = {rho:.6g} chosen for k = {k:.6g} to maximise min(alpha1, alpha2)")
    alpha1, alpha2 = lemma1_alphas(L, J, k, rho)
    admissible = rho > L / 2 and k > lemma1_k_min(L, J, rho)
    if not rho > L / 2:
        problem(f"rho = {rho:.6g} violates rho > L/2 = {L / 2:.6g}")
    if not k > lemma1_k_min(L, J, rho):
        problem(f"k = {k:.6g} violates k > ((1 + 2 rho) L + 5/4)/J = {lemma1_k_min(L, J, rho):.6g}")
    for p in premises:
        if not p.proven:
            problems.append(f"the premise '{p.statement}' is not proven ({p.basis})")
    e, v = lemma1_radii(d, alpha1, alpha2) if admissible else (math.inf, math.inf)
    return tube(k, rho, alpha1, alpha2, e, v, "lemma1" if admissible else None)


# ------------------------------------------------------------------------------------------------
# Tightened sets


@dataclass(frozen=True)
class TightenedSets:
    """The sets the nominal trajectory must keep to so that the real one meets the constraints."""

    workspace: Box
    obstacle_margin: float
    velocity: Box
    input: Box
    workspace_shrink: float
    velocity_shrink: float
    input_shrink: tuple  # per input

    @property
    def empty(self) -> dict:
        """Set name -> whether that tightened set is empty."""
        return {"workspace": self.workspace.empty, "velocity": self.velocity.empty, "input": self.input.empty}

    def to_dict(self) -> dict:
        num = finite_or_none

        def box(b):
            return {"lower": [num(x) for x in b.lower], "upper": [num(x) for x in b.upper], "empty": b.empty}

        return {"workspace": box(self.workspace), "obstacle_margin": num(self.obstacle_margin),
                "velocity": box(self.velocity), "input": box(self.input),
                "workspace_shrink": num(self.workspace_shrink), "velocity_shrink": num(self.velocity_shrink),
                "input_shrink": [num(x) for x in self.input_shrink]}


def tightened_sets(mission: Mission, tube: Tube) -> TightenedSets:
    """Workspace shrunk by ``r + e_radius``, obstacles grown by ``r + e_radius``, velocity box shrunk
    by ``v_radius``, each input's bounds moved inward by its own tightening."""
    margin = mission.robot.radius + tube.e_radius
    ws = mission.workspace.shrink(margin)
    vel = mission.velocity.shrink(tube.v_radius)
    shrink_u = tuple(t if math.isfinite(t) else math.inf for t in tube.tightening)
    inp = Box(tuple(lo + t for lo, t in zip(mission.input.lower, shrink_u)),
              tuple(hi - t for hi, t in zip(mission.input.upper, shrink_u)))
    return TightenedSets(ws, margin, vel, inp, margin, tube.v_radius, shrink_u)


# ------------------------------------------------------------------------------------------------
# What would help when there is no usable tube


@dataclass(frozen=True)
class TubeAdvice:
    """What the LMI method would need to leave a non-empty tightened input set.

    ``largest_disturbance``: the largest ``d~`` it certifies with the stated inputs (the LMI
    conditions do not depend on ``d~`` and the tightening is proportional to it, so this is exact);
    None when the LMIs have no solution at all. ``input_scale``: the least factor by which the input
    box (about its centre) must grow for the stated ``d~`` (found by bisection, the enclosure
    recomputed on each box), None if none up to :data:`ADVICE_MAX_SCALE`. ``dominant``: the Jacobian
    entries that cost the most, ``(name, interval, worst relative tightening with that entry fixed at
    its midpoint)``, most costly first.
    """

    worst: float
    largest_disturbance: Optional[float]
    input_scale: Optional[float]
    input_bounds: Optional[tuple]
    dominant: tuple

    def to_dict(self) -> dict:
        num = finite_or_none
        needed = None
        if self.input_bounds is not None:
            lo, hi = self.input_bounds
            needed = {"lower": [num(x) for x in lo], "upper": [num(x) for x in hi]}
        return {"worst_relative_tightening": num(self.worst),
                "largest_disturbance_bound": num(self.largest_disturbance),
                "input_scale_needed": num(self.input_scale),
                "input_bounds_needed": needed,
                "dominant_entries": [{"entry": name, "interval": [num(a), num(b)], "worst_if_fixed": num(w)}
                                     for name, (a, b), w in self.dominant]}


ADVICE_MAX_SCALE = 64.0


def tube_advice(mission: Mission) -> TubeAdvice:
    """How far the mission is from an LMI tube with a non-empty tightened input set (see TubeAdvice)."""
    d = mission.dynamics.disturbance_bound
    enc = mission_enclosure(mission)
    lo_u, hi_u = np.array(mission.input.lower, float), np.array(mission.input.upper, float)
    half, centre = (hi_u - lo_u) / 2, (hi_u + lo_u) / 2
    gain = mission.tube.max_gain

    rooms = tube_room(mission)

    def worst_for(enclosure, half_range):
        if not enclosure.finite:
            return math.inf
        return _synthesize(enclosure, tuple(half_range), d, gain, *rooms).worst

    worst = worst_for(enc, half)
    largest = d / worst if math.isfinite(worst) and worst > 0 else None

    def worst_scaled(scale):
        lower, upper = domain_of(mission)
        n = mission.n
        lower = lower[:2 * n] + tuple(centre - scale * half)
        upper = upper[:2 * n] + tuple(centre + scale * half)
        return worst_for(_enclosure(mission.dynamics, lower, upper, ENCLOSURE_BUDGET), scale * half)

    scale = None
    if worst >= 1:
        lo, hi = 1.0, 2.0
        while hi <= ADVICE_MAX_SCALE and not worst_scaled(hi) < 1:
            lo, hi = hi, hi * 2
        if hi <= ADVICE_MAX_SCALE:
            for _ in range(12):
                mid = (lo + hi) / 2
                lo, hi = (lo, mid) if worst_scaled(mid) < 1 else (mid, hi)
            scale = hi
    dominant = []
    if enc.finite:
        lo_j, hi_j = np.asarray(enc.lo, float), np.asarray(enc.hi, float)
        for i in range(lo_j.shape[0]):
            for j in range(lo_j.shape[1]):
                if hi_j[i, j] - lo_j[i, j] <= 1e-9 * (1 + abs(lo_j[i, j])):
                    continue
                a, b = lo_j.copy(), hi_j.copy()
                a[i, j] = b[i, j] = (lo_j[i, j] + hi_j[i, j]) / 2
                fixed = dataclasses.replace(enc, lo=_rows(a), hi=_rows(b))
                dominant.append((entry_name(mission.dynamics, i, j), (float(lo_j[i, j]), float(hi_j[i, j])),
                                 worst_for(fixed, half)))
        dominant.sort(key=lambda x: (x[2], x[0]))
    bounds = None if scale is None else (tuple(centre - scale * half), tuple(centre + scale * half))
    return TubeAdvice(worst, largest, scale, bounds, tuple(dominant[:3]))


def _rows(a) -> tuple:
    return tuple(tuple(float(x) for x in row) for row in np.atleast_2d(a))
