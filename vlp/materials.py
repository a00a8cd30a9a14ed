"""Floor-material awareness: what floor each POI sees, and how much to trust its ranging (issue 5;
the paper's Figure 7: black mats, glossy wood and artificial grass break the ranging).

1. **Classify** (``patch_features``, ``MaterialClassifier``): per POI and window, features of
   what the camera sees,
   - ``log_albedo``: log of the window's DC level over the predicted illumination
     at the predicted floor point (``predicted_illumination``: the LEDs' power and Lambertian
     order when the room has them, ``room_illumination_params``, else unit-power m = 1 LEDs),
     minus log ``kappa`` (DN per unit albedo and irradiance; learned from POIs the map labels,
     ``AlbedoScale``), so it estimates the floor's albedo;
   - ``log_contrast``: spatial std / mean inside the patch (per frame, so the LEDs' common
     modulation cancels), median over the window's frames;
   - ``log_contrast_binned``: the same on 4 x 4-binned pixels with the sensor noise removed (its
     variance from the raw and 2 x 2-binned contrasts: white noise falls as 1 / n^2 with n x n
     binning, the texture does not), so the texture of the floor itself - planks, veins, canopy;
   - ``hot``: (max - median) / median of the binned patch, the specular hot spot (it moves with
     the view, so its median over frames is what a glossy floor keeps);
   - ``coherence``: orientation of the texture (the structure tensor summed over the window's
     frames, its sensor-noise part removed, ``summed_coherence``), wood grain and planks;
   and, kept for logging but not classified on (it depends on the motion, so a classifier fitted
   on still patches would not transfer), ``temporal``: the std of the frame-to-frame change of
   the patch's texture pattern (patch / its mean), large where the canopy's parallax changes the
   image with every step.  The tracker computes these per-frame measures for all POIs of a
   frame at once (``vlp.material_batch``, the same numbers bit for bit as patch by patch).
   A Gaussian-mixture class model per material (``fit_classifier``, EM; ``default_classifier``:
   4 Gaussians per material fitted on ``tools.experiments.materials_walk.simulated_patches``)
   gives the most likely material, or ``"unknown"`` when the best material's nearest component
   is further than ``unknown_mahalanobis``.
2. **Map**: with a room.yaml material map and a predicted pose, each POI's map material at its
   predicted floor point; ``disagree`` marks POIs whose classifier label is confident and
   differs from the map.
3. **Adapt**: per material, the calibration-free spread of eq. (8) (``MaterialModels``, a running
   median of the spreads fitted on windows whose POIs were all that material) and the
   measurement noise, learnt online from the whitened residuals of the pose fits on its POIs
   (``MaterialModels.relative_inflation``: the amplitude std of a material is inflated by its
   robust residual scale over the best material's); unreliable floors (``gate_materials``:
   artificial grass, black mat) are gated, POIs showing a specular hot spot (``hot_gate``) too,
   and specular floors (glossy wood, marble) down-weighted by at least
   ``MaterialConfig.inflation``.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import gaussian_filter

from datasets.errors import ConfigError
from datasets.records import MATERIALS, CameraModel, Room

# the per-frame patch maths, for all POIs of a frame at once (``detrend_plane`` is kept importable from here)
from .material_batch import (N_MEASURES, TENSOR_SIGMA_PX, detrend_plane, frame_patch_measures_batch,  # noqa: F401
                             normalised_patches, stack_patches, texture_change_std)
from .material_constants import DEFAULT_COMPONENTS, DEFAULT_LABELS
from .poi import PoiLayout

FEATURES = ("log_albedo", "log_contrast", "log_contrast_binned", "hot", "coherence")
UNKNOWN = "unknown"
# ``summed_coherence``'s denominator is at least this fraction of the trace: where the noise
# estimate explains (nearly) all of it (a flat patch), the ratio would blow up (0.05: a flat
# 4 %-noise patch read 1.04); held-out matte wood 0.900 -> 0.917 pooled with 0.25 over 0.05
COHERENCE_FLOOR = 0.25


@dataclass(frozen=True)
class MaterialConfig:
    """Material awareness.  ``inflation``: amplitude-std factor per material (down-weighting);
    ``gate_materials``: POIs on these floors are gated (reason ``"material"``); ``kappa``: a fixed
    albedo scale (None = learn it from the map, ``AlbedoScale``); ``trust_map``: the map's
    material wins over the classifier where they disagree (the classifier still flags it)."""

    gate_materials: tuple[str, ...] = ("artificial_grass", "black_mat")
    inflation: tuple[tuple[str, float], ...] = (("glossy_wood", 3.0), ("marble", 1.5), ("matte_wood", 1.2),
                                                (UNKNOWN, 2.0))
    unknown_mahalanobis: float = 8.0
    kappa: float | None = None
    trust_map: bool = True
    bin_px: int = 4
    # a POI whose binned patch has a highlight this bright over its median (``hot``, median over
    # the window's frames) sees a specular reflection of an LED: gated (reason "material")
    # whatever its material; None = off
    hot_gate: float | None = 1.0
    # learned per-material measurement noise (``MaterialModels.noise_scale``): a material's
    # amplitude std is inflated by its robust residual scale over the best-fitting material's,
    # once ``learn_min_samples`` residuals are in, capped at ``learn_max_inflation``
    learn_noise: bool = True
    learn_min_samples: int = 40
    learn_max_inflation: float = 5.0

    def __post_init__(self) -> None:
        for m in self.gate_materials:
            if m not in MATERIALS:
                raise ConfigError(f"gate_materials: unknown material {m!r}")
        for m, f in self.inflation:
            if m not in MATERIALS and m != UNKNOWN:
                raise ConfigError(f"inflation: unknown material {m!r}")
            if not f >= 1.0:
                raise ConfigError(f"inflation of {m} must be >= 1, got {f}")
        if not self.unknown_mahalanobis > 0:
            raise ConfigError("unknown_mahalanobis must be > 0")
        if self.kappa is not None and not self.kappa > 0:
            raise ConfigError(f"kappa must be > 0, got {self.kappa}")
        if self.bin_px < 1:
            raise ConfigError("bin_px must be >= 1")
        if self.hot_gate is not None and not self.hot_gate > 0:
            raise ConfigError(f"hot_gate must be > 0 or None, got {self.hot_gate}")
        if self.learn_min_samples < 1 or not self.learn_max_inflation >= 1.0:
            raise ConfigError("learn_min_samples must be >= 1 and learn_max_inflation >= 1")

    def inflation_of(self, material: str) -> float:
        return dict(self.inflation).get(material, 1.0)


def predicted_illumination(p_floor_m: np.ndarray, led_positions_m: np.ndarray, power: np.ndarray | None = None,
                           lambertian_m: np.ndarray | None = None) -> np.ndarray:
    """(P,) floor irradiance sum_k P_k (m_k + 1) / 2 h_k^(m_k+1) / D_ik^(m_k+3) of generalized
    Lambertian LEDs, E = P (m + 1) / (2 pi) h^(m+1) / D^(m+3) up to the constant pi
    (docs/simulator.md, LEDs); without ``power`` / ``lambertian_m`` (K,) unit-power m = 1 LEDs,
    sum_k h_k^2 / D_ik^4.  ``room_illumination_params`` reads them from a room."""
    F = np.asarray(p_floor_m, float)
    L = np.asarray(led_positions_m, float)
    d2 = np.sum((F[:, None, :] - L[None]) ** 2, axis=-1)
    h = L[None, :, 2] - F[:, None, 2]
    if power is None and lambertian_m is None:
        return np.sum(h * h / (d2 * d2), axis=1)
    K = L.shape[0]
    P = np.ones(K) if power is None else np.asarray(power, float)
    m = np.ones(K) if lambertian_m is None else np.asarray(lambertian_m, float)
    return np.sum(P[None] * (m[None] + 1.0) / 2.0 * h ** (m[None] + 1.0) / d2 ** ((m[None] + 3.0) / 2.0), axis=1)


def room_illumination_params(room: Room) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(power (K,), lambertian_m (K,)) of the room's LEDs when every LED has both (room.yaml
    ``power`` / ``lambertian_m``, e.g. fixture values or a calibration), else (None, None): the
    unit-power m = 1 model.  With the materials room's fixtures (power 0.89-1.01, m 0.86-1.19)
    the log-albedo spread of gray mat falls from 0.036 to 0.026 (150 simulated poses, seed 2),
    which separates it from matte wood (gray / matte wood d' 1.83 -> 2.39)."""
    if not room.leds or any(led.power is None or led.lambertian_m is None for led in room.leds):
        return None, None
    return (np.array([float(led.power) for led in room.leds]), np.array([float(led.lambertian_m) for led in room.leds]))


