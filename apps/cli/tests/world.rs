//! The project's physical world end to end: `world/run.py` starts `world/pioneer_world.py`
//! (PyBullet: a Pioneer 2DX-class base with inertia and slip, encoder odometry, a rendered
//! camera served as MJPEG, ROS 2 over Cyclone DDS) and `uvs run configs/pioneer.toml` (this
//! build's binaries) in a network namespace of their own, then scores the run from the world's
//! truth, which uvs never sees (`world/score.py`).
//!
//! * Unloaded, `tracking` converges on the ring at 0.25 m/s with a 40 ms camera: the floor RMS
//!   over the last 10 s under 25 mm and its max under 75 mm (README's bar; 30 s runs measured
//!   5.7–5.8 mm RMS and 8 mm max over their last 15 s, so the margin holds beside a busy loop).
//! * Beside two busy loops (started by the test), a `paper` run ends within its bound, `complete`
//!   or `failed` with its reason, and the world is scored: it never hangs.
//!
//! * SIGINT, SIGTERM and SIGKILL of `uvs run`, and SIGKILL of its robot bridge, while the robot
//!   drives: the robot is stopped (its own log of Twists: a zero Twist, or its driver's
//!   watchdog) within the driver's command timeout and two robot ticks of the signal, never
//!   driven again by a run that was ended, and a killed `uvs run` leaves nothing in /dev/shm.
//!
//! * README's "Driving a real robot" steps, followed as written: a config file that extends
//!   `configs/ros2-robot.toml`, replaces its plant without `truth` (`merge = false`), names the
//!   MJPEG camera and the markers' colours, drives the world's base: the run starts without a
//!   ground-truth topic, completes, reports the camera's own error, and follows the target.
//!
//! Skipped, with the reason printed, without the world's Python (`UVS_PYTHON` with pybullet,
//! numpy, pillow and cyclonedds: scripts/test installs them), without the robot bridge, or where
//! no network namespace can be made (run.py needs root for `ip netns`).

mod common;

use common::tmp;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const RUN_PY: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../world/run.py");
/// How long uvs drives, and the window the score is taken over (its last seconds).
const SECONDS: f64 = 24.0;
const WINDOW_S: f64 = 10.0;
/// run.py's own bounds: the world's start (60 s), the controller (its seconds + 120 s), the
/// world's stop (20 s) and the score; beyond this the run hangs.
const BOUND: Duration = Duration::from_secs(60 + 24 + 120 + 40);

/// One world at a time: on 2 cores two worlds and two real-time pipelines beside each other
/// would each be late.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The Python with the world's packages and the turn to use it, or the reason there is none.
fn world_python() -> Result<(String, std::sync::MutexGuard<'static, ()>), String> {
    let turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let python = std::env::var("UVS_PYTHON")
        .map_err(|_| "UVS_PYTHON is not set (scripts/test installs the world and sets it)")?;
    let ok = Command::new(&python)
        .args(["-c", "import pybullet, numpy, PIL, cyclonedds"])
        .stderr(Stdio::null())
        .stdout(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        return Err(format!(
            "{python} cannot import pybullet, numpy, PIL and cyclonedds"
        ));
    }
    let bridge = PathBuf::from(env!("CARGO_BIN_EXE_uvs")).with_file_name("uvs-robot-ros2");
    if !bridge.exists() {
        return Err(format!("{} is not built", bridge.display()));
    }
    // run.py makes its own namespace; whether one can be made here is asked first.
    uvs_netns::Netns::create("uvsworldprobe")
        .map(drop)
        .map_err(|e| format!("cannot create a network namespace here: {e}"))?;
    Ok((python, turn))
}

/// The world's Python and the turn to use it, or the test returns with the reason printed.
macro_rules! world_or_skip {
    () => {
        match world_python() {
            Ok(p) => p,
            Err(why) => {
                eprintln!("SKIPPED: {why}");
                return;
            }
        }
    };
}

