"""Full-order output-feedback H-infinity synthesis as an LMI (cvxpy + clarabel).

The paper's condition (13) is bilinear in the controller matrices and the Lyapunov matrix.
It is made convex by the change of variables of Scherer, Gahinet and Chilali (IEEE TAC 42(7),
1997): with the closed-loop Lyapunov matrix ``P = [[X, N], [N', *]]``,
``P^-1 = [[Y, M], [M', *]]`` and

    K_hat = N Ac M' + N Bc C2 Y + X B2 Cc M' + X (A + B2 Dc C2) Y
    L_hat = N Bc + X B2 Dc,   M_hat = Cc M' + Dc C2 Y,   N_hat = Dc

the bounded-real inequality of the closed loop becomes linear in ``X, Y, K_hat, L_hat, M_hat,
N_hat``. The inputs are weighted: the dissipation inequality solved is

    d/dt V + |z|^2 - g |w_perf|^2 - |w_other|^2 < 0

so that ``g = gamma^2`` applies to the performance inputs only. With every input a performance
input this is the plain ``||T_zw||inf < gamma``; with the uncertainty channels scaled by the
S-procedure multiplier (see :mod:`design.synthesis`) it is the robust performance condition.

Everything here works on an already scaled generalized plant; no units.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import scipy.linalg as sla

from design.errors import InfeasibleError

__all__ = ["GeneralizedPlant", "HinfLmi", "LmiSolution", "solve_hinf_lmi", "recover_controller"]

log = logging.getLogger(__name__)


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


def _build(mats: dict, perf: np.ndarray, strictly_proper: bool, eps: float, bound: float,
           gamma_max) -> tuple[cp.Problem, dict]:
    """The synthesis LMI; ``mats`` are numpy arrays or cvxpy Parameters of the plant."""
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
        Bn, An, m43 = B1, A, D11
        m42 = C1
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
    coupling = cp.bmat([[Y, np.eye(n)], [np.eye(n), X]])
    cons = [
        0.5 * (big + big.T) << -eps * np.eye(size),
        coupling >> eps * np.eye(2 * n),
        X << bound * np.eye(n),
        Y << bound * np.eye(n),
    ]
    if gamma_max is None:
        objective = cp.Minimize(g)
    else:
        cons.append(g <= gamma_max)
        objective = cp.Minimize(cp.trace(X) + cp.trace(Y))
    return cp.Problem(objective, cons), dict(X=X, Y=Y, Kh=Kh, Lh=Lh, Mh=Mh, Nh=Nh, g=g)


def _run(prob: cp.Problem, v: dict, nu: int, ny: int) -> LmiSolution:
    # cvxpy warns "Solution may be inaccurate" for OPTIMAL_INACCURATE; the status is kept and
    # every recovered controller is verified independently, so the warning goes to the log
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            prob.solve(solver=cp.CLARABEL)
        except cp.error.SolverError as exc:
            raise InfeasibleError(f"clarabel failed on the synthesis LMI: {exc}") from exc
    for w in caught:
        log.debug("cvxpy: %s", w.message)
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or v["g"].value is None:
        raise InfeasibleError(f"synthesis LMI is {prob.status}")
    Nv = np.zeros((nu, ny)) if v["Nh"] is None else np.asarray(v["Nh"].value)
    return LmiSolution(float(np.sqrt(max(v["g"].value, 0.0))), np.asarray(v["X"].value),
                       np.asarray(v["Y"].value), np.asarray(v["Kh"].value),
                       np.asarray(v["Lh"].value), np.asarray(v["Mh"].value), Nv, prob.status)


_MATS = ("A", "B1", "B2", "C1", "C2", "D11", "D12", "D21")


class HinfLmi:
    """The strictly proper synthesis LMI compiled once, re-solved for plants of one shape.

    cvxpy compiles a parametrized (DPP) problem once; each :meth:`solve` only sets the plant
    matrices, which is what makes the lambda search cheap.
    """

    def __init__(self, perf_inputs: np.ndarray, *, eps: float = 1e-7, bound: float = 1e4):
        self.perf = np.asarray(perf_inputs, dtype=bool)
        self.eps, self.bound = eps, bound
        self._problems: dict[tuple, tuple] = {}

    def _problem(self, plant: GeneralizedPlant, backoff: bool) -> tuple:
        key = (tuple(getattr(plant, k).shape for k in _MATS), backoff)
        if key not in self._problems:
            params = {k: cp.Parameter(getattr(plant, k).shape) for k in _MATS}
            gmax = cp.Parameter(nonneg=True) if backoff else None
            prob, v = _build(params, self.perf, True, self.eps, self.bound, gmax)
            self._problems[key] = (prob, v, params, gmax)
        return self._problems[key]

    def solve(self, plant: GeneralizedPlant, gamma_max: float | None = None) -> LmiSolution:
        """Minimize gamma, or (``gamma_max`` given) the conditioning objective at that gamma."""
        prob, v, params, gmax = self._problem(plant, gamma_max is not None)
        for k in _MATS:
            params[k].value = getattr(plant, k)
        if gmax is not None:
            gmax.value = gamma_max**2
        return _run(prob, v, plant.B2.shape[1], plant.C2.shape[0])


def solve_hinf_lmi(plant: GeneralizedPlant, perf_inputs: np.ndarray, *,
                   strictly_proper: bool = True, gamma_max: float | None = None,
                   eps: float = 1e-7, bound: float = 1e4) -> LmiSolution:
    """Solve the weighted bounded-real synthesis LMI once.

    Parameters
    ----------
    plant : GeneralizedPlant
        Scaled generalized plant (entries of order one work best).
    perf_inputs : array of bool
        Which exogenous inputs carry ``gamma^2``; the others have weight 1.
    strictly_proper : bool
        Force ``Dc = 0`` so the controller rolls off.
    gamma_max : float, optional
        ``None``: minimize gamma. Otherwise keep ``gamma <= gamma_max`` and minimize
        ``trace(X) + trace(Y)``, which keeps the recovered controller well conditioned.
    eps : float
        Strictness margin of the inequalities.
    bound : float
        ``X, Y <= bound I`` so that degenerate problems stay bounded.

    Returns
    -------
    LmiSolution

    Raises
    ------
    InfeasibleError
        The solver found the LMI infeasible or failed.
    """
    perf = np.asarray(perf_inputs, dtype=bool)
    if perf.shape != (plant.B1.shape[1],):
        raise ValueError(f"perf_inputs must have {plant.B1.shape[1]} entries, got {perf.shape}")
    mats = {k: getattr(plant, k) for k in _MATS}
    gmax = None if gamma_max is None else gamma_max**2
    prob, v = _build(mats, perf, strictly_proper, eps, bound, gmax)
    return _run(prob, v, plant.B2.shape[1], plant.C2.shape[0])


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
