"""AnySkin simulator: a magnetised elastomer made of point dipoles above five magnetometers.

Physics in three steps, read top to bottom:
1. `dipole_field`: the exact point-dipole field, summed (Biot-Savart for magnetised matter).
2. `displacements`: how contacts deform the elastomer - a smooth indentation that saturates at a
   fraction of the thickness, an incompressible radial outflow, and a shear displacement, all
   growing linearly from the bonded base to the free surface; contacts superpose.
3. `SkinModel.read`: move the dipoles, sum their field at the five chips, add Earth's field, then
   the readout chain of an MLX90393 (chip rotation, white noise, random-walk drift, quantisation,
   saturation).

Frames. The pad frame has its origin at the centre chip's sensing element, +x toward the `right`
chip, +y toward the `up` chip, +z out of the board through the skin. The skin lies on the board
from z = gap to z = gap + thickness. Contact forces are those the object exerts on the pad: the
normal force pushes INTO the pad (the surface moves toward -z), shear moves the surface along it.

In a pinch grasp the pad's normal force is the grip force in every phase; what changes when the
held object touches the world is the shear and where on the pad the force sits. So shear enters
the model as its own displacement field, as clearly as pressure does.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np

from schema import SKIN_CHIPS, SKIN_DIM

MU0_OVER_4PI = 1e-7  # T m / A


def dipole_field(moments: np.ndarray, positions: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Field (P, 3) in tesla at `points` (P, 3) m of dipoles `moments` (N, 3) A m^2 at `positions` (N, 3) m.

    B = mu0 / (4 pi) * sum_j [3 (m_j . r_hat) r_hat - m_j] / r^3, r = point - position_j.
    """
    moments, positions, points = (np.asarray(a, dtype=float) for a in (moments, positions, points))
    for name, a in (("moments", moments), ("positions", positions), ("points", points)):
        if a.ndim != 2 or a.shape[1] != 3:
            raise ValueError(f"{name} must have shape (N, 3), got {a.shape}")
    if len(moments) != len(positions):
        raise ValueError(f"{len(moments)} moments but {len(positions)} positions")
    r = points[:, None, :] - positions[None, :, :]
    if np.any(np.einsum("pnk,pnk->pn", r, r) == 0.0):
        raise ValueError("a field point coincides with a dipole (the field is singular there)")
    return _dipole_field(moments, positions, points)


def _dipole_field(moments: np.ndarray, positions: np.ndarray, points: np.ndarray) -> np.ndarray:
    """dipole_field without the input checks, for the skin's hot loop (dipoles never reach the chips)."""
    # component form on (P, N) arrays: several times faster than (P, N, 3) einsums at this size
    rx, ry, rz = (points[:, k : k + 1] - positions[:, k] for k in range(3))
    inv_r2 = 1.0 / (rx * rx + ry * ry + rz * rz)
    inv_r3 = inv_r2 * np.sqrt(inv_r2)
    a = 3.0 * (rx * moments[:, 0] + ry * moments[:, 1] + rz * moments[:, 2]) * inv_r2 * inv_r3
    b = np.stack([(a * rx).sum(1), (a * ry).sum(1), (a * rz).sum(1)], 1) - inv_r3 @ moments
    return MU0_OVER_4PI * b


@dataclass(frozen=True)
class SkinParams:
    """Every number of the model, with its unit. Defaults follow REFERENCE section 5."""

    # board: five MLX90393 in a plus, data order schema.SKIN_CHIPS
    chip_pitch_mm: float = 7.0
    chip_rot_deg: tuple[float, ...] = (0.0, 0.0, 270.0, 90.0, 180.0)  # each chip's x axis in the pad frame
    # skin: a square slab of magnetised silicone, modelled as a grid of dipoles
    side_mm: float = 20.0
    thickness_mm: float = 2.5
    gap_mm: float = 1.5  # sensing element to the skin's underside (package, cover); also keeps grid ripple < noise
    pitch_mm: float = 1.25  # dipole grid pitch in the plane (keep below the chip-to-layer distance)
    layers: int = 2  # dipole layers through the thickness (midpoint rule)
    br_t: float = 0.025  # effective remanence of the loaded silicone, magnetised along +z
    # mechanics (per contact point)
    k_normal_n_per_mm: float = 5.0  # indentation stiffness of a small contact
    k_shear_n_per_mm: float = 2.5  # surface shear stiffness (~ k_normal / 2)
    contact_radius_mm: float = 1.0  # footprint sigma = contact radius + (this skin's) thickness
    max_indent_frac: float = 0.6  # one contact's indentation saturates at this fraction of the thickness
    max_total_indent_frac: float = 0.8  # overlapping contacts' indentations sum to at most this fraction
    max_shear_frac: float = 0.6  # surface shear displacement saturates at this fraction of the thickness
    # readout
    earth_ut: tuple[float, float, float] = (0.0, 20.0, -45.0)  # world frame, ~50 uT (mid latitude)
    noise_xy_ut: float = 1.5  # white noise RMS per reading
    noise_z_ut: float = 2.5
    drift_ut_per_sqrt_s: float = 0.5  # random-walk drift per axis
    lsb_xy_ut: float = 0.200
    lsb_z_ut: float = 0.323
    range_xy_ut: float = 6500.0
    range_z_ut: float = 10600.0
    # a replaced skin (instance >= 1): uniform variation within these bounds
    var_br_frac: float = 0.20
    var_thickness_frac: float = 0.10
    var_offset_mm: float = 0.5
    var_rot_deg: float = 5.0
    var_texture_frac: float = 0.05  # per-dipole magnetisation spread (particle clumping)


