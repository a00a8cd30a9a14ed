"""`refrec calibrate REC --out ROOM.yaml [--config VLP.yaml]`: per-LED parameters from a
calibration walk with known poses (``vlp.calibration``), written into a copy of the room.

Prints each LED's fitted parameters of both attenuation models (sech, eq. 5; generalised
Lambertian) and which one the data supports better (smaller whitened RMS residual).
``--config``: a YAML mapping of ``vlp.config.VlpConfig`` fields (window_frames, poi_size_px, ...);
without it, the VLP set-up of `refrec replay` (tools.pipeline.tracker_vlp_config).
``--bounce`` (opt-in): fit the physical one-bounce wall term (``vlp.multipath.BounceFitConfig``:
one wall albedo for the room, walls on the room's floor bounds up to its ceiling) instead of the
learnt P-spline correction; the room file then says ``multipath_model: bounce`` and
``multipath_wall_albedo`` in each LED's ``calibration``, and the correction sits in the same
``*_multipath_log_coef`` keys (applied by the estimator when ``VlpConfig.multipath_correction``
is on).
``--saturation-mask`` (opt-in): leave out of each window's POI means the pixels that reach the
top code in some frame of that window (``vlp.calibration.saturation_masked_means``: clipped
pixels over-weight each POI's brightest LED).  ``--wall-albedo-prior MEAN,STD`` (with
``--bounce``): a Gaussian prior on the wall albedo (``BounceFitConfig.albedo_prior``).
``--max-extent-m M`` (opt-in): only the static windows, those in which every POI's floor point
stays within M metres (``vlp.calibration.still_window_mask``), for a stop-and-go calibration walk
(``refrec simulate paper-calib-stops``: 2.5 s still at each of 25 marks); e.g. 0.02.
``--poses TRACK.tum``: the calibration with a trajectory (with attitude) as the poses instead
of the recording's ground truth; ``--self-rounds N``: self-calibration without ground truth,
N rounds of a replay (estimator ``smoothed``) and a calibration from its track
(``tools.selfcal``).  REC may also be a refrec MCAP: a replay's, or a `refrec live` run's,
which logs every frame's POI means (the calibration then takes them in place of the frames,
and the rounds replay it with its logged configuration): a session tracked live in a room
without calibration calibrates it for the next.
"""
from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", help="recording folder with ground truth (e.g. `refrec simulate paper-calib`), "
                                          "or any walk with --poses / --self-rounds")
    parser.add_argument("--out", required=True, metavar="ROOM.yaml", help="the calibrated room file to write")
    parser.add_argument("--config", metavar="VLP.yaml", help="VlpConfig fields as a YAML mapping")
    parser.add_argument("--room", metavar="ROOM.yaml", help="room file overriding the recording's")
    parser.add_argument("--max-motion-m", type=float, default=None,
                        help="use a (window, POI) sample only if its floor point moves less than this over the window "
                             "(default 0.15 m with the ground truth; the library's 0.05 m leaves too few samples on a "
                             "walk; no limit with --poses or --self-rounds, which calibrate from ordinary walks)")
    poses = parser.add_mutually_exclusive_group()
    poses.add_argument("--poses", metavar="TRACK.tum",
                       help="calibrate with this trajectory (TUM, with attitude) as the poses instead of the ground "
                            "truth, e.g. a replay's smoothed.tum")
    poses.add_argument("--self-rounds", type=int, metavar="N",
                       help="experimental self-calibration without ground truth: N rounds of `refrec replay` "
                            "(estimator smoothed) then calibrate from its track, each round with the room of the one "
                            "before (1 is best on the simulated walks, and can still be worse than no calibration: "
                            "docs/experiments.md, Self-calibration)")
    parser.add_argument("--motion", choices=("handheld", "handheld-imu", "cart"), default=None,
                        help="with --self-rounds: the replay's motion preset (default handheld)")
    parser.add_argument("--replay-config", metavar="FILE.json",
                        help="with --self-rounds: the replay's --config override (the shape `refrec replay --config` takes)")
    parser.add_argument("--bounce", action="store_true",
                        help="fit a one-bounce wall term (one wall albedo) instead of the learnt multipath correction")
    parser.add_argument("--saturation-mask", action="store_true",
                        help="leave out of each window's POI means the pixels that clip in some frame of the window")
    parser.add_argument("--wall-albedo-prior", metavar="MEAN,STD",
                        help="with --bounce: Gaussian prior on the wall albedo, e.g. 0.5,0.15")
    parser.add_argument("--max-extent-m", type=float, metavar="M",
                        help="only static windows: every POI's floor point within M metres over the window "
                             "(a stop-and-go calibration walk such as paper-calib-stops; e.g. 0.02)")


