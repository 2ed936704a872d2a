#!/usr/bin/env python3
"""The independent scorer of a run against world/pioneer_world.py: reads the world's truth log
(and, for the window, the Twists it received) and judges how well the robot's marker sat on the
target's, on the floor and in the image. Nothing of uvs is read or imported.

    score.py TRUTH.jsonl [--twists TWISTS.jsonl] [--window-s 15] [--from-s A --to-s B]
             [--out score.json]

The window: --from-s/--to-s in seconds after the target started moving; by default the last
--window-s seconds of driving (up to the last Twist that was not a stop, from --twists, else the
end of the log), never before the target started. Within it, at each truth row (every 10 ms):

  floor_mm   the distance between the robot marker's and the target marker's centres on the
             floor (both at the same height), mm: RMS, mean, p95, max
  image_px   the distance between their true centres projected into the camera's image (the
             truth log's projection), px: the same figures
  drift      odometry against truth: the odometry (placed on the floor at the robot's start pose,
             as uvs's robot.plant.origin_mm / yaw_deg do) minus the true pose at the window's
             end and at the worst, mm and degrees, and per metre the robot drove

and the world's own figures (frames rendered, render time, the physics loop's lateness) from
the statistics line at the log's end. Prints a short summary and writes the whole as JSON.
"""

import argparse
import json
import math
import sys

import numpy as np


def read_jsonl(path):
    rows = []
    with open(path) as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                pass  # a line cut short by a killed world: the rest still scores
    return rows


def figures(values):
    a = np.asarray(values, float)
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "rms": float(np.sqrt(np.mean(a * a))), "mean": float(a.mean()),
            "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def score(truth_rows, twists=None, window_s=15.0, from_s=None, to_s=None):
    meta = next((r for r in truth_rows if r.get("kind") == "meta"), {})
    states = [r for r in truth_rows if r.get("kind") == "state"]
    frames = [r for r in truth_rows if r.get("kind") == "frame"]
    stats = next((r for r in truth_rows if r.get("kind") == "stats"), None)
    start_ev = next((r for r in truth_rows if r.get("kind") == "event" and r.get("what") == "target_start"), None)
    if not states:
        raise ValueError("no state rows in the truth log")
    t = np.array([r["t_ns"] for r in states], np.int64)
    target_start = start_ev["t_ns"] if start_ev else int(t[0])
    driving_end = None
    if twists:
        moving = [tw["t"] for tw in twists if abs(tw.get("vx", 0.0)) > 1e-9 or abs(tw.get("wz", 0.0)) > 1e-9]
        if moving:
            driving_end = int(moving[-1] * 1e9)
    if from_s is not None or to_s is not None:
        lo = target_start + int((from_s or 0.0) * 1e9)
        hi = target_start + int(to_s * 1e9) if to_s is not None else int(t[-1])
        how = "given"
    else:
        hi = min(driving_end, int(t[-1])) if driving_end is not None else int(t[-1])
        lo = max(hi - int(window_s * 1e9), target_start)
        how = f"the last {window_s:g} s of driving" if driving_end is not None else f"the last {window_s:g} s of the log"
    sel = [r for r, ti in zip(states, t) if lo <= ti <= hi and not r.get("stopping")]
    floor = [1000.0 * math.hypot(r["robot_marker"][0] - r["target_marker"][0], r["robot_marker"][1] - r["target_marker"][1])
             for r in sel]
    image = [math.hypot(r["robot_px"][0] - r["target_px"][0], r["robot_px"][1] - r["target_px"][1]) for r in sel]

    # Odometry against truth, over the whole log and in the window.
    def drift_of(r):
        ox, oy, oyaw = r["odom"]
        return 1000.0 * math.hypot(ox - r["x"], oy - r["y"]), math.degrees(abs(wrap(oyaw - r["yaw"])))
    drift = None
    if all("odom" in r for r in states):
        d_all = [drift_of(r) for r in states]
        travelled = sum(math.hypot(b["x"] - a["x"], b["y"] - a["y"]) for a, b in zip(states, states[1:]))
        end = sel[-1] if sel else states[-1]
        drift = {"at_window_end_mm": drift_of(end)[0], "at_window_end_deg": drift_of(end)[1],
                 "at_log_end_mm": d_all[-1][0], "at_log_end_deg": d_all[-1][1],
                 "max_mm": max(d[0] for d in d_all), "max_deg": max(d[1] for d in d_all),
                 "travelled_m": travelled,
                 "per_m_travelled_mm": d_all[-1][0] / travelled if travelled > 0 else None}
    in_window = [f for f in frames if lo <= f.get("exposure_ns", 0) <= hi]
    out = {
        "window": {"how": how, "from_s_after_target_start": (lo - target_start) / 1e9,
                   "to_s_after_target_start": (hi - target_start) / 1e9, "from_ns": lo, "to_ns": hi,
                   "rows": len(sel)},
        "target_speed_m_s": meta.get("speed_m_s"),
        "floor_mm": figures(floor),
        "image_px": figures(image),
        "drift": drift,
        "frames": {"in_window": len(in_window),
                   "per_s": len(in_window) / max((hi - lo) / 1e9, 1e-9)},
        "world": None if stats is None else {
            "reason": stats.get("reason"), "lateness_ms": stats.get("lateness_ms"),
            "render_ms": stats.get("frames", {}).get("render_ms"),
            "exposure_to_served_ms": stats.get("frames", {}).get("exposure_to_served_ms"),
            "cpu_percent_of_one_core": stats.get("cpu_percent_of_one_core")},
    }
    return out


def main(argv):
    ap = argparse.ArgumentParser(prog="score.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("truth")
    ap.add_argument("--twists", default=None)
    ap.add_argument("--window-s", type=float, default=15.0)
    ap.add_argument("--from-s", type=float, default=None, help="window start, s after the target started")
    ap.add_argument("--to-s", type=float, default=None, help="window end, s after the target started")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    try:
        rows = read_jsonl(args.truth)
        twists = read_jsonl(args.twists) if args.twists else None
        s = score(rows, twists, args.window_s, args.from_s, args.to_s)
    except (OSError, ValueError, KeyError) as e:
        print(f"score.py: {args.truth}: {e}", file=sys.stderr)
        return 1
    if args.out:
        with open(args.out + ".tmp", "w") as f:
            json.dump(s, f, indent=1)
        import os
        os.replace(args.out + ".tmp", args.out)
    w, fl, im, d = s["window"], s["floor_mm"], s["image_px"], s["drift"]
    line = (f"score: {w['how']} ({w['from_s_after_target_start']:.1f}-{w['to_s_after_target_start']:.1f} s after the "
            f"target started, {w['rows']} rows): floor RMS {fl.get('rms', float('nan')):.1f} mm, max "
            f"{fl.get('max', float('nan')):.1f} mm; image RMS {im.get('rms', float('nan')):.2f} px, max "
            f"{im.get('max', float('nan')):.2f} px")
    if d:
        line += f"; odometry drift {d['at_log_end_mm']:.1f} mm / {d['at_log_end_deg']:.2f}° after {d['travelled_m']:.2f} m"
    print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
