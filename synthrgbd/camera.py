"""Pinhole intrinsics, camera poses and projection.

Conventions (stated once, obeyed everywhere; see docs/architecture.md):

* units are metres;
* the camera frame is OpenCV's: x right, y down, z forward;
* pixel (u, v) = (column, row) has its centre at integer coordinates (0-based);
* a pose is the 4x4 camera-to-world matrix; the world is right-handed with +z up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .portable import matmul, norm_last

# NYUD2 Kinect colour camera (NYU Depth V2 toolbox camera_params.m), 640x480.
NYU_FX = 518.85790117450188
NYU_FY = 519.46961112127485
NYU_CX = 325.58244941119034
NYU_CY = 253.73616633400465


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics with 0-based pixel centres.

    Parameters
    ----------
    fx, fy : float
        Focal lengths in pixels.
    cx, cy : float
        Principal point in pixels (0-based: the centre of the top-left pixel is (0, 0)).
    width, height : int
        Image size in pixels.
    """

    fx: float = NYU_FX
    fy: float = NYU_FY
    cx: float = NYU_CX
    cy: float = NYU_CY
    width: int = 640
    height: int = 480

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not np.isfinite(value):
                raise ValueError(f"Intrinsics.{name} must be finite, got {value!r}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"Intrinsics focal lengths must be > 0, got fx={self.fx}, fy={self.fy}")
        if (
            int(self.width) != self.width
            or int(self.height) != self.height
            or self.width < 1
            or self.height < 1
        ):
            raise ValueError(
                f"Intrinsics width/height must be positive integers, got {self.width}x{self.height}"
            )

    @classmethod
    def nyu(cls) -> Intrinsics:
        """The NYUD2 Kinect colour camera, 640x480 (the default)."""
        return cls()

    @classmethod
    def from_matrix(cls, K: np.ndarray, width: int, height: int) -> Intrinsics:
        """Build from a 3x3 matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``."""
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"K must be 3x3, got shape {K.shape}")
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height))

    @property
    def K(self) -> np.ndarray:
        """The 3x3 camera matrix (float64)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width), the shape of an image from this camera."""
        return (int(self.height), int(self.width))

    def crop(self, x0: int, y0: int, width: int, height: int) -> Intrinsics:
        """Intrinsics of the crop whose top-left pixel is (x0, y0): the principal point shifts."""
        if x0 < 0 or y0 < 0 or x0 + width > self.width or y0 + height > self.height:
            raise ValueError(
                f"crop ({x0}, {y0}, {width}x{height}) does not fit in a {self.width}x{self.height} image"
            )
        return Intrinsics(self.fx, self.fy, self.cx - x0, self.cy - y0, int(width), int(height))

    def scaled(self, width: int, height: int) -> Intrinsics:
        """Intrinsics of the same camera resampled to ``width x height`` (pixel-centre aligned)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5,
            (self.cy + 0.5) * sy - 0.5,
            int(width),
            int(height),
        )

    def pixel_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """(u, v) float64 arrays of shape (H, W) holding each pixel's column and row."""
        v, u = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
        return u, v

    def rays(self) -> np.ndarray:
        """(H, W, 3) ray directions in the camera frame with z = 1 (not unit length)."""
        u, v = self.pixel_grid()
        return np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], axis=-1)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Project (N, 3) camera-frame points to (N, 2) pixel coordinates (u, v)."""
        points = np.asarray(points, dtype=np.float64)
        z = points[..., 2]
        return np.stack(
            [self.fx * points[..., 0] / z + self.cx, self.fy * points[..., 1] / z + self.cy], axis=-1
        )

    def backproject(self, depth: np.ndarray) -> np.ndarray:
        """(H, W, 3) camera-frame points from an (H, W) z-depth map in metres."""
        depth = np.asarray(depth, dtype=np.float64)
        if depth.shape != self.shape:
            raise ValueError(f"depth has shape {depth.shape}, the camera expects {self.shape}")
        return self.rays() * depth[..., None]


@dataclass(frozen=True)
class Camera:
    """Intrinsics with a 4x4 camera-to-world pose."""

    intrinsics: Intrinsics
    pose: np.ndarray

    def __post_init__(self) -> None:
        pose = np.asarray(self.pose, dtype=np.float64)
        if pose.shape != (4, 4):
            raise ValueError(f"pose must be 4x4, got shape {pose.shape}")
        object.__setattr__(self, "pose", pose)

    @property
    def world_to_camera(self) -> np.ndarray:
        return invert_pose(self.pose)

    @property
    def position(self) -> np.ndarray:
        return self.pose[:3, 3].copy()

    def world_points(self, depth: np.ndarray) -> np.ndarray:
        """(H, W, 3) world points from a z-depth map."""
        pts = self.intrinsics.backproject(depth)
        return pts @ self.pose[:3, :3].T + self.pose[:3, 3]

    def gravity_in_camera(self) -> np.ndarray:
        """The world up direction (+z) expressed in the camera frame (unit vector)."""
        return self.pose[:3, :3].T @ np.array([0.0, 0.0, 1.0])


def invert_pose(pose: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    pose = np.asarray(pose, dtype=np.float64)
    R, t = pose[:3, :3], pose[:3, 3]
    inv = np.eye(4)
    inv[:3, :3] = R.T
    inv[:3, 3] = -R.T @ t
    return inv


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world pose of an OpenCV camera at ``eye`` looking at ``target``.

    The image's "up" (-y of the camera) is as close as possible to ``up``.
    """
    eye = np.asarray(eye, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    # norms summed in a fixed order, not np.linalg.norm's BLAS ddot: poses are written to files
    # and must not depend on the CPU (synthrgbd.portable)
    z = target - eye
    nz = float(norm_last(z))
    if nz < 1e-12:
        raise ValueError("look_at: eye and target coincide")
    z /= nz
    x = np.cross(z, up)
    nx = float(norm_last(x))
    if nx < 1e-9:
        raise ValueError("look_at: the view direction is parallel to up")
    x /= nx
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, y, z, eye
    return pose


def pose_from_angles(position, yaw_deg: float, pitch_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """Camera-to-world pose from a position and Kinect-style angles.

    ``yaw`` is the heading of the optical axis about +z (0 = looking along +x), ``pitch`` the
    elevation of the optical axis (negative = looking down), ``roll`` a rotation about the
    optical axis (positive = clockwise in the image).
    """
    # libm trigonometry and an ordered product (synthrgbd.portable): the same pose on every CPU
    yaw, pitch, roll = (math.radians(float(a)) for a in (yaw_deg, pitch_deg, roll_deg))
    forward = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])
    pose = look_at(position, np.asarray(position, dtype=np.float64) + forward)
    c, s = math.cos(roll), math.sin(roll)
    roll_m = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    pose[:3, :3] = matmul(pose[:3, :3], roll_m)
    return pose


def scaled_min_area(shape: tuple[int, int], min_area: int = 200) -> int:
    """A pixel count ``min_area`` given for 640x480, scaled to an image of ``shape`` (H, W)."""
    return max(1, int(round(min_area * shape[0] * shape[1] / (640 * 480))))
