"""Simulator scenario files (``configs/scenarios/*.toml``): the typed, self-documenting schema.

A scenario names a world (procedural seabed, the Eelume test pool or a dark harbour dock), the
water optics, the vehicle lights, the sensor models and the platform that carries the sensors:
either the hand-held rig of the thesis datasets (section 9.1.1, scripted trajectories) or the
kinematic USM driven by control commands (eq. (15.28)). Importing this module registers the
``scenario`` kind with the config loader, so ``usm-autonomy config check`` validates scenarios
like every other file and a bad key is reported by name.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, model_validator

from usm_autonomy.config.loader import ConfigError, load_file, register_kind
from usm_autonomy.config.params import Section, param

__all__ = [
    "Vec3",
    "WaterSection",
    "LightsSection",
    "SeabedSection",
    "PipeSection",
    "StructureSection",
    "DockSection",
    "PoolSection",
    "HarbourSection",
    "WorldSection",
    "CameraModelSection",
    "ImuModelSection",
    "PressureModelSection",
    "RigSection",
    "CurrentSection",
    "UsmSection",
    "TruthSection",
    "SimNodeSection",
    "ScenarioFile",
    "scenario_dir",
    "scenario_path",
    "load_scenario",
    "list_scenarios",
]

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]
Rgb = Annotated[list[Annotated[float, Field(ge=0.0, le=1.0)]], Field(min_length=3, max_length=3)]


class WaterSection(Section):
    """Optics of the water column (revised image formation model, detection.md section 6)."""

    preset: Literal["pool", "I", "II", "III", "1C", "3C", "5C", "7C", "9C", "harbour"] = param(
        "3C",
        unit="enum",
        description="Water type: Jerlov oceanic I-III, coastal 1C-9C, clear 'pool' water or "
        "the green, silty 'harbour'. Sets the attenuation and veiling-light colour.",
    )
    turbidity: float = param(
        1.0,
        unit="x",
        description="Multiplier on the backscatter coefficients and veiling light (turbid > 1).",
        ge=0.1,
        le=10.0,
    )
    green_shift: float = param(
        0.0,
        unit="-",
        description="Extra green cast: shifts the veiling light to green and raises red/blue "
        "attenuation (0 = none, 1 = strong).",
        ge=0.0,
        le=1.0,
    )
    surface_irradiance: float = param(
        1.0,
        unit="-",
        description="Relative downwelling daylight at the surface (0 = night / roofed dock).",
        ge=0.0,
        le=10.0,
    )
    ambient_fraction: float = param(
        0.35,
        unit="-",
        description="Share of the daylight that is diffuse (reaches surfaces facing sideways).",
        ge=0.0,
        le=1.0,
    )
    caustics: float = param(
        0.0,
        unit="-",
        description="Caustic modulation amplitude at 1 m depth; decays with depth.",
        ge=0.0,
        le=1.0,
    )
    caustic_blur_m: float = param(
        0.0,
        unit="m",
        description="Gaussian blur (sigma) of the caustic pattern from the light source's "
        "angular size: 0 for a point-like source such as the sun; under ceiling lights of "
        "~5-10 deg radius, 1 m of water spreads each caustic line over 0.05-0.1 m.",
        ge=0.0,
        le=0.5,
    )
    marine_snow_per_m3: float = param(
        0.0, unit="1/m^3", description="Density of marine-snow particles.", ge=0.0, le=200.0
    )
    max_range_m: float = param(
        30.0, unit="m", description="Ray length beyond which only veiling light is seen.", gt=0.5
    )
    density_kg_m3: float = param(
        1025.0, unit="kg/m^3", description="Water density rho of eq. (4.5).", ge=950.0, le=1100.0
    )


class LightsSection(Section):
    """Vehicle lamps: a spot light beside the cameras with cone and inverse-square falloff."""

    on: bool = param(False, unit="-", description="Vehicle lights switched on.")
    power: float = param(
        2.0,
        unit="-",
        description="Irradiance at 1 m on the light axis, relative to surface daylight.",
        ge=0.0,
        le=100.0,
    )
    cone_half_angle_deg: float = param(
        50.0, unit="deg", description="Half angle of the light cone.", gt=1.0, le=89.0
    )
    edge_softness_deg: float = param(
        15.0, unit="deg", description="Width of the soft cone edge.", gt=0.0, le=60.0
    )
    offset_m: Vec3 = param(
        [0.0, 0.15, 0.0],
        unit="m",
        description="Light position in the left-camera frame (x right, y down, z forward).",
    )


class SeabedSection(Section):
    """Procedural height field: fBm relief, outcrops, boulders and sand/gravel/rock patches."""

    depth_m: float = param(
        20.0, unit="m", description="Mean seabed depth (NED z, positive down).", ge=0.5, le=6000.0
    )
    resolution_m: float = param(
        0.1, unit="m", description="Height-field cell size.", ge=0.02, le=2.0
    )
    relief_m: float = param(
        0.3, unit="m", description="Amplitude of the fBm relief.", ge=0.0, le=50.0
    )
    relief_scale_m: float = param(
        8.0, unit="m", description="Largest wavelength of the fBm relief.", gt=0.1, le=1000.0
    )
    slope: Vec2 = param(
        [0.0, 0.0], unit="-", description="Mean seabed gradient dz/dx, dz/dy (depth increase)."
    )
    ripple_amplitude_m: float = param(
        0.02, unit="m", description="Sand-ripple amplitude.", ge=0.0, le=0.5
    )
    ripple_wavelength_m: float = param(
        0.5, unit="m", description="Sand-ripple wavelength.", gt=0.05, le=10.0
    )
    outcrops: int = param(3, unit="-", description="Number of rock outcrops.", ge=0, le=500)
    outcrop_height_m: Vec2 = param(
        [0.5, 2.0], unit="m", description="Outcrop height range [min, max]."
    )
    outcrop_radius_m: Vec2 = param(
        [1.0, 4.0], unit="m", description="Outcrop footprint radius range [min, max]."
    )
    boulders: int = param(20, unit="-", description="Number of boulders.", ge=0, le=20000)
    boulder_radius_m: Vec2 = param(
        [0.1, 0.5], unit="m", description="Boulder radius range [min, max]."
    )
    gravel_fraction: float = param(
        0.25, unit="-", description="Share of the seabed covered by gravel.", ge=0.0, le=1.0
    )
    rock_fraction: float = param(
        0.1, unit="-", description="Share of the seabed that is bare rock.", ge=0.0, le=1.0
    )
    max_slope: float = param(
        2.0, unit="-", description="Largest height-field gradient (steeper is clipped).", gt=0.1
    )

    @model_validator(mode="after")
    def _ranges(self) -> SeabedSection:
        for key in ("outcrop_height_m", "outcrop_radius_m", "boulder_radius_m"):
            lo, hi = getattr(self, key)
            if not 0.0 <= lo <= hi:
                raise ValueError(f"{key} must be [min, max] with 0 <= min <= max, got {[lo, hi]}")
        if self.gravel_fraction + self.rock_fraction > 1.0:
            raise ValueError("gravel_fraction + rock_fraction must not exceed 1")
        return self


class PipeSection(Section):
    """A pipeline: a polyline of straight segments joined by bends/junctions."""

    name: str = param("pipe", unit="-", description="Pipe name (ground-truth label).")
    waypoints_m: list[Vec2] = param(
        [[0.0, 0.0], [10.0, 0.0]],
        unit="m",
        description="Horizontal vertices [x, y] (NED) of the pipe axis.",
        min_length=2,
    )
    diameter_m: float = param(0.3, unit="m", description="Outer diameter.", gt=0.02, le=3.0)
    burial: float = param(
        0.2,
        unit="-",
        description="Buried share of the diameter (0 = lying on the seabed, 1 = fully buried).",
        ge=0.0,
        le=0.9,
    )
    free_span_m: float = param(
        0.0, unit="m", description="Height of the pipe bottom above the seabed.", ge=0.0, le=5.0
    )
    biofouling: float = param(
        0.3, unit="-", description="Marine-growth cover (0 clean, 1 fully fouled).", ge=0.0, le=1.0
    )
    color: Rgb = param(
        [0.85, 0.55, 0.1], unit="-", description="Clean coating colour (linear RGB, 0..1)."
    )
    hidden_m: list[Vec2] = param(
        [],
        unit="m",
        description="Covered sections [s_start, s_end] by arc length along the pipe; sand is "
        "heaped over them so no pipe pixel is visible there.",
    )
    junction_m: float = param(
        0.0,
        unit="m",
        description="Extra radius of the flange/clamp at each interior vertex (0 = plain bend).",
        ge=0.0,
        le=1.0,
    )

    @model_validator(mode="after")
    def _hidden(self) -> PipeSection:
        length = 0.0
        for (x0, y0), (x1, y1) in zip(self.waypoints_m[:-1], self.waypoints_m[1:], strict=True):
            seg = ((x1 - x0) ** 2 + (y1 - y0) ** 2) ** 0.5
            if seg < 1e-6:
                raise ValueError("waypoints_m has two identical consecutive vertices")
            length += seg
        for i, (s0, s1) in enumerate(self.hidden_m):
            if not 0.0 <= s0 < s1 <= length:
                raise ValueError(
                    f"hidden_m[{i}] = {[s0, s1]} must satisfy 0 <= start < end <= pipe length "
                    f"{length:.2f} m"
                )
        return self


class StructureSection(Section):
    """A subsea structure (template, manifold): an oriented box standing on the seabed."""

    name: str = param("structure", unit="-", description="Structure name.")
    position_m: Vec2 = param([0.0, 0.0], unit="m", description="Footprint centre [x, y] (NED).")
    size_m: Vec3 = param(
        [3.0, 2.0, 1.5], unit="m", description="Box size [length, width, height]."
    )
    yaw_deg: float = param(0.0, unit="deg", description="Heading of the box's length axis.")
    color: Rgb = param([0.7, 0.15, 0.1], unit="-", description="Paint colour (linear RGB).")
    biofouling: float = param(
        0.2, unit="-", description="Marine-growth cover.", ge=0.0, le=1.0
    )

    @model_validator(mode="after")
    def _size(self) -> StructureSection:
        if min(self.size_m) <= 0.0:
            raise ValueError(f"size_m must be positive, got {self.size_m}")
        return self


class DockSection(Section):
    """A docking station: a garage-like box open at one end (the entrance)."""

    name: str = param("dock", unit="-", description="Docking-station name.")
    position_m: Vec2 = param([0.0, 0.0], unit="m", description="Footprint centre [x, y] (NED).")
    size_m: Vec3 = param(
        [4.5, 1.4, 1.2], unit="m", description="Outer size [length, width, height]."
    )
    yaw_deg: float = param(
        0.0, unit="deg", description="Heading of the entrance normal (the way out)."
    )
    wall_m: float = param(0.08, unit="m", description="Wall thickness.", gt=0.01, le=0.5)
    color: Rgb = param([0.1, 0.25, 0.75], unit="-", description="Paint colour (linear RGB).")

    @model_validator(mode="after")
    def _size(self) -> DockSection:
        if min(self.size_m) <= 4.0 * self.wall_m:
            raise ValueError(f"size_m {self.size_m} too small for wall_m {self.wall_m}")
        return self


class PoolSection(Section):
    """The Eelume test pool (section 9.1.1): light-blue tiles, dark objects, an AprilGrid."""

    layout_seed: int = param(
        9,
        unit="-",
        description="Seed of the floor texture and object layout (the same pool for every "
        "sequence, independent of the scenario seed).",
        ge=0,
    )
    size_m: Vec3 = param(
        [6.0, 3.5, 1.0], unit="m", description="Pool length (x), width (y), water depth (z)."
    )
    floor_color: Rgb = param(
        [0.45, 0.7, 0.85], unit="-", description="Light-blue tile colour (linear RGB)."
    )
    tile_m: float = param(0.15, unit="m", description="Floor tile size.", gt=0.01, le=2.0)
    grout_contrast: float = param(
        0.25, unit="-", description="Darkening of the grout lines.", ge=0.0, le=1.0
    )
    stain_contrast: float = param(
        0.35, unit="-", description="Strength of dirt and stains on the floor.", ge=0.0, le=1.0
    )
    objects: int = param(
        60, unit="-", description="Small dark metal objects on the floor.", ge=0, le=2000
    )
    object_size_m: Vec2 = param(
        [0.03, 0.15], unit="m", description="Object edge length range [min, max]."
    )
    aprilgrid_origin_m: Vec2 = param(
        [0.3, 0.6], unit="m", description="Floor position [x, y] of the AprilGrid corner."
    )
    aprilgrid_tags: Annotated[list[int], Field(min_length=2, max_length=2)] = param(
        [6, 6], unit="-", description="AprilGrid tag columns and rows (0 = no grid)."
    )
    aprilgrid_tag_m: float = param(
        0.088, unit="m", description="AprilGrid tag size (Kalibr default).", gt=0.0, le=1.0
    )
    aprilgrid_spacing: float = param(
        0.3, unit="-", description="Gap between tags as a fraction of the tag size.", ge=0.0, le=2.0
    )


class HarbourSection(Section):
    """The dark, cluttered harbour dock (the 'Dora dock' of section 9.2.4)."""

    width_m: float = param(
        12.0, unit="m", description="Distance between the two quay walls.", gt=2.0, le=200.0
    )
    wall_height_m: float = param(
        10.0, unit="m", description="Height of the quay walls above the bottom.", gt=0.5
    )
    clutter: int = param(
        60, unit="-", description="Debris items (blocks, beams, tyres) on the bottom.", ge=0
    )
    clutter_size_m: Vec2 = param(
        [0.2, 1.2], unit="m", description="Debris size range [min, max]."
    )
    pillars: int = param(6, unit="-", description="Concrete pillars along the walls.", ge=0)


class WorldSection(Section):
    """Which scene to build and what stands in it."""

    kind: Literal["seabed", "pool", "harbour"] = param(
        "seabed", unit="enum", description="Scene generator."
    )
    extent_x_m: Vec2 = param(
        [-10.0, 10.0], unit="m", description="North extent [min, max] of the seabed."
    )
    extent_y_m: Vec2 = param(
        [-10.0, 10.0], unit="m", description="East extent [min, max] of the seabed."
    )
    seabed: SeabedSection = SeabedSection()
    pool: PoolSection = PoolSection()
    harbour: HarbourSection = HarbourSection()
    pipes: list[PipeSection] = param([], unit="-", description="Pipelines.")
    structures: list[StructureSection] = param([], unit="-", description="Subsea structures.")
    docks: list[DockSection] = param([], unit="-", description="Docking stations.")

    @model_validator(mode="after")
    def _extent(self) -> WorldSection:
        for key in ("extent_x_m", "extent_y_m"):
            lo, hi = getattr(self, key)
            if not hi - lo >= 1.0:
                raise ValueError(f"{key} must be [min, max] with max - min >= 1 m, got {[lo, hi]}")
        return self


class CameraModelSection(Section):
    """Stereo camera simulation: calibration file, mounting and image-formation options."""

    sensors_file: str = param(
        "../sensors/stereo_rig.toml",
        unit="path",
        description="Sensors file with the camera calibration, relative to the scenario file.",
    )
    preset: Literal["full", "half", "quarter"] = param(
        "full",
        unit="enum",
        description="Resolution: full 644 x 482, half 322 x 241 or quarter 161 x 120 (intrinsics "
        "scaled). On one core of an AMD EPYC VM (right_view 'warp') the pool renders at about "
        "0.9x real time in full, 3.2x in half and 8x in quarter; the pipe field at about 0.6x, "
        "1.5x and 4.2x (benchmarks/bench_sim.py).",
    )
    color: Literal["rgb", "mono"] = param(
        "rgb", unit="enum", description="RGB images (Blackfly 13S2C) or single-channel grey."
    )
    mount_position_m: Vec3 = param(
        [0.1, -0.06, 0.0],
        unit="m",
        description="Left-camera centre in the carrying body frame (FRD).",
    )
    mount_pitch_deg: float = param(
        0.0,
        unit="deg",
        description="Camera tilt about body y, negative looks down (optical axis = body x at 0).",
        ge=-90.0,
        le=90.0,
    )
    exposure: float = param(
        1.0, unit="-", description="Gain from scene radiance to sensor signal.", gt=0.0, le=100.0
    )
    auto_exposure: bool = param(
        True,
        unit="-",
        description="Scale the gain so that a grey seabed 2 m away reads mid-grey, given the "
        "daylight at the camera depth and the lamps.",
    )
    max_gain: float = param(
        40.0, unit="-", description="Largest auto-exposure gain (sensor limit).", ge=1.0, le=1000.0
    )
    read_noise: float = param(
        1.5, unit="DN", description="Read-noise standard deviation.", ge=0.0, le=50.0
    )
    shot_noise: float = param(
        0.6, unit="DN^0.5", description="Photon-noise factor (sigma = k sqrt(signal)).", ge=0.0
    )
    motion_blur: bool = param(
        False, unit="-", description="Integrate camera motion over the shutter time."
    )
    vignetting: float = param(
        0.25, unit="-", description="Brightness loss at the image corners.", ge=0.0, le=1.0
    )
    right_view: Literal["render", "warp"] = param(
        "warp",
        unit="enum",
        description="How the right camera is rendered: 'render' ray-casts it completely like "
        "the left; 'warp' re-projects the left view's surface radiance through its depth into "
        "the right camera and ray-casts only the pixels that get no sample (disocclusions, "
        "depth edges, the image border the left camera does not see, 4-10 % of the pixels), "
        "then applies the right camera's own water path, snow, exposure, noise and encoding. "
        "'warp' is 1.1-1.4x faster per stereo pair; its images differ from 'render' by 0.3-1.1 "
        "grey levels on average (0.5-1.5 % of the radiance, texture resampling), disparities "
        "by < 0.05 px (usm_autonomy/sim/view_warp.py, benchmarks/bench_sim.py --quality).",
    )


class ImuModelSection(Section):
    """STIM300 model of eqs. (4.1)-(4.3) with the noise of table 4.2 (exponents restored)."""

    gyro_noise_density: float = param(
        4.0e-5,
        unit="rad/s/sqrt(Hz)",
        description="Angular random walk sigma_gamma,gyro (table 4.2: 4e-5).",
        ge=0.0,
    )
    gyro_bias_random_walk: float = param(
        1.0e-6,
        unit="rad/s^2/sqrt(Hz)",
        description="Angular-rate random walk sigma_w,gyro (table 4.2: 1e-6).",
        ge=0.0,
    )
    accel_noise_density: float = param(
        4.7e-4,
        unit="m/s^2/sqrt(Hz)",
        description="Velocity random walk sigma_gamma,acc (table 4.2: 4.7e-4).",
        ge=0.0,
    )
    accel_bias_random_walk: float = param(
        3.0e-5,
        unit="m/s^3/sqrt(Hz)",
        description="Acceleration random walk sigma_w,acc (table 4.2: 3e-5).",
        ge=0.0,
    )
    gyro_bias_initial: float = param(
        5.0e-5, unit="rad/s", description="Std of the turn-on gyro bias per axis.", ge=0.0
    )
    accel_bias_initial: float = param(
        2.0e-3, unit="m/s^2", description="Std of the turn-on accelerometer bias.", ge=0.0
    )
    lowpass_hz: float = param(
        16.0,
        unit="Hz",
        description="STIM300 internal low-pass -3 dB frequency on the true signal (0 = off).",
        ge=0.0,
        le=262.0,
    )
    gravity_m_s2: float = param(
        9.81, unit="m/s^2", description="Local gravity magnitude.", gt=9.0, lt=10.5
    )


class PressureModelSection(Section):
    """Honeywell PX3 on the STIM300 AUX input: eq. (4.5) and the section 4.3.3 calibration."""

    noise_pa: float = param(
        50.0, unit="Pa", description="White-noise sigma of v_pressure in eq. (4.5).", ge=0.0
    )
    voltage_min_v: float = param(
        0.5, unit="V", description="Lower rail of the ratiometric output.", ge=0.0
    )
    voltage_max_v: float = param(
        4.5, unit="V", description="Upper rail of the ratiometric output.", gt=0.0, le=5.0
    )


class RigSection(Section):
    """Hand-held sensor rig on a stick (thesis datasets): one scripted trajectory."""

    trajectory: Literal["lin", "rot", "map", "static"] = param(
        "lin",
        unit="enum",
        description="lin: planar translation; rot: translation with one fast rotation; map: "
        "coverage of the whole pool; static: at rest.",
    )
    length_m: float = param(
        19.2, unit="m", description="Total path length (table 9.1).", ge=0.0, le=10000.0
    )
    duration_s: float = param(
        58.0, unit="s", description="Sequence duration (table 9.1).", gt=1.0, le=86400.0
    )
    speed_factor: float = param(
        1.0,
        unit="-",
        description="Peak-to-mean speed shaping: > 1 moves faster between longer pauses.",
        ge=1.0,
        le=3.0,
    )
    rotation_axis: Literal["yaw", "pitch", "roll"] = param(
        "yaw", unit="enum", description="Axis of the single rotation of a rot sequence."
    )
    rotation_deg: float = param(
        90.0, unit="deg", description="Angle of the single rotation.", ge=0.0, le=360.0
    )
    peak_rate_rad_s: float = param(
        1.0, unit="rad/s", description="Peak rate of the single rotation.", gt=0.0, le=10.0
    )
    height_m: float = param(
        0.5, unit="m", description="Rig height above the floor.", gt=0.05, le=100.0
    )
    look_down_deg: float = param(
        55.0, unit="deg", description="Downward pitch of the rig.", ge=0.0, le=85.0
    )
    margin_m: float = param(
        0.6, unit="m", description="Closest approach of the path to the pool walls.", ge=0.0
    )
    shake_m: float = param(
        0.004, unit="m", description="Amplitude of the walking bob of the rig.", ge=0.0, le=0.1
    )
    shake_rad: float = param(
        0.01, unit="rad", description="Amplitude of the hand tremor in attitude.", ge=0.0, le=0.3
    )


class CurrentSection(Section):
    """Ocean current on the base: constant plus a first-order Gauss-Markov part (NED)."""

    constant_m_s: Vec3 = param(
        [0.0, 0.0, 0.0], unit="m/s", description="Constant current velocity (NED)."
    )
    random_walk_m_s: float = param(
        0.0,
        unit="m/s",
        description="Stationary std of the slowly varying part per axis.",
        ge=0.0,
        le=2.0,
    )
    time_constant_s: float = param(
        120.0, unit="s", description="Correlation time of the slowly varying part.", gt=0.0
    )
    vertical: bool = param(False, unit="-", description="Let the varying part act on z too.")


class UsmSection(Section):
    """Kinematic USM (eq. (15.28)) driven by the control module's commands."""

    vehicle_file: str = param(
        "../vehicle/usm_10link.toml",
        unit="path",
        description="Vehicle geometry file, relative to the scenario file.",
    )
    start_m: Vec3 = param(
        [0.0, 0.0, 18.0], unit="m", description="Initial base position (NED)."
    )
    start_yaw_deg: float = param(0.0, unit="deg", description="Initial base heading.")
    step_s: float = param(
        0.004,
        unit="s",
        description="Fixed Euler integration step h of eq. (15.28) (the thesis used 1 ms; 4 ms "
        "is two steps per IMU sample).",
        gt=0.0,
        le=0.02,
    )
    response_s: float = param(
        0.1,
        unit="s",
        description="First-order lag from commanded to actual twist (0 = perfect tracking).",
        ge=0.0,
        le=10.0,
    )
    command_timeout_s: float = param(
        1.0,
        unit="s",
        description="A command older than this is treated as zero (stop).",
        gt=0.0,
        le=60.0,
    )
    sensor_link: Literal["head", "base"] = param(
        "head", unit="enum", description="Link that carries the cameras and the IMU."
    )
    current: CurrentSection = CurrentSection()


