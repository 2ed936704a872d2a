#!/usr/bin/env python3
"""The physical world uvs is tested against: a Pioneer 2DX-class differential base on a floor,
a target moving on a ring, and a fixed camera nobody tells uvs about, simulated by PyBullet
(DIRECT mode, CPU TinyRenderer) in real time on CLOCK_MONOTONIC. uvs reaches it only the way it
reaches a real robot and camera:

    rt/cmd_vel   geometry_msgs/Twist in (ROS 2 over Cyclone DDS, default QoS: reliable, keep
                 last 10), to a base driver like a real Pioneer's: clamps (1.6 m/s, 300°/s),
                 ramps the wheels through acceleration limits (1.0 m/s², 6 rad/s²) and a motor
                 lag, and stops by itself when no Twist came within --watchdog-ms (200)
    rt/odom      nav_msgs/Odometry out at 50 Hz (frame odom = the robot's start pose, child
                 base_link; pose and body twist), from the wheel encoders alone (quantised to
                 --encoder-cpr 2000 counts a revolution, integrated with the driver's wheel
                 radius, 0.5 % too large: it drifts as a real one does). No ground truth on any
                 topic unless --publish-truth: then rt/world/truth carries, at 50 Hz, Odometry
                 of frame world for child base_link (the exact pose and body twist) and for
                 child target (its position, heading of travel, speed and turn rate), for
                 world/reference.py only
    http://ADDR/stream   MJPEG (multipart/x-mixed-replace, Content-Length, X-Timestamp of the
                 exposure in seconds since the Unix epoch): the fixed oblique camera; every
                 client gets the newest frame, a slow one misses frames, none holds the world

The physics: world/pioneer.urdf (9 kg; wheels 0.195 m, track 0.33 m, touching the floor as
spheres; a sliding rear caster) on a plane, stepped at --physics-hz 200 against CLOCK_MONOTONIC:
each step is taken when its time has come, all the steps due at once after a stall, so that
simulated time is wall time (each step's lateness is measured: the statistics). The wheels are
velocity motors of at most --wheel-torque 4 N m with friction 0.9 (so the base skids when v w
nears 0.9 g, e.g. at 1.6 m/s and 300°/s at once); the caster's is 0.02.

The scene's defaults (they match configs/pioneer.toml; printed at start):
  robot     starts at world (0, 0) m facing +y (yaw 90°); red marker disk 0.12 m across on its
            top plate over the axle's midpoint, top 0.222 m above the floor
  target    a green ring marker (0.15 m hole, 0.26 m across) at the robot marker's height,
            visual only, on the ring of uvs's `{ kind = "ring", start = [0.0, 500.0],
            length_mm = 3000.0, heading_deg = 0.0 }`: from (0, 0.5) m along +x,
            counter-clockwise, centre (0, 0.5 + 3.0 / 2π) m, at --speed m/s, standing still
            until --start-after-s after --start-from (the world's launch, or the first Twist)
  camera    at (0.5, -1.6, 3.0) m looking at (0, 0.9, 0) m, image up +z, 40° vertical field of
            view (at 60° the scene would fill a quarter of the image's height), 640 × 480 px,
            JPEG q90 (4:2:0), a frame every 20 ms: TinyRenderer draws one in 3-10 ms here (only
            the robot's and markers' rectangle, over a floor drawn once: see Renderer; the whole
            frame takes ~90 ms), JPEG 1.6 ms
The target is a ring, not a full disk, so that a robot right on it is not hidden by it: the
robot's disk (0.12 m) fits in its hole (0.15 m) and is drawn on top where they overlap. Seen
obliquely, a marker's image centroid is not its centre's projection: the ring's lies ~0.6 px
below it (the near half looks larger), the disk's 0.1 px; the truth log has the projections.

Files (all optional): --truth-log a JSON line every --truth-every-ms of the true pose, both
markers' world and pixel positions, the wheel speeds and the odometry, a line per rendered frame
(its exposure), events, and the loop's statistics at the end (world/score.py reads it; uvs
never does); --twist-log a JSON line per Twist as it arrives (CLOCK_MONOTONIC), as
scripts/fake_robot.py logs them; --stats the statistics alone (JSON); --ready-file written once
the camera serves and the DDS endpoints are up.

    pioneer_world.py [--listen 127.0.0.1:8081] [--speed 0.25] [--seconds S] [--truth-log F]
                     [--twist-log F] [--publish-truth] [...]   the world, until SIGTERM/SIGINT
    pioneer_world.py --snapshot FILE.png [--snapshot-robot X Y YAW_DEG] [--snapshot-target-m S]
                     renders one frame of the scene (the robot at its start, the target S m
                     along the ring) to a PNG, prints the markers' projected and rendered
                     centroids, and exits

Pixels: (0, 0) is the centre of the top-left pixel, u to the right, v down (OpenCV's
convention); the projection uses the camera's own view and projection matrices.

Needs pybullet, numpy, pillow and cyclonedds (scripts/test installs them into target/python).
Deterministic but for timing: the world draws no random numbers.
"""

import argparse
import io
import json
import math
import os
import signal
import socket
import sys
import threading
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "scripts"))
from fake_robot import Odometry, Twist, odometry  # noqa: E402  (the ROS 2 types, as uvs's tests use)
import dds  # noqa: E402  (world/dds.py)

# The base (world/pioneer.urdf): nominal wheel radius and track, m.
WHEEL_RADIUS = 0.0975
TRACK = 0.33
# The robot's marker: its top over base_link's origin (the axle's midpoint, 0.0975 m up).
MARKER_TOP_IN_BASE = 0.1245
MARKER_Z = WHEEL_RADIUS + MARKER_TOP_IN_BASE  # 0.222 m above the floor
# The target's ring marker lies 0.5 mm under the robot's disk top, so where they overlap the
# robot's red is drawn (no z-fighting); for the scorer both are at MARKER_Z.
TARGET_Z = MARKER_Z - 0.0005
TARGET_HOLE_R = 0.075
TARGET_OUTER_R = 0.13
ROBOT_MARKER_R = 0.06
# Colours (rgba 0-1): only the two markers are red and green.
RED = (0.85, 0.05, 0.05, 1.0)
GREEN = (0.10, 0.72, 0.15, 1.0)


# ---------------------------------------------------------------------------------------------
# Geometry shared by the physics, the renderer, the truth log and the reference controller.

