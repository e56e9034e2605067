"""Missing-data components of a structured-light Kinect v1, fitted to real frames (docs/sensor.md).

A Kinect v1 computes disparity by correlating a window of its IR image with the known projector
pattern; a pixel is left without a value where that match fails. Each component here models one
cause as a per-pixel *drop probability* ``probability(z, ctx)``; used alone it drops pixels with
that probability, and :class:`MissingData` combines several of them (``1 - prod(1 - p_i)``) and
draws once, from one spatially coherent field, so that dropouts come as blobs as on real frames:

``edge_band``
    The correlation window straddles two depths near a discontinuity: pixels within a few pixels of
    a depth edge fail, over a band that grows with the disparity jump (the pattern on the two sides
    is displaced by the jump, so windows that far from the edge still see a mixture).
``range_dropout``
    Nothing below the minimum range (the IR image of the pattern is over-exposed and the disparity
    runs off the code range), a loss rising towards it (``near_m`` .. ``z_min``), and a loss rising
    with distance beyond ``far_m`` (the dots grow faint).
``incidence_dropout``
    At grazing incidence the dots are smeared along the surface and the match fails; the curve
    starts at ``start_deg`` and reaches ``p90`` at 90 degrees (not 1: real frames keep most pixels
    even at 80-90 degrees).
``speckle_dropout``
    Isolated single-pixel dropouts anywhere (independent per pixel).
``albedo_dropout``
    Dark / specular surfaces return too little IR; needs a reflectance map (``ctx.albedo``), so it is
    off (probability 0) for frames without one.

Every component is a frozen dataclass like those of :mod:`synthrgbd.sensor.components`, draws all
randomness from ``ctx.rng`` and is vectorised (OpenCV distance transforms, box/Gaussian filters).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import ClassVar

import cv2
import numpy as np
from scipy.special import ndtr

from ..config import Instance, Interval, Options
from . import kernels, kinect
from .components import (
    FOCAL_BASELINE,
    NUMBER,
    PROBABILITY,
    Component,
    Context,
    fast_standard_normal,
    non_negative,
    positive,
)


# ------------------------------------------------------------------------------------ random fields
def coherent_uniform(shape: tuple[int, int], rng: np.random.Generator, blob_px: float) -> np.ndarray:
    """A (H, W) float32 field whose every pixel is uniform on [0, 1), spatially correlated over about
    ``blob_px`` pixels (``blob_px <= 0``: independent pixels).

    A white Gaussian field is blurred by a Gaussian of standard deviation ``blob_px``, rescaled to unit
    variance (a unit white field blurred by a 2-D Gaussian of std s has std ``1 / (2 sqrt(pi) s)``) and
    mapped through the normal CDF. Thresholding it at ``p`` drops each pixel with probability ``p``
    exactly, in blobs rather than salt-and-pepper.
    """
    if blob_px <= 0:
        return rng.random(shape, dtype=np.float32)
    return ndtr(coherent_normal(shape, rng, blob_px)).astype(np.float32, copy=False)


def coherent_normal(shape: tuple[int, int], rng: np.random.Generator, blob_px: float,
                    draw: str = "ziggurat") -> np.ndarray:
    """The standard normal field behind :func:`coherent_uniform` (``blob_px > 0``).

    ``draw``: the white noise from numpy's ``standard_normal`` (``"ziggurat"``) or from the 16-bit
    quantile table (``"table"``, :func:`components.fast_standard_normal`, 7x cheaper). The blur sums
    hundreds of samples a pixel, so the field is Gaussian either way; the table's 2e-5 variance
    deficit is immaterial to its threshold.

    For ``blob_px >= 2`` the field is drawn at half resolution (blur ``blob_px / 2``) and upsampled
    bilinearly by 2: a quarter of the normal draws, the costliest step. Every output pixel then sits
    at the interpolation phases (1/4, 3/4) in both axes, so its variance is the same constant
    ``f^2``, ``f = a^2 + b^2 + 2 a b rho_1`` with ``(a, b) = (3/4, 1/4)`` and ``rho_1`` the blurred
    field's lag-1 correlation (from the truncated kernel): dividing by ``f`` makes every pixel exactly
    standard normal again."""
    H, W = shape
    half = blob_px >= 2
    s = blob_px / 2 if half else blob_px
    h, w = ((H + 1) // 2 + 2, (W + 1) // 2 + 2) if half else (H, W)
    pad = int(np.ceil(3 * s))
    k = 2 * pad + 1
    size = (h + 2 * pad, w + 2 * pad)
    white = (fast_standard_normal(rng, size) if draw == "table"
             else rng.standard_normal(size, dtype=np.float32))
    g = cv2.GaussianBlur(white, (k, k), s, borderType=cv2.BORDER_REFLECT)[pad:pad + h, pad:pad + w]
    k1 = cv2.getGaussianKernel(k, s, cv2.CV_64F).ravel()
    k2 = float(np.sum(k1 ** 2))
    scale = 1.0 / k2  # the truncated kernel's own norm, not the continuous formula: exact unit variance
    if half:
        rho1 = float(np.sum(k1[:-1] * k1[1:])) / k2
        f = 0.75 ** 2 + 0.25 ** 2 + 2 * 0.75 * 0.25 * rho1
        scale /= f
        up = cv2.resize(g, (2 * w, 2 * h), interpolation=cv2.INTER_LINEAR)
        g = np.ascontiguousarray(up[2:2 + H, 2:2 + W])
    g *= np.float32(scale)
    return g


def _coarse_axis(n: int, s: float) -> tuple[int, float, int, np.ndarray]:
    """One axis of :func:`oriented_normal`: the upsampling factor ``f`` (2, 4 or 8: the largest that
    keeps the coarse blur at 2 coarse px or more, 2 at least), the coarse blur, the coarse length
    (one spare cell each side) and the variance factor of each of the ``n`` output positions."""
    f = 2
    while f < 8 and s / (2 * f) >= 2:
        f *= 2
    sc = max(s, 1.0) / f
    pad = int(np.ceil(3 * sc))
    k1 = cv2.getGaussianKernel(2 * pad + 1, sc, cv2.CV_64F).ravel()
    k2 = float(np.sum(k1 ** 2))
    rho1 = float(np.sum(k1[:-1] * k1[1:])) / k2
    # cv2.resize's linear upsampling by f reads output i (offset f: past the spare cell) at coarse
    # coordinate (i + 0.5) / f + 0.5, so its two taps weigh 1 - t and t, t that coordinate's fraction
    t = np.modf((np.arange(n) + 0.5) / f + 0.5)[0]
    var = k2 * ((1 - t) ** 2 + t ** 2 + 2 * t * (1 - t) * rho1)
    return f, sc, -(-n // f) + 2, var


def oriented_normal(shape: tuple[int, int], rng: np.random.Generator, sx: float, sy: float) -> np.ndarray:
    """A (H, W) float32 field, standard normal at every pixel, correlated over about ``sx`` pixels
    across the rows and ``sy`` down the columns (an axis-aligned anisotropic Gaussian blur of white
    noise, ``sx, sy >= 1``).

    Drawn on a coarse grid and upsampled bilinearly (``cv2.resize``), as in :func:`coherent_normal`,
    but coarser along a long correlation: each axis by 2, 4 or 8 (:func:`_coarse_axis`: the largest
    that keeps a coarse blur of at least 2 coarse px; a 3 px axis by 2, a 32 px one by 8), so the
    field is as smooth as the full-resolution one and
    the long blur costs a sixteenth (a 32 x 3 px field: 1.8 -> 0.3 ms). The blur is separable, so
    the variance of each output pixel is the product of its two axes' factors (the taps' weights
    ``1 - t``, ``t`` and the coarse field's lag-1 correlation), which vary with the phase ``t``;
    dividing each row and column by their root makes every pixel exactly standard normal. Normal
    draws from the quantile table (:func:`components.fast_standard_normal`): the field is used only
    through its threshold, where the table's 2e-5 variance deficit is immaterial."""
    H, W = shape
    fy, sy_c, h, var_y = _coarse_axis(H, sy)
    fx, sx_c, w, var_x = _coarse_axis(W, sx)
    pads = (int(np.ceil(3 * sx_c)), int(np.ceil(3 * sy_c)))
    white = fast_standard_normal(rng, (h + 2 * pads[1], w + 2 * pads[0]))
    g = cv2.GaussianBlur(white, (2 * pads[0] + 1, 2 * pads[1] + 1), sx_c, sigmaY=sy_c,
                         borderType=cv2.BORDER_REFLECT)[pads[1]:pads[1] + h, pads[0]:pads[0] + w]
    up = cv2.resize(g, (fx * w, fy * h), interpolation=cv2.INTER_LINEAR)
    out = np.ascontiguousarray(up[fy:fy + H, fx:fx + W])
    out *= (1.0 / np.sqrt(var_y)).astype(np.float32)[:, None]
    out *= (1.0 / np.sqrt(var_x)).astype(np.float32)[None, :]
    return out


