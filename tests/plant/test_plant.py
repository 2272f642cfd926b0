"""The PyBullet plant: interface, determinism, open-loop dynamics, grip limits, camera.

All on the small `loop` layout (5 x 3 mats):

    C:0   S:0  S:0  S:0  C:270        y 2..3
    S:90  .    .    .    S:90         y 1..2
    C:90  S:0  G:0  S:0  C:180        y 0..1
    x 0..1                 x 4..5
"""

from __future__ import annotations

import hashlib
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from bench.plant.camera import CameraConfig, Pinhole
from bench.plant.simulator import ActuatorInput, DomainRandomisation, Plant, PlantConfig, PlantState
from track_tiles.layout import load_layout
from track_tiles.spec import DEFAULT_SPEC as TRACK
from vehicle_urdf import DEFAULT_CAR as CAR

REPO = Path(__file__).resolve().parents[2]
LOOP = load_layout("loop")
# The loop's north-west curve (C:0, mat x 0..1, y 2..3): driving clockwise, north up the west
# straight, it is a right turn round the mat's south-east corner (1, 2); its lane centre radius 0.40.
CURVE_CENTRE = np.array([1.0, 2.0])
RIGHT_LANE = 0.40


@pytest.fixture(scope="module")
def plant():
    with Plant(LOOP, PlantConfig()) as pl:
        yield pl


@pytest.fixture(scope="module")
def homography_plant():
    with Plant(LOOP, PlantConfig(camera=CameraConfig(backend="homography"))) as pl:
        yield pl


def drive(pl: Plant, commands, start=(1.0, 0.4, 0.0), speed=0.0) -> np.ndarray:
    pl.reset(*start, speed=speed)
    return np.array([pl.step(ActuatorInput(v, d)).as_tuple() for v, d in commands])


def circle_fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    a = np.c_[2 * x, 2 * y, np.ones_like(x)]
    cx, cy, c = np.linalg.lstsq(a, x * x + y * y, rcond=None)[0]
    return cx, cy, math.sqrt(c + cx * cx + cy * cy)


COLS = PlantState.field_names()


def col(series: np.ndarray, name: str) -> np.ndarray:
    return series[:, COLS.index(name)]


# ---------------------------------------------------------------------------- interface


def test_config_validation():
    with pytest.raises(ValueError, match="multiple"):
        PlantConfig(physics_hz=240, control_hz=50)
    assert PlantConfig().substeps == 4
    with pytest.raises(ValueError):
        CameraConfig(backend="opengl")
    with pytest.raises(ValueError, match="finite"):
        ActuatorInput(float("nan"), 0.0)


def test_step_before_reset_raises():
    with Plant(LOOP) as pl:
        with pytest.raises(RuntimeError):
            pl.step(ActuatorInput(0.0, 0.0))


def test_reset_places_the_car_settled(plant):
    s = plant.reset(2.0, 0.4, 0.3)
    assert (s.t, s.x, s.y, s.yaw) == pytest.approx((0.0, 2.0, 0.4, 0.3), abs=1e-4)
    assert abs(s.speed) < 1e-3 and abs(s.yaw_rate) < 1e-3 and abs(s.steering_angle) < 1e-4
    assert plant.rear_axle_xy() == pytest.approx((s.x, s.y))
    c, si = math.cos(0.3), math.sin(0.3)
    assert plant.body_centre_xy() == pytest.approx((2.0 + c * CAR.wheelbase / 2, 0.4 + si * CAR.wheelbase / 2), abs=1e-4)
    w = plant.wheel_positions()  # FL, FR, RL, RR
    assert w.shape == (4, 2)
    assert np.linalg.norm(w[0] - w[2]) == pytest.approx(CAR.wheelbase, abs=1e-4)
    assert np.linalg.norm(w[0] - w[1]) == pytest.approx(CAR.track, abs=1e-4)
    assert (w[2] + w[3]) / 2 == pytest.approx((s.x, s.y), abs=1e-4)
    side_l, side_r = w[0] - w[2], w[1] - w[3]
    assert side_l[0] * side_r[1] - side_l[1] * side_r[0] == pytest.approx(0, abs=1e-6)  # parallel sides
    # front left is to the left of the heading
    rel = w[0] - (s.x, s.y)
    assert c * rel[1] - si * rel[0] > 0
    assert plant.chassis_contacts() == 0
    base = p.getBasePositionAndOrientation(plant.body, physicsClientId=plant.client)[0]
    assert base[2] == pytest.approx(CAR.cg_height, abs=2e-3)  # standing on its wheels