class TruthSection(Section):
    """Ground truth and the idealised 'perfect perception' output."""

    perception_range_m: float = param(
        7.0, unit="m", description="Range of the ground-truth point cloud (sonar map).", gt=0.0
    )
    cloud_resolution_m: float = param(
        0.2, unit="m", description="Spacing of the world surface samples.", ge=0.02, le=5.0
    )
    cloud_rate_hz: float = param(
        2.0, unit="Hz", description="Rate of the perfect-perception cloud.", gt=0.0, le=50.0
    )
    min_box_px: int = param(
        30, unit="px", description="Visible pixels an object needs to get a 2D box.", ge=1
    )


class SimNodeSection(Section):
    """How the simulator node behaves inside ``usm-autonomy run``."""

    render: bool = param(True, unit="-", description="Render and publish stereo images.")
    lockstep: bool = param(
        True,
        unit="-",
        description="Wait for a frame's rendering before the next trigger (no dropped frames, "
        "sensor output may lag the clock) instead of dropping frames.",
    )
    oracle: Literal["auto", "on", "off"] = param(
        "auto",
        unit="enum",
        description="Publish ground-truth odometry (source 'oracle'); auto = when the mission's "
        "localisation is 'oracle'.",
    )
    stim300_link: str = param(
        "",
        unit="path",
        description="Also write STIM300 datagrams to a pty reachable through this symlink "
        "('' = none).",
    )
    publish_imu: bool = param(
        True, unit="-", description="Publish IMU and depth samples on the bus directly."
    )


