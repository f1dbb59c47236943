"""Array type aliases for annotations (the compiled kernels' argument types, among others).

Imported under `typing.TYPE_CHECKING` only: annotations are strings at run time
(`from __future__ import annotations`), so this module never loads in flight.
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
from numpy.typing import NDArray

FloatArray: TypeAlias = NDArray[np.float64]
"""A float64 array."""
IntArray: TypeAlias = NDArray[np.int64]
"""An int64 array (indices, counts, status codes)."""
BoolArray: TypeAlias = NDArray[np.bool_]
"""A boolean array (masks, flags)."""