def test_reset_with_speed_rolls_on(plant):
    s = plant.reset(1.0, 0.4, 0.0, speed=1.5)
    assert s.speed == pytest.approx(1.5, abs=1e-3) and s.wheel_speed == pytest.approx(1.5, abs=1e-3)
    for _ in range(10):
        s = plant.step(ActuatorInput(1.5, 0.0))
    assert s.speed == pytest.approx(1.5, abs=0.02) and s.x == pytest.approx(1.0 + 1.5 * s.t, abs=0.01)


# ---------------------------------------------------------------------------- determinism

DRIVE = [(2.0 if k < 60 else 0.6, 0.35 * math.sin(k / 9.0)) for k in range(150)]
DIGEST_SCRIPT = """
import hashlib, math, numpy as np
from bench.plant.simulator import ActuatorInput, Plant, PlantConfig
from track_tiles.layout import load_layout
DRIVE = [(2.0 if k < 60 else 0.6, 0.35 * math.sin(k / 9.0)) for k in range(150)]
with Plant(load_layout("loop"), PlantConfig(seed=3)) as pl:
    pl.reset(1.0, 0.4, 0.0)
    a = np.array([pl.step(ActuatorInput(v, d)).as_tuple() for v, d in DRIVE])
print(hashlib.sha256(a.tobytes()).hexdigest())
"""


def test_deterministic_in_process(plant):
    a = drive(plant, DRIVE)
    b = drive(plant, DRIVE)  # same plant, after another episode
    with Plant(LOOP, PlantConfig(seed=3)) as other:
        c = drive(other, DRIVE)
    assert np.array_equal(a, b) and np.array_equal(a, c)
    assert np.abs(col(a, "yaw_rate")).max() > 1.0  # the drive really turned


def test_deterministic_across_processes(plant):
    a = drive(plant, DRIVE)
    out = subprocess.run([sys.executable, "-c", DIGEST_SCRIPT], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-1] == hashlib.sha256(a.tobytes()).hexdigest()


# ---------------------------------------------------------------------------- open loop


def test_constant_wheel_speed_is_reached(plant):
    s = drive(plant, [(1.0, 0.0)] * 75)
    t, v, w = col(s, "t"), col(s, "speed"), col(s, "wheel_speed")
    assert v[-1] == pytest.approx(1.0, abs=0.005) and w[-1] == pytest.approx(1.0, abs=0.005)
    reach = t[np.argmax(v > 0.98)]
    assert 0.3 < reach < 0.7  # about 2.2 m/s^2 at the motor's torque limit
    assert np.abs(col(s, "lateral_speed")).max() < 1e-3 and abs(col(s, "y")[-1] - 0.4) < 1e-3


def test_speed_and_steering_limits(plant):
    s = drive(plant, [(10.0, 0.0)] * 100)
    assert col(s, "wheel_speed")[-1] == pytest.approx(CAR.max_wheel_speed, abs=0.01)
    s = drive(plant, [(-10.0, 0.0)] * 50)
    assert col(s, "wheel_speed")[-1] == pytest.approx(-CAR.max_reverse_speed, abs=0.01)
    s = drive(plant, [(0.5, -2.0)] * 25)
    assert col(s, "steering_angle").min() >= -CAR.max_steer - 1e-3
    assert col(s, "steering_angle")[-1] == pytest.approx(-CAR.max_steer, abs=2e-3)


def test_steering_servo_is_rate_limited(plant):
    s = drive(plant, [(0.0, CAR.max_steer)] * 15)
    t, d = col(s, "t"), col(s, "steering_angle")
    assert d[0] <= CAR.servo_rate * t[0] + 1e-3  # no faster than the servo's rate
    assert d[0] > 0.5 * CAR.servo_rate * t[0]
    settle = t[np.argmax(d > 0.95 * CAR.max_steer)]
    assert 0.05 < settle < 0.15  # 0.10 s per 60 deg
    assert d[-1] == pytest.approx(CAR.max_steer, abs=2e-3)


