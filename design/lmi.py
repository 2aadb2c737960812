"""The LMIs of the robust synthesis (cvxpy + clarabel), on already scaled data, no units.

Synthesis (fixed multipliers)
-----------------------------
Full-order output feedback is made convex by the change of variables of Scherer, Gahinet and
Chilali (IEEE TAC 42(7), 1997): with the closed-loop Lyapunov matrix ``P = [[X, N], [N', *]]``,
``P^-1 = [[Y, M], [M', *]]`` and

    K_hat = N Ac M' + N Bc C2 Y + X B2 Cc M' + X (A + B2 Dc C2) Y
    L_hat = N Bc + X B2 Dc,   M_hat = Cc M' + Dc C2 Y,   N_hat = Dc

the bounded-real inequality of the closed loop becomes linear in ``X, Y, K_hat, L_hat, M_hat,
N_hat``. The inputs are weighted: the dissipation inequality solved is

    d/dt V + |z|^2 - g |w_perf|^2 - |w_other|^2 < 0

so ``g = gamma^2`` applies to the performance inputs only; the uncertainty channels come
already scaled by their multipliers (:mod:`design.synthesis`).

The optimum of a strictly proper problem is approached only as some controller poles go to
infinity, where ``I - X Y`` becomes singular and the recovery breaks down. The solve therefore
keeps away from that boundary: ``[[Y, mu I], [mu I, X]] >= 0`` with ``mu = 1 + margin`` (so
every eigenvalue of ``X Y`` is at least ``mu^2`` and ``sigma_min(I - X Y) >= mu^2 - 1``) and
``X, Y <= b I``, hence ``cond(I - X Y) <= (1 + b^2) / (mu^2 - 1)``. The price is a slightly
larger gamma; the controller that comes out has finite, discretizable poles.

Analysis (fixed controller)
---------------------------
For a fixed closed loop with inputs ``[w, p_1..p_m]`` and outputs ``[z, q_1..q_m]`` the robust
performance certificate with one multiplier ``l_i > 0`` per uncertainty channel is

    d/dt (x' P x) + |z|^2 + sum_i l_i |q_i|^2 - g |w|^2 - sum_i l_i |p_i|^2 < 0,

linear in ``P, l, g``: the D-scale step of the alternation. :class:`AnalysisLmi` solves its
frequency-domain form (KYP lemma, one small LMI per frequency) on a dense grid; the result is
checked exactly by
:func:`scaled_norm` (the bounded-real lemma, slycot's ``ab13dd`` through python-control), never
taken on the solver's word.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass

import control
import cvxpy as cp
import numpy as np
import scipy.linalg as sla
from scipy.optimize import minimize

from design.errors import InfeasibleError

__all__ = ["GeneralizedPlant", "HinfLmi", "LmiSolution", "AnalysisLmi", "AnalysisSolution",
           "ClosedLoop", "closed_loop", "recover_controller", "scaled_norm", "solve_hinf_lmi",
           "state_balancing"]

log = logging.getLogger(__name__)

#: clarabel settings: an interior point stopped by slow progress close to the optimum is
#: accepted at the reduced tolerances (every result is checked independently afterwards).
#: The LMIs here have a few hundred variables: clarabel's chordal decomposition splits the
#: two dense PSD blocks into ten smaller cones and needs a third more iterations to no gain,
#: and a second factorization thread only contends with the first on a 2-core bench PC
#: (together 0.13 s -> 0.05 s per solve, the same optimum to 1e-5).
SOLVER_SETTINGS = dict(reduced_tol_gap_abs=1e-5, reduced_tol_gap_rel=1e-5,
                       reduced_tol_feas=1e-6, max_iter=300,
                       chordal_decomposition_enable=False, max_threads=1)


@dataclass(frozen=True)
class GeneralizedPlant:
    """``x' = A x + B1 w + B2 u``, ``z = C1 x + D11 w + D12 u``, ``y = C2 x + D21 w`` (D22 = 0)."""

    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C1: np.ndarray
    C2: np.ndarray
    D11: np.ndarray
    D12: np.ndarray
    D21: np.ndarray

    @property
    def n(self) -> int:
        return self.A.shape[0]

    def transformed(self, T: np.ndarray, time_scale: float = 1.0) -> GeneralizedPlant:
        """State change ``x = T x_s`` and time unit ``1/time_scale`` (``s = time_scale s_s``)."""
        Ti = np.linalg.inv(T)
        c = 1.0 / time_scale
        return GeneralizedPlant(c * Ti @ self.A @ T, c * Ti @ self.B1, c * Ti @ self.B2,
                                self.C1 @ T, self.C2 @ T, self.D11, self.D12, self.D21)


