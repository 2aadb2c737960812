"""The files engineers exchange, design side: design.json read back as python-control objects,
and a MATLAB file of the design, the board's registers and the identified plant.

``load(path)`` reads a design.json (the layout ``design.pipeline.DesignResult.to_dict()``
writes, docs/design_steps.md) or a .mat file written by :func:`write_mat`, and returns a
:class:`LoadedDesign`. ``write_mat(path, design, identified=None, sweep=None)`` writes the
.mat file with ``scipy.io.savemat`` (MATLAB 5 format, which MATLAB, Octave and scipy read);
its variables are listed in docs/sweep.md and :data:`MAT_VARIABLES`.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import control
import numpy as np
import scipy.io
import scipy.signal as sig

from design.errors import DesignError
from design.fixedpoint import BoardFormat, QuantizedController
from design.loop import controller_ss, discrete_plant

if TYPE_CHECKING:
    from design.identify import Identification
    from design.sweep import SweepResult

log = logging.getLogger(__name__)

__all__ = ["DesignFileError", "LoadedDesign", "MAT_VARIABLES", "load", "write_mat"]


class DesignFileError(DesignError):
    """A design file is missing, unreadable or lacks a key."""


#: The .mat file's variables (name: meaning); docs/sweep.md has the same table.
MAT_VARIABLES: dict[str, str] = {
    "C_num": "continuous controller C(s) numerator, descending powers of s, V per m/s",
    "C_den": "continuous controller C(s) denominator",
    "C_A": "C(s) state space A", "C_B": "C(s) state space B", "C_C": "C(s) state space C",
    "C_D": "C(s) state space D",
    "W_num": "weight W(s) numerator", "W_den": "weight W(s) denominator",
    "k_c": "compensated actuator gain the design was made for",
    "Ts": "board loop period, s", "rate_hz": "board loop rate, Hz",
    "Cd_sos": "discrete controller as the board runs it, second-order sections "
              "[b0 b1 b2 1 a1 a2] per row, V per m/s (from the integers)",
    "Cd_z": "discrete controller zeros (z plane)", "Cd_p": "discrete controller poles",
    "Cd_k": "discrete controller zpk gain",
    "Cd_num": "discrete controller numerator in z (polynomial: loses accuracy near z = 1)",
    "Cd_den": "discrete controller denominator in z",
    "Q_sections": "board registers: int32 b0 b1 b2 a1 a2 per section, Q(coef_frac)",
    "Q_shifts": "board registers: int8 numerator shift per section",
    "Q_gain": "board register: int32 gain, Q(gain_frac)",
    "Q_format": "struct: the board format (BoardFormat fields)",
    "id_k": "identified k, m/(s^2 A)", "id_alpha": "identified alpha, 1/s",
    "id_beta": "identified beta, 1/s^2",
    "id_std": "standard uncertainties of [k alpha beta]",
    "id_ci": "confidence intervals, rows k alpha beta, columns low high",
    "id_confidence": "level of id_ci",
    "id_Kc": "K_c = k / k_nominal", "id_Kc_ci": "its interval [low high]",
    "id_mode": "secondary mode [g f_hz Q] (0 x 3 when none was kept)",
    "id_P_num": "identified actuator P(s) (+ mode) numerator, (m/s)/A",
    "id_P_den": "identified actuator P(s) denominator",
    "id_G_num": "identified plant K_v V_f P(s) numerator, V to m/s",
    "id_G_den": "identified plant denominator",
    "id_Gd_A": "identified discrete plant (ZOH, delay) state space A, at Ts",
    "id_Gd_B": "identified discrete plant B", "id_Gd_C": "identified discrete plant C",
    "id_Gd_D": "identified discrete plant D",
    "id_chi2": "chi-square of the fit", "id_dof": "its degrees of freedom",
    "id_pm_deg": "measured phase margin, deg", "id_gm_db": "measured gain margin, dB (Inf: "
                                                           "none in the band)",
    "id_crossover_hz": "measured gain crossovers, Hz",
    "meas_f_hz": "sweep frequencies, Hz",
    "meas_T": "measured T (complex)", "meas_S": "measured S", "meas_L": "measured L",
    "meas_G": "measured plant G, V to m/s",
    "meas_T_std": "uncertainty of T", "meas_G_std": "uncertainty of G",
    "meas_coherence": "coherence at each point",
}


@dataclass(frozen=True)
class LoadedDesign:
    """A design read back from a file, as python-control objects.

    Attributes
    ----------
    controller : control.StateSpace
        Continuous C(s), V per m/s (from the state space when the file has it).
    controller_tf : control.TransferFunction
        Continuous C(s) from its num/den.
    weight : control.TransferFunction or None
        W(s).
    quantized : QuantizedController
        The board's integers and format.
    discrete_sos : ndarray (n, 6)
        C(z) as the board runs it, V per m/s, second-order sections (scipy/MATLAB layout).
    discrete_zpk : tuple (zeros, poles, gain)
    discrete_ss : control.StateSpace
        C(z) realized section by section (accurate near z = 1), ``dt = 1 / rate_hz``.
    discrete_tf : control.TransferFunction
        C(z) as one polynomial ratio (convenient, less accurate for poles near z = 1).
    rate_hz : float
    k_c : float or None
    raw : dict
        The file's content as read.
    """

    controller: control.StateSpace
    controller_tf: control.TransferFunction
    weight: control.TransferFunction | None
    quantized: QuantizedController
    discrete_sos: np.ndarray
    discrete_zpk: tuple[np.ndarray, np.ndarray, float]
    discrete_ss: control.StateSpace
    discrete_tf: control.TransferFunction
    rate_hz: float
    k_c: float | None
    raw: dict

    @property
    def fmt(self) -> BoardFormat:
        """The board format the integers are for."""
        return self.quantized.fmt


def _get(d: Mapping, dotted: str) -> Any:
    cur: Any = d
    for part in dotted.split("."):
        if not isinstance(cur, Mapping) or part not in cur:
            raise DesignFileError(f"design file has no {dotted}")
        cur = cur[part]
    return cur


def _poly(x: Any, name: str) -> np.ndarray:
    a = np.atleast_1d(np.asarray(x, dtype=float)).ravel()
    if a.size == 0 or not np.all(np.isfinite(a)):
        raise DesignFileError(f"{name} must be a non-empty list of finite numbers")
    return a


def _format(values: Mapping) -> BoardFormat:
    known = {f.name for f in fields(BoardFormat)}
    vals = {}
    for k, v in values.items():
        if k not in known:
            raise DesignFileError(f"unknown board format key in the design file: {k}")
        typ = type(getattr(BoardFormat(), k))
        vals[k] = str(v) if typ is str else typ(np.asarray(v).item())
    return BoardFormat(**vals)


def _assemble(raw: dict, c_num, c_den, c_ss, w_num, w_den, sections, shifts, gain,
              fmt: BoardFormat, rate_hz: float, k_c: float | None) -> LoadedDesign:
    try:
        q = QuantizedController(np.asarray(sections, dtype=np.int64),
                                np.asarray(shifts, dtype=np.int64), int(gain), fmt)
    except DesignError as exc:
        raise DesignFileError(f"discrete controller in the design file: {exc}") from None
    if abs(rate_hz - fmt.loop_rate_hz) > 1e-9 * fmt.loop_rate_hz:
        raise DesignFileError(f"discrete rate {rate_hz:g} Hz differs from the format's loop "
                              f"rate {fmt.loop_rate_hz:g} Hz")
    c_tf = control.tf(c_num, c_den)
    c = control.ss(*c_ss) if c_ss is not None else control.ss(c_tf)
    w = control.tf(w_num, w_den) if w_num is not None else None
    sos = q.sos_phys()
    z, p, k = q.zpk_phys()
    dt = 1.0 / rate_hz
    num, den = sig.sos2tf(sos)
    return LoadedDesign(controller=c, controller_tf=c_tf, weight=w, quantized=q,
                        discrete_sos=sos, discrete_zpk=(z, p, k),
                        discrete_ss=controller_ss(q, dt),
                        discrete_tf=control.tf(num, den, dt), rate_hz=float(rate_hz),
                        k_c=k_c, raw=raw)


def _load_json(path: Path) -> LoadedDesign:
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DesignFileError(f"{path} is not valid JSON: {exc.msg} at line {exc.lineno}"
                              ) from None
    if not isinstance(raw, dict):
        raise DesignFileError(f"{path} does not hold a design (a JSON object)")
    return _from_dict(raw)


def _from_dict(raw: Mapping) -> LoadedDesign:
    """A LoadedDesign from a design.json dict."""
    raw = dict(raw)
    c_num = _poly(_get(raw, "controller.num"), "controller.num")
    c_den = _poly(_get(raw, "controller.den"), "controller.den")
    c_ss = None
    if isinstance(raw["controller"].get("state_space"), Mapping):
        st = raw["controller"]["state_space"]
        try:
            c_ss = tuple(np.atleast_2d(np.asarray(st[m], dtype=float)) for m in "ABCD")
        except KeyError as exc:
            raise DesignFileError(f"design file has no controller.state_space.{exc.args[0]}"
                                  ) from None
    w_num = w_den = None
    if "weight" in raw:
        w_num = _poly(_get(raw, "weight.num"), "weight.num")
        w_den = _poly(_get(raw, "weight.den"), "weight.den")
    fmt_d = _get(raw, "discrete.format")
    if not isinstance(fmt_d, Mapping):
        raise DesignFileError("discrete.format must be an object")
    k_c = raw.get("k_c")
    return _assemble(raw, c_num, c_den, c_ss, w_num, w_den, _get(raw, "discrete.sections"),
                     _get(raw, "discrete.shifts"), _get(raw, "discrete.gain"), _format(fmt_d),
                     float(_get(raw, "discrete.rate_hz")),
                     None if k_c is None else float(k_c))


def _load_mat(path: Path) -> LoadedDesign:
    try:
        m = scipy.io.loadmat(str(path), squeeze_me=False, struct_as_record=False)
    except (ValueError, OSError) as exc:
        raise DesignFileError(f"{path} is not a readable .mat file: {exc}") from None
    need = ("C_num", "C_den", "Q_sections", "Q_shifts", "Q_gain", "Q_format", "rate_hz")
    missing = [v for v in need if v not in m]
    if missing:
        raise DesignFileError(f"{path} lacks {', '.join(missing)} (not written by write_mat?)")
    st = m["Q_format"][0, 0]
    fmt = _format({f: getattr(st, f).item() if getattr(st, f).size == 1 else
                   str(getattr(st, f)[0]) for f in st._fieldnames})
    c_ss = tuple(m[f"C_{x}"] for x in "ABCD") if all(f"C_{x}" in m for x in "ABCD") else None
    raw = {k: v for k, v in m.items() if not k.startswith("__")}
    k_c = float(m["k_c"].item()) if "k_c" in m and m["k_c"].size else None
    return _assemble(raw, m["C_num"].ravel(), m["C_den"].ravel(), c_ss,
                     m["W_num"].ravel() if "W_num" in m else None,
                     m["W_den"].ravel() if "W_den" in m else None,
                     m["Q_sections"], m["Q_shifts"].ravel(), int(m["Q_gain"].item()), fmt,
                     float(m["rate_hz"].item()), k_c)


def load(path: str | Path) -> LoadedDesign:
    """Read a design file: design.json (``DesignResult.to_dict()``) or a :func:`write_mat` file.

    Parameters
    ----------
    path : str or Path
        ``.json`` or ``.mat``.

    Returns
    -------
    LoadedDesign

    Raises
    ------
    DesignFileError
        Missing or unreadable file, or a key the design needs is absent.
    """
    p = Path(path)
    if not p.is_file():
        raise DesignFileError(f"no design file at {p}")
    if p.suffix.lower() == ".mat":
        d = _load_mat(p)
    elif p.suffix.lower() == ".json":
        d = _load_json(p)
    else:
        raise DesignFileError(f"{p}: expected a .json or .mat design file")
    log.info("loaded design %s: C(s) order %d, %d discrete sections at %g Hz", p,
             d.controller.nstates, d.quantized.n_sections, d.rate_hz)
    return d


def _row(x) -> np.ndarray:
    return np.atleast_2d(np.asarray(x, dtype=float).ravel())


def _col(x) -> np.ndarray:
    a = np.asarray(x).ravel()
    return a.reshape(-1, 1)


def _tf_rows(sys: control.TransferFunction) -> tuple[np.ndarray, np.ndarray]:
    return _row(sys.num[0][0]), _row(sys.den[0][0])


def write_mat(path: str | Path, design: Mapping | LoadedDesign,
              identified: Identification | None = None,
              sweep: SweepResult | None = None) -> Path:
    """Write a design (and an identified plant, a measured sweep) to a MATLAB .mat file.

    Parameters
    ----------
    path : str or Path
        Output file (``.mat`` is appended if missing).
    design : mapping or LoadedDesign
        A design.json dict (``DesignResult.to_dict()``) or what :func:`load` returned.
    identified : design.identify.Identification, optional
        Adds the ``id_*`` variables.
    sweep : design.sweep.SweepResult, optional
        Adds the ``meas_*`` variables.

    Returns
    -------
    Path
        The file written.
    """
    if isinstance(design, LoadedDesign):
        d = design
    elif isinstance(design, Mapping):
        d = _from_dict(design)
    else:
        raise DesignFileError(f"write_mat needs a design dict or LoadedDesign, got "
                              f"{type(design).__name__}")
    out = Path(path)
    if out.suffix.lower() != ".mat":
        out = out.with_name(out.name + ".mat")
    c_num, c_den = _tf_rows(d.controller_tf)
    c = d.controller
    q = d.quantized
    fmt = q.fmt
    num, den = _tf_rows(d.discrete_tf)
    v: dict[str, Any] = {
        "C_num": c_num, "C_den": c_den,
        "C_A": np.atleast_2d(c.A), "C_B": np.atleast_2d(c.B), "C_C": np.atleast_2d(c.C),
        "C_D": np.atleast_2d(c.D),
        "Ts": 1.0 / d.rate_hz, "rate_hz": d.rate_hz,
        "Cd_sos": d.discrete_sos, "Cd_z": _col(d.discrete_zpk[0]).astype(complex),
        "Cd_p": _col(d.discrete_zpk[1]).astype(complex), "Cd_k": float(d.discrete_zpk[2]),
        "Cd_num": num, "Cd_den": den,
        "Q_sections": q.sections.astype(np.int32), "Q_shifts": _col(q.shifts).astype(np.int8),
        "Q_gain": np.int32(q.gain),
        "Q_format": {f.name: getattr(fmt, f.name) for f in fields(fmt)},
    }
    if d.weight is not None:
        v["W_num"], v["W_den"] = _tf_rows(d.weight)
    if d.k_c is not None:
        v["k_c"] = float(d.k_c)
    if identified is not None:
        v.update(_identified_vars(identified, fmt))
    if sweep is not None:
        v.update({"meas_f_hz": _col(sweep.freq_hz), "meas_T": _col(sweep.T),
                  "meas_S": _col(sweep.S), "meas_L": _col(sweep.L), "meas_G": _col(sweep.G),
                  "meas_T_std": _col(sweep.T_std), "meas_G_std": _col(sweep.G_std),
                  "meas_coherence": _col(sweep.coherence)})
    unknown = sorted(set(v) - set(MAT_VARIABLES))
    if unknown:  # every variable written is documented in MAT_VARIABLES (and docs/sweep.md)
        raise DesignFileError(f"undocumented .mat variable(s): {', '.join(unknown)}")
    scipy.io.savemat(str(out), v, do_compression=True, oned_as="column")
    log.info("wrote %s: %d variables", out, len(v))
    return out


def _identified_vars(ident: Identification, fmt: BoardFormat) -> dict[str, Any]:
    fit = ident.fit
    names = ("k", "alpha", "beta")
    pars = [fit.parameters[n] for n in names]
    p_sys = fit.actuator.tf()
    if fit.mode is not None:
        p_sys = p_sys + fit.mode.tf()
    g_sys = ident.plant_tf()
    gd = discrete_plant(g_sys, fmt)
    m = ident.margins

    def finite(x: float) -> float:
        return float(x) if math.isfinite(x) else float("inf")

    p_num, p_den = _tf_rows(control.tf(p_sys))
    g_num, g_den = _tf_rows(control.tf(g_sys))
    return {
        "id_k": fit.actuator.k, "id_alpha": fit.actuator.alpha, "id_beta": fit.actuator.beta,
        "id_std": _col([p.std for p in pars]),
        "id_ci": np.array([list(p.ci) for p in pars]),
        "id_confidence": fit.confidence,
        "id_Kc": ident.k_c.value, "id_Kc_ci": _row(ident.k_c.ci),
        "id_mode": (np.array([[fit.mode.g, fit.mode.freq_hz, fit.mode.q]]) if fit.mode
                    else np.zeros((0, 3))),
        "id_P_num": p_num, "id_P_den": p_den, "id_G_num": g_num, "id_G_den": g_den,
        "id_Gd_A": gd.A, "id_Gd_B": gd.B, "id_Gd_C": gd.C, "id_Gd_D": gd.D,
        "id_chi2": fit.chi2, "id_dof": float(fit.dof),
        "id_pm_deg": finite(m.phase_margin_deg), "id_gm_db": finite(m.gain_margin_db),
        "id_crossover_hz": _row(m.crossover_hz) if m.crossover_hz else np.zeros((1, 0)),
    }
