//! One scenario in physical units at any rate: `configs/paper-ring-realtime.toml` states its
//! speeds in mm/s, its gain as a time constant, its delay and windows in seconds, so that
//! `pipeline.period_ms` = 20, 10 or 1 is the same physical motion at 50 Hz, 100 Hz or 1 kHz.
//! Lock-step, 20 seeds: every rate servos, and each method's steady error stays within 1.5× of
//! itself at the other rates, but for the oracle and `tracking`, which gain from a faster loop
//! (README "Rates" has the table and the real-time runs).

use uvs_config::Scenario;
use uvs_core::delay::Method;
use uvs_inprocess::run_batch;
use uvs_report::method_summaries;

const METHODS: [Method; 4] = [
    Method::Smith,
    Method::Paper,
    Method::Tracking,
    Method::Oracle,
];

#[test]
fn the_same_physical_scenario_servos_alike_at_20_10_and_1_ms() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/paper-ring-realtime.toml"
    );
    let mut steady: Vec<(f64, Vec<f64>)> = Vec::new();
    for period in [20.0, 10.0, 1.0] {
        let overrides = [
            format!("pipeline.period_ms={period}"),
            "run.seeds=20".to_owned(),
        ];
        let s = Scenario::load(path.as_ref(), &overrides).expect("valid scenario");
        // The same 2 s, 40 ms delay and 0.2 s target window in ticks of this period.
        let ticks = (1000.0 / period) as u64;
        assert_eq!(s.run.steps, 2 * ticks);
        assert_eq!(s.run.delay_ticks as u64, ticks / 25);
        let records = run_batch(&s, &METHODS, false, 2, &|| {}).expect("runs");
        let summaries = method_summaries(&METHODS, &records);
        let mut row = Vec::new();
        for (name, m) in &summaries {
            assert_eq!(m.diverged_runs, 0, "{period} ms: {name} diverged");
            let rms = m.steady_rms_mm.unwrap_or(f64::INFINITY);
            eprintln!("{period} ms: {name} {rms:.2} mm");
            // Servoing: the robot follows the target within a few mm (15 mm a tick of 20 ms
            // moves it; standing still leaves hundreds).
            assert!(rms < 10.0, "{period} ms: {name} {rms} mm");
            row.push(rms);
        }
        steady.push((period, row));
    }
    // Measured (mm, smith / paper / tracking / oracle): 20 ms 6.00 / 6.34 / 2.36 / 2.73,
    // 10 ms 5.57 / 6.04 / 2.05 / 2.36, 1 ms 4.83 / 6.07 / 1.32 / 1.65. The oracle, undelayed,
    // gains from a faster loop as any sampled loop does: it is held to servoing only. So does
    // `tracking`, whose motion models are stated in seconds and whose estimate is near the
    // oracle's: a faster rate must not cost it more than 1.5×, and its distance from the
    // oracle (0.86 / 0.87 / 0.80 ×) stays within 1.5× at every rate. (With its models' noise
    // per tick, as before they had a physical spelling, it was 2.36 / 2.42 / 2.80 mm.)
    let at = |i: usize| -> Vec<f64> { steady.iter().map(|(_, row)| row[i]).collect() };
    let spread = |all: &[f64]| {
        let (lo, hi) = all.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), x| {
            (lo.min(*x), hi.max(*x))
        });
        hi / lo
    };
    let oracle = METHODS.iter().position(|m| *m == Method::Oracle).unwrap();
    for (i, method) in METHODS.iter().enumerate() {
        let all = at(i);
        match method {
            Method::Oracle => {}
            Method::Tracking => {
                assert!(
                    all.iter().all(|x| *x <= 1.5 * all[0]),
                    "{method}: steady {all:?} mm at 20 / 10 / 1 ms, beyond 1.5x of 20 ms"
                );
                let to_oracle: Vec<f64> = all.iter().zip(at(oracle)).map(|(t, o)| t / o).collect();
                assert!(
                    spread(&to_oracle) <= 1.5,
                    "{method}: {to_oracle:?} x the oracle at 20 / 10 / 1 ms, beyond 1.5x"
                );
            }
            _ => assert!(
                spread(&all) <= 1.5,
                "{method}: steady {all:?} mm at 20 / 10 / 1 ms, beyond 1.5x of each other"
            ),
        }
    }
}
