"""Stereo image rendering: the ray caster plus the camera's response.

``Renderer.render(T_w_c, t_s, seed)`` renders one camera with the ray caster
(:mod:`usm_autonomy.sim.raycast`), which also applies the camera's response in the same pass:
marine snow (world-fixed particles drifting in a periodic box around the camera, lit by the lamp
and daylight, depth tested), the exposure gain, photon and read noise, gamma encoding and
quantisation to uint8 RGB or grey. Auto-exposure meters a render of every 16th pixel first.
With motion blur on, a second kernel integrates over the shutter time instead (each pixel is
re-projected through the camera poses at shutter open and close using its depth). Along with
the image the renderer returns the z-depth and the instance-label buffers used for ground truth
and the linear radiance.

The right camera of a stereo pair can instead be rendered by re-projecting the left view
(``render_source`` / ``render_warped``, :mod:`usm_autonomy.sim.view_warp`): only the pixels the
re-projection does not cover are ray-cast, then the right camera's own water path, snow,
metering, noise and encoding are applied.

Presets: ``full`` renders 644 x 482, ``half`` 322 x 241 and ``quarter`` 161 x 120 with the
intrinsics scaled accordingly (section ``camera.preset`` of a scenario).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from scipy.ndimage import gaussian_filter

from usm_autonomy.sim.camera_model import PinholeRadtan
from usm_autonomy.sim.heightfield_cast import FAST_MATH
from usm_autonomy.sim.optics import WaterOptics
from usm_autonomy.sim.raycast import LUT_STEP, OPT, OPTICS_LEN, cast_frame, encode_pixel
from usm_autonomy.sim.scenarios import CameraModelSection
from usm_autonomy.sim.textures import TEX_CAUSTIC
from usm_autonomy.sim.view_warp import MAX_SPREAD_PX, relative_pose, respond_frame, warp_view
from usm_autonomy.sim.world import World

__all__ = ["FrameOutput", "Renderer", "SNOW_BOX_M", "block_shallowest"]

SNOW_BOX_M = 6.0
_NOISE_LEN = 1 << 20
METER_STRIDE = 16  # exposure metering renders every 16th pixel (of rows and columns) first
SLOPE_BLOCK = 8  # cells per block of the marching slope bound
LUT_PER_M = 100.0  # range / depth resolution of the attenuation tables (1 cm)
#: caustic tiles by (id of the world's caustic texture, blur): (texture, t_s, tile); the texture
#: is kept referenced so its id stays unique while the entry lives
_CAUSTIC_SHARED: dict[tuple[int, float], tuple[np.ndarray, float, np.ndarray]] = {}
_ALL_PIXELS = np.zeros((0, 0), np.uint8)  # empty mask: cast every pixel
_NO_SCENE = np.zeros((0, 0, 3), np.float32)  # empty buffer: no scene radiance wanted
_NO_SNOW = np.zeros((0, 7))


def block_shallowest(depth: np.ndarray, block: int, shape: tuple[int, ...]) -> np.ndarray:
    """Shallowest node depth of each ``block`` x ``block`` cell block of a height field (its
    nodes bB .. (b + 1)B inclusive), shape ``shape``, rounded down to float32: a bilinear
    surface lies at or below this depth everywhere in the block (the march's skip test)."""
    ny, nx = depth.shape
    nby, nbx = int(shape[0]), int(shape[1])
    pad = np.full((nby * block + 1, nbx * block + 1), np.inf)
    h, w = min(ny, pad.shape[0]), min(nx, pad.shape[1])
    pad[:h, :w] = depth[:h, :w]
    win = np.lib.stride_tricks.sliding_window_view(pad, (block + 1, block + 1))
    out = win[::block, ::block].min(axis=(2, 3))[:nby, :nbx]
    out32 = out.astype(np.float32)
    return np.where(out32 > out, np.nextafter(out32, np.float32(-np.inf)), out32)


@dataclass(frozen=True)
class FrameOutput:
    """One rendered camera image with its ground-truth buffers."""

    image: np.ndarray  # (H, W, 3) RGB or (H, W) grey, uint8
    depth_m: np.ndarray  # (H, W) float32 z-depth in the camera frame, inf where nothing is hit
    label: np.ndarray  # (H, W) int32 instance id (0 = background)
    radiance: np.ndarray  # (H, W, 3) float32 linear radiance before the camera response


@numba.njit(cache=True, nogil=True, inline="always")
def _proj(cam, X, Y, Z):
    """Pixel of a camera-frame point with radial-tangential distortion (Z > 0)."""
    x = X / Z
    y = Y / Z
    r2 = x * x + y * y
    rad = 1.0 + cam[4] * r2 + cam[5] * r2 * r2
    xd = x * rad + 2.0 * cam[6] * x * y + cam[7] * (r2 + 2.0 * x * x)
    yd = y * rad + cam[6] * (r2 + 2.0 * y * y) + 2.0 * cam[7] * x * y
    return cam[0] * xd + cam[2], cam[1] * yd + cam[3]


@numba.njit(cache=True, nogil=True, fastmath=FAST_MATH)
def _blur_response(
    rad, depth, rays, cam, R_open, t_open, R_close, t_close, noise, noise_off, gain,
    sigma_lut, gamma_lut, out,
):
    """Motion blur over the shutter, then gain, noise, gamma and quantisation.

    Each pixel's 3D point (from its depth; direction only for open water) is re-projected
    through the camera poses at shutter open and close and 5 taps along that image path are
    averaged.
    """
    H = rad.shape[0]
    W = rad.shape[1]
    n_noise = noise.shape[0]
    idx = noise_off % n_noise
    mono = out.shape[2] == 1
    for v in range(H):
        for u in range(W):
            r = rad[v, u, 0]
            g = rad[v, u, 1]
            b = rad[v, u, 2]
            d = depth[v, u]
            rx = rays[v, u, 0]
            ry = rays[v, u, 1]
            rz = rays[v, u, 2]
            if d < 1e6:
                X = rx * d / rz
                Y = ry * d / rz
                Z = d
                wt = 1.0
            else:
                X = rx
                Y = ry
                Z = rz
                wt = 0.0
            Xo = R_open[0, 0] * X + R_open[0, 1] * Y + R_open[0, 2] * Z + wt * t_open[0]
            Yo = R_open[1, 0] * X + R_open[1, 1] * Y + R_open[1, 2] * Z + wt * t_open[1]
            Zo = R_open[2, 0] * X + R_open[2, 1] * Y + R_open[2, 2] * Z + wt * t_open[2]
            Xc = R_close[0, 0] * X + R_close[0, 1] * Y + R_close[0, 2] * Z + wt * t_close[0]
            Yc = R_close[1, 0] * X + R_close[1, 1] * Y + R_close[1, 2] * Z + wt * t_close[1]
            Zc = R_close[2, 0] * X + R_close[2, 1] * Y + R_close[2, 2] * Z + wt * t_close[2]
            if Zo > 1e-3 and Zc > 1e-3:
                uo, vo = _proj(cam, Xo, Yo, Zo)
                uc, vc = _proj(cam, Xc, Yc, Zc)
                acc_r = 0.0
                acc_g = 0.0
                acc_b = 0.0
                for k in range(5):
                    f = k / 4.0
                    iu = min(max(int(uo + f * (uc - uo) + 0.5), 0), W - 1)
                    iv = min(max(int(vo + f * (vc - vo) + 0.5), 0), H - 1)
                    acc_r += rad[iv, iu, 0]
                    acc_g += rad[iv, iu, 1]
                    acc_b += rad[iv, iu, 2]
                r = 0.2 * acc_r
                g = 0.2 * acc_g
                b = 0.2 * acc_b
            idx = encode_pixel(out, v, u, r, g, b, gain, noise, idx, sigma_lut, gamma_lut, mono)


class Renderer:
    """Renders one camera of a world; thread-safe (all per-frame state is local)."""

    def __init__(
        self,
        world: World,
        camera: PinholeRadtan,
        optics: WaterOptics,
        cam_sec: CameraModelSection,
        seed: int = 0,
        lamp_offset_c: np.ndarray | None = None,
    ) -> None:
        """``lamp_offset_c``: the vehicle lamp in this camera's frame (default the optics'
        ``light_offset_c``, which is given in the left camera's frame)."""
        self.world = world
        self.camera = camera
        self.optics = optics
        self.cam_sec = cam_sec
        self.lamp_offset_c = np.asarray(
            optics.light_offset_c if lamp_offset_c is None else lamp_offset_c, dtype=float
        )
        self.rays = camera.ray_lut(cam_sec.vignetting)
        meter = np.ascontiguousarray(self.rays[::METER_STRIDE, ::METER_STRIDE])
        meter.setflags(write=False)
        self._rays_meter = meter
        hf = world.seabed
        self._hf = np.ascontiguousarray(hf.depth, np.float32)
        gy, gx = np.gradient(hf.depth.astype(np.float64), hf.cell)
        self._hf_mat = np.ascontiguousarray(
            np.concatenate([hf.material, gx[..., None], gy[..., None]], axis=-1), np.float32
        )
        self._hf_meta = np.array(
            [hf.x0, hf.y0, hf.cell, float(hf.depth.min()), float(hf.depth.max()),
             hf.max_slope * 1.05 + 1e-3, 1.0 if world.hf_enabled else 0.0, float(SLOPE_BLOCK)]
        )
        slope = hf.block_slopes(SLOPE_BLOCK)
        self._hf_slope = np.ascontiguousarray(
            np.stack([slope, block_shallowest(hf.depth, SLOPE_BLOCK, slope.shape)], axis=-1),
            np.float32,
        )
        data, levels, info, texel = world.packed_textures
        self._tex = (data, levels, info, texel)
        self._prims = np.ascontiguousarray(world.prims, np.float64)
        self._mats = np.ascontiguousarray(world.materials, np.float64)
        self._cam = np.array(
            [camera.fx, camera.fy, camera.cx, camera.cy, camera.k1, camera.k2, camera.p1,
             camera.p2]
        )
        rng = np.random.default_rng([seed, 21])
        self._noise = rng.standard_normal(_NOISE_LEN).astype(np.float32)
        n_snow = int(round(optics.snow_per_m3 * SNOW_BOX_M**3))
        self._snow_p = rng.random((n_snow, 3)) * SNOW_BOX_M
        self._snow_v = np.column_stack(
            [rng.normal(0, 0.01, n_snow), rng.normal(0, 0.01, n_snow),
             rng.uniform(0.005, 0.02, n_snow)]
        )
        self._snow_size = rng.uniform(0.0008, 0.003, n_snow)
        self._caustic_src = world.atlas.images[TEX_CAUSTIC]
        base = self._caustic_src[..., 0].astype(np.float32) / 128.0
        if optics.caustic_blur_m > 0.0:
            # the light source's extent spreads every caustic line (the tile spans 1 m)
            base = gaussian_filter(base, optics.caustic_blur_m * base.shape[0], mode="wrap")
            base = (base / base.mean()).astype(np.float32)
        self._caustic_base = base
        self._caustic_base_t = np.ascontiguousarray(base.T)
        self._caustic_flat = np.ones((2, 2), np.float32)
        self._caustic_cache: tuple[float, np.ndarray] | None = None
        self._lut_base: np.ndarray | None = None
        self._lut_z = np.zeros((1, 3), np.float32)
        self._lut_last: tuple[float, np.ndarray] | None = None
        self._sigma_last: tuple[float, np.ndarray] | None = None
        self._dn = np.arange(4097) / LUT_STEP
        self._gamma_lut = 255.0 * np.clip(self._dn / 255.0, 0.0, 1.0) ** (1.0 / 2.2)

    @property
    def max_range_m(self) -> float:
        """Configured range, capped where the direct signal falls below ~1/150 (exp(-5))."""
        return float(min(self.optics.max_range_m, 5.0 / max(float(self.optics.beta_d.min()),
                                                             1e-3)))

    def sigma_lut(self, gain: float) -> np.ndarray:
        """Noise sigma (DN, linear) per signal level; analogue gain amplifies read and photon
        noise."""
        last = self._sigma_last
        if last is not None and last[0] == gain:
            return last[1]
        cs = self.cam_sec
        amp = 1.0 + max(gain / max(cs.exposure, 1e-9) - 1.0, 0.0) / 10.0
        lut = np.sqrt(amp * (cs.read_noise**2 + cs.shot_noise**2 * self._dn))
        lut.setflags(write=False)
        self._sigma_last = (gain, lut)
        return lut

    def gain(self, radiance: np.ndarray, stride: int = 7) -> float:
        """Exposure gain: fixed, or metered on a frame (its median luminance to mid-grey),
        limited by the sensor's largest gain."""
        cs = self.cam_sec
        if not cs.auto_exposure:
            return cs.exposure
        sub = radiance[::stride, ::stride]
        lum = 0.299 * sub[..., 0] + 0.587 * sub[..., 1] + 0.114 * sub[..., 2]
        level = float(np.median(lum))
        return cs.exposure * float(np.clip(0.18 / max(level, 1e-9), 0.05, cs.max_gain))

    def optics_vector(self, T_w_c: np.ndarray, t_s: float) -> np.ndarray:
        """Per-frame parameters of the formation model (see ``raycast.OPT``)."""
        o = self.optics
        vec = np.zeros(OPTICS_LEN)
        vec[OPT["beta_d"] : OPT["beta_d"] + 3] = o.beta_d
        vec[OPT["beta_b"] : OPT["beta_b"] + 3] = o.beta_b
        vec[OPT["k_d"] : OPT["k_d"] + 3] = o.k_d
        cam_depth = max(float(T_w_c[2, 3]), 0.0)
        vec[OPT["veil"] : OPT["veil"] + 3] = o.b_inf * o.daylight(cam_depth)
        vec[OPT["e0"]] = o.surface_irradiance
        vec[OPT["ambient"]] = o.ambient_fraction
        vec[OPT["caustics"]] = o.caustics
        vec[OPT["time"]] = t_s
        vec[OPT["lamp_power"]] = o.light_power
        vec[OPT["lamp_cos_outer"]] = o.light_cos_outer
        vec[OPT["lamp_cos_inner"]] = o.light_cos_inner
        R = T_w_c[:3, :3]
        vec[OPT["lamp_pos"] : OPT["lamp_pos"] + 3] = T_w_c[:3, 3] + R @ self.lamp_offset_c
        vec[OPT["lamp_axis"] : OPT["lamp_axis"] + 3] = R[:, 2]
        vec[OPT["max_range"]] = self.max_range_m
        vec[OPT["exposure"]] = 1.0  # the gain is applied by the camera response
        vec[OPT["lamp_backscatter"]] = 0.01 * float(np.mean(o.beta_b))
        vec[OPT["focal_px"]] = self.camera.fx
        vec[OPT["sky"]] = 1.2 * o.surface_irradiance
        vec[OPT["lut_per_m"]] = LUT_PER_M
        return vec

    def attenuation_luts(self, cam_depth: float) -> tuple[np.ndarray, np.ndarray]:
        """Per-frame tables of the formation model (see ``raycast.cast_frame``).

        The range table only scales its veiling-light columns with the daylight at the camera;
        the daylight-versus-depth table is absolute and built once. The last range table is
        kept (the metering and the full render of a frame share it).
        """
        last = self._lut_last
        if last is not None and last[0] == cam_depth:
            return last[1], self._lut_z
        if self._lut_base is None:
            o = self.optics
            n = int(np.ceil(self.max_range_m * LUT_PER_M)) + 1
            t = np.arange(n) / LUT_PER_M
            base = np.empty((n, 9), np.float32)
            base[:, 0:3] = np.exp(-o.beta_d[None, :] * t[:, None])
            base[:, 3:6] = 1.0 - np.exp(-o.beta_b[None, :] * t[:, None])
            base[:, 6:9] = 1.0 - np.exp(-2.0 * o.beta_b[None, :] * np.minimum(t, 4.0)[:, None])
            # daylight down to where it has faded below 1e-7 of the surface value
            deepest = min(max(float(self.world.seabed.depth.max()), self.world.room[5]) + 5.0,
                          16.0 / max(float(o.k_d.min()), 1e-3))
            z = np.arange(int(np.ceil(deepest * LUT_PER_M)) + 1) / LUT_PER_M
            self._lut_z = (o.surface_irradiance * np.exp(-o.k_d[None, :] * z[:, None])).astype(
                np.float32
            )
            self._lut_base = base
        lut_t = self._lut_base.copy()
        veil = (self.optics.b_inf * self.optics.daylight(cam_depth)).astype(np.float32)
        lut_t[:, 3:6] *= veil[None, :]
        lut_t.setflags(write=False)
        self._lut_last = (cam_depth, lut_t)
        return lut_t, self._lut_z

    def warm_up(self, warp: bool = False) -> None:
        """Load (or compile) the Numba kernels with small renders of this camera (``warp``:
        also the kernels of :meth:`render_warped`)."""
        T = np.eye(4)
        T[:3, 3] = [self.world.seabed.x0, self.world.seabed.y0, 0.5]
        self._cast(self._rays_meter, T, 0.0, _NO_SNOW, 1.0, 0, True)
        if warp:
            rays = np.ascontiguousarray(self.rays[:8, :8])
            rays.setflags(write=False)  # the kernels see the renderers' read-only ray tables
            scene = np.zeros((8, 8, 3), np.float32)
            dep = np.full((8, 8), np.inf, np.float32)
            lab = np.zeros((8, 8), np.int32)
            hole = np.zeros((8, 8), np.uint8)
            eye = np.eye(3)
            warp_view(scene, dep, lab, rays, eye, np.zeros(3), self._cam, MAX_SPREAD_PX,
                      scene.copy(), dep.copy(), lab.copy(), hole)
            lut_t, _ = self.attenuation_luts(0.5)
            respond_frame(scene, dep, rays, lut_t, self.optics_vector(T, 0.0), _NO_SNOW, 1.0,
                          self._noise, 0, self.sigma_lut(1.0), self._gamma_lut, True,
                          scene.copy(), np.empty((8, 8, 3), np.uint8))
            self._cast(self._rays_meter, T, 0.0, _NO_SNOW, 1.0, 0, False, True,
                       np.ones(self._rays_meter.shape[:2], np.uint8))
        if self.cam_sec.motion_blur:
            rad = np.zeros((8, 8, 3), np.float32)
            dep = np.full((8, 8), np.inf, np.float32)
            rays = np.ascontiguousarray(self.rays[:8, :8])
            rays.setflags(write=False)
            eye = np.eye(3)
            _blur_response(rad, dep, rays, self._cam, eye, np.zeros(3), eye, np.zeros(3),
                           self._noise, 0, 1.0, self.sigma_lut(1.0), self._gamma_lut,
                           np.empty((8, 8, 3), np.uint8))

    def caustic_tile(self, t_s: float) -> np.ndarray:
        """Caustic pattern over one metre at time ``t_s``: two drifting, crossed layers.

        The tile depends only on the world's caustic texture and the time, so the renderers of
        one world (the stereo pair, triggered together) share it through a small cache.
        """
        if self.optics.caustics <= 0.0:
            return self._caustic_flat
        cached = self._caustic_cache
        if cached is not None and cached[0] == t_s:
            return cached[1]
        key = (id(self._caustic_src), self.optics.caustic_blur_m)
        shared = _CAUSTIC_SHARED.get(key)
        if shared is not None and shared[0] is self._caustic_src and shared[1] == t_s:
            tile = shared[2]
        else:
            n = self._caustic_base.shape[0]
            a = np.roll(self._caustic_base, (int(0.4 * 0.06 * t_s * n), int(0.06 * t_s * n)),
                        (0, 1))
            b = np.roll(self._caustic_base_t, (int(0.7 * 0.05 * t_s * n), -int(0.05 * t_s * n)),
                        (0, 1))
            np.multiply(a, b, out=a)
            a /= a.mean()
            tile = a
            tile.setflags(write=False)
            if len(_CAUSTIC_SHARED) >= 8 and key not in _CAUSTIC_SHARED:
                _CAUSTIC_SHARED.pop(next(iter(_CAUSTIC_SHARED)), None)
            _CAUSTIC_SHARED[key] = (self._caustic_src, t_s, tile)
        self._caustic_cache = (t_s, tile)
        return tile

    def _snow(self, T_w_c: np.ndarray, t_s: float) -> np.ndarray:
        if self._snow_p.shape[0] == 0:
            return np.zeros((0, 7))
        o = T_w_c[:3, 3]
        R = T_w_c[:3, :3]
        p = self._snow_p + self._snow_v * t_s
        rel = (p - o + 0.5 * SNOW_BOX_M) % SNOW_BOX_M - 0.5 * SNOW_BOX_M
        pc = rel @ R
        z = pc[:, 2]
        keep = z > 0.15
        pc, z, size = pc[keep], z[keep], self._snow_size[keep]
        uv, _ = self.camera.project(pc)
        ok = self.camera.in_image(uv, margin=-4.0)
        pc, z, size, uv = pc[ok], z[ok], size[ok], uv[ok]
        opt = self.optics
        world_z = (pc @ R.T + o)[:, 2]
        day = opt.b_inf[None, :] * opt.surface_irradiance * np.exp(
            -opt.k_d[None, :] * np.maximum(world_z, 0.0)[:, None]
        )
        light = np.zeros((pc.shape[0], 3))
        if opt.light_power > 0:
            lp = self.lamp_offset_c
            dv = pc - lp
            dl = np.linalg.norm(dv, axis=1)
            cosl = dv[:, 2] / np.maximum(dl, 1e-6)
            t = np.clip((cosl - opt.light_cos_outer) / max(
                opt.light_cos_inner - opt.light_cos_outer, 1e-6), 0.0, 1.0)
            cone = t * t * (3 - 2 * t)
            light = (opt.light_power * cone / (dl**2 + 0.05))[:, None] * np.exp(
                -opt.beta_d[None, :] * dl[:, None]
            )
        bright = (0.6 * day + 0.5 * light) * np.exp(-opt.beta_d[None, :] * z[:, None])
        rpx = np.maximum(self.camera.fx * size / z, 0.6)
        defocus = np.clip(0.35 / z, 1.0, 4.0)  # close particles are out of focus
        rpx = rpx * defocus
        bright = bright / defocus[:, None] ** 1.5
        return np.column_stack([uv, rpx, z, bright]).astype(np.float64)

    def _cast(
        self,
        rays: np.ndarray,
        T_w_c: np.ndarray,
        t_s: float,
        snow: np.ndarray,
        gain: float,
        noise_off: int,
        encode: bool,
        keep_scene: bool = False,
        mask: np.ndarray = _ALL_PIXELS,
        bufs: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Run ``cast_frame``: (radiance, z-depth, label, image, scene radiance or empty).

        ``mask`` restricts it to some pixels of the buffers ``bufs`` = (radiance, depth,
        label, scene radiance), which it then fills in place."""
        H, W = rays.shape[0], rays.shape[1]
        if bufs is None:
            rgb = np.empty((H, W, 3), np.float32)
            depth = np.empty((H, W), np.float32)
            label = np.empty((H, W), np.int32)
            scene = np.empty((H, W, 3), np.float32) if keep_scene else _NO_SCENE
        else:
            rgb, depth, label, scene = bufs
        img = np.empty((H, W, 1 if self.cam_sec.color == "mono" else 3), np.uint8)
        R = np.ascontiguousarray(T_w_c[:3, :3], np.float64)
        o = np.ascontiguousarray(T_w_c[:3, 3], np.float64)
        data, levels, info, texel = self._tex
        cam_depth = max(float(T_w_c[2, 3]), 0.0)
        lut_t, lut_z = self.attenuation_luts(cam_depth)
        cast_frame(
            rays, R, o, self._hf, self._hf_meta, self._hf_slope, self._hf_mat,
            self.world.seabed_rgb, self.world.room, self._prims, self._mats, data, levels, info,
            texel, self.caustic_tile(t_s), lut_t, lut_z, self.optics_vector(T_w_c, t_s), snow,
            gain, self._noise, noise_off, self.sigma_lut(gain), self._gamma_lut, encode, mask,
            rgb, depth, label, img, scene,
        )
        return rgb, depth, label, img, scene

    def render(
        self,
        T_w_c: np.ndarray,
        t_s: float,
        seed: int = 0,
        shutter: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> FrameOutput:
        """Render the camera at pose ``T_w_c`` (4, 4) at time ``t_s``.

        ``shutter`` = (T_w_c at shutter open, T_w_c at shutter close) enables motion blur.
        Auto-exposure meters a render of every 16th pixel first (no snow, no noise).
        """
        return self._render(T_w_c, t_s, seed, shutter, False)[0]

    def render_source(
        self,
        T_w_c: np.ndarray,
        t_s: float,
        seed: int = 0,
        shutter: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[FrameOutput, np.ndarray]:
        """:meth:`render` and the radiance J (H, W, 3) leaving each pixel's surface (before the
        water path, marine snow and vignetting), which :meth:`render_warped` of the other
        camera re-projects."""
        return self._render(T_w_c, t_s, seed, shutter, True)

    def _render(
        self,
        T_w_c: np.ndarray,
        t_s: float,
        seed: int,
        shutter: tuple[np.ndarray, np.ndarray] | None,
        keep_scene: bool,
    ) -> tuple[FrameOutput, np.ndarray]:
        gain = self.cam_sec.exposure
        if self.cam_sec.auto_exposure:
            meter = self._cast(self._rays_meter, T_w_c, t_s, _NO_SNOW, 1.0, 0, False)
            gain = self.gain(meter[0], stride=1)
        off = self._noise_offset(seed)
        blur = shutter is not None and self.cam_sec.motion_blur
        rgb, depth, label, img, scene = self._cast(
            self.rays, T_w_c, t_s, self._snow(T_w_c, t_s), gain, off, not blur, keep_scene
        )
        if blur:
            assert shutter is not None
            self._blur(rgb, depth, T_w_c, shutter, off, gain, img)
        image = img[..., 0] if img.shape[2] == 1 else img
        return FrameOutput(image=image, depth_m=depth, label=label, radiance=rgb), scene

    @staticmethod
    def _noise_offset(seed: int) -> int:
        return int(np.random.default_rng([seed, 22]).integers(0, _NOISE_LEN))

    def _blur(
        self,
        rgb: np.ndarray,
        depth: np.ndarray,
        T_w_c: np.ndarray,
        shutter: tuple[np.ndarray, np.ndarray],
        off: int,
        gain: float,
        img: np.ndarray,
    ) -> None:
        T_o = np.linalg.inv(shutter[0]) @ T_w_c
        T_c = np.linalg.inv(shutter[1]) @ T_w_c
        _blur_response(
            rgb, depth, self.rays, self._cam, T_o[:3, :3].copy(), T_o[:3, 3].copy(),
            T_c[:3, :3].copy(), T_c[:3, 3].copy(), self._noise, off, gain,
            self.sigma_lut(gain), self._gamma_lut, img,
        )

    def render_warped(
        self,
        T_w_c: np.ndarray,
        t_s: float,
        source: FrameOutput,
        source_scene: np.ndarray,
        source_rays: np.ndarray,
        T_w_source: np.ndarray,
        seed: int = 0,
        shutter: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[FrameOutput, np.ndarray]:
        """Render this camera by re-projecting another camera's view (depth-image-based
        rendering, :mod:`usm_autonomy.sim.view_warp`) and ray-casting only the pixels it does
        not cover; then this camera's own snow, exposure metering, noise and encoding.

        ``source`` is the other camera's frame at pose ``T_w_source`` with its scene radiance
        ``source_scene`` (:meth:`render_source`) and pixel rays ``source_rays``. Returns the
        frame and the hole mask (H, W) uint8 of the ray-cast pixels.
        """
        H, W = self.rays.shape[0], self.rays.shape[1]
        scene = np.empty((H, W, 3), np.float32)
        depth = np.empty((H, W), np.float32)
        label = np.empty((H, W), np.int32)
        hole = np.empty((H, W), np.uint8)
        R, t = relative_pose(T_w_source, T_w_c)
        n_holes, _ = warp_view(
            source_scene, source.depth_m, source.label, source_rays, R, t, self._cam,
            MAX_SPREAD_PX, scene, depth, label, hole,
        )
        rgb = np.empty((H, W, 3), np.float32)
        if n_holes:
            self._cast(self.rays, T_w_c, t_s, _NO_SNOW, 1.0, 0, False, mask=hole,
                       bufs=(rgb, depth, label, scene))
        lut_t, _ = self.attenuation_luts(max(float(T_w_c[2, 3]), 0.0))
        opt = self.optics_vector(T_w_c, t_s)
        gain = self.cam_sec.exposure
        if self.cam_sec.auto_exposure:
            # meter the pixels the metering render of :meth:`render` casts (no snow)
            sub = (slice(None, None, METER_STRIDE), slice(None, None, METER_STRIDE))
            m_rgb = np.empty(self._rays_meter.shape[:2] + (3,), np.float32)
            respond_frame(
                np.ascontiguousarray(scene[sub]), np.ascontiguousarray(depth[sub]),
                self._rays_meter, lut_t, opt, _NO_SNOW, 1.0, self._noise, 0,
                self.sigma_lut(1.0), self._gamma_lut, False, m_rgb,
                np.empty(m_rgb.shape, np.uint8),
            )
            gain = self.gain(m_rgb, stride=1)
        off = self._noise_offset(seed)
        blur = shutter is not None and self.cam_sec.motion_blur
        img = np.empty((H, W, 1 if self.cam_sec.color == "mono" else 3), np.uint8)
        respond_frame(
            scene, depth, self.rays, lut_t, opt, self._snow(T_w_c, t_s), gain, self._noise,
            off, self.sigma_lut(gain), self._gamma_lut, not blur, rgb, img,
        )
        if blur:
            assert shutter is not None
            self._blur(rgb, depth, T_w_c, shutter, off, gain, img)
        image = img[..., 0] if img.shape[2] == 1 else img
        return FrameOutput(image=image, depth_m=depth, label=label, radiance=rgb), hole
