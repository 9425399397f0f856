"""Mission files: the reference trajectory, its timing, and the learning and safety settings.

A mission is YAML (see missions/lemniscate.yaml). Loading checks every key against its declaration
(schema.py; the shape's parameters against ilc_companion/shapes, the law's options against
ilc_companion/laws, all with the one checker of ilc_companion/settings.py) and reports the first
problem as `file:line: key.path: what is wrong (what to write)`; nothing flies from a mission that
does not load. Values are data only: nothing in a mission file is ever evaluated as code.

    records.py   the loaded mission (Mission, Timing, Learning, Safety)
    schema.py    its keys and the limits beyond them
    document.py  the YAML reader with the line of every key
    loading.py   finding, reading and building a mission
    checks.py    the mission's own checks, with the guards every table is judged by
"""

from ..settings import yaml_float
from .document import MissionError
from .loading import Override, bundled_missions, load_mission, parse_mission, ramped_clock, resolve
from .records import Learning, Mission, Safety, Timing
from .schema import FIELD, FIELDS, MAX_DURATION, MAX_FENCE, MAX_ROWS, ORIGINS, fields_table

__all__ = ["FIELD", "FIELDS", "Learning", "MAX_DURATION", "MAX_FENCE", "MAX_ROWS", "Mission", "MissionError", "ORIGINS",
           "Override", "Safety", "Timing", "bundled_missions", "fields_table", "load_mission", "parse_mission",
           "ramped_clock", "resolve", "yaml_float"]
