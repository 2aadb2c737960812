"""The true driver + fine actuator as a continuous state space and its exact ZOH discretization.

State ``x = [i_c, q, w]``: ``i_c`` the driver's low-pass output current (A) before its clip,
and the actuator in controllable form,

    di_c/dt = wc (kv u - i_c)           (driver: kv wc / (s + wc), u the DAC voltage, V)
    dq/dt   = w
    dw/dt   = i - alpha w - beta q       (i = clip(i_c, +-current_limit_a))
    v_f     = k w                        (m/s);   the displacement is x_f = k q (m)

so that ``v_f / i = k s / (s^2 + alpha s + beta)``, eq. (1).

**Lens-shift compensation during a seek.** In a drive the coarse (sled) motor follows the fine
actuator during a fine seek so that the lens does not stay shifted against its spring (the
paper's Fig. 2: the stepping motor "compensates the lens shift of the fine actuator"; Fig. 3
then leaves it out of the velocity loop). It is modelled as a sled position ``q_c`` following
the lens with a first-order lag ``tau`` (``[seek] sled_time_constant_ms``); spring and damper act
on the lens shift ``q_r = q - q_c`` relative to the sled, the beam velocity stays the lens'
absolute velocity ``k w``:

    dq_r/dt = w - q_r / tau
    dw/dt   = i - alpha (w - q_r / tau) - beta q_r

In that model the state ``q`` of the kernel is the lens shift ``q_r``; outside seeks the sled
stands still and the equations above reduce to eq. (1) around the sled's position.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from emulator.scenario import Scenario


@dataclass(frozen=True)
class PlantMatrices:
    """Exact zero-order-hold matrices for one loop tick.

    Attributes
    ----------
    ad3, bd3 : ndarray
        ``x[n+1] = ad3 x[n] + bd3 u[n]`` for the full state when the current stays in its limit.
    drv_a, drv_b : float
        The driver alone: ``i_c[n+1] = drv_a i_c[n] + drv_b u[n]``.
    ad2, bd2 : ndarray
        The actuator alone with a current held over the tick: ``[q, w][n+1] = ad2 [q, w] +
        bd2 i`` (used while the driver is clipping).
    k : float
        Actuator gain, v_f = k w.
    current_limit_a : float
        Driver output clip (A).
    """

    ad3: np.ndarray
    bd3: np.ndarray
    drv_a: float
    drv_b: float
    ad2: np.ndarray
    bd2: np.ndarray
    k: float
    current_limit_a: float


def continuous_state_space(scenario: Scenario, sled: bool = False
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A, B, C)`` of driver + actuator from DAC voltage (V) to v_f (m/s), without the clip;
    ``sled=True``: with the seek's lens-shift compensation (module docstring)."""
    a, d = scenario.actuator, scenario.driver
    wc = 2.0 * np.pi * d.cutoff_hz
    A = np.array([[-wc, 0.0, 0.0],
                  [0.0, 0.0, 1.0],
                  [1.0, -a.beta, -a.alpha]])
    tau_ms = scenario.seek.sled_time_constant_ms
    if sled and tau_ms > 0:
        r = 1.0 / (tau_ms * 1e-3)
        A[1, 1] = -r
        A[2, 1] = -a.beta + a.alpha * r
    B = np.array([wc * d.kv, 0.0, 0.0])
    C = np.array([0.0, 0.0, a.k])
    return A, B, C


def _zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A * dt
    M[:n, n] = B * dt
    E = expm(M)
    return E[:n, :n], E[:n, n]


@functools.lru_cache(maxsize=64)
def zoh_matrices(scenario: Scenario, sled: bool = False) -> PlantMatrices:
    """Exact ZOH discretization at the loop rate (matrix exponential of the augmented system);
    ``sled=True``: the seek-mode plant with lens-shift compensation.

    Memoized per (scenario, sled); the arrays are read-only, as they are shared."""
    A, B, _ = continuous_state_space(scenario, sled)
    dt = scenario.tick_s
    ad3, bd3 = _zoh(A, B, dt)
    ad2, bd2 = _zoh(A[1:, 1:], np.array([0.0, 1.0]), dt)
    for m in (ad3, bd3, ad2, bd2):
        m.flags.writeable = False
    return PlantMatrices(ad3=ad3, bd3=bd3, drv_a=float(ad3[0, 0]), drv_b=float(bd3[0]),
                         ad2=ad2, bd2=bd2, k=scenario.actuator.k,
                         current_limit_a=scenario.driver.current_limit_a)
