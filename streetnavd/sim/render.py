"""Down-looking camera renderer: the synthetic city as a real camera would see it from a true pose.

Every pixel's ray is intersected with the 2.5-D city (orthophoto + height map), so a roof 15 m up
appears where a pinhole camera would see it (parallax), walls occlude what is behind them, and
tilt by roll and pitch shows as perspective, not as a shifted flat picture. The ray/height-field
intersection marches horizontal planes from the highest surface in view down to the ground, then
refines the bracket by bisection.

Photometric effects of a real sensor follow: slow exposure (gain and offset) wander, vignetting,
shot and read noise, optional motion blur; lens distortion comes from the camera model's rays.

A rolling shutter (``row_poses``): each image row is seen from the pose the vehicle had when that
row was exposed, so a camera turning during the readout shears and bends straight lines.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from streetnavd.core.geometry import R_BODY_FROM_CAM, CameraModel, Pose, rotations_ned_from_body
from streetnavd.sim.city import World


@dataclass(frozen=True)
class SensorEffects:
    """Photometric model of the camera. ``SensorEffects.none()`` gives clean frames for geometry tests."""

    read_noise_dn: float = 2.0
    shot_noise_gain: float = 0.04  # variance per DN of signal
    exposure_wander: float = 0.08  # std of the slow relative gain wander
    exposure_tau_s: float = 8.0
    offset_wander_dn: float = 4.0
    vignetting: float = 0.12  # relative fall-off at the image corner
    exposure_time_s: float = 0.004  # for motion blur
    motion_blur: bool = False
    #: Motion blur also from the camera turning during the exposure (the attitude rates given to
    #: :meth:`Renderer.render`): the flow at the image centre, so uniform over the frame (a yaw
    #: rate's blur, zero at the centre, is left out: 0.4 px at the corner at 30 deg/s).
    rotation_blur: bool = False

    @classmethod
    def none(cls) -> SensorEffects:
        return cls(read_noise_dn=0.0, shot_noise_gain=0.0, exposure_wander=0.0, offset_wander_dn=0.0,
                   vignetting=0.0, motion_blur=False)


class Renderer:
    """Renders grey frames of ``world`` through ``camera``; deterministic per ``seed`` and call order."""

    #: Vertical spacing of the planes marched before bisection (m): a ray 25 deg off nadir moves
    #: under a metre sideways between two planes, so nothing thicker than that is stepped over.
    PLANE_STEP_M = 2.0
    BISECTIONS = 3
    COARSE_MARCH = True
    WALL_TOLERANCE_M = 0.35

    def __init__(self, world: World, camera: CameraModel, effects: SensorEffects | None = None, seed: int = 0,
                 terrain=None):
        self.world = world
        self.camera = camera
        #: Ground relief (streetnavd.sim.terrain.TerrainField) or None for flat ground: the camera
        #: is put at its height above the ground under the nadir.
        self.terrain = terrain
        self.effects = SensorEffects() if effects is None else effects
        self.rng = np.random.default_rng(seed)
        self._rays = np.ascontiguousarray(camera.pixel_rays_cam(), dtype=np.float32)
        self._ray_components = tuple(np.ascontiguousarray(self._rays[..., i]) for i in range(3))  # rolling shutter
        h, w = camera.height_px, camera.width_px
        uu, vv = np.meshgrid(np.arange(w), np.arange(h))
        rr2 = ((uu - camera.cx_px) ** 2 + (vv - camera.cy_px) ** 2) / (camera.cx_px**2 + camera.cy_px**2)
        self._vignette = (1.0 - self.effects.vignetting * rr2).astype(np.float32)
        self._height = world.height_dm
        # Coarse block maxima of the height map bound the march from above.
        self._block_px = 64
        hb, wb = (self._height.shape[0] // self._block_px), (self._height.shape[1] // self._block_px)
        b = self._block_px
        blocks = self._height[: hb * b, : wb * b].reshape(hb, b, wb, b)
        self._block_max_m = blocks.max(axis=(1, 3)).astype(np.float32) / 10.0
        # Sensor noise is drawn from a bank of pre-generated fields at a random offset each frame:
        # numpy's normal generator costs more than the rest of the frame at this size.
        pad = 32
        self._noise_bank = self.rng.standard_normal((6, h + pad, w + pad), dtype=np.float32)
        self._gain = 0.0
        self._offset = 0.0
        self._last_t: float | None = None

    # ---- geometry -------------------------------------------------------------------------------

    def surface_points(self, pose: Pose, row_poses: np.ndarray | None = None,
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Where each pixel's ray meets the city: (col0, row0, height_m, is_wall) in level-0 raster pixels.

        ``row_poses`` (H, 6: north, east, down, roll, pitch, yaw per image row): a rolling shutter,
        each row's rays from its own pose; ``pose`` then only places the relief (its nadir's ground)."""
        raster = self.world.raster
        grid = (self.camera.height_px, self.camera.width_px)
        if row_poses is None:
            d_n, d_e, dz = cv2.split(cv2.transform(self._rays, pose.r_ned_from_cam().astype(np.float32)))
        else:
            r_cam = (rotations_ned_from_body(row_poses[:, 3:6]) @ R_BODY_FROM_CAM).astype(np.float32)
            # Each row's rotation applied to its rays, component by component (einsum took 4 ms a frame).
            rx, ry, rz = self._ray_components
            d_n, d_e, dz = (r_cam[:, i, 0, None] * rx + r_cam[:, i, 1, None] * ry + r_cam[:, i, 2, None] * rz
                            for i in range(3))
        if float(dz.min()) <= 1e-6:
            raise ValueError("camera sees the horizon: down-looking renderer needs every ray below it")
        # Point on the plane at height z: X(z) = C + d_xy * (alt - z) / d_z, in raster pixels:
        # col(z) = col_ground - a_col * z with col_ground = col(C) + a_col * alt (same for rows).
        a_col = cv2.divide(d_e, dz, scale=1.0 / raster.gsd_m_px)
        a_row = cv2.divide(d_n, dz, scale=-1.0 / raster.gsd_m_px)
        if row_poses is None:
            alt_m = float(-pose.down_m)
            c0, r0 = raster.to_pixel(pose.north_m, pose.east_m)
            col_ground = cv2.scaleAdd(a_col, alt_m, np.full(grid, c0, np.float32))
            row_ground = cv2.scaleAdd(a_row, alt_m, np.full(grid, r0, np.float32))
        else:
            c0, r0 = raster.to_pixel(row_poses[:, 0], row_poses[:, 1])
            alt = (-row_poses[:, 2]).astype(np.float32)[:, None]
            col_ground = (a_col * alt + c0.astype(np.float32)[:, None]).astype(np.float32)
            row_ground = (a_row * alt + r0.astype(np.float32)[:, None]).astype(np.float32)
        if self.terrain is not None:
            col_ground, row_ground = self._on_relief(pose, a_col, a_row, col_ground, row_ground)
        top_m = self._max_height_in_view(col_ground, row_ground, a_col, a_row, every_row=row_poses is not None)
        if top_m <= 0.05:
            return col_ground, row_ground, np.zeros(grid, np.float32), np.zeros(grid, bool)
        if min(grid) < 64 or not self.COARSE_MARCH:
            z_hit, is_wall = self._march(a_col, a_row, col_ground, row_ground, top_m)
            cols = cv2.subtract(col_ground, cv2.multiply(a_col, z_hit))
            rows = cv2.subtract(row_ground, cv2.multiply(a_row, z_hit))
            return cols, rows, z_hit, is_wall
        return self._coarse_march_then_refine(a_col, a_row, col_ground, row_ground, top_m)

    #: Samples per image side of the relief under the footprint (it is smooth: hills of ~150 m).
    RELIEF_GRID = 9
    #: With steps in the ground (sim --terrain-relief-m): samples finer than a step's 2 m width at
    #: 100 m, and a second fixed-point step (slopes of 10-60 % leave more than a few percent).
    RELIEF_GRID_STEPS = 33

    def _on_relief(self, pose: Pose, a_col, a_row, col_ground, row_ground) -> tuple[np.ndarray, np.ndarray]:
        """Move each ray's ground point onto the relief (``pose`` is already at its height above
        the ground under the nadir): where the ground is ``dh`` higher than under the nadir the
        ray meets it ``dh`` earlier, so a footprint on a slope is seen as a slope, not as a flat
        ground at the nadir's height. One fixed-point step on a smooth relief: the slope is a few
        percent, so the step left is a few percent of ``dh``; two where the ground has steps."""
        raster = self.world.raster
        steps = bool(getattr(self.terrain, "has_steps", False))
        g = self.RELIEF_GRID_STEPS if steps else self.RELIEF_GRID
        h, w = col_ground.shape
        cols, rows = col_ground, row_ground
        h0 = self.terrain.height_m(pose.north_m, pose.east_m)
        for _ in range(2 if steps else 1):
            # Both coordinates in one resize (two channels: each the same sums as on its own).
            cs, rs = cv2.split(cv2.resize(cv2.merge((cols, rows)), (g, g), interpolation=cv2.INTER_AREA))
            north, east = raster.to_ned(cs, rs)
            dh = self.terrain.height_m(north, east) - h0
            dh = np.broadcast_to(np.asarray(dh, np.float32), (g, g)).copy()
            dh_px = cv2.resize(dh, (w, h), interpolation=cv2.INTER_LINEAR)
            cols = cv2.subtract(col_ground, cv2.multiply(a_col, dh_px))
            rows = cv2.subtract(row_ground, cv2.multiply(a_row, dh_px))
        return cols, rows

    def _sample_dm(self, a_col, a_row, col_ground, row_ground, z_m) -> np.ndarray:
        """Height map (decimetres) where each ray crosses the plane at height ``z_m`` (scalar or per pixel)."""
        return self._sample_dm_at(a_col, a_row, col_ground, row_ground, z_m)[0]

    def _sample_dm_at(self, a_col, a_row, col_ground, row_ground, z_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_sample_dm` and the raster (cols, rows) it sampled at."""
        if np.isscalar(z_m):
            cols = cv2.scaleAdd(a_col, -float(z_m), col_ground)
            rows = cv2.scaleAdd(a_row, -float(z_m), row_ground)
        else:
            cols = cv2.subtract(col_ground, cv2.multiply(a_col, z_m))
            rows = cv2.subtract(row_ground, cv2.multiply(a_row, z_m))
        dm = cv2.remap(self._height, cols, rows, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return dm, cols, rows

    def _march(self, a_col, a_row, col_ground, row_ground, top_m: float) -> tuple[np.ndarray, np.ndarray]:
        """First surface along each ray: plane march top-down, then bisection of the bracket."""
        grid = a_col.shape
        rays = (a_col, a_row, col_ground, row_ground)
        # March planes top-down. A plane under the surface marks the pixel with its height; the
        # highest mark is the first crossing, bracketing the hit in [lo, lo + step).
        step_dm = round(self.PLANE_STEP_M * 10)
        lo_dm = np.zeros(grid, np.uint8)
        z_dm = min(255, round(top_m * 10))
        lowest_dm = z_dm
        while z_dm > 0:
            # z_dm where the height map reaches the plane (>= z_dm: > z_dm - 1 in whole dm), else 0.
            hit = cv2.threshold(self._sample_dm(*rays, z_dm / 10.0), z_dm - 1, z_dm, cv2.THRESH_BINARY)[1]
            cv2.max(lo_dm, hit, dst=lo_dm)
            lowest_dm = z_dm
            z_dm -= step_dm
        lo_dm_f = lo_dm.astype(np.float32)
        lo = lo_dm_f * np.float32(0.1)
        hi = np.minimum(lo + np.float32(step_dm / 10.0), np.float32(top_m + 0.01))
        cv2.copyTo(np.full(grid, lowest_dm / 10.0, np.float32), cv2.compare(lo_dm, 0, cv2.CMP_EQ), hi)
        for _ in range(self.BISECTIONS):
            mid = cv2.addWeighted(lo, 0.5, hi, 0.5, 0.0)
            inside = cv2.compare(self._sample_dm(*rays, mid).astype(np.float32), cv2.multiply(mid, 10.0), cv2.CMP_GE)
            cv2.copyTo(mid, inside, lo)
            cv2.copyTo(mid, cv2.bitwise_not(inside), hi)
        # The surface under the bracket: a roof/ground/canopy top if its height is inside the
        # bracket, otherwise the ray went in through a wall.
        surf = cv2.multiply(self._sample_dm(*rays, lo).astype(np.float32), 0.1)
        on_top = cv2.compare(surf, cv2.add(hi, 0.05), cv2.CMP_LE)
        z_hit = lo.copy()
        cv2.copyTo(surf, on_top, z_hit)
        deep = cv2.compare(cv2.subtract(surf, lo), self.WALL_TOLERANCE_M, cv2.CMP_GT)
        is_wall = cv2.bitwise_and(cv2.bitwise_not(on_top), deep) > 0
        return z_hit, is_wall

    def _coarse_march_then_refine(self, a_col, a_row, col_ground, row_ground, top_m: float):
        """March every other pixel, then give each pixel the highest neighbouring surface that its own
        ray really meets (higher surfaces occlude lower ones), else the lowest, else a wall.

        A quarter of the march work; exact wherever a surface is at least two pixels wide. Returns
        (cols, rows, z_hit, is_wall) as :meth:`surface_points` (the raster point of each pixel's
        hit is the one its test sampled).
        """
        h, w = a_col.shape
        sub = tuple(np.ascontiguousarray(x[::2, ::2]) for x in (a_col, a_row, col_ground, row_ground))
        z_sub, wall_sub = self._march(*sub, top_m)
        kernel = np.ones((2, 2), np.uint8)
        anchor = (0, 0)  # neighbourhood of sub-pixel (a, b): (a..a+1, b..b+1), covering full pixels 2a..2a+2
        z_max = cv2.dilate(z_sub, kernel, anchor=anchor, borderType=cv2.BORDER_REPLICATE)
        z_min = cv2.erode(z_sub, kernel, anchor=anchor, borderType=cv2.BORDER_REPLICATE)
        walls = cv2.dilate(wall_sub.view(np.uint8), kernel, anchor=anchor, borderType=cv2.BORDER_REPLICATE)

        def up(x: np.ndarray) -> np.ndarray:
            return cv2.resize(x, (2 * x.shape[1], 2 * x.shape[0]), interpolation=cv2.INTER_NEAREST)[:h, :w]

        z_max, z_min, walls = up(z_max), up(z_min), up(walls)
        rays = (a_col, a_row, col_ground, row_ground)
        tol = self.WALL_TOLERANCE_M

        def meets(z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            dm, cols, rows = self._sample_dm_at(*rays, z)
            surf = cv2.multiply(dm.astype(np.float32), 0.1)
            return cv2.compare(cv2.absdiff(surf, z), tol, cv2.CMP_LE), cols, rows

        ok_max, cols, rows = meets(z_max)
        ok_min, cols_min, rows_min = meets(z_min)
        # The hit: the highest surface where its ray meets it, else the lowest (and its raster point).
        z_hit = z_min.copy()
        cv2.copyTo(z_max, ok_max, z_hit)
        cv2.copyTo(cols_min, cv2.bitwise_not(ok_max), cols)
        cv2.copyTo(rows_min, cv2.bitwise_not(ok_max), rows)
        spread = cv2.compare(cv2.subtract(z_max, z_min), tol, cv2.CMP_GT)
        unresolved = cv2.bitwise_or(cv2.bitwise_not(ok_min), cv2.bitwise_and(cv2.multiply(walls, 255), spread))
        is_wall = cv2.bitwise_and(cv2.bitwise_not(ok_max), unresolved) > 0
        return cols, rows, z_hit, is_wall

    def _max_height_in_view(self, col_ground, row_ground, a_col, a_row, every_row: bool = False) -> float:
        """Upper bound of surface heights under the view, from the coarse block maxima.

        A row of pixels sees a straight segment of each horizontal plane, so the footprint lies
        within the hull of the rows' end pixels: the four corners when the rows share one pose,
        every row's two ends (``every_row``) under a rolling shutter."""
        if every_row:
            ends = (slice(None), [0, -1])
            cols = [float(np.min(col_ground[ends] - a_col[ends] * z)) for z in (0.0, 26.0)]
            cols += [float(np.max(col_ground[ends] - a_col[ends] * z)) for z in (0.0, 26.0)]
            rows = [float(np.min(row_ground[ends] - a_row[ends] * z)) for z in (0.0, 26.0)]
            rows += [float(np.max(row_ground[ends] - a_row[ends] * z)) for z in (0.0, 26.0)]
        else:
            corners = [(0, 0), (0, -1), (-1, 0), (-1, -1)]
            cols = [float(col_ground[i, j] - a_col[i, j] * z) for i, j in corners for z in (0.0, 26.0)]
            rows = [float(row_ground[i, j] - a_row[i, j] * z) for i, j in corners for z in (0.0, 26.0)]
        b = self._block_px
        bc0 = max(0, int(min(cols) // b))
        bc1 = min(self._block_max_m.shape[1], int(max(cols) // b) + 1)
        br0 = max(0, int(min(rows) // b))
        br1 = min(self._block_max_m.shape[0], int(max(rows) // b) + 1)
        if bc1 <= bc0 or br1 <= br0:
            return 0.0
        return float(self._block_max_m[br0:br1, bc0:bc1].max())

    # ---- image ----------------------------------------------------------------------------------

    def render(
        self,
        pose: Pose,
        t_s: float | None = None,
        velocity_ned_m_s: tuple[float, float, float] | None = None,
        clean: bool = False,
        row_poses: np.ndarray | None = None,
        attitude_rates_rad_s: tuple[float, float, float] | None = None,
    ) -> np.ndarray:
        """A uint8 grey frame (H, W) seen from the true ``pose`` at time ``t_s``.

        ``row_poses`` (H, 6: north, east, down, roll, pitch, yaw): a rolling shutter, image row
        ``v`` seen from ``row_poses[v]`` (``pose`` is the frame's own, for the image scale and
        the motion blur). ``attitude_rates_rad_s`` (roll, pitch, yaw rates): for
        ``SensorEffects.rotation_blur``."""
        cam = self.camera
        if row_poses is not None:
            row_poses = np.array(row_poses, np.float64)
            if row_poses.shape != (cam.height_px, 6):
                raise ValueError(f"row_poses: one pose per image row, (H, 6) = ({cam.height_px}, 6), "
                                 f"got {row_poses.shape}")
        if self.terrain is not None:
            ground_m = self.terrain.height_m(pose.north_m, pose.east_m)
            pose = dataclasses.replace(pose, down_m=pose.down_m + ground_m)
            if row_poses is not None:
                # The same shift for every row: the relief is then measured from this one ground,
                # which is exact for any reference (the rays meet the relief where they did).
                row_poses[:, 2] += ground_m
        cols0, rows0, _z, is_wall = self.surface_points(pose, row_poses)
        gsd_cam = max(1e-3, (-pose.down_m) / cam.fx_px)
        level = max(0, math.floor(math.log2(max(1.0, gsd_cam / self.world.raster.gsd_m_px) + 1e-9)))
        img_src = self.world.gray_level(level)
        if level:
            scale = 1.0 / (2**level)
            off = (2**level - 1) / 2.0  # pixel-centre shift between pyramid levels
            map_x = (cols0 - off) * scale
            map_y = (rows0 - off) * scale
        else:  # (x - 0.0) * 1.0 is x
            map_x, map_y = cols0, rows0
        img = cv2.remap(img_src, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        img = img.astype(np.float32)
        if is_wall.any():
            np.copyto(img, img * 0.55 + 18.0, where=is_wall)
        if clean:
            return np.clip(img + 0.5, 0, 255).astype(np.uint8)
        return self._sensor(img, pose, t_s, velocity_ned_m_s, attitude_rates_rad_s)

    def _sensor(self, img: np.ndarray, pose: Pose, t_s, velocity_ned_m_s, attitude_rates_rad_s=None) -> np.ndarray:
        fx = self.effects
        rng = self.rng
        if t_s is not None and fx.exposure_wander > 0:
            dt = 0.0 if self._last_t is None else max(0.0, t_s - self._last_t)
            self._last_t = t_s
            a = math.exp(-dt / fx.exposure_tau_s)
            q = math.sqrt(max(0.0, 1 - a * a))
            self._gain = a * self._gain + q * fx.exposure_wander * rng.standard_normal()
            self._offset = a * self._offset + q * fx.offset_wander_dn * rng.standard_normal()
        if fx.motion_blur and velocity_ned_m_s is not None:
            img = self._motion_blur(img, pose, velocity_ned_m_s, attitude_rates_rad_s)
        img = img * ((1.0 + self._gain) * self._vignette) + self._offset
        if fx.shot_noise_gain > 0 or fx.read_noise_dn > 0:
            var = cv2.max(img, 0.0) * np.float32(fx.shot_noise_gain) + np.float32(fx.read_noise_dn**2)
            k, dy, dx = rng.integers(0, self._noise_bank.shape[0]), *rng.integers(0, 32, size=2)
            noise = self._noise_bank[k, dy : dy + img.shape[0], dx : dx + img.shape[1]]
            img += cv2.sqrt(var) * noise
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)

    def rotation_flow_px(self, pose: Pose, attitude_rates_rad_s) -> tuple[float, float]:
        """How far (u, v pixels) the scene at the image centre moves during the exposure when the
        attitude turns at ``attitude_rates_rad_s`` (roll, pitch, yaw rates, rad/s): the ray that
        leaves the principal point at the exposure's start, seen in the camera at its end."""
        half = 0.5 * self.effects.exposure_time_s * np.asarray(attitude_rates_rad_s, np.float64)
        att = np.array([pose.roll_rad, pose.pitch_rad, pose.yaw_rad])
        r_a, r_b = rotations_ned_from_body(np.stack([att - half, att + half])) @ R_BODY_FROM_CAM
        x, y, z = r_b.T @ (r_a @ np.array([0.0, 0.0, 1.0]))
        return self.camera.fx_px * x / z, self.camera.fy_px * y / z

    def _motion_blur(self, img: np.ndarray, pose: Pose, velocity_ned_m_s, attitude_rates_rad_s=None) -> np.ndarray:
        # Ground motion during the exposure, in image pixels (camera x = body y, camera y = -body x).
        v_body = pose.r_ned_from_body().T @ np.asarray(velocity_ned_m_s, dtype=np.float64)
        gsd = max(1e-3, (-pose.down_m) / self.camera.fx_px)
        du = -v_body[1] * self.effects.exposure_time_s / gsd
        dv = v_body[0] * self.effects.exposure_time_s / gsd
        if self.effects.rotation_blur and attitude_rates_rad_s is not None:
            du_rot, dv_rot = self.rotation_flow_px(pose, attitude_rates_rad_s)
            du, dv = du + du_rot, dv + dv_rot
        length = math.hypot(du, dv)
        if length < 0.5:
            return img
        k = 2 * math.ceil(length / 2) + 1
        kernel = np.zeros((k, k), np.float32)
        c = k // 2
        cv2.line(kernel, (round(c - du / 2), round(c - dv / 2)), (round(c + du / 2), round(c + dv / 2)), 1.0, 1,
                 cv2.LINE_8)
        kernel /= kernel.sum()
        return cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_REFLECT)
