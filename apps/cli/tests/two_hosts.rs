//! Two hosts on one machine: two network namespaces joined by a veth pair (10.77.0.1 and
//! 10.77.0.2, the addresses of `configs/two-hosts.toml`, which exist only inside them). The
//! camera host's part of `uvs run configs/two-hosts.toml --host cam` runs in one, the main
//! host's in the other; the frames cross from one bridge to the other over Zenoh TCP, and the
//! robot still servos: paper < 20 mm and < traditional / 5 over 5 seeds, with the probe showing
//! the bridge hop. The namespaces (and the veth pair with them) are removed however the test
//! ends; where they cannot be created (no CAP_NET_ADMIN, no `ip`), the test says so and skips.

mod common;

use common::{late, off_band, tmp};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const TWO_HOSTS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/two-hosts.toml");

/// The main host (`a`, 10.77.0.1) and the camera host (`b`, 10.77.0.2).
type Hosts = uvs_netns::NetnsPair;

/// `uvs` inside namespace `ns`.
fn uvs_in(ns: &str) -> Command {
    Hosts::command(ns, env!("CARGO_BIN_EXE_uvs"))
}

/// One two-host run (`args`: the main host's further arguments, `skew_ns`: how far the camera
/// host's clock is moved); the main host's summary.json and probe.json.
fn run_once(
    hosts: &Hosts,
    tag: &str,
    out: &Path,
    args: &[&str],
    skew_ns: i64,
    set: &[&str],
) -> (serde_json::Value, serde_json::Value) {
    run_once_ending(hosts, tag, out, args, skew_ns, set, &[0])
}

