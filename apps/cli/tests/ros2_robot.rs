//! A ROS 2 robot driven by the pipeline, checked against an independent DDS implementation:
//! `scripts/fake_robot.py drive` (Eclipse Cyclone DDS's Python binding) is a differential-drive
//! base on `rt/cmd_vel` / `rt/odom` / `rt/ground_truth`; `uvs run configs/ros2-robot.toml`
//! drives it through the robot bridge (`uvs-robot-ros2`, ros2-client on RustDDS), the simulated
//! camera rendering the robot's exact pose. Both run inside a network namespace whose only
//! network is its loopback (multicast on), so DDS's discovery never leaves it; the namespace
//! is removed however the test ends.
//!
//! * The paper's method servos the robot around the ring, the traditional one clearly worse,
//!   over three seeds (a fresh robot at the start for each run: a real one does not go back).
//! * Safety, from the Twists the robot itself logged on arrival (CLOCK_MONOTONIC): after a
//!   SIGKILL of the estimator or the controller, and a SIGSTOP of the controller, the robot
//!   receives a zero Twist within `robot.command_timeout_ms` + one period of the last Twist
//!   that drove it, and then only zero Twists while the pipeline is dead; SIGINT of the
//!   supervisor sends a zero Twist before `uvs run` exits.
//!
//! Skipped, with the reason printed, where the bridge is not built, there is no Python with
//! `cyclonedds` (`UVS_PYTHON`; scripts/test installs it) or no network namespace can be made.

mod common;

use common::{late, off_band, tmp};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

const CONFIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/ros2-robot.toml");
const FAKE_ROBOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../scripts/fake_robot.py");
/// `robot.command_timeout_ms` and `pipeline.period_ms` of the config.
const TIMEOUT_MS: f64 = 100.0;
const PERIOD_MS: f64 = 20.0;
/// DDS from the bridge to the Python robot and the robot's wake-up, on a busy machine: what a
/// stop may take beyond the bound the bridge itself keeps.
const DELIVERY_MS: f64 = 15.0;

/// The namespace and the Python peer (one test at a time: on 2 cores, two real-time
/// pipelines beside each other would each be late).
struct Lab {
    ns: uvs_netns::Netns,
    python: String,
    _one: std::sync::MutexGuard<'static, ()>,
}

