"""The field profile: everything in which the simulated field differs from the controller's
model (config/sim.yaml `field:`, docs/simulator.md "Profiles").

- The sand is a spatial random field of packing z(x, y) around the profile's nominal soil;
  each wheel's forces come from force tables of the perturbed soils (and of the lugged
  wheel's effective radius), interpolated in z: a table the controller never sees.
- The bed's surface undulates: the plane through the four wheel contacts tilts the rover,
  so gravity and the inclinometers see a local slope that differs from the nominal one.
- Each steering axis has a zero offset; steering and drive gears have backlash.
- Each wheel starts in its static rut and digs in: it bulldozes the rut's front wall first.
- The camera's errors (scale, mount, optics, lighting) are described here for
  firmware_sim.camera, which renders them.

Every random element is drawn once per seed from its own stream (SeedSequence([seed, tag]));
the ideal profile never builds any of this.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from rover_hil.config import Config
from rover_hil.lut_cache import load_or_build_table
from rover_hil.physics import kinematics
from rover_hil.physics.lut import RegularGrid, WheelForceTable, outside_load_range
from rover_hil.sections import SoilConfig, Wheel
from rover_hil.sim_sections import FieldWheels, SoilFieldModel, TerrainModel

# Stream tags: each random element of the field has its own, so adding one never shifts
# another's draws.
TAG_PACKING, TAG_TERRAIN, TAG_WHEELS, TAG_CAMERA = 101, 102, 103, 104
# Random Fourier features per Gaussian field (numerical method): enough that a realisation's
# one-point distribution is Gaussian to within a few percent (tests/test_field.py).
N_FEATURES = 256
_HALF_PI = math.pi / 2


def stream(seed: int, tag: int) -> np.random.Generator:
    """The random stream of one field element for one seed."""
    return np.random.default_rng(np.random.SeedSequence([seed, tag]))


class GaussianField:
    """A stationary 2-D Gaussian random field of unit variance and covariance
    exp(-r^2 / (2 L^2)), as a sum of random Fourier features (Rahimi and Recht, 2007):
    z(p) = sqrt(2/n) sum_j cos(k_j . p + phi_j), k_j ~ N(0, I / L^2), phi_j ~ U(0, 2 pi).
    Unbounded, gridless, the same wherever and whenever it is evaluated."""

    def __init__(self, length_m: float, rng: np.random.Generator, n: int = N_FEATURES) -> None:
        if not length_m > 0:
            raise ValueError(f"Gaussian field correlation length: must be > 0 (got {length_m})")
        self.length_m = float(length_m)
        self._k = rng.standard_normal((2, n)) / length_m
        self._kx, self._ky = self._k  # its rows (views), looked up once
        self._phase = rng.uniform(0.0, 2 * math.pi, n)
        self._amp = math.sqrt(2.0 / n)

    def __call__(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        arg = x[..., None] * self._kx + y[..., None] * self._ky + self._phase
        # np.add.reduce is what ndarray.sum calls (its Python wrapper left out): same sum
        return self._amp * np.add.reduce(np.cos(arg), axis=-1)

    def gradient(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """(dz/dx, dz/dy), shape (2, ...) of the inputs."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        s = -self._amp * np.sin(x[..., None] * self._k[0] + y[..., None] * self._k[1] + self._phase)
        return np.stack([(s * self._k[0]).sum(axis=-1), (s * self._k[1]).sum(axis=-1)])


