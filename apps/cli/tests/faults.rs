//! The fault matrix, end to end through the supervisor in real time
//! (`configs/paper-ring-realtime.toml`, `pipeline.restart = "on-failure"`): each of the six
//! services SIGKILLed mid-run is restarted once and rejoins the run, the robot executes nothing
//! while the loop is open, the tracking recovers within 10 ticks of the rejoin (or as many as
//! the loop was open, when a busy machine kept it open longer), and a warm
//! estimator does not explore again; a 2 s SIGSTOP of the estimator or the controller is ridden
//! out, and with `robot.hold_ms` a stopped controller's last command is held as long as that
//! allows, no longer; with `restart = "never"` the kill ends the run `failed` with its outputs
//! up to the kill.
//!
//! What is asserted holds however late a process runs on a busy machine: the run's own record
//! (which ticks had what, what the robot executed and why), never wall time. Recovery within
//! 10 ticks is the one figure a very busy machine can stretch; a case whose recovery misses it
//! is run again once, with the reason printed.

mod common;

use common::{REALTIME, tmp};
use std::process::Command;

/// One real-time pipeline at a time (debug builds; see realtime.rs).
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The tick the faults are injected at, and the run's length.
const FAULT_TICK: u64 = 150;
const STEPS: &str = "run.steps=300";

/// A run's outcome: its exit status, summary.json and steps.csv rows (by header name).
struct Outcome {
    status: Option<i32>,
    summary: serde_json::Value,
    rows: Vec<std::collections::HashMap<String, String>>,
    stdout: String,
}

impl Outcome {
    fn row(&self, k: u64) -> &std::collections::HashMap<String, String> {
        &self.rows[k as usize]
    }

    fn num(&self, k: u64, col: &str) -> Option<f64> {
        self.row(k).get(col).and_then(|v| v.parse().ok())
    }

    fn fault(&self) -> &serde_json::Value {
        &self.summary["faults"][0]
    }

    fn tick(&self, key: &str) -> u64 {
        self.fault()[key]
            .as_u64()
            .unwrap_or_else(|| panic!("faults[0].{key}: {}", self.fault()))
    }
}

fn run(tag: &str, fault: &str, restart: &str) -> Outcome {
    run_with(tag, fault, restart, &[])
}

/// [`run`] with further arguments (`--set` overrides).
fn run_with(tag: &str, fault: &str, restart: &str, extra: &[&str]) -> Outcome {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let prefix = format!("flt{tag}{}", std::process::id());
    let out = tmp(&format!("faults-{tag}"));
    let o = Command::new(env!("CARGO_BIN_EXE_uvs"))
        .args(["run", REALTIME, "--seeds", "1", "--method", "paper"])
        .args(["--prefix", &prefix, "--fault", fault])
        .args(["--set", STEPS, "--set"])
        .arg(format!("pipeline.restart=\"{restart}\""))
        .args(extra)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("uvs runs");
    let stdout =
        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr);
    assert!(
        uvs_bus::run_files(&prefix).is_empty(),
        "left behind: {:?}",
        uvs_bus::run_files(&prefix)
    );
    let summary = serde_json::from_str(
        &std::fs::read_to_string(out.join("summary.json"))
            .unwrap_or_else(|e| panic!("{fault}: no summary.json ({e}): {stdout}")),
    )
    .expect("summary.json is JSON");
    let csv = std::fs::read_to_string(out.join("steps.csv")).expect("steps.csv");
    let mut lines = csv.lines();
    let header: Vec<String> = lines
        .next()
        .expect("header")
        .split(',')
        .map(str::to_owned)
        .collect();
    let rows = lines
        .map(|l| {
            let fields: Vec<&str> = l.split(',').collect();
            assert_eq!(fields.len(), header.len(), "{l}");
            header
                .iter()
                .cloned()
                .zip(fields.into_iter().map(str::to_owned))
                .collect()
        })
        .collect();
    let _ = std::fs::remove_dir_all(&out);
    Outcome {
        status: o.status.code(),
        summary,
        rows,
        stdout,
    }
}

/// Whether the robot moved over the period after tick `k`, and why.
fn executed(o: &Outcome, k: u64) -> (bool, String) {
    let moved = ["exec_x", "exec_y"]
        .iter()
        .any(|c| o.num(k, c).is_some_and(|v| v != 0.0));
    (moved, o.row(k)["exec"].clone())
}

/// The relative difference of the Ĵ of two ticks (Frobenius).
fn jacobian_change(o: &Outcome, a: u64, b: u64) -> f64 {
    let j = |k| -> Vec<f64> {
        ["j11", "j12", "j21", "j22"]
            .iter()
            .map(|c| o.num(k, c).unwrap_or(f64::NAN))
            .collect()
    };
    let (ja, jb) = (j(a), j(b));
    let diff: f64 = ja.iter().zip(&jb).map(|(x, y)| (x - y).powi(2)).sum();
    let norm: f64 = ja.iter().map(|x| x * x).sum();
    (diff / norm).sqrt()
}

