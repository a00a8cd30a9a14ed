"""`refrec replay INPUT [--estimators fused,vlp,pdr] [--out RUN.mcap] [--rrd RUN.rrd] [--tum-dir DIR]`.

INPUT is a recording folder (RECORDING.md) or an MCAP written by refrec: a logged walk
replays from its own log (raw IMU, every frame's POI means, models and the resolved
configuration) with identical estimates.  The MCAP keeps one lossless frame in ``--raw-every``
(default 50) and JPEG previews; ``--raw-every 1`` keeps every frame, so that the log can be
replayed with other VLP POI settings too.  ``--preview-every N`` sets the JPEG preview rate of
both logs (default every 10th frame; the previews are a large part of both logs' size and time).
The log writers are observers; a replay stopped with Ctrl-C still closes them, so the MCAP
and RRD written so far stay readable.
"""
from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="recording folder (RECORDING.md) or RUN.mcap written by refrec")
    parser.add_argument("--estimators", default=None, help="comma-separated: fused, vlp, pdr, smoothed "
                        "(default fused,vlp,pdr; an MCAP input defaults to its logged configuration)")
    parser.add_argument("--motion", default=None, choices=("handheld", "handheld-imu", "cart"),
                        help="what propagates the fused filter: handheld = PDR steps (default), "
                             "handheld-imu = strapdown ESKF, cart = ESKF for the OB_GINS_VLP cart")
    parser.add_argument("--vlp-hop", type=int, default=None, metavar="N",
                        help="frames between VLP solves (default 10 = 5 solves/s at 50 fps for the joint fit; 1 = every frame)")
    parser.add_argument("--config", metavar="FILE.json",
                        help="override parts of the configuration: a JSON object (in a file, or as the text itself) "
                             "in the shape of the logged configuration (ReplayConfig.to_dict), e.g. "
                             "'{\"pdr_filter\": {\"max_tilt_error_rad\": null}}'; keys it names replace the "
                             "preset's, the rest stay")
    parser.add_argument("--out", metavar="RUN.mcap", help="log every stage to this MCAP file")
    parser.add_argument("--rrd", metavar="RUN.rrd", help="log every stage to this rerun recording")
    parser.add_argument("--raw-every", type=int, default=None, metavar="N",
                        help="lossless frames in the MCAP: every N-th (default 50; 1 = every frame)")
    parser.add_argument("--preview-every", type=int, default=None, metavar="N",
                        help="JPEG preview of every N-th frame in both logs (default 10; encoding the previews is "
                             "a large part of the logs' time, so fewer make the replay faster and the logs smaller)")
    parser.add_argument("--tum-dir", metavar="DIR", help="write DIR/NAME.tum for each estimator")
    parser.add_argument("--room", metavar="ROOM.yaml", help="room file overriding the recording's (e.g. from `refrec calibrate`)")
    parser.add_argument("--no-progress", action="store_true")


def load_input(path: str):
    """(Recording, logged config or None) from a folder or a refrec MCAP."""
    from pathlib import Path

    from datasets.recording import read_recording

    if path.endswith(".mcap") and not Path(path).is_dir():  # (read_run: a missing one is "no such MCAP file")
        from tools.logs.mcap_io import read_run, recording_from_run

        run = read_run(path)
        return recording_from_run(run), run.config
    return read_recording(path), None


LIVE_LOG_KEYS = frozenset({"runner", "tracker"})  # parts only a `refrec live` log's configuration has
REPLAY_PARTS = ("vlp", "pdr", "pdr_filter", "fusion")  # what a live log shares with the replay's


def is_live_log(logged: dict) -> bool:
    """True for the configuration a `refrec live` run logs (``tools.live.session``)."""
    return bool(LIVE_LOG_KEYS & set(logged))


