"""pilotcore: pilot models for agile aircraft from a handful of demonstrations.

The library holds the physics, control, data and learning code; it imports no orchestration (Prefect lives
in the ``flows`` package), so it can be embedded elsewhere. Importing it puts the portable math settings into
the environment (:mod:`pilotcore.kernels`), so import it before torch or numpy.
"""

from pilotcore import kernels as _kernels

_kernels.apply()

__version__ = "0.1.0"