class Ring:
    """uvs's ring path (crates/uvs-sim/src/path.rs): a circle of circumference `length`
    starting at `start`, heading `heading_deg`, counter-clockwise unless `clockwise`."""

    def __init__(self, start, length, heading_deg, clockwise=False):
        self.start = np.array(start, float)
        self.length = float(length)
        self.radius = self.length / (2.0 * math.pi)
        self.sign = -1.0 if clockwise else 1.0
        h = math.radians(heading_deg)
        self.dir = np.array([math.cos(h), math.sin(h)])
        self.normal = np.array([-self.dir[1], self.dir[0]]) * self.sign
        self.centre = self.start + self.normal * self.radius

    def at(self, s):
        """Position (m) and unit direction of travel at arc length s (m)."""
        a = self.sign * s / self.radius
        c, sn = math.cos(a), math.sin(a)
        f = -self.normal * self.radius
        pos = self.centre + np.array([c * f[0] - sn * f[1], sn * f[0] + c * f[1]])
        d = np.array([c * self.dir[0] - sn * self.dir[1], sn * self.dir[0] + c * self.dir[1]])
        return pos, d


class Camera:
    """The fixed camera: pybullet's view and projection matrices, and the projection of world
    points to pixels ((0, 0) the centre of the top-left pixel, u right, v down)."""

    def __init__(self, p, position, look_at, fov_deg, width, height, near=0.1, far=20.0):
        self.width, self.height = int(width), int(height)
        self.position, self.look_at, self.fov_deg = list(position), list(look_at), float(fov_deg)
        self.view = p.computeViewMatrix(list(position), list(look_at), [0.0, 0.0, 1.0])
        self.proj = p.computeProjectionMatrixFOV(fov_deg, width / height, near, far)
        # pybullet's matrices are column-major lists.
        self.m = np.array(self.proj).reshape(4, 4, order="F") @ np.array(self.view).reshape(4, 4, order="F")

    def pixel(self, xyz):
        """Where TinyRenderer draws the world point xyz, in pixels ((0, 0) the centre of the
        top-left pixel, u right, v down). TinyRenderer samples pixel column i at x_ndc's
        viewport coordinate (x + 1) W / 2 = i and row r at (1 - y) H / 2 = r + 1 (it rasterises
        bottom-up at integer coordinates and flips): measured, from centroids of one marker
        rendered at 320 × 240 and at 8 times that, within ±0.1 px. So the image is the ideal
        pinhole's (centre of the top-left pixel at the viewport's (0.5, 0.5)) moved by
        (+0.5, -0.5) px."""
        q = self.m @ np.array([xyz[0], xyz[1], xyz[2], 1.0])
        x, y = q[0] / q[3], q[1] / q[3]
        return [(x + 1.0) * 0.5 * self.width, (1.0 - y) * 0.5 * self.height - 1.0]

    def intrinsics(self):
        """The equivalent pinhole camera in OpenCV terms (for the record only; see pixel)."""
        fy = 0.5 * self.height / math.tan(math.radians(self.fov_deg) / 2.0)
        return {"fx": fy, "fy": fy, "cx": self.width / 2.0, "cy": self.height / 2.0 - 1.0}


def camera_of(p, args):
    return Camera(p, args.camera_pos, args.camera_look_at, args.fov_deg, args.width, args.height)


def yaw_of(q):
    """The yaw of a quaternion (x, y, z, w)."""
    x, y, z, w = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def link_pose(p, body, com_pos, com_orn):
    """base_link's frame from the base's pose as PyBullet keeps it: that of its centre of mass
    (the URDF's inertial origin, 0.04 m behind the axle)."""
    ipos, iorn = p.getDynamicsInfo(body, -1)[3:5]
    return p.multiplyTransforms(com_pos, com_orn, *p.invertTransform(ipos, iorn))


def com_pose(p, body, pos, orn):
    """The centre of mass's pose (what PyBullet resets) of base_link at (pos, orn)."""
    ipos, iorn = p.getDynamicsInfo(body, -1)[3:5]
    return p.multiplyTransforms(pos, orn, ipos, iorn)


def marker_of(p, pos, orn):
    """The robot marker's centre (top face) in the world, from the base's pose."""
    r = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
    return (np.array(pos) + r @ np.array([0.0, 0.0, MARKER_TOP_IN_BASE])).tolist()


# ---------------------------------------------------------------------------------------------
# The renderer: its own PyBullet scene of the same URDF, in its own process (the physics loop
# must not stall for a render), posed from the physics' snapshots; JPEG; the MJPEG server.

def floor_texture(path, size_m, tile_m, px=1024):
    """A tiled floor (two warm greys, dark joints), written as PNG to `path`."""
    from PIL import Image
    n = int(round(size_m / tile_m))
    tile = px // n
    img = np.zeros((tile * n, tile * n, 3), np.uint8)
    for i in range(n):
        for j in range(n):
            c = (150, 144, 134) if (i + j) % 2 == 0 else (118, 114, 108)
            img[i * tile:(i + 1) * tile, j * tile:(j + 1) * tile] = c
    img[::tile, :] = (70, 68, 66)
    img[:, ::tile] = (70, 68, 66)
    Image.fromarray(img).save(path)


def flat_mesh(p, vertices, indices, rgba, uvs=None):
    return p.createVisualShape(
        p.GEOM_MESH, vertices=vertices, indices=indices, uvs=uvs or [[0.0, 0.0]] * len(vertices),
        normals=[[0.0, 0.0, 1.0]] * len(vertices), rgbaColor=rgba)


def disk_mesh(p, inner, outer, rgba, n=48):
    """A flat ring (inner > 0) or disk (inner = 0) in the xy plane, facing up."""
    verts, idx = [], []
    if inner <= 0.0:
        verts = [[0.0, 0.0, 0.0]] + [[outer * math.cos(2 * math.pi * i / n), outer * math.sin(2 * math.pi * i / n), 0.0]
                                     for i in range(n)]
        for i in range(n):
            idx += [0, 1 + i, 1 + (i + 1) % n]
        return flat_mesh(p, verts, idx, rgba)
    for i in range(n):
        a = 2.0 * math.pi * i / n
        verts.append([inner * math.cos(a), inner * math.sin(a), 0.0])
        verts.append([outer * math.cos(a), outer * math.sin(a), 0.0])
    for i in range(n):
        a, b, c, d = 2 * i, 2 * i + 1, (2 * i + 2) % (2 * n), (2 * i + 3) % (2 * n)
        idx += [a, b, d, a, d, c]
    return flat_mesh(p, verts, idx, rgba)


