"""An orbit camera (yaw, pitch, distance about a target) and the matrices it makes.

Conventions (DESIGN.md): +Y up, the face looks toward +Z, so yaw = pitch = 0 puts the eye on the
+Z side of the target, looking down -Z at the face. Matrices are (4, 4) float64, column vectors
(``clip = projection @ view @ [x, y, z, 1]``), OpenGL clip space (z in [-1, 1]).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: Vertical field of view in degrees: a portrait lens, little perspective distortion on a face.
DEFAULT_FOV_Y = 30.0

#: Fraction of empty space around a framed mesh's bounding sphere.
FRAME_MARGIN = 1.1

#: Pitch is kept inside +-89 degrees so the up vector never lines up with the view direction.
MAX_PITCH = 89.0


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 1.0, 0.0])) -> np.ndarray:
    """(4, 4) float64 view matrix from ``eye`` toward ``target`` (each (3,) float64)."""
    eye = np.asarray(eye, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - eye
    forward /= np.linalg.norm(forward)
    side = np.cross(forward, up)
    side /= np.linalg.norm(side)
    true_up = np.cross(side, forward)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = side, true_up, -forward
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def perspective(fov_y: float, aspect: float, near: float, far: float) -> np.ndarray:
    """(4, 4) float64 OpenGL perspective projection; ``fov_y`` in degrees, ``aspect`` = width / height."""
    f = 1.0 / math.tan(math.radians(fov_y) / 2.0)
    m = np.zeros((4, 4))
    m[0, 0], m[1, 1] = f / aspect, f
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2.0 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


def orthographic(left: float, right: float, bottom: float, top: float, near: float, far: float) -> np.ndarray:
    """(4, 4) float64 OpenGL orthographic projection (``glOrtho``)."""
    m = np.eye(4)
    m[0, 0], m[1, 1], m[2, 2] = 2.0 / (right - left), 2.0 / (top - bottom), -2.0 / (far - near)
    m[0, 3] = -(right + left) / (right - left)
    m[1, 3] = -(top + bottom) / (top - bottom)
    m[2, 3] = -(far + near) / (far - near)
    return m


@dataclass
class OrbitCamera:
    """A camera orbiting ``target``.

    Attributes
    ----------
    target : (3,) float64
        The point looked at and orbited about.
    distance : float
        Eye-to-target distance, in the mesh's units.
    yaw, pitch : float
        Degrees. yaw turns about +Y (positive: the eye moves toward +X), pitch raises the eye.
    fov_y : float
        Vertical field of view in degrees.
    radius : float
        Size of what is framed (bounding-sphere radius); sets the near and far planes.
    """

    target: np.ndarray = field(default_factory=lambda: np.zeros(3))
    distance: float = 5.0
    yaw: float = 0.0
    pitch: float = 0.0
    fov_y: float = DEFAULT_FOV_Y
    radius: float = 1.0

    def __post_init__(self) -> None:
        self.target = np.asarray(self.target, dtype=np.float64).reshape(3)

    @classmethod
    def framing(
        cls, vertices: np.ndarray, *, aspect: float = 1.0, yaw: float = 0.0, pitch: float = 0.0,
        fov_y: float = DEFAULT_FOV_Y, margin: float = FRAME_MARGIN,
    ) -> "OrbitCamera":
        """A camera that shows all of ``vertices`` ((n, 3) float64) in a viewport of ``aspect``."""
        vertices = np.asarray(vertices, dtype=np.float64)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
            raise ValueError(f"framing expects vertices (n, 3) with n > 0; got {vertices.shape}")
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        centre = (lo + hi) / 2.0
        radius = float(np.linalg.norm(vertices - centre, axis=1).max()) or 1.0
        half_fov = math.radians(fov_y) / 2.0
        if aspect < 1.0:  # a tall viewport: the horizontal field of view is the narrower one
            half_fov = math.atan(math.tan(half_fov) * aspect)
        distance = margin * radius / math.sin(half_fov)
        return cls(target=centre, distance=distance, yaw=yaw, pitch=pitch, fov_y=fov_y, radius=radius)

    @property
    def eye(self) -> np.ndarray:
        """(3,) float64 eye position."""
        yaw, pitch = math.radians(self.yaw), math.radians(self.pitch)
        direction = np.array([math.cos(pitch) * math.sin(yaw), math.sin(pitch), math.cos(pitch) * math.cos(yaw)])
        return self.target + self.distance * direction

    def view_matrix(self) -> np.ndarray:
        """(4, 4) float64 world-to-view matrix."""
        return look_at(self.eye, self.target)

    def clip_planes(self) -> tuple[float, float]:
        """(near, far) that keep the framed bounding sphere, with room to orbit and zoom."""
        near = max(self.distance - 2.0 * self.radius, self.distance * 1e-3)
        far = self.distance + 2.0 * self.radius
        return near, far

    def projection_matrix(self, aspect: float) -> np.ndarray:
        """(4, 4) float64 perspective projection for a viewport of ``aspect`` = width / height."""
        near, far = self.clip_planes()
        return perspective(self.fov_y, aspect, near, far)

    def orbit(self, d_yaw: float, d_pitch: float) -> None:
        """Turn the eye about the target by the given degrees (pitch clamped to +-89)."""
        self.yaw = (self.yaw + d_yaw) % 360.0
        self.pitch = float(np.clip(self.pitch + d_pitch, -MAX_PITCH, MAX_PITCH))

    def zoom(self, factor: float) -> None:
        """Multiply the distance by ``factor`` (< 1 moves closer)."""
        if not factor > 0:
            raise ValueError(f"zoom factor must be positive; got {factor}")
        self.distance *= factor

    def pan(self, dx: float, dy: float) -> None:
        """Move the target along the view's right and up axes by fractions of the distance."""
        view = self.view_matrix()
        self.target = self.target + self.distance * (dx * view[0, :3] + dy * view[1, :3])
