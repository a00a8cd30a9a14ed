"""Floor-material awareness: what floor each POI sees, and how much to trust its ranging (issue 5;
the paper's Figure 7: black mats, glossy wood and artificial grass break the ranging).

1. **Classify** (``patch_features``, ``MaterialClassifier``): per POI and window, features of
   what the camera sees,
   - ``log_albedo``: log of the window's DC level over the predicted illumination
     sum_k h_k^2 / D_ik^4 (unit-power Lambertian LEDs, m = 1, at the predicted floor point),
     minus log ``kappa`` (DN per unit albedo and irradiance; learned from POIs the map labels,
     ``AlbedoScale``), so it estimates the floor's albedo;
   - ``log_contrast``: spatial std / mean inside the patch (per frame, so the LEDs' common
     modulation cancels), median over the window's frames;
   - ``log_contrast_binned``: the same on 4 x 4-binned pixels with the sensor noise removed (its
     variance from the raw and 2 x 2-binned contrasts: white noise falls as 1 / n^2 with n x n
     binning, the texture does not), so the texture of the floor itself - planks, veins, canopy;
   - ``hot``: (max - median) / median of the binned patch, the specular hot spot (it moves with
     the view, so its median over frames is what a glossy floor keeps);
   - ``coherence``: orientation of the texture (structure tensor), wood grain and planks;
   and, kept for logging but not classified on (it depends on the motion, so a classifier fitted
   on still patches would not transfer), ``temporal``: the std of the frame-to-frame change of
   the patch's texture pattern (patch / its mean), large where the canopy's parallax changes the
   image with every step.
   A Gaussian class model per material (mean and covariance of the features, fitted on labelled
   simulated patches by ``fit_classifier``; ``default_classifier`` holds the constants fitted by
   ``tools.experiments.materials_walk.simulated_patches``) gives the most likely material, or ``"unknown"`` when the best
   class's Mahalanobis distance exceeds ``unknown_mahalanobis``.
2. **Map**: with a room.yaml material map and a predicted pose, each POI's map material at its
   predicted floor point; ``disagree`` marks POIs whose classifier label is confident and
   differs from the map.
3. **Adapt**: per material, the calibration-free spread of eq. (8) (``MaterialModels``, a running
   median of the spreads fitted on windows whose POIs were all that material) and an amplitude-
   noise inflation; unreliable floors (``gate_materials``: artificial grass, black mat) are gated,
   specular ones (glossy wood, marble) down-weighted by ``MaterialConfig.inflation``.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from datasets.errors import ConfigError
from datasets.records import MATERIALS, CameraModel, Room

from .poi import PoiLayout

FEATURES = ("log_albedo", "log_contrast", "log_contrast_binned", "hot", "coherence")
UNKNOWN = "unknown"


@dataclass(frozen=True)
class MaterialConfig:
    """Material awareness.  ``inflation``: amplitude-std factor per material (down-weighting);
    ``gate_materials``: POIs on these floors are gated (reason ``"material"``); ``kappa``: a fixed
    albedo scale (None = learn it from the map, ``AlbedoScale``); ``trust_map``: the map's
    material wins over the classifier where they disagree (the classifier still flags it)."""

    gate_materials: tuple[str, ...] = ("artificial_grass", "black_mat")
    inflation: tuple[tuple[str, float], ...] = (("glossy_wood", 3.0), ("marble", 1.5), ("matte_wood", 1.2),
                                                (UNKNOWN, 2.0))
    unknown_mahalanobis: float = 6.0
    kappa: float | None = None
    trust_map: bool = True
    bin_px: int = 4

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

    def inflation_of(self, material: str) -> float:
        return dict(self.inflation).get(material, 1.0)


def predicted_illumination(p_floor_m: np.ndarray, led_positions_m: np.ndarray) -> np.ndarray:
    """(P,) sum_k h_k^2 / D_ik^4: floor irradiance of unit-power Lambertian (m = 1) LEDs,
    E = P (m + 1) / (2 pi) h^(m+1) / D^(m+3) up to the constant (docs/simulator.md, LEDs)."""
    F = np.asarray(p_floor_m, float)
    L = np.asarray(led_positions_m, float)
    d2 = np.sum((F[:, None, :] - L[None]) ** 2, axis=-1)
    h = L[None, :, 2] - F[:, None, 2]
    return np.sum(h * h / (d2 * d2), axis=1)


def frame_patch_stats(patch: np.ndarray, bin_px: int = 4) -> tuple[float, float, float, float]:
    """(contrast, noise-free binned contrast, hot-spot index, coherence) of one frame's linear
    patch (h, w).

    Coherence: (l1 - l2) / (l1 + l2) of the structure tensor summed over the 2 x 2-binned patch
    (Bigun and Granlund 1987): sensor noise and mat fibres are isotropic (about 0), wood grain
    and planks are oriented (toward 1)."""
    x = np.asarray(patch, float)
    m = float(x.mean())
    if not m > 0:
        return np.nan, np.nan, np.nan, np.nan
    b = _bin(x, bin_px)
    med = float(np.median(b))
    hot = (float(b.max()) - med) / med if med > 0 else np.nan
    b2 = _bin(x, 2)
    gx = 0.5 * (b2[1:-1, 2:] - b2[1:-1, :-2])  # central differences: no pixel shared by gx, gy
    gy = 0.5 * (b2[2:, 1:-1] - b2[:-2, 1:-1])
    jxx, jyy, jxy = float(np.sum(gx * gx)), float(np.sum(gy * gy)), float(np.sum(gx * gy))
    tr = jxx + jyy
    coh = float(np.sqrt((jxx - jyy) ** 2 + 4 * jxy * jxy) / tr) if tr > 0 else 0.0
    # white sensor noise of relative variance s2 adds s2 / n^2 after n x n binning; texture
    # smooth over 2 px does not change: s2 = (c1^2 - c2^2) 4 / 3, texture = c_n^2 - s2 / n^2
    c1, c2, cn = float(x.std()) / m, float(b2.std()) / m, float(b.std()) / m
    s2 = max(c1 * c1 - c2 * c2, 0.0) * 4.0 / 3.0
    tex = np.sqrt(max(cn * cn - s2 / bin_px**2, 1e-8))
    return c1, float(tex), hot, coh


def _bin(x: np.ndarray, n: int) -> np.ndarray:
    h, w = (x.shape[0] // n) * n, (x.shape[1] // n) * n
    return x[:h, :w].reshape(h // n, n, w // n, n).mean(axis=(1, 3))


def patch_features(dc: np.ndarray, illumination: np.ndarray, kappa: float, frame_stats: np.ndarray) -> np.ndarray:
    """(P, 5) features (``FEATURES``) from the window DC (P,), predicted illumination (P,), the
    albedo scale and per-frame stats (F, P, 4) (``frame_patch_stats``)."""
    with np.errstate(divide="ignore", invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(np.asarray(frame_stats, float), axis=0)  # (P, 3)
        alb = np.log(np.maximum(np.asarray(dc, float), 1e-12) / (kappa * np.asarray(illumination, float)))
        return np.column_stack([alb, np.log(np.maximum(med[:, 0], 1e-6)), np.log(np.maximum(med[:, 1], 1e-6)),
                                med[:, 2], med[:, 3]])


@dataclass(frozen=True)
class MaterialClassifier:
    """Gaussian class models over ``FEATURES``: ``means`` (C, 5), ``covs`` (C, 5, 5)."""

    labels: tuple[str, ...]
    means: np.ndarray
    covs: np.ndarray
    unknown_mahalanobis: float = 6.0

    def scores(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """((N, C) log-likelihoods, (N, C) squared Mahalanobis distances)."""
        x = np.asarray(features, float)
        diff = x[:, None, :] - self.means[None]
        inv = np.linalg.inv(self.covs)
        m2 = np.einsum("nci,cij,ncj->nc", diff, inv, diff)
        logdet = np.linalg.slogdet(self.covs)[1]
        return -0.5 * (m2 + logdet[None]), m2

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


def fit_classifier(features: np.ndarray, labels: np.ndarray, *, ridge: float = 1e-3,
                   unknown_mahalanobis: float = 6.0) -> MaterialClassifier:
    """Class means and (ridge-regularised) covariances from labelled features (N, 5)."""
    x = np.asarray(features, float)
    lab = np.asarray(labels, dtype=object)
    ok = np.all(np.isfinite(x), axis=1)
    names = tuple(m for m in MATERIALS if np.sum((lab == m) & ok) >= 3)
    if not names:
        raise ConfigError("fit_classifier needs >= 3 finite samples of at least one material")
    means, covs = [], []
    for m in names:
        xm = x[(lab == m) & ok]
        means.append(xm.mean(axis=0))
        covs.append(np.cov(xm.T) + ridge * np.eye(x.shape[1]))
    return MaterialClassifier(names, np.array(means), np.array(covs), unknown_mahalanobis)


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
    """Per material: calibration-free spreads fitted on windows dominated by that material."""

    shapes: dict = field(default_factory=dict)

    def add(self, material: str, shape: float) -> None:
        if shape is not None and np.isfinite(shape):
            self.shapes.setdefault(material, []).append(float(shape))

    def shape(self, material: str) -> float | None:
        v = self.shapes.get(material)
        return float(np.median(v)) if v else None


class MaterialTracker:
    """Collects per-frame patch statistics of the candidate POIs and assesses each window."""

    def __init__(self, room: Room, camera: CameraModel, layout: PoiLayout, config: MaterialConfig = MaterialConfig(),
                 *, window_frames: int = 50, classifier: MaterialClassifier | None = None):
        self.room, self.camera, self.layout, self.config = room, camera, layout, config
        self.classifier = classifier or default_classifier(config.unknown_mahalanobis)
        self.scale = AlbedoScale(config.kappa)
        self.models = MaterialModels()
        self._n = int(window_frames)
        self._stats = np.full((self._n, len(layout), 4), np.nan)
        self._temporal = np.full((self._n, len(layout)), np.nan)
        self._dc = np.zeros((self._n, len(layout)))
        self._prev: list[np.ndarray] | None = None
        self._count = 0
        self.last: MaterialAssessment | None = None

    def push(self, frame: np.ndarray, poi_means: np.ndarray) -> None:
        slot = self._count % self._n
        img = np.asarray(frame)
        cur = []
        for i, ((v0, v1), (u0, u1)) in enumerate(zip(self.layout.rows, self.layout.cols)):
            patch = img[v0:v1, u0:u1].astype(float)
            self._stats[slot, i] = frame_patch_stats(patch, self.config.bin_px)
            m = patch.mean()
            norm = patch / m if m > 0 else np.zeros_like(patch)
            cur.append(norm)
            if self._prev is not None:
                self._temporal[slot, i] = float(np.std(norm - self._prev[i]))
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
            illum = predicted_illumination(p_floor_pred, self.room.led_positions_m)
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
        infl = np.array([cfg.inflation_of(str(m)) for m in used])
        self.last = MaterialAssessment(label, map_label, used, disagree, gate, infl, feats, temporal)
        return self.last

    def update_models(self, result, sel: np.ndarray, gated: np.ndarray) -> None:
        """Record the window's calibration-free spread for its dominant material (>= 2/3 of the
        used POIs)."""
        if self.last is None or result.shape_fit is None:
            return
        used = self.last.used[np.asarray(sel, int)]
        names, counts = np.unique(used.astype(str), return_counts=True)
        j = int(np.argmax(counts))
        if counts[j] >= 2 * len(used) / 3:
            self.models.add(str(names[j]), result.shape_fit)


def _inside(room: Room, p_floor: np.ndarray) -> np.ndarray:
    b = np.asarray(room.floor_bounds_m, float)
    xy = np.asarray(p_floor, float)[:, :2]
    return np.all((xy >= b[0]) & (xy <= b[1]), axis=1)


def default_classifier(unknown_mahalanobis: float = 6.0) -> MaterialClassifier:
    """The classifier fitted on simulated patches (``DEFAULT_MEANS`` / ``DEFAULT_COVS``)."""
    return MaterialClassifier(tuple(DEFAULT_LABELS), np.array(DEFAULT_MEANS), np.array(DEFAULT_COVS),
                              unknown_mahalanobis)


# fitted by tools.experiments.materials_walk.simulated_patches(60, default_rng(11), frames_per_pose=6)
# and vlp.materials.fit_classifier (materials-walk room, kappa from the white-mat samples)
DEFAULT_LABELS = ('white_mat', 'gray_mat', 'black_mat', 'matte_wood', 'glossy_wood', 'marble', 'artificial_grass')
DEFAULT_MEANS = [
    [-0.2241, -1.8995, -2.9946, 0.1468, 0.0997],
    [-0.9588, -1.7428, -2.9188, 0.1651, 0.1],
    [-2.8498, -0.6621, -2.6784, 0.4664, 0.0976],
    [-1.027, -1.683, -2.7848, 0.1801, 0.1514],
    [-1.2744, -1.4387, -2.7932, 0.231, 0.1294],
    [-0.4468, -1.7339, -2.2612, 0.2118, 0.2446],
    [-2.5444, -0.3905, -1.4109, 0.8301, 0.0991],
]
DEFAULT_COVS = [
    [[0.002458, 0.001755, -0.001004, -8.6e-05, -0.00011], [0.001755, 0.028923, 0.020119, 0.003682, 0.000512], [-0.001004, 0.020119, 0.102157, 0.00805, 0.00206], [-8.6e-05, 0.003682, 0.00805, 0.002204, 0.000121], [-0.00011, 0.000512, 0.00206, 0.000121, 0.002174]],
    [[0.002204, -0.001465, -0.003693, -0.000539, -0.000108], [-0.001465, 0.022694, 0.024508, 0.003061, 0.002065], [-0.003693, 0.024508, 0.093994, 0.008105, 0.005978], [-0.000539, 0.003061, 0.008105, 0.002311, 0.000274], [-0.000108, 0.002065, 0.005978, 0.000274, 0.003309]],
    [[0.0032, 0.001632, 0.004101, 0.015334, 0.001399], [0.001632, 0.027744, 0.02012, 0.069644, 0.006462], [0.004101, 0.02012, 0.447921, 0.237213, 0.022896], [0.015334, 0.069644, 0.237213, 0.585408, 0.057027], [0.001399, 0.006462, 0.022896, 0.057027, 0.007525]],
    [[0.0024, 0.001799, -0.005826, 0.000115, -0.001285], [0.001799, 0.02298, 0.007489, 0.001634, -0.002402], [-0.005826, 0.007489, 0.157442, 0.010378, 0.004994], [0.000115, 0.001634, 0.010378, 0.002707, -0.00047], [-0.001285, -0.002402, 0.004994, -0.00047, 0.004361]],
    [[0.02505, 0.006829, 0.035147, 0.008992, 0.002171], [0.006829, 0.041253, 0.031209, 0.013648, -0.000232], [0.035147, 0.031209, 0.127713, 0.040857, 0.00811], [0.008992, 0.013648, 0.040857, 0.027534, 0.005796], [0.002171, -0.000232, 0.00811, 0.005796, 0.004811]],
    [[0.010068, -0.002853, -0.00046, -0.000511, 0.001203], [-0.002853, 0.01055, 0.005831, 0.002214, 0.000503], [-0.00046, 0.005831, 0.017642, 0.003351, -0.001602], [-0.000511, 0.002214, 0.003351, 0.002853, -0.000413], [0.001203, 0.000503, -0.001602, -0.000413, 0.016333]],
    [[0.017591, -0.004754, 0.002918, 0.000859, 0.000323], [-0.004754, 0.01061, -0.000222, 0.003575, 0.000281], [0.002918, -0.000222, 0.025232, 0.01586, 0.000727], [0.000859, 0.003575, 0.01586, 0.02685, 0.000244], [0.000323, 0.000281, 0.000727, 0.000244, 0.002297]],
]
