"""The keys of a mission file, each declared once as a Setting (ilc_companion/settings.py), and
the limits a mission is held to beyond its keys' bounds. `check --fields` prints them all, with
each shape's parameters and each law's options; docs/missions.md is that output."""

from __future__ import annotations

from .. import laws, shapes, trajectory
from ..frames import FRAMES
from ..settings import Setting

MAX_FENCE = 10_000.0  # m from the origin: the fence, and so every row, stays within this
# Rows of a reference: each is kept by every flight of the session and written to its tables and
# sampled rows (up to 101 flights); 20000 rows are 400 s at 50 waypoints/s.
MAX_ROWS = 20_000
# Seconds one flight streams its rows (rows / waypoint_rate): a multirotor's battery lasts 15 to 30
# minutes, and the settle, the hover after and the return come on top.
MAX_DURATION = 1800.0
MAX_NAME_BYTES = 200  # a run directory is NAME-LAW[-TAGS]-YYYYmmdd-HHMMSS[-n], its tags cut to fit (run_name):
#                      under the 255 bytes of a file name
MISSION_FILE_LIMIT = 1024 * 1024  # bytes of YAML; the bundled missions are about 2 kB
REFERENCE_FILE_LIMIT = 16 * 1024 * 1024  # bytes; read no more than this of a CSV reference

ORIGINS = ("takeoff", "local")
FIELDS: tuple[Setting, ...] = (
    Setting("name", "str", None, help="names the run directories", default_text="the file's name"),
    Setting("description", "str", "", help="what the mission is for, shown by 'ilc-companion missions'"),
    Setting("frame", "str", None, choices=FRAMES, help="x east, y north, z up (enu) or x north, y east, z down (ned)"),
    Setting("origin", "str", "takeoff", choices=ORIGINS,
          help="positions relative to where the vehicle armed, or the autopilot's local frame as it is"),
    Setting("reference", "mapping", None, help="the path: a shape and its sample times, or a CSV table"),
    Setting("reference.generator", "str", None, choices=lambda: (*shapes.SHAPES, "csv"),
          help="the shape (its parameters: 'ilc-companion check --fields'), or csv"),
    Setting("reference.file", "str", None, default_text="required with csv",
          help="the CSV table t,x,y,z[,yaw_deg], relative to the mission file; t evenly spaced, "
               "1/waypoint_rate apart"),
    Setting("reference.parameters", "mapping", None, default_text="required with a shape",
          help="the shape's parameters; those not given are the shape's defaults"),
    Setting("reference.samples", "mapping", None, default_text="required with a shape",
          help="sample times t = start, start + step, ... up to stop: one row each"),
    Setting("reference.samples.start", "number", 0.0, "s", "time of the first row"),
    Setting("reference.samples.stop", "number", None, "s", "time of the last row (included when on the step)"),
    Setting("reference.samples.step", "positive", None, "s", "time between rows of the reference"),
    Setting("reference.samples.ramp", "number", 0.0, "s", "the shape's clock speeds up from rest over this long "
          "after start and slows to rest over this long before it stops (a fast path that starts and ends at rest)",
          low=0.0),
    Setting("reference.samples.dwell", "number", 0.0, "s", "the last rows, this long before stop, rest where the "
          "shape's clock stopped (the vehicle catches up there, so the end of the path is learned too)", low=0.0),
    Setting("timing", "mapping", None, help="how fast the table is streamed, and when a hover counts as settled"),
    Setting("timing.waypoint_rate", "positive", None, "rows/s", "each row is held 1/waypoint_rate s", high=50.0),
    Setting("timing.setpoint_rate", "positive", 20.0, "Hz", "the active row is re-sent at this rate", low=2.0,
          high=100.0),
    Setting("timing.settle", "mapping", {}, help="a flight starts once a hover at the start is this still"),
    Setting("timing.settle.position_tolerance", "positive", 0.05, "m", "spread of the hover", high=1.0),
    Setting("timing.settle.speed_tolerance", "positive", 0.05, "m/s", "every report slower than this", high=1.0),
    Setting("timing.settle.drift_tolerance", "positive", 0.003, "m/s", "mean drift over the window", high=1.0),
    Setting("timing.settle.hold", "number", 2.0, "s", "the window", low=0.0, high=60.0),
    Setting("timing.settle.start_tolerance", "positive", 0.0, "m", "how near the start the hover's mean must be",
          high=20.0, default_text="half max_tracking_error, at least 0.3"),
    Setting("timing.settle.timeout", "positive", 60.0, "s", "give up settling after this long; longer than the hold",
          high=600.0),
    Setting("timing.hover_after", "number", 2.0, "s", "hover at the first row after the table", low=0.0, high=60.0),
    Setting("timing.interpolation", "str", "hold", choices=trajectory.INTERPOLATIONS,
          help="the setpoint between rows: hold each row (a staircase), linear, or a spline through them"),
    Setting("timing.feed_forward", "str", "none", choices=trajectory.FEED_FORWARDS,
          help="the path's motion sent with each setpoint (needs linear or spline): the autopilot then need "
               "not lag to move"),
    Setting("timing.lead", "number", 0.0, "s", "each setpoint is the path's point this long ahead (needs linear or "
          "spline): gives back the lag a vehicle's own loops keep, which every flight reports", low=0.0, high=2.0),
    Setting("learning", "mapping", None, help="the law that rewrites the table between flights, and when to stop"),
    Setting("learning.law", "str", None, choices=lambda: tuple(laws.LAWS), help="the learning law"),
    Setting("learning.gain", "gain", None, "",
          "Γ over (x, y, z, yaw); its non-zero entries choose the axes learned (yaw: the flown heading's error, "
          "in rad; the MSE and stop_mse stay x, y and z's)",
          low=0.0, high=2.0, default_text="the law's"),
    Setting("learning.options", "mapping", {}, help="the law's options; those not given are the law's tuned defaults"),
    Setting("learning.stop_mse", "positive", None, "m^2", "the criterion: MSE of a flight's rows", high=10.0),
    Setting("learning.iterations", "int", None, "", "learning iterations after the baseline flight", low=0,
          high=laws.MOST_FLIGHTS - 1),
    Setting("learning.stop_on_criterion", "bool", True, help="stop once the MSE is under stop_mse (false: fly all)"),
    Setting("learning.speeds", "speeds", (1.0,), "", "the speed schedule: factors of the path's speed, slowest first, "
          "ending at 1; a slower stage's correction is carried on to the next"),
    Setting("learning.flights_per_speed", "int", 2, "", "flights at each speed before the last", low=1, high=50),
    Setting("safety", "mapping", None, help="what a table and a flight must stay within"),
    Setting("safety.fence", "mapping", None, help="the box every row and the vehicle stay in"),
    Setting("safety.fence.min", "triple", None, "m", "lowest x, y, z (mission frame)"),
    Setting("safety.fence.max", "triple", None, "m", "highest x, y, z (mission frame)"),
    Setting("safety.max_correction", "positive", 0.5, "m", "a learned row from its reference row", high=10.0),
    Setting("safety.max_step", "positive", 0.5, "m", "between consecutive rows", high=10.0),
    Setting("safety.max_speed", "positive", 2.0, "m/s", "a row step times the waypoint rate", high=20.0),
    Setting("safety.max_acceleration", "positive", 5.0, "m/s^2", "what a moving path (linear, spline) asks of the "
          "vehicle", high=50.0),
    Setting("safety.max_tracking_error", "positive", 1.0, "m", "a flight further off its row is aborted", high=20.0),
    Setting("safety.on_violation", "str", "refuse", choices=("refuse", "clip"),
          help="a learned table over a limit: stop the session, or clip it back inside"),
    Setting("safety.on_abort", "str", "return", choices=("return", "land"),
          help="after an aborted flight: fly back to the first row and land there, or land where it is (one that "
               "never hovered still at its start lands where it is)"),
    Setting("safety.on_interrupt", "str", "land", choices=("land", "hold"), help="after Ctrl-C or SIGTERM"),
)
FIELD = {f.name: f for f in FIELDS}


