#!/usr/bin/env python3
"""The yardstick: a good classical controller for world/pioneer_world.py's base that sees the
exact poses of robot and target (the world's rt/world/truth, published only with
--publish-truth), as late as uvs sees the camera's frames (each message held until --delay-ms
after its stamp), and commands rt/cmd_vel at --rate-hz, within the base's limits. What uvs gets
from an uncalibrated camera can be set beside what this gets from exact poses over the same link.

    reference.py [--delay-ms 40] [--seconds 30] [--rate-hz 50] [--log FILE.jsonl] [--no-predict]

Delay compensation: the robot is predicted from its delayed pose and body twist to now (and
--lead-ms 3 on: the way of a Twist to the wheels, the base's next physics step) by the
Twists this controller sent since (each through the base's acceleration limits and motor lag,
as the base's driver takes them); the target by a constant speed and turn rate fitted to its
last delayed poses (three, --fit-s apart in all).

The law: the point P a distance d (--offset-m, 0.15 m) ahead of the axle moves as
Pdot = v h + d w n (h the heading, n its left normal), so a differential base steers P like a
point in the plane (feedback linearisation; de Luca, Oriolo and Vendittelli, "Control of
wheeled mobile robots", 2001). P is driven to P_ref = target + d t (t the target's direction of
travel: there the axle is on the target when the base heads along t, as it does at rest on the
path), its velocity and acceleration fed forward, by a PD law of natural frequency --wn
(3 rad/s) and damping --zeta (0.9) with an integral of P's error in the base's own frame
(--ki 4 /s³, near the target only, bounded), which takes out the base's calibration error. P is
a double integrator in the base's accelerations (v', w'): those are clamped to the base's
1.0 m/s² and 6 rad/s² (and v, w to 1.6 m/s and 300°/s), so that the limits never wind the loop
up. Far off, P heads for P_ref no faster than the base's top speed. A standing target is driven
to along the robot's heading.

Measured (world/run.py --reference, 30 s, the last 15 s): floor RMS 0.2-0.3 mm at 0.25 m/s and
1.2-1.3 mm at 0.75 m/s, with 40 ms or 100 ms of delay; with --no-predict 0.2 mm at 0.25 m/s
but 496 mm (no convergence) at 0.75 m/s and 100 ms.

Ends after --seconds or on SIGTERM/SIGINT, sending a stop first. Needs cyclonedds (target/python).
"""

import argparse
import json
import math
import os
import signal
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "scripts"))
from fake_robot import Odometry, Twist, Vector3  # noqa: E402
import dds  # noqa: E402  (world/dds.py)


def wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def yaw_of(q):
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def ramp(x, target, rate, dt):
    return x + max(-rate * dt, min(rate * dt, target - x))


class BaseModel:
    """The base as its driver makes it move: ramps to the command, then a first-order lag."""

    def __init__(self, args):
        self.a = args
        self.lag_s = args.motor_lag_ms / 1000.0

    def predict(self, pose, twist, t_from, t_to, commands, step=0.002):
        """pose (x, y, yaw) with body twist (v, w) at t_from, driven to t_to by `commands`
        [(t_ns, v, w)] (each from its time on). Returns the pose and twist at t_to."""
        x, y, th = pose
        v, w = twist
        ref_v, ref_w = v, w
        # The command in force at t_from: the newest sent before it.
        cmd = (v, w)
        i = 0
        while i < len(commands) and commands[i][0] <= t_from:
            cmd = commands[i][1:]
            i += 1
        t = t_from
        step_ns = int(step * 1e9)
        while t < t_to:
            dt_ns = min(step_ns, t_to - t)
            dt = dt_ns / 1e9
            while i < len(commands) and commands[i][0] <= t:
                cmd = commands[i][1:]
                i += 1
            ref_v = ramp(ref_v, cmd[0], self.a.accel, dt)
            ref_w = ramp(ref_w, cmd[1], self.a.accel_turn, dt)
            k = (1.0 - math.exp(-dt / self.lag_s)) if self.lag_s > 0 else 1.0
            v += (ref_v - v) * k
            w += (ref_w - w) * k
            mid = th + 0.5 * w * dt
            x += v * math.cos(mid) * dt
            y += v * math.sin(mid) * dt
            th += w * dt
            t += dt_ns
        return (x, y, th), (v, w)