def config_from_log(path: str, logged: dict):
    """(ReplayConfig, where it came from) for a refrec MCAP's logged configuration: a replay's
    as it is; a `refrec live` run's as its motion preset with the parts it shares with the
    replay (``REPLAY_PARTS``: its VLP, PDR and filter settings; the POI means it logged for
    every frame were taken with that VLP's settings), the live-only parts (streams, runner,
    the live filter's switches) left out.  One ConfigError naming the log on a bad part."""
    from datasets.errors import ConfigError
    from tools.pipeline import ReplayConfig

    try:
        if not is_live_log(logged):
            return ReplayConfig.from_dict(logged), "the one logged in the MCAP"
        motion = logged.get("motion", "handheld")
        base = ReplayConfig.preset(motion).to_dict()
        parts = {k: logged[k] for k in REPLAY_PARTS if isinstance(logged.get(k), dict)}
        config = ReplayConfig.from_dict(merge_config(base, parts))
    except ConfigError as exc:  # (a log's configuration is one JSON string: no line to name)
        raise ConfigError(f"{path}: the logged configuration: {exc}") from None
    return config, (f"the refrec live run's logged {', '.join(sorted(parts))} on the {motion} preset "
                    "(its live-only parts left out)")


def read_json_object(path: str, what: str, expected: str, lines: dict | None = None) -> dict:
    """The JSON object in the file ``path``; a file that cannot be read or is not a JSON object
    is a ConfigError naming the file and line (``what``: what the file holds, for the read
    error; ``expected``: what the object should be).  A key an object repeats is refused too
    (json keeps the last value without a word).  ``lines``, when given, receives the line of
    each key path (``tools.json_lines.json_key_lines``; nothing where PyYAML cannot compose
    the text), for the errors of the values the caller checks.  ``path`` may also be the JSON
    text itself (it starts with ``{`` and no file has that name: ``--config '{"vlp": ...}'``,
    ``--grid '{...}'``); the errors then name that text in place of a file."""
    import json
    import math
    from pathlib import Path

    from datasets.errors import ConfigError
    from tools.json_lines import json_key_lines
    from tools.replay_config import dotted

    def refuse_constant(name: str):
        raise _NonFiniteJson(name)

    def finite_float(literal: str) -> float:
        value = float(literal)
        if not math.isfinite(value):  # 1e400: json reads it as inf
            raise _NonFiniteJson(literal)
        return value

    repeated: list[str] = []

    def no_repeats(pairs: list) -> dict:
        out = {}
        for key, value in pairs:
            if key in out and not repeated:
                repeated.append(key)
            out[key] = value
        return out

    text = None
    try:
        inline = str(path).lstrip().startswith("{") and not Path(path).exists()
        text = str(path) if inline else Path(path).read_text(encoding="utf-8-sig")  # (a leading BOM dropped, as RFC 8259 allows)
        data = json.loads(text, parse_constant=refuse_constant, parse_float=finite_float, object_pairs_hook=no_repeats)
    except _NonFiniteJson as exc:
        import re

        located = json_key_lines(text)  # the value itself (not a word in a string before it), else a search
        line = next((n for value, n in located.plain if value == exc.name), None) if located else None
        if line is None:
            match = re.search(rf"(?<![\w.]){re.escape(exc.name)}(?![\w.])", text)
            line = text.count("\n", 0, match.start()) + 1 if match else 1
        if exc.name in ("NaN", "Infinity", "-Infinity"):
            raise ConfigError(f"{path}:{line}: not JSON ({exc.name} is not a JSON number; "
                              f"numbers must be finite)") from None
        raise ConfigError(f"{path}:{line}: the number {exc.name} is too large (it reads as infinity; "
                          f"numbers must be finite)") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the {what} ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}:{exc.lineno}: not JSON ({exc.msg} at column {exc.colno})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not JSON (not UTF-8 text)") from None
    except ValueError:  # an integer of more digits than Python converts (sys.get_int_max_str_digits)
        import re
        import sys

        limit = sys.get_int_max_str_digits()
        match = re.search(rf"\d{{{limit + 1},}}", text)
        line = f":{text.count(chr(10), 0, match.start()) + 1}" if match else ""
        raise ConfigError(f"{path}{line}: a number of more than {limit} digits (too long to read)") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}:1: expected a JSON object {expected}")
    located = json_key_lines(text)
    if repeated:
        if located is not None and located.duplicates:
            where, line, first = located.duplicates[0]
            raise ConfigError(f"{path}:{line}: key '{dotted(where)}' repeats the one on line {first} "
                              f"(JSON would keep the last value without a word)")
        raise ConfigError(f"{path}: key '{repeated[0]}' appears twice in one object (JSON would keep the last "
                          f"value without a word)")
    if lines is not None and located is not None:
        lines.update(located.lines)
    return data


