"""The simulated plant: the model car on the layout's ground in PyBullet.

Interface, and nothing else (the networks and the selector see only what a real car offers):

- in:  `ActuatorInput(wheel_speed, steering_angle)`, the ESC's speed target and the steering
  servo's target, as an ECU outputs them;
- out: `PlantState` (time, pose, speeds, yaw rate, measured steering angle and wheel speed) and
  camera frames; plus, for the bench's event checks, the wheel contact points and the number of
  chassis contacts.

    plant = Plant(load_layout("loop"), PlantConfig())
    state = plant.reset(x, y, yaw)
    state = plant.step(ActuatorInput(wheel_speed=1.0, steering_angle=0.1))   # one control period
    image = plant.camera_image()                                             # H x W x 3 uint8

The state's reference point is the **rear-axle centre** (with no tyre slip its lateral speed is
zero, so `lateral_speed` measures sliding); `body_centre_xy()` gives the wheelbase centre and
`wheel_positions()` the four tyre contact points (front left, front right, rear left, rear right)
for lane-departure checks.

Physics: a fixed step of `1 / physics_hz`, `physics_hz / control_hz` steps per `step()` (it must
divide; 200 Hz by default, since 240 Hz does not divide by 50 Hz commands or 100 Hz state),
headless DIRECT mode unless `gui=True`. Same seed, same inputs: the same trajectory, bit for bit,
in one process or another (each `reset` loads a fresh car body, so no contact cache carries over
from an episode). Measured on the paper layout: about 3700 control steps/s at 50 Hz control and
200 Hz physics, 75x real time without the camera; a 160x120 TinyRenderer frame costs 3.9 ms.

Actuators, applied at every physics step:
- steering servo: rate-limited first-order tracking of the target (CarSpec.servo_rate,
  servo_time_constant); each hinge follows its true Ackermann angle of the servo's bicycle angle
  under position control with the servo's torque limit;
- drive: the two rear wheels under velocity control with the motor torque limit each; their
  targets are split as an open differential does when the tyres roll without slip (by the
  measured steering angle), so the axle does not scrub round the sharp turns; front wheels roll
  freely against a small bearing torque.

Ground: the layout's texture (`track_tiles.render.ground_texture`) mapped exactly onto world
x in [0, cols], y in [0, rows] (image north up), a grass surround beyond, on an infinite collision
plane. Bullet multiplies the two bodies' friction coefficients: the ground's is 1.0, so the
tyre/ground friction is the URDF's tyre friction (CarSpec.tyre_friction), or `PlantConfig.grip`
where set (the regime's grip: each wheel's lateral friction set with changeDynamics at each reset).
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
from dataclasses import dataclass, field, replace
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np
import pybullet as p

from selector.config_checks import ConfigError, check_numbers, finite_number
from track_tiles.layout import Layout, LayoutError
from track_tiles.render import DEFAULT_CACHE, ground_texture
from track_tiles.spec import DEFAULT_SPEC, TrackSpec
from vehicle_urdf.car_spec import DEFAULT_CAR, URDF_PATH, WHEELS, CarSpec

from .camera import CameraConfig, HomographyCamera, Lighting, Pinhole, TinyRendererCamera
from .signals import ActuatorInput, PlantState

__all__ = ["ActuatorInput", "PlantState", "DomainRandomisation", "PlantConfig", "Plant", "EpisodeRandomisation"]

GROUND_FRICTION = 1.0  # multiplier: the pair's coefficient is the car link's own (Bullet multiplies)
SURROUND_M = 20.0  # grass beyond the layout's edges, m
STEER_POSITION_GAIN = 0.5  # PyBullet position-control gain of the hinges (fraction of the error per step)


@dataclass(frozen=True)
class DomainRandomisation:
    """Per-episode perturbations of what the camera sees, off by default, drawn from the seed.

    Each `reset` draws one sample from (config.seed, episode number): uniform in +- each range.
    """

    enabled: bool = False
    light_tilt_deg: float = 35.0  # light direction: tilt from vertical, uniform in [0, this], any azimuth
    light_colour: float = 0.15  # light colour: each channel 1 - uniform[0, this]
    ambient: float = 0.10  # ambient coefficient: nominal +- this
    camera_height: float = 0.010  # m, +- along the car's z
    camera_pitch_deg: float = 2.0  # +- about the camera's y axis
    texture_tint: float = 0.10  # ground colour: each channel 1 - uniform[0, this]

    def __post_init__(self) -> None:
        check_numbers(self, {"light_tilt_deg": "[0, 90] deg", "light_colour": "[0, 1]", "ambient": "[0, 1]",
                             "camera_height": "[0, 0.05] m", "camera_pitch_deg": "[0, 30] deg",
                             "texture_tint": "[0, 1]"})


@dataclass(frozen=True)
class EpisodeRandomisation:
    lighting: Lighting
    camera_dz: float = 0.0
    camera_dpitch: float = 0.0
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class PlantConfig:
    physics_hz: int = 200  # 240 does not divide by 50; 200 serves 50 Hz commands and 100 Hz state alike
    control_hz: int = 50  # one `step()` = one control period
    camera: CameraConfig = field(default_factory=CameraConfig)
    gui: bool = False  # PyBullet's window (needs a display); DIRECT otherwise
    seed: int = 0
    randomisation: DomainRandomisation = field(default_factory=DomainRandomisation)
    car: CarSpec = DEFAULT_CAR
    settle_steps: int = 20  # physics steps at rest after placing the car, before t = 0
    solver_iterations: int = 50
    grip: float | None = None  # tyre friction coefficient; None: the car's (CarSpec.tyre_friction, in the URDF)

    def __post_init__(self) -> None:
        check_numbers(self, {"grip": "(0, 2]"})
        if self.physics_hz <= 0 or self.control_hz <= 0:
            raise ValueError("physics_hz and control_hz must be > 0")
        if self.physics_hz % self.control_hz:
            raise ValueError(f"physics_hz {self.physics_hz} must be a multiple of control_hz {self.control_hz}")

    @property
    def substeps(self) -> int:
        return self.physics_hz // self.control_hz


def _rotation(quat) -> np.ndarray:
    return np.asarray(p.getMatrixFromQuaternion(quat), dtype=np.float64).reshape(3, 3)


def _rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


class Plant:
    """The car on `layout`'s ground. `reset` before the first `step`; a context manager."""

    def __init__(self, layout: Layout, config: PlantConfig | None = None, track: TrackSpec = DEFAULT_SPEC):
        self.layout = layout
        self.config = config or PlantConfig()
        self.car: CarSpec = self.config.car
        self.track = track
        self.dt = 1.0 / self.config.physics_hz
        self.substeps = self.config.substeps
        self.size_m = (layout.cols * track.tile_size, layout.rows * track.tile_size)
        self._tmp: tempfile.TemporaryDirectory | None = None
        self._client: int | None = None
        cam = self.config.camera
        self.pinhole = Pinhole(cam.width, cam.height, self.car.camera_vfov)
        self._camera_period = Fraction(self.config.control_hz) / Fraction(cam.rate_hz).limit_denominator(10**6)

        mode = p.GUI if self.config.gui else p.DIRECT
        self._client = p.connect(mode)
        if self._client < 0:
            raise RuntimeError("could not start PyBullet" + (" with a GUI (is there a display?)" if self.config.gui else ""))
        c = self._client
        if self.config.gui:
            p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setPhysicsEngineParameter(fixedTimeStep=self.dt, numSubSteps=0,
                                    numSolverIterations=self.config.solver_iterations,
                                    deterministicOverlappingPairs=1, physicsClientId=c)
        self.texture_path = ground_texture(layout, px_per_m=cam.texture_px_per_m, spec=track)
        self._build_ground()
        self._urdf = self._urdf_path()
        self._body: int | None = None
        self._joint: dict[str, int] = {}
        self._episode = 0
        self._steps = 0  # physics steps since reset
        self._ctrl = 0  # control steps since reset
        self._servo = 0.0
        self._state: PlantState | None = None
        self._frame: np.ndarray | None = None
        self.episode_randomisation = EpisodeRandomisation(cam.lighting)
        if cam.backend == "tiny":
            self._camera = TinyRendererCamera(c, self.pinhole, cam)
        else:
            rgb = cv2.cvtColor(cv2.imread(str(self.texture_path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            self._camera = HomographyCamera(self.pinhole, cam, rgb, self.size_m, track.grass_rgb, SURROUND_M)

    # ------------------------------------------------------------------ world
    def _urdf_path(self) -> Path:
        if self.car == DEFAULT_CAR:
            return URDF_PATH
        from vehicle_urdf.generate import urdf_text

        self._tmp = tempfile.TemporaryDirectory(prefix="selector-bench-car-")
        path = Path(self._tmp.name) / "car.urdf"
        path.write_text(urdf_text(self.car))
        return path

    def _build_ground(self) -> None:
        c = self._client
        sx, sy = self.size_m
        plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c)
        # One quad per mat: short triangles keep TinyRenderer's clipping and interpolation local.
        nx, ny = self.layout.cols, self.layout.rows
        verts, uvs, idx = [], [], []
        for j in range(ny + 1):
            for i in range(nx + 1):
                x, y = sx * i / nx, sy * j / ny
                verts.append([x, y, 0.0])
                uvs.append([x / sx, y / sy])
        for j in range(ny):
            for i in range(nx):
                a = j * (nx + 1) + i
                idx += [a, a + 1, a + nx + 2, a, a + nx + 2, a + nx + 1]
        vis = p.createVisualShape(p.GEOM_MESH, vertices=verts, indices=idx, uvs=uvs,
                                  normals=[[0, 0, 1]] * len(verts), physicsClientId=c)
        self.ground = p.createMultiBody(0, plane, vis, physicsClientId=c)
        p.changeDynamics(self.ground, -1, lateralFriction=GROUND_FRICTION, restitution=0.0, physicsClientId=c)
        self._ground_tex: int | None = None
        if self.config.camera.backend == "tiny" or self.config.gui:
            self.texture_ground()

        # Grass surround: a ring of quads (1 m near the layout, coarser further out), visual only.
        verts, uvs, idx = [], [], []
        xs = np.unique(np.concatenate([-np.geomspace(SURROUND_M, 1, 6), np.arange(0, sx + 1e-9, 1.0),
                                       sx + np.geomspace(1, SURROUND_M, 6)]))
        ys = np.unique(np.concatenate([-np.geomspace(SURROUND_M, 1, 6), np.arange(0, sy + 1e-9, 1.0),
                                       sy + np.geomspace(1, SURROUND_M, 6)]))
        for x0, x1 in zip(xs[:-1], xs[1:]):
            for y0, y1 in zip(ys[:-1], ys[1:]):
                if 0 <= x0 and x1 <= sx + 1e-9 and 0 <= y0 and y1 <= sy + 1e-9:
                    continue  # the layout itself
                a = len(verts)
                verts += [[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]]
                uvs += [[0.25, 0.25], [0.75, 0.25], [0.75, 0.75], [0.25, 0.75]]
                idx += [a, a + 1, a + 2, a, a + 2, a + 3]
        vis = p.createVisualShape(p.GEOM_MESH, vertices=verts, indices=idx, uvs=uvs,
                                  normals=[[0, 0, 1]] * len(verts), physicsClientId=c)
        self.surround = p.createMultiBody(0, -1, vis, physicsClientId=c)
        grass = DEFAULT_CACHE / ("surround-%d-%d-%d.png" % self.track.grass_rgb)
        if not grass.exists():
            grass.parent.mkdir(parents=True, exist_ok=True)
            tmp = grass.with_name(f"{grass.stem}.{os.getpid()}.tmp.png")  # unique: parallel runs
            cv2.imwrite(str(tmp), np.full((4, 4, 3), self.track.grass_rgb[::-1], np.uint8))
            tmp.replace(grass)
        self._grass_tex = p.loadTexture(str(grass), physicsClientId=c)
        p.changeVisualShape(self.surround, -1, textureUniqueId=self._grass_tex, physicsClientId=c)

    def texture_ground(self) -> None:
        """Give PyBullet's ground its texture (once), for PyBullet's renderers: TinyRenderer, the GUI,
        a run video's chase view. The homography camera reads the PNG itself, so a plant without
        them skips the decoding, a noticeable part of a short run's fixed cost (bench/benchmarks)."""
        if self._ground_tex is None:
            c = self._client
            self._ground_tex = p.loadTexture(str(self.texture_path), physicsClientId=c)
            p.changeVisualShape(self.ground, -1, textureUniqueId=self._ground_tex, physicsClientId=c)

    def _load_car(self) -> None:
        c = self._client
        if self._body is not None:
            p.removeBody(self._body, physicsClientId=c)
        self._body = p.loadURDF(str(self._urdf), [0, 0, 1], flags=p.URDF_USE_INERTIA_FROM_FILE | p.URDF_USE_IMPLICIT_CYLINDER,
                                physicsClientId=c)
        b = self._body
        self._joint = {p.getJointInfo(b, j, physicsClientId=c)[1].decode(): j
                       for j in range(p.getNumJoints(b, physicsClientId=c))}
        self._link = {p.getJointInfo(b, j, physicsClientId=c)[12].decode(): j for j in self._joint.values()}
        self._com_offset = np.asarray(p.getDynamicsInfo(b, -1, physicsClientId=c)[3], float)
        self._steer_j = [self._joint["front_left_steer_joint"], self._joint["front_right_steer_joint"]]
        self._rear_j = [self._joint["rear_left_wheel_joint"], self._joint["rear_right_wheel_joint"]]
        self._front_j = [self._joint["front_left_wheel_joint"], self._joint["front_right_wheel_joint"]]
        self._wheel_links = [self._link[f"{w}_wheel"] for w in WHEELS]
        self._camera_link = self._link["camera_link"]
        # Free-rolling front wheels: only a bearing torque. Rear and steering are set every step.
        p.setJointMotorControlArray(b, self._front_j, p.VELOCITY_CONTROL, targetVelocities=[0.0, 0.0],
                                    forces=[self.car.bearing_torque] * 2, physicsClientId=c)
        # No artificial velocity damping (PyBullet's default 0.04 grows with speed squared in a
        # multibody): rolling resistance is the bearing torque, aerodynamic drag is negligible.
        for link in [-1] + list(self._joint.values()):
            p.changeDynamics(b, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=c)
        if self.config.grip is not None:  # the regime's grip instead of the URDF's tyre friction
            for link in self._wheel_links:
                p.changeDynamics(b, link, lateralFriction=self.config.grip, physicsClientId=c)

    # ------------------------------------------------------------------ episode
    def _draw_randomisation(self) -> EpisodeRandomisation:
        dr = self.config.randomisation
        base = self.config.camera.lighting
        if not dr.enabled:
            return EpisodeRandomisation(base)
        rng = np.random.default_rng([self.config.seed, self._episode])
        tilt = math.radians(dr.light_tilt_deg) * rng.uniform(0, 1)
        az = rng.uniform(-math.pi, math.pi)
        light = replace(
            base,
            direction=(math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), math.cos(tilt)),
            colour=tuple(float(1 - dr.light_colour * rng.uniform(0, 1)) for _ in range(3)),
            ambient=float(np.clip(base.ambient + dr.ambient * rng.uniform(-1, 1), 0.0, 1.0)),
        )
        return EpisodeRandomisation(
            lighting=light,
            camera_dz=float(dr.camera_height * rng.uniform(-1, 1)),
            camera_dpitch=float(math.radians(dr.camera_pitch_deg) * rng.uniform(-1, 1)),
            tint=tuple(float(1 - dr.texture_tint * rng.uniform(0, 1)) for _ in range(3)),
        )

    def reset(self, x: float, y: float, yaw: float, speed: float = 0.0) -> PlantState:
        """Place the car's rear-axle centre at (x, y) heading `yaw`, settled on its wheels.

        With `speed` the car starts rolling straight ahead at that speed (wheels spinning to
        match, steering centred). Time restarts at 0.
        """
        c = self._client
        self._episode += 1
        self.episode_randomisation = self._draw_randomisation()
        tint = list(self.episode_randomisation.tint) + [1.0]
        p.changeVisualShape(self.ground, -1, rgbaColor=tint, physicsClientId=c)
        p.changeVisualShape(self.surround, -1, rgbaColor=tint, physicsClientId=c)
        self._load_car()
        b = self._body
        quat = p.getQuaternionFromEuler([0, 0, yaw])
        rot = _rotation(quat)
        origin = np.array([x, y, self.car.wheel_radius])
        p.resetBasePositionAndOrientation(b, (origin + rot @ self._com_offset).tolist(), quat, physicsClientId=c)
        self._servo = 0.0
        for _ in range(self.config.settle_steps):
            self._physics_step(0.0, 0.0)
        if speed:
            fwd = rot[:, 0] * speed
            p.resetBaseVelocity(b, fwd.tolist(), [0, 0, 0], physicsClientId=c)
            for j in self._rear_j + self._front_j:
                p.resetJointState(b, j, p.getJointState(b, j, physicsClientId=c)[0],
                                  speed / self.car.wheel_radius, physicsClientId=c)
        self._steps = 0
        self._ctrl = 0
        self._frame = None
        self._state = self._measure()
        return self._state

    # ------------------------------------------------------------------ stepping
    def _physics_step(self, wheel_speed: float, steer_target: float) -> None:
        c, b, car = self._client, self._body, self.car
        # Servo: proportional tracking with a time constant, saturating at the servo's rate.
        err = steer_target - self._servo
        move = err * (1.0 - math.exp(-self.dt / car.servo_time_constant))
        lim = car.servo_rate * self.dt
        self._servo += min(max(move, -lim), lim)
        left, right = car.ackermann(self._servo)
        p.setJointMotorControlArray(b, self._steer_j, p.POSITION_CONTROL, targetPositions=[left, right],
                                    forces=[car.servo_torque] * 2, positionGains=[STEER_POSITION_GAIN] * 2,
                                    physicsClientId=c)
        # Drive: open differential without slip, by the measured hinge angles.
        (ql, _, _, _), (qr, _, _, _) = p.getJointStates(b, self._steer_j, physicsClientId=c)
        k = math.tan(car.bicycle_angle(ql, qr)) / car.wheelbase
        omega = wheel_speed / car.wheel_radius
        half = car.track / 2
        p.setJointMotorControlArray(b, self._rear_j, p.VELOCITY_CONTROL,
                                    targetVelocities=[omega * (1 - k * half), omega * (1 + k * half)],
                                    forces=[car.motor_torque] * 2, physicsClientId=c)
        p.stepSimulation(physicsClientId=c)
        self._steps += 1

    def step(self, command: ActuatorInput) -> PlantState:
        """Advance one control period (physics_hz / control_hz physics steps) under `command`."""
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        car = self.car
        v = min(max(float(command.wheel_speed), -car.max_reverse_speed), car.max_wheel_speed)
        d = min(max(float(command.steering_angle), -car.max_steer), car.max_steer)
        for _ in range(self.substeps):
            self._physics_step(v, d)
        self._ctrl += 1
        self._frame = None
        self._state = self._measure()
        return self._state

    # ------------------------------------------------------------------ measuring
    def _base_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """(rear-axle origin at axle height, rotation) of the base link, world."""
        pos, quat = p.getBasePositionAndOrientation(self._body, physicsClientId=self._client)
        rot = _rotation(quat)
        return np.asarray(pos) - rot @ self._com_offset, rot

    def _measure(self) -> PlantState:
        c, b, car = self._client, self._body, self.car
        pos, quat = p.getBasePositionAndOrientation(b, physicsClientId=c)
        rot = _rotation(quat)
        ox, oy, oz = (np.asarray(pos) - rot @ self._com_offset).tolist()
        (l0, l1, l2), (a0, a1, a2) = p.getBaseVelocity(b, physicsClientId=c)
        # The rear axle's velocity, lin + ang x (origin - com), written out in floats: np.cross on
        # 3-vectors cost half of this method; the same operations, so the same bits.
        d0, d1, d2 = ox - pos[0], oy - pos[1], oz - pos[2]
        v0, v1 = l0 + (a1 * d2 - a2 * d1), l1 + (a2 * d0 - a0 * d2)
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        cy, sy = math.cos(yaw), math.sin(yaw)
        steer = p.getJointStates(b, self._steer_j, physicsClientId=c)
        rear = p.getJointStates(b, self._rear_j, physicsClientId=c)
        return PlantState(
            t=self._steps / self.config.physics_hz,
            x=ox, y=oy, yaw=yaw,
            speed=v0 * cy + v1 * sy,
            lateral_speed=-v0 * sy + v1 * cy,
            yaw_rate=float(a2),
            steering_angle=car.bicycle_angle(steer[0][0], steer[1][0]),
            wheel_speed=float((rear[0][1] + rear[1][1]) / 2 * car.wheel_radius),
        )

    def state(self) -> PlantState:
        if self._state is None:
            raise RuntimeError("call reset() first")
        return self._state

    def rear_axle_xy(self) -> np.ndarray:
        """Rear-axle centre on the ground (the state's reference point), world (2,)."""
        origin, _ = self._base_frame()
        return origin[:2].copy()

    def body_centre_xy(self) -> np.ndarray:
        """Wheelbase centre (the body's centre), world (2,)."""
        origin, rot = self._base_frame()
        return (origin + rot[:, 0] * self.car.body_centre_x)[:2].copy()

    def wheel_positions(self) -> np.ndarray:
        """(4, 2) ground points under the wheel centres, in the order of vehicle_urdf.WHEELS
        (front_left, front_right, rear_left, rear_right): the tyres' contact points."""
        states = p.getLinkStates(self._body, self._wheel_links, physicsClientId=self._client)
        return np.array([s[4][:2] for s in states], dtype=np.float64)

    def chassis_contacts(self) -> int:
        """Contact points between the car's non-wheel links and anything (after the last step).

        Zero in normal driving; above zero when the body touches an obstacle or the ground
        (a roll-over), the bench's 'collision' event."""
        wheels = set(self._wheel_links)
        pts = p.getContactPoints(bodyA=self._body, physicsClientId=self._client)
        return sum(1 for pt in pts if pt[3] not in wheels)

    # ------------------------------------------------------------------ camera
    def camera_due(self) -> bool:
        """Whether a camera frame is due at this control step (frames at camera.rate_hz from t = 0)."""
        n, per = self._ctrl, self._camera_period
        # floor(n / per) in integers (per is a Fraction: its arithmetic cost more than the test)
        p, q = per.numerator, per.denominator
        return n == 0 or (n * q) // p != ((n - 1) * q) // p

    def camera_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(eye (3,), rotation (3, 3)) of the camera, world; rotation's columns are the camera's
        optical axis, left and up. Includes the episode's camera jitter."""
        ls = p.getLinkState(self._body, self._camera_link, computeForwardKinematics=True, physicsClientId=self._client)
        eye = np.asarray(ls[4], np.float64)
        rot = _rotation(ls[5])
        er = self.episode_randomisation
        if er.camera_dz or er.camera_dpitch:
            _, base = self._base_frame()
            eye = eye + base[:, 2] * er.camera_dz
            rot = rot @ _rot_y(er.camera_dpitch)
        return eye, rot

    def camera_image(self) -> np.ndarray:
        """The camera's frame now: H x W x 3 uint8 RGB (read-only; rendered once per control step)."""
        if self._state is None:
            raise RuntimeError("call reset() first")
        if self._frame is None:
            eye, rot = self.camera_pose()
            er = self.episode_randomisation
            if isinstance(self._camera, HomographyCamera):
                img = self._camera.render(eye, rot, er.lighting, er.tint)
            else:
                img = self._camera.render(eye, rot, er.lighting)
            img.flags.writeable = False
            self._frame = img
        return self._frame

    # ------------------------------------------------------------------ lifetime
    @property
    def client(self) -> int:
        """The PyBullet physics client id (to add obstacles or debug drawing; not for driving). With the
        homography camera and no GUI its ground has no texture until `texture_ground()`."""
        if self._client is None:
            raise RuntimeError("plant is closed")
        return self._client

    @property
    def body(self) -> int:
        """The car's PyBullet body id (a new one after every reset)."""
        if self._body is None:
            raise RuntimeError("call reset() first")
        return self._body

    def close(self) -> None:
        if self._client is not None:
            try:
                p.disconnect(physicsClientId=self._client)
            except p.error:
                pass
            self._client = None
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> "Plant":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass


def main(argv: list[str] | None = None) -> int:
    """`python -m bench.plant.simulator [--layout loop] [--gui]`: drive the default route's start lane open
    loop (constant speed and steering), and with --frame save the last camera frame; a smoke test and a way
    to look at the world in PyBullet's window where a display exists."""
    import argparse
    import time

    from track_tiles.layout import load_layout, route_pose_world

    from bench.arguments import OneLineErrorParser

    ap = OneLineErrorParser(prog="python -m bench.plant.simulator",
                            description=main.__doc__.split(": ", 1)[1].replace("drive", "Drive", 1))
    ap.add_argument("--layout", default="loop", help="shipped layout or layout file (default %(default)s)")
    ap.add_argument("--gui", action="store_true", help="open PyBullet's window (needs a display)")
    ap.add_argument("--speed", type=float, default=1.0, help="wheel speed target, m/s (default %(default)g)")
    ap.add_argument("--steer", type=float, default=0.0, help="steering angle, deg (default %(default)g)")
    ap.add_argument("--seconds", type=float, default=2.0, help="simulated seconds (default %(default)g)")
    ap.add_argument("--backend", default="tiny", choices=("tiny", "homography"),
                    help="camera renderer (default %(default)s)")
    ap.add_argument("--frame", default=None, help="write the last camera frame to this PNG (default: none)")
    args = ap.parse_args(argv)
    try:
        finite_number("--speed", args.speed, "[-10, 10] m/s")
        finite_number("--steer", args.steer, "[-90, 90] deg")
        finite_number("--seconds", args.seconds, "(0, 3600] s")
        if args.frame is not None and Path(args.frame).suffix.lower() not in (".png", ".jpg", ".jpeg"):
            raise ConfigError(f"--frame {args.frame}: give a .png (or .jpg) file")
        if args.gui and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise ConfigError("--gui: PyBullet's window needs a display, and DISPLAY is not set")
        layout = load_layout(args.layout)
    except (ConfigError, LayoutError) as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    route = next(iter(layout.routes.values()), None)
    x, y, yaw = route_pose_world(layout, route.start, DEFAULT_SPEC.lane_centre_offset) if route else (0.5, 0.5, 0.0)
    config = PlantConfig(gui=args.gui, camera=CameraConfig(backend=args.backend))
    with Plant(layout, config) as plant:
        state = plant.reset(x, y, yaw)
        command = ActuatorInput(args.speed, math.radians(args.steer))
        t0 = time.perf_counter()
        for _ in range(int(round(args.seconds * config.control_hz))):
            state = plant.step(command)
            if args.gui:
                time.sleep(1.0 / config.control_hz)
        wall = time.perf_counter() - t0
        print(f"{layout.name}: {state.t:.2f} s simulated in {wall:.3f} s; final state {state}")
        if args.frame:
            out = Path(args.frame)
            try:
                out.parent.mkdir(parents=True, exist_ok=True)
                written = cv2.imwrite(str(out), cv2.cvtColor(plant.camera_image(), cv2.COLOR_RGB2BGR))
            except OSError as exc:
                written, why = False, exc.strerror or str(exc)
            else:
                why = "OpenCV could not write it"
            if not written:  # imwrite says False, not an error: "wrote" was printed for no file
                print(f"error: --frame {out}: {why}", file=sys.stderr)
                return 2
            print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