def build_visual_scene(p):
    """The floor, the robot, its marker and the target's ring marker; returns (robot, wheels,
    robot marker, target)."""
    import tempfile
    size, cx, cy = 12.0, 0.0, 1.0
    h = size / 2.0
    floor = flat_mesh(p, [[cx - h, cy - h, 0], [cx + h, cy - h, 0], [cx + h, cy + h, 0], [cx - h, cy + h, 0]],
                      [0, 1, 2, 0, 2, 3], [1, 1, 1, 1], uvs=[[0, 0], [1, 0], [1, 1], [0, 1]])
    floor_body = p.createMultiBody(0, -1, floor)
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "floor.png")
        floor_texture(path, size, 0.5)
        p.changeVisualShape(floor_body, -1, textureUniqueId=p.loadTexture(path))
    build_visual_scene.floor = floor_body
    robot = p.loadURDF(os.path.join(HERE, "pioneer.urdf"), [0, 0, WHEEL_RADIUS], useFixedBase=True,
                       flags=p.URDF_USE_INERTIA_FROM_FILE)
    wheels = wheel_joints(p, robot)
    marker = p.createMultiBody(0, -1, disk_mesh(p, 0.0, ROBOT_MARKER_R, RED), [0, 0, MARKER_Z])
    target = p.createMultiBody(0, -1, disk_mesh(p, TARGET_HOLE_R, TARGET_OUTER_R, GREEN), [0, 0.5, TARGET_Z])
    return robot, wheels, marker, target


def wheel_joints(p, robot):
    names = {p.getJointInfo(robot, j)[1].decode(): j for j in range(p.getNumJoints(robot))}
    return names["left_wheel_joint"], names["right_wheel_joint"]


class Renderer:
    """A scene to render from snapshots: (base pos, base orn, wheel angles, target xy).

    The camera and the floor never move, and TinyRenderer spends most of a frame on the floor
    and on the frame's size (at 640 × 480 here: ~90 ms in all, 9 ms for an empty frame): so the
    floor is rendered once, alone, and each frame renders only the robot and the markers (the
    floor removed), and only in the smallest rectangle of pixels that holds their bounding
    boxes (a crop of the camera's frustum, sampled on the very pixel grid of the full image),
    laid over that background where they were drawn (nearer than the depth buffer's clear
    value). Without shadows that is the full render, pixel for pixel but for a few tyre pixels
    where a wheel touches the floor (--full-render renders everything every frame, to compare)."""

    def __init__(self, args):
        import pybullet
        self.p = pybullet
        self.client = pybullet.connect(pybullet.DIRECT)
        self.robot, self.wheels, self.marker, self.target = build_visual_scene(pybullet)
        self.floor = build_visual_scene.floor
        self.camera = camera_of(pybullet, args)
        self.shadow = 1 if args.shadow else 0
        self.composite = not (args.full_render or args.shadow)
        self.proj = np.array(self.camera.proj).reshape(4, 4, order="F")
        self.crop_px = 0
        if self.composite:
            away = [100.0, 100.0, -100.0]
            for body in (self.robot, self.marker, self.target):
                pybullet.resetBasePositionAndOrientation(body, away, [0, 0, 0, 1])
            self.background = self.draw()[0].copy()
            pybullet.removeBody(self.floor)
            # What an empty pixel's depth is (the buffer's clear value, not quite 1).
            self.clear_depth = float(self.draw()[1].min())

    def draw(self, box=None):
        """The scene in the full frame, or in box = (x0, y0, w, h) of it (pixels)."""
        p, c = self.p, self.camera
        width, height, proj = c.width, c.height, c.proj
        if box is not None:
            # The crop's NDC from the full frame's (TinyRenderer samples column i at the
            # viewport's x = i, row r at y = r + 1 from the top, in any frame size):
            # x_c = (W / w) x + (W - 2 x0) / w - 1, y_c = (H / h) y + 1 - H / h + 2 y0 / h.
            x0, y0, width, height = box
            m = self.proj.copy()
            m[0] = (c.width / width) * self.proj[0] + ((c.width - 2.0 * x0) / width - 1.0) * self.proj[3]
            m[1] = (c.height / height) * self.proj[1] + (1.0 - c.height / height + 2.0 * y0 / height) * self.proj[3]
            proj = m.flatten(order="F").tolist()
        img = p.getCameraImage(
            width, height, c.view, proj, renderer=p.ER_TINY_RENDERER,
            lightDirection=[0.6, -0.9, 2.0], lightColor=[1.0, 1.0, 1.0], lightDistance=4.0,
            shadow=self.shadow, lightAmbientCoeff=0.55, lightDiffuseCoeff=0.45,
            lightSpecularCoeff=0.05, flags=p.ER_NO_SEGMENTATION_MASK)
        rgb = np.asarray(img[2], np.uint8).reshape(height, width, 4)[:, :, :3]
        depth = np.asarray(img[3], np.float32).reshape(height, width)
        return rgb, depth

    def bounds(self, marker_xyz, target_xy):
        """The pixel rectangle (x0, y0, w, h) that holds the robot and both markers, or None."""
        p, c = self.p, self.camera
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        # The robot's links by their collision shapes (its visuals lie within them); the
        # markers, which have none (PyBullet gives them no bounding box), by their discs.
        for link in range(-1, p.getNumJoints(self.robot)):
            a, b = p.getAABB(self.robot, link)
            lo, hi = np.minimum(lo, a), np.maximum(hi, b)
        for (x, y, z), r in ((marker_xyz, ROBOT_MARKER_R), ((target_xy[0], target_xy[1], TARGET_Z), TARGET_OUTER_R)):
            lo = np.minimum(lo, [x - r, y - r, z - 0.001])
            hi = np.maximum(hi, [x + r, y + r, z + 0.001])
        us, vs = [], []
        for k in range(8):
            corner = [(hi if k >> i & 1 else lo)[i] for i in range(3)]
            u, v = c.pixel(corner)
            us.append(u)
            vs.append(v)
        x0, x1 = max(0, int(math.floor(min(us))) - 2), min(c.width - 1, int(math.ceil(max(us))) + 2)
        y0, y1 = max(0, int(math.floor(min(vs))) - 2), min(c.height - 1, int(math.ceil(max(vs))) + 2)
        if x1 < x0 or y1 < y0:
            return None
        return x0, y0, x1 - x0 + 1, y1 - y0 + 1

    def render(self, pos, orn, wheels, target_xy):
        p = self.p
        p.resetBasePositionAndOrientation(self.robot, *com_pose(p, self.robot, pos, orn))
        for j, a in zip(self.wheels, wheels):
            p.resetJointState(self.robot, j, a)
        marker = p.multiplyTransforms(pos, orn, [0, 0, MARKER_TOP_IN_BASE], [0, 0, 0, 1])
        p.resetBasePositionAndOrientation(self.marker, *marker)
        p.resetBasePositionAndOrientation(self.target, [target_xy[0], target_xy[1], TARGET_Z], [0, 0, 0, 1])
        if not self.composite:
            return np.ascontiguousarray(self.draw()[0])
        out = self.background.copy()
        box = self.bounds(marker[0], target_xy)
        self.crop_px = 0 if box is None else box[2] * box[3]
        if box is not None:
            x0, y0, w, h = box
            rgb, depth = self.draw(box)
            drawn = depth < self.clear_depth
            out[y0:y0 + h, x0:x0 + w][drawn] = rgb[drawn]
        return out


