"""DIGIT simulator without OpenGL: a grid of PyBullet rays measures what presses into a virtual gel,
and a small shading model turns that penetration map into a DIGIT-like RGB image.

Image formation (`digit_image`), read top to bottom: clip the penetration, upsample to the native
320 x 240, blur it (the gel spreads a dent), take surface normals by finite differences, shade them
with three coloured point-ish lights 120 deg apart (Lambertian), add the fixed flat-gel background,
add Gaussian pixel noise. Policies see `resize_for_policy` of that (128 x 128, INTER_AREA).

Gel frame: origin at the centre of the undeformed gel surface, +z its outward normal (toward what it
touches), +x along image columns, +y toward the top image row. A gel rotation is given either as a
PyBullet quaternion (x, y, z, w) or as a 3x3 matrix whose columns are the gel axes in the world.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass

import cv2
import numpy as np
import pybullet as p

from schema import DIGIT_NATIVE_SHAPE, DIGIT_SHAPE


@dataclass(frozen=True)
class DigitParams:
    """Every number of the model, with its unit (REFERENCE section 6)."""

    view_w_mm: float = 20.0  # gel area the camera sees, along image columns
    view_h_mm: float = 15.0  # ... and rows (4:3 like the 320 x 240 stream)
    rays: tuple[int, int] = (30, 40)  # depth grid (rows, cols), 0.5 mm pitch; the blur hides finer grids
    ray_back_mm: float = 4.0  # rays start this far behind the gel surface and end on it (see gel_penetration)
    recast_step_mm: float = 2.0  # a ray that met an ignored body restarts this far past the hit
    max_pen_mm: float = 2.0  # the gel cannot be pressed deeper
    blur_mm: float = 0.5  # gel spread (Gaussian sigma)
    light_azimuth_deg: tuple[float, float, float] = (90.0, 210.0, 330.0)
    light_radius_mm: float = 16.0  # lights sit around the gel's rim ...
    light_height_mm: float = 8.0  # ... this far behind the gel, on the camera side
    light_rgb: tuple[tuple[float, float, float], ...] = ((1.0, 0.2, 0.15), (0.15, 1.0, 0.25), (0.2, 0.3, 1.0))
    light_level: float = 150.0  # pixel value from one light shining straight onto the gel at its rim distance
    ambient: float = 25.0  # pixel value every channel gets (scattered light)
    noise_std: float = 7.0  # Gaussian pixel noise, in 0..255 levels


def _light_fields(p_: DigitParams, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel of an (h, w) image, the unit direction to each light (3, h, w, 3) and its 1/d^2 falloff (3, h, w)."""
    x = (np.arange(w) + 0.5) / w * p_.view_w_mm - p_.view_w_mm / 2
    y = p_.view_h_mm / 2 - (np.arange(h) + 0.5) / h * p_.view_h_mm
    gx, gy = np.meshgrid(x, y)
    az = np.deg2rad(np.asarray(p_.light_azimuth_deg))
    r = p_.light_radius_mm
    lights = np.stack([r * np.cos(az), r * np.sin(az), np.full(3, p_.light_height_mm)], 1)
    to_light = lights[:, None, None, :] - np.stack([gx, gy, np.zeros_like(gx)], -1)[None]
    d2 = np.einsum("khwj,khwj->khw", to_light, to_light)
    rim2 = p_.light_radius_mm**2 + p_.light_height_mm**2
    return to_light / np.sqrt(d2)[..., None], rim2 / d2