@pytest.mark.parametrize("steer", [0.15, CAR.steer_for_radius(RIGHT_LANE), -0.45])
def test_kinematic_radius_at_low_speed(plant, steer):
    s = drive(plant, [(0.3, steer)] * 250)
    keep = col(s, "t") > 1.0
    _, _, r = circle_fit(col(s, "x")[keep], col(s, "y")[keep])
    assert r == pytest.approx(CAR.wheelbase / math.tan(abs(steer)), rel=0.01)
    assert np.sign(col(s, "yaw_rate")[-1]) == np.sign(steer)  # positive steering turns left
    assert np.abs(col(s, "lateral_speed")[keep]).max() < 0.005


# ---------------------------------------------------------------------------- grip


def steady_circle(pl: Plant, v: float, radius: float):
    """Thrown into a circle: rolling straight at v, then the kinematic steering for `radius`."""
    s = drive(pl, [(v, CAR.steer_for_radius(radius))] * 150, start=(1.0, 1.5, 0.0), speed=v)
    keep = col(s, "t") > 1.5
    _, _, r = circle_fit(col(s, "x")[keep], col(s, "y")[keep])
    return r, np.abs(col(s, "lateral_speed")[keep]).max(), col(s, "speed")[keep].mean()


def test_turn_speed_holds_the_sharp_turn_circle(plant):
    r, lat, v = steady_circle(plant, 1.0, RIGHT_LANE)
    assert r == pytest.approx(RIGHT_LANE, abs=0.005)
    assert lat < 0.03 and v == pytest.approx(1.0, abs=0.02)


def test_cruise_speed_slides_out_of_the_sharp_turn_circle(plant):
    r, lat, v = steady_circle(plant, 2.0, RIGHT_LANE)
    assert r > 1.3 * RIGHT_LANE  # measured 0.59 m
    assert lat > 0.15  # the rear axle slides sideways (measured 0.33 m/s)


def test_cruise_speed_holds_the_large_curve(plant):
    r, lat, _ = steady_circle(plant, 2.0, 1.40)
    assert r == pytest.approx(1.40, abs=0.01) and lat < 0.03


def test_the_grip_of_a_regime_is_the_tyres_friction():
    """PlantConfig.grip (the regime's) sets the tyres' friction: the car's own value changes nothing
    (bit for bit), less grip slides out of a circle the car's grip holds at the same speed and
    steering; a grip outside (0, 2] is refused."""
    with Plant(LOOP, PlantConfig()) as own, Plant(LOOP, PlantConfig(grip=CAR.tyre_friction)) as same:
        commands = [(1.5, CAR.steer_for_radius(0.6))] * 150
        a = drive(own, commands, start=(1.0, 1.5, 0.0), speed=1.5)
        assert np.array_equal(a, drive(same, commands, start=(1.0, 1.5, 0.0), speed=1.5))
    held_r, held_lat, _ = steady_circle(Plant(LOOP, PlantConfig()), 1.5, 0.6)
    with Plant(LOOP, PlantConfig(grip=0.3)) as icy:
        r, lat, _ = steady_circle(icy, 1.5, 0.6)
    # 1.5 m/s on 0.6 m needs 3.75 m/s^2: within 0.6 g, beyond 0.3 g (2.9 m/s^2): the driven rear
    # axle slides out (measured 0.44 m/s sideways) and the car leaves the kinematic circle
    assert held_r == pytest.approx(0.6, abs=0.01) and held_lat < 0.03
    assert lat > 0.15 and abs(r - 0.6) > 0.05, (r, lat)
    for bad in (0.0, 3.0, float("nan")):
        with pytest.raises(ValueError, match="grip must be a finite number in"):
            PlantConfig(grip=bad)


