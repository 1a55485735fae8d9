"""Unit conversions, in one place (STYLE principle 2: no bare 57.29578 anywhere else)."""

from __future__ import annotations

import math

DEG_PER_RAD = 180.0 / math.pi
RAD_PER_DEG = math.pi / 180.0
G0_FPS2 = 32.17
"""Gravitational acceleration used by Stevens & Lewis (Appendix A), ft/s^2."""
M_PER_FT = 0.3048
"""Metres in a foot (exact)."""
KNOTS_PER_FPS = 0.3048 * 3600.0 / 1852.0
"""Knots in a foot per second (a nautical mile is 1,852 m)."""
