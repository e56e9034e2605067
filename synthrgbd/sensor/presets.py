"""Named sensor models: presets (chains of components) and every component on its own.

``get_model(name, **overrides)`` builds one from a flat parameter dict; ``model.params()`` returns the
full dict, so ``get_model(model.name, **model.params())`` rebuilds the same model. The defaults and
how they were chosen are in docs/sensor.md.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..camera import Camera, Intrinsics
from ..errors import InputError
from . import components as C
from . import kinect
from . import missing as M

#: gupta2014 defaults, tuned against real Kinect frames (docs/sensor.md, "Tuning gupta2014").
GUPTA_SIGMA_PX = 0.12
GUPTA_FACTOR = 0.2

_GEOMETRY = {
    "z_min": kinect.Z_MIN,
    "z_max": kinect.Z_MAX,
    "focal_baseline": kinect.FOCAL_BASELINE,
    "subpixel": kinect.SUBPIXEL_STEPS,
    "raw_offset": kinect.NYU_DEPTH_PARAM2,
}


def _lattice(p: dict) -> C.DisparityLattice:
    return C.DisparityLattice(p["focal_baseline"], p["subpixel"], p["raw_offset"])


def _clip(p: dict) -> C.RangeClip:
    return C.RangeClip(p["z_min"], p["z_max"])


def _gupta(p: dict) -> list[C.Component]:
    noise = C.LowResDisparityNoise(p["noise_sigma_px"], p["noise_factor"], p["focal_baseline"])
    return [_clip(p), C.Quantize(_lattice(p), (noise,)), _clip(p)]


def _handa(p: dict) -> list[C.Component]:
    fb = p["focal_baseline"]
    return [_clip(p), C.LateralNoise(p["lateral_sigma_px"]), C.Quantize(_lattice(p)),
            C.DotWindowFilter(p["inlier_px"], p["valid_ratio"], p["dot_spacing"], p["dot_seed"], fb),
            C.Quantize(_lattice(p), (C.DisparityNoise(p["disparity_sigma_px"], fb),)), _clip(p)]


def _nguyen(p: dict) -> list[C.Component]:
    return [_clip(p), C.LateralNoise(p["lateral_sigma_px"], p["lateral_angle_coeff"]),
            C.AxialNoise(p["axial_a"], p["axial_b"], p["axial_z0"], p["axial_c"],
                         p["axial_angle_threshold_deg"]),
            C.Quantize(_lattice(p)), _clip(p)]


#: kinect_v1's ``draws``: "fast" (issue 28) draws the hole field's white noise from the 16-bit quantile
#: table, the speckle as a binomial count of distinct pixels and the lateral shifts' 16-bit uniforms
#: four from each 64-bit draw; "legacy" keeps the draws before it (numpy's ziggurat normals, one
#: uniform a pixel, one 16-bit draw a shift), so the bytes of sets made before.
_DRAWS = ("fast", "legacy")


def _missing_parts(p: dict, fast: bool) -> list[C.Component]:
    """kinect_v1's missing data (synthrgbd.sensor.missing): edge band, range and incidence losses in
    one coherent draw, then isolated speckle; ``fast``: ``draws="fast"``."""
    parts = (M.EdgeBand(p["edge_peak"], p["edge_width_px"], p["edge_width_per_px"], p["edge_power"],
                        p["edge_min_jump_px"], focal_baseline=p["focal_baseline"]),
             M.RangeDropout(p["z_min"], p["near_m"], p["near_probability"], p["far_m"], p["far_probability"],
                            p["z_max"]),
             M.IncidenceDropout(p["angle_start_deg"], p["angle_p90"], p["angle_power"]))
    return [M.MissingData(parts, p["blob_px"], p["edge_along_px"], p["edge_across_px"],
                          draw="table" if fast else "ziggurat"),
            M.SpeckleDropout(p["speckle_probability"], draw="sparse" if fast else "dense")]


def _kinect_v1(p: dict) -> list[C.Component]:
    fb = p["focal_baseline"]
    if p["draws"] not in _DRAWS:
        raise InputError(f"draws: expected one of {', '.join(map(repr, _DRAWS))}, got {p['draws']!r}")
    fast = p["draws"] == "fast"
    return [_clip(p), C.ProjectorShadow(tuple(p["baseline"]), p["shadow_tolerance"]),
            *_missing_parts(p, fast),
            # the packed draw is the compiled method's (OpenCV's shifts are float normals)
            C.LateralNoise(p["lateral_sigma_px"], method=p["lateral_method"],
                           draw="uint64" if fast and p["lateral_method"] == "compiled" else "uint16"),
            C.Quantize(_lattice(p), (C.LowResDisparityNoise(p["noise_sigma_px"], p["noise_factor"], fb),
                                     C.DisparityNoise(p["disparity_sigma_px"], fb))), _clip(p)]


#: kinect_v1's missing-data constants. The edge band, range and incidence curves: refitted in issue 28
#: (bench/kinect_v1_refit.py --train kinect) with ``validate-noise --fit`` on the four Microsoft
#: Kinect v1 recordings of ../shared/data (NYU raw, TUM, 7-Scenes, NYU labeled), each weighing the
#: same, TUM's depth (registered to its colour camera) without the bands the registration leaves at
#: its borders; each recording left out in turn moved the band's peak from 0.5 to 0.25 the same way.
#: Issue 17's fit (peak 0.5, width 8 + 0.3 px a px of jump, far loss 0.0125, incidence from 17.5 deg)
#: counted TUM's and SUN's border bands as holes. docs/sensor.md, "Missing data".
KINECT_V1_MISSING = {
    "edge_peak": 0.25, "edge_width_px": 4.0, "edge_width_per_px": 0.4243, "edge_power": 0.75,
    "edge_min_jump_px": 1.0, "near_m": 1.1, "near_probability": 1.0, "far_m": 5.657,
    "far_probability": 0.0001953,
    "angle_start_deg": 6.187, "angle_p90": 0.0707, "angle_power": 2.0,
    # the hole shapes (issue 28): coarser blobs and fewer speckles (were 3 px and 0.0005), chosen
    # by bench/kinect_v1_holdout.py leaving one recording out at a time; the folds also take an
    # edge-stretched field, but which one moves with how that field is drawn, and held out it
    # lowers the mean hole_anisotropy by 0.02-0.03 only, so it stays off (docs/sensor.md, "Hole
    # shape"; docs/validate.md, "Held out by sequence")
    "speckle_probability": 0.0001, "blob_px": 10.0, "edge_along_px": 0.0, "edge_across_px": 2.0,
}


@dataclass(frozen=True)
class _Spec:
    defaults: dict
    build: Callable[[dict], list[C.Component]]
    description: str


_PRESETS: dict[str, _Spec] = {
    "clean": _Spec({}, lambda p: [], "identity: the rendered depth (NaN / negative -> missing)"),
    "gupta2014": _Spec(
        {**_GEOMETRY, "noise_sigma_px": GUPTA_SIGMA_PX, "noise_factor": GUPTA_FACTOR}, _gupta,
        "Gupta et al. ECCV 2014: low-resolution white disparity noise, bilinear upsampling, 1/8-px "
        "disparity quantization"),
    "handa2014": _Spec(
        {**_GEOMETRY, "lateral_sigma_px": 0.5, "inlier_px": 0.1, "valid_ratio": 1.2, "dot_spacing": 3,
         "dot_seed": 2014, "disparity_sigma_px": 1.0 / 48.0}, _handa,
        "Handa et al. ICRA 2014 (ICL-NUIM, simkinect): lateral shifts, 1/8-px quantization, 9x9 dot-window "
        "dropout and fill, disparity noise"),
    "nguyen2012": _Spec(
        {**_GEOMETRY, "lateral_sigma_px": 0.8, "lateral_angle_coeff": 0.035, "axial_a": 0.0012,
         "axial_b": 0.0019, "axial_z0": 0.4, "axial_c": 0.0001, "axial_angle_threshold_deg": 60.0}, _nguyen,
        "Nguyen et al. 3DIMPVT 2012: angle-dependent lateral noise, axial noise 1.2 mm + 1.9 mm (z-0.4)^2, "
        "1/8-px quantization"),
    "kinect_v1": _Spec(
        {**_GEOMETRY, "baseline": [kinect.BASELINE_M, 0.0, 0.0], "shadow_tolerance": 0.02,
         **KINECT_V1_MISSING, "lateral_sigma_px": 0.25, "lateral_method": "compiled", "draws": "fast",
         "noise_sigma_px": GUPTA_SIGMA_PX,
         "noise_factor": GUPTA_FACTOR, "disparity_sigma_px": 0.0},
        _kinect_v1,
        "everything together: projector shadow, fitted missing data (edge band, near/far range, "
        "incidence, speckle), lateral shifts, gupta2014 low-resolution noise plus per-pixel disparity "
        "noise, 1/8-px quantization"),
}


def _component_spec(cls, defaults: dict, build) -> _Spec:
    return _Spec(defaults, build, (cls.__doc__ or "").strip().split("\n")[0])


_COMPONENTS: dict[str, _Spec] = {
    "range_clip": _component_spec(C.RangeClip, {"z_min": kinect.Z_MIN, "z_max": kinect.Z_MAX},
                                  lambda p: [_clip(p)]),
    "quantize": _component_spec(
        C.Quantize, {k: _GEOMETRY[k] for k in ("focal_baseline", "subpixel", "raw_offset")},
        lambda p: [C.Quantize(_lattice(p))]),
    "lowres_disparity_noise": _component_spec(
        C.LowResDisparityNoise, {"sigma_px": GUPTA_SIGMA_PX, "factor": GUPTA_FACTOR,
                                 "focal_baseline": kinect.FOCAL_BASELINE},
        lambda p: [C.LowResDisparityNoise(p["sigma_px"], p["factor"], p["focal_baseline"])]),
    "disparity_noise": _component_spec(
        C.DisparityNoise, {"sigma_px": 1.0 / 48.0, "focal_baseline": kinect.FOCAL_BASELINE},
        lambda p: [C.DisparityNoise(p["sigma_px"], p["focal_baseline"])]),
    "correlated_noise": _component_spec(
        C.CorrelatedNoise, {"sigma_px": 0.05, "length_px": 40.0, "focal_baseline": kinect.FOCAL_BASELINE},
        lambda p: [C.CorrelatedNoise(p["sigma_px"], p["length_px"], p["focal_baseline"])]),
    "axial_noise": _component_spec(
        C.AxialNoise, {"a": 0.0012, "b": 0.0019, "z0": 0.4, "c": 0.0001, "angle_threshold_deg": 60.0},
        lambda p: [C.AxialNoise(p["a"], p["b"], p["z0"], p["c"], p["angle_threshold_deg"])]),
    "lateral_noise": _component_spec(
        C.LateralNoise, {"sigma_px": 0.5, "angle_coeff": 0.0, "method": "opencv"},
        lambda p: [C.LateralNoise(p["sigma_px"], p["angle_coeff"], p["method"])]),
    "projector_shadow": _component_spec(
        C.ProjectorShadow, {"baseline": [kinect.BASELINE_M, 0.0, 0.0], "tolerance": 0.02},
        lambda p: [C.ProjectorShadow(tuple(p["baseline"]), p["tolerance"])]),
    "grazing_dropout": _component_spec(
        C.GrazingDropout, {"start_deg": 75.0, "end_deg": 85.0},
        lambda p: [C.GrazingDropout(p["start_deg"], p["end_deg"])]),
    "edge_dropout": _component_spec(
        C.EdgeDropout, {"threshold": 0.05, "width_px": 1, "probability": 0.5},
        lambda p: [C.EdgeDropout(p["threshold"], p["width_px"], p["probability"])]),
    "edge_band": _component_spec(
        M.EdgeBand, {"peak": 0.45, "width_px": 3.0, "width_per_px": 0.5, "power": 1.0, "min_jump_px": 1.0,
                     "max_px": 60.0, "focal_baseline": kinect.FOCAL_BASELINE, "blob_px": 1.5},
        lambda p: [M.EdgeBand(p["peak"], p["width_px"], p["width_per_px"], p["power"], p["min_jump_px"],
                              p["max_px"], p["focal_baseline"], p["blob_px"])]),
    "range_dropout": _component_spec(
        M.RangeDropout, {"z_min": kinect.Z_MIN, "near_m": 1.0, "near_probability": 0.3, "far_m": 4.0,
                         "far_probability": 0.0, "far_end_m": kinect.Z_MAX, "blob_px": 1.5},
        lambda p: [M.RangeDropout(p["z_min"], p["near_m"], p["near_probability"], p["far_m"],
                                  p["far_probability"], p["far_end_m"], p["blob_px"])]),
    "incidence_dropout": _component_spec(
        M.IncidenceDropout, {"start_deg": 60.0, "p90": 0.3, "power": 2.0, "blob_px": 1.5},
        lambda p: [M.IncidenceDropout(p["start_deg"], p["p90"], p["power"], p["blob_px"])]),
    "albedo_dropout": _component_spec(
        M.AlbedoDropout, {"dark": 0.1, "probability_dark": 0.5, "blob_px": 1.5},
        lambda p: [M.AlbedoDropout(p["dark"], p["probability_dark"], p["blob_px"])]),
    "speckle_dropout": _component_spec(
        M.SpeckleDropout, {"probability": 0.01}, lambda p: [M.SpeckleDropout(p["probability"])]),
    "dot_window": _component_spec(
        C.DotWindowFilter, {"inlier_px": 0.1, "valid_ratio": 1.2, "dot_spacing": 3, "dot_seed": 2014,
                            "focal_baseline": kinect.FOCAL_BASELINE},
        lambda p: [C.DotWindowFilter(p["inlier_px"], p["valid_ratio"], p["dot_spacing"], p["dot_seed"],
                                     p["focal_baseline"])]),
}


class SensorModel:
    """A named chain of components with its full, JSON-serialisable parameter set.

    Build one with :func:`get_model`. ``apply`` is a pure function of its inputs and the generator.
    """

    def __init__(self, name: str, params: dict, steps: list[C.Component], description: str = "") -> None:
        self.name = name
        self._params = copy.deepcopy(params)
        self.steps = tuple(steps)
        self.description = description

    def params(self) -> dict:
        """The full parameter dict (a copy): ``get_model(self.name, **self.params())`` rebuilds this model."""
        return copy.deepcopy(self._params)

    def to_dict(self) -> dict:
        """``{"model": name, "params": {...}}``: what generated data records in its metadata."""
        return {"model": self.name, "params": self.params()}

    def __repr__(self) -> str:
        return f"SensorModel({self.name!r}, {self._params!r})"

    def apply(self, depth: np.ndarray, *, rng: np.random.Generator, camera: Intrinsics,
              normals: np.ndarray | None = None, albedo: np.ndarray | None = None) -> np.ndarray:
        """Simulate the sensor on a clean depth map.

        Parameters
        ----------
        depth : (H, W) array_like
            z-depth in metres; 0, negative and NaN mean missing. Never modified.
        rng : numpy.random.Generator
            The only source of randomness.
        camera : Intrinsics
            The camera that rendered ``depth`` (its size must be ``depth``'s); a ``Camera`` is accepted
            too and its intrinsics are used.
        normals : (H, W, 3) array_like, optional
            Camera-frame surface normals (for the angle-dependent components); estimated from
            ``depth`` when absent.
        albedo : (H, W) array_like, optional
            IR reflectance in [0, 1] (e.g. the rendered RGB's luminance), read by ``albedo_dropout``
            (dark / specular surfaces); without it that component drops nothing.

        Returns
        -------
        (H, W) float32
            The simulated depth in metres, 0 = missing.
        """
        if isinstance(camera, Camera):
            camera = camera.intrinsics
        if not isinstance(camera, Intrinsics):
            raise InputError(f"sensor model {self.name!r}: camera must be an Intrinsics, "
                             f"got {type(camera).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise InputError(f"sensor model {self.name!r}: rng must be a numpy.random.Generator, "
                             f"got {type(rng).__name__}")
        arr = np.asarray(depth)
        numeric = np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
        if arr.ndim != 2 or not numeric:
            raise InputError(f"sensor model {self.name!r}: depth must be a 2-D numeric array (H, W) in "
                             f"metres, got shape {arr.shape} dtype {arr.dtype}")
        if arr.shape != camera.shape:
            raise InputError(f"sensor model {self.name!r}: depth has shape {arr.shape} but the camera is "
                             f"{camera.width}x{camera.height} (expected shape {camera.shape})")
        z = arr.astype(np.float32)  # always a copy: the input is never written
        with np.errstate(invalid="ignore"):
            missing = ~(z > 0) | ~np.isfinite(z)
        z[missing] = 0.0
        n = None
        if normals is not None:
            n = np.asarray(normals)
            if n.shape != arr.shape + (3,):
                raise InputError(f"sensor model {self.name!r}: normals must have shape {arr.shape + (3,)}, "
                                 f"got {n.shape}")
            if not (np.issubdtype(n.dtype, np.floating) or np.issubdtype(n.dtype, np.integer)):
                raise InputError(f"sensor model {self.name!r}: normals must be numeric, got dtype {n.dtype}")
            # converted and cleaned (non-finite -> 0) by the Context when a component reads them
        ctx = C.Context(rng, camera, n, z)
        if albedo is not None:
            a = np.asarray(albedo, dtype=np.float32)
            if a.shape != arr.shape or not np.isfinite(a).all() or a.min() < 0 or a.max() > 1:
                raise InputError(f"sensor model {self.name!r}: albedo must be a finite (H, W) = {arr.shape} "
                                 f"array in [0, 1], got shape {a.shape}")
            ctx.albedo = a  # read by synthrgbd.sensor.missing.AlbedoDropout
        for step in self.steps:
            z = step(z, ctx)
        out = np.array(z, dtype=np.float32, copy=z is arr)
        # a component may spread values (lateral resampling, dot-window fill) into pixels where the
        # renderer hit nothing; the sensor cannot see a surface that is not there
        out[~(out > 0) | ~np.isfinite(out) | missing] = 0.0
        return out


def _coerce(model: str, key: str, default, value):
    def bad(expected: str):
        return InputError(f"sensor model {model!r}: parameter {key!r} must be {expected}, got {value!r}")

    if isinstance(default, bool):
        if not isinstance(value, bool | np.bool_):
            raise bad("true or false")
        return bool(value)
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
            raise bad("an integer")
        if not float(value).is_integer():
            raise bad("an integer")
        return int(value)
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
            raise bad("a number")
        if not math.isfinite(float(value)):
            raise bad("a finite number")
        return float(value)
    if isinstance(default, list):
        try:
            vals = [float(v) for v in value]
        except (TypeError, ValueError):
            raise bad(f"a list of {len(default)} numbers") from None
        if len(vals) != len(default) or not all(math.isfinite(v) for v in vals):
            raise bad(f"a list of {len(default)} finite numbers")
        return vals
    if isinstance(default, str):
        if not isinstance(value, str):
            raise bad("a string")
        return value  # the component's Options constraint names the valid ones
    raise bad(f"of type {type(default).__name__}")  # pragma: no cover - all defaults are covered


def _registry() -> dict[str, _Spec]:
    return {**_PRESETS, **_COMPONENTS}


def get_model(name: str, **overrides) -> SensorModel:
    """Build a sensor model by name, with optional parameter overrides.

    Parameters
    ----------
    name : str
        A preset (``clean``, ``gupta2014``, ``handa2014``, ``nguyen2012``, ``kinect_v1``) or a single
        component (``axial_noise``, ``lateral_noise``, ``projector_shadow``, ...).
    **overrides
        Parameters to change; see ``list_presets()`` / ``list_components()`` for each model's set.

    Returns
    -------
    SensorModel

    Raises
    ------
    InputError
        For an unknown name or parameter (the message lists the valid ones) or a bad value.
    """
    reg = _registry()
    if name not in reg:
        raise InputError(f"unknown sensor model {name!r}: expected one of presets {', '.join(_PRESETS)} "
                         f"or components {', '.join(_COMPONENTS)}")
    spec = reg[name]
    unknown = sorted(set(overrides) - set(spec.defaults))
    if unknown:
        valid = ", ".join(spec.defaults) or "(none)"
        raise InputError(f"sensor model {name!r}: unknown parameter(s) {', '.join(unknown)}; valid: {valid}")
    params = copy.deepcopy(spec.defaults)
    for key, value in overrides.items():
        params[key] = _coerce(name, key, spec.defaults[key], value)
    try:
        steps = spec.build(params)
    except InputError as exc:
        raise InputError(f"sensor model {name!r}: {exc}") from None
    return SensorModel(name, params, steps, spec.description)


def model_from_dict(record: dict) -> SensorModel:
    """Rebuild a model from :meth:`SensorModel.to_dict` output, or a frame's ``"sensor"`` entry
    (``{"name": ..., "params": ...}``)."""
    if not isinstance(record, dict) or not ("model" in record or "name" in record):
        raise InputError(f"sensor record must be a dict with 'model' (or 'name') and 'params', "
                         f"got {record!r}")
    params = record.get("params") or {}
    if not isinstance(params, dict):
        raise InputError(f"sensor record field 'params' must be a dict, got {params!r}")
    return get_model(record.get("model", record.get("name")), **params)


def list_presets() -> dict[str, dict]:
    """Preset name -> its full default parameter dict."""
    return {name: copy.deepcopy(spec.defaults) for name, spec in _PRESETS.items()}


def list_components() -> dict[str, dict]:
    """Component name -> its full default parameter dict (each component is a model on its own)."""
    return {name: copy.deepcopy(spec.defaults) for name, spec in _COMPONENTS.items()}


def describe(name: str) -> str:
    """One-line description of a preset or component."""
    reg = _registry()
    if name not in reg:
        raise InputError(f"unknown sensor model {name!r}: expected one of {', '.join(reg)}")
    return reg[name].description
