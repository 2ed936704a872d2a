//! End to end through the supervisor: `uvs run` starts the six services under an
//! isolated prefix, and its steps.csv is byte-identical to `uvs sim` with the same seeds (also
//! when services are killed and restarted: the run is replayed); a
//! service that dies stops the run with its name, and nothing is left behind either way.

mod common;

use common::{CONFIG, tmp, uvs};

use std::path::Path;
use std::process::Command;

/// Runs `uvs sim` and `uvs run` (with `run_only` too) with `extra`, asserts their steps.csv
/// are byte-identical and nothing is left behind, and returns the run's summary.json.
fn compare(extra: &[&str], run_only: &[&str], prefix: &str) -> serde_json::Value {
    let (sim, run) = (tmp(&format!("sim-{prefix}")), tmp(&format!("run-{prefix}")));
    let mut common = vec![
        CONFIG,
        "--seeds",
        "2",
        "--method",
        "traditional",
        "--method",
        "paper",
    ];
    common.extend_from_slice(extra);
    let mut s = vec!["sim"];
    s.extend(common.iter().filter(|a| **a != "--service-binaries"));
    s.extend_from_slice(&["--out", sim.to_str().expect("utf-8")]);
    let o = uvs(&s);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut r = vec!["run"];
    r.extend_from_slice(&common);
    r.extend_from_slice(run_only);
    r.extend_from_slice(&["--prefix", prefix, "--out", run.to_str().expect("utf-8")]);
    let o = uvs(&r);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(
        stdout.lines().filter(|l| l.starts_with("started ")).count(),
        6,
        "{stdout}"
    );
    let read = |d: &Path| std::fs::read(d.join("steps.csv")).expect("steps.csv");
    let (a, b) = (read(&sim), read(&run));
    assert_eq!(a.len(), b.len());
    assert!(a == b, "uvs run's steps.csv differs from uvs sim's");
    assert!(
        uvs_bus::run_files(prefix).is_empty(),
        "left behind: {:?}",
        uvs_bus::run_files(prefix)
    );
    let summary = serde_json::from_str(
        &std::fs::read_to_string(run.join("summary.json")).expect("summary.json"),
    )
    .expect("summary.json is JSON");
    for d in [&sim, &run] {
        let _ = std::fs::remove_dir_all(d);
    }
    summary
}

#[test]
fn the_pipeline_matches_the_simulator_bit_for_bit_on_direct_features() {
    compare(&[], &[], &format!("e2ed{}", std::process::id()));
}