class _Shader:
    """Everything of the shading that does not depend on the contact, computed once per parameter set.

    The dent is shaded at half the native resolution and upsampled: after the gel blur (8 native
    pixels) it is smooth, and this quarters the cost. The flat background is kept at full resolution.
    """

    def __init__(self, p_: DigitParams):
        self.p = p_
        h, w = DIGIT_NATIVE_SHAPE[:2]
        self.rgb = np.asarray(p_.light_rgb, dtype=np.float32)  # (3 lights, 3 channels)
        direction, falloff = _light_fields(p_, h, w)
        self.background = self._combine(p_.light_level * falloff * direction[..., 2])  # Lambert, flat gel
        direction, falloff = _light_fields(p_, h // 2, w // 2)
        weight = p_.light_level * falloff
        # Lambert term of each light, split by normal component: n . (a, b, c) weighted by the falloff
        self.a, self.b, self.c = (np.ascontiguousarray(weight * direction[..., j], dtype=np.float32) for j in range(3))
        self.flat_half = self._combine(self.c)
        self.px_mm = 2 * p_.view_w_mm / w  # of the half-resolution grid

    def _combine(self, per_light: np.ndarray) -> np.ndarray:
        """(3, h, w) light intensities -> (h, w, 3) float32 image with the ambient term."""
        k, h, w = per_light.shape
        return (self.p.ambient + per_light.reshape(k, -1).T @ self.rgb).reshape(h, w, 3).astype(np.float32)

    def shade(self, pen_half_mm: np.ndarray) -> np.ndarray:
        """Native float image (240, 320, 3) of a blurred half-resolution penetration map (120, 160)."""
        # The membrane moves toward the camera by pen; its camera-facing normal is (-dpen/dx, -dpen/dy, 1).
        d_row, gx = np.gradient(pen_half_mm, self.px_mm)
        gy = -d_row  # rows run toward -y
        inv = 1.0 / np.sqrt(gx * gx + gy * gy + 1.0)
        lambert = np.maximum((self.c - gx * self.a - gy * self.b) * inv, 0.0)
        change = self._combine(lambert) - self.flat_half
        h, w = DIGIT_NATIVE_SHAPE[:2]
        return self.background + cv2.resize(change, (w, h), interpolation=cv2.INTER_LINEAR)


_SHADERS: dict[DigitParams, _Shader] = {}


def _shader(p_: DigitParams) -> _Shader:
    if p_ not in _SHADERS:
        _SHADERS[p_] = _Shader(p_)
    return _SHADERS[p_]


def digit_image(
    penetration_mm: np.ndarray, rng: np.random.Generator | None = None, params: DigitParams | None = None
) -> np.ndarray:
    """(240, 320, 3) uint8 DIGIT frame from a penetration map (H, W) in mm (>= 0 into the gel).

    rng=None gives the noise-free image (deterministic); otherwise Gaussian pixel noise is drawn from rng.
    """
    p_ = params or DigitParams()
    pen = np.asarray(penetration_mm, dtype=np.float32)
    if pen.ndim != 2 or min(pen.shape) < 2 or not np.all(np.isfinite(pen)):
        raise ValueError(f"penetration_mm must be a finite (H, W) array with H, W >= 2, got shape {pen.shape}")
    shader = _shader(p_)
    pen = np.clip(pen, 0.0, p_.max_pen_mm)
    if pen.any():
        h, w = DIGIT_NATIVE_SHAPE[0] // 2, DIGIT_NATIVE_SHAPE[1] // 2
        pen = cv2.resize(pen, (w, h), interpolation=cv2.INTER_LINEAR if pen.shape[0] < h else cv2.INTER_AREA)
        img = shader.shade(cv2.GaussianBlur(pen, (0, 0), p_.blur_mm / shader.px_mm))
    else:
        img = shader.background.copy()
    if rng is not None and p_.noise_std > 0:
        img += p_.noise_std * rng.standard_normal(img.shape, dtype=np.float32)
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def resize_for_policy(img: np.ndarray) -> np.ndarray:
    """Native (240, 320, 3) frame -> (128, 128, 3) uint8, area-averaged as the policies' loaders do."""
    img = np.asarray(img)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 image, got {img.shape} {img.dtype}")
    return cv2.resize(img, DIGIT_SHAPE[1::-1], interpolation=cv2.INTER_AREA)


def gel_rotation_matrix(gel_rot) -> np.ndarray:
    """A PyBullet quaternion (x, y, z, w) or a 3x3 matrix -> 3x3 matrix with the gel axes as columns."""
    r = np.asarray(gel_rot, dtype=float)
    if r.shape == (4,):
        return np.array(p.getMatrixFromQuaternion(r.tolist())).reshape(3, 3)
    if r.shape == (3, 3):
        return r
    raise ValueError(f"gel_rot must be a quaternion (x, y, z, w) or a 3x3 matrix, got shape {r.shape}")


def gel_penetration(client: int, gel_pos, gel_rot, ignore_body_ids=(), params: DigitParams | None = None) -> np.ndarray:
    """(rows, cols) mm of how deep objects reach into the virtual gel, from one p.rayTestBatch grid.

    Each ray runs along the gel normal from ray_back_mm behind the surface up to it; the first hit
    that is not an ignored body (the finger itself) marks the object's surface. Measured Bullet
    behaviour this works around: a ray does not report a body it starts inside, but it reports a hit
    at fraction 0 when it starts within ~1 mm of any surface, ahead or behind. Hence the 4 mm start
    (objects 0-2 mm deep are resolved exactly) and the re-cast 2 mm past an ignored hit (1 mm of
    uncertainty plus 1 mm of dead zone). Keep the finger's collision shape around the ray starts
    (>= 1 mm from its faces), or its faces >= 1 mm from the ray starts, and pass it in ignore_body_ids.
    """
    p_ = params or DigitParams()
    rows, cols = p_.rays
    rot, origin = gel_rotation_matrix(gel_rot), np.asarray(gel_pos, dtype=float)
    if origin.shape != (3,):
        raise ValueError(f"gel_pos must be a 3-vector in metres, got shape {origin.shape}")
    x = ((np.arange(cols) + 0.5) / cols - 0.5) * p_.view_w_mm
    y = (0.5 - (np.arange(rows) + 0.5) / rows) * p_.view_h_mm
    gx, gy = np.meshgrid(x, y)
    local = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, -p_.ray_back_mm)], 1) * 1e-3
    start = origin + local @ rot.T
    end = start + rot[:, 2] * (p_.ray_back_mm * 1e-3)
    ignore = set(int(b) for b in ignore_body_ids)
    travelled = np.full(len(start), np.inf)  # mm from the ray start to the first non-ignored hit
    todo, offset = np.arange(len(start)), np.zeros(len(start))
    for _ in range(4):  # re-cast past ignored bodies
        hits = p.rayTestBatch(start[todo].tolist(), end[todo].tolist(), numThreads=1, physicsClientId=client)
        body = np.array([h[0] for h in hits])
        frac = np.array([h[2] for h in hits])
        dist = offset[todo] + frac * (p_.ray_back_mm - offset[todo])
        keep = (body >= 0) & ~np.isin(body, list(ignore))
        travelled[todo[keep]] = dist[keep]
        again = (body >= 0) & ~keep
        if not again.any():
            break
        todo = todo[again]
        offset[todo] = np.minimum(dist[again] + p_.recast_step_mm, p_.ray_back_mm)
        start[todo] = origin + local[todo] @ rot.T + rot[:, 2] * (offset[todo, None] * 1e-3)
    pen = np.where(np.isfinite(travelled), p_.ray_back_mm - travelled, 0.0)
    return np.clip(pen, 0.0, p_.max_pen_mm).reshape(rows, cols)


