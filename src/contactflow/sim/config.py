"""SimConfig: everything that decides what a simulated episode looks like, with the ranges
that poses, cameras, colors and lighting are drawn from. An episode is a pure function of
``(SimConfig, seed)``."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from contactflow.core.errors import ValidationError
from contactflow.data.embodiments import get_embodiment
from contactflow.sim.objects import IN_DISTRIBUTION, validate_object_patterns

FAILURE_MODES = ("missed_grasp", "dropped", "knocked_over")
"""Scripted failures: a grasp offset that closes beside the object; a weak grasp that loses the
object in transit; an approach that sweeps through the object and knocks it over."""

MAX_FRAMES = 10_000
"""The longest episode simulated (frames): a bound on memory and time (10,000 frames = 21 min at 8 fps)."""


TASKS = ("pick", "push", "near_miss")
"""Task types of ``TaskVariation``: a pick-and-place (with the variations below), a
non-prehensile push with the open gripper (one finger slides the object along the table), and a
near-miss grasp (the fingers close 1-2 cm beside the object; no contact)."""


def _check_range(name: str, rng: tuple[float, float], lo: float | None = None, hi: float | None = None):
    if len(rng) != 2 or not rng[0] <= rng[1]:
        raise ValidationError(name, "a (min, max) pair with min <= max", repr(rng))
    if lo is not None and rng[0] < lo or hi is not None and rng[1] > hi:
        raise ValidationError(name, f"values within [{lo}, {hi}]", repr(rng))


@dataclass(frozen=True)
class PhaseDurations:
    """Durations of the scripted pick-and-place phases, seconds.

    Attributes:
        settle: robot at home, object settles on the table.
        approach: hand moves above the grasp point (pre-grasp height).
        descend: hand goes down to the grasp pose.
        close: fingers close.
        lift: hand lifts the object to the carry height.
        transit: hand carries the object above the target region.
        lower: hand lowers the object into the target region.
        release: fingers open.
        retreat: hand moves up and away.
    """

    settle: float = 0.25
    approach: float = 0.9
    descend: float = 0.6
    close: float = 0.4
    lift: float = 0.5
    transit: float = 1.0
    lower: float = 0.5
    release: float = 0.3
    retreat: float = 0.5

    @property
    def total(self) -> float:
        return float(sum(asdict(self).values()))

    def scaled(self, factor: float) -> PhaseDurations:
        return PhaseDurations(**{k: v * factor for k, v in asdict(self).items()})


@dataclass(frozen=True)
class CameraRanges:
    """Where the static exterior camera(s) are drawn from (uniformly, per episode).

    The camera looks at the midpoint between object and target region (plus ``target_jitter``),
    from a point on a sphere around it; azimuth 0 is in front of the robot (on the +x side,
    looking back at the base), positive azimuth turns counter-clockwise seen from above.

    Attributes:
        distance: eye-to-target distance, meters.
        azimuth_deg: azimuth of the eye around the target, degrees.
        elevation_deg: elevation of the eye above the table plane, degrees.
        fov_deg: vertical field of view, degrees.
        target_jitter: the look-at point moves by up to this much in x, y and z, meters.
        near: near clipping plane, meters (depth beyond [near, far] is not rendered).
        far: far clipping plane, meters.
    """

    distance: tuple[float, float] = (0.6, 0.85)
    azimuth_deg: tuple[float, float] = (-50.0, 50.0)
    elevation_deg: tuple[float, float] = (30.0, 55.0)
    fov_deg: tuple[float, float] = (45.0, 55.0)
    target_jitter: float = 0.04
    near: float = 0.05
    far: float = 4.0


@dataclass(frozen=True)
class AppearanceRanges:
    """Colors and lighting, drawn uniformly per episode.

    Attributes:
        randomize_colors: recolor table, tray, object and distractors (else keep model colors).
        object_saturation: HSV saturation of object colors (hue is uniform in [0, 1)).
        object_value: HSV value of object colors.
        table_gray: gray level of the table top (with a small random tint of up to 0.06).
        light_azimuth_deg: direction the light comes from, azimuth, degrees.
        light_elevation_deg: direction the light comes from, elevation, degrees.
        ambient: ambient coefficient of the TinyRenderer lighting.
        diffuse: diffuse coefficient.
        specular: specular coefficient.
        shadows: render shadows (slower).
    """

    randomize_colors: bool = True
    object_saturation: tuple[float, float] = (0.55, 1.0)
    object_value: tuple[float, float] = (0.55, 1.0)
    table_gray: tuple[float, float] = (0.45, 0.8)
    light_azimuth_deg: tuple[float, float] = (0.0, 360.0)
    light_elevation_deg: tuple[float, float] = (35.0, 80.0)
    ambient: tuple[float, float] = (0.45, 0.7)
    diffuse: tuple[float, float] = (0.3, 0.6)
    specular: tuple[float, float] = (0.0, 0.25)
    shadows: bool = False


@dataclass(frozen=True)
class WorkspaceRanges:
    """Where the target object, the tray and the distractors are placed (robot base frame, m).

    Attributes:
        object_x: x range of the object (forward from the robot base).
        object_y: y range of the object.
        tray_x: x range of the tray center.
        tray_y: y range of the tray center.
        min_separation: minimum distance between object and tray center (m).
        tray_scale: global scale of ``tray/traybox.urdf`` (1.0 = 0.6 m wide).
        object_scale: random scale factor of the object (on top of the fit to the gripper).
        max_grasp_fraction: the object is shrunk until its narrow horizontal side is at most this
            fraction of the gripper's open width.
        carry_height: height of the TCP above the table during transit (m).
        pregrasp_height: height above the grasp pose where the descent starts (m).
    """

    object_x: tuple[float, float] = (0.45, 0.62)
    object_y: tuple[float, float] = (-0.22, 0.22)
    tray_x: tuple[float, float] = (0.42, 0.62)
    tray_y: tuple[float, float] = (-0.3, 0.3)
    min_separation: float = 0.27
    tray_scale: float = 0.45
    object_scale: tuple[float, float] = (0.9, 1.1)
    max_grasp_fraction: float = 0.7
    carry_height: float = 0.22
    pregrasp_height: float = 0.12


@dataclass(frozen=True)
class TaskVariation:
    """What varies between episodes beyond the scene: the task type and the script's timing and
    approach. The default is the historic script (top-down pick-and-place on fixed phase times);
    ``VARIED_TASKS`` is the extraction benchmark's recipe. Drawn from a stream of its own, so the
    default leaves every historic episode bit-identical.

    Attributes:
        tasks: task types drawn uniformly per episode (``TASKS``).
        force_task: run exactly this task type instead of drawing.
        phase_jitter: each phase duration is scaled by U(1 - j, 1 + j), then all are rescaled to
            the episode's length (the grasp closes, lifts and releases on different frames).
        tilt_deg: the approach axis is tilted about the closing axis by U(range) degrees (tilted
            grasps; 0 = top-down).
        release_height: the object's bottom is released this far above the tray floor (m), U(range)
            (a higher release drops the object: releases at varied times and heights).
        near_miss_gap: gap (m) between the object and the fingers' side edge in ``near_miss``.
        push_distance: how far (m) the leading finger travels past first touching the object in ``push``.
        push_height: fingertip height in ``push`` as a fraction of the object's height.
        couple_fingers: couple the two finger joints with a gear constraint (the real Franka hand's
            fingers are coupled; pybullet's Panda fingers otherwise slide independently).
        grasp_height: the planned grasp point moves up by U(range) m (negative: lower on the object;
            the fingers stop on the table below about -0.015 m for the demo cube). The contact patch
            moves by about half the offset. One gripper at one grasp height always touches the
            object the same distance above its centre (demo cube: Panda 9 mm, Kuka-WSG50 0.5 mm);
            varying it keeps a world model from learning that distance as a constant.
    """

    tasks: tuple[str, ...] = ("pick",)
    force_task: str | None = None
    phase_jitter: float = 0.0
    tilt_deg: tuple[float, float] = (0.0, 0.0)
    release_height: tuple[float, float] = (0.015, 0.015)
    near_miss_gap: tuple[float, float] = (0.01, 0.02)
    push_distance: tuple[float, float] = (0.05, 0.09)
    push_height: float = 0.35
    couple_fingers: bool = False
    grasp_height: tuple[float, float] = (0.0, 0.0)

    @property
    def is_default(self) -> bool:
        return self == TaskVariation()


VARIED_TASKS = TaskVariation(tasks=TASKS, phase_jitter=0.35, tilt_deg=(-30.0, 30.0), release_height=(0.015, 0.07),
                             couple_fingers=True)
"""The extraction benchmark's recipe: every task type, jittered timing, tilted approaches, varied
release heights, coupled fingers (``contactflow simulate --varied``)."""


@dataclass(frozen=True)
class SimConfig:
    """One recipe for simulated pick-and-place episodes.

    Attributes:
        embodiment: registered embodiment name (``"panda"``, ``"kuka_wsg50"``).
        objects: target object names or patterns (``"duck"``, ``"toys/*"``, ``"random_urdfs/*"``);
            one is drawn per episode. Default: the in-distribution catalog.
        failure_rate: probability that an episode runs one of ``failure_modes``.
        failure_modes: the scripted failures to draw from (see ``FAILURE_MODES``).
        force_failure_mode: run exactly this mode (``"none"`` = a clean attempt) instead of drawing.
        width: image width, pixels.
        height: image height, pixels.
        fps: recorded frames per second (physics always runs at ``physics_hz``).
        physics_hz: simulation step rate.
        control_hz: rate at which inverse kinematics updates the arm's joint targets.
        phases: phase durations; the episode lasts their sum.
        num_frames: if set, phases are scaled so the episode records exactly this many frames.
        num_exterior_cameras: static exocentric cameras (``"exterior"``, ``"exterior_2"`` ...).
        wrist_camera: also record a camera rigidly mounted on the hand (``"wrist"``, moving).
        wrist_fov_deg: vertical field of view of the wrist camera.
        stereo_baseline_m: 0 (off) or the baseline (m) of a second, right view of every exterior
            camera: ``"<name>_right"`` (RGB only) is rendered at the left camera's pose moved this
            far along its x axis (same intrinsics: a rectified pair), and ``metadata["stereo"]``
            lists the pairs for ``backends.depth.add_stereo_depth`` (``extract --depth sgbm``).
        camera: exterior camera ranges.
        appearance: color and lighting ranges.
        workspace: placement ranges.
        distractors: (min, max) number of distractor objects, drawn uniformly.
        distractor_objects: pool of distractor names/patterns (default: the in-distribution set).
        object_mass: mass given to the object and distractors, kg.
        object_friction: lateral friction of the object, finger pads and tray.
        contact_patch_distance: a surface sample belongs to a finger's contact patch when it lies
            within this distance (m) of the finger's collision geometry while that finger touches
            the object (5 mm).
        surface_density_per_cm2: surface samples per square centimeter of object surface.
        max_surface_points: cap on the number of surface samples per object.
        record_depth: record metric depth.
        record_segmentation: record the segmentation.
        variation: task type, timing and approach variation (``TaskVariation``).
        grasp_offset: (along the object's long side, along the closing direction, up) offset of
            the planned grasp point, meters (a perturbed plan; (0, 0, 0) = the scripted grasp).
        place_offset: (x, y) world offset of the planned place point, meters.
    """

    embodiment: str = "panda"
    objects: tuple[str, ...] = ()
    failure_rate: float = 0.25
    failure_modes: tuple[str, ...] = FAILURE_MODES
    force_failure_mode: str | None = None
    width: int = 320
    height: int = 240
    fps: float = 8.0
    physics_hz: int = 240
    control_hz: int = 60
    phases: PhaseDurations = field(default_factory=PhaseDurations)
    num_frames: int | None = None
    num_exterior_cameras: int = 1
    wrist_camera: bool = False
    wrist_fov_deg: float = 70.0
    stereo_baseline_m: float = 0.0
    camera: CameraRanges = field(default_factory=CameraRanges)
    appearance: AppearanceRanges = field(default_factory=AppearanceRanges)
    workspace: WorkspaceRanges = field(default_factory=WorkspaceRanges)
    distractors: tuple[int, int] = (0, 2)
    distractor_objects: tuple[str, ...] = ()
    object_mass: float = 0.1
    object_friction: float = 1.5
    contact_patch_distance: float = 0.005
    surface_density_per_cm2: float = 40.0
    max_surface_points: int = 6000
    record_depth: bool = True
    record_segmentation: bool = True
    variation: TaskVariation = field(default_factory=TaskVariation)
    grasp_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    place_offset: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        if get_embodiment(self.embodiment).gripper_only:
            raise ValidationError("embodiment", "an embodiment with an arm description (the simulator drives the "
                                                "arm by inverse kinematics)",
                                  f"{self.embodiment!r}, a gripper-only description driven by a recorded end pose")
        object.__setattr__(self, "objects", validate_object_patterns(self.objects or IN_DISTRIBUTION))
        object.__setattr__(self, "distractor_objects",
                           validate_object_patterns(self.distractor_objects or IN_DISTRIBUTION))
        if not 0.0 <= self.failure_rate <= 1.0:
            raise ValidationError("failure_rate", "a probability in [0, 1]", repr(self.failure_rate))
        for m in self.failure_modes:
            if m not in FAILURE_MODES:
                raise ValidationError("failure_modes", f"names from {FAILURE_MODES}", repr(m))
        if self.failure_rate > 0 and not self.failure_modes:
            raise ValidationError("failure_modes", "at least one mode when failure_rate > 0", "()")
        if self.force_failure_mode not in (None, "none") + FAILURE_MODES:
            raise ValidationError("force_failure_mode", f"None, 'none' or one of {FAILURE_MODES}",
                                  repr(self.force_failure_mode))
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, int) or not 8 <= v <= 4096:
                raise ValidationError(name, "an integer number of pixels in [8, 4096]", repr(v))
        if not (self.fps > 0 and self.fps <= self.physics_hz):
            raise ValidationError("fps", f"a frame rate in (0, physics_hz={self.physics_hz}]", repr(self.fps))
        if not 0 < self.control_hz <= self.physics_hz:
            raise ValidationError("control_hz", f"a rate in (0, physics_hz={self.physics_hz}]", repr(self.control_hz))
        if self.num_frames is not None and (int(self.num_frames) != self.num_frames
                                            or not 2 <= self.num_frames <= MAX_FRAMES):
            raise ValidationError("num_frames", f"None or an integer in [2, {MAX_FRAMES}]", repr(self.num_frames))
        if not 1 <= self.num_exterior_cameras <= 8:
            raise ValidationError("num_exterior_cameras", "1 to 8", repr(self.num_exterior_cameras))
        if not (self.stereo_baseline_m == 0 or 0.01 <= self.stereo_baseline_m <= 1.0):
            raise ValidationError("stereo_baseline_m", "0 (no right view) or a baseline in [0.01, 1] m",
                                  repr(self.stereo_baseline_m))
        if self.frame_count > MAX_FRAMES:
            raise ValidationError("episode length", f"at most {MAX_FRAMES} frames (fps x phase durations)",
                                  f"{self.frame_count} frames")
        lo, hi = self.distractors
        if not 0 <= lo <= hi <= 6:
            raise ValidationError("distractors", "(min, max) with 0 <= min <= max <= 6", repr(self.distractors))
        if not 0.0 < self.contact_patch_distance <= 0.05:
            raise ValidationError("contact_patch_distance", "a distance in (0, 0.05] m",
                                  repr(self.contact_patch_distance))
        if self.surface_density_per_cm2 <= 0 or self.max_surface_points < 64:
            raise ValidationError("surface_density_per_cm2/max_surface_points", "> 0 and >= 64",
                                  f"{self.surface_density_per_cm2}, {self.max_surface_points}")
        if len(self.grasp_offset) != 3 or len(self.place_offset) != 2 or \
                not all(abs(float(v)) <= 0.2 for v in (*self.grasp_offset, *self.place_offset)):
            raise ValidationError("grasp_offset/place_offset", "3 and 2 offsets of at most 0.2 m",
                                  f"{self.grasp_offset}, {self.place_offset}")
        c = self.camera
        _check_range("camera.distance", c.distance, 0.2, 10.0)
        _check_range("camera.elevation_deg", c.elevation_deg, 5.0, 89.0)
        _check_range("camera.fov_deg", c.fov_deg, 10.0, 120.0)
        _check_range("camera.azimuth_deg", c.azimuth_deg)
        if not 0 < c.near < c.far:
            raise ValidationError("camera.near/far", "0 < near < far", f"{c.near}, {c.far}")
        v = self.variation
        if not v.tasks or any(k not in TASKS for k in v.tasks):
            raise ValidationError("variation.tasks", f"names from {TASKS}", repr(v.tasks))
        if v.force_task not in (None,) + TASKS:
            raise ValidationError("variation.force_task", f"None or one of {TASKS}", repr(v.force_task))
        if not 0.0 <= v.phase_jitter < 1.0:
            raise ValidationError("variation.phase_jitter", "a fraction in [0, 1)", repr(v.phase_jitter))
        _check_range("variation.tilt_deg", v.tilt_deg, -60.0, 60.0)
        _check_range("variation.release_height", v.release_height, 0.0, 0.2)
        _check_range("variation.near_miss_gap", v.near_miss_gap, 0.0, 0.1)
        _check_range("variation.push_distance", v.push_distance, 0.0, 0.3)
        _check_range("variation.grasp_height", v.grasp_height, -0.05, 0.05)
        a = self.appearance
        for name in ("object_saturation", "object_value", "table_gray", "ambient", "diffuse", "specular"):
            _check_range(f"appearance.{name}", getattr(a, name), 0.0, 1.0)

    @property
    def episode_phases(self) -> PhaseDurations:
        """Phase durations after fitting ``num_frames`` (if set)."""
        if self.num_frames is None:
            return self.phases
        return self.phases.scaled((self.num_frames - 1) / self.fps / self.phases.total)

    @property
    def frame_count(self) -> int:
        """Number of recorded frames: one at t = 0 and one every 1 / fps until the end."""
        if self.num_frames is not None:
            return int(self.num_frames)
        return int(round(self.phases.total * self.fps)) + 1

    def to_dict(self) -> dict:
        """JSON-serializable form (stored in each episode's metadata)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> SimConfig:
        d = dict(d)
        nested = {"phases": PhaseDurations, "camera": CameraRanges, "appearance": AppearanceRanges,
                  "workspace": WorkspaceRanges, "variation": TaskVariation}
        for key, kind in nested.items():
            if isinstance(d.get(key), dict):
                d[key] = kind(**{k: tuple(v) if isinstance(v, list) else v for k, v in d[key].items()})
        for key in ("objects", "failure_modes", "distractors", "distractor_objects", "grasp_offset", "place_offset"):
            if key in d and isinstance(d[key], list):
                d[key] = tuple(d[key])
        return cls(**d)