static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The lab, its namespace named after `tag`, or `None` with the reason printed.
fn lab(tag: &str) -> Option<Lab> {
    let bridge = PathBuf::from(env!("CARGO_BIN_EXE_uvs")).with_file_name("uvs-robot-ros2");
    if !bridge.exists() {
        eprintln!(
            "SKIPPED: {} is not built (cargo test --workspace builds it)",
            bridge.display()
        );
        return None;
    }
    let Ok(python) = std::env::var("UVS_PYTHON") else {
        eprintln!("SKIPPED: UVS_PYTHON is not set (scripts/test installs cyclonedds and sets it)");
        return None;
    };
    let has_cyclone = Command::new(&python)
        .args(["-c", "import cyclonedds"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !has_cyclone {
        eprintln!("SKIPPED: {python} cannot import cyclonedds");
        return None;
    }
    let one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    match uvs_netns::Netns::create(tag) {
        Ok(ns) => Some(Lab {
            ns,
            python,
            _one: one,
        }),
        Err(why) => {
            eprintln!("SKIPPED: cannot create a network namespace here: {why}");
            None
        }
    }
}

/// A Twist as the robot logged it.
#[derive(Debug, Clone, Copy)]
struct Logged {
    /// Its arrival, CLOCK_MONOTONIC s.
    t: f64,
    vx: f64,
    wz: f64,
}

impl Logged {
    fn is_stop(&self) -> bool {
        self.vx == 0.0 && self.wz == 0.0
    }
}

/// The fake robot, killed when dropped.
struct FakeRobot {
    child: Child,
    log: PathBuf,
}

impl FakeRobot {
    /// A robot at the plane's origin facing +y (the config's start), odometry drifting by 1 %
    /// of the distance, whose own watchdog is far longer than any test: every stop it gets is
    /// the bridge's.
    fn start(lab: &Lab, tag: &str, seed: u64) -> FakeRobot {
        let log = tmp(&format!("ros2-{tag}.jsonl"));
        let child = lab
            .ns
            .command(&lab.python)
            .arg(FAKE_ROBOT)
            .args(["drive", "--start", "0", "0", "1.5707963267948966"])
            .args(["--noise-frac", "0.01", "--watchdog-ms", "60000"])
            .args(["--seed", &seed.to_string(), "--seconds", "60"])
            .arg("--log")
            .arg(&log)
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("the fake robot starts");
        FakeRobot { child, log }
    }

    /// Every Twist it received, in order.
    fn twists(&self) -> Vec<Logged> {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        text.lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .map(|v| Logged {
                t: v["t"].as_f64().unwrap_or(f64::NAN),
                vx: v["vx"].as_f64().unwrap_or(f64::NAN),
                wz: v["wz"].as_f64().unwrap_or(f64::NAN),
            })
            .collect()
    }
}

impl Drop for FakeRobot {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_file(&self.log);
    }
}

/// What a run gave.
struct Run {
    success: bool,
    summary: Option<serde_json::Value>,
    /// probe.json, with `--probe`.
    probe: Option<serde_json::Value>,
    stderr: String,
    /// CLOCK_MONOTONIC s when `uvs run` had exited.
    exited: f64,
}

fn monotonic_s() -> f64 {
    uvs_msg::monotonic_ns() as f64 * 1e-9
}

/// `uvs run configs/ros2-robot.toml` inside the lab with `args`; `during` is called with its
/// pid once it runs.
fn run(lab: &Lab, tag: &str, args: &[&str], during: impl FnOnce(u32)) -> Run {
    let out = tmp(&format!("ros2-{tag}"));
    let prefix = format!("r2{tag}{}", std::process::id());
    let mut child = lab
        .ns
        .command(env!("CARGO_BIN_EXE_uvs"))
        .args(["run", CONFIG, "--prefix", &prefix, "--out"])
        .arg(&out)
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("uvs run starts");
    let stderr = child.stderr.take().expect("stderr");
    let reader = std::thread::spawn(move || {
        let mut text = String::new();
        let _ = std::io::Read::read_to_string(&mut std::io::BufReader::new(stderr), &mut text);
        text
    });
    during(child.id());
    let status = child.wait().expect("uvs run ends");
    let exited = monotonic_s();
    let stderr = reader.join().expect("stderr read");
    let json = |name: &str| {
        std::fs::read_to_string(out.join(name))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
    };
    let (summary, probe) = (json("summary.json"), json("probe.json"));
    if std::env::var_os("UVS_TEST_KEEP").is_none() {
        let _ = std::fs::remove_dir_all(&out);
    } else {
        let _ = std::fs::write(out.join("stderr.log"), &stderr);
    }
    assert!(
        uvs_bus::run_files(&prefix).is_empty(),
        "left behind: {:?}",
        uvs_bus::run_files(&prefix)
    );
    Run {
        success: status.success(),
        summary,
        probe,
        stderr,
        exited,
    }
}

/// A method's steady error over one seed with a fresh robot (a run that missed its ticks or
/// is off band is named and run again, up to three tries); the first paper run is probed, and
/// the probe must show the bridge's hops.
fn servo(lab: &Lab, method: &str, seed: u64) -> f64 {
    let mut attempt = 1;
    loop {
        let tag = format!("{method}{seed}{attempt}");
        let robot = FakeRobot::start(lab, &tag, seed);
        let seed_arg = format!("run.seed={seed}");
        let probed = method == "paper" && seed == 1;
        let mut args = vec!["--method", method, "--set", &seed_arg];
        if probed {
            args.push("--probe");
        }
        let r = run(lab, &tag, &args, |_| {});
        let twists = robot.twists();
        drop(robot);
        assert!(r.success, "{method} seed {seed}: {}", r.stderr);
        let summary = r.summary.expect("summary.json");
        let steady = summary["methods"][method]["steady_rms_mm"]
            .as_f64()
            .unwrap_or(f64::NAN);
        let driving = twists.iter().filter(|t| !t.is_stop()).count();
        eprintln!(
            "{method} seed {seed}: steady {steady:.2} mm; the robot received {} Twists, {driving} driving",
            twists.len()
        );
        assert!(
            driving >= 50,
            "{method} seed {seed}: the robot was hardly driven ({driving})"
        );
        // As the other real-time tests: a run that missed its ticks, or a paper run off band
        // (`common::off_band`: seen once in 6 beside two busy loops, 34.5 mm), is named and
        // run again; the last try counts.
        // The probe's rows are asserted on the run that counts: a run that fell behind its
        // ticks (seen once in a fresh-clone CI: the probe took 49 of 100 commands) is run
        // again as above, and so is one whose probe fell short.
        let probe = probed.then(|| r.probe.expect("probe.json"));
        let off = late(&summary)
            .or_else(|| (method == "paper").then(|| off_band(&summary)).flatten())
            .or_else(|| probe.as_ref().and_then(probe_short));
        match off {
            Some(why) if attempt < 3 => {
                eprintln!("this run does not count ({why}); once more");
                attempt += 1;
            }
            _ => {
                if let Some(probe) = &probe {
                    assert_probe_shows_the_bridge(probe);
                }
                return steady;
            }
        }
    }
}

/// Why a probed run does not count: the probe took fewer than 90 of the run's 100 commands
/// into the bridge (the run fell behind; `assert_probe_shows_the_bridge` says the rest).
fn probe_short(probe: &serde_json::Value) -> Option<String> {
    let n = probe["latencies"]
        .as_array()?
        .iter()
        .find(|r| r["kind"] == "transport" && r["what"] == "controller → robot bridge")?["count"]
        .as_u64()?;
    (n < 90).then(|| format!("the probe took {n} of 100 commands into the bridge"))
}

/// The probe's rows of the bridge's hops: controller → bridge on the bus, the bridge's Twist
/// into DDS ("robot bridge"), the robot's odometry across DDS (its stamp → the bridge's reader:
/// "robot") and its age when the tick takes it ("robot → odometry"); each measured once a
/// tick or more.
fn assert_probe_shows_the_bridge(probe: &serde_json::Value) {
    let rows = probe["latencies"].as_array().expect("latencies");
    for (kind, what) in [
        ("transport", "controller → robot bridge"),
        ("compute", "robot bridge"),
        ("compute", "robot"),
        ("transport", "robot → odometry"),
    ] {
        let row = rows
            .iter()
            .find(|r| r["kind"] == kind && r["what"] == what)
            .unwrap_or_else(|| panic!("no {kind} row {what:?} in {rows:?}"));
        let (n, p50) = (
            row["count"].as_u64().unwrap_or(0),
            row["p50_us"].as_f64().unwrap_or(f64::NAN),
        );
        eprintln!("probe: {kind} {what}: p50 {p50:.0} µs over {n}");
        assert!(n >= 90, "{what}: {n} samples in a 100-tick run");
        // A hop on one host: positive, and far below a period.
        assert!(p50 > 0.0 && p50 < 20_000.0, "{what}: p50 {p50} µs");
    }
    let twists = probe["topics"]
        .as_array()
        .expect("topics")
        .iter()
        .find(|t| t["topic"] == "uvs/robot_twist")
        .expect("the bridge's Twists on the bus");
    assert_eq!(twists["gaps"], 0, "{twists}");
}

#[test]
fn the_paper_servos_a_ros2_robot_and_the_traditional_method_does_not() {
    let Some(lab) = lab("r2s") else { return };
    let seeds = [1, 2, 3];
    let paper: Vec<f64> = seeds.iter().map(|&s| servo(&lab, "paper", s)).collect();
    let traditional: Vec<f64> = seeds
        .iter()
        .map(|&s| servo(&lab, "traditional", s))
        .collect();
    eprintln!("ROS 2 robot: paper {paper:.2?} mm, traditional {traditional:.1?} mm");
    for (i, (p, t)) in paper.iter().zip(&traditional).enumerate() {
        // Seen here: paper 9.5–11.7 mm, traditional 349–1239 mm.
        assert!(*p < 25.0, "seed {}: paper {p:.2} mm", seeds[i]);
        assert!(
            !(*t < 3.0 * p),
            "seed {}: traditional {t:.1} mm is not clearly worse than paper {p:.2} mm",
            seeds[i]
        );
    }
}

/// About when tick `k` began, on the robot's log: the run's first Twist is tick 0's.
fn tick_time(twists: &[Logged], k: u64) -> f64 {
    twists.first().map_or(f64::NAN, |t| t.t) + k as f64 * PERIOD_MS * 1e-3
}

/// The robot's first stop from `from` (s, CLOCK_MONOTONIC) on: the last driving Twist before
/// it, and the stop.
fn stop_after(twists: &[Logged], from: f64) -> Option<(Logged, Logged)> {
    let i = twists.iter().position(|t| t.t >= from && t.is_stop())?;
    let last = twists[..i].iter().rev().find(|t| !t.is_stop())?;
    Some((*last, twists[i]))
}

/// Asserts the robot got its stop in time after the last Twist that drove it, and only stops
/// for at least `still_s` after (or until the log ends).
fn assert_stopped(what: &str, twists: &[Logged], from: f64, still_s: f64) {
    let (last, stop) = stop_after(twists, from)
        .unwrap_or_else(|| panic!("{what}: no stop after driving in {} Twists", twists.len()));
    let took_ms = (stop.t - last.t) * 1e3;
    eprintln!("{what}: a zero Twist {took_ms:.1} ms after the last driving one");
    assert!(
        took_ms <= TIMEOUT_MS + PERIOD_MS + DELIVERY_MS,
        "{what}: the stop came {took_ms:.1} ms after the last driving Twist (timeout {TIMEOUT_MS} ms, period {PERIOD_MS} ms)"
    );
    let moved = twists
        .iter()
        .find(|t| t.t > stop.t && t.t < stop.t + still_s && !t.is_stop());
    assert!(
        moved.is_none(),
        "{what}: driven again {:.0} ms after the stop",
        moved.map_or(0.0, |t| (t.t - stop.t) * 1e3)
    );
}

#[test]
fn a_dead_pipeline_stops_the_robot() {
    let Some(lab) = lab("r2f") else { return };
    // A kill with no restart: the pipeline is dead from then on.
    for service in ["estimator", "controller"] {
        let robot = FakeRobot::start(&lab, &format!("kill{service}"), 1);
        let fault = format!("{service}@50:kill");
        let r = run(
            &lab,
            &format!("k{service}"),
            &[
                "--method",
                "paper",
                "--fault",
                &fault,
                "--set",
                "pipeline.restart=\"never\"",
            ],
            |_| {},
        );
        let twists = robot.twists();
        assert!(!r.success, "a run whose {service} died does not succeed");
        // From a few ticks before the kill (the exploration's own stops are long over).
        let from = tick_time(&twists, 45);
        assert_stopped(&format!("SIGKILL {service}"), &twists, from, 60.0);
    }
    // A controller stopped for a second (SIGSTOP, SIGCONT): the pipeline is alive, no command
    // comes, the bridge's own timeout stops the robot, which stands until commands come back.
    let robot = FakeRobot::start(&lab, "stop", 1);
    let r = run(
        &lab,
        "stop",
        &[
            "--method",
            "paper",
            "--fault",
            "controller@40:stop=1000",
            "--set",
            "run.steps=150",
        ],
        |_| {},
    );
    assert!(r.success, "{}", r.stderr);
    let twists = robot.twists();
    assert_stopped("SIGSTOP controller", &twists, tick_time(&twists, 35), 0.8);
    drop(robot);
    // Ctrl-C of the supervisor mid-run: a zero Twist reaches the robot before `uvs run` exits.
    let robot = FakeRobot::start(&lab, "sigint", 1);
    let mut interrupted = 0.0;
    let r = run(
        &lab,
        "sigint",
        &["--method", "paper", "--set", "run.steps=500"],
        |pid| {
            // Once the robot is being driven.
            let deadline = std::time::Instant::now() + Duration::from_secs(20);
            while robot.twists().iter().filter(|t| !t.is_stop()).count() < 30
                && std::time::Instant::now() < deadline
            {
                std::thread::sleep(Duration::from_millis(50));
            }
            interrupted = monotonic_s();
            nix::sys::signal::kill(
                nix::unistd::Pid::from_raw(pid as i32),
                nix::sys::signal::Signal::SIGINT,
            )
            .expect("SIGINT");
        },
    );
    assert!(!r.success, "an interrupted run does not succeed");
    let twists = robot.twists();
    let (_, stop) = stop_after(&twists, interrupted).expect("a stop after Ctrl-C");
    eprintln!(
        "SIGINT supervisor: a zero Twist {:.1} ms after it, {:.1} ms before uvs run exited",
        (stop.t - interrupted) * 1e3,
        (r.exited - stop.t) * 1e3
    );
    assert!(stop.t <= r.exited, "the stop came after uvs run exited");
    assert!(
        twists.iter().all(|t| t.t <= stop.t || t.is_stop()),
        "driven after the stop"
    );
}