/// What holds in every run: the robot moves only on a fresh, a late (younger than the
/// timeout) or a held (within `robot.hold_ms`) command, and only commands estimates whose
/// frame the compensation reaches.
fn assert_safe(o: &Outcome, what: &str) {
    for k in 0..o.rows.len() as u64 {
        let (moved, why) = executed(o, k);
        if moved {
            assert!(
                why == "fresh" || why == "late" || why == "held",
                "{what}: tick {k} moved on {why}"
            );
        }
    }
}

/// A SIGKILL of `service` at the fault tick, restarted once; recovery retried once.
fn killed_and_restarted(service: &str) {
    let mut tries = 0;
    loop {
        tries += 1;
        let o = run(service, &format!("{service}@{FAULT_TICK}"), "on-failure");
        let what = format!("kill {service}");
        assert_eq!(o.status, Some(0), "{what}: {}", o.stdout);
        assert_eq!(o.summary["status"], "complete", "{what}");
        assert_eq!(o.rows.len(), 300, "{what}: every tick has a row");
        let faults = o.summary["faults"].as_array().expect("faults");
        assert_eq!(
            faults.len(),
            1,
            "{what}: restarted once, nothing else: {faults:?}"
        );
        let f = o.fault();
        assert_eq!(f["service"], service);
        assert_eq!(f["kind"], "kill");
        assert!(
            f["exit"].as_str().is_some_and(|e| e.contains("signal: 9")),
            "{f}"
        );
        let at = o.tick("tick");
        let rejoined = o.tick("rejoined_at_tick");
        assert!(at >= FAULT_TICK && o.tick("restarted_at_tick") >= at, "{f}");
        assert!(rejoined >= o.tick("restarted_at_tick"), "{f}");
        assert_safe(&o, &what);
        // Down: the robot stood still while the loop was open (its odometry, estimator or
        // controller gone; a command already in flight may still arrive at the kill's tick).
        if ["odometry", "estimator", "controller"].contains(&service) {
            for k in at + 1..rejoined {
                let (moved, why) = executed(&o, k);
                assert!(!moved, "{what}: tick {k} moved ({why}) while it was down");
            }
        }
        if service == "estimator" {
            // Warm: the first estimates after the rejoin carry on the Ĵ it had (exploring
            // again would start from zero and drive the exploratory moves).
            let before = at.saturating_sub(2);
            let after = (rejoined + 1..o.rows.len() as u64)
                .find(|&k| o.num(k, "j11").is_some())
                .expect("estimates after the rejoin");
            let change = jacobian_change(&o, before, after);
            assert!(
                change < 0.2,
                "{what}: Ĵ changed by {change} over the restart"
            );
        }
        // Within 10 ticks of the rejoin, or as many as the loop was open: a robot that stood
        // still while the target went on has that many ticks of its path to make up (down 5-6
        // ticks idle, recovered 4 after; one CI run was down 15-16, recovered 11-12 after).
        let allowed = 10.max(rejoined - at);
        let recovered = o.fault()["recovered_tick"].as_u64();
        match recovered {
            Some(r) if r <= rejoined + allowed => return,
            _ if tries < 2 => eprintln!(
                "{what}: recovered at {recovered:?}, more than {allowed} ticks after the rejoin at {rejoined} (a busy machine?); once more"
            ),
            _ => {
                panic!("{what}: recovered at {recovered:?}, rejoined at {rejoined}, down from {at}")
            }
        }
    }
}

#[test]
fn a_killed_odometry_restarts_and_the_robot_continues_from_its_pose() {
    killed_and_restarted("odometry");
}

#[test]
fn a_killed_camera_restarts() {
    killed_and_restarted("camera");
}

#[test]
fn a_killed_latency_stage_restarts() {
    killed_and_restarted("latency");
}

#[test]
fn a_killed_feature_extractor_restarts() {
    killed_and_restarted("features");
}

#[test]
fn a_killed_estimator_restarts_warm() {
    killed_and_restarted("estimator");
}

#[test]
fn a_killed_controller_restarts() {
    killed_and_restarted("controller");
}

/// A 2 s SIGSTOP of `service`: the run completes and says what happened; nothing executes
/// while the loop is open.
fn stopped_for_two_seconds(service: &str) {
    let o = run(
        &format!("{service}s"),
        &format!("{service}@{FAULT_TICK}:stop=2000"),
        "on-failure",
    );
    let what = format!("stop {service}");
    assert_eq!(o.status, Some(0), "{what}: {}", o.stdout);
    assert_eq!(o.summary["status"], "complete");
    let f = o.fault();
    assert_eq!(f["service"], service);
    assert_eq!(f["kind"], "stop=2000");
    assert!(
        f["exit"].is_null() && f["restarted_at_tick"].is_null(),
        "{f}"
    );
    let (at, continued) = (o.tick("tick"), o.tick("continued_at_tick"));
    // At least 2 s of 20 ms ticks.
    assert!(continued >= at + 99, "{f}");
    assert_safe(&o, &what);
    for k in at + 2..continued {
        let (moved, why) = executed(&o, k);
        assert!(
            !moved,
            "{what}: tick {k} moved ({why}) while it was stopped"
        );
    }
    let gaps = &o.summary["runs"][0]["gaps"];
    assert!(gaps["command"].as_u64().expect("gaps") >= 95, "{gaps}");
}

