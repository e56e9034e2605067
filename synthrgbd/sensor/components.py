"""Sensor-model components: each one maps a float32 depth map (metres, 0 = missing) to a new one.

Every component is a frozen dataclass with a ``kind`` and a ``__call__(z, ctx)``; presets
(:mod:`synthrgbd.sensor.presets`) chain them. Components never write into the array they are given,
draw all randomness from ``ctx.rng`` (a ``numpy.random.Generator``) and are vectorised with numpy /
OpenCV. Constants and their sources are documented in docs/sensor.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import ClassVar

import cv2
import numpy as np

from ..camera import Intrinsics
from ..config import Config, Instance, Interval, Options, Tuple
from . import kernels, kinect


class Context:
    """What a component may read besides the depth: the generator, the camera and the normals.

    The angle of incidence is computed once per ``apply`` from the given normals, or, when none were
    given, from the *input* depth (so that noise added by earlier components does not feed back).

    ``normals`` may be given raw (any float dtype, non-finite values allowed): :attr:`normals` is
    the float64 copy with non-finite values zeroed, made only when a component asks for it. (Making
    it up front cost 8 ms of a 640x480 frame, more than the whole gupta2014 model, which never
    reads the normals.)
    """

    def __init__(self, rng: np.random.Generator, camera: Intrinsics, normals: np.ndarray | None,
                 depth_in: np.ndarray) -> None:
        self.rng = rng
        self.camera = camera
        self._normals_raw = normals
        self._normals: np.ndarray | None = None
        self.depth_in = depth_in
        self._cos: np.ndarray | None = None
        self._rays: np.ndarray | None = None

    @property
    def has_normals(self) -> bool:
        return self._normals_raw is not None

    @property
    def normals(self) -> np.ndarray | None:
        """(H, W, 3) float64 camera-frame normals, non-finite values zeroed; None if none given."""
        if self._normals is None and self._normals_raw is not None:
            n = np.asarray(self._normals_raw, dtype=np.float64)
            self._normals = np.where(np.isfinite(n), n, 0.0)
        return self._normals

    def _normals_f32(self) -> np.ndarray:
        """The normals as float32, bit for bit ``normals.astype(float32)``: float32 input is
        cleaned in float32 directly (the float64 round trip is exact), other dtypes go through
        :attr:`normals` (a float64 beyond float32's range becomes inf there, not 0)."""
        raw = self._normals_raw
        if self._normals is None and isinstance(raw, np.ndarray) and raw.dtype == np.float32:
            return np.where(np.isfinite(raw), raw, np.float32(0))
        return np.asarray(self.normals, dtype=np.float32)

    @property
    def rays(self) -> np.ndarray:
        if self._rays is None:
            self._rays = _rays(self.camera)
        return self._rays

    def cos_incidence(self) -> np.ndarray:
        """(H, W) float32 |cos| of the angle between the surface normal and the viewing ray (1 where
        the normal is unknown: no angle information, treated as head-on). One compiled pass
        (:func:`synthrgbd.sensor.kernels.cos_incidence`), bit for bit the float32 numpy expression."""
        if self._cos is None:
            raw = self._normals_raw
            if self.has_normals and self._normals is None and isinstance(raw, np.ndarray) \
                    and raw.dtype == np.float32:
                n, clean = np.ascontiguousarray(raw), True  # cleaned inside the kernel
            elif self.has_normals:
                n, clean = np.asarray(self.normals, dtype=np.float32), False
            else:
                n = np.asarray(estimate_normals(self.depth_in, self.camera), dtype=np.float32)
                clean = False
            sep = _rays_sep(self.camera)
            n = np.ascontiguousarray(n)  # the kernel reads it flat
            self._cos = (kernels.cos_incidence_sep(n, sep[0], sep[1], clean) if sep is not None
                         else kernels.cos_incidence(n, _rays_f32(self.camera), clean))
        return self._cos

    def incidence_deg(self) -> np.ndarray:
        """(H, W) float32 angle between the surface normal and the viewing ray in degrees
        (``np.degrees(np.arccos(cos_incidence()))`` bit for bit; a new array each call)."""
        theta = np.arccos(self.cos_incidence())
        theta *= DEG_F32
        return theta


#: numpy's float32 degrees factor (``npy_degreesf``: ``180.0f / NPY_PIf``, rounded in float32):
#: ``x * DEG_F32`` is ``np.degrees(x)`` bit for bit for float32 ``x`` (tests/test_sensor_kernels.py
#: checks it over [0, pi]), without numpy's scalar degrees loop, 30x slower on a frame.
DEG_F32 = np.float32(180) / np.float32(np.pi)


@lru_cache(maxsize=8)
def _rays_cached(fx: float, fy: float, cx: float, cy: float, w: int, h: int) -> np.ndarray:
    r = Intrinsics(fx, fy, cx, cy, w, h).rays()
    r.setflags(write=False)
    return r


def _rays(cam: Intrinsics) -> np.ndarray:
    return _rays_cached(cam.fx, cam.fy, cam.cx, cam.cy, int(cam.width), int(cam.height))


@lru_cache(maxsize=8)
def _rays_f32_cached(fx: float, fy: float, cx: float, cy: float, w: int, h: int) -> np.ndarray:
    r = _rays_cached(fx, fy, cx, cy, w, h).astype(np.float32)
    r.setflags(write=False)
    return r


def _rays_f32(cam: Intrinsics) -> np.ndarray:
    return _rays_f32_cached(cam.fx, cam.fy, cam.cx, cam.cy, int(cam.width), int(cam.height))


@lru_cache(maxsize=8)
def _rays_sep_cached(fx: float, fy: float, cx: float, cy: float, w: int, h: int):
    r = _rays_f32_cached(fx, fy, cx, cy, w, h)
    rx, ry = np.ascontiguousarray(r[0, :, 0]), np.ascontiguousarray(r[:, 0, 1])
    # the float32 rays' x depends on the column only and y on the row only (checked, not assumed:
    # the compiled cosine then reads the same numbers)
    if not (np.array_equal(r[..., 0], np.broadcast_to(rx, r.shape[:2]))
            and np.array_equal(r[..., 1], np.broadcast_to(ry[:, None], r.shape[:2]))
            and np.all(r[..., 2] == 1)):
        return None
    rx.setflags(write=False)
    ry.setflags(write=False)
    return rx, ry


def _rays_sep(cam: Intrinsics) -> tuple[np.ndarray, np.ndarray] | None:
    """The float32 rays as (column x slopes (W,), row y slopes (H,)), or None if not separable."""
    return _rays_sep_cached(cam.fx, cam.fy, cam.cx, cam.cy, int(cam.width), int(cam.height))


def estimate_normals(depth: np.ndarray, camera: Intrinsics) -> np.ndarray:
    """Camera-frame unit normals from a depth map by central differences of the back-projected points.

    Parameters
    ----------
    depth : (H, W) array_like
        z-depth in metres, 0 = missing.
    camera : Intrinsics

    Returns
    -------
    (H, W, 3) float64
        Unit normals facing the camera; 0 where a pixel or one of its four neighbours is missing.
    """
    z = np.asarray(depth, dtype=np.float64)
    P = _rays(camera) * z[..., None]
    valid = z > 0
    du = np.zeros_like(P)
    dv = np.zeros_like(P)
    du[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dv[1:-1] = P[2:] - P[:-2]
    ok = np.zeros_like(valid)
    ok[1:-1, 1:-1] = (valid[1:-1, 1:-1] & valid[1:-1, 2:] & valid[1:-1, :-2] & valid[2:, 1:-1]
                      & valid[:-2, 1:-1])
    n = np.cross(du, dv)
    norm = np.sqrt(np.einsum("...i,...i->...", n, n))
    ok &= norm > 0
    n = np.where(ok[..., None], n / np.where(norm > 0, norm, 1.0)[..., None], 0.0)
    # face the camera: n . P < 0
    flip = np.einsum("...i,...i->...", n, P) > 0
    return np.where(flip[..., None], -n, n)


# the parameter rules the components declare (synthrgbd.config); a unit is shown in messages
def positive(unit: str = "") -> Interval:
    return Interval(float, 0, None, closed="neither", unit=unit)


def non_negative(unit: str = "") -> Interval:
    return Interval(float, 0, None, unit=unit)


NUMBER = Interval(float)
PROBABILITY = Interval(float, 0, 1)
FOCAL_BASELINE = positive("px*m")


class Component(Config):
    """Base class: ``__call__(z, ctx) -> z`` with float32 depth in metres, 0 = missing. A component is
    a frozen dataclass on :class:`synthrgbd.config.Config`: its parameters are checked when it is
    made, by its declared ``_constraints`` (and ``_check`` for rules between parameters)."""

    kind: ClassVar[str] = "component"

    @classmethod
    def _label(cls, name: str) -> str:
        return f"sensor component {cls.kind!r}: parameter {name!r}"

    def __call__(self, z: np.ndarray, ctx: Context) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


# ----------------------------------------------------------------------------------------- geometry
@dataclass(frozen=True)
class RangeClip(Component):
    """Depths outside ``[z_min, z_max]`` metres become missing (the sensor's working range)."""

    z_min: float = kinect.Z_MIN
    z_max: float = kinect.Z_MAX
    kind: ClassVar[str] = "range_clip"

    _constraints: ClassVar[dict] = {"z_min": non_negative("m"), "z_max": positive("m")}

    def _check(self) -> None:
        if not self.z_min < self.z_max:
            raise self._invalid("z_min/z_max", "0 <= z_min < z_max", (self.z_min, self.z_max))

    def __call__(self, z: np.ndarray, ctx: Context) -> np.ndarray:
        return np.where((z >= self.z_min) & (z <= self.z_max), z, np.float32(0))


@dataclass(frozen=True)
class DisparityLattice(Config):
    """The Kinect disparity lattice: ``raw = round(raw_offset - subpixel * d)``, ``d = f*b / z`` px.

    With the NYU constants (f*b = 43.9125 px*m, 8 steps per pixel, offset 1092.5) depth levels are
    ``z = 351.3 / (1092.5 - raw)``, the NYU toolbox conversion. Raw codes outside ``[0, raw_max]``
    (11 bits, 2047 = invalid) are missing.
    """

    focal_baseline: float = kinect.FOCAL_BASELINE
    subpixel: int = kinect.SUBPIXEL_STEPS
    raw_offset: float = kinect.NYU_DEPTH_PARAM2
    raw_max: int = kinect.RAW_INVALID - 1

    _label_format: ClassVar[str] = "sensor disparity lattice: parameter {name!r}"
    _constraints: ClassVar[dict] = {
        "focal_baseline": FOCAL_BASELINE,
        "subpixel": Interval(int, 1, None),
        "raw_offset": NUMBER,
        "raw_max": Interval(int, 1, None),
    }

    def quantize_disparity(self, d: np.ndarray) -> np.ndarray:
        """Disparity (px, 0 / inf = missing) -> depth on the lattice (m, 0 = missing), float32."""
        d = np.asarray(d, dtype=np.float32)
        with np.errstate(invalid="ignore", over="ignore"):
            raw = np.rint(np.float32(self.raw_offset) - np.float32(self.subpixel) * d)
            ok = (d > 0) & (raw >= 0) & (raw <= self.raw_max) & (raw < self.raw_offset)
            den = np.float32(self.raw_offset) - raw
            den[~ok] = np.inf
            # exact level values come from float64; the division is done there and rounded once
            return (self.focal_baseline * self.subpixel / den.astype(np.float64)).astype(np.float32)


@dataclass(frozen=True)
class Quantize(Component):
    """Snap depth to the Kinect disparity lattice (1/8-pixel disparity steps), after adding the
    disparity-noise fields of ``noises`` (components with a ``field(shape, rng)`` method, drawn in
    order). Doing both in one pass is what the sensor does (noise on the disparity, then the 1/8-px
    code) and saves the depth <-> disparity round trips of chaining them as separate steps."""

    lattice: DisparityLattice = DisparityLattice()
    noises: tuple = ()
    kind: ClassVar[str] = "quantize"

    _constraints: ClassVar[dict] = {"lattice": Instance((DisparityLattice,)), "noises": Instance((tuple,))}

    def _check(self) -> None:
        for n in self.noises:
            if not hasattr(n, "field"):
                raise self._invalid("noises", "components with a field(shape, rng) method", n)

    def __call__(self, z: np.ndarray, ctx: Context) -> np.ndarray:
        d = _disparity(z, self.lattice.focal_baseline)
        for n in self.noises:
            if n.sigma_px > 0:
                d += n.field(z.shape, ctx.rng)
        return self.lattice.quantize_disparity(d)


# -------------------------------------------------------------------------------------------- noise
class DisparityField(Component):
    """A component that adds a random field to the disparity: ``field(shape, rng)`` in disparity
    pixels, with standard deviation ``sigma_px``, at ``focal_baseline``. Used alone it converts
    depth -> disparity + field -> depth; :class:`Quantize` draws the same fields in its one pass."""

    sigma_px: float
    focal_baseline: float

    def field(self, shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def __call__(self, z: np.ndarray, ctx: Context) -> np.ndarray:
        if self.sigma_px == 0:
            return z
        return _depth(_disparity(z, self.focal_baseline) + self.field(z.shape, ctx.rng), self.focal_baseline)


@dataclass(frozen=True)
class LowResDisparityNoise(DisparityField):
    """Gupta et al. 2014: white Gaussian noise drawn on a grid ``factor`` times the frame size,
    upsampled bilinearly and added to the disparity (px). ``sigma_px`` is the standard deviation of
    the low-resolution samples; bilinear interpolation lowers the per-pixel standard deviation to about
    2/3 of it on average (between the samples)."""

    sigma_px: float = 0.0
    factor: float = 0.25
    focal_baseline: float = kinect.FOCAL_BASELINE
    kind: ClassVar[str] = "lowres_disparity_noise"

    _constraints: ClassVar[dict] = {
        "sigma_px": non_negative("px"),
        "factor": Interval(float, 0, 1, closed="right"),
        "focal_baseline": FOCAL_BASELINE,
    }

    def field(self, shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
        """The upsampled noise field (H, W) in disparity pixels."""
        H, W = shape
        h, w = max(1, round(H * self.factor)), max(1, round(W * self.factor))
        low = rng.standard_normal((h, w), dtype=np.float32) * np.float32(self.sigma_px)
        if (h, w) == (H, W):
            return low
        return cv2.resize(low, (W, H), interpolation=cv2.INTER_LINEAR)


@dataclass(frozen=True)
class DisparityNoise(DisparityField):
    """Per-pixel white Gaussian noise on the disparity (px); Handa et al. 2014 use 1/6 of a 1/8-px
    step (``sigma_px = 1/48``)."""

    sigma_px: float = 1.0 / 48.0
    focal_baseline: float = kinect.FOCAL_BASELINE
    kind: ClassVar[str] = "disparity_noise"

    _constraints: ClassVar[dict] = {"sigma_px": non_negative("px"), "focal_baseline": FOCAL_BASELINE}

    def field(self, shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
        """The white noise field (H, W) in disparity pixels."""
        return rng.standard_normal(shape, dtype=np.float32) * np.float32(self.sigma_px)


@dataclass(frozen=True)
class CorrelatedNoise(DisparityField):
    """Low-frequency noise: a Gaussian random field with correlation length ``length_px`` (the
    standard deviation of its Gaussian kernel, in pixels) and per-pixel standard deviation
    ``sigma_px``, added to the disparity (px). Computed on a grid ``length_px / 2`` times coarser and
    upsampled bilinearly, which keeps it cheap and changes the field negligibly."""

    sigma_px: float = 0.05
    length_px: float = 40.0
    focal_baseline: float = kinect.FOCAL_BASELINE
    kind: ClassVar[str] = "correlated_noise"

    _constraints: ClassVar[dict] = {
        "sigma_px": non_negative("px"),
        "length_px": Interval(float, 0.5, None, unit="px"),
        "focal_baseline": FOCAL_BASELINE,
    }

    def field(self, shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
        H, W = shape
        step = max(1.0, self.length_px / 2.0)
        h, w = max(1, int(np.ceil(H / step))), max(1, int(np.ceil(W / step)))
        s = self.length_px / step  # kernel sigma on the coarse grid
        # pad so that the blur sees no border, then crop
        pad = int(np.ceil(3 * s))
        white = rng.standard_normal((h + 2 * pad, w + 2 * pad), dtype=np.float32)
        k = 2 * pad + 1
        smooth = cv2.GaussianBlur(white, (k, k), s, borderType=cv2.BORDER_REFLECT)[pad:pad + h, pad:pad + w]
        # a unit white field blurred by a 2-D Gaussian of std s has std 1 / (2 sqrt(pi) s)
        smooth = smooth * np.float32(self.sigma_px * 2.0 * np.sqrt(np.pi) * s)
        if (h, w) == (H, W):
            return smooth
        # align the coarse grid's cells with blocks of `step` pixels
        up = cv2.resize(smooth, (int(round(w * step)), int(round(h * step))), interpolation=cv2.INTER_LINEAR)
        return np.ascontiguousarray(up[:H, :W])


@dataclass(frozen=True)
class AxialNoise(Component):
    """Nguyen, Izadi & Lovell 2012 axial noise: per-pixel Gaussian depth noise with
    ``sigma_z = a + b (z - z0)^2`` m, plus ``c / sqrt(z) * theta^2 / (pi/2 - theta)^2`` where the
    angle of incidence theta exceeds ``angle_threshold_deg`` (60 degrees in the paper)."""

    a: float = 0.0012
    b: float = 0.0019
    z0: float = 0.4
    c: float = 0.0001
    angle_threshold_deg: float = 60.0
    kind: ClassVar[str] = "axial_noise"

    _constraints: ClassVar[dict] = {
        **{f: non_negative("m") for f in ("a", "b", "c")},
        "z0": NUMBER,
        "angle_threshold_deg": Interval(float, 0, 90, unit="degrees"),
    }

    def sigma(self, z: np.ndarray, theta: np.ndarray | None) -> np.ndarray:
        """sigma_z (m) for depth ``z`` (m) and incidence ``theta`` (rad, or None for no angle term)."""
        s = self.a + self.b * (z - self.z0) ** 2
        if theta is not None and self.c > 0:
            th = np.minimum(theta, np.radians(89.0))  # the term diverges at grazing incidence
            with np.errstate(divide="ignore", invalid="ignore"):
                term = self.c / np.sqrt(np.maximum(z, 1e-6)) * th ** 2 / (np.pi / 2 - th) ** 2
            s = s + np.where(th > np.radians(self.angle_threshold_deg), term, 0.0)
        return s

    def __call__(self, z: np.ndarray, ctx: Context) -> np.ndarray:
        theta = np.arccos(ctx.cos_incidence()) if self.c > 0 else None
        noise = ctx.rng.standard_normal(z.shape, dtype=np.float32)
        out = z + noise * self.sigma(z, theta).astype(np.float32)
        return np.where((z > 0) & (out > 0), out, np.float32(0))


@dataclass(frozen=True)
class LateralNoise(Component):
    """Gaussian lateral pixel shifts with bilinear resampling (Handa et al. 2014: ``sigma = 0.5`` px).
    With ``angle_coeff > 0`` the shift grows with the incidence angle as in Nguyen et al. 2012,
    ``sigma = sigma_px + angle_coeff * theta / (pi/2 - theta)`` (0.8 px and 0.035 there).

    Where a bilinear footprint touches a missing pixel the nearest sample is taken instead, so holes
    do not bleed into fake near depths.

    ``method`` ``"opencv"``: the shifts drawn by numpy's float32 ``standard_normal`` (5 ms of a
    640x480 frame on the AMD EPYC) and three ``cv2.remap`` passes (whose bilinear weights are rounded
    to 1/32 px); ``"compiled"`` (issue 28): the shifts drawn by :func:`fast_standard_normal` (0.7 ms;
    the same distribution up to 1/65536 cells, tails cut at 4.32 sigma) and one compiled pass with
    exact bilinear weights (:func:`synthrgbd.sensor.kernels.lateral_resample`). kinect_v1 uses the
    latter, handa2014 and nguyen2012 the former. ``draw`` (compiled only): the 16-bit uniforms one by
    one (``"uint16"``) or four from each full-range 64-bit draw (``"uint64"``, half the time; the
    same distribution; kinect_v1's ``draws="fast"``)."""

    sigma_px: float = 0.5
    angle_coeff: float = 0.0
    method: str = "opencv"
    draw: str = "uint16"
    kind: ClassVar[str] = "lateral_noise"

    _constraints: ClassVar[dict] = {"sigma_px": non_negative("px"), "angle_coeff": non_negative(),
                                    "method": Options(("opencv", "compiled")),
                                    "draw": Options(("uint16", "uint64"))}

    def _check(self) -> None:
        if self.method == "opencv" and self.draw != "uint16":
            raise self._invalid("draw", "'uint16' with method 'opencv' (its shifts are float normals)",
                                self.draw)

    def __call__(self, z: np.ndarray, ctx: Context) -> np.ndarray:
        if self.sigma_px == 0 and self.angle_coeff == 0:
            return z
        H, W = z.shape
        compiled = self.method == "compiled"
        if compiled:
            # fast_standard_normal's draw; the table gather happens inside the resampling pass
            shifts = _uniform16(ctx.rng, (2, H, W), self.draw == "uint64")
        else:
            shifts = ctx.rng.standard_normal((2, H, W), dtype=np.float32)
        sigma: np.ndarray | float = self.sigma_px
        if self.angle_coeff > 0:
            th = np.minimum(np.arccos(ctx.cos_incidence()), np.radians(85.0))
            sigma = (self.sigma_px + self.angle_coeff * th / (np.pi / 2 - th)).astype(np.float32)
        if compiled:
            scalar = not isinstance(sigma, np.ndarray)
            sig = np.full((1, 1), sigma, np.float32) if scalar else np.ascontiguousarray(sigma, np.float32)
            return kernels.lateral_resample_table(np.ascontiguousarray(z, dtype=np.float32), shifts,
                                                  _normal_table16(), sig, scalar)
        u = np.arange(W, dtype=np.float32)[None, :]
        v = np.arange(H, dtype=np.float32)[:, None]
        mx = np.clip(u + shifts[0] * sigma, 0, W - 1).astype(np.float32)
        my = np.clip(v + shifts[1] * sigma, 0, H - 1).astype(np.float32)
        z32 = z.astype(np.float32)
        lin = cv2.remap(z32, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        wgt = cv2.remap((z32 > 0).astype(np.float32), mx, my, cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        near = cv2.remap(z32, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
        return np.where(wgt > 0.9999, lin, near)


# ------------------------------------------------------------------------------------------ dropout
@dataclass(frozen=True)
class ProjectorShadow(Component):
    """Pixels the IR projector cannot see become missing.

    The projector sits at ``baseline`` (metres, camera frame; default 7.5 cm along +x) with the
    camera's orientation and intrinsics. Every valid pixel is back-projected, projected into the
    projector and z-buffered there (nearest projector pixel); a point farther than the nearest one
    in its projector pixel by more than ``tolerance`` (relative) is in shadow. With a +x baseline the
    shadow lies on the -x (left) side of a foreground object, ``f b (1/z_near - 1/z_far)`` px wide.
    """

    baseline: tuple[float, float, float] = (kinect.BASELINE_M, 0.0, 0.0)
    tolerance: float = 0.02
    kind: ClassVar[str] = "projector_shadow"

    _constraints: ClassVar[dict] = {
        "baseline": Tuple(Interval(float), 3, "3 numbers (m)"),
        "tolerance": non_negative("relative"),
    }

    def _coerce(self) -> None:
        super()._coerce()
        try:  # a list or an array of three numbers: a tuple of floats
            object.__setattr__(self, "baseline", tuple(float(x) for x in self.baseline))
        except (TypeError, ValueError):
            pass  # not numbers: the constraint names it

    def lit(self, z: np.ndarray, camera: Intrinsics) -> np.ndarray:
        """(H, W) bool: True where the projector sees the surface point (False on missing pixels).
        One compiled pass per step (:func:`synthrgbd.sensor.kernels.shadow_lit`)."""
        H, W = z.shape
        z = np.ascontiguousarray(z, dtype=np.float32)
        bx, by, bz = (np.float32(v) for v in self.baseline)
        # x / z and y / z of each pixel's ray depend on the column / row only
        rx = ((np.arange(W) - camera.cx) / camera.fx).astype(np.float32)
        ry = ((np.arange(H) - camera.cy) / camera.fy).astype(np.float32)
        f32 = np.float32
        return kernels.shadow_lit(z, rx, ry, bx, by, bz, f32(camera.fx), f32(camera.fy), f32(camera.cx),
                                  f32(camera.cy), f32(1.0 + self.tolerance))

    def __call__(self, z: np.ndarray, ctx: Context) -> np.ndarray:
        return np.where(self.lit(z, ctx.camera), z, np.float32(0))


@dataclass(frozen=True)
class GrazingDropout(Component):
    """Dropout at grazing incidence: probability 0 below ``start_deg``, rising linearly to 1 at
    ``end_deg`` (angle between the surface normal and the viewing ray). Uses the given normals, or
    normals estimated from the input depth."""

    start_deg: float = 75.0
    end_deg: float = 85.0
    kind: ClassVar[str] = "grazing_dropout"

    _constraints: ClassVar[dict] = {"start_deg": Interval(float, 0, 90), "end_deg": Interval(float, 0, 90)}

    def _check(self) -> None:
        if not self.start_deg <= self.end_deg:
            raise self._invalid("start_deg/end_deg", "0 <= start_deg <= end_deg <= 90",
                                (self.start_deg, self.end_deg))

    def __call__(self, z: np.ndarray, ctx: Context) -> np.ndarray:
        theta = ctx.incidence_deg()
        span = max(self.end_deg - self.start_deg, 1e-9)
        p = np.clip((theta - self.start_deg) / span, 0.0, 1.0)
        drop = ctx.rng.random(z.shape, dtype=np.float32) < p
        return np.where(drop, np.float32(0), z)


@dataclass(frozen=True)
class EdgeDropout(Component):
    """Dropout along depth discontinuities: pixels within ``width_px`` of a jump larger than
    ``threshold`` (relative to the depth) are dropped with ``probability``."""

    threshold: float = 0.05
    width_px: int = 1
    probability: float = 0.5
    kind: ClassVar[str] = "edge_dropout"

    _constraints: ClassVar[dict] = {
        "threshold": positive("relative"),
        "width_px": Interval(int, 1, None, unit="px"),
        "probability": PROBABILITY,
    }

    def edges(self, z: np.ndarray) -> np.ndarray:
        """(H, W) bool mask of the pixels near a depth jump (missing neighbours are ignored)."""
        z32 = z.astype(np.float32)
        valid = z32 > 0
        k = np.ones((3, 3), np.uint8)
        zmax = cv2.dilate(z32, k, borderType=cv2.BORDER_REPLICATE)
        zmin = cv2.erode(np.where(valid, z32, np.float32(np.inf)), k, borderType=cv2.BORDER_REPLICATE)
        jump = valid & (zmax - zmin > self.threshold * z32)
        if self.width_px > 1:
            kw = np.ones((2 * self.width_px - 1, 2 * self.width_px - 1), np.uint8)
            jump = cv2.dilate(jump.astype(np.uint8), kw).astype(bool) & valid
        return jump

    def __call__(self, z: np.ndarray, ctx: Context) -> np.ndarray:
        drop = self.edges(z) & (ctx.rng.random(z.shape, dtype=np.float32) < self.probability)
        return np.where(drop, np.float32(0), z)


# ------------------------------------------------------------------------------ Handa dot windows
@lru_cache(maxsize=4)
def dot_pattern(shape: tuple[int, int], spacing: int, seed: int) -> np.ndarray:
    """The projector's fixed dot pattern (bool, read-only): one dot at a random place in every
    ``spacing x spacing`` cell (a jittered grid), reproducible from ``seed``.

    The real Kinect pattern (the image ``kinect-pattern_3x3.png`` that simkinect reads) does not ship
    here. A jittered grid has its two properties that matter to the dot-window filter: a dot density
    of about 1 / spacing^2 and no large dot-free patches (every pixel has a dot in its own cell, within
    r^2 <= 2 (spacing - 1)^2, so with spacing 3 the r^2 <= 9 fill reaches every pixel). It is a
    property of the sensor, not of a frame, so it does not come from the per-frame generator.
    """
    H, W = shape
    rng = np.random.default_rng(seed)
    gh, gw = -(-H // spacing), -(-W // spacing)
    oy = rng.integers(0, spacing, (gh, gw))
    ox = rng.integers(0, spacing, (gh, gw))
    ys = (np.arange(gh)[:, None] * spacing + oy).ravel()
    xs = (np.arange(gw)[None, :] * spacing + ox).ravel()
    keep = (ys < H) & (xs < W)
    pat = np.zeros(shape, dtype=bool)
    pat[ys[keep], xs[keep]] = True
    pat.setflags(write=False)
    return pat


_WIN = 9
_HALF = _WIN // 2


@lru_cache(maxsize=4)
def _dot_pairs(shape: tuple[int, int], spacing: int, seed: int, valid_ratio: float):
    """For every dot that can be a window centre: its dot neighbours in the 9x9 window with the
    simkinect distance weight ``1 / (1.44 r^2)`` (1 at the centre), and the dot-count threshold
    ``n_dots / valid_ratio`` of its window."""
    H, W = shape
    pat = dot_pattern(shape, spacing, seed)
    centre_ok = np.zeros(shape, dtype=bool)
    # simkinect's window loop: top-left corners r in [0, H - 9), so centres in [4, H - 6]
    centre_ok[_HALF:H - _WIN + _HALF, _HALF:W - _WIN + _HALF] = True
    centres = pat & centre_ok
    ci, ni, wt = [], [], []
    for dy in range(-_HALF, _HALF + 1):
        for dx in range(-_HALF, _HALF + 1):
            # neighbour c + (dy, dx) of centre c must be a dot (always inside the image: centre_ok)
            nb = np.zeros(shape, dtype=bool)
            ys = slice(max(0, -dy), H - max(0, dy))
            xs = slice(max(0, -dx), W - max(0, dx))
            yd = slice(max(0, dy), H - max(0, -dy))
            xd = slice(max(0, dx), W - max(0, -dx))
            nb[ys, xs] = pat[yd, xd]
            c = np.flatnonzero(centres & nb)
            r2 = dy * dy + dx * dx
            ci.append(c)
            ni.append(c + dy * W + dx)
            wt.append(np.full(c.size, 1.0 if r2 == 0 else 1.0 / (r2 * 1.2 ** 2)))
    centre_idx = np.flatnonzero(centres)
    n_dots = cv2.boxFilter(pat.astype(np.float32), -1, ksize=(_WIN, _WIN), normalize=False,
                           borderType=cv2.BORDER_CONSTANT).reshape(-1)[centre_idx]
    order = np.argsort(np.concatenate(ci), kind="stable")  # group pairs by centre: friendlier gathers
    idx_t = np.int32 if H * W < 2 ** 31 else np.int64
    out = (np.concatenate(ci)[order].astype(idx_t), np.concatenate(ni)[order].astype(idx_t),
           # float64 like simkinect: with 18 dots, 18 / 1.2 is 15.000000000000002 there, 14.999999 in float32
           np.concatenate(wt)[order], centre_idx.astype(idx_t), n_dots.astype(np.float64) / valid_ratio)
    for a in out:
        a.setflags(write=False)
    return out


def _fill_offsets() -> list[tuple[int, int]]:
    # simkinect fills r^2 <= 9 around an accepted centre, the nearest centre winning (weight
    # 1/(1+r^2)), ties going to the centre met first in raster order, i.e. the largest offset.
    offs = [(dy, dx) for dy in range(-3, 4) for dx in range(-3, 4) if dy * dy + dx * dx <= 9]
    return sorted(offs, key=lambda o: (o[0] ** 2 + o[1] ** 2, -o[0], -o[1]))


_FILL = _fill_offsets()


@dataclass(frozen=True)
class DotWindowFilter(Component):
    """Handa et al. 2014 (simkinect ``filterDisp``) 9x9 dot-window test, dropout and fill, vectorised.

    For every projector dot (window centre) whose disparity is valid: if more than ``1/valid_ratio``
    of the window's dots have a valid disparity, and more than that share are inliers
    (``|d - mean| * w(r) < inlier_px`` with ``w = 1 / (1.44 r^2)``), the centre's disparity is kept
    and spread to the pixels within radius 3; every pixel takes its nearest accepted centre, all
    others become missing. ``dot_spacing`` and ``dot_seed`` make the (fixed) dot pattern."""

    inlier_px: float = 0.1
    valid_ratio: float = 1.2
    dot_spacing: int = 3
    dot_seed: int = 2014
    focal_baseline: float = kinect.FOCAL_BASELINE
    kind: ClassVar[str] = "dot_window"

    _constraints: ClassVar[dict] = {
        "inlier_px": positive("px"),
        "valid_ratio": Interval(float, 1, None),
        "dot_spacing": Interval(int, 1, 4, unit="px between dots; the fill reaches r^2 <= 9"),
        "dot_seed": Interval(int, 0, None),
        "focal_baseline": FOCAL_BASELINE,
    }

    def filter_disparity(self, d: np.ndarray) -> np.ndarray:
        """Disparity (px; 0, inf or NaN = missing) -> filtered float32 disparity (0 = missing)."""
        d = np.asarray(d, dtype=np.float32)
        H, W = d.shape
        out = np.zeros((H, W), dtype=np.float32)
        if H < _WIN + 1 or W < _WIN + 1:
            return out
        ci, ni, wt, centres, thresh_c = _dot_pairs((H, W), int(self.dot_spacing), int(self.dot_seed),
                                                   float(self.valid_ratio))
        pat = dot_pattern((H, W), int(self.dot_spacing), int(self.dot_seed))
        valid = (d > 0) & np.isfinite(d)
        vf = valid.astype(np.float32)
        dz = np.where(valid, d, np.float32(0))
        box = dict(ksize=(_WIN, _WIN), normalize=False, borderType=cv2.BORDER_CONSTANT)
        n_valid_dots = cv2.boxFilter(vf * pat, -1, **box).reshape(-1)
        n_valid = cv2.boxFilter(vf, -1, **box).reshape(-1)
        s_valid = cv2.boxFilter(dz, -1, **box).reshape(-1)
        dflat = dz.reshape(-1)
        vflat = valid.reshape(-1)
        cand = np.zeros(H * W, dtype=bool)
        cand[centres] = vflat[centres] & (n_valid_dots[centres] > thresh_c)
        sel = cand[ci]
        c_s, n_s = ci[sel], ni[sel]
        # the inlier test in float64 as in simkinect (its disparities are multiples of 1/8, so the
        # float32 window sums are exact; the mean and the weighted distance are not)
        mean = s_valid[c_s].astype(np.float64) / np.maximum(n_valid[c_s], 1.0)
        good = vflat[n_s] & (np.abs(dflat[n_s] - mean) * wt[sel] < self.inlier_px)
        count = np.bincount(c_s, weights=good, minlength=H * W)
        acc_mask = cand[centres] & (count[centres] > thresh_c)
        acc = centres[acc_mask]
        val = dflat[acc]
        flat = out.reshape(-1)
        # lowest priority first, so that the nearest centre (and among equals the raster-first one)
        # is written last; within one offset the target indices are distinct
        for dy, dx in reversed(_FILL):
            flat[acc + (dy * W + dx)] = val
        return out

    def __call__(self, z: np.ndarray, ctx: Context) -> np.ndarray:
        return _depth(self.filter_disparity(_disparity(z, self.focal_baseline)), self.focal_baseline)


# -------------------------------------------------------------------------------------------- utils
@lru_cache(maxsize=1)
def _normal_table16() -> np.ndarray:
    t = kernels.normal_table(16)
    t.setflags(write=False)
    return t


def fast_standard_normal(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """float32 standard normal samples, about 8x cheaper than ``rng.standard_normal(shape,
    dtype=float32)``: uniform 16-bit integers mapped through the normal quantiles at the centres of
    65536 equal-probability cells (so exactly uniform over those cells: the variance is 1 - 2.0e-5
    and nothing lies beyond 4.32 sigma). Deterministic in the generator like any other draw.

    Parameters
    ----------
    rng : numpy.random.Generator
    shape : tuple of int

    Returns
    -------
    numpy.ndarray
        float32 samples of ``shape``.
    """
    u = rng.integers(0, 1 << 16, size=shape, dtype=np.uint16)
    return kernels.table_normal(u, _normal_table16())


def _uniform16(rng: np.random.Generator, shape: tuple[int, ...], packed: bool) -> np.ndarray:
    """Uniform uint16 of ``shape``: one draw each, or (``packed``) the four 16-bit quarters of each
    full-range uint64 draw, which costs half as much. (From a generator with no 32-bit half left
    over, numpy's uint16 draw splits its 64-bit outputs the same way, so the two agree; after an
    odd number of 32-bit draws they do not.)"""
    if not packed:
        return rng.integers(0, 1 << 16, size=shape, dtype=np.uint16)
    n = int(np.prod(shape))
    u64 = rng.integers(0, np.iinfo(np.uint64).max, size=(n + 3) // 4, dtype=np.uint64, endpoint=True)
    return u64.view(np.uint16)[:n].reshape(shape)


def _disparity(z: np.ndarray, fb: float) -> np.ndarray:
    """float32 disparity (px) of float32 depth; missing (0) depth gives +inf (never a finite value)."""
    with np.errstate(divide="ignore"):
        return np.float32(fb) / z


def _depth(d: np.ndarray, fb: float) -> np.ndarray:
    """float32 depth of a disparity map: inf / non-positive / NaN disparities become missing (0)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.float32(fb) / d
    z[~(z > 0) | ~np.isfinite(z)] = 0.0
    return z


__all__ = [
    "AxialNoise", "Component", "Context", "CorrelatedNoise", "DisparityLattice", "DisparityNoise",
    "DotWindowFilter", "EdgeDropout", "GrazingDropout", "LateralNoise", "LowResDisparityNoise",
    "ProjectorShadow", "Quantize", "RangeClip", "dot_pattern", "estimate_normals", "fast_standard_normal",
]