def target_model(history, fit_ns):
    """Speed, turn rate, heading and position at the newest of `history` [(t_ns, x, y)]: from
    three samples spanning about fit_ns (constant speed and turn)."""
    t2, x2, y2 = history[-1]
    older = [h for h in history if t2 - h[0] >= fit_ns]
    if not older:
        return None
    t0, x0, y0 = older[-1]
    tm = (t0 + t2) // 2
    t1, x1, y1 = min(history, key=lambda h: abs(h[0] - tm))
    if not (t0 < t1 < t2):
        return None
    d1, d2 = math.hypot(x1 - x0, y1 - y0), math.hypot(x2 - x1, y2 - y1)
    v = (d1 + d2) / ((t2 - t0) / 1e9)
    if v < 0.01:
        return {"v": 0.0, "w": 0.0, "heading": None, "p": (x2, y2), "t": t2}
    h1, h2 = math.atan2(y1 - y0, x1 - x0), math.atan2(y2 - y1, x2 - x1)
    w = wrap(h2 - h1) / (0.5 * (t2 - t0) / 1e9)
    # A chord's direction is the tangent's half-way along it: the heading at t2 is half a
    # chord's turn on. (Chord speeds are short of the arc's by a negligible 1 - sinc.)
    heading = h2 + 0.5 * w * (t2 - t1) / 1e9
    return {"v": v, "w": w, "heading": heading, "p": (x2, y2), "t": t2}


def extrapolate(m, t_to):
    """The target model carried to t_to at constant speed and turn."""
    dt = (t_to - m["t"]) / 1e9
    x, y = m["p"]
    if m["heading"] is None:
        return x, y, None
    th, v, w = m["heading"], m["v"], m["w"]
    if abs(w) < 1e-6:
        return x + v * math.cos(th) * dt, y + v * math.sin(th) * dt, th
    return (x + v / w * (math.sin(th + w * dt) - math.sin(th)),
            y - v / w * (math.cos(th + w * dt) - math.cos(th)), th + w * dt)


def control_offset(args, robot, twist, target_p, target_m, dt, integral):
    """The point-offset law with its dynamic extension (see the module's doc): the point
    P = axle + d heading is a double integrator in the accelerations (v', w'), driven by a PD
    law to P_ref = target + d (the target's heading), and the accelerations are clamped to the
    base's limits, so that the limits never wind the loop up. (v, w) and the errors."""
    x, y, th = robot
    v, w = twist
    xd, yd, thd = target_p
    d = args.offset_m
    wn, zeta = args.wn, args.zeta
    c, s = math.cos(th), math.sin(th)
    px, py = x + d * c, y + d * s
    pvx, pvy = v * c - d * w * s, v * s + d * w * c
    if thd is None:
        # A standing target: the offset point along the robot's own heading, nothing fed forward.
        rx, ry, rvx, rvy, rax, ray = xd + d * c, yd + d * s, 0.0, 0.0, 0.0, 0.0
    else:
        vd, wd = target_m["v"], target_m["w"]
        tc, ts = math.cos(thd), math.sin(thd)
        rx, ry = xd + d * tc, yd + d * ts
        rvx, rvy = vd * tc - d * wd * ts, vd * ts + d * wd * tc
        rax, ray = -vd * wd * ts - d * wd * wd * tc, vd * wd * tc - d * wd * wd * ts
    ex, ey = rx - px, ry - py
    # Far off, the point heads for P_ref no faster than the base's top speed.
    dist = math.hypot(ex, ey)
    reach = args.max_speed / (wn / (2.0 * zeta)) if wn > 0 else dist
    if dist > reach:
        ex, ey = ex * reach / dist, ey * reach / dist
    # The integral of P's error in the base's own frame (where a steady error stays put while
    # the base goes round), near the target only and bounded (no wind-up): it takes out what the
    # base does otherwise than it is told (its wheels are 0.5 % smaller than its driver thinks).
    if dist < args.integral_within_m:
        lim = args.integral_limit
        integral[0] = max(-lim, min(lim, integral[0] + (c * ex + s * ey) * dt))
        integral[1] = max(-lim, min(lim, integral[1] + (-s * ex + c * ey) * dt))
    ix, iy = c * integral[0] - s * integral[1], s * integral[0] + c * integral[1]
    ax = rax + 2.0 * zeta * wn * (rvx - pvx) + wn * wn * ex + args.ki * ix
    ay = ray + 2.0 * zeta * wn * (rvy - pvy) + wn * wn * ey + args.ki * iy
    dv = c * ax + s * ay + d * w * w
    dw = (-s * ax + c * ay - v * w) / d
    dv = max(-args.accel, min(args.accel, dv))
    dw = max(-args.accel_turn, min(args.accel_turn, dw))
    dx, dy = xd - x, yd - y
    errs = (c * dx + s * dy, -s * dx + c * dy, 0.0 if thd is None else wrap(thd - th))
    return v + dv * dt, w + dw * dt, errs