class _NonFiniteJson(Exception):
    """NaN, Infinity or -Infinity in a JSON file (Python's json reads them; RFC 8259 has none),
    or a number too large for a float (json reads 1e400 as inf)."""

    def __init__(self, name: str):
        super().__init__(name)
        self.name = name


def read_config_override(path: str, lines: dict | None = None) -> dict:
    """The JSON object of ``--config`` (``read_json_object``; ``lines``: its key paths' lines)."""
    return read_json_object(path, "configuration", "of configuration parts", lines)


def apply_config_file(config, path: str):
    """``config`` (a ReplayConfig) with the ``--config`` file at ``path`` merged in; a key or
    value the configuration refuses is one ConfigError naming the file and the line of the key
    it is about (``ConfigKeyError.paths``, ``config_line``; no line where the key cannot be
    located: ``json_key_lines``)."""
    from datasets.errors import ConfigError
    from tools.replay_config import config_line

    lines: dict = {}
    override = read_config_override(path, lines)
    try:
        return type(config).from_dict(merge_config(config.to_dict(), override))
    except ConfigError as exc:
        line = config_line(getattr(exc, "paths", ()), lines)
        raise ConfigError(f"{path}:{line}: {exc}" if line else f"{path}: {exc}") from None
    except (TypeError, ValueError) as exc:  # a value of the wrong type or shape for its field
        raise ConfigError(f"{path}: a value of the wrong type or shape ({exc})") from None


def merge_config(base: dict, override: dict) -> dict:
    """``base`` with ``override``'s keys replacing its own, recursively into nested objects."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_config(out[key], value)
        else:
            out[key] = value
    return out


def _yaml_line(path, *keys) -> int | None:
    """The line of the key at ``keys`` (names and list indices) in the YAML file ``path``; None
    when the file or the key cannot be read (it was read once already: the message then names
    the file alone)."""
    from pathlib import Path

    from datasets.errors import RefrecError
    from datasets.yamlio import load_yaml

    try:
        node = load_yaml(Path(path))
        for key in keys[:-1]:
            node = node[key]
        return node.lines[keys[-1]]
    except (RefrecError, OSError, LookupError, TypeError, AttributeError):
        return None


REPLAY_CONFLICT_TAIL = ("the camera VLP cannot measure these LEDs' flicker, and every estimator uses its fixes "
                        "(the PDR-only track, --estimators pdr, starts at the first one)")


def led_conflict_message(exc, input_path: str, room_path: str | None, rec, room,
                         consequence: str = REPLAY_CONFLICT_TAIL) -> str:
    """The VLP's ``vlp.spectrum.LedConflictError`` as one line naming the two files whose values
    conflict: the camera's rate_hz, exposure_s or line_time_s (cam0/sensor.yaml, or the MCAP log
    that carries the camera model) and the LEDs' frequency_hz (``--room``, the recording's
    room.yaml, or the log), with the lines of the keys.  The VLP library knows no files; this is
    the CLI's part."""
    from pathlib import Path

    log = input_path.endswith(".mcap") and not Path(input_path).is_dir()  # (``load_input``'s test)
    cam_file = input_path if log else str(Path(input_path) / "mav0" / "cam0" / "sensor.yaml")
    room_file = room_path or (input_path if log else str(Path(input_path) / "room.yaml"))
    keys = list(exc.camera_keys)
    key_lines = [None if log else _yaml_line(cam_file, k) for k in keys]
    values = [f"{k} {getattr(rec.camera, k):g}" + ("" if i == 0 or n is None else f" (line {n})")
              for i, (k, n) in enumerate(zip(keys, key_lines))]
    led_lines = [] if (log and not room_path) else [_yaml_line(room_file, "leds", i, "frequency_hz") for i in exc.leds]
    ids = [str(room.leds[i].id) for i in exc.leds]
    leds = f"LED {ids[0]}" if len(ids) == 1 else f"LEDs {', '.join(ids[:-1])} and {ids[-1]}"
    where = ""
    if led_lines and None not in led_lines:
        where = f" (line{'s' if len(led_lines) > 1 else ''} {', '.join(str(n) for n in led_lines)})"
    settings = [text for k, text in (("rate_hz", "N = vlp.window_frames"),  # (the configuration's part)
                                     ("line_time_s", "POI rows = vlp.poi_size_px")) if k in keys]
    settings_text = f" ({'; '.join(settings)})" if settings else ""
    return (f"{cam_file}{'' if key_lines[0] is None else f':{key_lines[0]}'}: {' and '.join(values)} "
            f"conflict{'s' if len(keys) == 1 else ''} with the frequency_hz of {leds} in {room_file}{where}: {exc}"
            f"{settings_text}; {consequence}")


