"""The operating-condition columns of measurement and target files, and their kinds.

Every column some term reads, by kind (``"force"``, ``"moment"``, ``"temperature"``, ``"angle"``):
SI inside, the file boundary converts (:mod:`hexcal.io.units`).
"""

from __future__ import annotations

from .compliance import FORCE_COLUMNS, LOAD_COLUMNS
from .thermal import TEMPERATURE_COLUMNS

# Operating-condition columns of measurement and target files, and their kinds (SI inside; the file
# boundary converts): every column some term reads.
CONDITION_COLUMNS = {**{c: "force" for c in LOAD_COLUMNS[:3]}, **{c: "moment" for c in LOAD_COLUMNS[3:]},
                     **{c: "force" for c in FORCE_COLUMNS}, **{c: "temperature" for c in TEMPERATURE_COLUMNS},
                     "elevation": "angle", "azimuth": "angle"}
