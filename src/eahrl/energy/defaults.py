"""The power model the simulator uses unless told otherwise.

If the package ships a calibrated coefficient file (``eahrl/data/power_params.json``, written by
``eahrl energy calibrate``), it is the default; otherwise the literature values of
:class:`PowerParams` are.
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources

from eahrl.energy.power_model import PowerParams

CALIBRATED_FILE = "power_params.json"


@lru_cache(maxsize=1)
def default_power_params() -> PowerParams:
    shipped = resources.files("eahrl.data").joinpath(CALIBRATED_FILE)
    if shipped.is_file():
        with resources.as_file(shipped) as path:
            return PowerParams.load(path)
    return PowerParams()
