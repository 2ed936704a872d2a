//! `uvs bench wakeup`: one row per core and timer slack, each with one sample per wake-up and
//! consistent figures; bad arguments get one line and status 2. Behaviour only: how late this
//! machine wakes is the bench's to report.

mod common;

use common::{assert_usage_error, bench_json};

#[test]
fn every_core_is_measured_under_both_slacks_with_consistent_figures() {
    let (o, r) = bench_json(
        "wakeup",
        &[
            "bench",
            "wakeup",
            "--duration",
            "0.3",
            "--interval-us",
            "2000",
        ],
    );
    let rows = r["cores"].as_array().expect("cores");
    assert!(!rows.is_empty() && rows.len().is_multiple_of(2), "{rows:?}");
    let half = rows.len() / 2;
    for (i, row) in rows.iter().enumerate() {
        // The default slack's rows first, then 1 ns, the same cores in the same order.
        assert_eq!(row["slack_ns"].is_null(), i < half, "{row}");
        assert_eq!(row["cpu"], rows[i % half]["cpu"]);
        let late = &row["late"];
        let count = late["count"].as_u64().expect("count");
        // 0.3 s at 2 ms: at most 150 wake-ups, and a late one skips the deadlines it missed.
        assert!((1..=150).contains(&count), "{count} wake-ups: {row}");
        let q: Vec<f64> = ["p50_us", "p90_us", "p99_us", "p999_us", "max_us"]
            .iter()
            .map(|k| late[k].as_f64().expect("figure"))
            .collect();
        assert!(q.windows(2).all(|w| w[0] <= w[1]), "{q:?}");
        let (over_200, over_1ms) = (
            row["over_200us"].as_u64().expect("over_200us"),
            row["over_1ms"].as_u64().expect("over_1ms"),
        );
        assert!(over_1ms <= over_200 && over_200 <= count);
        // (The histogram keeps 3 significant digits, so its max may sit a bucket above.)
        assert!(over_200 == 0 || q[4] > 200.0, "{row}");
        assert!(q[4] <= 201.0 || over_200 > 0, "{row}");
    }
    let table = String::from_utf8_lossy(&o.stdout);
    assert_eq!(table.lines().count(), 2 + rows.len(), "{table}");
}

#[test]
fn bad_arguments_get_one_line_and_status_2() {
    for args in [
        ["bench", "wakeup", "--duration", "0"],
        ["bench", "wakeup", "--interval-us", "1"],
    ] {
        assert_usage_error(&args);
    }
}