def run(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from datasets.errors import ConfigError
    from datasets.recording import read_room_yaml, write_tum
    from tools.pipeline import ReplayConfig, replay

    rec, logged_config = load_input(args.input)
    names = tuple(n.strip() for n in (args.estimators if args.estimators is not None else "fused,vlp,pdr").split(",")
                  if n.strip())  # (--estimators "" names none: refused below, not the defaults)
    if logged_config is not None and args.motion is None:
        config, origin = config_from_log(args.input, logged_config)  # replay the log as it was run
        if args.estimators is not None:
            from dataclasses import replace

            config = replace(config, estimators=names)
        print(f"configuration: {origin}")
    else:
        config = ReplayConfig.preset(args.motion or "handheld", names)
    if getattr(args, "config", None):
        config = apply_config_file(config, args.config)
    if args.vlp_hop is not None:
        from dataclasses import replace

        config = replace(config, vlp=replace(config.vlp, hop=args.vlp_hop))  # VlpConfig checks hop >= 1
    warnings: list[str] = []
    room = read_room_yaml(args.room, warnings) if args.room else None
    for warning in (*rec.warnings, *warnings):
        print(f"warning: {warning}", file=sys.stderr)
    if not (args.tum_dir or args.out or args.rrd):
        print("warning: no --tum-dir, --out or --rrd: the estimates are counted, not written", file=sys.stderr)
    observers = []
    from tools.logs.frames import JpegPreviews

    previews = JpegPreviews()  # both logs' previews encoded once
    if args.out:
        from tools.logs.mcap_io import McapRunWriter, McapWriterConfig

        options = {} if args.raw_every is None else {"raw_every": args.raw_every}
        if getattr(args, "preview_every", None) is not None:
            options["frame_every"] = args.preview_every
        observers.append(McapRunWriter(args.out, McapWriterConfig(**options), previews=previews))
    if args.rrd:
        from tools.logs.rerun_io import RerunRunWriter, RerunWriterConfig

        every = getattr(args, "preview_every", None)
        rrd_config = RerunWriterConfig() if every is None else RerunWriterConfig(frame_every=every)
        observers.append(RerunRunWriter(args.rrd, rrd_config, previews=previews))
    observer = None
    if observers:
        from tools.logs.observer import MultiObserver

        observer = MultiObserver(observers)
    from vlp.spectrum import LedConflictError

    try:
        result = replay(rec, config, room=room, observer=observer, progress=not args.no_progress)
    except LedConflictError as exc:  # (the camera's timing and the room's LEDs: the two files named)
        raise ConfigError(led_conflict_message(exc, args.input, args.room, rec, room or rec.room)) from None
    finally:
        if observer is not None:
            observer.close()
    for note in result.notes:
        print(note)
    for name, traj in result.trajectories.items():
        line = f"{name}: {len(traj)} estimates"
        if args.tum_dir:
            path = write_tum(Path(args.tum_dir) / f"{name}.tum", traj)
            line += f" -> {path}"
        print(line)
    for path in (args.out, args.rrd):
        if path:
            print(f"log: {path}")
    if args.out:
        from tools.logs.foxglove_layout import layout_path_for, write_foxglove_layout

        layout = write_foxglove_layout(layout_path_for(args.out), list(result.trajectories),
                                       with_truth=rec.groundtruth is not None)  # /truth/* only with it
        print(f"Foxglove layout (Layouts > Import from file): {layout}")
    return 0