def thrown_into_right_turn(pl: Plant, v: float) -> tuple[float, float, float]:
    """Up the loop's west straight in the northbound lane at v, then the sharp right turn with the
    kinematic steering of its lane (steering from just before the curve until heading east).
    Returns (max rear-axle radius, max wheel radius while in the curve mat, max |lateral speed|)."""
    steer = -CAR.steer_for_radius(RIGHT_LANE)
    s = pl.reset(1.0 - RIGHT_LANE, 1.3, math.pi / 2, speed=v)
    axle, wheel, lat = 0.0, 0.0, 0.0
    for _ in range(150):
        turning = s.y >= CURVE_CENTRE[1] - 0.04 * v and s.yaw > 0.0
        s = pl.step(ActuatorInput(v, steer if turning else 0.0))
        if s.x <= CURVE_CENTRE[0] and s.y >= CURVE_CENTRE[1]:
            axle = max(axle, math.hypot(s.x - CURVE_CENTRE[0], s.y - CURVE_CENTRE[1]))
        w = pl.wheel_positions()
        in_mat = (w[:, 0] <= CURVE_CENTRE[0]) & (w[:, 1] >= CURVE_CENTRE[1])
        if in_mat.any():
            wheel = max(wheel, float(np.linalg.norm(w[in_mat] - CURVE_CENTRE, axis=1).max()))
        lat = max(lat, abs(s.lateral_speed))
        if s.x > CURVE_CENTRE[0] + 0.3:
            break
    return axle, wheel, lat


def test_sharp_turn_at_turn_speed_stays_in_lane(plant):
    axle, wheel, lat = thrown_into_right_turn(plant, 1.0)
    lane_outer = RIGHT_LANE + TRACK.lane_width / 2  # the dashed centre line, r = 0.50
    assert axle < RIGHT_LANE + 0.025  # measured 0.420 (most of it the servo's lag at the entry)
    assert wheel < lane_outer + 0.01  # measured 0.501; perfect kinematics 0.482
    assert lat < 0.05


def test_sharp_turn_at_cruise_speed_departs_the_lane(plant):
    axle, wheel, lat = thrown_into_right_turn(plant, 2.0)
    lane_outer = RIGHT_LANE + TRACK.lane_width / 2
    assert wheel > lane_outer + 0.1  # measured 0.73 m: across the oncoming lane to the road's edge
    assert axle > RIGHT_LANE + 0.15
    assert lat > 0.15


# ---------------------------------------------------------------------------- contacts


def test_chassis_contacts_count_an_obstacle(plant):
    plant.reset(1.0, 0.4, 0.0)
    c = plant.client
    box = p.createMultiBody(0, p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.05, 0.3, 0.1], physicsClientId=c),
                            basePosition=[1.6, 0.4, 0.1], physicsClientId=c)
    try:
        hits = 0
        for _ in range(60):
            plant.step(ActuatorInput(1.0, 0.0))
            hits = max(hits, plant.chassis_contacts())
        assert hits > 0
    finally:
        p.removeBody(box, physicsClientId=c)
    plant.reset(1.0, 0.4, 0.0)
    for _ in range(20):
        plant.step(ActuatorInput(1.0, 0.0))
        assert plant.chassis_contacts() == 0


# ---------------------------------------------------------------------------- camera


def test_camera_frame_schedule(plant):
    plant.reset(1.0, 0.4, 0.0)
    due = []
    for _ in range(50):
        due.append(plant.camera_due())
        plant.step(ActuatorInput(0.0, 0.0))
    assert sum(due) == 20 and due[:6] == [True, False, False, True, False, True]  # 20 Hz at 50 Hz control


def test_camera_image_sees_road(plant):
    plant.reset(1.0, 0.4, 0.0)  # in the eastbound lane of the south straight
    img = plant.camera_image()
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    assert plant.camera_image() is img  # rendered once per control step
    lower = img[60:].reshape(-1, 3).astype(int)
    shade = np.asarray(TRACK.asphalt_rgb) * plant.config.camera.lighting.ground_intensity()
    asphalt = np.all(np.abs(lower - shade) < 12, axis=1).mean()
    white = np.all(lower > 180, axis=1).mean()
    grass = ((lower[:, 1] > lower[:, 0] + 30) & (lower[:, 1] > lower[:, 2] + 30)).mean()
    assert asphalt > 0.6 and white > 0.02 and grass < 0.2
    assert np.all(img[:20] == 255)  # sky above the horizon (row 32)


