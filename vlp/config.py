"""Typed configuration of the VLP pipeline (STYLE.md point 6).

One frozen dataclass, validated on construction (``ConfigError``), units in the names.  The
defaults reproduce the paper's receiver (Section 4.2, 5.3): N = 50 frames per window, nine
32 x 32 POIs on the 3 x 3 grid, one estimate per frame once the window is full.
"""
from __future__ import annotations

from dataclasses import dataclass

from datasets.errors import ConfigError

METHODS = ("paper", "joint")
MODELS = ("sech", "lambertian")
RANGINGS = ("auto", "calibrated", "calibration_free", "nominal")
PNP_METHODS = ("sqpnp", "iterative", "ippe")
LOSSES = ("linear", "soft_l1", "huber", "cauchy")


TIMING_MODELS = ("window", "envelope")


@dataclass(frozen=True)
class VlpConfig:
    """Every knob of ``VlpEstimator`` / ``run_vlp``.

    - ``window_frames``: N of eq. (3), frames per DFT window.
    - ``hop``: frames between estimates once the window is full (1 = every frame).
    - ``poi_layout``: ``"paper3x3"`` (Section 5.3 grid scaled to the resolution), ``"spread:<nu>x<nv>"``
      (a grid over the whole image, vlp.poi.spread_grid_px) or ``"grid:<n>"``
      (an n x n grid with the same margins); ``poi_size_px`` = 2^n side of each square POI.
    - ``linearize``: undo ``cam0/sensor.yaml`` ``tone_curve`` pixel by pixel before averaging.
    - ``exposure_correction``: divide amplitudes by the exposure sinc (eq. 4, 6) and by the
      rolling-shutter row-averaging factor.
    - ``method``: ``"paper"`` (eq. 7-12, two stages) or ``"joint"`` (``vlp.joint``).
    - ``model``: attenuation model, ``"sech"`` (eq. 5) or ``"lambertian"`` (generalised
      Lambertian point source, E ~ P h^(m+1) / D^(m+3)).
    - ``ranging``: where the per-LED parameters come from: ``"calibrated"`` (room.yaml
      ``calibration`` keys, written by ``vlp.calibration``), ``"nominal"`` (room.yaml
      ``power`` / ``lambertian_m``, lambertian model only), ``"calibration_free"`` (eq. 8:
      equal C' for all LEDs, one spread fitted per window), ``"auto"`` (calibrated when every
      LED carries a calibration, else calibration-free).
    - ``sigma_init_per_m``: start value of the calibration-free spread (sech sigma, 1/m) and
      ``lambertian_m_init`` of the calibration-free Lambertian order.
    - ``pnp_refine_iterations``: at most this many weighted Gauss-Newton steps after PnP (the
      PnP solution is the unweighted optimum, so 2-3 steps converge).
    - ``pixel_sigma_px``: pixel noise of a POI centre for the PnP weights (eq. 10-12).
    - ``max_reprojection_rms_px``: two-stage estimates whose refined reprojection RMS exceeds
      this are rejected (``VlpResult.accepted`` False); a joint estimate is accepted when its
      fit converged with every POI ray on the floor and a finite covariance.
    - ``noise_bins``: DFT bins away from the LEDs tracked to estimate the amplitude noise.
    - ``joint_loss`` / ``joint_f_scale``: scipy ``least_squares`` robust loss and its scale (in
      units of the amplitude noise) of the joint fit; ``joint_starts``: starting poses tried
      (two-stage pose, its mirror, level and rotated starts).
    - ``min_snr``: amplitudes below ``min_snr`` x noise are treated as missing at that POI.
    - ``timing_correction``: estimate each frame's exposure-start offset from the window's own
      spectrum and evaluate the DFT on the corrected instants (``vlp.spectrum``; beyond the
      paper: frame jitter otherwise spreads the strongest LED over every bin).
    - ``max_timing_offset_s``: offsets are clipped to +- this.
    - ``multipath_correction``: apply the learnt per-LED log-amplitude correction over the floor
      stored by ``refrec calibrate`` (``vlp.multipath``).  Off by default: on the simulated paper
      room the correction learnt from the ``paper-calib`` walk made the model worse than the law
      alone (against the simulator's own direct + bounce light: 0.029 vs 0.017 rms in log A over
      the LED square) and static6dof's joint_calibrated p90 2.3 / 2.8 m instead of 0.9 m; the
      calibration still fits it, as a nuisance term that de-biases the law's parameters.
    - ``model_error``: add the calibration's model-error std (``log_sigma_model``) to the
      amplitude noise in the fits, so that covariances include the model error.
    - ``floor_warm_start``: start each window's floor-point fit (eq. 9) where the previous
      accepted window's floor points ended, besides the grid starts.  Good for a static phone;
      on a walk the previous window's points are ~0.2 s and 0.25 m old and pull the fit into
      the previous window's minimum, so the tracker switches it off
      (``tools.pipeline.tracker_vlp_config``).
    - ``timing_model``: how the exposure-start offsets are estimated (``timing_correction``):
      ``"window"`` (each new frame against the window's mean level and tones as it arrives, the
      original behaviour) or ``"envelope"`` (at each estimate, every frame of the window
      afresh from its nominal instant under a moving-window model, a polynomial level and
      linearly varying tones: ``vlp.spectrum.envelope_timing_offsets``).  On a walking phone a
      POI's level drifts by several LED amplitudes and its amplitudes by tens of percent per
      window, so "window" reads the new frame's difference as a timing offset (paper-walk:
      0.8 ms rms error against a 0.22 ms true jitter) and fits the window on wrong instants.
    - ``timing_rounds``: Gauss-Newton steps of the "envelope" fit.
    - ``timing_prior_s``: std of the zero-mean prior on each offset in the "envelope" fit (s;
      None: none).  The moving window's model is not exact either (non-linear envelopes, the
      frame-common LED fluctuation), and without the prior the fit reads that into the offsets
      (paper-walk seed 1, 25 s: 0.30 ms rms offset error without, 0.20 ms with 0.3 ms, against
      0.22 ms of true jitter and 0.8 ms for "window").
    - ``gravity_sigma_rad``: std (rad) of the IMU's gravity direction as a prior on the joint
      fit's tilt (``vlp.joint.fit_joint(up_in_body=)``); None: none.  The estimator does not
      read the IMU itself: whoever feeds the frames calls ``VlpEstimator.set_gravity`` (the
      replay from the AHRS, ``tools.pipeline.run_camera_vlp``; the live tracker from its
      online AHRS).  Without a prior the joint fit of a walking phone trades tilt against
      position (pitch / roll 5-95 % -54..+74 deg on paper-walk seed 1).
    - ``joint_max_chi2_reduced``: a joint estimate whose whitened chi-square per degree of
      freedom (``JointFit.chi2_reduced``) exceeds this is not accepted; None: no such test.
    - ``max_window_rotation_rad``: an estimate is not accepted when the phone turned by more
      than this over its window (told by ``set_gravity(window_rotation_rad=)``): every method
      fits one pose to the whole window.  None: no such test.
    - ``max_outside_room_m``: an estimate is not accepted when its position lies more than this
      outside the room's floor bounds, or its height not strictly between the floor and the
      ceiling (``within_room``): a pose metres outside the room, or at the height bound of the
      fit, is a failed solve, not a fix.  None: no such test.
    """

    window_frames: int = 50
    hop: int = 1
    poi_layout: str = "paper3x3"
    poi_size_px: int = 32
    linearize: bool = True
    exposure_correction: bool = True
    method: str = "paper"
    model: str = "sech"
    ranging: str = "auto"
    sigma_init_per_m: float = 0.6
    lambertian_m_init: float = 1.0
    pixel_sigma_px: float = 0.25
    max_reprojection_rms_px: float = 60.0
    pnp_method: str = "sqpnp"
    pnp_refine_iterations: int = 3
    noise_bins: int = 4
    joint_loss: str = "soft_l1"
    joint_f_scale: float = 3.0
    joint_starts: int = 4
    min_snr: float = 2.0
    floor_iterations: int = 12
    timing_correction: bool = True
    max_timing_offset_s: float = 0.002
    multipath_correction: bool = False
    model_error: bool = True
    floor_warm_start: bool = True
    timing_model: str = "window"
    timing_rounds: int = 3
    timing_prior_s: float | None = 3e-4
    gravity_sigma_rad: float | None = None
    joint_max_chi2_reduced: float | None = None
    max_window_rotation_rad: float | None = None
    max_outside_room_m: float | None = None

    def __post_init__(self) -> None:
        if self.window_frames < 4:
            raise ConfigError(f"window_frames must be >= 4, got {self.window_frames}")
        if self.hop < 1:
            raise ConfigError(f"hop must be >= 1, got {self.hop}")
        n = int(self.poi_size_px)
        if n < 1 or n & (n - 1):
            raise ConfigError(f"poi_size_px must be a power of two (2^n), got {self.poi_size_px}")
        if self.poi_layout.startswith("spread:"):
            try:
                nu, nv = (int(v) for v in self.poi_layout[7:].split("x"))
            except ValueError:
                raise ConfigError(f"poi_layout {self.poi_layout!r}: expected spread:<nu>x<nv>") from None
            if nu < 2 or nv < 2:
                raise ConfigError(f"poi_layout {self.poi_layout!r}: need nu, nv >= 2")
        elif not (self.poi_layout == "paper3x3" or self.poi_layout.startswith("grid:")):
            raise ConfigError(f"poi_layout must be 'paper3x3', 'grid:<n>' or 'spread:<nu>x<nv>', got {self.poi_layout!r}")
        if self.poi_layout.startswith("grid:"):
            try:
                g = int(self.poi_layout[5:])
            except ValueError:
                raise ConfigError(f"poi_layout {self.poi_layout!r}: <n> must be an integer") from None
            if g < 2:
                raise ConfigError(f"poi_layout {self.poi_layout!r}: need n >= 2")
        for name, value, allowed in (
            ("method", self.method, METHODS),
            ("model", self.model, MODELS),
            ("ranging", self.ranging, RANGINGS),
            ("pnp_method", self.pnp_method, PNP_METHODS),
            ("joint_loss", self.joint_loss, LOSSES),
        ):
            if value not in allowed:
                raise ConfigError(f"{name} must be one of {allowed}, got {value!r}")
        if self.ranging == "nominal" and self.model != "lambertian":
            raise ConfigError("ranging='nominal' needs model='lambertian' (power/lambertian_m keys)")
        for name in ("sigma_init_per_m", "lambertian_m_init", "pixel_sigma_px",
                     "max_reprojection_rms_px", "joint_f_scale"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.noise_bins < 1:
            raise ConfigError(f"noise_bins must be >= 1, got {self.noise_bins}")
        if self.joint_starts < 1 or self.floor_iterations < 1 or self.pnp_refine_iterations < 0:
            raise ConfigError("joint_starts, floor_iterations must be >= 1, pnp_refine_iterations >= 0")
        if self.timing_model not in TIMING_MODELS:
            raise ConfigError(f"timing_model must be one of {TIMING_MODELS}, got {self.timing_model!r}")
        if self.timing_prior_s is not None and not self.timing_prior_s > 0:
            raise ConfigError(f"timing_prior_s must be > 0 or None, got {self.timing_prior_s}")
        if not 1 <= self.timing_rounds <= 20:
            raise ConfigError(f"timing_rounds must be in [1, 20], got {self.timing_rounds}")
        for name in ("gravity_sigma_rad", "joint_max_chi2_reduced", "max_window_rotation_rad"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ConfigError(f"{name} must be > 0 or None, got {value}")
        if self.min_snr < 0:
            raise ConfigError(f"min_snr must be >= 0, got {self.min_snr}")
        if self.max_outside_room_m is not None and not self.max_outside_room_m >= 0:
            raise ConfigError(f"max_outside_room_m must be >= 0 or None, got {self.max_outside_room_m}")