@dataclass(frozen=True)
class LmiSolution:
    """Solution of the synthesis LMI (in the coordinates of the plant it was solved for)."""

    gamma: float
    X: np.ndarray
    Y: np.ndarray
    K_hat: np.ndarray
    L_hat: np.ndarray
    M_hat: np.ndarray
    N_hat: np.ndarray
    status: str


_MATS = ("A", "B1", "B2", "C1", "C2", "D11", "D12", "D21")


def _solve(prob: cp.Problem, what: str) -> None:
    """Run clarabel; a failure or a non-optimal status is an :class:`InfeasibleError`."""
    # cvxpy warns "Solution may be inaccurate" for OPTIMAL_INACCURATE; the status is kept and
    # every result is checked independently, so the warning goes to the debug log
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            prob.solve(solver=cp.CLARABEL, **SOLVER_SETTINGS)
        except cp.error.SolverError as exc:
            raise InfeasibleError(f"clarabel failed on the {what} LMI: {exc}") from exc
    for w in caught:
        log.debug("cvxpy: %s", w.message)
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        raise InfeasibleError(f"the {what} LMI is {prob.status}")


def _build(mats: dict, perf: np.ndarray, strictly_proper: bool, eps: float, bound: float,
           margin: float) -> tuple[cp.Problem, dict]:
    """The synthesis LMI (minimize gamma^2); ``mats`` are numpy arrays or cvxpy Parameters."""
    A, B1, B2, C1, C2 = (mats[k] for k in ("A", "B1", "B2", "C1", "C2"))
    D11, D12, D21 = mats["D11"], mats["D12"], mats["D21"]
    n, nw, nz = A.shape[0], B1.shape[1], C1.shape[0]
    nu, ny = B2.shape[1], C2.shape[0]
    X = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((n, n), symmetric=True)
    Kh = cp.Variable((n, n))
    Lh = cp.Variable((n, ny))
    Mh = cp.Variable((nu, n))
    g = cp.Variable(nonneg=True)
    if strictly_proper:
        Nh = None
        Bn, An, m42, m43 = B1, A, C1, D11
    else:
        Nh = cp.Variable((nu, ny))
        Bn = B1 + B2 @ Nh @ D21
        An = A + B2 @ Nh @ C2
        m42 = C1 + D12 @ Nh @ C2
        m43 = D11 + D12 @ Nh @ D21
    m11 = A @ Y + Y @ A.T + B2 @ Mh + Mh.T @ B2.T
    m21 = Kh + An.T
    m22 = A.T @ X + X @ A + Lh @ C2 + C2.T @ Lh.T
    m31 = Bn.T
    m32 = (X @ B1 + Lh @ D21).T
    m41 = C1 @ Y + D12 @ Mh
    gam_in = cp.diag(cp.hstack([g if p else 1.0 for p in perf]))
    big = cp.bmat([
        [m11, m21.T, m31.T, m41.T],
        [m21, m22, m32.T, m42.T],
        [m31, m32, -gam_in, m43.T],
        [m41, m42, m43, -np.eye(nz)],
    ])
    size = 2 * n + nw + nz
    eye = np.eye(n)
    mu = 1.0 + margin
    cons = [
        0.5 * (big + big.T) << -eps * np.eye(size),
        cp.bmat([[Y, mu * eye], [mu * eye, X]]) >> (eps if margin == 0.0 else 0.0) * np.eye(2 * n),
        X << bound * eye,
        Y << bound * eye,
    ]
    return cp.Problem(cp.Minimize(g), cons), dict(X=X, Y=Y, Kh=Kh, Lh=Lh, Mh=Mh, Nh=Nh, g=g)


def _solution(prob: cp.Problem, v: dict, nu: int, ny: int) -> LmiSolution:
    _solve(prob, "synthesis")
    if v["g"].value is None:
        raise InfeasibleError(f"the synthesis LMI is {prob.status}")
    Nv = np.zeros((nu, ny)) if v["Nh"] is None else np.asarray(v["Nh"].value)
    return LmiSolution(float(np.sqrt(max(v["g"].value, 0.0))), np.asarray(v["X"].value),
                       np.asarray(v["Y"].value), np.asarray(v["Kh"].value),
                       np.asarray(v["Lh"].value), np.asarray(v["Mh"].value), Nv, prob.status)


