//! `uvs bench ipc`: one row per wait and payload (the control included), each from the samples
//! left after warm-up, and ratios that are the quotients of the rows' p50s; bad arguments get
//! one line and status 2. Behaviour only: how fast the transports are is the bench's to report.

mod common;

use common::{assert_usage_error, bench_json};

#[test]
fn every_wait_and_payload_is_measured_and_the_ratios_are_their_quotients() {
    // uvs-bus only (its receiver is a separate process), one round, 150 samples: 100 kept after
    // warm-up when none is lost (a fresh-clone CI run of 60 lost more than 10 of one row, which
    // then kept none).
    let (o, r) = bench_json(
        "ipcbench",
        &[
            "bench",
            "ipc",
            "--only",
            "uvs-bus",
            "--rounds",
            "1",
            "--samples",
            "150",
        ],
    );
    let rows = r["rows"].as_array().expect("rows");
    // block, then spin; each 64 B, 640×480, 1920×1080×3, then 64 B after a frame's writes.
    let payloads = [
        (64, 0),
        (640 * 480, 0),
        (1920 * 1080 * 3, 0),
        (64, 1920 * 1080 * 3),
    ];
    assert_eq!(rows.len(), 2 * payloads.len(), "{rows:?}");
    let p50 = |wait: &str, p: (u64, u64)| -> f64 {
        let row = rows
            .iter()
            .find(|r| r["wait"] == wait && r["bytes"] == p.0 && r["written_elsewhere"] == p.1)
            .unwrap_or_else(|| panic!("no row for {wait} {p:?}: {rows:?}"));
        assert_eq!(row["transport"], "uvs-bus");
        // iceoryx2 may drop the first samples sent while the connection is set up, more on a
        // busy machine (a CI run beside other builds kept 4 of 10: 6 lost), so only some are
        // asserted, never more than were sent after warm-up.
        let n = row["samples"].as_u64().expect("samples");
        assert!((1..=100).contains(&n), "{n} samples kept: {row}");
        let (a, b) = (
            row["p50_us"].as_f64().expect("p50"),
            row["p99_us"].as_f64().expect("p99"),
        );
        assert!(0.0 < a && a <= b, "{row}");
        a
    };
    let ratios = r["ratios"].as_array().expect("ratios");
    let ratio = |what: &str| -> f64 {
        let x = ratios
            .iter()
            .find(|x| x["what"] == what)
            .unwrap_or_else(|| panic!("no ratio {what}: {ratios:?}"));
        // One round: its median, least and largest are that round's ratio.
        assert_eq!(x["median"], x["min"]);
        assert_eq!(x["median"], x["max"]);
        x["median"].as_f64().expect("ratio")
    };
    for wait in ["block", "spin"] {
        for p in payloads {
            p50(wait, p);
        }
        let frame = p50(wait, payloads[2]);
        let want = frame / p50(wait, payloads[0]);
        let got = ratio(&format!("uvs-bus 1920x1080x3 / 64 B, {wait}"));
        assert!((got - want).abs() <= 1e-9 * want, "{got} vs {want}");
        let want = frame / p50(wait, payloads[3]);
        let got = ratio(&format!(
            "uvs-bus 1920x1080x3 / 64 B after 1920x1080x3, {wait}"
        ));
        assert!((got - want).abs() <= 1e-9 * want, "{got} vs {want}");
    }
    // No ratio against a transport that was not measured.
    assert!(
        ratios
            .iter()
            .all(|x| !x["what"].as_str().expect("what").contains("iceoryx2")),
        "{ratios:?}"
    );
    let table = String::from_utf8_lossy(&o.stdout);
    assert_eq!(table.lines().count(), 2 + 2 + 1 + ratios.len(), "{table}");
}

#[test]
fn bad_arguments_get_one_line_and_status_2() {
    for args in [
        ["bench", "ipc", "--rounds", "0"],
        ["bench", "ipc", "--samples", "20"],
        ["bench", "ipc", "--only", "pigeon"],
    ] {
        assert_usage_error(&args);
    }
}

/// `uvs bench bridge` hands its arguments to `uvs-bridge-bench` (or, where that is not built,
/// says so) and exits with its status: a bad argument is one line and status 2.
#[test]
fn the_bridge_bench_is_run_beside_uvs_and_refuses_bad_arguments() {
    assert_usage_error(&["bench", "bridge", "--samples", "3"]);
}

/// `uvs bench ros2` likewise, with `uvs-robot-ros2-bench`.
#[test]
fn the_ros2_bench_is_run_beside_uvs_and_refuses_bad_arguments() {
    assert_usage_error(&["bench", "ros2", "--samples", "3"]);
    assert_usage_error(&["bench", "ros2", "--pace-ms", "0"]);
}
