"""Real-against-simulated comparison of sensor models, and parameter fitting.

For each real frame: fit a clean surface (:func:`~synthrgbd.validate.surface.fit_clean_surface`,
optionally on the fusion of neighbouring posed frames), apply each sensor model to it, store the
result with the real frame's encoding resolution, compute the same statistics on both and the
distances between them. Every model sees the same random stream per frame (common random numbers),
so differences between models are not differences between draws.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..camera import Intrinsics
from ..errors import InputError
from .distances import MISSING_STATISTICS, STATISTICS, missing_distances, rank_models, statistic_distances
from .readers import RealDepth
from .stats import FrameStatistics, StatsConfig, compute_statistics, missing_statistics
from .surface import CleanSurface, fit_clean_surface, fuse_depth


@dataclass
class PreparedFrame:
    """A real frame with its clean surface and statistics."""

    real: RealDepth
    intrinsics: Intrinsics
    depth: np.ndarray
    surface: CleanSurface
    stats: FrameStatistics
    index: int
    fused_with: int = 0


@dataclass
class ModelResult:
    name: str
    params: dict
    stats: FrameStatistics
    distances: dict[str, float]
    depth: np.ndarray | None = field(default=None, repr=False)


@dataclass
class FrameResult:
    frame: PreparedFrame
    models: dict[str, ModelResult]


@dataclass
class ValidationResult:
    """Everything :func:`validate_models` measured.

    Attributes
    ----------
    frames : list of FrameResult
    summary : dict
        model -> statistic -> mean distance over frames.
    ranks : dict
        model -> statistic -> rank (1 = best), ``mean_rank``.
    """

    frames: list[FrameResult]
    summary: dict[str, dict[str, float]]
    ranks: dict[str, dict]
    seed: int
    config: StatsConfig
    fits: list[dict] = field(default_factory=list)


def crop_center(real: RealDepth, width: int, height: int) -> RealDepth:
    """The central ``width x height`` crop of a frame, with matching intrinsics.

    Parameters
    ----------
    real : RealDepth
    width, height : int
        Crop size in pixels (32 up to the frame size).

    Returns
    -------
    RealDepth
    """
    h, w = real.depth.shape
    if width > w or height > h or width < 32 or height < 32:
        raise InputError(f"--crop {width}x{height}: expected 32x32 up to the frame size {w}x{h} "
                         f"of {real.path}")
    x0, y0 = (w - width) // 2, (h - height) // 2
    return _crop(real, x0, y0, width, height, f"cropped to {width}x{height} at ({x0}, {y0})")


def _crop(real: RealDepth, x0: int, y0: int, width: int, height: int, note: str) -> RealDepth:
    """The ``width x height`` window of ``real`` at ``(x0, y0)``, intrinsics shifted to match and
    ``note`` added to where they came from."""
    return RealDepth(real.depth[y0 : y0 + height, x0 : x0 + width].copy(),
                     real.intrinsics.crop(x0, y0, width, height), real.format, real.path, real.quantum,
                     real.intrinsics_source + f", {note}", real.pose, real.detected, list(real.notes))


def crop_margins(real: RealDepth, left: int, top: int, right: int, bottom: int) -> RealDepth:
    """A frame without ``left``, ``top``, ``right`` and ``bottom`` pixels at its borders, with
    matching intrinsics: for depth registered to a colour camera, whose reprojection leaves invalid
    bands along the border that a sensor model of the depth camera does not make.

    Parameters
    ----------
    real : RealDepth
    left, top, right, bottom : int
        Pixels removed at each side (0 or more; at least 32 x 32 must stay).

    Returns
    -------
    RealDepth
    """
    h, w = real.depth.shape
    given = f"margins left={left!r}, top={top!r}, right={right!r}, bottom={bottom!r}"
    if any(not isinstance(m, int | np.integer) or m < 0 for m in (left, top, right, bottom)):
        raise InputError(f"{given}: expected whole numbers of pixels, 0 or more, for {real.path}")
    width, height = w - left - right, h - top - bottom
    if width < 32 or height < 32:
        raise InputError(f"{given} leave {width}x{height} of the {w}x{h} frame {real.path}; "
                         "expected at least 32x32")
    return _crop(real, left, top, width, height, f"margins {left},{top},{right},{bottom} removed")


def prepare_frames(
    frames: Sequence[RealDepth],
    *,
    cfg: StatsConfig | None = None,
    fuse: bool = False,
    fuse_window: int = 4,
) -> list[PreparedFrame]:
    """Fit clean surfaces and compute the real statistics.

    Parameters
    ----------
    frames : sequence of RealDepth
    cfg : StatsConfig, optional
    fuse : bool
        Fit the clean surface to the average of each posed frame with up to ``fuse_window`` posed
        frames of the same size on either side of it in ``frames`` (7-Scenes sequences).
    fuse_window : int

    Returns
    -------
    list of PreparedFrame
    """
    cfg = cfg or StatsConfig()
    out = []
    for i, fr in enumerate(frames):
        base = fr.depth
        n_fused = 0
        if fuse and fr.pose is not None:
            others = [(o.depth, o.intrinsics, o.pose) for j, o in enumerate(frames)
                      if j != i and abs(j - i) <= fuse_window and o.pose is not None
                      and o.depth.shape == fr.depth.shape]
            if others:
                base = fuse_depth(fr.depth, fr.intrinsics, fr.pose, others)
                n_fused = len(others)
        surface = fit_clean_surface(base, fr.intrinsics, tile=cfg.tile, edge_rel_jump=cfg.edge_rel_jump)
        if n_fused:
            surface.method += f"; fitted to the average of this frame and {n_fused} re-projected neighbours"
        stats = compute_statistics(fr.depth, fr.intrinsics, surface, cfg)
        out.append(PreparedFrame(fr, fr.intrinsics, fr.depth, surface, stats, i, n_fused))
    return out


def store_like(depth: np.ndarray, quantum: float) -> np.ndarray:
    """Round simulated depth to the real encoding's resolution (0 stays missing).

    Parameters
    ----------
    depth : (H, W) array
        Metres; NaN, inf and negative values become 0 (missing).
    quantum : float
        Metres per stored unit; 0 keeps the values.

    Returns
    -------
    (H, W) float32
    """
    d = np.nan_to_num(np.asarray(depth, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    d[d < 0] = 0.0
    if quantum > 0:
        d = np.round(d / quantum) * quantum
    return d.astype(np.float32)


def frame_rng(seed: int, frame_index: int) -> np.random.Generator:
    """The random stream of one frame (the same for every model)."""
    return np.random.default_rng([int(seed), int(frame_index)])


def simulate(model, frame: PreparedFrame, seed: int) -> np.ndarray:
    """Apply a sensor model to a frame's clean surface and store it like the real frame.

    Parameters
    ----------
    model : SensorModel
        Anything with ``.apply(depth, *, rng, camera, normals=None)``.
    frame : PreparedFrame
    seed : int

    Returns
    -------
    (H, W) float32 depth in metres, 0 = missing.
    """
    clean = frame.surface.depth.copy()
    out = model.apply(clean, rng=frame_rng(seed, frame.index), camera=frame.intrinsics,
                      normals=frame.surface.normals.copy())
    out = np.asarray(out)
    if out.shape != clean.shape:
        raise InputError(f"sensor model {getattr(model, 'name', model)!r} returned shape {out.shape}, "
                         f"expected {clean.shape}")
    return store_like(out, frame.real.quantum)


def evaluate_model(model, frames: Sequence[PreparedFrame], seed: int, cfg: StatsConfig | None = None,
                   keep_depth: bool = False) -> list[ModelResult]:
    """Simulate every frame with one model and measure its distances to the real frames.

    Parameters
    ----------
    model : SensorModel
    frames : sequence of PreparedFrame
    seed : int
    cfg : StatsConfig, optional
    keep_depth : bool
        Keep the simulated depth in each result.

    Returns
    -------
    list of ModelResult
        One per frame, in order.
    """
    cfg = cfg or StatsConfig()
    results = []
    for fr in frames:
        sim = simulate(model, fr, seed)
        st = compute_statistics(sim, fr.intrinsics, fr.surface, cfg)
        results.append(ModelResult(model.name, model.params(), st, statistic_distances(fr.stats, st),
                                   sim if keep_depth else None))
    return results


def _mean_distances(per_frame: list[dict[str, float]]) -> dict[str, float]:
    out = {}
    for s in STATISTICS:
        vals = np.array([d.get(s, np.nan) for d in per_frame], dtype=np.float64)
        out[s] = float(np.mean(vals[np.isfinite(vals)])) if np.isfinite(vals).any() else float("nan")
    return out


def validate_models(
    frames: Sequence[PreparedFrame],
    models: Sequence,
    *,
    seed: int = 0,
    cfg: StatsConfig | None = None,
    keep_depth: bool = False,
) -> ValidationResult:
    """Compare each sensor model with each prepared real frame.

    Parameters
    ----------
    frames : sequence of PreparedFrame
        From :func:`prepare_frames`.
    models : sequence of SensorModel
        Distinct ``.name`` each.
    seed : int
        Seeds each frame's random stream.
    cfg : StatsConfig, optional
    keep_depth : bool
        Keep the simulated depth maps (for plots).

    Returns
    -------
    ValidationResult
    """
    cfg = cfg or StatsConfig()
    names = [m.name for m in models]
    if len(set(names)) != len(names):
        raise InputError(f"--model: each model may appear once, got {names}")
    per_model = {m.name: evaluate_model(m, frames, seed, cfg, keep_depth) for m in models}
    frame_results = [FrameResult(fr, {n: per_model[n][i] for n in names}) for i, fr in enumerate(frames)]
    summary = {n: _mean_distances([r.distances for r in per_model[n]]) for n in names}
    return ValidationResult(frame_results, summary, rank_models(summary), seed, cfg)


# ----------------------------------------------------------------------------------------------- fitting


#: Not searched unless asked for by name: the valid range, the disparity lattice's integer layout and
#: random seeds (a seed is not a physical parameter; fitting it would fit the noise draw).
FIXED_BY_DEFAULT = ("z_min", "z_max", "subpixel", "raw_offset")
#: Multiplicative steps of the coordinate search, coarse to fine.
STEP_FACTORS = tuple(2.0 ** (1.0 / 2**k) for k in range(6))


def searchable_params(params: dict, include_fixed: bool = False) -> dict[str, float]:
    """The numeric, non-zero, finite parameters of a model (booleans, lists, strings, seeds and
    :data:`FIXED_BY_DEFAULT` are not searched unless ``include_fixed``)."""
    out = {}
    for k, v in params.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        if not include_fixed and (k in FIXED_BY_DEFAULT or "seed" in k):
            continue
        if math.isfinite(v) and v != 0:
            out[k] = v
    return out


def fit_objective(distances: dict[str, float], baseline: dict[str, float],
                  statistics: Sequence[str] = STATISTICS) -> float:
    """Mean over ``statistics`` of ``distance / baseline distance`` (the baseline is the clean model:
    1.0 = no better than no sensor model, 0 = matches the real frames). Statistics whose baseline is
    0 or NaN are left out; a NaN distance counts as 10x the baseline."""
    terms = []
    for s in statistics:
        b = baseline.get(s, np.nan)
        if not np.isfinite(b) or b <= 1e-12:
            continue
        d = distances.get(s, np.nan)
        terms.append(10.0 if not np.isfinite(d) else d / b)
    return float(np.mean(terms)) if terms else float("nan")


def fit_model(
    name: str,
    frames: Sequence[PreparedFrame],
    *,
    make_model: Callable[..., object],
    baseline: dict[str, float],
    seed: int = 0,
    cfg: StatsConfig | None = None,
    params: Sequence[str] | None = None,
    max_evals: int = 60,
    start: dict | None = None,
    log: Callable[[str], None] | None = None,
    statistics: Sequence[str] | None = None,
) -> dict:
    """Coordinate search of a model's numeric parameters minimising :func:`fit_objective`.

    Each parameter in turn is multiplied and divided by a step factor (:data:`STEP_FACTORS`: 2, then
    1.41, 1.19, 1.09, 1.044, 1.022; the last ones resolve the level spacing's few percent):
    a move is kept when it lowers the objective. Multiplicative steps keep signs and suit parameters
    whose scale is unknown; integers are rounded (and moved by at least 1). A parameter set the
    model rejects (``ValueError``) is skipped. The random stream is fixed, so the objective is
    deterministic and a move is never accepted for a luckier draw.

    Parameters
    ----------
    name : str
        The preset to start from.
    frames : sequence of PreparedFrame
    make_model : callable
        ``make_model(name, **params) -> SensorModel`` (``synthrgbd.sensor.get_model``).
    baseline : dict
        The clean model's mean distances on ``frames``.
    seed : int
    cfg : StatsConfig, optional
    params : sequence of str, optional
        The parameters to search (default: :func:`searchable_params` of the preset).
    max_evals : int
        Budget of model evaluations.
    start : dict, optional
        Parameter overrides to start from.
    log : callable, optional
        Receives one line per accepted move.
    statistics : sequence of str, optional
        The statistics of the objective (default: all of :data:`STATISTICS`). When they are all
        missing-data statistics only those are computed (about 10x faster: no plane fits).

    Returns
    -------
    dict
        ``model``, ``start_params``, ``params`` (the fitted full parameter set), ``changed``,
        ``objective_start``, ``objective``, ``distances``, ``evaluations``, ``history``.
    """
    cfg = cfg or StatsConfig()
    stats_used = tuple(statistics) if statistics else STATISTICS
    bad_stats = [x for x in stats_used if x not in STATISTICS]
    if bad_stats:
        raise InputError(f"--fit-stats: {bad_stats} are not statistics: expected some of "
                         f"{', '.join(STATISTICS)}")
    missing_only = set(stats_used) <= set(MISSING_STATISTICS)
    model0 = make_model(name, **(start or {}))
    full = dict(model0.params())
    cand = searchable_params(full, include_fixed=bool(params))
    if params:
        unknown = [p for p in params if p not in full]
        if unknown:
            raise InputError(f"--fit-params: {unknown} are not parameters of {name!r}: expected some of "
                             f"{sorted(full)}")
        bad = [p for p in params if p not in cand]
        if bad:
            raise InputError(f"--fit-params: {bad} of {name!r} are not non-zero numbers: expected some of "
                             f"{sorted(cand)}")
        cand = {p: cand[p] for p in params}
    evals = 0
    history = []

    def evaluate(p: dict) -> tuple[float, dict]:
        nonlocal evals
        evals += 1
        try:
            m = make_model(name, **p)
            if missing_only:
                per = [missing_distances(fr.stats.missing,
                                         missing_statistics(simulate(m, fr, seed), fr.surface))
                       for fr in frames]
            else:
                per = [r.distances for r in evaluate_model(m, frames, seed, cfg)]
        except ValueError:  # InputError included: an invalid parameter set
            return float("inf"), {}
        d = _mean_distances(per)
        return fit_objective(d, baseline, stats_used), d

    best = dict(full)
    f_best, d_best = evaluate(best)
    f_start = f_best
    history.append({"params": {k: best[k] for k in cand}, "objective": f_best})
    for factor in STEP_FACTORS:
        improved = True
        while improved and evals < max_evals:
            improved = False
            for key in cand:
                for mult in (factor, 1.0 / factor):
                    if evals >= max_evals:
                        break
                    trial = dict(best)
                    v = best[key] * mult
                    if isinstance(full[key], int):
                        v = int(round(v))
                        if v == best[key]:
                            v = best[key] + (1 if mult > 1 else -1)
                        if v == 0:
                            continue
                    trial[key] = v
                    f, d = evaluate(trial)
                    if f < f_best - 1e-9:
                        best, f_best, d_best, improved = trial, f, d, True
                        history.append({"params": {k: best[k] for k in cand}, "objective": f_best})
                        if log:
                            log(f"fit {name}: {key} = {v:.6g}  objective {f_best:.4f}")
                        break
        if evals >= max_evals:
            break
    changed = {k: best[k] for k in cand if best[k] != full[k]}
    return {"model": name, "start_params": full, "params": best, "changed": changed,
            "searched": sorted(cand), "statistics": list(stats_used), "objective_start": f_start,
            "objective": f_best,
            "distances": d_best, "evaluations": evals, "history": history}