class MjpegServer:
    """multipart/x-mixed-replace JPEG parts of the newest frame to every client (any path), each
    with Content-Length and X-Timestamp, as crates/uvs-mjpeg's server writes them."""

    BOUNDARY = "worldframe"

    def __init__(self, listen):
        host, port = listen.rsplit(":", 1)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host, int(port)))
        self.sock.listen(8)
        self.sock.settimeout(0.2)
        self.cond = threading.Condition()
        self.frame = (0, b"", 0)  # number, jpeg, realtime ns of the exposure
        self.stopping = False
        self.clients = 0
        self.thread = threading.Thread(target=self.accept, daemon=True)
        self.thread.start()

    def publish(self, jpeg, exposure_real_ns):
        with self.cond:
            self.frame = (self.frame[0] + 1, jpeg, exposure_real_ns)
            self.cond.notify_all()

    def accept(self):
        while not self.stopping:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                continue
            threading.Thread(target=self.serve, args=(conn,), daemon=True).start()

    def serve(self, conn):
        self.clients += 1
        try:
            conn.settimeout(5.0)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            head = b""
            while b"\r\n\r\n" not in head and b"\n\n" not in head and len(head) < 65536:
                chunk = conn.recv(4096)
                if not chunk:
                    return
                head += chunk
            conn.sendall((
                "HTTP/1.0 200 OK\r\nServer: uvs world\r\nConnection: close\r\n"
                "Cache-Control: no-cache, private\r\nPragma: no-cache\r\n"
                f"Content-Type: multipart/x-mixed-replace; boundary={self.BOUNDARY}\r\n\r\n").encode())
            sent = 0
            while not self.stopping:
                with self.cond:
                    self.cond.wait_for(lambda: self.frame[0] != sent or self.stopping, timeout=0.2)
                    number, jpeg, ns = self.frame
                if number == sent or self.stopping:
                    continue
                sent = number
                ts = f"{ns // 1_000_000_000}.{(ns // 1000) % 1_000_000:06d}"
                conn.sendall((
                    f"--{self.BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n"
                    f"X-Timestamp: {ts}\r\n\r\n").encode() + jpeg + b"\r\n")
        except OSError:
            pass
        finally:
            self.clients -= 1
            conn.close()

    def close(self):
        self.stopping = True
        with self.cond:
            self.cond.notify_all()
        self.sock.close()
        self.thread.join(1.0)


def encode_jpeg(rgb, quality, subsampling):
    from PIL import Image
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, "JPEG", quality=quality, subsampling=subsampling)
    return buf.getvalue()


