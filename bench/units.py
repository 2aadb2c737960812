"""The bench's unit conversions, for the edges only.

Code works in SI (m/s, s, V); figures for people (the summary, the report, the plots, the
terminal, the configuration's ``*_mm_s`` and ``*_ms`` keys) are in mm/s, ms and mV. Multiply an
SI value by ``MM_PER_M`` (``MS_PER_S``, ``MV_PER_V``) to show it; multiply a shown value by
``M_PER_MM`` (``S_PER_MS``) to read it.
"""

from __future__ import annotations

#: mm per m: ``v_m_s * MM_PER_M`` is mm/s
MM_PER_M = 1e3
#: m per mm: ``v_mm_s * M_PER_MM`` is m/s
M_PER_MM = 1e-3
#: ms per s: ``t_s * MS_PER_S`` is ms
MS_PER_S = 1e3
#: s per ms: ``t_ms * S_PER_MS`` is s
S_PER_MS = 1e-3
#: mV per V: ``u_v * MV_PER_V`` is mV
MV_PER_V = 1e3