def test_camera_image_sees_grass_off_road(plant):
    plant.reset(2.5, 1.5, math.pi / 2 - 0.3)  # inside the loop, facing the grass between the straights
    lower = plant.camera_image()[60:].reshape(-1, 3).astype(int)
    grass = ((lower[:, 1] > lower[:, 0] + 30) & (lower[:, 1] > lower[:, 2] + 30)).mean()
    assert grass > 0.9


def test_camera_resolution_is_configurable():
    with Plant(LOOP, PlantConfig(camera=CameraConfig(width=320, height=240))) as pl:
        pl.reset(1.0, 0.4, 0.0)
        assert pl.camera_image().shape == (240, 320, 3)


def _down_camera(x: float, y: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    # optical axis down, image left = west, image up = north
    return np.array([x, y, h]), np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])


@pytest.mark.parametrize("backend", ["tiny", "homography"])
def test_ground_texture_maps_onto_the_world(plant, homography_plant, backend):
    """A camera looking straight down on the loop's south-west curve (C:90 round (1, 1), its
    centre line radius 0.5): each pixel's colour class is what the track geometry says at the
    world point the pixel sees. A flipped or shifted texture fails this."""
    pl = plant if backend == "tiny" else homography_plant
    pl.reset(3.0, 0.4, 0.0)  # the car is far from the view
    ph = Pinhole(200, 200, math.radians(60))
    h = 0.5 / math.tan(math.radians(30))  # the image spans x 0.25..1.25, y 0.25..1.25
    eye, rot = _down_camera(0.75, 0.75, h)
    light = pl.config.camera.lighting
    if backend == "tiny":
        from bench.plant.camera import TinyRendererCamera

        img = TinyRendererCamera(pl.client, ph, pl.config.camera).render(eye, rot, light)
    else:
        from bench.plant.camera import HomographyCamera

        img = HomographyCamera(ph, pl.config.camera, pl._camera.texture, pl.size_m, TRACK.grass_rgb, 20.0).render(eye, rot, light)
    # world point of each pixel, by the documented pixel convention
    s = h / ph.focal_px
    cols, rows = np.meshgrid(np.arange(200), np.arange(200))
    wx = 0.75 + (cols - 100) * s
    wy = 0.75 + (100 - (rows + 1)) * s
    t = np.hypot(wx - 1.0, wy - 1.0) - 0.5  # lateral offset from the road's centre line
    inner = (wx < 1.0) & (wy < 1.0)  # inside the curve mat
    px = img.reshape(-1, 3).astype(int)
    grass = (px[:, 1] > px[:, 0] + 30).reshape(200, 200)
    white = np.all(px > 180, axis=1).reshape(200, 200)
    asphalt = (np.abs(px - np.asarray(TRACK.asphalt_rgb) * light.ground_intensity()).max(axis=1) < 12).reshape(200, 200)
    m = 0.006  # keep clear of the edges of each band
    lane = inner & (np.abs(t) > TRACK.centre_line_width / 2 + m) & (np.abs(t) < TRACK.lane_width - m)
    edge = inner & (np.abs(np.abs(t) - TRACK.edge_line_offset) < TRACK.edge_line_width / 2 - m / 2)
    off = (np.abs(t) > TRACK.road_half_width + m) & (wx < 1.0) & (wy < 1.0)
    assert lane.sum() > 2000 and edge.sum() > 300 and off.sum() > 2000
    assert asphalt[lane].mean() > 0.99
    assert white[edge].mean() > 0.99
    assert grass[off].mean() > 0.99


@pytest.mark.parametrize("pose", [(1.0, 0.4, 0.0), (3.6, 0.4, 0.1), (4.6, 1.0, math.pi / 2), (2.5, 1.5, 2.0), (0.4, 2.6, 0.8)])
def test_backends_match(plant, homography_plant, pose):
    plant.reset(*pose)
    homography_plant.reset(*pose)
    a, b = plant.camera_image(), homography_plant.camera_image()
    differ = np.any(a != b, axis=2).mean()
    assert differ < 0.002  # measured: bit-identical


