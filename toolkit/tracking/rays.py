"""Fast unprojection through a per-pixel look-up table, and vectorised triangulation against fixed beams.

:meth:`Camera.unproject` inverts the distortion polynomial by Newton's method (exact, ≈2.5 M px/s). A video
needs the same inversion for millions of dots, all inside the image, so :class:`RayTable` inverts it once at
every pixel centre (plus a one-pixel border) and interpolates bilinearly; the interpolation error is far
below a micro-pixel-equivalent for lens distortions of endoscopes (tested against the exact inverse).
"""

from __future__ import annotations

import numpy as np

from vocalgrid.toolkit.geometry import Camera

__all__ = ["RayTable"]


class RayTable:
    """Undistorted normalised image coordinates ``(X/Z, Y/Z)`` at every pixel of a camera, interpolated.

    Parameters
    ----------
    camera : Camera
        The calibrated camera; the table covers ``u ∈ [−1, W]``, ``v ∈ [−1, H]`` (one pixel beyond the
        image on each side).

    Examples
    --------
    >>> from vocalgrid.toolkit.geometry import hle_camera
    >>> table = RayTable(hle_camera())
    >>> uv = np.array([[100.25, 300.5]])
    >>> rays = table.camera.unproject(uv)
    >>> bool(np.allclose(table.normalized(uv), rays[:, :2] / rays[:, 2:], atol=1e-7))
    True
    """

    def __init__(self, camera: Camera) -> None:
        if not isinstance(camera, Camera):
            raise ValueError(f"camera must be a Camera, got {type(camera).__name__}")
        self.camera = camera
        width, height = camera.image_size_px
        u, v = np.meshgrid(np.arange(-1, width + 1, dtype=float), np.arange(-1, height + 1, dtype=float))
        rays = camera.unproject(np.stack([u, v], axis=-1))
        table = rays[..., :2] / rays[..., 2:3]
        # the table is (H + 2, W + 2) of x and y; NaN where the distortion has no inverse
        self._x = np.ascontiguousarray(table[..., 0]).ravel()
        self._y = np.ascontiguousarray(table[..., 1]).ravel()
        self._stride = width + 2
        self._u_max = width - 1e-9
        self._v_max = height - 1e-9
        self._k = np.array(camera.distortion)

    def normalized(self, uv_px: np.ndarray) -> np.ndarray:
        """Undistorted normalised coordinates (..., 2) of distorted pixels ``uv_px`` (..., 2); NaN outside
        ``[−1, W] × [−1, H]`` or for NaN input."""
        uv = np.asarray(uv_px, dtype=float)
        x, y = self.normalized_xy(uv[..., 0].ravel(), uv[..., 1].ravel())
        return np.stack([x, y], axis=-1).reshape(uv.shape)

    def normalized_xy(
        self, u: np.ndarray, v: np.ndarray, *, checked: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`normalized` for flat coordinate arrays ``u``, ``v`` (M,); returns ``x``, ``y`` (M,).

        ``checked=False`` skips the range test (faster); the caller then guarantees finite ``u ∈ [−1, W)``,
        ``v ∈ [−1, H)``.
        """
        if checked:
            with np.errstate(invalid="ignore"):
                inside = (u >= -1.0) & (u <= self._u_max) & (v >= -1.0) & (v <= self._v_max)
            uu = np.where(inside, u, 0.0) + 1.0
            vv = np.where(inside, v, 0.0) + 1.0
        else:
            uu = u + 1.0
            vv = v + 1.0
        u0 = uu.astype(np.intp)
        v0 = vv.astype(np.intp)
        fu = uu - u0
        fv = vv - v0
        index = v0 * self._stride
        index += u0
        below = index + self._stride
        out_x = _bilinear(self._x, index, below, fu, fv)
        out_y = _bilinear(self._y, index, below, fu, fv)
        if checked:
            out_x[~inside] = np.nan
            out_y[~inside] = np.nan
        return out_x, out_y

    def project_xy(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distorted pixels ``(u, v)`` of camera-frame points given as flat arrays (no validity checks; the
        caller keeps points in front of the camera)."""
        cam = self.camera
        if cam.distortion_model != "opencv5":  # the other models through the camera itself
            uv = cam.normalized_to_pixels(cam.distort(np.stack([x / z, y / z], axis=-1)))
            return uv[..., 0], uv[..., 1]
        k1, k2, p1, p2, k3 = self._k
        with np.errstate(divide="ignore", invalid="ignore"):
            inverse_z = 1.0 / z
        a = x * inverse_z
        b = y * inverse_z
        aa = a * a
        bb = b * b
        r2 = aa + bb
        radial = r2 * k3  # Horner: 1 + r2 (k1 + r2 (k2 + r2 k3)), in place
        radial += k2
        radial *= r2
        radial += k1
        radial *= r2
        radial += 1.0
        ab = a * b
        # xd = a·radial + 2 p1 ab + p2 (r2 + 2 a²);  yd = b·radial + p1 (r2 + 2 b²) + 2 p2 ab
        aa *= 2.0
        aa += r2
        bb *= 2.0
        bb += r2
        xd = a * radial
        xd += aa * p2
        yd = b * radial
        yd += bb * p1
        ab *= 2.0
        xd += ab * p1
        yd += ab * p2
        xd *= cam.fx_px
        xd += cam.cx_px
        yd *= cam.fy_px
        yd += cam.cy_px
        return xd, yd


def _bilinear(
    table: np.ndarray, index: np.ndarray, below: np.ndarray, fu: np.ndarray, fv: np.ndarray
) -> np.ndarray:
    """Bilinear interpolation in a flattened table: corners ``index``, ``index + 1`` (top row) and ``below``,
    ``below + 1`` (bottom row), fractions ``fu`` across and ``fv`` down (in place, few temporaries)."""
    a, b = table[index], table[index + 1]
    top = b - a
    top *= fu
    top += a
    c, d = table[below], table[below + 1]
    bottom = d - c
    bottom *= fu
    bottom += c
    bottom -= top
    bottom *= fv
    bottom += top
    return bottom