class HinfLmi:
    """The strictly proper synthesis LMI compiled once, re-solved for plants of one shape.

    cvxpy compiles a parametrized (DPP) problem once; each :meth:`solve` only sets the plant
    matrices, which is what makes the multiplier search cheap.

    Parameters
    ----------
    perf_inputs : array of bool
        Which exogenous inputs carry ``gamma^2``.
    margin : float
        Coupling margin ``mu - 1`` (see the module docstring); 0 drops it.
    bound : float
        ``X, Y <= bound I``.
    eps : float
        Strictness of the matrix inequality.
    """

    def __init__(self, perf_inputs: np.ndarray, *, margin: float = 1e-3, bound: float = 1e3,
                 eps: float = 1e-7):
        self.perf = np.asarray(perf_inputs, dtype=bool)
        self.margin, self.bound, self.eps = margin, bound, eps
        self._problems: dict[tuple, tuple] = {}

    def _problem(self, plant: GeneralizedPlant) -> tuple:
        key = tuple(getattr(plant, k).shape for k in _MATS)
        if key not in self._problems:
            params = {k: cp.Parameter(getattr(plant, k).shape) for k in _MATS}
            prob, v = _build(params, self.perf, True, self.eps, self.bound, self.margin)
            self._problems[key] = (prob, v, params)
        return self._problems[key]

    def solve(self, plant: GeneralizedPlant) -> LmiSolution:
        """Minimize gamma for ``plant`` (raises :class:`InfeasibleError`)."""
        prob, v, params = self._problem(plant)
        for k in _MATS:
            params[k].value = getattr(plant, k)
        return _solution(prob, v, plant.B2.shape[1], plant.C2.shape[0])


def solve_hinf_lmi(plant: GeneralizedPlant, perf_inputs: np.ndarray, *,
                   strictly_proper: bool = True, margin: float = 1e-3, bound: float = 1e3,
                   eps: float = 1e-7) -> LmiSolution:
    """Solve the weighted bounded-real synthesis LMI once (minimize gamma).

    Parameters
    ----------
    plant : GeneralizedPlant
        Scaled generalized plant (entries of order one work best).
    perf_inputs : array of bool
        Which exogenous inputs carry ``gamma^2``; the others have weight 1.
    strictly_proper : bool
        Force ``Dc = 0`` so the controller rolls off.
    margin, bound, eps : float
        Coupling margin, bound on ``X, Y`` and strictness (see :class:`HinfLmi`).

    Raises
    ------
    InfeasibleError
        The solver found the LMI infeasible or failed.
    """
    perf = np.asarray(perf_inputs, dtype=bool)
    if perf.shape != (plant.B1.shape[1],):
        raise ValueError(f"perf_inputs must have {plant.B1.shape[1]} entries, got {perf.shape}")
    mats = {k: getattr(plant, k) for k in _MATS}
    prob, v = _build(mats, perf, strictly_proper, eps, bound, margin)
    return _solution(prob, v, plant.B2.shape[1], plant.C2.shape[0])