def test_homography_frames_equal_the_per_frame_lit_render_bit_for_bit(homography_plant):
    """The colour table and the one-lookup-per-pixel gather make the frames the networks were
    trained on: bit-identical to lighting every gathered texel per frame (`todays_path`), at
    random poses and heights (sky, the surround beyond the mats and the road in view), random lighting
    and tints, with and without supersampling."""
    from bench.benchmarks.lockstep.todays_path import render_homography
    from bench.plant.camera import HomographyCamera, Lighting

    pl = homography_plant
    rng = np.random.default_rng(14)
    surround = (200, 0, 200)  # not a colour of the mats
    cams = [pl._camera, HomographyCamera(Pinhole(40, 30, CAR.camera_vfov), pl.config.camera, pl._camera.texture,
                                         pl.size_m, surround, 0.5, supersample=2)]
    compared = sky = beyond = 0
    for i in range(24):
        pl.reset(float(rng.uniform(-0.5, 5.5)), float(rng.uniform(-0.5, 3.5)), float(rng.uniform(-math.pi, math.pi)))
        eye, rot = pl.camera_pose()
        if i % 3 == 1:  # up high and tilted: beyond the mats and the surround
            eye = eye + np.array([0.0, 0.0, rng.uniform(0.5, 3.0)])
        light = Lighting(direction=tuple(rng.uniform(-1, 1, 2)) + (1.0,), colour=tuple(rng.uniform(0.7, 1.0, 3)),
                         ambient=float(rng.uniform(0.3, 0.8)), diffuse=float(rng.uniform(0.1, 0.5)))
        tint = tuple(float(v) for v in rng.uniform(0.85, 1.0, 3)) if i % 2 else (1.0, 1.0, 1.0)
        for cam in cams:
            new, reference = cam.render(eye, rot, light, tint), render_homography(cam, eye, rot, light, tint)
            assert new.dtype == np.uint8 and new.shape == reference.shape and new.flags.c_contiguous
            assert np.array_equal(new, reference), (i, cam.supersample)
            compared += 1
            sky += int(np.all(reference == 255, axis=2).any())
            beyond += int(np.any((reference[..., 1] < 40) & (reference[..., 0] > 60)))
    assert compared == 48 and sky > 5 and beyond > 3  # the cases were in view


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))  # uniform over the rotations and reflections (QR alone is not)
    return q if np.linalg.det(q) > 0 else q * np.array([-1.0, 1.0, 1.0])


def test_homography_rows_that_cannot_see_the_ground_are_left_out_with_the_same_pixels(homography_plant):
    """`render` computes only the band of rows whose rays may meet the ground: under any camera
    rotation (rolled, upside down, looking up: the band at the top, the bottom, nowhere or
    everywhere) and with supersampling, the frame is the full computation's (`todays_path`)."""
    from bench.benchmarks.lockstep.todays_path import render_homography
    from bench.plant.camera import HomographyCamera, Lighting

    pl = homography_plant
    rng = np.random.default_rng(21)
    light = Lighting()
    cams = [pl._camera, HomographyCamera(Pinhole(40, 30, CAR.camera_vfov), pl.config.camera, pl._camera.texture,
                                         pl.size_m, (200, 0, 200), 0.5, supersample=2)]
    bands = {"none": 0, "top": 0, "bottom": 0, "all": 0}
    for i in range(160):
        rot = _random_rotation(rng)
        eye = np.array([rng.uniform(-1.0, pl.size_m[0] + 1.0), rng.uniform(-1.0, pl.size_m[1] + 1.0),
                        rng.uniform(0.0, 1.0)])
        for cam in cams:
            assert np.array_equal(cam.render(eye, rot, light), render_homography(cam, eye, rot, light)), i
            first, last = cam._ground_rows(rot)
            h = cam.pinhole.height
            assert first == 0 or last == h or first == last  # the rows' z is monotonic: no band in the middle
            bands["none" if first == last else "all" if (first, last) == (0, h) else
                  "bottom" if last == h else "top"] += 1
    assert min(bands.values()) > 0, bands  # every kind of band was met


