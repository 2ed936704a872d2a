//! Run records of uvs and the files made from them: this crate owns every output format.
//!
//! * [`StepRow`]: one row of `steps.csv` per (seed, method, step);
//! * [`write_steps_csv`]: the CSV, formatted deterministically (shortest round-trip floats), so
//!   the same runs give byte-identical files;
//! * [`MethodSummary`] and [`summarize_methods`]: medians over seeds for `summary.json`;
//! * [`plot`]: the trajectory and error figures (SVG, plotters);
//! * [`record`]: a finished run ([`RunRecord`]) and [`record_step`], which turns a step's
//!   samples into its `steps.csv` row for `uvs sim` and the pipeline's recorder alike;
//! * [`files`]: the files a run or a sweep writes ([`write_sim`], [`write_sweep`]);
//! * [`outcome`]: how a batch ended (status, reason, gaps, faults and recovery).

pub mod files;
pub mod outcome;
pub mod plot;
pub mod record;
pub mod steps;
pub mod summary;

pub use files::{
    ReportError, SweepRow, delay_table, measured_delays, method_summaries, write_sim, write_sweep,
};
pub use outcome::{BatchOutcome, BatchStatus, ClockRecord, FaultRecord, Gaps, recovered_tick};
pub use record::{FrameDelay, RunRecord, StartRecord, StepInputs, record_step};
pub use steps::{STEPS_HEADER, StepRow, write_steps_csv};
pub use summary::{
    FrameDelaySummary, MethodSummary, cell, median_ms, summarize_frame_delays, summarize_methods,
    summarize_runs, summary_table,
};

#[cfg(test)]
mod tests {
    use super::*;
    use uvs_core::metrics::RunSummary;

    #[test]
    fn frame_delays_summarise_lags_and_ages() {
        assert_eq!(summarize_frame_delays([]), None);
        // 100 frames: lag 2 except one of 3; ages 1..=100 ms.
        let d =
            summarize_frame_delays((1..=100u64).map(|i| (2 + i64::from(i == 50), i * 1_000_000)))
                .expect("frames");
        assert_eq!(d.frames, 100);
        assert!((d.lag_ticks_mean - 2.01).abs() < 1e-12);
        assert_eq!((d.lag_ticks_min, d.lag_ticks_max), (2, 3));
        assert_eq!((d.age_ms_min, d.age_ms_p50), (1.0, 50.0));
        assert_eq!(d.age_ms_p99, 99.0);
        assert_eq!(d.age_ms_max, 100.0);
        assert!((d.age_ms_mean - 50.5).abs() < 1e-12);
        // The age on arrival is set by the caller: the lower median, in ms.
        assert_eq!(d.arrival_ms_p50, None);
        assert_eq!(median_ms([]), None);
        assert_eq!(median_ms([3_000_000, 1_000_000, 2_000_000]), Some(2.0));
        assert_eq!(
            median_ms([4_000_000, 1_000_000, 2_000_000, 3_000_000]),
            Some(2.0)
        );
    }

    fn run(rms: f64, reach: Option<usize>, diverged: bool) -> RunSummary {
        RunSummary {
            reach_step: reach,
            peak_after_reach_mm: reach.map(|_| 20.0),
            settle_step: None,
            steady_rms_mm: rms,
            steady_rms_px: rms / 2.0,
            jacobian_rel_err_median: 0.1,
            diverged,
        }
    }

    #[test]
    fn medians_count_missing_values_as_infinite() {
        let runs = [
            run(1.0, Some(8), false),
            run(3.0, None, false),
            run(f64::NAN, None, true),
        ];
        let s = summarize_runs(&runs);
        assert_eq!(s.steady_rms_mm, Some(3.0));
        assert_eq!(s.reach_step, None, "two of three never reached");
        assert_eq!(s.settle_step, None);
        assert_eq!(s.diverged_runs, 1);
        assert_eq!(s.runs, 3);
    }

    #[test]
    fn csv_rows_are_deterministic_and_complete() {
        let row = StepRow {
            seed: 1,
            method: "paper",
            step: 3,
            frame_seq: Some(1),
            robot: [0.1, 2.0],
            target: [3.0, 4.0],
            robot_px: Some([1.5, 2.5]),
            target_px: None,
            observed_robot_px: None,
            observed_target_px: None,
            predicted_robot_px: Some([0.0, 0.0]),
            predicted_target_px: Some([1.0, 1.0]),
            jacobian: Some([0.5, 0.0, 0.0, -0.5]),
            true_jacobian: None,
            command: Some([1.0, f64::NAN]),
            executed: None,
            execution: "down",
            image_err_px: 1.0,
            workspace_err_mm: 2.0,
            jacobian_rel_err: 0.25,
        };
        let mut out = Vec::new();
        write_steps_csv(&mut out, [&row]).unwrap();
        let text = String::from_utf8(out).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        let header_fields = lines[0].split(',').count();
        assert_eq!(lines[1].split(',').count(), header_fields);
        assert!(lines[1].starts_with("1,paper,3,1,0.1,2,3,4,1.5,2.5,,,"));
        assert!(lines[1].ends_with(",1,,,,down,1,2,0.25"));
        // A gap: no estimate, no command.
        let gap = StepRow {
            frame_seq: None,
            predicted_robot_px: None,
            predicted_target_px: None,
            jacobian: None,
            command: None,
            ..row
        };
        let mut out = Vec::new();
        write_steps_csv(&mut out, [&gap]).unwrap();
        let text = String::from_utf8(out).unwrap();
        let line = text.lines().nth(1).unwrap();
        assert_eq!(line.split(',').count(), header_fields);
        assert!(
            line.starts_with("1,paper,3,,0.1,2,3,4,1.5,2.5,,,,,,,,,,,,,,,,,,,,,,,down,1,2,0.25"),
            "{line}"
        );
    }

    #[test]
    fn a_negative_frame_lag_is_reported_as_measured() {
        let d = summarize_frame_delays([(-1, 1_000_000), (2, 2_000_000)]).expect("frames");
        assert_eq!((d.lag_ticks_min, d.lag_ticks_max), (-1, 2));
        assert_eq!(d.lag_ticks_mean, 0.5);
    }
}
