"""The companion's error tree (ilc_companion/errors.py): every error it raises is a CompanionError
whose class gives the exit code, and no handler drops why a vehicle command failed. Pure."""

from __future__ import annotations

import ast
import importlib
import inspect
import pkgutil
from pathlib import Path

import pytest

import ilc_companion
from ilc_companion.errors import BadInput, CompanionError

PACKAGE = Path(ilc_companion.__file__).parent


def companion_modules():
    for info in pkgutil.walk_packages([str(PACKAGE)], "ilc_companion."):
        try:
            yield importlib.import_module(info.name)
        except ModuleNotFoundError as missing:  # an extra not installed (MAVSDK): its module cannot raise
            if not (missing.name or "").startswith("ilc_companion"):
                continue
            raise


def error_classes() -> dict[str, type]:
    found = {}
    for module in companion_modules():
        for name, value in vars(module).items():
            if (inspect.isclass(value) and issubclass(value, BaseException) and value.__module__ == module.__name__):
                found[f"{module.__name__}.{name}"] = value
    return found


def test_every_error_the_companion_defines_is_a_companion_error():
    classes = error_classes()
    assert len(classes) >= 15
    strays = [name for name, cls in classes.items()
              if not issubclass(cls, CompanionError) and not issubclass(cls, (KeyboardInterrupt, SystemExit))]
    assert strays == []
    for cls in classes.values():  # builtins are bugs or I/O, never a user's error in disguise
        if issubclass(cls, CompanionError):
            assert not issubclass(cls, (ValueError, TypeError, KeyError)), cls


@pytest.mark.parametrize("name, code", [
    ("missions.document.MissionError", 2), ("commands.UsageError", 2), ("link.connection.ConnectionStringError", 2),
    ("link.signing.SigningKeyError", 2), ("laws.LawOptionError", 2), ("sitl_child.SitlChildUsageError", 2),
    ("report.ReportError", 2),
    ("link.errors.LinkError", 1), ("plant.FlightError", 1), ("plant.FlightAborted", 1), ("session.SessionError", 1),
    ("sitl_child.SitlChildError", 1), ("laws.LawError", 1), ("run_directory.RunDirectoryError", 1),
])
def test_the_class_of_an_error_is_its_exit_code(name, code):
    cls = error_classes()[f"ilc_companion.{name}"]
    assert cls.exit_code == code and issubclass(cls, BadInput) == (code == 2)


def handlers(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ExceptHandler):
            caught = node.type
            names = ({ast.unparse(e) for e in caught.elts} if isinstance(caught, ast.Tuple)
                     else {ast.unparse(caught) if caught else "bare"})
            yield node, names


def test_the_commands_never_take_a_builtin_error_for_the_user_s():
    """A ValueError reaching `fly` is a bug; taking it for bad input hides it behind exit 2."""
    for node, names in handlers(PACKAGE / "commands.py"):
        assert not names & {"ValueError", "TypeError", "KeyError", "Exception", "BaseException", "bare"}, \
            f"commands.py:{node.lineno} catches {names}"


def test_no_handler_where_the_vehicle_is_commanded_drops_the_reason():
    """Only closing a socket or writing before a peer exists may be let go in silence."""
    places = [PACKAGE / name for name in ("flight.py", "plant.py", "session.py", "commands.py")]
    places += sorted((PACKAGE / "link").glob("*.py"))
    silent = []
    for path in places:
        for node, names in handlers(path):
            if len(node.body) == 1 and isinstance(node.body[0], ast.Pass) and names != {"OSError"}:
                silent.append(f"{path.name}:{node.lineno} except {names}: pass")
    assert silent == []