def drop_with_field(z: np.ndarray, p: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``where(ndtr(g) < p, 0, z)`` for a standard normal field ``g`` (compiled; see :func:`drop`)."""
    lo, hi = _thresholds()
    return kernels.drop_coherent(np.ascontiguousarray(z, dtype=np.float32),
                                 np.ascontiguousarray(p, dtype=np.float32),
                                 np.ascontiguousarray(g, dtype=np.float32), lo, hi, _NBINS)


def drop(z: np.ndarray, p: np.ndarray, rng: np.random.Generator, blob_px: float,
         draw: str = "ziggurat") -> np.ndarray:
    """``z`` with each pixel set to 0 with probability ``p``: ``where(ndtr(g) < p, 0, z)`` for the
    coherent field ``g`` of :func:`coherent_normal` (see :func:`coherent_uniform`). The same draw and
    the same result, in one compiled pass that evaluates the normal CDF only for the pixels whose
    ``g`` lies within 1e-4 of the threshold ``ndtri(p)``'s bracket (:func:`kernels.drop_coherent`).
    ``draw``: the field's white noise (:func:`coherent_normal`)."""
    if blob_px <= 0:
        return np.where(rng.random(z.shape, dtype=np.float32) < p, np.float32(0), z)
    g = coherent_normal(z.shape, rng, blob_px, draw)
    lo, hi = _thresholds()
    return kernels.drop_coherent(np.ascontiguousarray(z, dtype=np.float32),
                                 np.ascontiguousarray(p, dtype=np.float32), g, lo, hi, _NBINS)


_NBINS = 4096
#: The stretched edge field is used where the edge band's probability is at least this fraction of
#: its peak (its near part); the band's faint tail keeps the isotropic field.
ORIENTED_FRACTION = 0.3


_CHAMFER = kernels.chamfer_steps()


@lru_cache(maxsize=1)
def _thresholds() -> tuple[np.ndarray, np.ndarray]:
    return kernels.drop_thresholds(_NBINS)


BLOB_PX = non_negative("px")


class DropProbability(Component):
    """A component given by a per-pixel drop probability. Alone it drops with it (``blob_px`` sets
    the blob size); :class:`MissingData` combines several and draws once."""

    blob_px: float

    def probability(self, z: np.ndarray, ctx: Context) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def __call__(self, z: np.ndarray, ctx: Context) -> np.ndarray:
        return drop(z, self.probability(z, ctx), ctx.rng, self.blob_px)


# ----------------------------------------------------------------------------------------- the parts
def edge_jumps(z: np.ndarray, min_jump_px: float, focal_baseline: float,
               element: np.ndarray | None = None) -> np.ndarray:
    """(H, W) float32: at each pixel with a 4-neighbour whose disparity ``f b / z`` differs by more
    than ``min_jump_px`` IR pixels, the largest such jump; 0 elsewhere. Both sides of a
    discontinuity are edge pixels (a missing neighbour is no edge). One dilation and one erosion with
    the 4-neighbour cross give the largest jump up and down (``element``: another neighbourhood,
    e.g. a 1x3 row for the horizontal jumps alone)."""
    z = np.asarray(z, dtype=np.float32)
    valid = z > 0
    with np.errstate(divide="ignore"):
        d = np.float32(focal_baseline) / z  # +inf where missing
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3)) if element is None else element
    d_lo = np.where(valid, d, np.float32(0))
    up = cv2.dilate(d_lo, cross, borderType=cv2.BORDER_REPLICATE) - d_lo   # to the nearest neighbour
    down = d_lo - cv2.erode(d, cross, borderType=cv2.BORDER_REPLICATE)     # to the farthest (-inf: missing)
    jump = np.maximum(up, down)
    jump[~valid | ~(jump > np.float32(min_jump_px))] = 0
    return jump


