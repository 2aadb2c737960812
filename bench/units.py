"""The bench's unit conversions, for the edges only.

Code works in SI (m/s, s, V); figures for people (the summary, the report, the plots, the
terminal) show mm/s and ms. Multiply an SI value by these to show it, divide to read one.
"""

from __future__ import annotations

#: mm per m: ``v_m_s * MM_PER_M`` is mm/s
MM_PER_M = 1e3
#: ms per s: ``t_s * MS_PER_S`` is ms
MS_PER_S = 1e3