/// `world/run.py` with this build's uvs and `method`, its further `args`, into `out`, and
/// `uvs_args` for `uvs run` (after `--`); its exit status and how long it took. Past [`BOUND`]
/// it is ended and the test fails: it hung.
fn run_py(
    python: &str,
    method: &str,
    args: &[&str],
    out: &Path,
    uvs_args: &[String],
) -> (Option<i32>, Duration) {
    let began = Instant::now();
    let mut child = Command::new(python)
        .args([
            RUN_PY,
            "--uvs",
            env!("CARGO_BIN_EXE_uvs"),
            "--method",
            method,
        ])
        .args(args)
        .arg("--out")
        .arg(out)
        .arg("--")
        .args(uvs_args)
        .stdin(Stdio::null())
        .spawn()
        .expect("world/run.py starts");
    loop {
        if let Some(status) = child.try_wait().expect("wait") {
            return (status.code(), began.elapsed());
        }
        if began.elapsed() > BOUND {
            // SIGTERM: run.py ends everything it started and deletes its namespace.
            let _ = Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .status();
            let _ = child.wait();
            panic!("world/run.py hung: still running after {BOUND:?} ({out:?})");
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// uvs's own steady window as the scorer's: the last `window` of `seconds` seconds.
fn steady_window(seconds: f64, window: f64) -> Vec<String> {
    vec![
        "--set".into(),
        format!("metrics.steady_from_s={}", seconds - window),
        "--set".into(),
        format!("metrics.steady_to_s={seconds}"),
    ]
}

/// One run of the world with `method` on the ring at 0.25 m/s, a 40 ms camera, into `out`.
fn run_world(python: &str, method: &str, out: &Path) -> (Option<i32>, Duration) {
    let (seconds, window) = (SECONDS.to_string(), WINDOW_S.to_string());
    let args = [
        "--speed",
        "0.25",
        "--delay-ms",
        "40",
        "--seconds",
        &seconds,
        "--window-s",
        &window,
    ];
    run_py(
        python,
        method,
        &args,
        out,
        &steady_window(SECONDS, WINDOW_S),
    )
}

fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path:?}: {e}"))
}

/// The floor RMS and max (mm) of a scored run.
fn floor_mm(out: &Path) -> (f64, f64) {
    let score = json(&out.join("score.json"));
    let f = &score["floor_mm"];
    (
        f["rms"].as_f64().expect("rms"),
        f["max"].as_f64().expect("max"),
    )
}

/// A busy loop in a process of its own, ended when dropped.
struct Busy(std::process::Child);

impl Busy {
    fn start() -> Self {
        Busy(
            Command::new("sh")
                .args(["-c", "while :; do :; done"])
                .spawn()
                .expect("sh"),
        )
    }
}

impl Drop for Busy {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn the_robot_converges_in_the_physical_world_and_never_hangs_beside_busy_loops() {
    let (python, _turn) = world_or_skip!();
    let dir = tmp("world");

    let calm = dir.join("calm");
    let (status, took) = run_world(&python, "tracking", &calm);
    let (rms, max) = floor_mm(&calm);
    eprintln!(
        "the world, unloaded: status {status:?} in {took:?}: floor RMS {rms:.1} mm, max {max:.1} mm"
    );
    assert_eq!(status, Some(0), "uvs run's status (see {calm:?})");
    let summary = json(&calm.join("uvs/summary.json"));
    assert_eq!(summary["status"], "complete", "{calm:?}");
    assert!(
        rms < 25.0 && max < 75.0,
        "not converged: floor RMS {rms:.1} mm, max {max:.1} mm over the last {WINDOW_S} s ({calm:?})"
    );
    // Without truth uvs's own image error is what its camera sees (the features); it is the
    // scorer's, from the true markers projected, within max(2 px, 10 %) over a like window.
    assert_eq!(
        summary["errors"]["measures"]["truth"], false,
        "{}",
        summary["errors"]
    );
    let own = summary["methods"]["tracking"]["steady_rms_px"]
        .as_f64()
        .expect("uvs's own steady_rms_px");
    let scored = json(&calm.join("score.json"))["image_px"]["rms"]
        .as_f64()
        .expect("the scorer's image RMS");
    assert!(
        (own - scored).abs() <= f64::max(2.0, 0.1 * scored),
        "uvs's own {own:.2} px against the scorer's {scored:.2} px"
    );
    assert!(summary["methods"]["tracking"]["steady_rms_mm"].is_null());

    let busy = dir.join("busy");
    let (status, took) = {
        let _loops = (Busy::start(), Busy::start());
        run_world(&python, "paper", &busy)
    };
    eprintln!("the world beside two busy loops: status {status:?} in {took:?}");
    let summary = json(&busy.join("uvs/summary.json"));
    match summary["status"].as_str() {
        Some("complete") => assert_eq!(status, Some(0), "{busy:?}"),
        Some("failed") => {
            assert_eq!(status, Some(1), "{busy:?}");
            let reason = summary["reason"].as_str().unwrap_or_default();
            assert!(
                !reason.is_empty(),
                "a failed run without its reason: {summary}"
            );
        }
        other => panic!("status {other:?} ({busy:?})"),
    }
    // The world was stopped and scored whatever uvs made of it.
    let (rms, max) = floor_mm(&busy);
    eprintln!("  floor RMS {rms:.1} mm, max {max:.1} mm");
    assert!(rms.is_finite() && max >= rms, "{busy:?}");
}

/// The robot's tick (configs/pioneer.toml, from paper-ring-realtime.toml), ms.
const TICK_MS: f64 = 20.0;

#[test]
fn the_robot_stops_within_its_drivers_timeout_after_any_signal() {
    let (python, _turn) = world_or_skip!();
    let dir = tmp("world-signals");
    for (i, (sig, to, want_status)) in [
        ("SIGINT", "uvs", 130),
        ("SIGTERM", "uvs", 130),
        ("SIGKILL", "uvs", 137),
        ("SIGKILL", "bridge", 0), // the supervisor restarts the bridge; the run completes
    ]
    .into_iter()
    .enumerate()
    {
        let out = dir.join(format!("{sig}-{to}"));
        let prefix = format!("worldsig{}x{i}", std::process::id());
        let (status, took) = run_py(
            &python,
            "tracking",
            &[
                "--seconds",
                "8",
                "--signal",
                sig,
                "--signal-to",
                to,
                "--signal-after-s",
                "3",
            ],
            &out,
            &["--prefix".into(), prefix.clone()],
        );
        assert!(took < BOUND, "{sig} to {to}: run.py took {took:?}");
        let signal = json(&out.join("run.json"))["signal"].clone();
        eprintln!("{sig} to {to}: {signal}");
        assert_eq!(status, Some(want_status), "{sig} to {to}: {out:?}");
        let timeout = signal["watchdog_ms"]
            .as_f64()
            .expect("the driver's timeout");
        let stopped = signal["stopped_ms"]
            .as_f64()
            .unwrap_or_else(|| panic!("{sig} to {to}: the robot was never stopped: {signal}"));
        assert!(
            (0.0..=timeout + 2.0 * TICK_MS).contains(&stopped),
            "{sig} to {to}: stopped {stopped} ms after the signal (timeout {timeout} ms)"
        );
        if to == "uvs" {
            // A run that ends tells the robot to stop, before its watchdog would.
            assert_eq!(signal["stopped_by"], "zero Twist", "{sig}: {signal}");
            assert!(
                signal["moving_again_ms"].is_null(),
                "{sig}: the robot was driven after the stop: {signal}"
            );
            let left = uvs_bus::run_files(&prefix);
            let _ = uvs_bus::remove_run_files(&prefix);
            assert!(left.is_empty(), "{sig}: left behind: {left:?}");
        }
    }
}

/// README "Driving a real robot", step 3, for the world's base and camera: written as a user
/// would, from `configs/ros2-robot.toml`.
const MY_ROBOT: &str = r#"
extends = "EXTENDS"

[run]
features = "image"

[robot]
# The world's Pioneer: its topics and its limits in physical units; the plant replaces
# ros2-robot.toml's whole (merge = false), so it has no `truth`.
plant = { merge = false, kind = "ros2", cmd_vel = "/cmd_vel", odom = "/odom", domain_id = 0, reliability = "reliable", depth = 10, base = "differential", max_speed_mm_s = 1600.0, max_turn_deg_s = 300.0, accel_mm_s2 = 1000.0, turn_accel_deg_s2 = 344.0, steer_time_constant_s = 0.3, origin_mm = [0.0, 0.0], yaw_deg = 90.0 }

[controller]
# A base with inertia: the image loop closed slower than the base turns, the approach planned
# within its acceleration.
time_constant_s = 0.8
max_speed_mm_s = 1600.0
max_accel_mm_s2 = 400.0

[camera]
source = { kind = "mjpeg", url = "http://127.0.0.1:8081/stream" }
width = 640
height = 480

[features]
robot = { color = { kind = "hsv", hue_deg = [340, 25], saturation = [0.45, 1.0], value = [0.3, 1.0] } }
target = { color = { kind = "hsv", hue_deg = [95, 155], saturation = [0.4, 1.0], value = [0.3, 1.0] } }
"#;

#[test]
fn readmes_robot_steps_drive_the_worlds_base_from_a_config_file() {
    let (python, _turn) = world_or_skip!();
    let dir = tmp("world-steps");
    std::fs::create_dir_all(&dir).expect("dir");
    let config = dir.join("my-robot.toml");
    let base = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/ros2-robot.toml");
    std::fs::write(&config, MY_ROBOT.replace("EXTENDS", base)).expect("my-robot.toml");
    let out = dir.join("run");
    let (seconds, window) = (16.0, 8.0);
    let (seconds_arg, window_arg) = (seconds.to_string(), window.to_string());
    let config_arg = config.to_str().expect("utf-8");
    let (status, _) = run_py(
        &python,
        "paper",
        &[
            "--config",
            config_arg,
            "--seconds",
            &seconds_arg,
            "--window-s",
            &window_arg,
        ],
        &out,
        &steady_window(seconds, window),
    );
    assert_eq!(status, Some(0), "{out:?}");
    let summary = json(&out.join("uvs/summary.json"));
    assert_eq!(summary["status"], "complete", "{out:?}");
    assert_eq!(summary["errors"]["measures"]["truth"], false);
    let own = summary["methods"]["paper"]["steady_rms_px"]
        .as_f64()
        .expect("the camera's own error");
    // The robot starts 0.5 m from the ring and the target moves on: one that stood still or
    // wandered is 0.5-1.4 m from it; with ros2-robot.toml's kinematic gains it followed at
    // 89-161 mm. Seen with these: 18.6 and 37.8 mm.
    let (rms, max) = floor_mm(&out);
    eprintln!("README's steps: floor RMS {rms:.1} mm, max {max:.1} mm; uvs's own {own:.2} px");
    assert!(
        rms < 75.0,
        "the robot did not follow: floor RMS {rms:.1} mm ({out:?})"
    );
}
