"""Every refinement and verification setting, in one place: frozen dataclasses that ``conf/refine/`` fills.

``conf/refine/base.yaml`` lists them all with these defaults (a test keeps the two equal); ``none``, ``rgb``
and ``rgbd`` pick the mode, so ``refine=rgb refine.rgb.n_rounds=4`` works on every command that refines
(detect, train's test stage, the demo, the ablation). ``RefineConfig.from_dict`` builds one from that group.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from ssd6d.io import CACHE_DIR
from ssd6d.refine.templates import TemplateConfig

REFINE_MODES = ("none", "rgb", "rgbd")
VERIFY_MODES = ("rgb", "rgbd")


@dataclass(frozen=True)
class RgbRefineConfig:
    """Contour-to-edge alignment (``contour.refine_rgb``).

    n_rounds: edge searches, each followed by ``n_iters`` Levenberg-Marquardt iterations; every round takes
    the contour template nearest to the current pose. search_radius: (first, last round) pixels searched on
    each side of a contour point, geometric in between (coarse to fine). min_magnitude: smallest scene
    gradient magnitude that counts as an edge (0.02 is a ~6 % contrast step). min_abs_cos: smallest |cos|
    between the scene gradient and the contour normal. robust_scale: (first, last round) Geman-McClure sigma,
    pixels: wide while the pose is far off, narrow at the end. min_correspondences: a hypothesis with fewer
    matched points in any round stops and keeps its input pose. prior_sigma: Gaussian prior on the deviation
    from the input pose (omega (rad) x, y, z in camera axes; the image position's shift x, y as metres at the
    input depth; the depth change, m; ``robust_lm.pose_deviation``) or None: depth is what a contour
    constrains least, and without a prior a hypothesis in clutter can drift to a far, small pose
    whose outline finds edges anywhere. The defaults leave the rotation free (1 rad: the pool's hypotheses are up
    to a bin and a view cell off; 0.3 rad held them back, 0.1 rad far more, 3 rad lost a little), hold the image
    position (5 cm at the depth, ~30 px at LM-O's 1 m) and leave the depth all but free (0.3 m): a box's depth is
    off by ~7 %, and the contours find it once moving along the viewing ray costs nothing else (held-out synthetic
    scenes, chosen approx. AR_MSSD: LM-O's three sets 0.398 -> 0.436, 0.491 with the free rotation; the demo's
    selection set 0.679 -> 0.705, 0.736; with the depth searches off; docs/lmo_cpu.md, 2026-12-24). Starts within
    ~15 deg and ~3 cm of the truth (tracking, the tests' perturbed poses) suit the tighter
    (0.3, 0.3, 0.3, 0.02, 0.02, 0.03).
    """

    n_rounds: int = 8
    n_iters: int = 4
    search_radius: tuple[int, int] = (20, 8)
    min_magnitude: float = 0.02
    min_abs_cos: float = 0.95
    robust_scale: tuple[float, float] = (12.0, 3.0)
    min_correspondences: int = 20
    prior_sigma: tuple[float, ...] | None = (1.0, 1.0, 1.0, 0.05, 0.05, 0.3)


@dataclass(frozen=True)
class RgbdRefineConfig:
    """Projective point-to-plane ICP (``icp.refine_rgbd``).

    n_rounds: surface template selections, each followed by ``n_iters`` ICP iterations. depth_gap: (first,
    last) largest |model z - scene z| of a kept correspondence, metres, geometric in between: the first must
    cover the initial error, the last rejects occluders and clutter. min_correspondences: as for RGB.
    """

    n_rounds: int = 4
    n_iters: int = 10
    depth_gap: tuple[float, float] = (0.05, 0.01)
    min_correspondences: int = 30


@dataclass(frozen=True)
class VerifyConfig:
    """Verification scores (``verify``). full_magnitude: edge magnitude that counts fully in the RGB score
    (0.05 is a ~15 % contrast step). max_depth_gap: metres; a surface point farther than this from the scene
    depth does not agree in the RGB-D score. interior_weight: in the RGB score, each of the template's interior
    edge points (``TemplateConfig.interior_points``) counts this much against a contour point's 1 (0: the
    outline alone). cos_power: the RGB score's ``|cos|`` is raised to this power, so an edge only roughly
    along the outline counts less (textured clutter's randomly oriented edges score a mean ``|cos|^p`` of
    2/pi = 0.64 at p = 1, 0.5 at 2, 0.375 at 4, 0.196 at 16; measured on LM-O in docs/lmo_cpu.md, not shipped)."""

    full_magnitude: float = 0.05
    max_depth_gap: float = 0.02
    interior_weight: float = 0.0
    cos_power: float = 1.0

    def __post_init__(self):
        if self.interior_weight < 0:
            raise ValueError(f"interior_weight must be >= 0, got {self.interior_weight}")
        if self.cos_power <= 0:
            raise ValueError(f"cos_power must be > 0, got {self.cos_power}")


@dataclass(frozen=True)
class PolishConfig:
    """A last polish of each detection's chosen pose (RGB mode), on the scene's edges at the sharper Gaussian
    sigma ``edge_sigma`` (pixels), verified with magnitude counted fully from ``full_magnitude``. First its depth:
    its translation is scaled along its ray by every factor in 1 +- depth_search, depth_step apart, to the one
    that verifies best (0: off, the default since the refinement finds depth itself). Then ``n_rounds`` rounds
    of the RGB refinement (``refine.rgb``'s other settings) with the narrower search_radius and robust_scale
    (first, last round); the refined pose is kept where it verifies at least as well (0 rounds: none). The
    pool's search runs on edges smooth enough to rank 36 poses against each other; once one is chosen, sharper
    edges place its outline, and so its depth, more closely.
    Chosen on held-out synthetic LM-O scenes (the shipped checkpoint's stored pools, approx. AR_MSSD of the
    chosen pose; cluttered / occluded sets): 0.312 / 0.344 without; depth +-8 % in 0.5 % steps at sigma 0.5,
    full_magnitude 0.2: 0.348 / 0.378 (sigma 1.0: 0.326 / 0.374 at +-5 %, sigma 2.0: 0.311 / 0.367); then 4
    rounds within (6, 3) px, robust scale (3, 1.5): 0.362 / 0.404 (3 rounds within (4, 2): 0.358 / 0.396), the
    defaults. On the 20 real frames (measured after the choice) chosen 0.136 -> 0.165, BOP AR_MSSD 0.130 -> 0.165;
    on the demo's held-out scenes BOP AR 59.5 -> 62.3. Since the refinement's prior lets a pose move along its
    ray at the cost of depth only (``RgbRefineConfig.prior_sigma``), the depth search adds nothing on those
    sets and is off."""

    depth_search: float = 0.0
    depth_step: float = 0.005
    edge_sigma: float = 0.5
    full_magnitude: float = 0.2
    n_rounds: int = 4
    search_radius: tuple[int, int] = (6, 3)
    robust_scale: tuple[float, float] = (3.0, 1.5)

    def __post_init__(self):
        if not 0.0 <= self.depth_search < 1.0 or self.depth_step <= 0.0 or self.n_rounds < 0:
            raise ValueError(f"refine.polish needs 0 <= depth_search < 1, depth_step > 0 and n_rounds >= 0, got {self}")
        if self.edge_sigma <= 0.0 or self.full_magnitude <= 0.0:
            raise ValueError(f"refine.polish needs edge_sigma > 0 and full_magnitude > 0, got {self}")

    @property
    def active(self) -> bool:
        return bool(self.depth_search) or self.n_rounds > 0


@dataclass(frozen=True)
class OcclusionConfig:
    """A second pass for the objects other detections hide (RGB mode; ``ssd6d.refine.occlusion``). With
    ``active``, once every detection has a chosen pose, a detection whose chosen contour lies for at least
    ``min_hidden`` of its points inside the silhouettes of its occluders (detections scored at least
    ``min_score``, after rescoring, and nearer by more than ``depth_margin`` of its depth; not one that covers
    more than ``max_cover`` of its own silhouette, most likely a second detection of the same thing) has its
    pool refined and verified again with those points left out. Silhouettes are the templates' visible surface
    and contour points, closed by ``closing`` times the surface points' spacing."""

    active: bool = False
    min_score: float = 0.3
    min_hidden: float = 0.1
    max_cover: float = 0.5
    depth_margin: float = 0.02
    closing: float = 1.0

    def __post_init__(self):
        if not 0.0 <= self.min_hidden <= 1.0 or not 0.0 <= self.max_cover <= 1.0 or self.closing <= 0.0:
            raise ValueError(f"refine.occlusion: min_hidden and max_cover must be in [0, 1] and closing > 0, got "
                             f"{self.min_hidden}, {self.max_cover}, {self.closing}")


@dataclass(frozen=True)
class RefineConfig:
    """mode: none | rgb | rgbd. verify: rgb | rgbd | None (rgbd when there is depth). keep_input: also score
    the input poses and keep, per hypothesis, the refined pose only where it scores at least as well (a
    refinement pulled onto clutter is undone). rescore: score each detection by its network score times the
    verification score of its chosen pose, in its 2D box and its pose estimate alike (a box whose pose
    explains the image ranks first; BOP keeps the best-scored estimates of each object). depth_search,
    depth_step: after RGB refinement, each hypothesis's translation is scaled along its viewing ray (its image
    position kept) by every factor in 1 +- depth_search, depth_step apart, and keeps the one that verifies
    best (0: off, the default; +-15 % in 1 % steps was chosen on held-out synthetic LM-O scenes when the
    refinement's prior held the depth back, and adds nothing since: on real photos the verification's depth
    peak lies ~4 % off even at the true pose, docs/lmo_cpu.md). preselect: refine only the k best-verified
    hypotheses of each pool (0: all of them), each verified as it is at the best of a coarse depth search
    (1 +- depth_search in preselect_depth_step steps): scoring is cheap and refining is not, so a wide pool
    (every in-plane bin, more views) is searched for the price of a narrow one (on 40 held-out synthetic LM-O
    scenes, the shipped checkpoint's 25 x 7 pool with preselect 36 against its 12 x 3: chosen approx. AR_MSSD
    0.385 against 0.380; preselect 12: 0.344, a third of the refinement). edge_sigma:
    Gaussian sigma (pixels) of the scene edges. max_depth_jump: metres; a 3x3 depth neighbourhood spanning
    more straddles an occlusion boundary and gives no normal. cache_dir: where templates are cached (None:
    rebuilt every time). polish: ``PolishConfig``, a last polish of the chosen poses. occlusion:
    ``OcclusionConfig``, a second pass for the detections that others hide."""

    mode: str = "rgb"
    verify: str | None = None
    keep_input: bool = True
    rescore: bool = False
    depth_search: float = 0.0
    depth_step: float = 0.01
    preselect: int = 0
    preselect_depth_step: float = 0.05
    edge_sigma: float = 1.0
    max_depth_jump: float = 0.01
    cache_dir: str | None = CACHE_DIR
    templates: TemplateConfig = field(default_factory=TemplateConfig)
    rgb: RgbRefineConfig = field(default_factory=RgbRefineConfig)
    rgbd: RgbdRefineConfig = field(default_factory=RgbdRefineConfig)
    scores: VerifyConfig = field(default_factory=VerifyConfig)
    polish: PolishConfig = field(default_factory=PolishConfig)
    occlusion: OcclusionConfig = field(default_factory=OcclusionConfig)

    def __post_init__(self):
        if self.mode not in REFINE_MODES:
            raise ValueError(f"refine mode must be one of {REFINE_MODES}, got {self.mode!r}")
        if self.verify is not None and self.verify not in VERIFY_MODES:
            raise ValueError(f"refine.verify must be one of {VERIFY_MODES} or null, got {self.verify!r}")
        if self.preselect < 0 or self.preselect_depth_step <= 0.0:
            raise ValueError(f"refine.preselect must be >= 0 and preselect_depth_step > 0, got {self.preselect}, "
                             f"{self.preselect_depth_step}")
        if not 0.0 <= self.depth_search < 1.0 or self.depth_step <= 0.0:
            raise ValueError(f"refine.depth_search must be in [0, 1) and depth_step > 0, got {self.depth_search}, "
                             f"{self.depth_step}")

    @classmethod
    def of(cls, value: RefineConfig | Mapping | str | None) -> RefineConfig:
        """Itself, a ``conf/refine`` mapping, or a mode name ("none", "rgb", "rgbd"; None = "none")."""
        if isinstance(value, RefineConfig):
            return value
        if value is None or isinstance(value, str):
            return cls(mode=value or "none")
        return cls.from_dict(dict(value))

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> RefineConfig:
        """The config of a ``conf/refine`` group (a plain dict); lists become tuples, an unknown key is a
        TypeError naming it."""
        return _build(cls, values)


_NESTED = {"templates": TemplateConfig, "rgb": RgbRefineConfig, "rgbd": RgbdRefineConfig, "scores": VerifyConfig,
           "polish": PolishConfig, "occlusion": OcclusionConfig}


def _build(cls, values: dict[str, Any]):
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise TypeError(f"unknown refine settings {unknown} for {cls.__name__} (expected some of {sorted(known)})")
    kwargs = {}
    for key, value in values.items():
        if cls is RefineConfig and key in _NESTED:
            value = _build(_NESTED[key], value or {})
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[key] = value
    return cls(**kwargs)