/// [`run_once`], the main host's part ending with one of the exit statuses `codes`.
fn run_once_ending(
    hosts: &Hosts,
    tag: &str,
    out: &Path,
    args: &[&str],
    skew_ns: i64,
    set: &[&str],
    codes: &[i32],
) -> (serde_json::Value, serde_json::Value) {
    let (cam_prefix, main_prefix) = (format!("thc{tag}"), format!("thm{tag}"));
    let sets: Vec<&str> = set.iter().flat_map(|s| ["--set", s]).collect();
    let mut cam = uvs_in(&hosts.b)
        .args(["run", TWO_HOSTS, "--host", "cam", "--prefix", &cam_prefix])
        .args(&sets)
        .env(uvs_msg::CLOCK_SKEW_VAR, skew_ns.to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the camera host's part starts");
    let main = uvs_in(&hosts.a)
        .args(["run", TWO_HOSTS, "--prefix", &main_prefix, "--probe"])
        .args(&sets)
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .expect("the main host's part runs");
    let deadline = Instant::now() + Duration::from_secs(20);
    let cam_status = loop {
        if let Some(s) = cam.try_wait().expect("wait") {
            break Some(s);
        }
        if Instant::now() > deadline {
            let _ = cam.kill();
            let _ = cam.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let cam_out = cam.wait_with_output().expect("output");
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    assert!(
        main.status.code().is_some_and(|c| codes.contains(&c)),
        "main host ({}): {}\n{}",
        main.status,
        text(&main.stdout),
        text(&main.stderr)
    );
    assert!(
        cam_status.is_some_and(|s| s.success()),
        "camera host ({cam_status:?}): {}\n{}",
        text(&cam_out.stdout),
        text(&cam_out.stderr)
    );
    for p in [&cam_prefix, &main_prefix] {
        assert!(
            uvs_bus::run_files(p).is_empty(),
            "left behind: {:?}",
            uvs_bus::run_files(p)
        );
    }
    let read = |f: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(out.join(f)).expect(f)).expect("JSON")
    };
    (read("summary.json"), read("probe.json"))
}

/// The two hosts, or why the test skips (printed).
fn hosts(tag: &str) -> Option<Hosts> {
    let bridge = PathBuf::from(env!("CARGO_BIN_EXE_uvs")).with_file_name("uvs-bridge");
    if !bridge.exists() {
        eprintln!(
            "SKIPPED: {} is not built (cargo test --workspace builds it)",
            bridge.display()
        );
        return None;
    }
    match Hosts::create(tag, ("main", "10.77.0.1/24"), ("cam", "10.77.0.2/24")) {
        Ok(h) => Some(h),
        Err(why) => {
            eprintln!("SKIPPED: cannot create network namespaces here: {why}");
            None
        }
    }
}

/// One two-host pipeline at a time (debug builds on two cores).
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Why the camera host could not keep up, from the probe: more than 5 % of the frames lost
/// before they reached this host (on a link they fit, the camera host's CPU was taken: its
/// bridge, JPEG encoding, must keep up with 50 frames a second).
fn starved(probe: &serde_json::Value) -> Option<String> {
    let t = probe["topics"]
        .as_array()?
        .iter()
        .find(|t| t["topic"] == "uvs/frame")?;
    let (seen, lost) = (t["samples"].as_u64()?, t["gaps"].as_u64()?);
    (lost * 20 > seen + lost).then(|| {
        format!(
            "{lost} of {} frames lost before this host: the camera host did not keep up",
            seen + lost
        )
    })
}

/// A two-host run that kept its timing, kept up and servoed (at most three tries, each reason
/// printed; the last try is asserted, see realtime.rs).
fn run(
    hosts: &Hosts,
    tag: &str,
    args: &[&str],
    skew_ns: i64,
    set: &[&str],
) -> (serde_json::Value, serde_json::Value) {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = tmp(&format!("two-hosts-{tag}"));
    let mut attempt = 1;
    loop {
        let r = run_once(hosts, &format!("{tag}{attempt}"), &out, args, skew_ns, set);
        match late(&r.0)
            .or_else(|| starved(&r.1))
            .or_else(|| off_band(&r.0))
        {
            Some(why) if attempt < 3 => {
                eprintln!("this run does not count ({why}); once more");
                attempt += 1;
            }
            _ => {
                let _ = std::fs::remove_dir_all(&out);
                return r;
            }
        }
    }
}

#[test]
fn a_camera_on_another_host_servos_over_zenoh_tcp() {
    let Some(hosts) = hosts("s") else { return };
    let args = [
        "--seeds",
        "5",
        "--method",
        "traditional",
        "--method",
        "paper",
    ];
    let (summary, probe) = run(&hosts, "s", &args, 0, &[]);
    let steady = |m: &str| {
        summary["methods"][m]["steady_rms_mm"]
            .as_f64()
            .unwrap_or(f64::NAN)
    };
    let (paper, traditional) = (steady("paper"), steady("traditional"));
    assert!(paper < 20.0, "paper {paper} mm");
    assert!(
        paper < traditional / 5.0,
        "paper {paper} mm, traditional {traditional} mm"
    );
    let rows = probe["latencies"].as_array().expect("latencies");
    let hop = rows
        .iter()
        .find(|r| r["what"] == "camera → bridge")
        .unwrap_or_else(|| panic!("no bridge hop in the probe: {probe}"));
    assert!(hop["count"].as_u64().unwrap_or(0) > 0, "{hop}");
    eprintln!(
        "paper {paper:.2} mm, traditional {traditional:.1} mm; camera → bridge p50 {:.0} µs",
        hop["p50_us"].as_f64().unwrap_or(f64::NAN)
    );
}

/// With the camera host's clock 37 ms ahead, the bridge measures the offset within 1 ms, the
/// probe's table says so, and the frames' ages on arrival are within the offsets' bounds (and
/// 2 ms) of those of the run without the offset. The latency stage releases a frame 40 ms
/// after its stamp, so the ages alone would not see a stamp left 37 ms ahead; the
/// `camera → bridge` hop would (negative, read as 0), so it is checked too.
#[test]
fn a_camera_hosts_clock_37_ms_ahead_is_measured_and_its_stamps_read_on_this_hosts_clock() {
    let Some(hosts) = hosts("o") else { return };
    let args = ["--seeds", "1", "--method", "paper"];
    let (plain, _) = run(&hosts, "o0", &args, 0, &[]);
    let (skewed, probe) = run(&hosts, "o37", &args, 37_000_000, &[]);
    let offset = |s: &serde_json::Value| -> (f64, f64) {
        let c = &s["clocks"][0];
        assert_eq!(c["host"], "cam", "{s}");
        (
            c["offset_ms"].as_f64().expect("offset"),
            c["bound_ms"].as_f64().expect("bound"),
        )
    };
    let age = |s: &serde_json::Value, which: &str| {
        s["measured_delay"]["paper"][which]
            .as_f64()
            .unwrap_or_else(|| panic!("no measured delay: {s}"))
    };
    let ((o0, b0), (o37, b37)) = (offset(&plain), offset(&skewed));
    let hop = probe["latencies"]
        .as_array()
        .expect("latencies")
        .iter()
        .find(|r| r["what"] == "camera → bridge")
        .and_then(|r| r["p50_us"].as_f64())
        .unwrap_or_else(|| panic!("no bridge hop in the probe: {probe}"));
    eprintln!(
        "offset {o0:+.3} ± {b0:.3} ms and {o37:+.3} ± {b37:.3} ms; age on arrival p50 {:.3} ms and {:.3} ms; frame age min {:.3} ms and {:.3} ms, p50 {:.3} ms and {:.3} ms; camera → bridge p50 {hop:.0} µs with the offset",
        age(&plain, "arrival_ms_p50"),
        age(&skewed, "arrival_ms_p50"),
        age(&plain, "age_ms_min"),
        age(&skewed, "age_ms_min"),
        age(&plain, "age_ms_p50"),
        age(&skewed, "age_ms_p50"),
    );
    assert!(o0.abs() < 1.0, "no offset: {o0} ms");
    assert!((o37 - 37.0).abs() < 1.0, "37 ms offset: {o37} ms");
    // The probe's table says so too.
    let c = &probe["clocks"][0];
    assert_eq!(c["host"], "cam", "{probe}");
    let probed = c["offset_ms"].as_f64().expect("offset");
    assert!((probed - 37.0).abs() < 1.0, "the probe: {probed} ms");
    // The ages taken at the estimator's tick cluster at ~40 or ~60 ms by whether a frame,
    // released 40 ms after capture close to a tick, makes it (youngest 40.69 ms with the
    // offset, 58.11 ms without, in one CI run): no frame may be younger than its 40 ms. The
    // age on arrival (capture → its features published), before that wait, is compared.
    let (min0, min37) = (age(&plain, "age_ms_min"), age(&skewed, "age_ms_min"));
    assert!(
        min0 >= 40.0 && min37 >= 40.0,
        "youngest frame ages {min37} ms with the offset, {min0} ms without"
    );
    let (a0, a37) = (
        age(&plain, "arrival_ms_p50"),
        age(&skewed, "arrival_ms_p50"),
    );
    // Each offset is known within its bound, and a debug build's hops vary by about a ms from
    // run to run (CI saw 41.92 against 42.99 ms, with bounds of 1.04 and 1.14 ms): the ages
    // may differ by the bounds and 2 ms more, far below the 37 ms a stamp read unconverted
    // would add.
    let tolerance = b0 + b37 + 2.0;
    assert!(
        (a37 - a0).abs() < tolerance,
        "ages on arrival p50 {a37} ms with the offset, {a0} ms without (tolerance {tolerance} ms)"
    );
    // A frame crosses the link in no time at all only if its stamp were read 37 ms ahead.
    assert!(hop > 0.0, "camera → bridge p50 {hop} µs with the offset");
}

/// The camera host's uplink narrowed to 20 Mbit/s, with 5 % of its packets lost at random: raw
/// 640 × 480 rgb8 frames at 50 Hz (369 Mbit/s) do not fit (nearly every one is lost, counted as
/// a gap, and the few that cross queue for hundreds of ms, too late to use), JPEG ones at the
/// default quality (~31 KB, 12 Mbit/s) do, with the delay of the retransmitted ones in the
/// link's tail, and paper still servos: the estimator aligns by frame sequence number.
#[test]
fn a_narrow_lossy_link_carries_jpeg_frames_and_not_raw_ones() {
    if Command::new("nft").arg("--version").output().is_err() {
        eprintln!("SKIPPED: nft (nftables) is not installed (scripts/test installs it)");
        return;
    }
    let Some(hosts) = hosts("n") else { return };
    // With namespaces to hand, shaping the link must work.
    hosts
        .limit("20mbit", 5)
        .expect("tc and nftables shape the link");
    let args = [
        "--seeds",
        "3",
        "--method",
        "traditional",
        "--method",
        "paper",
    ];
    let (jpeg, jpeg_probe) = run(&hosts, "nj", &args, 0, &["hosts.cam.frames=\"jpeg\""]);
    let steady = |s: &serde_json::Value, m: &str| {
        s["methods"][m]["steady_rms_mm"]
            .as_f64()
            .unwrap_or(f64::NAN)
    };
    let (paper, traditional) = (steady(&jpeg, "paper"), steady(&jpeg, "traditional"));
    let row = |probe: &serde_json::Value, what: &str| -> serde_json::Value {
        probe["latencies"]
            .as_array()
            .expect("latencies")
            .iter()
            .find(|r| r["what"] == what)
            .cloned()
            .unwrap_or(serde_json::Value::Null)
    };
    let gaps = |probe: &serde_json::Value| -> (u64, u64) {
        let t = probe["topics"]
            .as_array()
            .expect("topics")
            .iter()
            .find(|t| t["topic"] == "uvs/frame")
            .cloned()
            .unwrap_or(serde_json::Value::Null);
        (
            t["samples"].as_u64().unwrap_or(0),
            t["gaps"].as_u64().unwrap_or(0),
        )
    };
    let link = row(&jpeg_probe, "jpeg encode → jpeg decode");
    eprintln!(
        "jpeg over 20 Mbit/s, 5 % loss: paper {paper:.2} mm, traditional {traditional:.1} mm; link p50 {:.0} µs, p99 {:.0} µs; frames (seen, lost) {:?}",
        link["p50_us"].as_f64().unwrap_or(f64::NAN),
        link["p99_us"].as_f64().unwrap_or(f64::NAN),
        gaps(&jpeg_probe)
    );
    // Paper servos over the link: release builds 8.96-9.10 mm; the debug test build 17.3 and
    // 21.6 mm (25 of 599 frames lost, link p99 36 ms); a robot that did not servo stays
    // 500+ mm off, and traditional is 390-2540 mm.
    assert!(
        paper < 35.0,
        "paper over the narrow link, as JPEG: {paper} mm"
    );
    assert!(
        paper < traditional / 5.0,
        "paper {paper} mm, traditional {traditional} mm"
    );
    let (seen, lost) = gaps(&jpeg_probe);
    assert!(
        lost * 20 < seen,
        "JPEG frames lost: {lost} of {}",
        seen + lost
    );
    // Raw frames: a 20th of what the camera sends fits. (Run once: a run without frames has
    // no commands either, which is no timing fault to retry.) So few frames that the robot's
    // start may not complete: then the run fails, saying so (exit status 1).
    let out = tmp("two-hosts-raw");
    let (raw, raw_probe) = run_once_ending(
        &hosts,
        "nr",
        &out,
        &["--seeds", "1", "--method", "paper"],
        0,
        &[],
        &[0, 1],
    );
    if raw["status"] == "failed" {
        let why = raw["reason"].as_str().unwrap_or_default();
        assert!(why.contains("start did not complete"), "{raw}");
    }
    let _ = std::fs::remove_dir_all(&out);
    let ticks = raw["runs"][0]["ticks"].as_u64().unwrap_or(0);
    let (seen, lost) = gaps(&raw_probe);
    let hop = row(&raw_probe, "camera → bridge");
    eprintln!(
        "raw over 20 Mbit/s: {seen} frames crossed in {ticks} ticks ({lost} lost between those); camera → bridge p50 {:.0} µs",
        hop["p50_us"].as_f64().unwrap_or(f64::NAN)
    );
    assert!(ticks >= 90, "the raw run ran: {raw}");
    assert!(
        seen * 5 < ticks,
        "raw frames that crossed: {seen} in {ticks} ticks"
    );
    if let Some(queued) = hop["p50_us"].as_f64() {
        assert!(
            queued > 50_000.0,
            "raw frames queue: camera → bridge p50 {queued} µs"
        );
    }
}