/// Across hosts, lock-step: the camera on a host of its own (its own prefix, its own `uvs run
/// --host cam` and bridge, Zenoh TCP on loopback) changes nothing: steps.csv is still
/// byte-identical to `uvs sim`'s.
#[test]
fn a_lockstep_run_across_two_hosts_equals_the_simulator() {
    let bridge = std::path::PathBuf::from(env!("CARGO_BIN_EXE_uvs")).with_file_name("uvs-bridge");
    if !bridge.exists() {
        eprintln!(
            "SKIPPED: {} is not built (cargo test --workspace builds it)",
            bridge.display()
        );
        return;
    }
    let port = || {
        std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .expect("a free port")
            .port()
    };
    let hosts = format!(
        "hosts={{ main = {{ endpoint = \"tcp/127.0.0.1:{}\" }}, cam = {{ endpoint = \"tcp/127.0.0.1:{}\" }} }}",
        port(),
        port()
    );
    let place = "pipeline.hosts={ supervisor = \"main\", camera = \"cam\" }";
    let cam_prefix = format!("e2ehc{}", std::process::id());
    let mut cam = Command::new(env!("CARGO_BIN_EXE_uvs"))
        .args(["run", CONFIG, "--set", place, "--set", &hosts])
        .args(["--host", "cam", "--prefix", &cam_prefix])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("the camera host's part starts");
    let summary = compare(
        &["--set", place, "--set", &hosts],
        &[],
        &format!("e2ehm{}", std::process::id()),
    );
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    while cam.try_wait().expect("wait").is_none() && std::time::Instant::now() < deadline {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let _ = cam.kill();
    let out = cam.wait_with_output().expect("output");
    assert!(
        out.status.success(),
        "camera host: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(uvs_bus::run_files(&cam_prefix).is_empty());
    assert_eq!(summary["clocks"][0]["host"], "cam", "{summary}");
}

/// Lock-step, a killed service's tick dies with it; restarted, the run starts again from
/// tick 0, and as the run is a function of its method and seed, the replay is the very run:
/// with each of the six services killed once, at six ticks of the first run, steps.csv is
/// still byte-identical to `uvs sim`'s, and each replay was checked equal, tick by tick, to
/// what was recorded before its kill.
#[test]
fn a_lockstep_run_replays_after_every_restart_and_still_equals_the_simulator() {
    let kills = [
        ("camera", 10),
        ("latency", 25),
        ("features", 40),
        ("estimator", 55),
        ("controller", 70),
        ("odometry", 85),
    ];
    let faults: Vec<String> = kills.iter().map(|(s, t)| format!("{s}@{t}")).collect();
    let mut run_only = vec!["--set", "pipeline.restart=\"on-failure\""];
    for f in &faults {
        run_only.extend_from_slice(&["--fault", f]);
    }
    let summary = compare(&[], &run_only, &format!("e2er{}", std::process::id()));
    assert_eq!(summary["status"], "complete", "{summary}");
    let records = summary["faults"].as_array().expect("faults");
    assert_eq!(records.len(), kills.len(), "{summary}");
    for (f, (service, tick)) in records.iter().zip(kills) {
        assert_eq!(f["service"], service, "{f}");
        assert_eq!(f["kind"], "kill", "{f}");
        assert_eq!(f["run"], 0, "{f}");
        let at = f["tick"].as_u64().expect("tick");
        assert!((tick..tick + 8).contains(&at), "{f}");
        assert_eq!(f["rejoined_at_tick"], 0, "{f}");
        // Every tick complete before the kill was replayed and found equal (the pipeline runs
        // at most RECORDER_WINDOW ticks ahead of the recorder, and on until the signal lands).
        let replayed = f["replayed_ticks"].as_u64().expect("replayed_ticks");
        let window = uvs_supervisor::RECORDER_WINDOW + 1;
        assert!(replayed + window >= at && replayed <= at + window, "{f}");
    }
}

/// Frames numbered uselessly (`camera.sequence = "scrambled"`), their ages estimated, and a
/// delay that changes from 2 to 4 ticks mid-run: the services' run still equals `uvs sim`'s
/// byte for byte (`apps/inprocess/tests/delay_estimation.rs` checks the ages themselves).
#[test]
fn estimated_frame_ages_and_a_changing_delay_match_the_simulator() {
    let summary = compare(
        &[
            "--set",
            "camera.sequence=\"scrambled\"",
            "--set",
            "compensation.alignment=\"estimated\"",
            "--set",
            "run.delay_changes=[{ tick = 50, delay_ticks = 4 }]",
        ],
        &[],
        &format!("e2ea{}", std::process::id()),
    );
    assert_eq!(
        summary["config"]["camera"]["sequence"], "scrambled",
        "{summary}"
    );
}

#[test]
fn the_pipeline_matches_the_simulator_bit_for_bit_on_rendered_frames() {
    // This one starts the standalone service binaries; the others `uvs service NAME`.
    compare(
        &[
            "--set",
            "run.features=\"image\"",
            "--set",
            "run.steps=30",
            "--set",
            "metrics.steady_to=29",
            "--service-binaries",
        ],
        &[],
        &format!("e2ei{}", std::process::id()),
    );
}

#[test]
fn a_bad_config_stops_the_run_before_any_process_starts() {
    // The supervisor validates the config before it starts anything.
    let prefix = format!("e2ef{}", std::process::id());
    let out = tmp("fail");
    let o = uvs(&[
        "run",
        CONFIG,
        "--seeds",
        "1",
        "--method",
        "paper",
        "--prefix",
        &prefix,
        "--set",
        "run.steps=0",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("run.steps"));
    assert!(uvs_bus::run_files(&prefix).is_empty());
}

/// Starts a long run and returns the supervisor and the services' (name, pid); the rest of its
/// stdout is drained (and dropped) by a thread.
fn long_run(prefix: &str, out: &Path) -> (std::process::Child, Vec<(String, i32)>) {
    use std::io::{BufRead, BufReader};
    let mut child = Command::new(env!("CARGO_BIN_EXE_uvs"))
        .args([
            "run",
            CONFIG,
            "--seeds",
            "1",
            "--method",
            "paper",
            "--prefix",
            prefix,
            "--set",
            "run.steps=1000000",
            "--out",
            out.to_str().expect("utf-8"),
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("uvs runs");
    let stdout = child.stdout.take().expect("stdout");
    let mut lines = BufReader::new(stdout).lines();
    let mut pids = Vec::new();
    for line in lines.by_ref().map_while(Result::ok) {
        let words: Vec<&str> = line.split_whitespace().collect();
        if let ["started", name, "pid", pid] = words[..] {
            pids.push((name.to_owned(), pid.parse::<i32>().expect("pid")));
        }
        if pids.len() == 6 {
            break;
        }
    }
    std::thread::spawn(move || lines.for_each(drop));
    assert_eq!(pids.len(), 6);
    wait_recorded(prefix, 10);
    (child, pids)
}

/// Waits (at most 60 s) until the supervisor says it has recorded every sample of tick `upto`:
/// a test that stops a run early asserts on what was recorded, and a busy machine may take
/// seconds to get a run going, so no fixed sleep stands for progress.
fn wait_recorded(prefix: &str, upto: u64) {
    use uvs_msg::{NO_TICK, Recorded, topic};
    let bus = uvs_bus::Bus::open(prefix, "test-watch").expect("watch node");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    let mut tap = None;
    let mut newest = NO_TICK;
    while std::time::Instant::now() < deadline {
        if tap.is_none() {
            tap = bus.tap::<Recorded>(topic::RECORDED).expect("tap");
        }
        while let Some(r) = tap.as_ref().and_then(|t| t.receive().expect("receive")) {
            newest = r.upto;
        }
        if newest != NO_TICK && newest >= upto {
            return;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    panic!("the run recorded no tick {upto} within 60 s (newest {newest:#x})");
}

fn assert_all_gone(pids: &[(String, i32)], prefix: &str) {
    for (name, pid) in pids {
        let alive = nix::sys::signal::kill(nix::unistd::Pid::from_raw(*pid), None).is_ok();
        assert!(!alive, "{name} (pid {pid}) still runs");
    }
    assert!(
        uvs_bus::run_files(prefix).is_empty(),
        "left behind: {:?}",
        uvs_bus::run_files(prefix)
    );
}

/// The outputs of a run that ended early: summary.json's status and reason, and steps.csv's
/// rows (each with every field of the header).
fn early_outputs(out: &Path) -> (serde_json::Value, usize) {
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("summary.json")).expect("summary.json written"),
    )
    .expect("summary.json is JSON");
    let csv = std::fs::read_to_string(out.join("steps.csv")).expect("steps.csv written");
    let mut lines = csv.lines();
    let fields = lines.next().expect("header").split(',').count();
    let rows: Vec<&str> = lines.collect();
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r.split(',').count(), fields, "row {i}: {r}");
        assert!(r.starts_with(&format!("1,paper,{i},")), "row {i}: {r}");
    }
    (summary, rows.len())
}

/// A killed service that may not restart (the default policy) ends the run `failed`, naming
/// the service and how it died, with every tick complete before the kill written.
#[test]
fn a_service_that_dies_ends_a_lockstep_run_failed_with_what_it_recorded() {
    let prefix = format!("e2ek{}", std::process::id());
    let out = tmp("kill");
    let (child, pids) = long_run(&prefix, &out);
    let (name, pid) = &pids[4];
    assert_eq!(name, "estimator");
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(*pid),
        nix::sys::signal::Signal::SIGKILL,
    )
    .expect("kill");
    let o = child.wait_with_output().expect("supervisor exits");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("service estimator") && stderr.contains("signal: 9"),
        "{stderr}"
    );
    assert_all_gone(&pids, &prefix);
    let (summary, rows) = early_outputs(&out);
    assert_eq!(summary["status"], "failed", "{summary}");
    let reason = summary["reason"].as_str().expect("a reason");
    assert!(
        reason.contains("estimator") && reason.contains("pipeline.restart = \"never\""),
        "{reason}"
    );
    assert!(rows > 0, "the ticks before the kill are written");
    assert_eq!(summary["runs"][0]["complete"], false);
    assert_eq!(summary["runs"][0]["ticks"], rows);
    // Steal time is a real-time figure: a lock-step run's timing is not the machine's.
    assert!(summary["runs"][0].get("steal_ms").is_none(), "{summary}");
    assert_eq!(summary["faults"][0]["service"], "estimator");
    assert_eq!(summary["faults"][0]["kind"], "exit");
}

/// SIGINT: every process is gone within 2 s, the status is 130 and `interrupted`, and what
/// was recorded is written.
#[test]
fn ctrl_c_stops_everything_writes_what_it_recorded_and_leaves_nothing() {
    let prefix = format!("e2ec{}", std::process::id());
    let out = tmp("ctrlc");
    let (mut child, pids) = long_run(&prefix, &out);
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .expect("SIGINT");
    let sent = std::time::Instant::now();
    // Every service gone within 2 s of the signal: the supervisor stops them (SIGTERM, SIGKILL
    // after 1 s) before it writes anything.
    let alive = |pid: i32| nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid), None).is_ok();
    while pids.iter().any(|&(_, pid)| alive(pid))
        && sent.elapsed() < std::time::Duration::from_secs(5)
    {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let gone = sent.elapsed();
    let mut stderr = child.stderr.take().expect("stderr");
    let status = child.wait().expect("supervisor exits");
    let mut text = String::new();
    std::io::Read::read_to_string(&mut stderr, &mut text).expect("stderr");
    assert_eq!(status.code(), Some(130), "{text}");
    assert!(text.contains("interrupted"), "{text}");
    assert_all_gone(&pids, &prefix);
    assert!(
        gone < std::time::Duration::from_secs(2),
        "services gone after {gone:?}"
    );
    let (summary, rows) = early_outputs(&out);
    assert_eq!(summary["status"], "interrupted", "{summary}");
    assert!(rows > 0);
}

