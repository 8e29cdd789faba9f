"""A pinhole camera over a planar field, for synthetic images with exact ground truth.

World frame (metres): X to the right across the rows, Y forward along the rows, Z up. The ground is
the plane Z = gx·X + gy·Y (level when both slopes are 0). The camera stands `height_m` above the
ground point (lateral_offset_m, 0) and looks forward, turned by yaw (to the right is positive),
tilted down by pitch and rotated about its optical axis by roll (clockwise in the image is positive).

Camera frame: OpenCV's (x right, y down, z forward). Pixel coordinates put pixel centres on integers,
so the image spans [-0.5, W - 0.5] and the principal point is the image centre ((W-1)/2, (H-1)/2).
No lens distortion: straight lines in the world stay straight in the image, which is what lets the
tests check the ground truth against a vanishing point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics (square pixels, centred principal point) and pose over the ground plane."""

    width: int
    height: int
    focal_px: float
    height_m: float
    pitch_deg: float
    roll_deg: float = 0.0
    yaw_deg: float = 0.0
    lateral_offset_m: float = 0.0
    ground_slope: tuple[float, float] = (0.0, 0.0)  # (dZ/dX, dZ/dY) of the ground plane

    @property
    def cx(self) -> float:
        return (self.width - 1) / 2.0

    @property
    def cy(self) -> float:
        return (self.height - 1) / 2.0

    @cached_property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsic matrix."""
        return np.array([[self.focal_px, 0.0, self.cx], [0.0, self.focal_px, self.cy], [0.0, 0.0, 1.0]])

    @cached_property
    def R(self) -> np.ndarray:
        """(3, 3) world-to-camera rotation: its rows are the camera's right, down, forward axes in world."""
        yaw, pitch, roll = (math.radians(a) for a in (self.yaw_deg, self.pitch_deg, self.roll_deg))
        forward = np.array(
            [math.sin(yaw) * math.cos(pitch), math.cos(yaw) * math.cos(pitch), -math.sin(pitch)]
        )
        right0 = np.array([math.cos(yaw), -math.sin(yaw), 0.0])
        down0 = np.cross(forward, right0)
        right = math.cos(roll) * right0 + math.sin(roll) * down0
        down = -math.sin(roll) * right0 + math.cos(roll) * down0
        return np.stack([right, down, forward])

    @cached_property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates."""
        x = self.lateral_offset_m
        return np.array([x, 0.0, self.ground_z(x, 0.0) + self.height_m])

    def ground_z(self, X: np.ndarray | float, Y: np.ndarray | float) -> np.ndarray | float:
        gx, gy = self.ground_slope
        return gx * X + gy * Y

    @cached_property
    def ground_normal(self) -> np.ndarray:
        """(3,) unit upward normal of the ground plane."""
        gx, gy = self.ground_slope
        n = np.array([-gx, -gy, 1.0])
        return n / np.linalg.norm(n)

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) → camera-frame points (..., 3)."""
        return (np.asarray(points, dtype=np.float64) - self.center) @ self.R.T

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (..., 3) → pixels (..., 2) [x, y] and depth (...) along the optical axis.

        Points with depth <= 0 are behind the camera; their pixels are meaningless (callers mask them).
        """
        pc = self.to_camera(points)
        z = pc[..., 2]
        safe = np.where(np.abs(z) < 1e-9, 1e-9, z)
        u = self.focal_px * pc[..., 0] / safe + self.cx
        v = self.focal_px * pc[..., 1] / safe + self.cy
        return np.stack([u, v], axis=-1), z

    @cached_property
    def ground_to_image(self) -> np.ndarray:
        """(3, 3) homography taking ground (X, Y, 1) to homogeneous pixels.

        Ground points are (X, Y, gx·X + gy·Y), an affine function of (X, Y, 1), so the whole
        projection of the plane is one 3×3 matrix: K R [A | t] with A the lift and t = -centre.
        """
        gx, gy = self.ground_slope
        lift = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [gx, gy, 0.0]])
        lift[:, 2] -= self.center
        return self.K @ self.R @ lift

    @cached_property
    def image_to_ground(self) -> np.ndarray:
        """(3, 3) inverse of `ground_to_image`: homogeneous pixels to ground (X, Y, 1)."""
        return np.linalg.inv(self.ground_to_image)

    @cached_property
    def horizon(self) -> np.ndarray:
        """(3,) line l of the ground's horizon, scaled so l·(u, v, 1) is the signed distance in pixels,
        positive below the horizon (on the ground side).

        The horizon is the vanishing line of the ground plane: l ∝ K^-T R n for the plane normal n.
        A ground point X_c (camera frame) has n_c·X_c < 0, and l·K X_c = n_c·X_c, hence the sign flip.
        """
        line = -np.linalg.inv(self.K).T @ (self.R @ self.ground_normal)
        return line / np.hypot(line[0], line[1])

    def below_horizon_px(self, uv: np.ndarray) -> np.ndarray:
        """Signed pixel distance (...) of pixels (..., 2) below the horizon (negative: in the sky)."""
        line = self.horizon
        return uv[..., 0] * line[0] + uv[..., 1] * line[1] + line[2]

    def vanishing_point(self, direction: np.ndarray) -> tuple[float, float] | None:
        """Pixel where world lines of this direction (3,) meet, or None when they stay parallel in the
        image or vanish behind the camera."""
        d = self.K @ (self.R @ np.asarray(direction, dtype=np.float64))
        if d[2] <= 1e-9 * np.linalg.norm(d):
            return None
        return float(d[0] / d[2]), float(d[1] / d[2])