class Reference:
    """The controller without its I/O: truth in (on_truth), a command out each tick (tick)."""

    def __init__(self, args):
        self.args = args
        self.delay_ns = int(args.delay_ms * 1e6)
        self.period_ns = int(1e9 / args.rate_hz)
        self.max_w = math.radians(args.max_turn_deg)
        self.model = BaseModel(args)
        self.pending = []   # (usable from, kind, t_ns, x, y, yaw, v, w), in arrival order
        self.robot = None   # the newest usable robot truth: (t_ns, (x, y, yaw), (v, w))
        self.history = []   # the target's usable poses (t_ns, x, y)
        self.sent = []      # (t_ns, v, w) of the commands sent (the last 2 s)
        self.v_cmd = self.w_cmd = 0.0
        self.integral = [0.0, 0.0]
        self.last = None

    def on_truth(self, kind, stamp_ns, x, y, yaw, v, w):
        """A truth message (its stamp on CLOCK_MONOTONIC): usable --delay-ms after it."""
        self.pending.append((stamp_ns + self.delay_ns, kind, stamp_ns, x, y, yaw, v, w))

    def tick(self, now):
        """The command at `now` (its send time is recorded by sent())."""
        a = self.args
        while self.pending and self.pending[0][0] <= now:
            _, kind, ts, x, y, yaw, v, w = self.pending.pop(0)
            if kind == "base_link":
                self.robot = (ts, (x, y, yaw), (v, w))
            elif kind == "target":
                self.history.append((ts, x, y))
        if self.history:
            newest = self.history[-1][0]
            self.history = [h for h in self.history if newest - h[0] <= 4 * a.fit_s * 1e9]
        self.sent = [c for c in self.sent if now - c[0] < 2_000_000_000]
        if self.robot is None or not self.history:
            self.last = None
            return 0.0, 0.0  # alive, standing: the world starts its target from the first Twist
        tm = target_model(self.history, int(a.fit_s * 1e9))
        if a.no_predict:
            pose, twist = self.robot[1], self.robot[2]
            tp = (self.history[-1][1], self.history[-1][2], extrapolate(tm, tm["t"])[2] if tm else None)
        else:
            # To when this tick's command will act (it reaches the base's next physics step).
            at = now + int(a.lead_ms * 1e6)
            pose, twist = self.model.predict(self.robot[1], self.robot[2], self.robot[0], at, self.sent)
            tp = extrapolate(tm, at) if tm else (self.history[-1][1], self.history[-1][2], None)
        # The twist the base is at: predicted, or (no prediction) the command last sent.
        if a.no_predict and self.sent:
            twist = (self.v_cmd, self.w_cmd)
        v, w, errs = control_offset(a, pose, twist, tp, tm, self.period_ns / 1e9, self.integral)
        v = max(-a.max_speed, min(a.max_speed, v))
        w = max(-self.max_w, min(self.max_w, w))
        dt = self.period_ns / 1e9
        self.v_cmd = ramp(self.v_cmd, v, a.accel, dt)
        self.w_cmd = ramp(self.w_cmd, w, a.accel_turn, dt)
        self.last = {"t_ns": now, "robot_age_ms": (now - self.robot[0]) / 1e6, "pose": pose, "target": tp,
                     "target_v": tm["v"] if tm else None, "target_w": tm["w"] if tm else None,
                     "e": errs, "v": self.v_cmd, "w": self.w_cmd}
        return self.v_cmd, self.w_cmd

    def sent_at(self, t_ns, v, w):
        self.sent.append((t_ns, v, w))