def render_process(args, snapshots, results):
    """The renderer's process: poses in from `snapshots` (newest only: a late renderer skips),
    frames out over MJPEG, a line per frame back over `results`."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the world stops it, after the base
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        server = MjpegServer(args.listen)
    except OSError as e:
        results.send({"kind": "error", "what": f"--listen {args.listen}: {e}"})
        return
    renderer = Renderer(args)
    results.send({"kind": "listening"})
    subsampling = {"420": 2, "422": 1, "444": 0}[args.jpeg_subsampling]
    saved = 0
    try:
        while True:
            if not snapshots.poll(0.2):
                continue
            snap = snapshots.recv()
            skipped = 0
            while snap is not None and snapshots.poll():
                snap = snapshots.recv()
                skipped += 1
            if snap is None:
                break
            t = time.perf_counter()
            rgb = renderer.render(snap["pos"], snap["orn"], snap["wheels"], snap["target"])
            t_render = time.perf_counter()
            jpeg = encode_jpeg(rgb, args.jpeg_quality, subsampling)
            t_encode = time.perf_counter()
            server.publish(jpeg, snap["exposure_real_ns"])
            ready = time.monotonic_ns()
            if args.save_frames and snap["seq"] % args.save_every == 0:
                from PIL import Image
                os.makedirs(args.save_frames, exist_ok=True)
                Image.fromarray(rgb).save(os.path.join(args.save_frames, f"frame{snap['seq']:06d}.png"))
                saved += 1
            results.send({
                "kind": "frame", "seq": snap["seq"], "exposure_ns": snap["exposure_ns"],
                "exposure_real_ns": snap["exposure_real_ns"], "ready_ns": ready,
                "render_ms": (t_render - t) * 1e3, "encode_ms": (t_encode - t_render) * 1e3,
                "bytes": len(jpeg), "skipped": skipped, "clients": server.clients})
    except (EOFError, OSError):
        pass
    finally:
        server.close()
        ru = os.times()
        try:
            results.send({"kind": "renderer_done", "cpu_s": ru.user + ru.system})
        except OSError:
            pass


# ---------------------------------------------------------------------------------------------
# The physics: the base, its driver and encoders, on a plane, in real time.

class Base:
    """The base in the physics scene with its driver (clamp, ramp, motor lag, watchdog) and
    its encoder odometry."""

    def __init__(self, p, args):
        self.p, self.args = p, args
        self.dt = 1.0 / args.physics_hz
        p.setGravity(0, 0, -9.81)
        p.setTimeStep(self.dt)
        p.setPhysicsEngineParameter(numSolverIterations=50, deterministicOverlappingPairs=1)
        plane = p.createMultiBody(0, p.createCollisionShape(p.GEOM_PLANE))
        p.changeDynamics(plane, -1, lateralFriction=1.0, rollingFriction=0.0, spinningFriction=0.0)
        yaw0 = math.radians(args.start_yaw_deg)
        self.robot = p.loadURDF(os.path.join(HERE, "pioneer.urdf"),
                                [args.start[0], args.start[1], WHEEL_RADIUS + 0.002],
                                p.getQuaternionFromEuler([0, 0, yaw0]), flags=p.URDF_USE_INERTIA_FROM_FILE)
        self.wheels = wheel_joints(p, self.robot)
        caster = [j for j in range(p.getNumJoints(self.robot))
                  if p.getJointInfo(self.robot, j)[12].decode() == "caster"][0]
        for j in self.wheels:
            p.changeDynamics(self.robot, j, lateralFriction=args.wheel_friction,
                             rollingFriction=0.0, spinningFriction=0.002)
        p.changeDynamics(self.robot, caster, lateralFriction=args.caster_friction,
                         rollingFriction=0.0, spinningFriction=0.0)
        # The driver's state: the command (clamped), the ramped body speeds, the wheels' lagged
        # set points. The driver converts with its calibration, which is odometry's.
        self.cmd = [0.0, 0.0]
        self.ref = [0.0, 0.0]
        self.wheel_set = [0.0, 0.0]
        self.radius_cal = WHEEL_RADIUS * (1.0 + args.odom_radius_error)
        self.track_cal = TRACK * (1.0 + args.odom_track_error)
        self.lag = (1.0 - math.exp(-self.dt / (args.motor_lag_ms / 1000.0))) if args.motor_lag_ms > 0 else 1.0
        # Settle on the floor before the clock starts (0.5 s, wheels held).
        for _ in range(int(0.5 * args.physics_hz)):
            self.actuate()
            p.stepSimulation()
        # Odometry: from the encoders' counts, in the odom frame (the start pose).
        self.counts = self.read_counts()
        self.odom = [0.0, 0.0, 0.0]

    def actuate(self):
        p, a = self.p, self.args
        dv = a.accel * self.dt
        dw = a.accel_turn * self.dt
        self.ref[0] += max(-dv, min(dv, self.cmd[0] - self.ref[0]))
        self.ref[1] += max(-dw, min(dw, self.cmd[1] - self.ref[1]))
        v, w = self.ref
        target = [(v - 0.5 * w * self.track_cal) / self.radius_cal, (v + 0.5 * w * self.track_cal) / self.radius_cal]
        for i in range(2):
            self.wheel_set[i] += (target[i] - self.wheel_set[i]) * self.lag
        p.setJointMotorControlArray(self.robot, list(self.wheels), p.VELOCITY_CONTROL,
                                    targetVelocities=list(self.wheel_set),
                                    forces=[a.wheel_torque, a.wheel_torque])

    def command(self, v, w):
        """The newest Twist (linear.x, angular.z), clamped; one that is not finite stops."""
        a = self.args
        if not (math.isfinite(v) and math.isfinite(w)):
            v = w = 0.0
        self.cmd = [max(-a.max_speed, min(a.max_speed, v)),
                    max(-math.radians(a.max_turn_deg), min(math.radians(a.max_turn_deg), w))]

    def read_counts(self):
        cpr = self.args.encoder_cpr
        states = self.p.getJointStates(self.robot, list(self.wheels))
        self.wheel_angle = [s[0] for s in states]
        self.wheel_rate = [s[1] for s in states]
        return [math.floor(s[0] / (2.0 * math.pi) * cpr) for s in states]

    def integrate_odometry(self):
        counts = self.read_counts()
        k = 2.0 * math.pi * self.radius_cal / self.args.encoder_cpr
        dl = (counts[0] - self.counts[0]) * k
        dr = (counts[1] - self.counts[1]) * k
        self.counts = counts
        ds, dth = 0.5 * (dl + dr), (dr - dl) / self.track_cal
        mid = self.odom[2] + 0.5 * dth
        self.odom[0] += ds * math.cos(mid)
        self.odom[1] += ds * math.sin(mid)
        self.odom[2] += dth

    def step(self):
        self.actuate()
        self.p.stepSimulation()
        self.integrate_odometry()

    def pose(self):
        """base_link's true pose (its origin: the axle's midpoint)."""
        return link_pose(self.p, self.robot, *self.p.getBasePositionAndOrientation(self.robot))

    def body_twist(self):
        """The axle midpoint's forward speed and the yaw rate."""
        com, _ = self.p.getBasePositionAndOrientation(self.robot)
        lin, ang = self.p.getBaseVelocity(self.robot)
        pos, orn = self.pose()
        r = np.array(pos) - np.array(com)
        v = np.array(lin) + np.cross(np.array(ang), r)
        yaw = yaw_of(orn)
        return float(v[0] * math.cos(yaw) + v[1] * math.sin(yaw)), ang[2]


def dds_endpoints(args):
    """The Twist reader and a wait set on it, the odometry writer, and the truth writer when
    --publish-truth (world/dds.py)."""
    truth = (args.truth_topic, Odometry) if args.publish_truth else None
    participant, twists, waitset, (odom, truth) = dds.endpoints(
        args.domain, (args.cmd_vel, Twist), [(args.odom, Odometry), truth])
    return participant, twists, waitset, odom, truth


def percentiles(values):
    if not values:
        return {"n": 0}
    a = np.asarray(values, float)
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)), "p90": float(np.percentile(a, 90)),
            "p99": float(np.percentile(a, 99)), "max": float(a.max()), "mean": float(a.mean())}