#[test]
fn a_stopped_estimator_is_ridden_out() {
    stopped_for_two_seconds("estimator");
}

#[test]
fn a_stopped_controller_is_ridden_out() {
    stopped_for_two_seconds("controller");
}

/// With `robot.hold_ms = 50` (20 ms ticks), a controller stopped for 200 ms: through the
/// periods without a command the robot holds the command it executed last, the same
/// displacement, while that command's tick began at most 50 ms ago (one period here: at the
/// next it is 60 ms old), and then stands still until commands come again.
#[test]
fn a_held_command_is_repeated_only_while_it_is_younger_than_hold_ms() {
    let o = run_with(
        "hold",
        &format!("controller@{FAULT_TICK}:stop=200"),
        "on-failure",
        &["--set", "robot.hold_ms=50"],
    );
    assert_eq!(o.status, Some(0), "{}", o.stdout);
    assert_safe(&o, "hold");
    let (at, continued) = (o.tick("tick"), o.tick("continued_at_tick"));
    assert!(continued >= at + 9, "{}", o.fault());
    let exec = |k: u64| (o.num(k, "exec_x"), o.num(k, "exec_y"));
    let why = |k: u64| o.row(k)["exec"].clone();
    let held: Vec<u64> = (at..continued).filter(|&k| why(k) == "held").collect();
    assert!(
        !held.is_empty(),
        "nothing held while stopped: {:?}",
        (at..continued).map(why).collect::<Vec<_>>()
    );
    for &k in &held {
        // The period before executed that very command, fresh or late (a held command is never
        // held twice at 20 ms ticks with a 50 ms hold).
        assert!(
            why(k - 1) == "fresh" || why(k - 1) == "late",
            "tick {k} held after {}",
            why(k - 1)
        );
        assert_eq!(exec(k), exec(k - 1), "tick {k}: the held displacement");
    }
    // Later in the stop the robot stood still.
    let still = (held[held.len() - 1] + 1..continued)
        .filter(|&k| !executed(&o, k).0)
        .count() as u64;
    assert!(
        still + 2 >= continued - held[held.len() - 1],
        "{still} still periods after the hold, up to tick {continued}"
    );
}

#[test]
fn without_restarts_a_kill_fails_the_run_with_its_outputs_up_to_the_kill() {
    let o = run("never", &format!("estimator@{FAULT_TICK}"), "never");
    assert_eq!(o.status, Some(1), "{}", o.stdout);
    assert_eq!(o.summary["status"], "failed");
    let reason = o.summary["reason"].as_str().expect("a reason");
    assert!(
        reason.contains("service estimator") && reason.contains("never"),
        "{reason}"
    );
    let run0 = &o.summary["runs"][0];
    assert_eq!(run0["complete"], false);
    let at = o.tick("tick");
    assert!(
        o.rows.len() as u64 > at,
        "{} rows, killed at {at}",
        o.rows.len()
    );
    assert_eq!(run0["ticks"], o.rows.len());
    assert_safe(&o, "never");
    // Its figures are left out of the method's medians; nothing came back to recover.
    assert_eq!(o.summary["methods"]["paper"]["runs"], 0);
    assert!(o.fault()["recovered_tick"].is_null(), "{}", o.fault());
}

/// A camera stopped for 300 ms (15 exposures) skips to the present exposure when continued: the
/// frames the estimator takes are as fresh as before the stall within 10 periods of SIGCONT
/// (a camera that worked off its backlog showed the past for the rest of the run).
#[test]
fn after_a_camera_stall_frames_are_fresh_again_within_ten_periods() {
    let o = run(
        "cams",
        &format!("camera@{FAULT_TICK}:stop=300"),
        "on-failure",
    );
    assert_eq!(o.status, Some(0), "{}", o.stdout);
    let lag = |k: u64| -> Option<u64> {
        let seq = o.num(k, "frame_seq")? as u64;
        Some(k - seq)
    };
    // The lag before the stall, steady (its largest over 50 ticks).
    let steady = (FAULT_TICK - 50..FAULT_TICK)
        .filter_map(lag)
        .max()
        .expect("frames before the stall");
    let continued = o.tick("continued_at_tick");
    assert!(continued >= FAULT_TICK + 14, "{}", o.fault());
    // During the stall no new frame: the lag grew.
    assert!(
        lag(continued).is_some_and(|l| l > steady),
        "lag {:?} at SIGCONT",
        lag(continued)
    );
    // From 10 periods after SIGCONT, the frames taken are as fresh as before the stall: the
    // median lag over the next 30 ticks no more than the steady largest (a median, so that a
    // busy machine's single late tick does not count).
    let mut after: Vec<u64> = (continued + 10..continued + 40).filter_map(lag).collect();
    after.sort_unstable();
    let median = after[after.len() / 2];
    assert!(
        median <= steady,
        "lags {after:?} from 10 ticks after SIGCONT at {continued}; steady {steady}"
    );
}
