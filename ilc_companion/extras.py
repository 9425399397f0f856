"""The optional parts of ilc-companion and what each needs: the core flies a vehicle from its
companion computer with pymavlink, numpy, pyyaml, mcap and pyserial; the bundled SITL, the MAVSDK
backend and the report's plots each install as an extra (pyproject.toml)."""

from __future__ import annotations

import importlib.util

from .errors import BadInput

# The package each extra brings, by the name it is imported as.
EXTRAS = {"numba": "sitl", "mavsdk": "mavsdk", "matplotlib": "report"}
NEEDS = {"sitl": "the bundled SITL needs", "mavsdk": "the MAVSDK backend needs", "report": "the report's plots need"}


class ExtraMissing(BadInput):
    """A part of ilc-companion that was not installed: the fix is one pip command."""

    def __init__(self, extra: str, why: str = ""):
        super().__init__(f"{NEEDS[extra]} {_package(extra)}, not installed{why}: pip install "
                         f"'ilc-companion[{extra}]' (or '[all]')")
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


def missing_extra(problem: ModuleNotFoundError) -> ExtraMissing | None:
    """The extra an import failed for, as its error; None for any other module (a bug to show)."""
    extra = EXTRAS.get((problem.name or "").split(".")[0])
    return ExtraMissing(extra) if extra else None