def run_world(args):
    import multiprocessing as mp
    import pybullet as p

    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append("SIGTERM"))
    signal.signal(signal.SIGINT, lambda *_: stop.append("SIGINT"))

    # The renderer first (its own process, spawned before DDS and the physics exist here).
    ctx = mp.get_context("spawn")
    snap_rx, snap_tx = ctx.Pipe(duplex=False)
    res_rx, res_tx = ctx.Pipe(duplex=False)
    renderer = ctx.Process(target=render_process, args=(args, snap_rx, res_tx), name="world-renderer", daemon=True)
    renderer.start()
    snap_rx.close()
    res_tx.close()
    if not res_rx.poll(30.0):
        print("pioneer_world: the renderer did not start within 30 s", file=sys.stderr)
        renderer.terminate()
        return 1
    first = res_rx.recv()
    if first.get("kind") != "listening":
        print(f"pioneer_world: {first.get('what', first)}", file=sys.stderr)
        renderer.join(2.0)
        return 2

    p.connect(p.DIRECT)
    base = Base(p, args)
    camera = camera_of(p, args)
    ring = Ring(args.ring_start, args.ring_length, args.ring_heading_deg, args.clockwise)
    participant, twists, waitset, odom_w, truth_w = dds_endpoints(args)

    truth_log = open(args.truth_log, "w", buffering=1 << 16) if args.truth_log else None
    twist_log = open(args.twist_log, "w", buffering=1) if args.twist_log else None

    def log(row):
        if truth_log:
            truth_log.write(json.dumps(row, separators=(",", ":")) + "\n")

    dt_ns = int(round(1e9 / args.physics_hz))
    every = lambda ms: max(1, int(round(ms * 1e6 / dt_ns)))  # noqa: E731
    truth_every, odom_every, cam_every = every(args.truth_every_ms), every(1000.0 / args.odom_hz), every(args.camera_period_ms)
    # CLOCK_REALTIME − CLOCK_MONOTONIC, the tightest of a few readings (stamps and X-Timestamp).
    rt_off = min((time.time_ns() - time.monotonic_ns()) for _ in range(20))
    t0 = time.monotonic_ns()
    target_start = [None]
    yaw0 = math.radians(args.start_yaw_deg)

    meta = {
        "kind": "meta", "t0_ns": t0, "realtime_minus_monotonic_ns": rt_off,
        "physics_hz": args.physics_hz, "camera_period_ms": args.camera_period_ms,
        "camera": {"position": camera.position, "look_at": camera.look_at, "fov_deg": camera.fov_deg,
                   "width": camera.width, "height": camera.height, "view": list(camera.view),
                   "proj": list(camera.proj), "pinhole": camera.intrinsics(),
                   "pixel_convention": "(0,0) centre of the top-left pixel, u right, v down"},
        "ring": {"start": list(args.ring_start), "length_m": args.ring_length, "heading_deg": args.ring_heading_deg,
                 "clockwise": args.clockwise, "centre": ring.centre.tolist(), "radius_m": ring.radius},
        "speed_m_s": args.speed, "start_after_s": args.start_after_s, "start_from": args.start_from,
        "robot_start": {"xy": list(args.start), "yaw_deg": args.start_yaw_deg},
        "marker_z": MARKER_Z, "target_z": TARGET_Z,
        "odom": {"radius_error": args.odom_radius_error, "track_error": args.odom_track_error,
                 "encoder_cpr": args.encoder_cpr},
        "driver": {"max_speed": args.max_speed, "max_turn_deg": args.max_turn_deg, "accel": args.accel,
                   "accel_turn": args.accel_turn, "watchdog_ms": args.watchdog_ms, "motor_lag_ms": args.motor_lag_ms},
    }
    log(meta)
    if args.start_from == "launch":
        target_start[0] = t0 + int(args.start_after_s * 1e9)
        log({"kind": "event", "what": "target_start", "t_ns": target_start[0]})
    print("pioneer_world: robot at ({:.3f}, {:.3f}) m yaw {:.1f}°; ring from ({:.3f}, {:.3f}) m heading {:.1f}°, "
          "{:.3f} m long ({}), centre ({:.4f}, {:.4f}) m, at {:.3f} m/s from {:.1f} s after the {}; camera at {} "
          "looking at {}, {:.0f}° vertical, {}×{} px every {:.0f} ms; MJPEG on http://{}/stream".format(
              args.start[0], args.start[1], args.start_yaw_deg, args.ring_start[0], args.ring_start[1],
              args.ring_heading_deg, args.ring_length, "clockwise" if args.clockwise else "counter-clockwise",
              ring.centre[0], ring.centre[1], args.speed, args.start_after_s,
              "launch" if args.start_from == "launch" else "first Twist", camera.position, camera.look_at,
              camera.fov_deg, camera.width, camera.height, args.camera_period_ms, args.listen), flush=True)

    def target_at(t_ns):
        """The target's position, unit direction and speed at t_ns."""
        s0 = target_start[0]
        moving = s0 is not None and t_ns >= s0
        s = args.speed * (t_ns - s0) / 1e9 if moving else 0.0
        pos, d = ring.at(s)
        return pos, d, (args.speed if moving else 0.0)

    def odom_in_world():
        ox, oy, oyaw = base.odom
        c, s = math.cos(yaw0), math.sin(yaw0)
        return [args.start[0] + c * ox - s * oy, args.start[1] + s * ox + c * oy, oyaw + yaw0]

    last_twist = [None]
    watchdog_stopped = [True]
    lateness_ms = []
    frames = {"n": 0, "render_ms": [], "encode_ms": [], "age_ms": [], "skipped": 0}
    renderer_cpu = [None]
    ready_written = [False]
    seq = 0
    n = 0
    next_ns = t0 + dt_ns
    odom_prev = (t0, list(base.odom))

    def take_twists():
        for t in twists.take(N=1000):
            if not isinstance(t, Twist):
                continue  # a writer gone (Cyclone's InvalidSample): no command in it
            now = time.monotonic_ns()
            if last_twist[0] is None:
                log({"kind": "event", "what": "first_twist", "t_ns": now})
                if args.start_from == "first-twist":
                    target_start[0] = now + int(args.start_after_s * 1e9)
                    log({"kind": "event", "what": "target_start", "t_ns": target_start[0]})
            last_twist[0] = now
            watchdog_stopped[0] = False
            base.command(t.linear.x, t.angular.z)
            if twist_log:
                twist_log.write(json.dumps({"t": now / 1e9, "vx": t.linear.x, "vy": t.linear.y, "wz": t.angular.z}) + "\n")

    def drain_results():
        while res_rx.poll():
            try:
                r = res_rx.recv()
            except EOFError:
                return False
            if r["kind"] == "frame":
                frames["n"] += 1
                frames["render_ms"].append(r["render_ms"])
                frames["encode_ms"].append(r["encode_ms"])
                frames["age_ms"].append((r["ready_ns"] - r["exposure_ns"]) / 1e6)
                frames["skipped"] += r["skipped"]
                log(r)
                if not ready_written[0] and args.ready_file:
                    with open(args.ready_file + ".tmp", "w") as f:
                        f.write(json.dumps({"listen": args.listen, "pid": os.getpid()}) + "\n")
                    os.replace(args.ready_file + ".tmp", args.ready_file)
                    ready_written[0] = True
            elif r["kind"] == "renderer_done":
                renderer_cpu[0] = r["cpu_s"]
        return True

    def on_step(t_ns, stopping):
        nonlocal seq, odom_prev
        if n % odom_every == 0:
            ns_real = t_ns + rt_off
            t_prev, o_prev = odom_prev
            span = max((t_ns - t_prev) / 1e9, 1e-9)
            ds = math.hypot(base.odom[0] - o_prev[0], base.odom[1] - o_prev[1])
            fwd = (base.odom[0] - o_prev[0]) * math.cos(base.odom[2]) + (base.odom[1] - o_prev[1]) * math.sin(base.odom[2])
            v = math.copysign(ds, fwd) / span
            w = (base.odom[2] - o_prev[2]) / span
            odom_prev = (t_ns, list(base.odom))
            odom_w.write(odometry(ns_real, "odom", "base_link", base.odom[0], base.odom[1], base.odom[2], v, w, 0.001))
            if truth_w is not None:
                pos, orn = base.pose()
                bv, bw = base.body_twist()
                truth_w.write(odometry(ns_real, "world", "base_link", pos[0], pos[1], yaw_of(orn), bv, bw, 0.0))
                tp, td, ts = target_at(t_ns)
                turn = ring.sign * ts / ring.radius
                truth_w.write(odometry(ns_real, "world", "target", tp[0], tp[1], math.atan2(td[1], td[0]), ts, turn, 0.0))
        if n % cam_every == 0 and not stopping:
            pos, orn = base.pose()
            tp, _, _ = target_at(t_ns)
            seq += 1
            try:
                snap_tx.send({"seq": seq, "exposure_ns": t_ns, "exposure_real_ns": t_ns + rt_off, "pos": list(pos),
                              "orn": list(orn), "wheels": list(base.wheel_angle), "target": tp.tolist()})
            except OSError:
                pass
        if n % truth_every == 0 and truth_log:
            pos, orn = base.pose()
            rm = marker_of(p, pos, orn)
            tp, _, ts = target_at(t_ns)
            tm = [float(tp[0]), float(tp[1]), MARKER_Z]
            log({"kind": "state", "t_ns": t_ns, "x": pos[0], "y": pos[1], "yaw": yaw_of(orn),
                 "robot_marker": rm, "target_marker": tm, "robot_px": camera.pixel(rm),
                 "target_px": camera.pixel(tm), "wheel_rad_s": list(base.wheel_rate),
                 "cmd": list(base.cmd), "odom": odom_in_world(), "target_moving": ts > 0.0,
                 "stopping": stopping})

    def advance(until_ns, stopping=False):
        """Steps the physics up to until_ns (all the steps due: catching up after a stall)."""
        nonlocal n, next_ns
        while next_ns <= until_ns:
            now = time.monotonic_ns()
            lateness_ms.append((now - next_ns) / 1e6)
            if not stopping and last_twist[0] is not None and not watchdog_stopped[0] \
                    and next_ns - last_twist[0] > args.watchdog_ms * 1e6:
                base.command(0.0, 0.0)
                watchdog_stopped[0] = True
                log({"kind": "event", "what": "watchdog_stop", "t_ns": next_ns})
            base.step()
            n += 1
            on_step(next_ns, stopping)
            next_ns += dt_ns

    end_ns = t0 + int(args.seconds * 1e9) if args.seconds else None
    reason = "seconds"
    renderer_alive = True
    while True:
        if stop:
            reason = stop[0]
            break
        now = time.monotonic_ns()
        if end_ns is not None and now >= end_ns:
            break
        if now < next_ns:
            if waitset.wait(next_ns - now) > 0:
                take_twists()
            continue
        advance(now)
        if renderer_alive:
            renderer_alive = drain_results()
            if not renderer.is_alive():
                print("pioneer_world: the renderer died; ending", file=sys.stderr)
                reason = "renderer died"
                break

    # Stop the base first: zero command, ramp down (at most 2 s), still in real time.
    base.command(0.0, 0.0)
    log({"kind": "event", "what": "stopping", "reason": reason, "t_ns": time.monotonic_ns()})
    limit = time.monotonic_ns() + 2_000_000_000
    while time.monotonic_ns() < limit:
        advance(time.monotonic_ns(), stopping=True)
        if abs(base.ref[0]) < 1e-6 and abs(base.ref[1]) < 1e-6 and max(abs(x) for x in base.wheel_rate) < 0.01:
            break
        time.sleep(0.002)
    odom_w.write(odometry(time.time_ns(), "odom", "base_link", base.odom[0], base.odom[1], base.odom[2], 0.0, 0.0, 0.001))
    # Then the camera.
    try:
        snap_tx.send(None)
    except OSError:
        pass
    renderer.join(5.0)
    drain_results()
    if renderer.is_alive():
        renderer.terminate()
        renderer.join(2.0)
    wall = (time.monotonic_ns() - t0) / 1e9
    cpu = os.times()
    stats = {
        "kind": "stats", "reason": reason, "wall_s": wall, "steps": n, "physics_hz": args.physics_hz,
        "sim_s": n * dt_ns / 1e9,
        "lateness_ms": percentiles(lateness_ms),
        "steps_late_over_5ms": int(sum(1 for x in lateness_ms if x > 5.0)),
        "steps_late_over_20ms": int(sum(1 for x in lateness_ms if x > 20.0)),
        "frames": {"n": frames["n"], "skipped_by_renderer": frames["skipped"],
                   "render_ms": percentiles(frames["render_ms"]), "encode_ms": percentiles(frames["encode_ms"]),
                   "exposure_to_served_ms": percentiles(frames["age_ms"])},
        "cpu_s": {"physics_process": cpu.user + cpu.system, "renderer_process": renderer_cpu[0]},
        "cpu_percent_of_one_core": {
            "physics_process": 100.0 * (cpu.user + cpu.system) / max(wall, 1e-9),
            "renderer_process": None if renderer_cpu[0] is None else 100.0 * renderer_cpu[0] / max(wall, 1e-9)},
        "odometry_end_world": odom_in_world(),
        "truth_end": {"x": base.pose()[0][0], "y": base.pose()[0][1], "yaw": yaw_of(base.pose()[1])},
    }
    log(stats)
    if truth_log:
        truth_log.close()
    if twist_log:
        twist_log.close()
    if args.stats:
        with open(args.stats + ".tmp", "w") as f:
            json.dump(stats, f, indent=1)
        os.replace(args.stats + ".tmp", args.stats)
    lat = stats["lateness_ms"]
    print("pioneer_world: ended ({}) after {:.1f} s: {} steps, lateness p50 {:.2f} p99 {:.2f} max {:.2f} ms; {} frames, "
          "render p50 {:.1f} ms; CPU {:.0f} % (physics) + {} % (renderer)".format(
              reason, wall, n, lat.get("p50", 0), lat.get("p99", 0), lat.get("max", 0), frames["n"],
              stats["frames"]["render_ms"].get("p50", 0), stats["cpu_percent_of_one_core"]["physics_process"],
              "?" if renderer_cpu[0] is None else "{:.0f}".format(stats["cpu_percent_of_one_core"]["renderer_process"])),
          flush=True)
    del participant
    return 0