@dataclass(frozen=True)
class EdgeBand(DropProbability):
    """Invalid band along depth discontinuities: at distance ``r`` px from the nearest edge pixel,
    whose disparity jump is ``j`` IR pixels, the drop probability is

        p(r) = peak * exp(-(r / w) ** power),   w = width_px + width_per_px * j

    (``w`` is the band's e-folding width: ``p(w) = peak / e``; ``r = 0`` on the edge pixels of both
    sides; ``power`` 1 is an exponential fall-off, 2 a Gaussian one). Edge pixels are those whose
    disparity differs from a 4-neighbour's by more than ``min_jump_px`` (a window straddling two
    surfaces whose patterns are displaced by less still correlates); the band ends where ``p`` falls
    below 0.1% or at ``max_px``."""

    peak: float = 0.45
    width_px: float = 3.0
    width_per_px: float = 0.5
    power: float = 1.0
    min_jump_px: float = 1.0
    max_px: float = 60.0
    focal_baseline: float = kinect.FOCAL_BASELINE
    blob_px: float = 1.5
    kind: ClassVar[str] = "edge_band"

    _constraints: ClassVar[dict] = {
        "peak": PROBABILITY,
        "width_px": positive("px"),
        "width_per_px": non_negative("px per px of disparity jump"),
        "power": positive(),
        "min_jump_px": positive("IR px of disparity"),
        "max_px": positive("px"),
        "focal_baseline": FOCAL_BASELINE,
        "blob_px": BLOB_PX,
    }

    def distance_and_width(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(distance to the nearest edge pixel in px, band width ``w`` of that edge) per pixel, or None
        when the frame has no edge."""
        jump = edge_jumps(z, self.min_jump_px, self.focal_baseline)
        is_edge = jump > 0
        if not is_edge.any():
            return None
        # labels number the zero pixels of the source 1..N in raster order: the nearest edge pixel's
        # jump is one gather away
        dist, lab = cv2.distanceTransformWithLabels((~is_edge).view(np.uint8), cv2.DIST_L2, 5,
                                                    labelType=cv2.DIST_LABEL_PIXEL)
        width = np.concatenate([[np.float32(self.width_px)],
                                np.float32(self.width_px) + np.float32(self.width_per_px) * jump[is_edge]])
        return dist, width[lab]

    def distance_and_ratio(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(distance to the nearest edge pixel, that distance over the edge's band width ``w``) per
        pixel, or None when the frame has no edge: :meth:`distance_and_width` and the division in
        one compiled pass pair (:func:`kernels.edge_band_ratio`: the edge pixels and OpenCV's
        labelled chamfer distance transform, reproduced), the same bytes."""
        got = self._transform(z, False)
        return got[:2] if got is not None else None

    def _transform(self, z: np.ndarray, orient: bool) -> tuple | None:
        """:func:`kernels.edge_band_ratio`'s (distance, ratio, orientation), None without an edge."""
        dist, ratio, vertical, n = kernels.edge_band_ratio(
            np.ascontiguousarray(z, dtype=np.float32), self.min_jump_px, self.focal_baseline,
            self.width_px, self.width_per_px, *_CHAMFER, orient)
        return (dist, ratio, vertical) if n else None

    def _falloff(self, z: np.ndarray, orient: bool) -> tuple | None:
        """(distance, ``exp(-(r / w) ** power)`` before the peak and the mask, orientation) per
        pixel, None when the band is off (peak 0) or the frame has no edge."""
        got = self._transform(z, orient) if self.peak > 0 else None
        return (got[0], self._exp_neg(got[1]), got[2]) if got is not None else None

    def band_and_orientation(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """The drop probability (as :meth:`probability`) and, per pixel, whether its nearest edge
        pixel lies on a vertical edge (its largest disparity jump is to a left/right neighbour), or
        None when the frame has no edge. Holes grow along that direction (:class:`MissingData`).
        One compiled pass (:func:`kernels.edge_band_ratio` with ``orient``), the bytes of the numpy
        and OpenCV passes it replaced (``tests/_reference_sensor.band_and_orientation_before``)."""
        got = self._falloff(z, True)
        if got is None:
            return np.zeros(z.shape, np.float32), None
        dist, e, vertical = got
        return self._mask(dist, e), vertical

    def probability(self, z: np.ndarray, ctx: Context | None = None) -> np.ndarray:
        got = self._falloff(z, False)
        return np.zeros(z.shape, np.float32) if got is None else self._mask(got[0], got[1])

    def _band(self, dist: np.ndarray, width: np.ndarray) -> np.ndarray:
        return self._mask(dist, self._exp_neg(dist / width))

    def _exp_neg(self, r: np.ndarray) -> np.ndarray:
        """``exp(-(r ** power))``, in place in ``r``: numpy's SIMD float32 exp and log (a compiled
        kernel's libm would round differently)."""
        if self.power == 2:
            r *= r
        elif self.power != 1:
            # r ** power as exp(power log r): numpy's float32 exp and log are SIMD, its power is not
            # (5x faster on a 640x480 frame); r = 0 gives log 0 = -inf and exp(-inf) = 0, as it should
            with np.errstate(divide="ignore"):
                np.log(r, out=r)
            r *= np.float32(self.power)
            np.exp(r, out=r)
        np.negative(r, out=r)
        return np.exp(r, out=r)

    def _mask(self, dist: np.ndarray, p: np.ndarray) -> np.ndarray:
        p *= np.float32(self.peak)
        # the band ends where it has fallen below 0.1% (or at max_px): saves the draw there
        p[(dist > self.max_px) | (p < np.float32(1e-3))] = 0
        return p


@dataclass(frozen=True)
class RangeDropout(DropProbability):
    """Loss with depth: everything below ``z_min`` (m); from ``near_m`` down to ``z_min`` the
    probability rises linearly from 0 to ``near_probability`` (IR over-exposure close up); beyond
    ``far_m`` it rises linearly to ``far_probability`` at ``far_end_m`` and stays there (faint dots)."""

    z_min: float = kinect.Z_MIN
    near_m: float = 1.0
    near_probability: float = 0.3
    far_m: float = 4.0
    far_probability: float = 0.0
    far_end_m: float = 8.0
    blob_px: float = 1.5
    kind: ClassVar[str] = "range_dropout"

    _constraints: ClassVar[dict] = {
        "z_min": non_negative("m"),
        "near_m": NUMBER,
        "far_m": positive("m"),
        "far_end_m": NUMBER,
        "near_probability": PROBABILITY,
        "far_probability": PROBABILITY,
        "blob_px": BLOB_PX,
    }

    def _check(self) -> None:
        if not self.z_min <= self.near_m:
            raise self._invalid("z_min/near_m", "0 <= z_min <= near_m", (self.z_min, self.near_m))
        if not self.far_m < self.far_end_m:
            raise self._invalid("far_m/far_end_m", "0 < far_m < far_end_m", (self.far_m, self.far_end_m))

    def curve(self, z: np.ndarray) -> np.ndarray:
        """The drop probability of depth ``z`` (m) alone (float32; 0 at missing input)."""
        z = np.asarray(z, dtype=np.float32)
        span = max(self.near_m - self.z_min, 1e-9)
        near = np.float32(self.near_probability) * np.clip((self.near_m - z) / np.float32(span), 0, 1)
        far = np.float32(self.far_probability) * np.clip(
            (z - self.far_m) / np.float32(self.far_end_m - self.far_m), 0, 1)
        p = np.maximum(near, far).astype(np.float32)
        p[z < self.z_min] = 1
        p[~(z > 0)] = 0
        return p

    def probability(self, z: np.ndarray, ctx: Context | None = None) -> np.ndarray:
        return self.curve(z)


@dataclass(frozen=True)
class IncidenceDropout(DropProbability):
    """Loss at grazing incidence: ``p = p90 * clip((theta - start_deg) / (90 - start_deg), 0, 1) **
    power`` with ``theta`` the angle between the surface normal and the viewing ray (from the given
    normals or normals estimated from the input depth)."""

    start_deg: float = 60.0
    p90: float = 0.3
    power: float = 2.0
    blob_px: float = 1.5
    kind: ClassVar[str] = "incidence_dropout"

    _constraints: ClassVar[dict] = {
        "start_deg": Interval(float, 0, 90, closed="left", unit="degrees"),
        "p90": PROBABILITY,
        "power": positive(),
        "blob_px": BLOB_PX,
    }

    def curve(self, theta_deg: np.ndarray) -> np.ndarray:
        """The drop probability at incidence ``theta_deg`` (degrees), float32."""
        t = np.clip((np.asarray(theta_deg, np.float32) - np.float32(self.start_deg))
                    / np.float32(90.0 - self.start_deg), 0, 1)
        t = t * t if self.power == 2 else t ** np.float32(self.power)
        return (np.float32(self.p90) * t).astype(np.float32)

    def probability(self, z: np.ndarray, ctx: Context) -> np.ndarray:
        if self.p90 == 0:
            return np.zeros(z.shape, np.float32)
        return self.curve(ctx.incidence_deg())


@dataclass(frozen=True)
class AlbedoDropout(DropProbability):
    """Loss on dark or specular surfaces: with a reflectance map ``ctx.albedo`` in [0, 1] (e.g. the
    rendered RGB's luminance), ``p = probability * clip((dark - albedo) / dark, 0, 1)``; without one it
    drops nothing."""

    dark: float = 0.1
    probability_dark: float = 0.5
    blob_px: float = 1.5
    kind: ClassVar[str] = "albedo_dropout"

    _constraints: ClassVar[dict] = {
        "dark": Interval(float, 0, 1, closed="right"),
        "probability_dark": PROBABILITY,
        "blob_px": BLOB_PX,
    }

    def probability(self, z: np.ndarray, ctx: Context) -> np.ndarray:
        albedo = getattr(ctx, "albedo", None)
        if albedo is None or self.probability_dark == 0:
            return np.zeros(z.shape, np.float32)
        a = np.asarray(albedo, np.float32)
        return (np.float32(self.probability_dark)
                * np.clip((np.float32(self.dark) - a) / np.float32(self.dark), 0, 1)).astype(np.float32)


@dataclass(frozen=True)
class SpeckleDropout(Component):
    """Isolated dropouts: every valid pixel independently with ``probability``.

    ``draw`` ``"dense"``: one uniform a pixel; ``"sparse"``: the number of dropped pixels from the
    binomial distribution, then that many distinct pixels uniformly (the same distribution: a
    Bernoulli field is a binomial count on a uniform subset), two draws instead of H x W."""

    probability: float = 0.01
    draw: str = "dense"
    kind: ClassVar[str] = "speckle_dropout"

    _constraints: ClassVar[dict] = {"probability": PROBABILITY, "draw": Options(("dense", "sparse"))}

    def __call__(self, z: np.ndarray, ctx: Context) -> np.ndarray:
        if self.probability == 0:
            return z
        if self.draw == "sparse":
            n = int(ctx.rng.binomial(z.size, self.probability))
            out = np.array(z, dtype=np.float32, order="C")
            out.reshape(-1)[ctx.rng.choice(z.size, size=n, replace=False)] = 0
            return out
        u = ctx.rng.random(z.shape, dtype=np.float32)
        return kernels.zero_below(u, np.float32(self.probability), np.ascontiguousarray(z, dtype=np.float32))


@dataclass(frozen=True)
class MissingData(Component):
    """Several :class:`DropProbability` parts in one draw: a pixel survives all of them
    independently, ``p = 1 - prod(1 - p_i)``, and is dropped where one coherent uniform field with
    blobs of ``blob_px`` falls below ``p``.

    With ``edge_along_px > 0`` the pixels of an :class:`EdgeBand` part's band draw from a field
    stretched along their nearest edge instead (correlated over ``edge_along_px`` along it and
    ``edge_across_px`` across; vertical and horizontal edges each their own axis-aligned field):
    real edge holes are streaks along the edge, not round blobs. Every pixel's field stays
    standard normal, so each pixel's drop probability is still exactly ``p``: only the holes'
    shapes change, not the missing fraction against depth, edge distance or angle.

    ``draw``: the isotropic field's white noise, numpy's ziggurat or the quantile table
    (:func:`coherent_normal`)."""

    parts: tuple = ()
    blob_px: float = 1.5
    edge_along_px: float = 0.0
    edge_across_px: float = 2.0
    draw: str = "ziggurat"
    kind: ClassVar[str] = "missing_data"

    _constraints: ClassVar[dict] = {"parts": Instance((tuple,)), "blob_px": BLOB_PX,
                                    "edge_along_px": BLOB_PX, "edge_across_px": positive("px"),
                                    "draw": Options(("ziggurat", "table"))}

    def _check(self) -> None:
        for part in self.parts:
            if not isinstance(part, DropProbability):
                raise self._invalid("parts", "DropProbability components", part)

    def probability(self, z: np.ndarray, ctx: Context) -> np.ndarray:
        fused = self._fused_inputs(z, ctx)
        if fused is not None:
            return kernels.missing_probability3(*fused[0])
        keep = np.ones(z.shape, np.float32)
        for part in self.parts:
            keep *= np.float32(1) - part.probability(z, ctx)
        return np.float32(1) - keep

    def _fused_inputs(self, z: np.ndarray, ctx: Context, orient: bool = False) -> tuple | None:
        """The arguments of :func:`kernels.missing_probability3` for kinect_v1's parts (an edge
        band, a range and an incidence loss of power 2, in that order) and, with ``orient``, the
        band's orientation (None without an edge), or None for other parts: the band's
        transcendental part and the incidence angle stay numpy (their rounding), the range and
        incidence curves and the product are one compiled pass, the same bytes."""
        if tuple(type(p) for p in self.parts) != (EdgeBand, RangeDropout, IncidenceDropout) \
                or self.parts[2].power != 2:
            return None
        band, rng_, inc = self.parts
        z = np.ascontiguousarray(z, dtype=np.float32)
        got = band._falloff(z, orient)
        dummy = np.zeros((1, 1), np.float32)
        dist, e = got[:2] if got is not None else (dummy, dummy)
        theta = dummy
        if inc.p90 != 0:
            theta = ctx.incidence_deg()
        q = np.array([got is not None, band.peak, band.max_px, 1e-3,
                      rng_.near_probability, rng_.near_m, max(rng_.near_m - rng_.z_min, 1e-9),
                      rng_.far_probability, rng_.far_m, rng_.far_end_m - rng_.far_m, rng_.z_min,
                      inc.p90, inc.start_deg, 90.0 - inc.start_deg], np.float32)
        return (z, e, dist, theta, q), (got[2] if got is not None and orient else None)

    def __call__(self, z: np.ndarray, ctx: Context) -> np.ndarray:
        if not self.parts:
            return z
        if self.edge_along_px <= 0:
            return drop(z, self.probability(z, ctx), ctx.rng, self.blob_px, self.draw)
        fused = self._fused_inputs(z, ctx, orient=True)
        if fused is not None:  # kinect_v1's parts: the probability of the fused kernel
            args, vertical = fused
            p = kernels.missing_probability3(*args)
            e, dist, band = args[1], args[2], self.parts[0]
        else:
            keep = np.ones(z.shape, np.float32)
            vertical = band = None
            for part in self.parts:
                if isinstance(part, EdgeBand) and band is None:
                    band = part
                    got = part._falloff(z, True)
                    if got is None:
                        pe = np.zeros(z.shape, np.float32)
                    else:
                        dist, e, vertical = got
                        pe = part._mask(dist, e.copy())  # e is kept for the field's pick
                else:
                    pe = part.probability(z, ctx)
                keep *= np.float32(1) - pe
            p = np.float32(1) - keep
        if self.blob_px <= 0:
            g = ctx.rng.standard_normal(z.shape, dtype=np.float32)
        else:
            g = coherent_normal(z.shape, ctx.rng, self.blob_px, self.draw)
        if vertical is not None:
            along, across = self.edge_along_px, self.edge_across_px
            g_v = oriented_normal(z.shape, ctx.rng, across, along)
            g_h = oriented_normal(z.shape, ctx.rng, along, across)
            # the band's near part (its probability at least ORIENTED_FRACTION of the peak, as
            # EdgeBand._mask leaves it) draws from the field stretched along its nearest edge
            kernels.stretch_field(g, g_v, g_h, e, dist, vertical, np.float32(band.peak),
                                  np.float32(ORIENTED_FRACTION * band.peak), np.float32(band.max_px))
        return drop_with_field(z, p, g)


__all__ = [
    "AlbedoDropout", "DropProbability", "EdgeBand", "IncidenceDropout", "MissingData", "RangeDropout",
    "SpeckleDropout", "coherent_normal", "coherent_uniform", "drop", "drop_with_field", "edge_jumps",
    "oriented_normal",
]