class DigitModel:
    """One DIGIT fingertip: `read` returns the (128, 128, 3) uint8 frame a policy sees."""

    def __init__(self, seed: int = 0, params: DigitParams | None = None):
        self.params = params or DigitParams()
        self.reset(seed)

    def reset(self, seed: int = 0) -> None:
        """Restart the pixel noise for a new episode; same seed, same noise sequence."""
        self._rng = np.random.default_rng(seed)

    def read_native(self, client: int, gel_pos, gel_rot, ignore=()) -> np.ndarray:
        pen = gel_penetration(client, gel_pos, gel_rot, ignore, self.params)
        return digit_image(pen, self._rng, self.params)

    def read(self, client: int, gel_pos, gel_rot, ignore=()) -> np.ndarray:
        return resize_for_policy(self.read_native(client, gel_pos, gel_rot, ignore))


def plot_sequence(out: str, radius_mm: float = 6.0) -> None:
    """A sphere approaches the gel, presses in deeper, then slides: six native frames in a row."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    client = p.connect(p.DIRECT)
    shape = p.createCollisionShape(p.GEOM_SPHERE, radius=radius_mm * 1e-3, physicsClientId=client)
    sphere = p.createMultiBody(0, shape, physicsClientId=client)
    model = DigitModel(seed=0)
    steps = [(0, 0, -1.0), (0, 0, 0.3), (0, 0, 0.8), (0, 0, 1.5), (3, 1.5, 1.5), (6, 3, 1.0)]  # x, y, depth mm
    fig, axes = plt.subplots(1, len(steps), figsize=(3 * len(steps), 2.6), constrained_layout=True)
    for ax, (x, y, depth) in zip(axes, steps):
        centre = [x * 1e-3, y * 1e-3, (radius_mm - depth) * 1e-3]
        p.resetBasePositionAndOrientation(sphere, centre, [0, 0, 0, 1], physicsClientId=client)
        ax.imshow(model.read_native(client, [0, 0, 0], [0, 0, 0, 1]))
        ax.set_title(f"x {x:g}, y {y:g} mm, depth {depth:g} mm" if depth > 0 else "no contact", fontsize=9)
        ax.axis("off")
    p.disconnect(client)
    fig.suptitle(f"DIGIT model: a {2 * radius_mm:g} mm sphere pressed into the gel, then sliding", fontsize=10)
    fig.savefig(out, dpi=50)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="DIGIT model utilities")
    sub = parser.add_subparsers(dest="command", required=True)
    plot = sub.add_parser("plot", help="save a DIGIT image sequence to a PNG")
    plot.add_argument("--out", default="docs/digit_seq.png")
    args = parser.parse_args(argv)
    plot_sequence(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