def fields_table() -> list[str]:
    """The mission's fields, its limits, then each shape's parameters and each law's options (with
    the most rows it learns), as Markdown tables."""
    lines = ["| field | unit | default | allowed | what |", "|---|---|---|---|---|"]
    lines += [_row(f) for f in FIELDS]
    lines += ["", "What a mission that loads stays within, whatever its fields say:", "",
              "| limit | at most | why |", "|---|---|---|"]
    lines += [f"| {what} | {value} | {why} |" for what, value, why in limits()]
    for shape in shapes.SHAPES.values():
        lines += ["", f"`reference.parameters` of `{shape.name}`: {shape.help}", "",
                  "| parameter | unit | default | allowed | what |", "|---|---|---|---|---|"]
        lines += [_row(p) for p in shape.parameters]
    for law in laws.LAWS.values():
        gain = f"; Γ {list(law.default_gain)} unless learning.gain is given" if law.default_gain else ""
        tuned = law()
        rows = min(tuned.row_limit(), MAX_ROWS)
        cost = (f"; learns at most {rows} rows{': its step ' + law.max_rows_why if rows == law.max_rows else ''}; "
                f"a step then adds at most {tuned.step_memory(rows) / 2**20:.0f} MiB")
        lines += ["", f"`learning.options` of `{law.name}`{gain}{cost}", ""]
        if not law.options():
            lines.append("(no options)")
            continue
        lines += ["| option | unit | default | allowed | what |", "|---|---|---|---|---|"]
        lines += [_row(o) for o in law.options()]
    return lines


def _row(setting: Setting) -> str:
    return (f"| `{setting.name}` | {setting.unit} | {setting.default_shown()} | {setting.bounds_shown()} | "
            f"{setting.help} |")


def limits() -> list[tuple[str, str, str]]:
    """(what, its limit, why) of every limit a mission is held to beyond its fields' bounds."""
    return [
        ("rows of the reference", f"{MAX_ROWS}", "every flight keeps and writes them; a law may learn fewer "
                                                  "(learning.options below)"),
        ("seconds one flight streams its rows (rows / waypoint_rate)", f"{MAX_DURATION:g} s",
         "a multirotor's battery lasts 15 to 30 minutes; the settle, the hover after and the return come on top"),
        ("memory one learning step adds", f"{laws.STEP_MEMORY_LIMIT // 2**20} MiB",
         "the vehicle hovers while it runs; a companion computer keeps the rest for the link and the recorder"),
        ("distance of the fence from the origin", f"{MAX_FENCE:g} m", "no flight room is larger"),
        ("size of the mission file", f"{MISSION_FILE_LIMIT // 2**20} MiB", "a reference that large goes in a CSV"),
        ("size of a CSV reference", f"{REFERENCE_FILE_LIMIT // 2**20} MiB", "read no further than this"),
    ]