def parser():
    ap = argparse.ArgumentParser(prog="reference.py", description=__doc__.split("\n\n")[0])
    a = ap.add_argument
    a("--domain", type=int, default=0)
    a("--cmd-vel", default="/cmd_vel")
    a("--truth-topic", default="/world/truth")
    a("--delay-ms", type=float, default=40.0, help="each truth message is used this long after its stamp")
    a("--rate-hz", type=float, default=50.0)
    a("--seconds", type=float, default=30.0)
    a("--log", default=None, help="a JSON line per tick")
    a("--no-predict", action="store_true", help="use the delayed poses as they are (no compensation)")
    a("--max-speed", type=float, default=1.6)
    a("--max-turn-deg", type=float, default=300.0)
    a("--accel", type=float, default=1.0)
    a("--accel-turn", type=float, default=6.0)
    a("--motor-lag-ms", type=float, default=20.0, help="the base's lag, as the predictor models it")
    a("--offset-m", type=float, default=0.15, help="the point driven, this far ahead of the axle, m")
    a("--wn", type=float, default=3.0, help="the point's natural frequency, rad/s")
    a("--zeta", type=float, default=0.9, help="its damping")
    a("--ki", type=float, default=4.0, help="the integral gain, 1/s³ (0: a PD law)")
    a("--integral-within-m", type=float, default=0.1, help="the integral runs only this near the target")
    a("--integral-limit", type=float, default=0.05, help="its bound, m s")
    a("--lead-ms", type=float, default=3.0, help="predict this far past now: the command's way to the wheels")
    a("--fit-s", type=float, default=0.2, help="the span of the target's fit")
    return ap


def main(argv):
    args = parser().parse_args(argv)

    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    participant, truth, waitset, (cmd_w,) = dds.endpoints(
        args.domain, (args.truth_topic, Odometry), [(args.cmd_vel, Twist)])
    log = open(args.log, "w", buffering=1 << 16) if args.log else None
    rt_off = min((time.time_ns() - time.monotonic_ns()) for _ in range(20))
    ref = Reference(args)

    def send(v, w):
        cmd_w.write(Twist(Vector3(v, 0.0, 0.0), Vector3(0.0, 0.0, w)))
        ref.sent_at(time.monotonic_ns(), v, w)

    t0 = time.monotonic_ns()
    next_tick = t0
    end = t0 + int(args.seconds * 1e9)
    ticks = 0
    while not stop and time.monotonic_ns() < end:
        now = time.monotonic_ns()
        if now < next_tick:
            if waitset.wait(next_tick - now) > 0:
                for m in truth.take(N=100):
                    if not isinstance(m, Odometry):
                        continue
                    p = m.pose.pose
                    ref.on_truth(m.child_frame_id, m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec - rt_off,
                                 p.position.x, p.position.y, yaw_of(p.orientation), m.twist.twist.linear.x,
                                 m.twist.twist.angular.z)
            continue
        next_tick += ref.period_ns
        if now - next_tick > 5 * ref.period_ns:
            next_tick = now + ref.period_ns  # a long stall: no burst of ticks after it
        send(*ref.tick(now))
        ticks += 1
        if log and ref.last:
            log.write(json.dumps(ref.last, separators=(",", ":")) + "\n")
    for _ in range(3):
        send(0.0, 0.0)
        time.sleep(0.01)
    if log:
        log.close()
    print(json.dumps({"reference": "done", "ticks": ticks, "delay_ms": args.delay_ms,
                      "predict": not args.no_predict}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