def snapshot(args):
    """One frame of the scene to a PNG, with the markers' projected and rendered centroids."""
    from PIL import Image
    import colorsys
    r = Renderer(args)
    ring = Ring(args.ring_start, args.ring_length, args.ring_heading_deg, args.clockwise)
    x, y, yaw = args.snapshot_robot
    pos = [x, y, WHEEL_RADIUS]
    orn = r.p.getQuaternionFromEuler([0, 0, math.radians(yaw)])
    tp, _ = ring.at(args.snapshot_target_m)
    t = time.perf_counter()
    rgb = r.render(pos, orn, [0.0, 0.0], tp)
    ms = (time.perf_counter() - t) * 1e3
    Image.fromarray(rgb).save(args.snapshot)
    times = []
    for _ in range(10):
        t = time.perf_counter()
        r.render(pos, orn, [0.0, 0.0], tp)
        times.append((time.perf_counter() - t) * 1e3)
    f = rgb.astype(float) / 255.0
    mx, mn = f.max(axis=2), f.min(axis=2)
    sat = np.where(mx > 0, (mx - mn) / np.maximum(mx, 1e-9), 0)
    redness = (f[:, :, 0] == mx) & (sat > 0.35) & (mx > 0.35) & (f[:, :, 1] < 0.5 * f[:, :, 0])
    greenness = (f[:, :, 1] == mx) & (sat > 0.35) & (mx > 0.35)
    out = {"png": args.snapshot, "render_ms_first": ms, "render_ms_median": float(np.median(times)),
           "robot_px_projected": r.camera.pixel(marker_of(r.p, pos, orn)),
           "target_px_projected": r.camera.pixel([tp[0], tp[1], MARKER_Z])}
    for name, mask in (("robot", redness), ("target", greenness)):
        vs, us = np.nonzero(mask)
        out[name + "_px_rendered"] = [float(us.mean()), float(vs.mean())] if us.size else None
        out[name + "_area_px"] = int(us.size)
        if us.size:
            px = rgb[vs, us].astype(float).mean(axis=0)
            h, s, v = colorsys.rgb_to_hsv(*(px / 255.0))
            out[name + "_mean_hsv"] = [h * 360.0, s, v]
    print(json.dumps(out))
    return 0