def chip_positions_mm(p: SkinParams) -> np.ndarray:
    """(5, 3) sensing-element positions in the pad frame, in schema.SKIN_CHIPS order."""
    offsets = {"centre": (0, 0), "left": (-1, 0), "right": (1, 0), "up": (0, 1), "down": (0, -1)}
    return np.array([[offsets[c][0] * p.chip_pitch_mm, offsets[c][1] * p.chip_pitch_mm, 0.0] for c in SKIN_CHIPS])


def chip_frames(p: SkinParams) -> np.ndarray:
    """(5, 3, 3) rotations pad -> chip: row 0 is the chip's x axis, row 1 its y axis, row 2 = +z."""
    a = np.deg2rad(np.asarray(p.chip_rot_deg, dtype=float))
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, s, z], -1), np.stack([-s, c, z], -1), np.stack([z, z, o], -1)], 1)


def skin_dipoles(p: SkinParams, instance: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Rest positions (N, 3) mm, depth fraction zeta (N,) (0 bonded base .. 1 surface), moments (N, 3) A m^2,
    and the thickness in mm. Instance 0 is the nominal skin; instance k >= 1 a replacement drawn with seed k."""
    br, h, off, rot, texture = p.br_t, p.thickness_mm, np.zeros(2), 0.0, None
    n_side = int(round(p.side_mm / p.pitch_mm))
    if abs(n_side * p.pitch_mm - p.side_mm) > 1e-9 or p.layers < 1:
        raise ValueError(f"side_mm {p.side_mm} must be a whole number of pitch_mm {p.pitch_mm}, layers >= 1")
    n = n_side * n_side * p.layers
    if instance:
        rng = np.random.default_rng(instance)
        br *= 1 + rng.uniform(-p.var_br_frac, p.var_br_frac)
        h *= 1 + rng.uniform(-p.var_thickness_frac, p.var_thickness_frac)
        off = rng.uniform(-p.var_offset_mm, p.var_offset_mm, 2)
        rot = np.deg2rad(rng.uniform(-p.var_rot_deg, p.var_rot_deg))
        texture = 1 + p.var_texture_frac * rng.standard_normal(n)
    u = (np.arange(n_side) + 0.5) * p.pitch_mm - p.side_mm / 2  # cell centres, symmetric about 0
    zeta = (np.arange(p.layers) + 0.5) / p.layers
    gx, gy, gz = np.meshgrid(u, u, zeta, indexing="ij")
    gx, gy, zeta = gx.ravel(), gy.ravel(), gz.ravel()
    c, s = np.cos(rot), np.sin(rot)
    pos = np.stack([c * gx - s * gy + off[0], s * gx + c * gy + off[1], p.gap_mm + zeta * h], 1)
    dv_m3 = (p.pitch_mm * 1e-3) ** 2 * (h * 1e-3 / p.layers)
    m = np.full(n, br / (4e-7 * np.pi) * dv_m3) * (1.0 if texture is None else texture)
    moments = np.zeros((n, 3))
    moments[:, 2] = m
    return pos, zeta, moments, h


def displacements(contacts: np.ndarray, rest_xy: np.ndarray, zeta: np.ndarray, h: float, p: SkinParams) -> np.ndarray:
    """(N, 3) mm displacement of each dipole from contacts (K, 5) [x_mm, y_mm, normal_N, shear_x_N, shear_y_N].

    Surface fields, summed over contacts k with footprint g_k = exp(-r_k^2 / 2 sigma^2):
      indentation W = cap(sum_k d_k g_k), d_k = W_1 tanh(F_n,k / (k_n W_1))
      outflow     u = -kappa grad W        (the material squeezed out of the dent flows outward)
      shear       U = sum_k F_t,k / k_t g_k, its magnitude saturating smoothly at U_max
    Each dent keeps its shape and saturates in depth at W_1, so a chip's reading is monotone in force;
    cap(W) = W / (1 + (W/W_max)^8)^(1/8), W_max > W_1, stops overlapping dents summing past W_max.
    kappa balances volume: the depth-averaged outflow through r = sigma of one Gaussian dent equals
    the dented volume inside r = sigma, kappa = 2 (e^(1/2) - 1) sigma^2 / h. Every displacement
    scales with zeta, from 0 at the bonded base to 1 at the surface.
    """
    sigma2 = (p.contact_radius_mm + h) ** 2
    dx = rest_xy[:, 0] - contacts[:, 0:1]  # (K, N)
    dy = rest_xy[:, 1] - contacts[:, 1:2]
    g = np.exp((dx * dx + dy * dy) * (-0.5 / sigma2))
    w_1, w_max = p.max_indent_frac * h, p.max_total_indent_frac * h
    depth = w_1 * np.tanh(contacts[:, 2] / (p.k_normal_n_per_mm * w_1))
    wk = depth[:, None] * g
    w = wk.sum(0)
    q = (w / w_max) ** 8
    w_capped = w * (1 + q) ** -0.125
    kappa = 2 * (np.exp(0.5) - 1) * sigma2 / h
    outflow = kappa / sigma2 * (1 + q) ** -1.125  # -kappa d cap / dW, times grad of sum d_k g_k
    ux = (contacts[:, 3] / p.k_shear_n_per_mm) @ g
    uy = (contacts[:, 4] / p.k_shear_n_per_mm) @ g
    u = np.sqrt(ux * ux + uy * uy)
    u_max = p.max_shear_frac * h
    shrink = np.divide(u_max * np.tanh(u / u_max), u, out=np.ones_like(u), where=u > 0)
    return zeta[:, None] * np.stack(
        [shrink * ux + outflow * (wk * dx).sum(0), shrink * uy + outflow * (wk * dy).sum(0), -w_capped], 1
    )


def _check_contacts(contacts) -> np.ndarray:
    c = np.asarray(contacts, dtype=float)
    if c.size == 0:
        return np.zeros((0, 5))
    if c.ndim != 2 or c.shape[1] != 5:
        raise ValueError(f"contacts must have shape (N, 5) [x_mm, y_mm, normal_N, shear_x_N, shear_y_N], got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError("contacts contain NaN or inf")
    if np.any(c[:, 2] < 0):
        raise ValueError(f"normal force must be >= 0 (pushing into the pad), got min {c[:, 2].min():.3g} N")
    return c


class SkinModel:
    """One AnySkin on one finger. `read` returns 15 float32 microtesla, schema.SKIN_CHIPS x (x, y, z),
    each chip's x/y in its mounted rotation.

    instance: 0 = nominal skin, k >= 1 = a replacement skin (seeded). noise=False gives the ideal,
    deterministic field (no white noise, drift or quantisation; saturation still applies).
    """

    def __init__(self, instance: int = 0, noise: bool = True, seed: int = 0, params: SkinParams | None = None):
        if int(instance) != instance or instance < 0:
            raise ValueError(f"instance must be an integer >= 0, got {instance!r}")
        self.params = p = params or SkinParams()
        self.instance, self.noise = int(instance), bool(noise)
        self._pos, self._zeta, self._moments, self._h = skin_dipoles(p, self.instance)
        self._chips_m = chip_positions_mm(p) * 1e-3
        self._frames = chip_frames(p)
        self._rest_t = dipole_field(self._moments, self._pos * 1e-3, self._chips_m)  # (5, 3) pad frame
        self._earth_t = np.asarray(p.earth_ut, dtype=float) * 1e-6
        self._noise_ut = np.tile([p.noise_xy_ut, p.noise_xy_ut, p.noise_z_ut], len(SKIN_CHIPS))
        self._lsb_ut = np.tile([p.lsb_xy_ut, p.lsb_xy_ut, p.lsb_z_ut], len(SKIN_CHIPS))
        self._range_ut = np.tile([p.range_xy_ut, p.range_xy_ut, p.range_z_ut], len(SKIN_CHIPS))
        self.reset(seed)

    def reset(self, seed: int = 0) -> None:
        """Restart noise and drift for a new episode (t counts from 0 again); same seed, same sequence."""
        self._rng = np.random.default_rng(seed)
        self._drift_ut = np.zeros(SKIN_DIM)
        self._t = 0.0

    def field_t(self, contacts, finger_rot=None) -> np.ndarray:
        """(5, 3) true field in tesla at each chip, in the pad frame (skin + Earth), before the readout."""
        c = _check_contacts(contacts)
        if len(c):
            moved = self._pos + displacements(c, self._pos[:, :2], self._zeta, self._h, self.params)
            b = _dipole_field(self._moments, moved * 1e-3, self._chips_m)
        else:
            b = self._rest_t
        rot = np.eye(3) if finger_rot is None else np.asarray(finger_rot, dtype=float)
        if rot.shape != (3, 3):
            raise ValueError(f"finger_rot must be a 3x3 rotation matrix (world -> pad), got shape {rot.shape}")
        return b + rot @ self._earth_t

    def read(self, contacts, finger_rot=None, t: float | None = None) -> np.ndarray:
        """(15,) float32 uT. contacts (N, 5) in the pad frame; finger_rot world -> pad; t seconds since
        reset advances the drift (t=None holds it; noise=False has none)."""
        b = self.field_t(contacts, finger_rot)
        ut = np.einsum("cij,cj->ci", self._frames, b).ravel() * 1e6
        if self.noise:
            if t is not None:
                if t < self._t:
                    raise ValueError(f"t went backwards ({t} s after {self._t} s); call reset() for a new episode")
                step = self.params.drift_ut_per_sqrt_s * np.sqrt(t - self._t)
                self._drift_ut += step * self._rng.standard_normal(SKIN_DIM)
                self._t = float(t)
            ut = ut + self._drift_ut + self._noise_ut * self._rng.standard_normal(SKIN_DIM)
            ut = np.round(ut / self._lsb_ut) * self._lsb_ut
        return np.clip(ut, -self._range_ut, self._range_ut).astype(np.float32)


def plot_response_map(out: str, force_n: float = 1.0, shear_n: float = 1.0, half_mm: float = 12.0, n: int = 41) -> None:
    """Each chip's change as a press (row 1: Bz, row 2: in-plane) and then a +x shear on that press
    (row 3: |dB|) is swept across the pad."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    model = SkinModel(noise=False)
    rest = model.read(np.zeros((0, 5))).reshape(-1, 3)
    xs = np.linspace(-half_mm, half_mm, n)
    press, shear = np.zeros((n, n, len(SKIN_CHIPS), 3)), np.zeros((n, n, len(SKIN_CHIPS), 3))
    for i, y in enumerate(xs):
        for j, x in enumerate(xs):
            pressed = model.read([[x, y, force_n, 0, 0]]).reshape(-1, 3)
            press[i, j] = pressed - rest
            shear[i, j] = model.read([[x, y, force_n, shear_n, 0]]).reshape(-1, 3) - pressed
    rows = [
        (press[..., 2], f"dBz, {force_n:g} N press (uT)"),
        (np.hypot(press[..., 0], press[..., 1]), "|dBxy|, same press (uT)"),
        (np.linalg.norm(shear, axis=-1), f"|dB|, +{shear_n:g} N x-shear on it (uT)"),
    ]
    chips = chip_positions_mm(model.params)
    fig, axes = plt.subplots(3, len(SKIN_CHIPS), figsize=(13, 8), constrained_layout=True)
    for r, (maps, label) in enumerate(rows):
        lim = np.abs(maps).max()
        for c, name in enumerate(SKIN_CHIPS):
            ax = axes[r, c]
            cmap = "RdBu_r" if r == 0 else "viridis"
            im = ax.imshow(maps[..., c], origin="lower", extent=(-half_mm, half_mm, -half_mm, half_mm), cmap=cmap,
                           vmin=-lim if r == 0 else 0, vmax=lim)
            ax.plot(chips[:, 0], chips[:, 1], "k+", ms=6)
            ax.plot(*chips[c, :2], "wo", mfc="none", ms=9)
            ax.set_xticks([-10, 0, 10])
            ax.set_yticks([-10, 0, 10])
            if r == 0:
                ax.set_title(name)
        fig.colorbar(im, ax=axes[r, :], shrink=0.9, label=label)
    fig.suptitle("AnySkin model: chip response vs contact position (pad frame, mm; + = chips, o = this chip)")
    fig.savefig(out, dpi=70)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="AnySkin model utilities")
    sub = parser.add_subparsers(dest="command", required=True)
    plot = sub.add_parser("plot", help="save the response map of every chip to a PNG")
    plot.add_argument("--out", default="docs/skin_map.png")
    plot.add_argument("--force", type=float, default=1.0, help="press force, N")
    plot.add_argument("--shear", type=float, default=1.0, help="shear added on the press, N")
    args = parser.parse_args(argv)
    plot_response_map(args.out, args.force, args.shear)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