def load_config(path: str | None):
    """``VlpConfig`` from a YAML mapping of its fields (ConfigError on a bad key or value)."""
    from dataclasses import fields

    from datasets.errors import ConfigError
    from vlp.config import VlpConfig

    if path is None:  # the same VLP set-up `refrec replay` uses
        from tools.pipeline import tracker_vlp_config

        return tracker_vlp_config()
    import yaml

    try:
        with open(path, encoding="utf-8") as fh:
            data = yaml.safe_load(fh) or {}
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f"{path}: cannot read VLP config ({err})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of VlpConfig fields")
    data = data.get("vlp", data)
    known = {f.name for f in fields(VlpConfig)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{path}: unknown VlpConfig key(s) {', '.join(unknown)}")
    try:
        return VlpConfig(**data)
    except TypeError as err:
        raise ConfigError(f"{path}: {err}") from None


def parse_prior(text: str) -> tuple[float, float]:
    """"MEAN,STD" -> (mean, std) (ConfigError when not two numbers)."""
    from datasets.errors import ConfigError

    try:
        mean, std = (float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"--wall-albedo-prior: expected MEAN,STD, got {text!r}") from None
    return mean, std


def format_calibration(cal, room) -> str:
    lines = ["LED  freq_Hz  sech_C_rel  sech_sigma_1/m  lamb_P_rel  lamb_m"]
    for k, led in enumerate(room.leds):
        lines.append(f"{led.id:>3} {led.frequency_hz:>8g} {cal.sech_c_rel[k]:>11.4f} {cal.sech_sigma_per_m[k]:>15.4f} "
                     f"{cal.lambertian_power_rel[k]:>11.4f} {cal.lambertian_m[k]:>7.4f}")
    lines.append(f"whitened RMS residual: sech {cal.sech_rms:.3f}, lambertian {cal.lambertian_rms:.3f} "
                 f"over {cal.samples} (window, POI) samples")
    lines.append(f"the data support the {cal.preferred_model} model better")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    import sys

    from datasets.errors import ConfigError
    from datasets.recording import read_room_yaml
    from vlp.calibration import calibrate_recording, write_calibrated_room

    prior = getattr(args, "wall_albedo_prior", None)
    if prior is not None and not getattr(args, "bounce", False):
        raise ConfigError("--wall-albedo-prior needs --bounce")
    prior = None if prior is None else parse_prior(prior)
    config = load_config(args.config)
    from tools.cmd_replay import load_input

    rec, logged = load_input(args.recording)  # a recording folder, or a refrec MCAP (replay's or live's)
    warnings: list[str] = list(rec.warnings)
    room = read_room_yaml(args.room, warnings) if args.room else rec.room
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    kw = {"saturation_mask": bool(getattr(args, "saturation_mask", False))}
    extent = getattr(args, "max_extent_m", None)
    if extent is not None:
        if not extent > 0:
            raise ConfigError(f"--max-extent-m must be > 0, got {extent}")
        kw["max_extent_m"] = extent
    if rec.frames is not None and len(rec.frames):
        from tools.pipeline import logged_poi_intensities

        means = logged_poi_intensities(rec.frames, config)  # a log's POI means, when taken as this calibration's
        if means is not None:
            kw["logged_means"] = means
    if getattr(args, "bounce", False):
        from vlp.multipath import BounceFitConfig

        kw["multipath"] = BounceFitConfig(albedo_prior=prior)
    poses_path = getattr(args, "poses", None)
    rounds = getattr(args, "self_rounds", None)
    motion, replay_config = getattr(args, "motion", None), getattr(args, "replay_config", None)
    if rounds is None and (motion is not None or replay_config is not None):
        raise ConfigError("--motion and --replay-config need --self-rounds")
    max_motion = args.max_motion_m
    if max_motion is None and poses_path is None and rounds is None:
        max_motion = 0.15
    if max_motion is not None and not max_motion > 0:
        raise ConfigError(f"--max-motion-m must be > 0, got {max_motion}")
    from vlp.spectrum import LedConflictError

    try:
        if rounds is not None:
            from tools.cmd_replay import apply_config_file
            from tools.pipeline import ReplayConfig
            from tools.selfcal import self_calibrate

            if logged is not None and motion is None:  # a log: replayed with its own configuration
                from tools.cmd_replay import config_from_log

                rc = config_from_log(args.recording, logged)[0]
            else:
                rc = ReplayConfig.preset(motion or "handheld")
            if replay_config:
                rc = apply_config_file(rc, replay_config)
            steps = self_calibrate(rec, config, room=room, rounds=rounds, replay_config=rc, max_motion_m=max_motion, **kw)
            for i, step in enumerate(steps, start=1):
                print(f"round {i}: the replay gave {step.fixes} VLP fixes; calibrated from its smoothed track "
                      f"({len(step.poses)} poses) over {step.calibration.samples} (window, POI) samples")
            cal = steps[-1].calibration
        else:
            track = None
            if poses_path is not None:
                from datasets.tum import read_tum

                track = read_tum(poses_path)
                if track.q_wxyz is None:
                    raise ConfigError(f"{poses_path}: a position-only trajectory; --poses needs the attitude")
            if track is None:
                cal = calibrate_recording(rec, config, room=room, max_motion_m=max_motion, **kw)
            else:
                from tools.selfcal import calibrate_from_track

                cal = calibrate_from_track(rec, config, track, room=room, max_motion_m=max_motion, **kw)
    except LedConflictError as exc:  # (the camera's timing and the room's LEDs: the two files named)
        from tools.cmd_replay import led_conflict_message

        message = led_conflict_message(exc, args.recording, args.room, rec, room,
                                       "the LEDs' amplitudes cannot be measured, so nothing is calibrated")
        raise ConfigError(message) from None
    path = write_calibrated_room(args.out, room, cal)
    print(format_calibration(cal, room))
    bounce = (cal.info or {}).get("bounce")
    if bounce is not None:
        print(f"one-bounce wall term: wall albedo {bounce['wall_albedo']:.3f}, walls {bounce['wall_height_m']:g} m high")
    print(f"room: {path}")
    return 0
