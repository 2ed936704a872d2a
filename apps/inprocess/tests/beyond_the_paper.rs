//! Beyond the paper: the `tracking` method against the paper's, the Smith predictor's and both
//! floors (`oracle`: true J, undelayed frames; `undelayed`: `tracking` itself at h = 0), on
//! `configs/paper-ring.toml` (20 seeds, direct features, 0.5 px), the figure-eight and the
//! unicycle ring: the thresholds of the issue that asked for it (see README "Beyond the
//! paper").

mod common;

use common::{get, steady, summaries_of};
use uvs_config::Scenario;
use uvs_core::delay::Method;
use uvs_inprocess::run_batch;
use uvs_report::{MethodSummary, method_summaries};

const METHODS: [Method; 4] = [
    Method::Smith,
    Method::Paper,
    Method::Tracking,
    Method::Undelayed,
];

#[test]
fn tracking_is_near_the_floor_at_every_delay_and_never_diverges() {
    // The thresholds: 2.7 / 3.3 / 4.0 mm at h = 2 / 4 / 6, in the steady state: from
    // tick 40, as the robot makes no move before its first frame (h ticks), so at larger h the
    // approach reaches past tick 20 (over ticks 20-99: 1.93 / 3.42 / 26.4 mm). Measured over
    // ticks 40-99: 1.63 / 1.97 / 2.35 (h = 0 / 1 / 3 / 5: 1.38 / 1.53 / 1.76 / 1.99).
    let bound = |h: usize| match h {
        0 | 1 => 2.5,
        2 => 2.7,
        3 => 3.0,
        4 => 3.3,
        5 => 3.7,
        _ => 4.0,
    };
    for h in 0..=6usize {
        let s = summaries_of(
            &METHODS,
            &[&format!("run.delay_ticks={h}"), "metrics.steady_from=40"],
        );
        let (tracking, smith) = (get(&s, Method::Tracking), get(&s, Method::Smith));
        assert_eq!(tracking.diverged_runs, 0, "h = {h}: tracking diverged");
        assert!(
            steady(tracking) <= bound(h),
            "h = {h}: tracking {} mm > {} mm",
            steady(tracking),
            bound(h)
        );
        let ratio = if h >= 2 { 0.5 } else { 0.75 };
        assert!(
            steady(tracking) <= ratio * steady(smith),
            "h = {h}: tracking {} mm vs smith {} mm",
            steady(tracking),
            steady(smith)
        );
        // Its own floor: the same method on undelayed frames, below today's oracle (2.73 mm).
        let floor = steady(get(&s, Method::Undelayed));
        assert!(floor <= 2.2, "undelayed {floor} mm");
        assert!(
            floor <= steady(tracking) + 1e-9,
            "h = {h}: the floor is a floor"
        );
    }
}

fn scenario_summaries(
    name: &str,
    overrides: &[&str],
    methods: &[Method],
) -> Vec<(String, MethodSummary)> {
    let path = format!("{}/../../configs/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let scenario = Scenario::load(std::path::Path::new(&path), &o).expect("valid scenario");
    let records = run_batch(&scenario, methods, false, 2, &|| {}).expect("runs");
    method_summaries(methods, &records)
}

#[test]
fn tracking_is_never_worse_than_smith_by_more_than_five_percent() {
    for (name, overrides) in [
        ("figure-eight", vec!["run.delay_ticks=3"]),
        ("figure-eight", vec!["run.delay_ticks=3", "camera.k1=-0.2"]),
        ("unicycle-ring", vec![]),
        ("unicycle-ring", vec!["run.delay_ticks=4"]),
    ] {
        let s = scenario_summaries(name, &overrides, &METHODS);
        let (tracking, smith) = (get(&s, Method::Tracking), get(&s, Method::Smith));
        assert_eq!(tracking.diverged_runs, 0, "{name} {overrides:?}: diverged");
        assert!(
            steady(tracking) <= 1.05 * steady(smith),
            "{name} {overrides:?}: tracking {} mm vs smith {} mm",
            steady(tracking),
            steady(smith)
        );
    }
}

#[test]
fn on_the_unicycle_ring_at_h_4_tracking_is_within_three_times_the_oracle() {
    // The item 2. Measured: tracking 6.41 mm, oracle 3.12 (2.1 ×).
    let methods = [Method::Tracking, Method::Oracle];
    let s = scenario_summaries("unicycle-ring", &["run.delay_ticks=4"], &methods);
    let (tracking, oracle) = (get(&s, Method::Tracking), get(&s, Method::Oracle));
    assert_eq!(tracking.diverged_runs, 0, "tracking diverged");
    assert!(
        steady(tracking) <= 3.0 * steady(oracle),
        "tracking {} mm vs oracle {} mm",
        steady(tracking),
        steady(oracle)
    );
}

#[test]
fn every_part_of_tracking_is_a_switch_and_the_target_in_the_plane_buys_most() {
    let h4 = "run.delay_ticks=4";
    let all = steady(get(&summaries_of(&METHODS, &[h4]), Method::Tracking));
    for (part, at_least) in [("plane_target", 2.0), ("homography", 1.05), ("remap", 1.05)] {
        let off = format!("compensation.tracking.{part}=false");
        let s = summaries_of(&METHODS, &[h4, &off]);
        let without = steady(get(&s, Method::Tracking));
        assert!(
            without >= at_least * all,
            "without {part}: {without} mm, with: {all} mm"
        );
    }
    // Without the plane target `tracking` is a Smith predictor with a filtered robot image.
    let s = summaries_of(&METHODS, &[h4, "compensation.tracking.plane_target=false"]);
    let (t, smith) = (
        steady(get(&s, Method::Tracking)),
        steady(get(&s, Method::Smith)),
    );
    assert!((t - smith).abs() <= 0.1 * smith, "{t} vs smith {smith}");
}

#[test]
fn tracking_keeps_its_lead_over_a_3x_range_of_gains_and_0_1_to_2_px_of_noise() {
    // The item 3 in lock-step (h = 2, 20 seeds): K over 0.2 … 0.6 and pixel noise
    // over 0.1 … 2 px, with the filters' own noise assumption left at 0.5 px. Measured:
    // K 0.2 / 0.6 → tracking 4.12 / 1.95 mm, smith 9.79 / 5.92; 0.1 / 2 px → 1.19 / 7.59 mm,
    // smith 4.72 / 17.72.
    for set in [
        "controller.gain=0.2",
        "controller.gain=0.6",
        "noise.pixel_sigma_px=0.1",
        "noise.pixel_sigma_px=2.0",
    ] {
        let o: Vec<String> = vec![set.to_string()];
        let scenario = Scenario::from_toml(common::PAPER, &o).expect("valid scenario");
        let methods = [Method::Smith, Method::Tracking];
        let records = run_batch(&scenario, &methods, false, 2, &|| {}).expect("runs");
        let s: Vec<(String, MethodSummary)> = method_summaries(&methods, &records);
        let (tracking, smith) = (get(&s, Method::Tracking), get(&s, Method::Smith));
        assert_eq!(tracking.diverged_runs, 0, "{set}: tracking diverged");
        assert!(
            steady(tracking) <= 0.6 * steady(smith),
            "{set}: tracking {} mm vs smith {} mm",
            steady(tracking),
            steady(smith)
        );
    }
}
