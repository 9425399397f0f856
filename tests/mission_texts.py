"""Mission texts the tests edit: the seed's lemniscate, a CSV reference, and how to write them."""

from __future__ import annotations

from pathlib import Path

from ilc_companion.missions import bundled_missions

LEMNISCATE_TEXT = bundled_missions()["lemniscate"].read_text(encoding="utf-8")
GOOD_CSV = "t,x,y,z,yaw_deg\n0,0.0,0.0,1.0,0\n1,0.1,0.0,1.0,90\n2,0.2,0.1,1.1,180\n3,0.3,0.1,1.2,-90\n"


def edit(text: str, old: str, new: str) -> str:
    """Replace `old` by `new` exactly once (a test whose edit silently does nothing would prove nothing)."""
    assert text.count(old) == 1, f"{old!r} occurs {text.count(old)} times"
    return text.replace(old, new)


def write(tmp_path: Path, text: str | bytes, name: str = "bad.yaml") -> Path:
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    return path


def csv_mission(file: str = "table.csv") -> str:
    text = edit(LEMNISCATE_TEXT, "  generator: lemniscate\n", f"  generator: csv\n  file: {file}\n")
    text = edit(text, "  parameters: {amplitude: 1.0, omega: 0.3, z: 1.0, yaw_deg: 0.0}\n", "")
    return edit(text, "  samples: {start: 0.0, stop: 21.0, step: 0.5}\n", "")
