"""Typed generator presets (``configs/synthetic/*.yaml``), read with :func:`dgslam.config.load_typed`.

World frame of every preset: z up, the room spans ``[0, size_x] x [0, size_y] x [0, size_z]`` metres.
Every field's trailing comment is its documentation (meaning and unit).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass
class SensorConfig:
    profile: Literal["realistic", "ideal"] = "realistic"  # realistic = the hand-held Kinect v1 model (the [realistic] keys); ideal = generator 1.2's synchronised global-shutter sensor
    width: int = 640  # image width, pixels; fr3 intrinsics are scaled from 640 x 480 (pixel-centre convention)
    height: int = 480  # image height, pixels
    fps: float = 30.0  # frame rate, Hz (colour timestamps and ground truth; depth frames have their own times under realistic)
    t0: float = 1000.0  # timestamp of the first frame, seconds
    depth_min: float = 0.4  # metres; nearer surfaces read 0 (invalid)
    depth_max: float = 6.0  # metres; farther surfaces read 0 (invalid)
    noise: bool = True  # false = noise-free depth and colour (no noise, no dropouts; quantisation kept)
    depth_sigma_base: float = 0.0012  # metres; axial depth noise std at depth_min
    depth_sigma_quad: float = 0.0019  # metres per metre^2; std grows by this times (z - depth_min)^2
    depth_scale: float = 5000.0  # depth PNG units per metre (16-bit)
    edge_threshold: float = 0.04  # relative depth jump |dz|/z between 4-neighbours that marks a depth edge
    edge_dropout_width: int = 2  # pixels; band around depth edges where readings may drop out
    edge_dropout_prob: float = 0.5  # probability that a reading inside the edge band drops out (reads 0)
    random_dropout_prob: float = 0.002  # probability that any other reading drops out
    color_noise: float = 2.0  # ideal only: std of additive colour noise, 8-bit units (realistic: shot_noise / read_noise)
    # --- [realistic] colour timing: a colour timestamp (and its ground-truth pose) is the mid-exposure instant of the middle row
    exposure_ms: float = 12.0  # [realistic] exposure time of every row, ms (motion blur: sub-frame renders averaged in linear light); 0 = no blur
    readout_ms: float = 25.0  # [realistic] rolling shutter: time from the first row's exposure to the last row's, ms; 0 = global shutter
    blur_step_px: float = 2.0  # [realistic] pixels: most image motion between sub-frames (or rows of one object time band); sets their counts per frame
    max_subframes: int = 16  # [realistic] cap on the sub-frames averaged per colour frame
    # --- [realistic] depth stream: Kinect v1 depth is modelled as a global-shutter snapshot at its own timestamp (no readout skew, no blur)
    depth_offset_ms: float = 8.0  # [realistic] depth frame time minus colour frame time, ms (the Kinect's unsynchronised streams)
    depth_jitter_ms: float = 2.5  # [realistic] std of the per-frame jitter of that offset, ms (clipped at 3 std)
    # --- [realistic] exposure and colour pipeline: linear light -> gain -> vignetting -> optics blur -> noise -> Bayer mosaic/demosaic -> response curve -> 8 bit
    ae_target: float = 0.45  # [realistic] auto-exposure target: mean output brightness in [0, 1]
    ae_rate: float = 0.2  # [realistic] fraction of the log-brightness error the auto-exposure corrects per frame (reaction to the scene)
    ae_drift: float = 0.02  # [realistic] std of a per-frame random walk of the log gain (auto-exposure hunting)
    ae_gain_range: list[float] = field(default_factory=lambda: [0.25, 4.0])  # [realistic] limits of the auto-exposure gain
    vignetting: float = 0.3  # [realistic] relative light loss at the image corners (falloff 1 - v * (r / r_corner)^2)
    gamma: float = 2.2  # [realistic] camera response: output = linear^(1 / gamma); the renderer's colours are taken as output at gain 1
    shot_noise: float = 4.0  # [realistic] photon noise std at full scale, 8-bit linear units (std grows with sqrt(signal))
    read_noise: float = 1.0  # [realistic] signal-independent noise std, 8-bit linear units
    optics_blur_px: float = 0.3  # [realistic] std of the Gaussian lens blur, pixels; 0 = none
    sharpen: float = 0.7  # [realistic] amount of the camera's unsharp-mask edge enhancement on the output (gamma) image, radius sharpen_px; 0 = none
    sharpen_px: float = 1.0  # [realistic] std (pixels) of the blur the unsharp mask subtracts
    bayer: bool = True  # [realistic] sample through an RGGB Bayer mosaic and demosaic it (OpenCV edge-aware), as the Kinect's colour camera does
    # --- [realistic] depth: Kinect v1 disparity sensor
    disparity_focal_px: float = 580.0  # [realistic] IR camera focal length, pixels (disparity = focal * baseline / z)
    disparity_baseline: float = 0.075  # [realistic] projector-camera baseline, metres
    disparity_subpixel: int = 8  # [realistic] disparity steps per pixel (Kinect v1: 1/8 px), so the depth step is z^2 / (focal * baseline * subpixel)
    projector_shadow: bool = True  # [realistic] no depth where the IR projector (disparity_baseline to the left) is hidden: a band right of near objects
    depth_border: list[int] = field(default_factory=lambda: [15, 40, 48, 3])  # [realistic] pixels without depth at the left, top, right, bottom at 640 x 480 (scaled; TUM fr1 measured)
    flying_pixel_prob: float = 0.3  # [realistic] probability that a reading next to a depth edge mixes the near and far depths
    grazing_angle: list[float] = field(default_factory=lambda: [70.0, 85.0])  # [realistic] degrees between ray and surface normal: holes start at the first, every reading is lost at the second
    dark_return: float = 0.03  # [realistic] IR return (reflectance x cos(incidence) / z^2, z in metres) below which readings drop out (more often the darker)
    glossy_objects: list[str] = field(default_factory=lambda: ["monitor", "cup"])  # [realistic] static objects with a glossy surface (names in the room builder)
    glossy_angle: float = 25.0  # [realistic] degrees: glossy surfaces seen closer to head-on than this saturate the IR camera (no reading)
    glossy_dropout_prob: float = 0.3  # [realistic] probability of a hole elsewhere on a glossy surface
    hole_blob_px: float = 2.0  # [realistic] std (pixels) of the smoothing of the random field behind grazing, dark and glossy holes (holes come in blobs)


@dataclass
class CameraPathConfig:
    center: list[float] = field(default_factory=lambda: [3.0, 0.8, 1.4])  # metres; mean camera position (world)
    look_at: list[float] = field(default_factory=lambda: [3.0, 3.5, 1.0])  # metres; point the camera looks at
    follow_look_at: bool = True  # true = keep looking at look_at while moving (sweeps); false = keep the orientation of center -> look_at
    trans_amplitude: list[float] = field(default_factory=lambda: [0.4, 0.2, 0.2])  # metres; half-extent of the position's wander about center along world x, y, z
    trans_speed: float = 0.2  # m/s; mean speed along the position's wander path
    rot_amplitude: list[float] = field(default_factory=lambda: [8.0, 5.0, 0.0])  # degrees; half-extent of yaw (about camera y), pitch (about x), roll (about the optical axis)
    rot_speed: float = 5.0  # deg/s; mean angular speed of the yaw/pitch/roll wander
    speed_variation: float = 0.3  # relative; speeds vary smoothly by up to this fraction (hand-held feel)
    components: int = 4  # sinusoids per axis in the smooth random wander paths (more = less regular)


@dataclass
class PriorConfig:
    dilate_px: int = 0  # pixels; grow (>0) or erode (<0) the person outlines of the semantic prior
    missed_frame_prob: float = 0.0  # probability that the prior of a frame is empty (segmenter miss)


@dataclass
class RoomConfig:
    size: list[float] = field(default_factory=lambda: [6.0, 5.0, 3.0])  # metres; room extent along x, y, z
    furniture: bool = True  # tables, shelves, boxes, posters, chairs; false = bare room
    texture_scale: float = 1.0  # multiplies every texture frequency (1 = about 2 cm finest detail)
    texture_contrast: float = 1.0  # multiplies the texture contrast and colour blotches of the room's surfaces (not the actors'); < 1 = plainer walls, desks and floors, as in real offices
    scene_seed: int = 0  # seed of textures and colours (the room looks the same for every sequence seed)
    clutter: int = 0  # sheets of paper, books and small boxes with hard-edged high-contrast patterns scattered on the two tables (desk clutter, as in real offices); 0 = none


@dataclass
class PersonConfig:
    waypoints: list[list[float]] = field(default_factory=lambda: [[1.0, 3.0], [5.0, 3.0]])  # metres; [x, y] floor points walked through in order
    speed: float = 1.0  # m/s walking speed
    start: float = 0.0  # seconds; time at which the person sets off from the first waypoint (before: standing)
    height: float = 1.75  # metres; body height (all limbs scale with it)
    loop: bool = True  # after the last waypoint walk the path back (ping-pong); false = stop there
    sit_at: int = -1  # waypoint index where the person sits on a chair (placed automatically); -1 = never
    sit_yaw: float = 0.0  # degrees; heading the seated person faces (world yaw about z, 0 = +x)
    sit_duration: float = 2.0  # seconds seated before standing up again
    look: int = 0  # clothing colour variant (any integer)


@dataclass
class BalloonConfig:
    center: list[float] = field(default_factory=lambda: [3.0, 2.5, 1.4])  # metres; middle of the region it drifts in
    amplitude: list[float] = field(default_factory=lambda: [0.8, 0.6, 0.4])  # metres; half-extent of the drift along x, y, z
    speed: float = 0.6  # m/s mean speed
    speed_variation: float = 0.6  # relative; erratic speed changes up to this fraction
    radius: float = 0.18  # metres
    components: int = 6  # sinusoids per axis of the drift path (more = more erratic)


@dataclass
class BoxConfig:
    waypoints: list[list[float]] = field(default_factory=lambda: [[1.5, 3.5], [4.5, 3.0]])  # metres; [x, y] floor points the box is pushed through
    size: list[float] = field(default_factory=lambda: [0.5, 0.4, 0.4])  # metres; box extent along its x, y, z
    speed: float = 0.4  # m/s pushing speed
    start: float = 0.0  # seconds; time the box starts moving
    loop: bool = True  # push it back along the path after the last waypoint
    lift: float = 0.0  # metres; height above the floor (0 = pushed along the floor, > 0 = carried)


@dataclass
class SyntheticPreset:
    name: str = ""  # preset name used in cache folders and the manifest; "" = the YAML file's stem
    seed: int = 0  # sequence seed: camera wander, balloon path, sensor noise, prior misses
    num_frames: int = 120  # frames to render
    static_points_spacing: float = 0.015  # metres; mean spacing of the static point cloud (area density 1/spacing^2)
    sensor: SensorConfig = field(default_factory=SensorConfig)  # camera model and noise
    camera: CameraPathConfig = field(default_factory=CameraPathConfig)  # hand-held trajectory
    prior: PriorConfig = field(default_factory=PriorConfig)  # semantic-prior imperfections
    room: RoomConfig = field(default_factory=RoomConfig)  # the static scene
    people: list[PersonConfig] = field(default_factory=list)  # walking people (in the semantic prior)
    balloons: list[BalloonConfig] = field(default_factory=list)  # balloons (dynamic, not in the prior)
    boxes: list[BoxConfig] = field(default_factory=list)  # pushed/carried boxes (dynamic, not in the prior)
