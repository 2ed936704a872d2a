#!/usr/bin/env python3
"""One run of uvs (or of the reference controller) against the project's physical world, in a
network namespace of its own, then the independent score.

    world/run.py [--speed 0.25] [--delay-ms 40] [--seconds 30] [--method paper] --out DIR
                 [--reference] [--config configs/pioneer.toml] [--world-arg=--flag ...]
                 [--window-s 15] [--uvs target/release/uvs]
                 [--signal SIGINT|SIGTERM|SIGKILL [--signal-to uvs|bridge] [--signal-after-s 4]]
                 [-- extra uvs run arguments]

1. makes a network namespace `uvsworld<pid>` whose only network is its loopback, up and with
   multicast on (a route for 224.0.0.0/4 on it), as crates/uvs-netns does: DDS discovery and
   the camera's HTTP stay inside it, nothing outside is ever talked to;
2. starts world/pioneer_world.py in it (its log DIR/world.log; truth DIR/truth.jsonl, Twists
   DIR/twists.jsonl, loop statistics DIR/world-stats.json), the target waiting until 1 s after
   the first Twist (--world-arg=--start-after-s=2 to change), and waits until it serves frames;
3. runs, in the namespace, `target/release/uvs run CONFIG --method M --out DIR/uvs --set
   pipeline.latency.delay_ms=D --set target.path.speed_mm_s=1000*SPEED --set
   run.duration_s=SECONDS [extra]` (log DIR/uvs.log), or with --reference world/reference.py
   --delay-ms D --seconds SECONDS (the world then publishes its truth on rt/world/truth for it;
   log DIR/reference.log, its ticks DIR/reference.jsonl);
4. stops the world (SIGTERM: it stops the base, then the camera, and writes its logs), and runs
   world/score.py on the truth log over the last --window-s seconds of driving: DIR/score.json
   (and DIR/run.json: how it was run and how it ended).

With --signal, the signal goes to uvs run (or its robot bridge) --signal-after-s after the
robot's first Twist, and run.json's "signal" says how soon the robot was stopped, from the
world's own logs: its first zero Twist after the signal, or its driver's watchdog stop (no Twist
within --watchdog-ms), whichever came first.

Whatever ends it (an error, Ctrl-C, SIGTERM), every process it started is ended by its id and
the namespace is deleted. Needs root (ip netns) and the venv scripts/test makes
(target/python: pybullet, numpy, pillow, cyclonedds). Exit status: that of the controller (uvs
run's or the reference's), or 1 if the world or the score failed, 2 for bad arguments.
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
PYTHON = os.path.join(ROOT, "target", "python", "bin", "python3")
UVS = os.path.join(ROOT, "target", "release", "uvs")  # --uvs: another build of it


class Interrupted(Exception):
    pass


def ip(*args):
    r = subprocess.run(["ip", *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")


class Netns:
    """A namespace with only its loopback (multicast on); deleted by close(), whatever runs in it
    is ended first (all of it was started here)."""

    def __init__(self):
        self.name = f"uvsworld{os.getpid()}"
        ip("netns", "add", self.name)
        try:
            ip("-n", self.name, "link", "set", "lo", "up")
            ip("-n", self.name, "link", "set", "lo", "multicast", "on")
            ip("-n", self.name, "route", "add", "224.0.0.0/4", "dev", "lo")
        except Exception:
            self.close()
            raise

    def pids(self):
        r = subprocess.run(["ip", "netns", "pids", self.name], capture_output=True, text=True)
        return [int(x) for x in r.stdout.split() if x.isdigit()]

    def close(self):
        for sig, wait in ((signal.SIGTERM, 3.0), (signal.SIGKILL, 2.0)):
            left = self.pids()
            if not left:
                break
            for pid in left:
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            while self.pids() and time.monotonic() < deadline:
                time.sleep(0.05)
        subprocess.run(["ip", "netns", "del", self.name], capture_output=True)

    def popen(self, argv, log_path):
        log = open(log_path, "w")
        return subprocess.Popen(["ip", "netns", "exec", self.name, *argv], stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True, cwd=ROOT)


def stop(proc, sig=signal.SIGTERM, wait=15.0):
    """Ends a process this script started (by its id), politely first."""
    if proc is None or proc.poll() is not None:
        return
    try:
        os.kill(proc.pid, sig)
        proc.wait(wait)
    except subprocess.TimeoutExpired:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(5.0)
    except ProcessLookupError:
        pass


def children(pid):
    """The ids of a process's children (every thread's)."""
    kids = []
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children") as f:
                kids += [int(x) for x in f.read().split()]
    except OSError:
        pass
    return kids


def send_signal(args, ctl, twists_path):
    """Waits for the robot's first Twist, then --signal-after-s, and sends --signal to uvs run
    (ctl: `ip netns exec` execs it, so ctl's id is its) or to its robot bridge. Returns when it
    was sent (CLOCK_MONOTONIC, the world's log clock) and to which process, or None if the run
    ended first."""
    deadline = time.monotonic() + 90.0
    while time.monotonic() < deadline and ctl.poll() is None:
        if os.path.exists(twists_path) and os.path.getsize(twists_path) > 0:
            break
        time.sleep(0.02)
    else:
        return None
    time.sleep(args.signal_after_s)
    pid = ctl.pid
    if args.signal_to == "bridge":
        bridges = [k for k in children(ctl.pid) if "uvs-robot-ros2" in open(f"/proc/{k}/cmdline").read()]
        if not bridges:
            print("world/run.py: uvs run has no robot bridge to signal", file=sys.stderr)
            return None
        pid = bridges[0]
    t_ns = time.monotonic_ns()
    try:
        os.kill(pid, getattr(signal, args.signal))
    except ProcessLookupError:
        return None
    return {"signal": args.signal, "to": args.signal_to, "pid": pid, "t_ns": t_ns}


def stop_figures(out, signalled):
    """How soon the robot was stopped after the signal, from the world's own logs: its Twists
    (the first zero Twist it received after the signal) and its driver's watchdog (no Twist
    within its command timeout), whichever came first; and whether a non-zero Twist came
    after that stop (the run going on: a restarted bridge)."""
    t0 = signalled["t_ns"] / 1e9
    twists = []
    with open(os.path.join(out, "twists.jsonl")) as f:
        for line in f:
            try:
                twists.append(json.loads(line))
            except ValueError:
                pass  # a line cut by the world's end
    zero = next((t["t"] for t in twists if t["t"] >= t0 and t["vx"] == 0.0 and t["wz"] == 0.0), None)
    last_moving = max((t["t"] for t in twists if t["t"] < t0 and (t["vx"] != 0.0 or t["wz"] != 0.0)), default=None)
    watchdog = None
    timeout_ms = None
    with open(os.path.join(out, "truth.jsonl")) as f:
        for line in f:
            if '"meta"' in line or '"watchdog_stop"' in line:
                try:
                    row = json.loads(line)
                except ValueError:
                    continue
                if row.get("kind") == "meta":
                    timeout_ms = row["driver"]["watchdog_ms"]
                elif row.get("what") == "watchdog_stop" and row["t_ns"] / 1e9 >= t0 and watchdog is None:
                    watchdog = row["t_ns"] / 1e9
    stops = [(t, by) for t, by in ((zero, "zero Twist"), (watchdog, "watchdog")) if t is not None]
    first = min(stops) if stops else None
    again = None
    if first is not None:
        again = next((t["t"] for t in twists if t["t"] > first[0] and (t["vx"] != 0.0 or t["wz"] != 0.0)), None)
    ms = lambda t: None if t is None else round((t - t0) * 1e3, 2)  # noqa: E731
    return {**signalled, "stopped_ms": ms(first[0]) if first else None, "stopped_by": first[1] if first else None,
            "zero_twist_ms": ms(zero), "watchdog_stop_ms": ms(watchdog), "last_moving_twist_ms": ms(last_moving),
            "moving_again_ms": ms(again), "watchdog_ms": timeout_ms}


def main(argv):
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    else:
        extra = []
    ap = argparse.ArgumentParser(prog="world/run.py", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--speed", type=float, default=0.25, help="the target's speed, m/s")
    ap.add_argument("--delay-ms", type=float, default=40.0, help="the network camera's delay")
    ap.add_argument("--seconds", type=float, default=30.0, help="how long the controller drives")
    ap.add_argument("--method", default="paper")
    ap.add_argument("--config", default=os.path.join(ROOT, "configs", "pioneer.toml"))
    ap.add_argument("--out", required=True)
    ap.add_argument("--reference", action="store_true", help="the reference controller instead of uvs")
    ap.add_argument("--reference-arg", action="append", default=[], metavar="ARG",
                    help="an argument for reference.py (repeatable, e.g. --reference-arg=--no-predict)")
    ap.add_argument("--world-arg", action="append", default=[], metavar="ARG",
                    help="an argument for pioneer_world.py (repeatable, e.g. --world-arg=--jpeg-subsampling=444)")
    ap.add_argument("--window-s", type=float, default=15.0, help="the score's window: the last this many s of driving")
    ap.add_argument("--listen", default="127.0.0.1:8081", help="the world's MJPEG address (the config's camera.source url)")
    ap.add_argument("--ready-timeout-s", type=float, default=60.0)
    ap.add_argument("--uvs", default=UVS, help="the uvs binary (its services beside it): target/release/uvs")
    ap.add_argument("--signal", choices=["SIGINT", "SIGTERM", "SIGKILL"],
                    help="send this signal while the robot drives, and measure how soon the robot is stopped")
    ap.add_argument("--signal-to", choices=["uvs", "bridge"], default="uvs",
                    help="whom --signal goes to: uvs run, or its robot bridge (uvs-robot-ros2)")
    ap.add_argument("--signal-after-s", type=float, default=4.0, help="--signal this long after the first Twist")
    args = ap.parse_args(argv)
    if args.seconds <= 0 or args.speed < 0 or args.delay_ms < 0:
        ap.error("--seconds must be positive, --speed and --delay-ms not negative")
    for exe in (PYTHON, args.uvs) if not args.reference else (PYTHON,):
        if not os.access(exe, os.X_OK):
            print(f"world/run.py: {exe} missing (scripts/test makes the venv; cargo build --release -p uvs-cli -p uvs-robot-ros2)",
                  file=sys.stderr)
            return 2
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    ready = os.path.join(out, "world.ready")
    if os.path.exists(ready):
        os.remove(ready)

    def interrupt(signum, _frame):
        raise Interrupted(signal.Signals(signum).name)

    signal.signal(signal.SIGTERM, interrupt)
    signal.signal(signal.SIGINT, interrupt)

    ns = world = ctl = stopped = None
    status = 1
    try:
        ns = Netns()
        world_argv = [PYTHON, os.path.join(HERE, "pioneer_world.py"), "--listen", args.listen,
                      "--speed", str(args.speed), "--start-from", "first-twist",
                      "--truth-log", os.path.join(out, "truth.jsonl"), "--twist-log", os.path.join(out, "twists.jsonl"),
                      "--stats", os.path.join(out, "world-stats.json"), "--ready-file", ready]
        if args.reference:
            world_argv.append("--publish-truth")
        world_argv += args.world_arg
        print(f"world/run.py: namespace {ns.name}; the world: {' '.join(world_argv[1:])}", flush=True)
        world = ns.popen(world_argv, os.path.join(out, "world.log"))
        deadline = time.monotonic() + args.ready_timeout_s
        while not os.path.exists(ready):
            if world.poll() is not None:
                raise RuntimeError(f"the world ended ({world.returncode}) before it served: see {out}/world.log")
            if time.monotonic() > deadline:
                raise RuntimeError(f"the world did not serve within {args.ready_timeout_s} s: see {out}/world.log")
            time.sleep(0.05)
        if args.reference:
            ctl_argv = [PYTHON, os.path.join(HERE, "reference.py"), "--delay-ms", str(args.delay_ms),
                        "--seconds", str(args.seconds), "--log", os.path.join(out, "reference.jsonl"), *args.reference_arg]
            log = os.path.join(out, "reference.log")
        else:
            ctl_argv = [os.path.abspath(args.uvs), "run", os.path.abspath(args.config), "--method", args.method, "--out", os.path.join(out, "uvs"),
                        "--set", f"pipeline.latency.delay_ms={args.delay_ms}",
                        "--set", f"target.path.speed_mm_s={args.speed * 1000.0}",
                        "--set", f"run.duration_s={args.seconds}", *extra]
            log = os.path.join(out, "uvs.log")
        print(f"world/run.py: {' '.join(ctl_argv)}", flush=True)
        began = time.monotonic()
        ctl = ns.popen(ctl_argv, log)
        signalled = None
        if args.signal:
            signalled = send_signal(args, ctl, os.path.join(out, "twists.jsonl"))
        try:
            status = ctl.wait(args.seconds + 120.0)
            status = 128 - status if status < 0 else status  # killed by a signal: 128 + its number
        except subprocess.TimeoutExpired:
            print("world/run.py: the controller overran by 120 s; ending it", file=sys.stderr)
            stop(ctl, signal.SIGINT, 10.0)
            status = 1
        print(f"world/run.py: the controller ended ({status}) after {time.monotonic() - began:.1f} s", flush=True)
        if signalled is not None:
            # The world goes on for a second after the signal, so that the stop (or its driver's
            # watchdog, 200 ms) reaches its logs.
            time.sleep(max(0.0, signalled["t_ns"] / 1e9 + 1.0 - time.monotonic()))
        stop(world, signal.SIGTERM, 20.0)
        world_status = world.returncode
        score_argv = [PYTHON, os.path.join(HERE, "score.py"), os.path.join(out, "truth.jsonl"),
                      "--twists", os.path.join(out, "twists.jsonl"), "--window-s", str(args.window_s),
                      "--out", os.path.join(out, "score.json")]
        scored = subprocess.run(score_argv, cwd=ROOT)
        if signalled is not None:
            stopped = stop_figures(out, signalled)
            print("world/run.py: {} to {} at {:.3f} s: the robot's first stop {} ms later ({}), watchdog {} ms"
                  .format(args.signal, args.signal_to, signalled["t_ns"] / 1e9, stopped["stopped_ms"],
                          stopped["stopped_by"], stopped["watchdog_ms"]), flush=True)
        if world_status != 0 or scored.returncode != 0:
            print(f"world/run.py: the world ended {world_status}, the score {scored.returncode}", file=sys.stderr)
            status = status or 1
    except Interrupted as e:
        print(f"world/run.py: {e}: ending", file=sys.stderr)
        status = 130
    except RuntimeError as e:
        print(f"world/run.py: {e}", file=sys.stderr)
        status = 1
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        stop(ctl, signal.SIGINT, 10.0)
        stop(world, signal.SIGTERM, 20.0)
        if ns is not None:
            ns.close()
        with open(os.path.join(out, "run.json.tmp"), "w") as f:
            json.dump({"argv": sys.argv, "signal": stopped, "status": status, "namespace": None if ns is None else ns.name,
                       "speed_m_s": args.speed, "delay_ms": args.delay_ms, "seconds": args.seconds,
                       "controller": "reference" if args.reference else f"uvs run --method {args.method}"}, f, indent=1)
        os.replace(os.path.join(out, "run.json.tmp"), os.path.join(out, "run.json"))
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
