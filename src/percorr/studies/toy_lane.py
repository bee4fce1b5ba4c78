"""Lane keeping with car following, with an exact perception contract: Theorem 1 checked for the
paper's ``J`` and for ``value``, ``channelwise`` and ``robust``.

System (one row per run, the 7-column state of :mod:`percorr.types`; ``dt`` = 0.1 s):

* lateral, a kinematic small-angle lane keeper at a constant ``v`` = 15 m/s:
  ``d' = d + v dt theta``, ``theta' = theta + v dt c`` with ``c`` the commanded curvature
  [1/m], ``|c| <= c_max``;
* longitudinal, the car follower of :mod:`percorr.studies.toy_gap`: the ego sets its speed
  ``u in [0, v_max]`` and ``d_F' = d_F + dt (v_F - u)``, ``v_F`` constant per run;
* controller ``g``: ``c = -(k_d d + k_theta theta)`` (poles at 0.8), ``u = v_F + gain (d_F -
  d_safe) / dt``, both clipped;
* perception ``h``: ``y = h*(x) + e`` with an adversarial error in the box
  ``|e| <= (e_theta, e_d, e_F)``, so the box ``[y - e_max, y + e_max]`` is the exact preimage
  (:class:`~percorr.contracts.BoundedErrorContract`).

``R = R_lat x R_long`` with ``R_lat = {z' P z <= 1}``, ``z = (d, theta)``, ``P`` the Lyapunov
matrix of the closed loop (``A_cl' P A_cl - P = -I``) scaled so that ``|d| <= d_lim`` on the
ellipse (1.5 m < L/2), and ``R_long = {d_F >= d_safe}``. Under ``h*`` ``z' P z`` does not grow
(Lyapunov) and saturation never acts inside ``R`` (checked in :meth:`LaneSystem.check`), so
``R`` is invariant: Assumption 1 holds.

Correctors (:data:`CHOICES`), all built on the exact preimage:

* ``none``: ``h`` alone;
* ``paper``: :class:`~percorr.contracts.RuntimeCorrector` with the paper's ``J`` (samples and
  the box's riskiest point);
* ``value``: the argmax over the N samples inside ``R`` of ``J = max(z' P z, d_safe / d_F)``
  (R's own level sets, see :mod:`percorr.runtime.value`);
* ``value_dense``: the same over the extreme points of ``box ∩ R`` too (the box corners inside
  ``R``, points of the ellipse inside the box, the crossings of box edges and ellipse);
* ``channelwise``: the lateral part of the laterally riskiest extreme point, the gap of the
  longitudinally riskiest (the smallest ``d_F`` of the box inside ``R_long``);
* ``robust``: for a linear step and a convex ``R_lat`` the set of curvatures keeping a state in
  ``R_lat`` is an interval; the curvature is the nominal ``g(y)`` clipped into the intersection
  of these intervals over the vertices of ``box ∩ P_K`` (``P_K`` the K-gon circumscribing the
  ellipse, which contains ``box ∩ R_lat``, so checking its vertices checks all of it) and into
  the range of ``g``'s outputs on those vertices. If that is empty, the safe action is the
  curvature minimising the worst next level (a max-min choice), flagged. The speed is ``g``'s,
  capped so that the smallest gap of the set stays in ``R_long``. With an exact contract and no
  flagged step the true state cannot leave ``R``.

Adversaries (:data:`ADVERSARY_KINDS`): fixed signs, uniform noise, square waves, sines, random
walks, an ``outward`` one that always reports the car on the other side of the lane (so ``g``
steers towards the real edge) and the lead farther away, and ``against_loop``: at every step it
tries the 8 corners of the error box through the actual corrected loop and plays the one whose
next state is riskiest (largest ``max(z' P z, d_safe / d_F)``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from percorr.contracts.exact import BoundedErrorContract
from percorr.contracts.sets import SampleSet
from percorr.errors import ConfigError
from percorr.runtime.corrector import RuntimeCorrector
from percorr.runtime.risk import RiskFunction
from percorr.types import (
    D_F,
    D_L,
    P_E,
    P_F,
    STATE_DIM,
    THETA,
    V_E,
    V_F,
    VEHICLE_LENGTH,
    BoolArray,
    FloatArray,
    IntArray,
)

__all__ = [
    "ADVERSARY_KINDS",
    "CHOICES",
    "LaneAdversaries",
    "LaneResult",
    "LaneSystem",
    "lane_policy",
    "simulate_lane",
]

CHOICES = ("none", "paper", "value", "value_dense", "channelwise", "robust")
ADVERSARY_KINDS = ("fixed", "uniform", "square", "sine", "walk", "outward", "against_loop")
_OBS = (THETA, D_L, D_F)


def _observe(x: FloatArray) -> FloatArray:
    """``h*`` of the toy: ``(..., 7) -> (..., 3)`` = ``(theta, d_L, d_F)`` (no range limit)."""
    return np.asarray(x[..., list(_OBS)], dtype=np.float64)


@dataclass(frozen=True)
class LaneSystem:
    """Parameters of the lane keeper with car following (module docstring)."""

    dt: float = 0.1  # [s]
    speed: float = 15.0  # [m/s] forward speed of the lateral model
    pole: float = 0.8  # [-] double pole of the lateral closed loop
    c_max: float = 0.15  # [1/m] largest commanded curvature (g needs <= 0.094 inside R)
    d_limit: float = 1.5  # [m] largest |d_L| on R_lat (< L/2 = 1.75 m)
    gain: float = 0.5  # [-] car following: fraction of the gap excess closed per step
    d_safe: float = 8.0  # [m] R_long = {d_F >= d_safe}
    v_max: float = 40.0  # [m/s]
    error: tuple[float, float, float] = (0.05, 0.4, 3.5)  # [rad, m, m] |e| bounds on y
    vehicle_length: float = VEHICLE_LENGTH  # [m]
    _k: FloatArray = field(init=False, repr=False, compare=False)
    _p: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (self.dt > 0 and self.speed > 0 and 0 < self.pole < 1 and 0 < self.gain < 1):
            raise ConfigError("need dt, speed > 0 and 0 < pole, gain < 1")
        if not (0 < self.d_limit < 1.75 and self.d_safe > self.vehicle_length):
            raise ConfigError("need 0 < d_limit < L/2 and d_safe > W")
        if any(e < 0 for e in self.error):
            raise ConfigError("error bounds must be >= 0")
        h = self.speed * self.dt
        # characteristic polynomial of A - B K equal to (l - pole)^2
        k_theta = (2.0 - 2.0 * self.pole) / h
        k_d = (self.pole**2 - 1.0 + h * k_theta) / (h * h)
        object.__setattr__(self, "_k", np.array([k_d, k_theta]))
        a_cl = self.a_matrix - np.outer(self.b_vector, self._k)
        p = _dlyap(a_cl, np.eye(2))
        # scale so that max |d| over {z' P z <= 1} is d_limit: max d = sqrt((P^-1)_00)
        p = p * (np.linalg.inv(p)[0, 0] / self.d_limit**2)
        object.__setattr__(self, "_p", p)

    @property
    def a_matrix(self) -> FloatArray:
        return np.array([[1.0, self.speed * self.dt], [0.0, 1.0]])

    @property
    def b_vector(self) -> FloatArray:
        return np.array([0.0, self.speed * self.dt])

    @property
    def gains(self) -> FloatArray:
        """``(k_d, k_theta)``."""
        return self._k.copy()

    @property
    def lyapunov(self) -> FloatArray:
        """``P`` (2, 2), ``R_lat = {z' P z <= 1}``."""
        return self._p.copy()

    # ------------------------------------------------------------------ R
    def level(self, x: FloatArray) -> FloatArray:
        """``z' P z`` of states ``(..., 7)``: ``<= 1`` on ``R_lat``."""
        z = np.stack([x[..., D_L], x[..., THETA]], axis=-1)
        return np.asarray(np.einsum("...i,ij,...j->...", z, self._p, z))

    def gap_share(self, x: FloatArray) -> FloatArray:
        """``d_safe / d_F``: ``<= 1`` on ``R_long``."""
        d = x[..., D_F]
        return np.asarray(np.where(d > 0, self.d_safe / np.maximum(d, 1e-12), np.inf))

    def value(self, x: FloatArray) -> FloatArray:
        """``J = max(z' P z, d_safe / d_F)``."""
        return np.asarray(np.maximum(self.level(x), self.gap_share(x)))

    def contains(self, x: FloatArray) -> BoolArray:
        """``(..., 7) -> (...)``: in ``R`` (a tolerance of 1e-9 on the level)."""
        return np.asarray((self.level(x) <= 1.0 + 1e-9) & (x[..., D_F] >= self.d_safe))

    # ------------------------------------------------------------------ dynamics and g
    def controller(self, y: FloatArray, v_lead: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``g``: ``(..., 3)`` observations -> curvature ``(...)`` [1/m], speed ``(...)`` [m/s]."""
        c = -(self._k[0] * y[..., 1] + self._k[1] * y[..., 0])
        u = v_lead + self.gain * (y[..., 2] - self.d_safe) / self.dt
        return np.clip(c, -self.c_max, self.c_max), np.clip(u, 0.0, self.v_max)

    def step(self, x: FloatArray, c: FloatArray, u: FloatArray) -> FloatArray:
        """``f``: ``(..., 7)`` states, curvatures, speeds -> next states."""
        h = self.speed * self.dt
        nx = np.array(x, dtype=np.float64, copy=True)
        nx[..., D_L] = x[..., D_L] + h * x[..., THETA]
        nx[..., THETA] = x[..., THETA] + h * c
        nx[..., P_E] = x[..., P_E] + self.dt * u
        nx[..., P_F] = x[..., P_F] + self.dt * x[..., V_F]
        nx[..., V_E] = u
        nx[..., D_F] = x[..., D_F] + self.dt * (x[..., V_F] - u)
        return nx

    def exact_contract(self, n_samples: int, rng: np.random.Generator) -> BoundedErrorContract:
        lo = tuple(-v for v in self.error)
        return BoundedErrorContract(
            ("theta", "d_L", "d_F"), (0, 1, 2), lo, self.error, n_samples, rng
        )

    def initial_states(self, n: int, rng: np.random.Generator) -> FloatArray:
        """``(n, 7)`` states uniform in ``R_lat`` (gap in ``[d_safe, d_safe + 40]``)."""
        x = np.zeros((n, STATE_DIM))
        lo = np.linalg.cholesky(self._p)  # P = L L'
        r = np.sqrt(rng.random(n))
        phi = 2 * np.pi * rng.random(n)
        w = np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)
        z = np.linalg.solve(lo.T, w.T).T  # z' P z = |w|^2
        x[:, D_L], x[:, THETA] = z[:, 0], z[:, 1]
        x[:, D_F] = self.d_safe + 40.0 * rng.random(n)
        x[:, V_F] = 5.0 + 20.0 * rng.random(n)
        x[:, V_E] = x[:, V_F]
        x[:, P_F] = x[:, D_F]
        return x

    def check(self, n: int, rng: np.random.Generator) -> dict[str, float]:
        """Assumption 1 on ``n`` states of ``R_lat``'s boundary and interior: the largest next
        level under ``h*`` and the largest ``|c|`` ``g`` asks for inside ``R``."""
        x = self.initial_states(n, rng)
        edge = x.copy()
        lvl = np.sqrt(self.level(edge))
        edge[:, [D_L, THETA]] /= np.maximum(lvl, 1e-12)[:, None]
        worst, c_need = 0.0, 0.0
        for s in (x, edge):
            c = -(self._k[0] * s[:, D_L] + self._k[1] * s[:, THETA])
            c_need = max(c_need, float(np.abs(c).max()))
            c_cl, u = self.controller(_observe(s), s[:, V_F])
            worst = max(worst, float(self.level(self.step(s, c_cl, u)).max()))
        return {"max_next_level": worst, "max_curvature_needed": c_need}


def _dlyap(a: FloatArray, q: FloatArray) -> FloatArray:
    """Solve ``A' P A - P = -Q`` (2x2) by the Kronecker formula."""
    n = a.shape[0]
    m = np.eye(n * n) - np.kron(a.T, a.T)
    return np.asarray(np.linalg.solve(m, q.reshape(-1)).reshape(n, n))


# ---------------------------------------------------------------------------------------------
# extreme points of box ∩ R_lat
# ---------------------------------------------------------------------------------------------
def _polygon(system: LaneSystem, k: int, circumscribed: bool) -> FloatArray:
    """``(k, 2)`` vertices ``(d, theta)`` of a k-gon inscribed in (or circumscribing) R_lat."""
    phi = 2 * np.pi * (np.arange(k) + 0.5) / k
    w = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    if circumscribed:
        w /= np.cos(np.pi / k)
    lo = np.linalg.cholesky(system.lyapunov)
    return np.asarray(np.linalg.solve(lo.T, w.T).T)


def _clip_polygon(poly: FloatArray, lo: FloatArray, hi: FloatArray) -> tuple[FloatArray, BoolArray]:
    """Vertices of ``box ∩ conv(poly)`` for a convex polygon ``poly (k, 2)`` and boxes
    ``lo, hi (B, 2)``: ``(B, k + 4 + 4 k, 2)`` points with a validity mask (batched)."""
    b = lo.shape[0]
    k = poly.shape[0]
    pts = []
    ok = []
    # polygon vertices inside the box
    pv = np.broadcast_to(poly, (b, k, 2))
    pts.append(pv)
    ok.append(np.all((pv >= lo[:, None] - 1e-12) & (pv <= hi[:, None] + 1e-12), axis=2))
    # box corners inside the polygon (convex: on the inner side of every edge)
    corners = np.stack(
        [
            np.stack([lo[:, 0], lo[:, 1]], 1),
            np.stack([lo[:, 0], hi[:, 1]], 1),
            np.stack([hi[:, 0], lo[:, 1]], 1),
            np.stack([hi[:, 0], hi[:, 1]], 1),
        ],
        axis=1,
    )  # (B, 4, 2)
    nxt = np.roll(poly, -1, axis=0)
    edge = nxt - poly  # counter-clockwise polygon: inside is to the left of every edge
    rel = corners[:, :, None, :] - poly[None, None]
    cross = edge[None, None, :, 0] * rel[..., 1] - edge[None, None, :, 1] * rel[..., 0]
    pts.append(corners)
    ok.append(np.all(cross >= -1e-12, axis=2))
    # box edges x = const / y = const crossing polygon edges
    for axis in (0, 1):
        for bound in (lo, hi):
            c = bound[:, axis][:, None]  # (B, 1)
            a0, a1 = poly[None, :, axis], nxt[None, :, axis]
            denom = np.where(a1 != a0, a1 - a0, np.nan)
            t = (c - a0) / denom  # (B, k)
            other = 1 - axis
            val = poly[None, :, other] + t * (nxt[None, :, other] - poly[None, :, other])
            p = np.empty((b, k, 2))
            p[..., axis] = c
            p[..., other] = val
            inside = (t >= 0) & (t <= 1) & (val >= lo[:, other, None] - 1e-12)
            inside &= val <= hi[:, other, None] + 1e-12
            pts.append(p)
            ok.append(np.asarray(np.nan_to_num(inside, nan=0.0), dtype=bool))
    out = np.concatenate(pts, axis=1)
    valid = np.concatenate(ok, axis=1)
    return np.where(valid[..., None], out, 0.0), valid


# ---------------------------------------------------------------------------------------------
# the correctors as policies y -> (c, u)
# ---------------------------------------------------------------------------------------------
Policy = Callable[[FloatArray, FloatArray], tuple[FloatArray, FloatArray, BoolArray]]


def lane_policy(
    system: LaneSystem, choice: str, contract: BoundedErrorContract, polygon: int = 32
) -> Policy:
    """``policy(y (B, 3), v_lead (B,)) -> (c (B,), u (B,), flagged (B,))`` for a choice."""
    if choice not in CHOICES:
        raise ConfigError(f"unknown choice {choice!r}; known: {', '.join(CHOICES)}")
    inner = _polygon(system, polygon, circumscribed=False)
    outer = _polygon(system, polygon, circumscribed=True)
    paper = RuntimeCorrector(contract, _ToyR(system), RiskFunction.paper(), observe=_observe)

    def base(y: FloatArray, v_lead: FloatArray) -> tuple[FloatArray, SampleSet, FloatArray]:
        pset = contract.predict_set(y)
        ctx = np.zeros((y.shape[0], STATE_DIM))
        ctx[:, V_F] = v_lead
        return ctx, pset, v_lead

    def none(y: FloatArray, v_lead: FloatArray) -> tuple[FloatArray, FloatArray, BoolArray]:
        c, u = system.controller(y, v_lead)
        return c, u, np.zeros(y.shape[0], dtype=bool)

    def by_paper(y: FloatArray, v_lead: FloatArray) -> tuple[FloatArray, FloatArray, BoolArray]:
        ctx, _, _ = base(y, v_lead)
        res = paper.correct(y, ctx)
        assert res.y_hat is not None
        c, u = system.controller(res.y_hat, v_lead)
        return c, u, res.fallback

    def by_value(
        dense: bool, channelwise: bool
    ) -> Callable[[FloatArray, FloatArray], tuple[FloatArray, FloatArray, BoolArray]]:
        def run(y: FloatArray, v_lead: FloatArray) -> tuple[FloatArray, FloatArray, BoolArray]:
            ctx, pset, _ = base(y, v_lead)
            b = y.shape[0]
            lo = np.stack([pset.lower[:, 1], pset.lower[:, 0]], 1)  # (d, theta)
            hi = np.stack([pset.upper[:, 1], pset.upper[:, 0]], 1)
            cand = np.repeat(ctx[:, None, :], pset.n_samples, axis=1)
            cand[..., list(_OBS)] = pset.samples
            if dense:
                ext, ok = _clip_polygon(inner, lo, hi)
                extra = np.repeat(ctx[:, None, :], ext.shape[1] + 1, axis=1)
                extra[:, :-1, D_L], extra[:, :-1, THETA] = ext[..., 0], ext[..., 1]
                extra[:, :-1, D_F] = 0.5 * (pset.lower[:, 2] + pset.upper[:, 2])[:, None]
                extra[:, -1, list(_OBS)] = 0.5 * (pset.lower + pset.upper)
                extra[:, -1, D_F] = np.maximum(pset.lower[:, 2], system.d_safe)
                cand = np.concatenate([cand, extra], axis=1)
                valid = np.concatenate(
                    [np.ones((b, pset.n_samples), dtype=bool), ok, np.ones((b, 1), dtype=bool)], 1
                )
            else:
                valid = np.ones(cand.shape[:2], dtype=bool)
            lat = system.level(cand)
            gap = system.gap_share(cand)
            in_lat = valid & (lat <= 1.0 + 1e-9)
            in_gap = valid & (gap <= 1.0)
            rows = np.arange(b)
            if channelwise:
                i_lat = np.where(in_lat, lat, -np.inf).argmax(axis=1)
                i_gap = np.where(in_gap, gap, -np.inf).argmax(axis=1)
                x_hat = cand[rows, i_lat].copy()
                x_hat[:, D_F] = cand[rows, i_gap, D_F]
                flagged = ~(in_lat.any(axis=1) & in_gap.any(axis=1))
            else:
                inside = in_lat & in_gap
                j = np.maximum(lat, gap)
                i = np.where(inside, j, -np.inf).argmax(axis=1)
                x_hat = cand[rows, i]
                flagged = ~inside.any(axis=1)
            c, u = system.controller(_observe(x_hat), v_lead)
            return c, u, np.asarray(flagged)

        return run

    def by_robust(y: FloatArray, v_lead: FloatArray) -> tuple[FloatArray, FloatArray, BoolArray]:
        _, pset, _ = base(y, v_lead)
        lo = np.stack([pset.lower[:, 1], pset.lower[:, 0]], 1)
        hi = np.stack([pset.upper[:, 1], pset.upper[:, 0]], 1)
        ext, ok = _clip_polygon(outer, lo, hi)  # (B, M, 2) (d, theta)
        c_nom, u_nom = system.controller(y, v_lead)
        k = system.gains
        p = system.lyapunov
        a, bvec = system.a_matrix, system.b_vector
        az = np.einsum("ij,bmj->bmi", a, ext)
        qa = float(bvec @ p @ bvec)
        qb = np.einsum("i,ij,bmj->bm", bvec, p, az)
        qc = np.einsum("bmi,ij,bmj->bm", az, p, az) - 1.0
        disc = qb * qb - qa * qc
        root = np.sqrt(np.maximum(disc, 0.0))
        c_lo = np.where(ok, np.where(disc >= 0, (-qb - root) / qa, np.inf), -np.inf)
        c_hi = np.where(ok, np.where(disc >= 0, (-qb + root) / qa, -np.inf), np.inf)
        outs = -(ext[..., 0] * k[0] + ext[..., 1] * k[1])
        g_lo = np.where(ok, outs, np.inf).min(axis=1)
        g_hi = np.where(ok, outs, -np.inf).max(axis=1)
        f_lo = np.maximum.reduce([c_lo.max(axis=1), g_lo, np.full_like(g_lo, -system.c_max)])
        f_hi = np.minimum.reduce([c_hi.min(axis=1), g_hi, np.full_like(g_hi, system.c_max)])
        feasible = f_lo <= f_hi
        c = np.clip(c_nom, f_lo, np.maximum(f_lo, f_hi))
        if not feasible.all():
            grid = np.linspace(-system.c_max, system.c_max, 401)
            nz = az[:, :, None, :] + grid[None, None, :, None] * bvec[None, None, None, :]
            lvl = np.einsum("bmgi,ij,bmgj->bmg", nz, p, nz)
            worst = np.where(ok[..., None], lvl, -np.inf).max(axis=1)
            c = np.where(feasible, c, grid[worst.argmin(axis=1)])
        worst_gap = np.maximum(pset.lower[:, 2], system.d_safe)
        gap_ok = worst_gap <= pset.upper[:, 2]
        u_cap = v_lead + (worst_gap - system.d_safe) / system.dt
        u = np.where(gap_ok, np.minimum(u_nom, u_cap), 0.0)
        return c, np.clip(u, 0.0, system.v_max), np.asarray(~feasible | ~gap_ok)

    table: dict[str, Policy] = {
        "none": none,
        "paper": by_paper,
        "value": by_value(False, False),
        "value_dense": by_value(True, False),
        "channelwise": by_value(True, True),
        "robust": by_robust,
    }
    return table[choice]


@dataclass(frozen=True)
class _ToyR:
    """``R`` of the toy as an :class:`~percorr.contracts.InvariantSet`."""

    system: LaneSystem

    def contains(self, x: FloatArray) -> BoolArray:
        return self.system.contains(x)


# ---------------------------------------------------------------------------------------------
# adversaries and the simulation
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LaneAdversaries:
    """One adversary per run: ``kind (B,)`` into :data:`ADVERSARY_KINDS` plus its draws."""

    kind: IntArray
    signs: FloatArray  # (B, 3) fixed: +-1 per column
    period: IntArray  # (B,) [steps] square wave
    phase: FloatArray  # (B, 3) [rad]
    omega: FloatArray  # (B, 3) [rad/step]
    noise: FloatArray  # (T, B, 3) uniform(-1, 1)
    walk: FloatArray  # (T, B, 3) random-walk increments

    @staticmethod
    def random(n: int, steps: int, rng: np.random.Generator) -> LaneAdversaries:
        return LaneAdversaries(
            kind=np.arange(n) % len(ADVERSARY_KINDS),
            signs=rng.choice([-1.0, 1.0], size=(n, 3)),
            period=rng.integers(2, 40, size=n),
            phase=2 * np.pi * rng.random((n, 3)),
            omega=0.02 + 0.5 * rng.random((n, 3)),
            noise=2 * rng.random((steps, n, 3)) - 1,
            walk=0.3 * rng.standard_normal((steps, n, 3)),
        )


@dataclass(frozen=True)
class LaneResult:
    """Per run: ``left_r``, ``left_lat``, ``left_gap``, ``departed`` (|d_L| >= L/2),
    ``collided`` (d_F <= W), all ``(B,) bool``; ``flagged_steps (B,)``."""

    left_r: BoolArray
    left_lat: BoolArray
    left_gap: BoolArray
    departed: BoolArray
    collided: BoolArray
    flagged_steps: IntArray


def simulate_lane(
    system: LaneSystem,
    x0: FloatArray,
    adversaries: LaneAdversaries,
    steps: int,
    policy: Policy,
) -> LaneResult:
    """Run ``B`` closed loops for ``steps`` steps under ``policy``."""
    x = np.array(x0, dtype=np.float64)
    b = x.shape[0]
    if adversaries.kind.shape != (b,) or adversaries.noise.shape[0] < steps:
        raise ConfigError("need one adversary per run and draws for every step")
    e_max = np.asarray(system.error)
    v_lead = x[:, V_F].copy()
    walk = np.zeros((b, 3))
    left_lat = np.zeros(b, dtype=bool)
    left_gap = np.zeros(b, dtype=bool)
    departed = np.zeros(b, dtype=bool)
    collided = np.zeros(b, dtype=bool)
    flagged = np.zeros(b, dtype=np.int64)
    kinds = {k: adversaries.kind == i for i, k in enumerate(ADVERSARY_KINDS)}
    corners = np.array([[a, c, d] for a in (-1, 1) for c in (-1, 1) for d in (-1, 1)], float)
    for t in range(steps):
        walk = np.clip(walk + adversaries.walk[t], -1.0, 1.0)
        unit = np.zeros((b, 3))
        unit[kinds["fixed"]] = adversaries.signs[kinds["fixed"]]
        unit[kinds["uniform"]] = adversaries.noise[t][kinds["uniform"]]
        sq = np.where(
            ((t + adversaries.phase[:, :1] * 10).astype(np.int64) // adversaries.period[:, None])
            % 2
            == 0,
            1.0,
            -1.0,
        )
        unit[kinds["square"]] = sq[kinds["square"]] * adversaries.signs[kinds["square"]]
        unit[kinds["sine"]] = np.sin(adversaries.omega * t + adversaries.phase)[kinds["sine"]]
        unit[kinds["walk"]] = walk[kinds["walk"]]
        out = kinds["outward"]
        unit[out, 0] = -np.sign(x[out, THETA] + 1e-12)
        unit[out, 1] = -np.sign(x[out, D_L] + 1e-12)
        unit[out, 2] = 1.0
        y = _observe(x) + unit * e_max
        adv = kinds["against_loop"]
        if adv.any():
            xa = x[adv]
            ya = _observe(xa)[:, None, :] + corners[None] * e_max  # (A, 8, 3)
            na = ya.shape[0]
            c8, u8, _ = policy(ya.reshape(-1, 3), np.repeat(v_lead[adv], 8))
            nx = system.step(np.repeat(xa, 8, axis=0), c8, u8).reshape(na, 8, STATE_DIM)
            pick = system.value(nx).argmax(axis=1)
            y[adv] = ya[np.arange(na), pick]
        c, u, flag = policy(y, v_lead)
        flagged += flag
        x = system.step(x, c, u)
        left_lat |= system.level(x) > 1.0 + 1e-9
        left_gap |= x[:, D_F] < system.d_safe
        departed |= np.abs(x[:, D_L]) >= 1.75
        collided |= x[:, D_F] <= system.vehicle_length
    return LaneResult(left_lat | left_gap, left_lat, left_gap, departed, collided, flagged)
