"""Unit conversions, in one place (STYLE principle 2: no bare 57.29578 anywhere else)."""

from __future__ import annotations

import math

DEG_PER_RAD = 180.0 / math.pi
RAD_PER_DEG = math.pi / 180.0
G0_FPS2 = 32.17
"""Gravitational acceleration used by Stevens & Lewis (Appendix A), ft/s^2."""