def recover_controller(plant: GeneralizedPlant, sol: LmiSolution
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Controller ``(Ac, Bc, Cc, Dc)`` from the LMI variables (``u = K y``).

    ``N M' = I - X Y`` is factored by an SVD split evenly between ``N`` and ``M`` so both
    factors carry the same condition number (the square root of that of ``I - X Y``).
    """
    A, B2, C2 = plant.A, plant.B2, plant.C2
    X, Y = sol.X, sol.Y
    n = A.shape[0]
    U, sv, Vt = np.linalg.svd(np.eye(n) - X @ Y)
    if sv[-1] <= 1e-12 * max(sv[0], 1.0):
        raise InfeasibleError("I - X Y is singular: the LMI solution sits on its boundary")
    root = np.sqrt(sv)
    N = U * root
    Mt = root[:, None] * Vt  # M' (transpose of M)
    Dc = sol.N_hat
    Bc = np.linalg.solve(N, sol.L_hat - X @ B2 @ Dc)
    Cc = sla.solve(Mt.T, (sol.M_hat - Dc @ C2 @ Y).T).T
    inner = sol.K_hat - X @ (A + B2 @ Dc @ C2) @ Y - N @ Bc @ C2 @ Y - X @ B2 @ Cc @ Mt
    Ac = sla.solve(Mt.T, np.linalg.solve(N, inner).T).T
    log.debug("recovered controller: cond(I - XY) = %.3g", sv[0] / sv[-1])
    return Ac, Bc, Cc, Dc


# -- analysis at a fixed controller ---------------------------------------------------------------


@dataclass(frozen=True)
class ClosedLoop:
    """``x' = A x + B [w; p]``, ``[z; q] = C x + D [w; p]`` with ``n_perf`` performance outputs
    first and one uncertainty output per uncertainty input last (``m`` of each)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    n_perf: int
    m: int

    def response(self, w: np.ndarray) -> np.ndarray:
        """Frequency response ``M(j w)`` at ``w`` [rad per time unit], shape (K, out, in)."""
        jw = 1j * np.asarray(w, dtype=float)
        n = self.A.shape[0]
        X = np.linalg.solve(jw[:, None, None] * np.eye(n)[None] - self.A[None],
                            np.broadcast_to(self.B, (jw.size, *self.B.shape)))
        return self.C[None] @ X + self.D[None]

    def balanced(self) -> ClosedLoop:
        """The same loop after a diagonal (power-of-two) balancing of its states."""
        d = state_balancing(np.block([[self.A, self.B], [self.C, self.D]]), self.A.shape[0])
        return ClosedLoop(self.A * d[None, :] / d[:, None], self.B / d[:, None],
                          self.C * d[None, :], self.D, self.n_perf, self.m)


def state_balancing(big: np.ndarray, n: int, iterations: int = 30) -> np.ndarray:
    """Diagonal state scaling (powers of two) equalizing row and column norms of the state
    part of a system matrix ``[[A, B], [C, D]]``; inputs and outputs are left alone."""
    d = np.ones(n)
    for _ in range(iterations):
        M = big.copy()
        M[:n, :] = M[:n, :] / d[:, None]
        M[:, :n] = M[:, :n] * d[None, :]
        col = np.linalg.norm(M[:, :n], axis=0) + 1e-300
        row = np.linalg.norm(M[:n, :], axis=1) + 1e-300
        f = 2.0 ** np.round(np.log2(np.sqrt(row / col)))
        if np.all(f == 1.0):
            break
        d = d * f
    return d


def closed_loop(plant: GeneralizedPlant, controller: tuple, n_perf: int, m: int) -> ClosedLoop:
    """Close ``plant`` with ``u = K y``, ``K = (Ac, Bc, Cc, Dc)`` in the plant's coordinates."""
    Ac, Bc, Cc, Dc = (np.atleast_2d(np.asarray(x, dtype=float)) for x in controller)
    p = plant
    A = np.block([[p.A + p.B2 @ Dc @ p.C2, p.B2 @ Cc], [Bc @ p.C2, Ac]])
    B = np.vstack([p.B1 + p.B2 @ Dc @ p.D21, Bc @ p.D21])
    C = np.hstack([p.C1 + p.D12 @ Dc @ p.C2, p.D12 @ Cc])
    D = p.D11 + p.D12 @ Dc @ p.D21
    return ClosedLoop(A, B, C, D, n_perf, m)


@dataclass(frozen=True)
class AnalysisSolution:
    """Result of :class:`AnalysisLmi`: ``gamma`` and one multiplier per channel."""

    gamma: float
    multipliers: np.ndarray
    status: str


class AnalysisLmi:
    """Robust performance of a fixed loop with per-channel multipliers (the D-scale step).

    By the KYP lemma the state-space certificate of the module docstring exists for fixed
    multipliers ``l`` and ``g = gamma^2`` exactly when, at every frequency,

        M(j w)^H diag(1, l) M(j w) <= diag(g, l)

    (``M`` the loop's response from ``[w; p]`` to ``[z; q]``): a linear matrix inequality in
    ``(g, l)`` per frequency, with no Lyapunov matrix. With one performance input its smallest
    ``g`` at one frequency has a closed form (a Schur complement):

        g_k(l) = Q_ww + Q_wp (diag(l) - Q_pp)^-1 Q_pw,    Q = M^H diag(1, l) M,

    feasible only where ``diag(l) - Q_pp > 0`` (robust stability at that frequency). The
    sublevel sets ``{l : max_k g_k(l) <= g}`` are convex (each is an LMI in ``l``), so
    ``gamma(l)^2 = max_k g_k(l)`` is quasi-convex and has no spurious local minima; it is
    minimized over ``log l`` by Nelder-Mead on a dense logarithmic grid (four numbers, no
    interior-point solver, no conditioning trouble however stiff the loop). What happens
    between grid points is settled by :func:`scaled_norm`, which checks the result exactly on
    the state space; the gamma a synthesis reports is the one that check certifies.

    Parameters
    ----------
    max_ratio : float
        Bound on the ratio of any two multipliers (keeps the scales, and the next synthesis,
        well conditioned).
    grid : ndarray, optional
        Frequencies of the scaled problem [rad per time unit]; 200 points from 1e-5 to 1e4
        by default (0.0016 Hz to 1.6 MHz at the default time unit of 1 ms).
    """

    def __init__(self, *, max_ratio: float = 1e6, grid: np.ndarray | None = None):
        self.max_ratio = max_ratio
        self.grid = np.logspace(-5.0, 4.0, 200) if grid is None else np.asarray(grid, float)

    def gamma(self, M: np.ndarray, n_perf: int, log_l: np.ndarray) -> float:
        """``gamma(l)`` on the grid for responses ``M`` (K, n_out, 1 + m); inf if infeasible."""
        lam = np.exp(log_l)
        m = lam.size
        Mz, Mq = M[:, :n_perf, :], M[:, n_perf:, :]
        Q = np.conj(np.swapaxes(Mz, 1, 2)) @ Mz + np.conj(np.swapaxes(Mq, 1, 2)) @ (
            lam[None, :, None] * Mq)
        R = np.diag(lam)[None] - Q[:, 1:, 1:]
        try:
            Lc = np.linalg.cholesky(R)
        except np.linalg.LinAlgError:
            return math.inf
        y = np.linalg.solve(Lc, Q[:, 1:, :1])
        g = Q[:, 0, 0].real + np.sum(np.abs(y) ** 2, axis=(1, 2))
        return float(np.sqrt(max(np.max(g), 0.0))) if m else float(np.sqrt(np.max(g)))

    def solve(self, loop: ClosedLoop) -> AnalysisSolution:
        """Minimize gamma over the multipliers, from ``l = 1`` (the scales the loop has).

        Raises
        ------
        InfeasibleError
            The loop is unstable, or no multipliers near the starting ones certify it.
        """
        if np.max(np.linalg.eigvals(loop.A).real) >= 0.0:
            raise InfeasibleError("the closed loop is unstable")
        if loop.B.shape[1] - loop.m != 1:
            raise ValueError("the analysis handles one performance input")
        cl = loop.balanced()
        M = cl.response(self.grid)
        span = math.log(self.max_ratio)

        def cost(y: np.ndarray) -> float:
            excess = max(0.0, float(np.max(y) - np.min(y)) - span)
            return self.gamma(M, cl.n_perf, y) + 1e3 * excess

        y0 = np.zeros(cl.m)
        g0 = cost(y0)
        start = y0
        if not math.isfinite(g0):  # look for a feasible start along the diagonal
            for t in (1.0, -1.0, 3.0, -3.0, 6.0, -6.0):
                if math.isfinite(cost(np.full(cl.m, t))):
                    start = np.full(cl.m, t)
                    break
            else:
                raise InfeasibleError("no multipliers near the synthesis scales certify the "
                                      "loop (it is not robustly stable)")
        simplex = np.vstack([start] + [start + 1.5 * e for e in np.eye(cl.m)])
        res = minimize(cost, start, method="Nelder-Mead",
                       options={"initial_simplex": simplex, "xatol": 1e-2, "fatol": 1e-5,
                                "maxfev": 400})
        y = res.x if res.fun <= cost(start) else start
        return AnalysisSolution(float(cost(y)), np.exp(y), "nelder-mead")


def scaled_norm(loop: ClosedLoop, gamma: float, multipliers: np.ndarray) -> float:
    """``||diag(1, sqrt(l)) T diag(1/gamma, 1/sqrt(l))||inf`` of the loop (slycot ``ab13dd``).

    By the bounded-real lemma the analysis certificate at ``(gamma, l)`` exists if and only if
    this is below one, so it checks the solver's answer without trusting it. ``inf`` for an
    unstable loop.
    """
    if np.max(np.linalg.eigvals(loop.A).real) >= 0.0:
        return float("inf")
    sq = np.sqrt(np.asarray(multipliers, dtype=float))
    nw_perf = loop.B.shape[1] - loop.m
    out = np.concatenate([np.ones(loop.n_perf), sq])
    inp = np.concatenate([np.full(nw_perf, 1.0 / gamma), 1.0 / sq])
    cl = loop.balanced()
    sys = control.ss(cl.A, cl.B * inp[None, :], out[:, None] * cl.C,
                     out[:, None] * cl.D * inp[None, :])
    return float(control.linfnorm(sys, tol=1e-8)[0])