class ScenarioFile(Section):
    """One simulator scenario."""

    name: str = param("scenario", unit="-", description="Scenario name.", min_length=1)
    description: str = param("", unit="-", description="What the scenario is for.")
    seed: int = param(1, unit="-", description="Seed of every random draw.", ge=0)
    duration_s: float = param(
        60.0, unit="s", description="Default length of an export.", gt=0.0, le=86400.0
    )
    platform: Literal["rig", "usm"] = param(
        "usm", unit="enum", description="Sensor carrier: hand-held rig or the kinematic USM."
    )
    world: WorldSection = WorldSection()
    water: WaterSection = WaterSection()
    lights: LightsSection = LightsSection()
    camera: CameraModelSection = CameraModelSection()
    imu: ImuModelSection = ImuModelSection()
    pressure: PressureModelSection = PressureModelSection()
    rig: RigSection = RigSection()
    usm: UsmSection = UsmSection()
    truth: TruthSection = TruthSection()
    node: SimNodeSection = SimNodeSection()

    @model_validator(mode="after")
    def _rig_in_pool(self) -> ScenarioFile:
        if self.platform == "rig" and self.world.kind == "pool":
            lx, ly, depth = self.world.pool.size_m
            if 2.0 * self.rig.margin_m >= min(lx, ly):
                raise ValueError(f"rig.margin_m {self.rig.margin_m} leaves no room in the pool")
            if self.rig.height_m >= depth:
                raise ValueError(
                    f"rig.height_m {self.rig.height_m} must be below the water depth {depth}"
                )
        return self


register_kind("scenario", ScenarioFile, "scenarios")


def scenario_dir() -> Path:
    """``configs/scenarios`` of the source tree."""
    return Path(__file__).resolve().parents[2] / "configs" / "scenarios"


def scenario_path(name: str | Path) -> Path:
    """Path of a scenario given by file path or by name in :func:`scenario_dir`."""
    p = Path(name)
    if p.suffix == ".toml" or p.exists():
        return p
    return scenario_dir() / f"{name}.toml"


def load_scenario(name: str | Path) -> tuple[ScenarioFile, Path]:
    """Validate a scenario file; returns the model and its path (for relative references)."""
    path = scenario_path(name)
    if not path.exists():
        known = ", ".join(list_scenarios()) or "none"
        raise ConfigError([f"{path}: no such scenario (known: {known})"])
    return load_file(path, ScenarioFile), path


def list_scenarios() -> list[str]:
    """Names of the scenarios shipped in :func:`scenario_dir`."""
    d = scenario_dir()
    return sorted(p.stem for p in d.glob("*.toml")) if d.is_dir() else []
