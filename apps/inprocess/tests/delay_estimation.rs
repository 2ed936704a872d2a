//! Frame ages estimated when frames carry no usable stamp: `camera.sequence = "scrambled"`
//! (or `"constant"`) numbers every frame uselessly, and `compensation.alignment =
//! "estimated"` finds each frame's age from the image motion and the odometry. On
//! `configs/paper-ring.toml` (20 seeds), for the thresholds: the ages lock within
//! h + 3 ticks of the first motion (median), a delay that changes from 2 to 4 mid-run is
//! locked again within 10 ticks of its first frame (p90), and the steady error stays within
//! 10 % of the same run aligned by honest sequence numbers, with no run diverged.
//!
//! `cargo test -p uvs-inprocess --test delay_estimation -- --nocapture` prints README's table.

mod common;

use common::{PAPER, get, steady, summaries_of};
use uvs_config::Scenario;
use uvs_core::delay::{Method, Phase};
use uvs_inprocess::run_lockstep_traced;

const ESTIMATED: [&str; 2] = [
    "camera.sequence=scrambled",
    "compensation.alignment=estimated",
];

/// One run's frames as (tick, tick it was captured at, capture tick the estimator gave it),
/// and the tick of its first motion.
struct Ages {
    frames: Vec<(u64, u64, Option<u64>)>,
    first_motion: u64,
}

fn ages(overrides: &[String], method: Method, seed: u64) -> Ages {
    let scenario = Scenario::from_toml(PAPER, overrides).expect("valid scenario");
    let mut frames = Vec::new();
    let mut first_motion = None;
    run_lockstep_traced(&scenario, method, seed, false, &mut |t| {
        if let Some(c) = t.captured {
            frames.push((t.tick, c, t.estimate.frame_seq));
        }
        let moves = matches!(t.estimate.phase, Phase::Explore(_)) || t.command.norm() > 0.0;
        if moves && first_motion.is_none() {
            first_motion = Some(t.tick);
        }
    })
    .expect("runs");
    Ages {
        frames,
        first_motion: first_motion.expect("the robot moved"),
    }
}

impl Ages {
    /// Ticks from `from` to the first tick with a frame from which every frame up to `until`
    /// was given its true capture tick (`None`: never).
    fn lock(&self, from: u64, until: u64) -> Option<u64> {
        let window: Vec<_> = self
            .frames
            .iter()
            .filter(|(t, ..)| (from..until).contains(t))
            .collect();
        let last_wrong = window.iter().rposition(|(_, c, e)| *e != Some(*c));
        let first_right = match last_wrong {
            None => window.first(),
            Some(i) => window.get(i + 1),
        }?;
        Some(first_right.0 - from)
    }
}

fn median(v: &mut [u64]) -> u64 {
    v.sort_unstable();
    v[v.len() / 2]
}

fn p90(v: &mut [u64]) -> u64 {
    v.sort_unstable();
    v[(v.len() * 9).div_ceil(10) - 1]
}

fn overrides(extra: &[&str]) -> Vec<String> {
    ESTIMATED
        .iter()
        .chain(extra)
        .map(|s| s.to_string())
        .collect()
}

#[test]
fn ages_lock_within_h_plus_3_ticks_and_the_error_is_that_of_honest_numbers() {
    let methods = [Method::Smith, Method::Paper, Method::Tracking];
    println!("| h | method | lock median / p90 / max (ticks) | steady RMS, sequence | estimated |");
    println!("|---|---|---|---|---|");
    for h in [2u64, 4, 6] {
        // The steady state from tick 40: the robot makes no move before its first frame, so at
        // h = 4 and 6 the approach, a frame longer where the ages lock, reaches past tick 20.
        let delay = format!("run.delay_ticks={h}");
        let from = "metrics.steady_from=40";
        let honest = summaries_of(&methods, &[&delay, from]);
        let o = overrides(&[&delay, from]);
        let estimated = summaries_of(&methods, &o.iter().map(String::as_str).collect::<Vec<_>>());
        for m in methods {
            let mut locks: Vec<u64> = (1..=20)
                .map(|seed| {
                    let a = ages(&o, m, seed);
                    a.lock(a.first_motion, u64::MAX)
                        .unwrap_or_else(|| panic!("h = {h}, {m}, seed {seed}: never locked"))
                })
                .collect();
            let (med, p, max) = (
                median(&mut locks),
                p90(&mut locks),
                *locks.iter().max().unwrap(),
            );
            let (s, e) = (get(&honest, m), get(&estimated, m));
            println!(
                "| {h} | {m} | {med} / {p} / {max} | {:.2} | {:.2} |",
                steady(s),
                steady(e)
            );
            assert!(
                med <= h + 3,
                "h = {h}, {m}: median lock {med} ticks > h + 3"
            );
            assert_eq!(e.diverged_runs, 0, "h = {h}, {m}: a run diverged");
            assert!(
                steady(e) <= 1.1 * steady(s),
                "h = {h}, {m}: {} mm estimated vs {} mm with sequence numbers",
                steady(e),
                steady(s)
            );
        }
    }
}

#[test]
fn a_delay_that_changes_from_2_to_4_is_followed_within_10_ticks() {
    // At tick 50 the delay becomes 4: ticks 50 and 51 bring no frame (they would repeat 46
    // and 47), and the frame of tick 48 arrives at tick 52, the first of the new delay.
    let change = [
        "run.delay_ticks=2",
        "run.delay_changes=[{ tick = 50, delay_ticks = 4 }]",
    ];
    let first_new = 52;
    for numbering in ["scrambled", "constant"] {
        let seq = format!("camera.sequence={numbering}");
        let o: Vec<String> = ["compensation.alignment=estimated", &seq]
            .into_iter()
            .chain(change)
            .map(String::from)
            .collect();
        let mut relocks: Vec<u64> = (1..=20)
            .map(|seed| {
                let a = ages(&o, Method::Tracking, seed);
                assert!(
                    a.frames.iter().any(|&(t, c, _)| t == first_new && c == 48),
                    "the delay changed as configured"
                );
                a.lock(first_new, u64::MAX)
                    .unwrap_or_else(|| panic!("seed {seed}: never locked again"))
            })
            .collect();
        let p = p90(&mut relocks);
        println!(
            "{numbering}: 2 → 4 at tick 50, locked again after median {} / p90 {p} ticks",
            median(&mut relocks)
        );
        assert!(p <= 10, "{numbering}: p90 re-lock {p} ticks > 10");
    }
    // Against the same change with honest numbers, and against assuming the first delay.
    let honest: Vec<&str> = change.to_vec();
    let s = summaries_of(&[Method::Tracking], &honest);
    let o = overrides(&change);
    let e = summaries_of(
        &[Method::Tracking],
        &o.iter().map(String::as_str).collect::<Vec<_>>(),
    );
    let (s, e) = (get(&s, Method::Tracking), get(&e, Method::Tracking));
    println!(
        "2 → 4: steady RMS {:.2} mm with sequence numbers, {:.2} estimated",
        steady(s),
        steady(e)
    );
    assert_eq!(e.diverged_runs, 0);
    assert!(
        steady(e) <= 1.1 * steady(s),
        "{} vs {}",
        steady(e),
        steady(s)
    );
}