class GaussianFields:
    """Several GaussianFields of as many features, evaluated at the same points in one pass
    (the field's packing and the terrain's two fields under the four wheels, every SYNC: on
    4 points numpy's per-call cost was a third of each field's). Element for element the
    same products, sums and cosines as each field's own call, and each field's features
    summed by the same reduction over a contiguous row of n."""

    def __init__(self, fields: list[GaussianField]) -> None:
        n = {f._phase.size for f in fields}
        if len(n) != 1:
            raise ValueError("Gaussian fields evaluated together need as many features each")
        self._n = n.pop()
        self._kx = np.concatenate([f._kx for f in fields])
        self._ky = np.concatenate([f._ky for f in fields])
        self._phase = np.concatenate([f._phase for f in fields])
        self._amp = np.array([f._amp for f in fields])
        self._by_n: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def __call__(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(N, number of fields): each field's values at the N points (x, y)."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        n = x.size
        # the phases and amplitudes repeated for the N points (cached for the same N): the
        # sums and products on equal shapes skip numpy's broadcasting iterator
        full = self._by_n.get(n)
        if full is None:
            full = np.tile(self._phase, (n, 1)), np.tile(self._amp, (n, 1))
            if n <= 16:
                self._by_n[n] = full
        phase, amp = full
        arg = x[:, None] * self._kx + y[:, None] * self._ky + phase
        cos = np.cos(arg).reshape(n, self._amp.size, self._n)
        return amp * np.add.reduce(cos, axis=-1)


# ----------------------------------------------------------------------------- soil field
def soil_at(soil: SoilConfig, model: SoilFieldModel, z: float) -> SoilConfig:
    """The nominal soil at packing z (sigma units): friction angle shifted, the moduli and
    the density scaled log-linearly (config/sim.yaml field.soil_field)."""
    return dataclasses.replace(
        soil,
        name=f"{soil.name}@z{z:+.2f}",
        friction_angle_deg=soil.friction_angle_deg + model.friction_angle_deg_per_sigma * z,
        kphi=soil.kphi * math.exp(model.kphi_per_sigma * z),
        density_kg_m3=soil.density_kg_m3 * math.exp(model.density_per_sigma * z),
        kx_m=soil.kx_m * math.exp(model.kx_per_sigma * z),
        ky_m=soil.ky_m * math.exp(model.ky_per_sigma * z),
        fit=None,
    )


def packing_levels(model: SoilFieldModel) -> np.ndarray:
    n = int(round(model.table_levels_sigma / model.table_step_sigma))
    return np.arange(-n, n + 1) * model.table_step_sigma


class PackedForceTable:
    """Wheel-force tables of one soil at several packings z, evaluated by linear
    interpolation in z and the trilinear one of rover_hil.physics.lut within each: one
    4-D rover_hil.physics.lut.RegularGrid (one gather of 16 corners). Outside the z range
    the end table holds."""

    def __init__(self, z_levels: np.ndarray, tables: list[WheelForceTable]) -> None:
        z = np.asarray(z_levels, dtype=float)
        if len(z) < 2 or len(tables) != len(z) or not np.all(np.diff(z) > 0):
            raise ValueError("packed table: needs >= 2 increasing, evenly spaced levels")
        shapes = {t.shape for t in tables}
        ranges = {(t.load_lo, t.load_hi) for t in tables}
        if len(shapes) != 1 or len(ranges) != 1:
            raise ValueError("packed table: every level's table must have one grid")
        self.z_levels = z
        self.load_lo, self.load_hi = next(iter(ranges))
        v = np.stack([t.values for t in tables])  # (nz, nW, ns, nb, 4)
        nz, nw, ns, nb, _ = v.shape
        # Axes z, sqrt(W), s, sqrt(|beta|), as the single table's with z in front.
        sq_lo, sq_hi = math.sqrt(self.load_lo), math.sqrt(self.load_hi)
        self._grid = RegularGrid(
            v,
            clip_lo=[z[0], self.load_lo, -1.0, 0.0],
            clip_hi=[z[-1], sq_hi, 1.0, math.sqrt(_HALF_PI)],
            origin=[z[0], sq_lo, -1.0, 0.0],
            steps=[
                (z[-1] - z[0]) / (nz - 1),
                (sq_hi - sq_lo) / (nw - 1),
                2.0 / (ns - 1),
                math.sqrt(_HALF_PI) / (nb - 1),
            ],
            sqrt_axes=slice(1, None, 2),
        )

    @classmethod
    def build(
        cls, soil: SoilConfig, model: SoilFieldModel, wheel: Wheel, gravity_m_s2: float
    ) -> PackedForceTable:
        """One table per packing level (each cached on disk like the controller's)."""
        z = packing_levels(model)
        return cls(
            z, [load_or_build_table(soil_at(soil, model, float(v)), wheel, gravity_m_s2) for v in z]
        )

    def evaluate(self, load_n, slip_ratio, slip_angle_rad, packing) -> tuple[np.ndarray, ...]:
        """(fx, fy, sinkage, torque) for 1-D arrays of equal length (the plant's wheel
        states), with the conventions of WheelForceTable.evaluate."""
        w = np.asarray(load_n, dtype=float)
        b = np.asarray(slip_angle_rad, dtype=float)
        c = np.empty((4, w.size))
        c[0] = packing
        c[1] = w
        c[2] = slip_ratio
        np.abs(b, out=c[3])
        out = self._grid(c)
        outside_load_range(out, w, b, self.load_lo, self.load_hi)
        return out[0], out[1], out[2], out[3]


class FieldForceModel:
    """The plant's force model in the field: the packed table at each wheel's packing, less
    each wheel's dig-in resistance. set_wheels() once per SYNC; the plant calls it on its 4 or
    12 wheel states (wheel order repeated), as any ForceModel."""

    def __init__(self, table: PackedForceTable) -> None:
        self.table = table
        self._z3 = np.zeros(12)
        self._dig3 = np.zeros(12)

    def set_wheels(self, packing: np.ndarray, dig_in_n: np.ndarray) -> None:
        # Wheel order repeated for the plant's 12 states (np.tile's values; a third of its cost)
        z = np.asarray(packing, dtype=float).reshape(-1)
        d = np.asarray(dig_in_n, dtype=float).reshape(-1)
        self._z3 = np.concatenate((z, z, z))
        self._dig3 = np.concatenate((d, d, d))

    def __call__(self, load_n, slip_ratio, slip_angle_rad) -> tuple[np.ndarray, ...]:
        n = len(load_n)
        fx, fy, sink, torque = self.table.evaluate(load_n, slip_ratio, slip_angle_rad, self._z3[:n])
        return fx - self._dig3[:n], fy, sink, torque


def dig_in_wall(
    soil: SoilConfig, wheel: Wheel, sinkage_m: np.ndarray, g: float
) -> tuple[np.ndarray, np.ndarray]:
    """Start-up dig-in of wheels resting at their static sinkage: (resistance [N], contact
    length [m]). The resistance is the Hegedus bulldozing force of the rut's front wall, of
    height = the static sinkage, across the wheel's width: b D1 (c h + D2 rho g h^2 / 2), the
    wheel model's own bulldozing law (model-reference section 3); the contact length is the
    front arc's chord r sin(theta_f)."""
    phi = math.radians(soil.friction_angle_deg)
    xc = math.pi / 4 - phi / 2
    cot = 1.0 / math.tan(xc)
    d1 = cot + math.tan(xc + phi)
    d2 = cot + cot**2 * math.tan(phi)
    h = np.asarray(sinkage_m, dtype=float)
    force = wheel.width_m * d1 * (soil.cohesion_pa * h + d2 * soil.density_kg_m3 * g * h**2 / 2)
    r = wheel.radius_m
    theta_f = np.arccos(np.clip(1.0 - h / r, -1.0, 1.0))
    return force, r * np.sin(theta_f)


# ----------------------------------------------------------------------------- terrain
class Terrain:
    """Height of the bed's surface above the nominal slope plane [m]: undulation plus
    roughness, two Gaussian fields."""

    def __init__(self, model: TerrainModel, rng: np.random.Generator) -> None:
        self.model = model
        self._und = GaussianField(model.undulation_length_m, rng)
        self._rough = GaussianField(model.roughness_length_m, rng)

    @property
    def fields(self) -> list[GaussianField]:
        """(undulation, roughness), for GaussianFields."""
        return [self._und, self._rough]

    def height(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        return self.combine(self._und(x, y), self._rough(x, y))

    def combine(self, undulation: np.ndarray, roughness: np.ndarray) -> np.ndarray:
        """The height from the two fields' values."""
        m = self.model
        return m.undulation_rms_m * undulation + m.roughness_rms_m * roughness

    def plane(
        self, xw: np.ndarray, yw: np.ndarray, h: np.ndarray | None = None
    ) -> tuple[float, float, float, float, float]:
        """Least-squares plane through the surface under the wheels (the chassis rests on
        them): (height at their centroid, dh/dx, dh/dy, centroid x, centroid y); `h`: the
        heights there, when the caller has them."""
        if h is None:
            h = self.height(xw, yw)
        # np.mean's sum (np.add.reduce) divided by the count, without its Python wrapper
        n = len(xw)
        xc, yc = float(np.add.reduce(xw)) / n, float(np.add.reduce(yw)) / n
        a = np.empty((len(xw), 3))  # columns 1, x - xc, y - yc (np.column_stack's matrix)
        a[:, 0] = 1.0
        a[:, 1] = xw - xc
        a[:, 2] = yw - yc
        sol = np.linalg.lstsq(a, h, rcond=None)[0]
        return float(sol[0]), float(sol[1]), float(sol[2]), xc, yc


# ----------------------------------------------------------------------------- drivetrain
class Backlash:
    """Gear play of total width w (the play operator): the output stays where it is until
    the input has moved w/2 past it, then follows. Starts at a seeded point inside the play."""

    def __init__(self, width_rad: float, start: np.ndarray) -> None:
        self.half = 0.5 * float(width_rad)
        self._start = np.asarray(start, dtype=float)  # in [-1, 1]: where in the play it sits
        self.last: list[float] | None = None  # the output, one float per gear

    @property
    def out(self) -> np.ndarray | None:
        return None if self.last is None else np.array(self.last)

    def follow(self, x: list[float]) -> list[float]:
        """The play operator on plain floats (4 gears, 8 calls per SYNC: numpy's per-call cost
        was most of it). Each output is what ndarray.clip(x - w/2, x + w/2) made of it:
        max(out, lo) then min(that, hi) as its loop takes them (NaN kept, the bound on a
        tie, signed zeros included). Returns a new list (the last one is never changed)."""
        half = self.half
        prev = self.last
        if prev is None:
            prev = [xi + d for xi, d in zip(x, (half * self._start).tolist(), strict=True)]
        out = []
        for xi, o in zip(x, prev, strict=True):
            lo, hi = xi - half, xi + half
            if not (o != o or o > lo):
                o = lo
            out.append(o if (o != o or o < hi) else hi)
        self.last = out
        return out

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return np.array(self.follow(np.asarray(x, dtype=float).tolist()))


# ----------------------------------------------------------------------------- camera
@dataclass(frozen=True)
class CameraErrors:
    """What the field camera does differently from the configured one (rendered by
    firmware_sim.camera.CameraRenderer)."""

    scale: float  # true mm per px / configured mm per px
    mount_yaw_rad: float  # image axes rotated from the body axes by this
    psf_sigma_px: float  # the optics' point spread (Gaussian sigma) in true pixels
    defocus_px_per_m: float  # blur circle diameter per metre of height error, true pixels
    vignetting: float
    gain_flicker_sd: float
    contrast_sd: float
    seed: int


def draw_camera_errors(cfg: Config, seed: int) -> tuple[CameraErrors, GaussianField]:
    """This seed's camera (config sim.field.camera) and the bed's texture-contrast field."""
    assert cfg.sim.field is not None
    c = cfg.sim.field.camera
    rng = stream(seed, TAG_CAMERA)
    px_m = cfg.sensors.camera.mm_per_px * 1e-3
    scale = 1.0 + float(rng.normal(0.0, c.scale_error_sd))
    errors = CameraErrors(
        scale=scale,
        mount_yaw_rad=math.radians(float(rng.normal(0.0, c.mount_yaw_sd_deg))),
        # FWHM of a Gaussian = 2 sqrt(2 ln 2) sigma
        psf_sigma_px=c.resolution_mm * 1e-3 / (2 * math.sqrt(2 * math.log(2))) / (px_m * scale),
        defocus_px_per_m=2.0 * c.numerical_aperture / (px_m * scale),
        vignetting=c.vignetting,
        gain_flicker_sd=c.gain_flicker_sd,
        contrast_sd=c.contrast_sd,
        seed=int(rng.integers(1 << 31)),
    )
    return errors, GaussianField(c.contrast_length_m, rng)


def draw_wheel_errors(wheels: FieldWheels, seed: int) -> tuple[np.ndarray, ...]:
    """This seed's steering zero offsets [rad] and where in their backlash the steering
    and drive gears start (in [-1, 1] of half the play)."""
    rng = stream(seed, TAG_WHEELS)
    offsets = np.radians(rng.normal(0.0, wheels.steering_offset_sd_deg, 4))
    return offsets, rng.uniform(-1, 1, 4), rng.uniform(-1, 1, 4)


# ----------------------------------------------------------------------------- all of it
class FieldRig:
    """The field profile's plant-side elements for one run: built from the config and the
    seed; the SimRig calls contact() once per SYNC, drivetrain() every substep and
    attitude() for the inclinometers."""

    def __init__(self, cfg: Config, seed: int, *, slope_rad: float) -> None:
        f = cfg.sim.field
        if f is None:
            raise ValueError("field profile: config sim.field is missing")
        self.cfg = cfg
        self.slope_rad = slope_rad
        g = cfg.rover.environment.gravity_m_s2
        self.g = g
        w = cfg.rover.wheel
        self.wheel = dataclasses.replace(
            w, radius_m=w.radius_m + f.wheels.lug_engagement * w.lug_height_m
        )
        self.rover = dataclasses.replace(cfg.rover, wheel=self.wheel)
        self.packing = GaussianField(f.soil_field.correlation_length_m, stream(seed, TAG_PACKING))
        self.table = PackedForceTable.build(cfg.sim_soil, f.soil_field, self.wheel, g)
        self.force_model = FieldForceModel(self.table)
        self.terrain = Terrain(f.terrain, stream(seed, TAG_TERRAIN))
        # what contact() evaluates under the wheels every SYNC: packing, undulation, roughness
        self._under_wheels = GaussianFields([self.packing, *self.terrain.fields])
        self.steering_offset_rad, steer_start, drive_start = draw_wheel_errors(f.wheels, seed)
        self._offset_list = self.steering_offset_rad.tolist()
        self.steer_play = Backlash(math.radians(f.wheels.steering_backlash_deg), steer_start)
        self.drive_play = Backlash(math.radians(f.wheels.drive_backlash_deg), drive_start)
        self._offsets = kinematics.wheel_offsets_body(cfg.rover.geometry)
        self._travel = np.zeros(4)
        self._dig0: np.ndarray | None = None
        self._dig_len = np.ones(4)
        self.plane = (0.0, 0.0, 0.0, 0.0, 0.0)
        self._v_prev: np.ndarray | None = None
        self.camera, self.contrast = draw_camera_errors(cfg, seed)

    # ------------------------------------------------------------------ per SYNC
    def wheel_positions(self, x: float, y: float, yaw: float) -> tuple[np.ndarray, np.ndarray]:
        r = kinematics.rotation(yaw) @ self._offsets.T
        return x + r[0], y + r[1]

    def contact(self, plant, dt: float) -> None:
        """Soil and surface under the wheels at the plant's pose; advances the wheels'
        travel (for the dig-in) by the last period dt."""
        x, y, yaw = plant.pose()
        xw, yw = self.wheel_positions(x, y, yaw)
        fields = self._under_wheels(xw, yw)
        z = fields[:, 0]
        if self._dig0 is None:
            # The static ruts: sinkage at the wheels' loads at rest, in the local soil.
            loads = plant.normal_loads_n()
            zeros = np.zeros(4)
            sink = self.table.evaluate(loads, zeros, zeros, z)[2]
            self._dig0, self._dig_len = dig_in_wall(self.cfg.sim_soil, self.wheel, sink, self.g)
        else:
            vx, vy = plant.wheel_velocities()
            self._travel += np.hypot(vx, vy) * dt
        n_len = self.cfg.sim.field.wheels.dig_in_contact_lengths
        dig = (
            self._dig0 * np.exp(-self._travel / (n_len * self._dig_len))
            if n_len > 0
            else np.zeros(4)
        )
        self.force_model.set_wheels(z, dig)
        self.plane = self.terrain.plane(xw, yw, self.terrain.combine(fields[:, 1], fields[:, 2]))
        plant.set_surface_gradient(self.plane[1], self.plane[2])

    def drivetrain(
        self, steering_rad: np.ndarray, wheel_angle_rad: np.ndarray, wheel_rate_rad_s: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Motor-side steering angles, wheel angles and rates (what the encoders read) to
        what the wheels do: steering through its play plus the zero offset; a wheel turns
        at its motor's rate while its gear is engaged (its play taken up) and stands while
        the motor moves inside the play (at the start, at every reversal)."""
        # On plain floats (4 per substep): the same + and the same choices as the array
        # expressions (steered + offset; the rate where the gear's output moved, else 0.0).
        steered = self.steer_play.follow(steering_rad.tolist())
        delta = np.array([a + b for a, b in zip(steered, self._offset_list, strict=True)])
        prev = self.drive_play.last  # follow() makes a new list, never changes this one
        out = self.drive_play.follow(wheel_angle_rad.tolist())
        if prev is None:
            return delta, np.zeros(4)
        rates = wheel_rate_rad_s.tolist()
        return delta, np.array(
            [r if o != p else 0.0 for r, o, p in zip(rates, out, prev, strict=True)]
        )

    def attitude(self, plant, dt: float) -> tuple[float, float]:
        """(roll, pitch) [rad] an accelerometer-based inclinometer reads: the direction of
        the specific force (acceleration less gravity) in the body frame, on the local
        plane under the wheels."""
        _, hx, hy, _, _ = self.plane
        ts = self.slope_rad
        # Gravity (unit) along the local plane's x and y (slope frame), first order in (hx, hy).
        gx = -math.cos(ts) * hx / math.sqrt(1 + hx * hx)
        gy = -(math.sin(ts) + math.cos(ts) * hy) / math.sqrt(1 + hy * hy)
        v = plant.body_velocity_world()
        # the acceleration as Python floats (IEEE doubles like numpy's scalars, read once)
        a0, a1 = (0.0, 0.0) if self._v_prev is None else ((v - self._v_prev) / dt).tolist()
        self._v_prev = v
        _, _, yaw = plant.pose()
        c, s = math.cos(yaw), math.sin(yaw)
        g = self.g
        fx = c * (a0 / g - gx) + s * (a1 / g - gy)
        fy = -s * (a0 / g - gx) + c * (a1 / g - gy)
        clip = lambda v: min(max(v, -1.0), 1.0)  # noqa: E731
        return math.asin(clip(fy)), math.asin(clip(fx))

    def camera_conditions(self, x: float, y: float) -> tuple[float, float]:
        """(texture contrast factor, height error [m] under the camera) at the camera's
        ground point: the bed's contrast field and the surface's distance from the plane the
        chassis rests on (the camera's focus)."""
        h0, hx, hy, xc, yc = self.plane
        dh = float(self.terrain.height(x, y)) - (h0 + hx * (x - xc) + hy * (y - yc))
        contrast = max(
            0.0, 1.0 + self.cfg.sim.field.camera.contrast_sd * float(self.contrast(x, y))
        )
        return contrast, dh
