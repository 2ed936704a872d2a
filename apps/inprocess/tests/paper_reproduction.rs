//! The paper's result, reproduced on `configs/paper-ring.toml` with direct features (0.5 px
//! pixel noise, 20 seeds): the thresholds of the science issue, as assertions.

mod common;

use common::{get, steady, summaries};
use uvs_config::Scenario;
use uvs_core::delay::Method;
use uvs_inprocess::run_batch;
use uvs_report::method_summaries;

#[test]
fn paper_beats_traditional_at_the_papers_point() {
    let s = summaries(&["run.features=\"direct\""]);
    let (paper, trad) = (get(&s, Method::Paper), get(&s, Method::Traditional));
    let reach = paper.reach_step.expect("paper reaches the target");
    assert!(reach <= 15.0, "paper reach_step {reach}");
    assert_eq!(paper.diverged_runs, 0);
    assert!(
        steady(paper) <= 0.4 * steady(trad),
        "paper {} mm vs traditional {} mm",
        steady(paper),
        steady(trad)
    );
    let (jp, jt) = (
        paper.jacobian_rel_err_median.expect("finite"),
        trad.jacobian_rel_err_median.unwrap_or(f64::INFINITY),
    );
    assert!(
        jt >= 3.0 * jp,
        "Jacobian error: traditional {jt}, paper {jp}"
    );
    // The oracle is the floor.
    assert!(steady(get(&s, Method::Oracle)) <= steady(paper));
}

#[test]
fn the_advantage_holds_over_controller_gains_and_with_distortion() {
    for o in [
        "controller.gain=0.2",
        "controller.gain=0.3",
        "controller.gain=0.5",
        "camera.k1=-0.2",
    ] {
        let s = summaries(&[o]);
        let (paper, trad) = (get(&s, Method::Paper), get(&s, Method::Traditional));
        assert_eq!(paper.diverged_runs, 0, "{o}: paper diverged");
        assert!(
            steady(paper) <= 0.5 * steady(trad),
            "{o}: paper {} mm vs traditional {} mm",
            steady(paper),
            steady(trad)
        );
    }
}

#[test]
fn the_delay_sweep_behaves_as_the_paper_says() {
    let mut ratios = Vec::new();
    for h in 0..=6 {
        let s = summaries(&[&format!("run.delay_ticks={h}")]);
        let (paper, trad) = (get(&s, Method::Paper), get(&s, Method::Traditional));
        if h == 0 {
            let (p, t) = (steady(paper), steady(trad));
            assert!(
                (p - t).abs() <= 0.1 * t,
                "h = 0: paper {p} vs traditional {t}"
            );
        }
        if h <= 4 {
            assert_eq!(paper.diverged_runs, 0, "paper diverged at h = {h}");
        }
        ratios.push((steady(trad) / steady(paper), trad.diverged_runs));
    }
    // Traditional's disadvantage grows with the delay (or it diverges ever more often).
    for w in ratios.windows(2).take(3) {
        let ((r0, d0), (r1, d1)) = (w[0], w[1]);
        assert!(r1 > r0 || d1 > d0, "ratios {ratios:?}");
    }
}

/// Beyond the paper: a differential-drive robot on the ring and a figure-eight target.
#[test]
fn the_advantage_holds_for_a_unicycle_and_a_figure_eight() {
    for name in ["unicycle-ring", "figure-eight"] {
        let path = format!("{}/../../configs/{name}.toml", env!("CARGO_MANIFEST_DIR"));
        let scenario = Scenario::load(std::path::Path::new(&path), &[]).expect("valid scenario");
        let records = run_batch(&scenario, &Method::ALL, false, 2, &|| {}).expect("runs");
        let s = method_summaries(&Method::ALL, &records);
        let (paper, trad) = (get(&s, Method::Paper), get(&s, Method::Traditional));
        assert_eq!(paper.diverged_runs, 0, "{name}: paper diverged");
        assert!(paper.reach_step.is_some(), "{name}: paper never reached");
        assert!(
            steady(paper) <= 0.5 * steady(trad),
            "{name}: paper {} mm vs traditional {} mm",
            steady(paper),
            steady(trad)
        );
    }
}
