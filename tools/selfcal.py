"""Self-calibration: the room's LED parameters from an ordinary walk, without known poses.

`refrec calibrate REC --self-rounds N` needs no ground truth.  Each round replays the
recording with the current room (at first the recording's own room.yaml, whose LEDs carry no
calibration: calibration-free ranging, eq. 8) through the offline ``smoothed`` estimator (the
PDR-propagated filter's Rauch-Tung-Striebel smoother, or the strapdown one with ``--motion
cart``), and calibrates the LEDs (``vlp.calibration.calibrate_recording``) with that track as
the poses in place of the truth.  The next round replays with the room so calibrated.  The
metric scale comes from the walk itself: the filter's step lengths and the fixes' geometry.

A track covers only its own span (the replay's starts at the first VLP fix), and a window
outside it has no pose.  Holding the end pose over such windows, as the ground truth's ends are
held, is right only while the phone stands still: held over a walk it would make moving windows
look still, and the calibration takes its model error from its stillest windows.  So
``held_over_rests`` holds the first pose back over the rest the track begins in (and the last
over the rest it ends in: ``pdr.tracker.zero_velocity``, no translation and no rotation), and
the windows still outside are left out (``calibration_samples(span_slack_ns=0)``).  On the demo
walk the first fix comes 0.7 s into the walker's first 1.2 s at rest: with those windows left
out, the model error read 0.35 in log A instead of 0.11, and the next round's VLP accepted
195 fixes of 1.97 m p90 instead of 103 of 0.41 m (session 16, before fixes outside the room
were turned down).

Measured (docs/experiments.md, "Self-calibration"), experimental: each of five simulated walks
in the paper room self-calibrated and scored on the other four gives fused p90 0.19-0.52 m after
one round, better than calibration-free ranging (0.31-0.52 m) on 16 of the 20 pairs and never
as good as known poses (0.13-0.19 m); a second round is worse for every walk, so the default is
one.  It is chaotic: the track and the LED parameters are fitted to each other, and a track off
in a consistent way is confirmed by the fixes of the room fitted to it (one fix of 17 more or
less in the first round moved a room's figures by 0.1 m).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from datasets.errors import ConfigError
from datasets.records import Recording, Room, Trajectory

DEFAULT_ROUNDS = 1


@dataclass(frozen=True)
class SelfCalibrationRound:
    """One round: the replay's track (``poses``) and the calibration fitted from it."""

    room_in: Room
    poses: Trajectory
    fixes: int  # VLP fixes the replay gave the filter
    calibration: Any  # vlp.calibration.LedCalibration
    room_out: Room


def held_over_rests(track: Trajectory, imu: Any, standing: Any | None = None) -> Trajectory:
    """``track`` with its first pose held back to the start of the IMU rest its first stamp lies
    in, and its last pose held on to the end of the rest its last stamp lies in (module
    docstring).  ``standing``: a ``pdr.config.ZeroVelocityConfig`` (default: its defaults)."""
    import numpy as np

    from pdr.tracker import standing_intervals, zero_velocity

    if imu is None or len(imu) < 2 or len(track) < 1:
        return track
    imu_t = np.asarray(imu.t_ns, dtype=np.int64)
    rests = standing_intervals(imu_t, zero_velocity(imu, standing)).astype(np.int64)
    # a rest that reaches either end of the IMU data reaches 1 s past it (a frame's exposure
    # instants may lie just outside the IMU's span)
    rests[rests[:, 0] <= imu_t[0], 0] -= 1_000_000_000
    rests[rests[:, 1] >= imu_t[-1], 1] += 1_000_000_000
    t, p, q = track.t_ns.astype(np.int64), track.p_m, track.q_wxyz
    first, last = int(t[0]), int(t[-1])
    for a, b in rests:
        if a < first <= b:
            t, p = np.concatenate([[a], t]), np.vstack([p[:1], p])
            q = None if q is None else np.vstack([q[:1], q])
        if a <= last < b:
            t, p = np.concatenate([t, [b]]), np.vstack([p, p[-1:]])
            q = None if q is None else np.vstack([q, q[-1:]])
    return Trajectory(track.name, t, p, q, None)


def calibrate_from_track(rec: Recording, vlp_config: Any, track: Trajectory, *, room: Room | None = None,
                         **calibrate_kw: Any):
    """``calibrate_recording`` with ``track`` as the poses: held over the rests at its ends,
    windows beyond them left out (module docstring)."""
    from vlp.calibration import calibrate_recording

    return calibrate_recording(rec, vlp_config, room=room, poses=held_over_rests(track, rec.imu),
                               span_slack_ns=0, **calibrate_kw)


def self_calibrate(rec: Recording, vlp_config: Any, *, room: Room | None = None, rounds: int = DEFAULT_ROUNDS,
                   replay_config: Any | None = None, progress: bool = False,
                   **calibrate_kw: Any) -> list[SelfCalibrationRound]:
    """``rounds`` rounds of replay -> calibrate (module docstring); the last round's
    ``room_out`` is the calibrated room.

    ``vlp_config``: the calibration's VlpConfig (``refrec calibrate --config``);
    ``replay_config``: the replay's ReplayConfig (default: the handheld preset), whose
    estimators are replaced by ``smoothed``; ``calibrate_kw`` go to ``calibrate_recording``
    (``max_motion_m``, ``multipath``, ...).  ConfigError when a round gives no track (no VLP fix).
    """
    from tools.pipeline import ReplayConfig, replay
    from vlp.calibration import calibrated_room

    if rounds < 1:
        raise ConfigError(f"--self-rounds must be >= 1, got {rounds}")
    room = room if room is not None else rec.room
    if room is None or rec.camera is None or rec.frames is None or not len(rec.frames):
        raise ConfigError(f"{rec.path}: self-calibration needs cam0 frames and room.yaml")
    config = replace(replay_config or ReplayConfig.preset("handheld"), estimators=("smoothed",))
    out: list[SelfCalibrationRound] = []
    for index in range(rounds):
        result = replay(rec, config, room=room, progress=progress)
        track = result.trajectories.get("smoothed")
        if track is None or len(track) < 2:
            which = "the given room" if index == 0 else f"the room of round {index}"
            raise ConfigError(f"{rec.path}: self-calibration round {index + 1}: the replay with {which} gave "
                              f"{len(result.measurements)} VLP fixes and no track to calibrate from"
                              + ("" if index == 0 else " (a walk covering more of the room may calibrate better)"))
        if track.q_wxyz is None:
            raise ConfigError(f"{rec.path}: self-calibration round {index + 1}: the track has no attitude")
        cal = calibrate_from_track(rec, vlp_config, track, room=room, **calibrate_kw)
        new_room = calibrated_room(room, cal)
        out.append(SelfCalibrationRound(room, track, len(result.measurements), cal, new_room))
        room = new_room
    return out