def frame_patch_stats(patch: np.ndarray, bin_px: int = 4) -> tuple[float, float, float, float]:
    """(contrast, noise-free binned contrast, hot-spot index, coherence) of one frame's linear
    patch (h, w): the first four of ``frame_patch_measures``."""
    c1, tex, hot, coh = frame_patch_measures(patch, bin_px)[:4]
    return float(c1), float(tex), float(hot), float(coh)


def tensor_noise_factor(sigma_px: float = TENSOR_SIGMA_PX) -> float:
    """E[jxx + jyy] per pixel and unit noise variance: the squared norm of the impulse
    responses of the structure tensor's gradients (1.25 px Gaussian, then central differences)
    for white noise (the same filters applied to a unit impulse)."""
    n = 2 * int(np.ceil(4 * sigma_px)) + 3
    delta = np.zeros((n, n))
    delta[n // 2, n // 2] = 1.0
    g = gaussian_filter(delta, sigma_px, mode="constant")
    gx = 0.5 * (g[1:-1, 2:] - g[1:-1, :-2])
    gy = 0.5 * (g[2:, 1:-1] - g[:-2, 1:-1])
    return float(np.sum(gx * gx) + np.sum(gy * gy))


def summed_coherence(tensors: np.ndarray, sigma_px: float = TENSOR_SIGMA_PX) -> np.ndarray:
    """(...,) coherence of the structure tensor summed over frames, with the sensor noise's
    isotropic part removed: |(sum (jxx - jyy), sum 2 jxy)| / (sum tr - f sum n s2), floored at
    ``COHERENCE_FLOOR`` of the trace; ``tensors`` (F, ..., 4) per frame (jxx - jyy, 2 jxy, jxx + jyy, n s2)
    (``frame_patch_measures``), f = ``tensor_noise_factor``.  A frame's noise adds f s2 per
    pixel to the trace and nothing to the anisotropy on average, and the floor's texture keeps
    its orientation from frame to frame: the sum grows the grain's anisotropy F-fold and its
    noise only sqrt(F)-fold (the median of per-frame coherences does not, and is biased low by
    the noise).  Held-out simulated patches (60 poses x 6 frames, seeds 2-4): gray mat / matte
    wood d' 1.28 -> 1.88 (4 frames) / 2.17 (6 frames)."""
    T = np.asarray(tensors, float)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        S = np.nansum(T, axis=0)
        tr = S[..., 2]
        clean = np.maximum(tr - tensor_noise_factor(sigma_px) * S[..., 3], COHERENCE_FLOOR * tr)
        return np.where(tr > 0, np.hypot(S[..., 0], S[..., 1]) / clean, np.nan)


def frame_patch_measures(patch: np.ndarray, bin_px: int = 4, sigma_px: float = TENSOR_SIGMA_PX) -> np.ndarray:
    """(8,) of one frame's linear patch (h, w): contrast, noise-free binned contrast, hot-spot
    index, coherence, then the structure tensor for ``summed_coherence``: jxx - jyy, 2 jxy,
    jxx + jyy (sums over the patch) and n s2 (pixel count times the sensor-noise variance in
    DN^2, from the raw and 2 x 2-binned contrasts); NaN when the patch's mean is not positive.

    Contrasts on the patch after a least-squares plane is removed (``detrend_plane``: the
    irradiance's fall across the footprint), the binned one on n x n bins (``bin_px``) with
    the white sensor noise's share removed; the hot-spot index before it.  Coherence:
    (l1 - l2) / (l1 + l2) of the structure tensor summed over the patch smoothed by a
    1.25 px Gaussian (Bigun and Granlund 1987): sensor noise and mat fibres are isotropic
    (about 0), wood grain and planks are oriented (toward 1).  The maths is
    ``vlp.material_batch.frame_patch_measures_batch`` with one patch (the tracker's call,
    for all POIs of a frame at once; the same numbers bit for bit)."""
    x = np.asarray(patch, float)
    if x.ndim != 2:
        raise ValueError(f"frame_patch_measures needs one (h, w) patch, got shape {x.shape}")
    return frame_patch_measures_batch(x[None], bin_px, sigma_px)[0]


def patch_features(dc: np.ndarray, illumination: np.ndarray, kappa: float, frame_stats: np.ndarray) -> np.ndarray:
    """(P, 5) features (``FEATURES``) from the window DC (P,), predicted illumination (P,), the
    albedo scale and per-frame measures (F, P, 8) (``frame_patch_measures``): medians over the
    frames, the coherence from the summed tensors (``summed_coherence``).  With (F, P, 4)
    (``frame_patch_stats``, session 4's features) the coherence is the per-frame median."""
    st = np.asarray(frame_stats, float)
    with np.errstate(divide="ignore", invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(st[..., :4], axis=0)  # (P, 4)
        coh = summed_coherence(st[..., 4:8]) if st.shape[-1] >= N_MEASURES else med[:, 3]
        alb = np.log(np.maximum(np.asarray(dc, float), 1e-12) / (kappa * np.asarray(illumination, float)))
        return np.column_stack([alb, np.log(np.maximum(med[:, 0], 1e-6)), np.log(np.maximum(med[:, 1], 1e-6)),
                                med[:, 2], coh])


@dataclass(frozen=True)
class MaterialClassifier:
    """Gaussian mixture class models over ``FEATURES``: components ``means`` (K, D), ``covs``
    (K, D, D); ``component_class`` (K,) the index in ``labels`` of each component's material and
    ``log_weights`` (K,) its log weight within the material (None: one component per material,
    K = C, weight 1, i.e. one Gaussian per class).  A material's likelihood is
    sum_j w_j N(x; mu_j, S_j) over its components (equal priors over the materials); its
    Mahalanobis distance (``unknown_mahalanobis``) is that of its nearest component."""

    labels: tuple[str, ...]
    means: np.ndarray
    covs: np.ndarray
    unknown_mahalanobis: float = 8.0
    component_class: np.ndarray | None = None
    log_weights: np.ndarray | None = None

    def _components(self) -> tuple[np.ndarray, np.ndarray]:
        K = len(self.means)
        cls = np.arange(K) if self.component_class is None else np.asarray(self.component_class, int)
        lw = np.zeros(K) if self.log_weights is None else np.asarray(self.log_weights, float)
        return cls, lw

    def scores(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """((N, C) log-likelihoods, (N, C) squared Mahalanobis distances to each material's
        nearest component)."""
        x = np.asarray(features, float)
        diff = x[:, None, :] - np.asarray(self.means)[None]
        inv = np.linalg.inv(self.covs)
        m2k = np.einsum("nki,kij,nkj->nk", diff, inv, diff)
        llk = -0.5 * (m2k + np.linalg.slogdet(self.covs)[1][None])
        cls, lw = self._components()
        C = len(self.labels)
        ll = np.full((len(x), C), -np.inf)
        m2 = np.full((len(x), C), np.inf)
        for c in range(C):
            k = cls == c
            if np.any(k):
                ll[:, c] = np.logaddexp.reduce(llk[:, k] + lw[k][None], axis=1)
                m2[:, c] = np.min(m2k[:, k], axis=1)
        return ll, m2

    def classify(self, features: np.ndarray) -> np.ndarray:
        """(N,) material names, ``"unknown"`` for non-finite features or far from every class."""
        x = np.asarray(features, float)
        out = np.full(len(x), UNKNOWN, dtype=object)
        ok = np.all(np.isfinite(x), axis=1)
        if not np.any(ok):
            return out
        ll, m2 = self.scores(x[ok])
        best = np.argmax(ll, axis=1)
        d = np.sqrt(m2[np.arange(len(best)), best])
        lab = np.array(self.labels, dtype=object)[best]
        lab[d > self.unknown_mahalanobis] = UNKNOWN
        out[ok] = lab
        return out


def _gaussian_mixture(x: np.ndarray, k: int, ridge: float, iterations: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(means (k, D), covs (k, D, D), log weights (k,)) of a k-component Gaussian mixture fitted
    by EM (Dempster, Laird and Rubin 1977) to the rows of ``x``, each covariance plus ``ridge`` I.
    Deterministic start: the samples split into k equal groups along their first principal
    axis.  Components left with fewer than D + 2 samples' weight are dropped."""
    n, dim = x.shape
    evec = np.linalg.eigh(np.cov(x.T))[1]
    proj = (x - x.mean(axis=0)) @ evec[:, -1]
    groups = np.minimum((np.argsort(np.argsort(proj)) * k) // n, k - 1)
    r = np.eye(k)[groups]  # (n, k) responsibilities
    I = ridge * np.eye(dim)
    for it in range(iterations + 1):
        nk = r.sum(axis=0)
        keep = nk >= dim + 2
        r, nk = r[:, keep], nk[keep]
        w = nk / n
        mu = (r.T @ x) / nk[:, None]
        cov = np.array([((x - mu[j]).T * r[:, j]) @ (x - mu[j]) / nk[j] + I for j in range(len(nk))])
        if it == iterations:
            break
        d = x[:, None, :] - mu[None]
        m2 = np.einsum("nki,kij,nkj->nk", d, np.linalg.inv(cov), d)
        ll = np.log(w)[None] - 0.5 * (m2 + np.linalg.slogdet(cov)[1][None])
        r = np.exp(ll - ll.max(axis=1, keepdims=True))
        r /= r.sum(axis=1, keepdims=True)
    return mu, cov, np.log(w)


def fit_classifier(features: np.ndarray, labels: np.ndarray, *, ridge: float = 1e-3,
                   unknown_mahalanobis: float = 8.0, components: int = 1, iterations: int = 60) -> MaterialClassifier:
    """Class models from labelled features (N, D): per material with >= 3 finite samples, a
    Gaussian (``components`` 1: mean and ridge-regularised covariance) or a ``components``-Gaussian
    mixture (``_gaussian_mixture``, with at least 10 samples per component, else fewer)."""
    x = np.asarray(features, float)
    lab = np.asarray(labels, dtype=object)
    if components < 1:
        raise ConfigError(f"components must be >= 1, got {components}")
    ok = np.all(np.isfinite(x), axis=1)
    names = tuple(m for m in MATERIALS if np.sum((lab == m) & ok) >= 3)
    if not names:
        raise ConfigError("fit_classifier needs >= 3 finite samples of at least one material")
    means, covs, cls, lws = [], [], [], []
    for c, m in enumerate(names):
        xm = x[(lab == m) & ok]
        k = max(1, min(components, len(xm) // 10))
        if k == 1:
            mu, cov, lw = xm.mean(axis=0)[None], (np.cov(xm.T) + ridge * np.eye(x.shape[1]))[None], np.zeros(1)
        else:
            mu, cov, lw = _gaussian_mixture(xm, k, ridge, iterations)
        means.extend(mu)
        covs.extend(cov)
        lws.extend(lw)
        cls.extend([c] * len(mu))
    if components == 1:
        return MaterialClassifier(names, np.array(means), np.array(covs), unknown_mahalanobis)
    return MaterialClassifier(names, np.array(means), np.array(covs), unknown_mahalanobis, np.array(cls), np.array(lws))


class AlbedoScale:
    """kappa (window DC per unit albedo and predicted irradiance), a running median over the
    POIs whose map material is known: kappa_i = DC_i / (illumination_i albedo(map_i))."""

    ALBEDO = {"white_mat": 0.80, "gray_mat": 0.40, "black_mat": 0.06, "matte_wood": 0.35,
              "glossy_wood": 0.30, "marble": 0.65, "artificial_grass": 0.12}  # docs/simulator.md

    def __init__(self, kappa: float | None = None, history: int = 400):
        self.fixed = kappa
        self._k: list[float] = []
        self._history = history

    def update(self, dc: np.ndarray, illumination: np.ndarray, map_material: np.ndarray | None) -> None:
        if self.fixed is not None or map_material is None:
            return
        for d, e, m in zip(dc, illumination, map_material):
            a = self.ALBEDO.get(str(m))
            if a is not None and d > 0 and e > 0:
                self._k.append(float(d / (e * a)))
        del self._k[:-self._history]

    @property
    def value(self) -> float | None:
        if self.fixed is not None:
            return self.fixed
        return float(np.median(self._k)) if len(self._k) >= 9 else None


@dataclass(frozen=True)
class MaterialAssessment:
    """One window: per candidate POI (C,) labels, map labels, disagreement, gate and inflation."""

    label: np.ndarray  # classifier (or "unknown")
    map_label: np.ndarray | None  # room.yaml at the predicted floor point
    used: np.ndarray  # the material the gate acted on
    disagree: np.ndarray  # bool
    gate: np.ndarray  # bool
    sigma_inflation: np.ndarray  # float >= 1
    features: np.ndarray  # (C, 5)
    temporal: np.ndarray  # (C,) median frame-to-frame texture change


@dataclass
class MaterialModels:
    """Per material, learnt on the walk: the calibration-free spreads (eq. 8) fitted on windows
    dominated by that material, and the whitened amplitude residuals of the final pose fit on
    its POIs (the measurement noise the floor really has: a specular lobe or the grass canopy
    changes the LEDs' ratios at a POI, which the ranging model does not know)."""

    shapes: dict = field(default_factory=dict)
    residuals2: dict = field(default_factory=dict)
    history: int = 4000

    def add(self, material: str, shape: float) -> None:
        if shape is not None and np.isfinite(shape):
            self.shapes.setdefault(material, []).append(float(shape))

    def shape(self, material: str) -> float | None:
        v = self.shapes.get(material)
        return float(np.median(v)) if v else None

    def add_residuals(self, material: str, whitened: np.ndarray) -> None:
        r = np.asarray(whitened, float).ravel()
        r = r[np.isfinite(r)]
        if len(r):
            v = self.residuals2.setdefault(material, [])
            v.extend((r * r).tolist())
            del v[:-self.history]

    def noise_scale(self, material: str, min_samples: int = 40) -> float | None:
        """Robust residual scale sqrt(median(r^2) / 0.4549) (0.4549: median of chi-square(1)),
        or None with fewer than ``min_samples`` residuals."""
        v = self.residuals2.get(material)
        if not v or len(v) < min_samples:
            return None
        return float(np.sqrt(np.median(v) / 0.4549))

    def relative_inflation(self, min_samples: int = 40, cap: float = 5.0) -> dict[str, float]:
        """Per material: its noise scale over the smallest one, in [1, cap]."""
        scales = {m: self.noise_scale(m, min_samples) for m in self.residuals2}
        scales = {m: v for m, v in scales.items() if v is not None and v > 0}
        if len(scales) < 2:
            return {}
        best = min(scales.values())
        return {m: float(min(max(v / best, 1.0), cap)) for m, v in scales.items()}


class MaterialTracker:
    """Collects per-frame patch statistics of the candidate POIs and assesses each window."""

    def __init__(self, room: Room, camera: CameraModel, layout: PoiLayout, config: MaterialConfig = MaterialConfig(),
                 *, window_frames: int = 50, classifier: MaterialClassifier | None = None):
        self.room, self.camera, self.layout, self.config = room, camera, layout, config
        self.classifier = classifier or default_classifier(config.unknown_mahalanobis)
        self.scale = AlbedoScale(config.kappa)
        self.models = MaterialModels()
        self._n = int(window_frames)
        self._stats = np.full((self._n, len(layout), N_MEASURES), np.nan)
        self._power, self._lambertian_m = room_illumination_params(room)
        self._temporal = np.full((self._n, len(layout)), np.nan)
        self._dc = np.zeros((self._n, len(layout)))
        self._prev: np.ndarray | list[np.ndarray] | None = None  # last frame's normalised patches
        self._count = 0
        self.last: MaterialAssessment | None = None

    def push(self, frame: np.ndarray, poi_means: np.ndarray) -> None:
        """One frame: every candidate POI's ``frame_patch_measures`` and the std of its texture
        pattern's change since the previous frame (``vlp.material_batch``: all POIs at once
        when the layout's patches have one size, as ``vlp.poi.make_layout`` gives; else patch
        by patch, with the same numbers), and the POIs' means ``poi_means`` (P,)."""
        slot = self._count % self._n
        img = np.asarray(frame)
        stack = stack_patches(img, self.layout.rows, self.layout.cols)
        if stack is not None:
            self._stats[slot] = frame_patch_measures_batch(stack, self.config.bin_px)
            cur = normalised_patches(stack)
            if self._prev is not None:
                self._temporal[slot] = texture_change_std(cur, self._prev)
        else:
            cur = []
            for i, ((v0, v1), (u0, u1)) in enumerate(zip(self.layout.rows, self.layout.cols)):
                patch = img[v0:v1, u0:u1].astype(float)[None]
                self._stats[slot, i] = frame_patch_measures_batch(patch, self.config.bin_px)[0]
                cur.append(normalised_patches(patch)[0])
                if self._prev is not None:
                    self._temporal[slot, i] = texture_change_std(cur[i][None], self._prev[i][None])[0]
        self._prev = cur
        self._dc[slot] = poi_means
        self._count += 1

    def assess(self, p_floor_pred: np.ndarray | None) -> MaterialAssessment:
        """Classify every candidate POI over the current window (``p_floor_pred`` (C, 3): the
        POIs' floor points at the predicted pose, None without a prediction)."""
        C = len(self.layout)
        n = min(self._count, self._n)
        dc = self._dc[:n].mean(axis=0)
        map_label = None
        if p_floor_pred is not None:
            illum = predicted_illumination(p_floor_pred, self.room.led_positions_m, self._power, self._lambertian_m)
            if self.room.zones or self.room.floor_default:
                map_label = self.room.material_at(np.asarray(p_floor_pred)[:, :2])
                inside = _inside(self.room, p_floor_pred)
                map_label = np.where(inside, map_label, UNKNOWN)
            self.scale.update(dc, illum, None if map_label is None else map_label)
        else:
            illum = np.full(C, np.nan)
        kappa = self.scale.value
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            temporal = np.nanmedian(self._temporal[:n], axis=0) if n > 1 else np.full(C, np.nan)
        feats = patch_features(dc, illum, kappa if kappa else np.nan, self._stats[:n])
        label = self.classifier.classify(feats)
        cfg = self.config
        if map_label is not None:
            disagree = (label != UNKNOWN) & (map_label != UNKNOWN) & (label != map_label)
            used = np.where((map_label != UNKNOWN) & cfg.trust_map, map_label, label)
            # a confident classifier beats the map where they disagree only when asked to
        else:
            disagree = np.zeros(C, bool)
            used = label
        gate = np.isin(used.astype(str), cfg.gate_materials)
        if cfg.hot_gate is not None:
            with np.errstate(invalid="ignore"):
                gate |= np.asarray(feats[:, 3] > cfg.hot_gate)
        learned = self.models.relative_inflation(cfg.learn_min_samples, cfg.learn_max_inflation) if cfg.learn_noise else {}
        infl = np.array([max(cfg.inflation_of(str(m)), learned.get(str(m), 1.0)) for m in used])
        self.last = MaterialAssessment(label, map_label, used, disagree, gate, infl, feats, temporal)
        return self.last

    def update_models(self, result, sel: np.ndarray, gated: np.ndarray) -> None:
        """Record the window's calibration-free spread for its dominant material (>= 2/3 of the
        used POIs) and each used POI's whitened residuals (its kept pairs) for its material."""
        if self.last is None:
            return
        used = self.last.used[np.asarray(sel, int)]
        res = getattr(result, "residuals", None)
        if res is not None and result.p_m is not None and result.accepted:
            res = np.asarray(res, float)
            g = np.asarray(gated, bool)
            for i, m in enumerate(used.astype(str)):
                if m != UNKNOWN and i < len(res):
                    self.models.add_residuals(m, res[i][~g[i]])
        if result.shape_fit is None:
            return
        names, counts = np.unique(used.astype(str), return_counts=True)
        j = int(np.argmax(counts))
        if counts[j] >= 2 * len(used) / 3:
            self.models.add(str(names[j]), result.shape_fit)


def _inside(room: Room, p_floor: np.ndarray) -> np.ndarray:
    b = np.asarray(room.floor_bounds_m, float)
    xy = np.asarray(p_floor, float)[:, :2]
    return np.all((xy >= b[0]) & (xy <= b[1]), axis=1)


def default_classifier(unknown_mahalanobis: float = 8.0) -> MaterialClassifier:
    """The classifier fitted on simulated patches (``vlp.material_constants.DEFAULT_COMPONENTS``:
    a 4-Gaussian mixture per material; how it was fitted and what it scores: that module)."""
    c = np.array([r[0] for r in DEFAULT_COMPONENTS], int)
    iu = np.triu_indices(len(FEATURES))
    covs = np.zeros((len(c), len(FEATURES), len(FEATURES)))
    for k, r in enumerate(DEFAULT_COMPONENTS):
        covs[k][iu] = r[3]
        covs[k] = covs[k] + np.triu(covs[k], 1).T
    return MaterialClassifier(tuple(DEFAULT_LABELS), np.array([r[2] for r in DEFAULT_COMPONENTS]), covs,
                              unknown_mahalanobis, c, np.array([r[1] for r in DEFAULT_COMPONENTS]))