def parse(argv):
    ap = argparse.ArgumentParser(prog="pioneer_world.py", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    a = ap.add_argument
    a("--listen", default="127.0.0.1:8081", help="the MJPEG server's address (path /stream, or any)")
    a("--domain", type=int, default=0)
    a("--cmd-vel", default="/cmd_vel")
    a("--odom", default="/odom")
    a("--truth-topic", default="/world/truth")
    a("--publish-truth", action="store_true", help="publish the exact poses of robot and target (reference.py)")
    a("--seconds", type=float, default=None, help="end after this long (default: on SIGTERM/SIGINT)")
    # The base and its driver.
    a("--physics-hz", type=float, default=200.0)
    a("--start", type=float, nargs=2, default=[0.0, 0.0], metavar=("X", "Y"), help="the robot's start, m")
    a("--start-yaw-deg", type=float, default=90.0)
    a("--max-speed", type=float, default=1.6, help="m/s")
    a("--max-turn-deg", type=float, default=300.0, help="°/s")
    a("--accel", type=float, default=1.0, help="linear acceleration limit, m/s²")
    a("--accel-turn", type=float, default=6.0, help="angular acceleration limit, rad/s²")
    a("--watchdog-ms", type=float, default=200.0)
    a("--motor-lag-ms", type=float, default=20.0, help="the wheels' first-order lag behind their set points")
    a("--wheel-torque", type=float, default=4.0, help="the motors' torque limit at the wheel, N m")
    a("--wheel-friction", type=float, default=0.9)
    a("--caster-friction", type=float, default=0.02)
    a("--encoder-cpr", type=int, default=2000, help="encoder counts per wheel revolution")
    a("--odom-radius-error", type=float, default=0.005, help="odometry's wheel radius, relative error")
    a("--odom-track-error", type=float, default=0.0, help="odometry's track, relative error")
    a("--odom-hz", type=float, default=50.0)
    # The target.
    a("--speed", type=float, default=0.25, help="the target's speed, m/s")
    a("--ring-start", type=float, nargs=2, default=[0.0, 0.5], metavar=("X", "Y"), help="m")
    a("--ring-length", type=float, default=3.0, help="circumference, m")
    a("--ring-heading-deg", type=float, default=0.0)
    a("--clockwise", action="store_true")
    a("--start-after-s", type=float, default=1.0, help="the target stands still this long")
    a("--start-from", choices=["launch", "first-twist"], default="launch",
      help="what --start-after-s counts from: the world's launch or the first Twist received")
    # The camera.
    a("--camera-pos", type=float, nargs=3, default=[0.5, -1.6, 3.0], metavar=("X", "Y", "Z"))
    a("--camera-look-at", type=float, nargs=3, default=[0.0, 0.9, 0.0], metavar=("X", "Y", "Z"))
    a("--fov-deg", type=float, default=40.0, help="vertical field of view")
    a("--width", type=int, default=640)
    a("--height", type=int, default=480)
    a("--camera-period-ms", type=float, default=20.0)
    a("--jpeg-quality", type=int, default=90)
    a("--jpeg-subsampling", choices=["420", "422", "444"], default="420")
    a("--shadow", action="store_true", help="TinyRenderer's shadows (costs render time; renders in full)")
    a("--full-render", action="store_true", help="render the floor every frame too (see Renderer)")
    a("--save-frames", default=None, help="a folder to save every --save-every'th frame into as PNG")
    a("--save-every", type=int, default=25)
    # Logs.
    a("--truth-log", default=None)
    a("--truth-every-ms", type=float, default=10.0)
    a("--twist-log", default=None)
    a("--stats", default=None)
    a("--ready-file", default=None)
    # One frame only.
    a("--snapshot", default=None, metavar="PNG")
    a("--snapshot-robot", type=float, nargs=3, default=[0.0, 0.0, 90.0], metavar=("X", "Y", "YAW_DEG"))
    a("--snapshot-target-m", type=float, default=0.0)
    args = ap.parse_args(argv)
    if args.physics_hz <= 0 or args.camera_period_ms <= 0 or args.odom_hz <= 0 or args.encoder_cpr <= 0:
        ap.error("--physics-hz, --camera-period-ms, --odom-hz and --encoder-cpr must be positive")
    return args


def main(argv):
    args = parse(argv[1:])
    if args.snapshot:
        return snapshot(args)
    return run_world(args)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
