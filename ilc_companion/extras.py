"""The optional parts of ilc-companion and what each needs: the core flies a vehicle from its
companion computer with pymavlink, numpy, pyyaml, mcap and pyserial; the bundled SITL, the MAVSDK
backend, the report's plots, sweeps (Ray) and the live view (foxglove-sdk) each install as an extra
(pyproject.toml)."""

from __future__ import annotations

import importlib.util
import os
import traceback

from .errors import BadInput
from .progress import one_line

# The package each extra brings, by the name it is imported as.
EXTRAS = {"numba": "sitl", "mavsdk": "mavsdk", "matplotlib": "report", "pyulog": "report", "ray": "sweep",
          "foxglove": "live"}
NEEDS = {"sitl": "the bundled SITL needs", "mavsdk": "the MAVSDK backend needs", "report": "the report's plots need",
         "sweep": "sweeps need", "live": "fly --live needs foxglove-sdk's"}


class ExtraMissing(BadInput):
    """A part of ilc-companion that was not installed: the fix is one pip command."""

    def __init__(self, extra: str, why: str = "", broken: str = ""):
        state = f"which is installed but cannot be imported ({broken})" if broken else "not installed"
        upgrade = "--upgrade " if broken else ""
        also = "" if extra == "sweep" else " (or '[all]')"
        super().__init__(f"{NEEDS[extra]} {_package(extra)}, {state}{why}: pip install {upgrade}"
                         f"'ilc-companion[{extra}]'{also}")
        self.extra = extra


def _package(extra: str) -> str:
    return next(module for module, owner in EXTRAS.items() if owner == extra)


def installed(extra: str) -> bool:
    try:
        return importlib.util.find_spec(_package(extra)) is not None
    except ModuleNotFoundError:  # what a finder says of a package it knows is not there
        return False


def require(extra: str, why: str = "") -> None:
    if not installed(extra):
        raise ExtraMissing(extra, why)


def missing_extra(problem: ImportError) -> ExtraMissing | None:
    """The extra an import failed for, as its error: not installed, or installed and failing to
    import (numba often lags a new numpy); None for any other module (a bug to show)."""
    package = (problem.name or "").split(".")[0]
    if isinstance(problem, ModuleNotFoundError) and package in EXTRAS:
        return ExtraMissing(EXTRAS[package])
    raised_in = {frame.filename for frame in traceback.extract_tb(problem.__traceback__)}
    for package, extra in EXTRAS.items():
        if any(f"{os.sep}{package}{os.sep}" in filename for filename in raised_in):
            return ExtraMissing(extra, broken=one_line(str(problem))[:200])
    return None
