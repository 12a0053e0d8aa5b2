"""A procedural driving world: road scenes rendered with numpy and cv2.

A pinhole camera at height ``h`` looks down a flat two-lane road and drives
in the right lane. Image row ``v`` below the horizon row ``v_h`` sees the
ground at distance ``z = f * h / (v - v_h)``; the centre of the car's lane at
that distance sits at lateral position ``x(z) = x0 - c * K * z**2 / 2`` (``c``
in [-1, 1] is the curve ahead, positive to the left; ``x0`` the car's offset
from its lane centre). Because
every ground quantity depends on the row only, a frame is a handful of
per-row vectors broadcast across the columns, which keeps rendering at a few
milliseconds per frame.

The label is what a driver would steer: proportional to the curve ahead, plus
a small correction back towards the lane centre, positive to the left (the
Udacity/DroNet sign). A network has to find and read the lane markings to
predict it; they bend with ``c`` and shift with ``x0``. The lane is drawn
between a centre line (dashed or solid, white or yellow) and a solid edge
line, with the oncoming lane, shoulders, poles and trees beside it.

Each :class:`World` fixes one silo's conditions: lighting (dawn, noon, night
with headlights), weather (clear, rain, fog, snow), camera height and pitch,
road width, marking style, scenery colours, and a steering bias (silos
favour left or right curves), so silos differ the way the paper's Carla
sequences do.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# cv2 is imported by the functions that draw, not here: dfl.data.synth (and through it every silo, for its
# DOMAINS_FILE name) imports this module, and a silo never renders a frame.

# Sharpest curve: radius 1/KAPPA_MAX = 40 m, a tight bend that shows well before the horizon.
KAPPA_MAX = 0.025
# Steering for c = 1 and for an offset of one road half-width, in radians.
ANGLE_PER_CURVE = 0.42
ANGLE_PER_OFFSET = 0.08
MAX_ANGLE = 0.5
Z_FAR = 160.0
FOCAL = 0.7  # focal length as a fraction of the frame width (about 71 degrees wide)

LIGHTINGS = ("noon", "dawn", "night")
WEATHERS = ("clear", "rain", "fog", "snow")
# Interleaved so that any first n silos already mix lights and weathers.
CONDITIONS = (
    ("noon", "clear"), ("night", "clear"), ("dawn", "fog"), ("noon", "rain"),
    ("dawn", "snow"), ("night", "rain"), ("noon", "fog"), ("dawn", "clear"),
    ("night", "fog"), ("noon", "snow"), ("dawn", "rain"), ("night", "snow"),
)  # fmt: skip


@dataclass(frozen=True)
class Light:
    """How a time of day colours the scene (RGB in [0, 1])."""

    sky_top: tuple[float, float, float]
    sky_horizon: tuple[float, float, float]
    ambient: float
    tint: tuple[float, float, float]
    headlights: float
    sensor_noise: float


LIGHTS = {
    "noon": Light((0.30, 0.50, 0.90), (0.75, 0.85, 0.95), 1.00, (1.00, 1.00, 1.00), 0.0, 0.012),
    "dawn": Light((0.25, 0.22, 0.45), (0.95, 0.60, 0.35), 0.60, (1.10, 0.85, 0.70), 0.0, 0.020),
    "night": Light((0.01, 0.01, 0.03), (0.04, 0.05, 0.09), 0.07, (0.80, 0.85, 1.00), 1.1, 0.030),
}


@dataclass(frozen=True)
class World:
    """One silo's fixed conditions; see :func:`make_world`."""

    lighting: str
    weather: str
    camera_height: float  # metres
    pitch: float  # radians, positive looks down (moves the horizon up)
    lane_half_width: float  # metres
    dashed_centre: bool
    line_colour: tuple[float, float, float]
    asphalt: float
    grass: tuple[float, float, float]
    fog_distance: float  # metres at which fog reaches 63 %
    pole_spacing: float  # metres
    steering_bias: float  # mean of c, in [-1, 1]
    skyline: np.ndarray = field(repr=False, compare=False)

    def describe(self) -> dict[str, object]:
        """The parameters as plain JSON values."""
        return {
            "lighting": self.lighting,
            "weather": self.weather,
            "camera_height_m": round(self.camera_height, 3),
            "camera_pitch_rad": round(self.pitch, 4),
            "lane_half_width_m": round(self.lane_half_width, 3),
            "dashed_centre_line": self.dashed_centre,
            "fog_distance_m": round(self.fog_distance, 1),
            "steering_bias": round(self.steering_bias, 3),
        }