/// Two runs at once whose prefixes are `a` and `a_b`: each run's files are matched exactly, so
/// neither touches the other's; both finish with the results `uvs sim` gives, neither prints an
/// iceoryx2 line, and neither leaves a file.
#[test]
fn runs_whose_prefixes_extend_each_other_do_not_collide() {
    let a = format!("col{}", std::process::id());
    let a_b = format!("{a}_b");
    let sim = tmp("collide-sim");
    let o = uvs(&[
        "sim",
        CONFIG,
        "--seeds",
        "20",
        "--method",
        "paper",
        "--out",
        sim.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let start = |prefix: &str| {
        let out = tmp(&format!("collide-{prefix}"));
        let child = Command::new(env!("CARGO_BIN_EXE_uvs"))
            .args([
                "run", CONFIG, "--seeds", "20", "--method", "paper", "--prefix", prefix,
            ])
            .arg("--out")
            .arg(&out)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("uvs run");
        (child, out)
    };
    // The longer prefix first, so the shorter one's start-up cleanup runs while it is live.
    let (long, long_out) = start(&a_b);
    let started = std::time::Instant::now();
    while uvs_bus::live_nodes(&a_b).expect("nodes").len() < 7 {
        assert!(
            started.elapsed() < std::time::Duration::from_secs(30),
            "a_b never came up"
        );
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    let (short, short_out) = start(&a);
    let want = std::fs::read(sim.join("steps.csv")).expect("sim steps.csv");
    let mut done = Vec::new();
    for (child, out, prefix) in [(long, &long_out, &a_b), (short, &short_out, &a)] {
        done.push((child.wait_with_output().expect("uvs run ends"), out, prefix));
    }
    for (o, out, prefix) in done {
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{prefix}: {stderr}");
        let noise: Vec<&str> = stderr
            .lines()
            .filter(|l| l.contains("WARN") || l.contains("iceoryx2"))
            .collect();
        assert!(noise.is_empty(), "{prefix}: {noise:?}");
        let got = std::fs::read(out.join("steps.csv")).expect("steps.csv");
        assert!(got == want, "{prefix}: steps.csv differs from uvs sim's");
        assert!(
            uvs_bus::run_files(prefix).is_empty(),
            "{prefix}: {:?}",
            uvs_bus::run_files(prefix)
        );
        let _ = std::fs::remove_dir_all(out);
    }
    let _ = std::fs::remove_dir_all(&sim);
}

/// SIGKILL of the supervisor: every service goes with it (PR_SET_PDEATHSIG) within 2 s, the
/// last of them leaves nothing in /dev/shm, and the next run with that prefix runs and leaves
/// nothing itself.
#[test]
fn a_killed_supervisor_takes_its_services_along_and_leaves_nothing() {
    let prefix = format!("e2es{}", std::process::id());
    let (mut child, pids) = long_run(&prefix, &tmp("supkill"));
    child.kill().expect("SIGKILL the supervisor");
    let _ = child.wait();
    let killed = std::time::Instant::now();
    let alive = |pid: i32| {
        // A zombie is gone too: it no longer runs (its parent died; init reaps it).
        std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .map(|s| s.split_whitespace().nth(2).is_none_or(|state| state != "Z"))
            .unwrap_or(false)
    };
    while pids.iter().any(|&(_, pid)| alive(pid))
        && killed.elapsed() < std::time::Duration::from_secs(5)
    {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let gone = killed.elapsed();
    let left: Vec<&str> = pids
        .iter()
        .filter(|&&(_, pid)| alive(pid))
        .map(|(n, _)| n.as_str())
        .collect();
    assert!(left.is_empty(), "still running {gone:?} after: {left:?}");
    assert!(
        gone < std::time::Duration::from_secs(2),
        "services gone after {gone:?}"
    );
    // The last service to end removed what iceoryx2 leaves (its management segment too).
    while !uvs_bus::run_files(&prefix).is_empty()
        && killed.elapsed() < std::time::Duration::from_secs(5)
    {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    assert!(
        uvs_bus::run_files(&prefix).is_empty(),
        "left behind {:?} after the supervisor's SIGKILL: {:?}",
        killed.elapsed(),
        uvs_bus::run_files(&prefix)
    );
    let out = tmp("supkill-next");
    let o = uvs(&[
        "run",
        CONFIG,
        "--seeds",
        "1",
        "--method",
        "paper",
        "--set",
        "run.steps=12", // the start servos from tick 2h + 2 = 6 at the earliest
        "--prefix",
        &prefix,
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        uvs_bus::run_files(&prefix).is_empty(),
        "left behind: {:?}",
        uvs_bus::run_files(&prefix)
    );
    let _ = std::fs::remove_dir_all(&out);
}