def test_domain_randomisation_is_off_by_default_and_seeded():
    dr = DomainRandomisation(enabled=True)
    with Plant(LOOP) as base, Plant(LOOP, PlantConfig(seed=5, randomisation=dr)) as a, \
            Plant(LOOP, PlantConfig(seed=5, randomisation=dr)) as b, \
            Plant(LOOP, PlantConfig(seed=5, randomisation=dr, camera=CameraConfig(backend="homography"))) as c, \
            Plant(LOOP, PlantConfig(seed=6, randomisation=dr)) as d:
        base.reset(1.0, 0.4, 0.0)
        assert base.episode_randomisation.tint == (1.0, 1.0, 1.0)
        assert base.episode_randomisation.camera_dz == 0.0
        reference = base.camera_image()
        samples = []
        for _ in range(2):
            sa, sb = a.reset(1.0, 0.4, 0.0), b.reset(1.0, 0.4, 0.0)
            c.reset(1.0, 0.4, 0.0)
            d.reset(1.0, 0.4, 0.0)
            assert a.episode_randomisation == b.episode_randomisation == c.episode_randomisation
            assert np.array_equal(a.camera_image(), b.camera_image())
            assert np.any(a.camera_image() != c.camera_image(), axis=2).mean() < 0.002  # backends agree
            assert not np.array_equal(a.camera_image(), reference)
            samples.append(a.episode_randomisation)
            assert sa == base.state()  # the physics is not randomised
        assert samples[0] != samples[1]  # a new draw per episode
        assert d.episode_randomisation != a.episode_randomisation
        er = a.episode_randomisation
        assert abs(er.camera_dz) <= dr.camera_height and abs(er.camera_dpitch) <= math.radians(dr.camera_pitch_deg)
        assert all(1 - dr.texture_tint <= v <= 1 for v in er.tint)


def test_pybullets_ground_is_textured_for_pybullets_renderers_only(tmp_path):
    """With the homography camera and no GUI nothing of PyBullet renders the ground, so its texture
    is not decoded into PyBullet; a run video's chase view (TinyRenderer) asks for it and sees the
    track (asphalt grey where an untextured ground is plain white)."""
    from bench.drive.video import PANE_H, PANE_W, RunVideo

    with Plant(LOOP, PlantConfig(camera=CameraConfig(backend="homography"))) as pl:
        pl.reset(1.0, 0.4, 0.0)
        assert pl._ground_tex is None
        video = RunVideo(tmp_path / "run.mp4", pl, 10.0)
        try:
            assert pl._ground_tex is not None
            chase = video._chase()
            assert chase.shape == (PANE_H, PANE_W, 3)
            asphalt = np.all(np.abs(chase.astype(int) - TRACK.asphalt_rgb) < 40, axis=2).mean()
            assert asphalt > 0.05, asphalt
            video.add(0.0, pl.camera_image(), "test")
        finally:
            video.close()
    with Plant(LOOP, PlantConfig()) as tiny:
        assert tiny._ground_tex is not None


def test_the_simulators_command_line_refuses_what_it_cannot_do_in_one_line(tmp_path, capsys, monkeypatch):
    """An unknown layout, a frame OpenCV cannot write (an extension it lacks, a folder it cannot
    make) and --gui without a display were tracebacks, or "wrote" for no file."""
    from bench.plant.simulator import main

    afile = tmp_path / "afile"
    afile.write_text("x")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    for args, says in ((["--layout", "nope"], "no such layout"), (["--frame", str(tmp_path / "x.xyz")], ".png"),
                       (["--frame", str(afile / "x.png")], f"--frame {afile / 'x.png'}: "),
                       (["--gui"], "needs a display")):
        assert main([*args, "--seconds", "0.05"]) == 2, args
        err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
        assert len(err) == 1 and err[0].startswith("error: ") and says in err[0], (args, err)
    assert main(["--seconds", "0.05", "--frame", str(tmp_path / "f.png")]) == 0 and (tmp_path / "f.png").is_file()


def test_the_simulators_help_says_what_it_does_and_each_options_default(capsys):
    # the description was cut mid-phrase ("... start lane open") and --layout, --seconds and
    # --backend had no help (nor their defaults)
    from bench.plant.simulator import main

    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "start lane open loop (constant speed and steering)" in text
    for says in ("(default loop)", "m/s (default 1)", "deg (default 0)", "simulated seconds (default 2)",
                 "camera renderer (default tiny)"):
        assert says in text, says