def make_world(condition: tuple[str, str], steering_bias: float, rng: np.random.Generator) -> World:
    """Draw a world's camera, road and scenery for a (lighting, weather) condition."""
    lighting, weather = condition
    fog = {"fog": rng.uniform(18.0, 35.0), "rain": rng.uniform(60.0, 90.0), "snow": rng.uniform(45.0, 70.0)}
    yellow = rng.random() < 0.4
    import cv2

    # Mountains/treeline on the horizon, smoothed noise sampled across a wide panorama.
    skyline = cv2.GaussianBlur(rng.random((1, 2048)).astype(np.float32), (0, 0), 25).ravel()
    skyline = (skyline - skyline.min()) / (np.ptp(skyline) + 1e-6)
    return World(
        lighting=lighting,
        weather=weather,
        camera_height=float(rng.uniform(1.1, 2.2)),
        pitch=float(rng.uniform(-0.03, 0.07)),
        lane_half_width=float(rng.uniform(1.5, 2.2)),
        dashed_centre=bool(rng.random() < 0.7),
        line_colour=(0.95, 0.8, 0.2) if yellow else (0.95, 0.95, 0.95),
        asphalt=float(rng.uniform(0.22, 0.4)),
        grass=tuple(float(x) for x in rng.uniform((0.15, 0.3, 0.08), (0.4, 0.5, 0.2))),
        fog_distance=float(fog.get(weather, rng.uniform(250.0, 400.0))),
        pole_spacing=float(rng.uniform(10.0, 25.0)),
        steering_bias=float(steering_bias),
        skyline=skyline,
    )


def steering_angle(curve: float, offset: float, world: World) -> float:
    """The label for a frame: follow the curve, and drift back towards the lane centre.

    ``offset`` is where the lane centre lies, in metres to the car's right; a
    centre to the right means the car is left of it and must steer right
    (negative).
    """
    angle = ANGLE_PER_CURVE * curve - ANGLE_PER_OFFSET * offset / world.lane_half_width
    return float(np.clip(angle, -MAX_ANGLE, MAX_ANGLE))


def _soft_band(distance_px: np.ndarray, half_px: np.ndarray) -> np.ndarray:
    """Anti-aliased coverage of a band of half-width ``half_px`` at ``distance_px`` from its axis."""
    coverage = np.clip(half_px + 0.5 - distance_px, 0.0, 1.0)
    # A band thinner than a pixel covers only part of it.
    return coverage * np.minimum(2.0 * half_px, 1.0)


