"""The tracker's VLP set-ups (``tracker_vlp_config``): what `refrec replay`, `refrec live` and
the walking experiments solve each window with.  Re-exported by ``tools.pipeline``."""
from __future__ import annotations

from datasets.errors import ConfigError

TRACKER_VLP_HOP = 10  # frames between VLP solves of the tracker's joint fit (5 solves/s at 50 fps)
TWO_STAGE_VLP_HOP = 5  # the same for its two-stage set-up (10 solves/s, sessions 4-7)
# A joint fix more than this outside the room's floor bounds (or not between floor and ceiling) is
# not accepted (``VlpConfig.max_outside_room_m``; the gated loop's ``plausible_fix`` margin; the
# two-stage set-up, ``method="paper"``, keeps the acceptance of sessions 4-8).  Session
# 16: in the office room (office-walk seeds 1-4 with the room calibrated from office-calib) the
# replay fed the filter fixes up to 19 m outside the 8 x 6 m room and at the fit's 2.78-m height
# bound, 12 of seed 1's 66 more than 1.5 m off: fused p90 6.30 / 2.53 / 6.32 / 7.05 m, and 0.72 /
# 0.81 / 0.62 / 0.90 m with them dropped (a helper's experiment, out/s16/selfcal-office).
ROOM_MARGIN_M = 0.5


def tracker_vlp_config(method: str = "joint"):
    """The tracker's VLP: beyond the paper's Section 5.3 set-up, POIs spread over the whole
    image (longer PnP baselines) and the generalized Lambertian model, which the calibration
    fit supports better than the sech model on every simulated room (vlp.calibration,
    ``preferred_model``).  ``VlpConfig()`` itself keeps the paper's defaults.

    ``method="joint"`` (default since session 8): the pose is fitted to all POI x LED
    amplitudes at once (``vlp.joint``, started from the two-stage pose, one start) with the
    IMU's gravity direction at the window's centre as a prior on the tilt (0.02 rad,
    ``VlpConfig.gravity_sigma_rad``; the replay feeds its AHRS, ``run_camera_vlp``); accepted
    when the fit's reduced chi-square is at most 2 and the phone turned less than 0.35 rad
    (20 deg) over the window (AHRS).  Why: outside the LEDs' rectangle a POI's amplitude ratios
    change slowly along the outward direction, so the two-stage floor fit of eq. (9) slides
    along that valley (POIs 1-2.5 m off at the last two lanes of paper-walk, a static phone
    there fails the same way) and the two-stage pose fails its reprojection check: paper-walk
    gave no fix after 40 s of its 57.  The joint fit ties every POI to one pose.  Chosen on
    seeds 1 and 2 (out/s8-lead; the chi-square and rotation limits from seed 1's fixes):
    VLP-only p90 0.252 / 0.235 m against 0.683 / 0.500 for the two-stage, fused 0.144 / 1.77 deg
    and 0.130 / 1.86 against 0.237 / 3.32 and 0.145 / 2.57; docs/walks.md
    has all five seeds.  ``method="paper"``: the two-stage set-up (sessions 3-7), which the
    aided loop still uses (shadow-walk and materials-walk as ``--receiver two-stage``).

    Solve rate: one pose every ``TRACKER_VLP_HOP`` = 10 frames for the joint fit
    (``TWO_STAGE_VLP_HOP`` = 5 for the two-stage set-up), not every frame.  The sliding DFT still
    takes every frame; consecutive 50-frame windows share 49 frames, so per-frame solves are
    nearly copies of each other (the filter would count the same evidence many times) and cost
    most of the replay's time.  The joint fit costs about 2 ms a solve more (``vlp.joint_fast``);
    at 10 frames the replay costs what the two-stage one did at 5 (demo walk, CPU seconds under
    ``taskset -c 1``: 4.57 against 4.67, 7.86 at 5 frames; out/s8-lead/cpu_split.py), which keeps
    issue 6's replay speed, and on the tune seeds 1 / 2 fused p90 0.164 m / 1.42 deg and 0.135 /
    1.96 against 0.145 / 1.77 and 0.130 / 1.86 at 5 frames.  ``replace(tracker_vlp_config(),
    hop=1)`` solves every frame.

    No floor-point warm start between windows (``VlpConfig.floor_warm_start``): on a walk the
    previous window's floor points pull the fit into that window's minimum.  Found by the
    session-3 loop work (``fused_vlp="loop"``, whose only effective difference was the missing
    warm start).

    Exposure timing re-estimated per solve under a moving-window model
    (``timing_model="envelope"``, session 5): the per-frame estimate against the window's mean
    level and tones reads a walking POI's drifting level and amplitudes as exposure offsets
    (0.81 ms rms against 0.22 ms true jitter on paper-walk) and fits the window on wrong
    instants (out/s5-walkvlp/SUMMARY.md).  It costs about 1-2 ms per solve."""
    from dataclasses import replace

    from vlp.config import VlpConfig

    two_stage = VlpConfig(poi_layout="spread:5x3", model="lambertian", hop=TWO_STAGE_VLP_HOP, floor_warm_start=False,
                          timing_model="envelope")
    if method == "paper":
        return two_stage
    if method != "joint":
        raise ConfigError(f"tracker_vlp_config: method must be 'joint' or 'paper', got {method!r}")
    return replace(two_stage, method="joint", hop=TRACKER_VLP_HOP, joint_starts=1, gravity_sigma_rad=0.02,
                   joint_max_chi2_reduced=2.0, max_window_rotation_rad=0.35, max_outside_room_m=ROOM_MARGIN_M)