def render(
    world: World, curve: float, offset: float, travelled: float, rng: np.random.Generator, width: int, height: int
) -> np.ndarray:
    """Render one RGB frame, ``uint8`` ``(height, width, 3)``.

    Args:
        world: the silo's conditions.
        curve: road curvature ahead in [-1, 1], positive to the left.
        offset: lane centre's lateral position, metres to the right of the car.
        travelled: distance driven so far, metres (moves dashes and poles).
        rng: per-frame noise (texture, trees, rain, snow).
        width, height: frame size in pixels.
    """
    import cv2

    light = LIGHTS[world.lighting]
    f = FOCAL * width
    horizon = height * 0.42 - world.pitch * f
    rows = np.arange(height, dtype=np.float32) + 0.5
    cols = np.arange(width, dtype=np.float32) + 0.5
    drop = rows - horizon
    ground = drop > 0.5
    z = np.where(ground, f * world.camera_height / np.maximum(drop, 0.5), Z_FAR).astype(np.float32)
    z = np.minimum(z, Z_FAR)
    px_per_m = f / z
    centre_m = offset - 0.5 * curve * KAPPA_MAX * z * z
    centre_px = width / 2 + centre_m * px_per_m
    # Signed pixel distance from the lane centre (positive to the right), (H, W).
    side_px = cols[None, :] - centre_px[:, None]
    m = px_per_m[:, None]
    lane = world.lane_half_width * m
    # The road spans the oncoming lane and ours: centred one lane-half to the left.
    from_road_axis = np.abs(side_px + lane)
    road_half = 2.0 * lane + 0.3 * m
    snowy = world.weather == "snow"

    # Ground albedo: grass with perspective stripes, gravel shoulder, asphalt, markings.
    stripes = 0.08 * np.sin((z + travelled) * 1.3)[:, None]
    texture = 0.06 * rng.standard_normal((height, width), dtype=np.float32)
    grass = np.array((0.85, 0.87, 0.9) if snowy else world.grass, dtype=np.float32)
    image = grass * (1.0 + stripes + texture)[..., None]
    shoulder = _soft_band(from_road_axis, road_half + 0.9 * m)
    image += (np.float32(0.8 if snowy else 0.5) - image) * shoulder[..., None] * 0.8
    road = _soft_band(from_road_axis, road_half)
    asphalt = world.asphalt * (1.0 + 0.5 * texture)
    if snowy:
        # Packed snow creeps in from the road's edges.
        asphalt = asphalt + 0.4 * np.clip(from_road_axis / np.maximum(road_half, 1e-3) - 0.6, 0.0, 1.0)
    image += (asphalt[..., None] - image) * road[..., None]
    line_half = 0.075 * m
    edges = np.maximum(
        _soft_band(np.abs(side_px - lane), line_half), _soft_band(np.abs(side_px + 3.0 * lane), line_half)
    )
    centre = _soft_band(np.abs(side_px + lane), line_half)
    if world.dashed_centre:
        centre = centre * (((z + travelled) % 9.0) < 3.0)[:, None]
    edges = edges * ground[:, None]
    centre = centre * ground[:, None]
    image += (np.float32(0.95) - image) * edges[..., None]
    image += (np.array(world.line_colour, dtype=np.float32) - image) * centre[..., None]
    lines = np.maximum(edges, centre)

    # Light: ambient everywhere; at night headlights fall off with distance and sideways.
    lit = np.full((height, width), light.ambient, dtype=np.float32)
    if light.headlights:
        lateral = (cols[None, :] - width / 2) / px_per_m[:, None]
        lit += light.headlights * np.exp(-z / 22.0)[:, None] * np.exp(-((lateral / 6.0) ** 2))
        # Retroreflective paint catches the beams much farther out than asphalt does.
        lit += 0.6 * light.headlights * lines * np.exp(-z / 60.0)[:, None]
    image *= lit[..., None] * np.array(light.tint, dtype=np.float32)

    # Sky and skyline above the horizon.
    sky_rows = ~ground
    t = np.clip((horizon - rows) / max(horizon, 1.0), 0.0, 1.0)[:, None]
    sky = np.array(light.sky_horizon, np.float32) * (1 - t) + np.array(light.sky_top, np.float32) * t
    clouds = cv2.resize(rng.random((3, 6)).astype(np.float32), (width, height), interpolation=cv2.INTER_CUBIC)
    sky = sky[:, None, :] * (0.9 + 0.2 * clouds[..., None])
    shift = int(travelled * 2.0 + curve * 300.0) % (len(world.skyline) - width)
    hills = horizon - world.skyline[shift : shift + width] * height * 0.12
    hill_mask = (rows[:, None] > hills[None, :]) & sky_rows[:, None]
    # Distant hills: the scenery's colour, darkened by the light and hazed towards the sky.
    hill_colour = np.array(world.grass, np.float32) * 0.6 * light.ambient
    hill_colour = hill_colour + 0.4 * np.array(light.sky_horizon, np.float32)
    sky = np.where(hill_mask[..., None], hill_colour, sky)
    image = np.where(sky_rows[:, None, None], sky, image)

    _draw_roadside(image, world, light, curve, offset, travelled, rng, f, horizon)

    # Fog and haze thicken with distance; the sky takes the fog's colour.
    fog_colour = np.array((0.7, 0.72, 0.75) if light.ambient > 0.3 else (0.08, 0.08, 0.1), np.float32)
    fog_colour *= np.array(light.tint, np.float32)
    thickness = np.where(ground, 1.0 - np.exp(-z / world.fog_distance), 1.0 - np.exp(-Z_FAR / world.fog_distance))
    image += (fog_colour - image) * thickness[:, None, None]

    _draw_weather(image, world, rng, width, height)
    image += light.sensor_noise * rng.standard_normal(image.shape, dtype=np.float32)
    return (np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def _draw_roadside(
    image: np.ndarray, world: World, light: Light, curve: float, offset: float, travelled: float,
    rng: np.random.Generator, f: float, horizon: float,
) -> None:
    """Draw poles and trees, farthest first, so nearer ones cover them."""
    import cv2

    height, width = image.shape[:2]
    objects = []  # (z, lateral metres, kind)
    first = world.pole_spacing - travelled % world.pole_spacing
    for z in np.arange(first, 90.0, world.pole_spacing):
        objects.append((z, world.lane_half_width + 1.5, "pole"))
    for _ in range(rng.poisson(6)):
        # Beyond the right edge, or beyond the oncoming lane on the left.
        right = rng.random() < 0.5
        gap = rng.uniform(4.0, 15.0)
        lateral = world.lane_half_width + gap if right else -3.0 * world.lane_half_width - gap
        objects.append((rng.uniform(6.0, 90.0), lateral, "tree"))
    for z, lateral, kind in sorted(objects, reverse=True):
        px_per_m = f / z
        x = offset - 0.5 * curve * KAPPA_MAX * z * z + lateral
        u = width / 2 + x * px_per_m
        base = horizon + f * world.camera_height / z
        shade = light.ambient + light.headlights * np.exp(-z / 22.0) * 0.6
        if kind == "pole":
            colour = tuple(float(c) * shade for c in (0.85, 0.85, 0.8))
            top = base - 2.5 * px_per_m
            half = max(0.06 * px_per_m, 0.5)
            cv2.rectangle(image, (int(u - half), int(top)), (int(u + half), int(base)), colour, -1, cv2.LINE_AA)
        else:
            trunk = tuple(float(c) * shade for c in (0.3, 0.2, 0.1))
            crown = tuple(float(c) * shade * 0.8 for c in world.grass)
            top = base - 3.0 * px_per_m
            half = max(0.2 * px_per_m, 0.5)
            cv2.rectangle(image, (int(u - half), int(top)), (int(u + half), int(base)), trunk, -1, cv2.LINE_AA)
            radius = max(int(1.8 * px_per_m), 1)
            cv2.circle(image, (int(u), int(top)), radius, crown, -1, cv2.LINE_AA)


def _draw_weather(image: np.ndarray, world: World, rng: np.random.Generator, width: int, height: int) -> None:
    """Rain streaks or snowflakes in front of the scene, scaled to the frame size."""
    import cv2

    area = width * height / (320 * 240)
    if world.weather == "rain":
        overlay = np.zeros_like(image)
        slant = rng.uniform(-0.3, 0.3)
        for _ in range(int(180 * area)):
            x, y = rng.uniform(0, width), rng.uniform(0, height)
            length = rng.uniform(0.03, 0.08) * height
            cv2.line(overlay, (int(x), int(y)), (int(x + slant * length), int(y + length)), (0.7, 0.72, 0.78), 1)
        image += (overlay - image) * (overlay[..., :1] > 0) * 0.35
    elif world.weather == "snow":
        for _ in range(int(250 * area)):
            centre = (int(rng.uniform(0, width)), int(rng.uniform(0, height)))
            radius = max(int(rng.uniform(0.002, 0.008) * width), 1)
            cv2.circle(image, centre, radius, (0.9, 0.9, 0.92), -1, cv2.LINE_AA)
