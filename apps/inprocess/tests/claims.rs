//! README's claims about the science, at the tolerances README states them (`configs/paper-ring.toml`,
//! 20 seeds, direct features with 0.5 px of pixel noise): the paper's point, the estimators end
//! to end, the delay sweep's orderings (`aligned` vs `traditional`, `paper` vs `smith`, the
//! oracle as the floor) and the ablation. The figures quoted beside each bound are README's;
//! a change to the science that moves them past the bound fails here (and any change at all
//! fails the golden test).

mod common;

use common::{get, jerr, steady, summaries, summaries_of};
use uvs_core::delay::Method;

/// "paper … 6.85 mm against traditional's 259 mm (7 of 20 traditional runs diverge) … the
/// traditional Jacobian error is 0.859, 9.4 × paper's 0.091", reach 15, 2.5 × the oracle; the
/// issue's bound: paper at most 0.4 × traditional, reached within 15 steps.
#[test]
fn the_papers_point_as_readme_states_it() {
    let s = summaries(&[]);
    let (paper, trad, oracle) = (
        get(&s, Method::Paper),
        get(&s, Method::Traditional),
        get(&s, Method::Oracle),
    );
    assert!(
        steady(paper) / steady(trad) <= 0.05,
        "paper / traditional: README 0.026"
    );
    assert!(
        trad.diverged_runs >= 5,
        "traditional diverged {}/20: README 7/20",
        trad.diverged_runs
    );
    assert_eq!(paper.diverged_runs, 0);
    assert!(
        jerr(trad) >= 8.0 * jerr(paper),
        "J error {} vs {}: README 9.4×",
        jerr(trad),
        jerr(paper)
    );
    assert!(
        jerr(paper) <= 0.12,
        "paper J error {}: README 0.091",
        jerr(paper)
    );
    assert!(
        paper.reach_step.expect("reaches") <= 15.0,
        "README: 15 steps"
    );
    let above = steady(paper) / steady(oracle);
    assert!(
        (2.0..=3.0).contains(&above),
        "paper / oracle {above}: README 2.5"
    );
}

/// The variations table: every base estimator end to end, and the gains, with paper never
/// diverging and paper / traditional at most twice README's ratio.
#[test]
fn every_base_estimator_and_gain_keeps_the_advantage() {
    for (overrides, readme_ratio) in [
        (&["estimator.kind=\"kalman\""][..], 0.0024),
        (&["estimator.kind=\"broyden\""][..], 0.014),
        (&["controller.gain=0.2"][..], 0.111),
        (&["controller.gain=0.3"][..], 0.040),
        (&["camera.k1=-0.2"][..], 0.0185),
    ] {
        let s = summaries(overrides);
        let (paper, trad, smith) = (
            get(&s, Method::Paper),
            get(&s, Method::Traditional),
            get(&s, Method::Smith),
        );
        assert_eq!(paper.diverged_runs, 0, "{overrides:?}: paper diverged");
        assert_eq!(smith.diverged_runs, 0, "{overrides:?}: smith diverged");
        let ratio = steady(paper) / steady(trad);
        assert!(
            ratio <= 2.0 * readme_ratio,
            "{overrides:?}: paper / traditional {ratio}, README {readme_ratio}"
        );
    }
}

/// The delay sweep, h = 0 … 6: at h = 0 every method coincides; paper and aligned never
/// diverge; aligned beats traditional and cuts its Jacobian error to ~0.05 (README: from ~0.9);
/// on direct features paper is 10–13 % worse than smith at h ≥ 2 (the fit extrapolates noisy
/// estimates); the oracle is the floor; paper sits 1.1 ×, 2.5 ×, 4.8 ×, 12.1 × above it at
/// h = 0, 2, 4, 6 (from h = 4 on the start, which waits for the first frame, reaches into the
/// window from tick 20).
#[test]
fn the_delay_sweep_keeps_readmes_orderings() {
    for h in 0..=6u32 {
        let s = summaries(&[&format!("run.delay_ticks={h}")]);
        let m = |x| get(&s, x);
        let (trad, aligned, smith, paper, oracle) = (
            m(Method::Traditional),
            m(Method::Aligned),
            m(Method::Smith),
            m(Method::Paper),
            m(Method::Oracle),
        );
        assert_eq!(paper.diverged_runs, 0, "h = {h}: paper diverged");
        assert_eq!(aligned.diverged_runs, 0, "h = {h}: aligned diverged");
        for x in [trad, aligned, smith, paper] {
            assert!(
                steady(oracle) <= steady(x),
                "h = {h}: the oracle is the floor"
            );
        }
        if h == 0 {
            for x in [aligned, smith, paper] {
                let d = (steady(x) - steady(trad)).abs() / steady(trad);
                assert!(
                    d <= 0.02,
                    "h = 0: all coincide (README 2.97 mm), off by {d}"
                );
            }
            continue;
        }
        assert!(
            steady(aligned) < steady(trad),
            "h = {h}: aligned < traditional"
        );
        // Over ticks 20-99, which at h = 6 take in the start (no move before the first frame).
        assert!(
            jerr(aligned) <= 0.10,
            "h = {h}: aligned J error {}",
            jerr(aligned)
        );
        if h >= 2 {
            assert!(
                jerr(trad) >= 0.5,
                "h = {h}: traditional J error {}",
                jerr(trad)
            );
            let r = steady(paper) / steady(smith);
            assert!(
                (1.0..=1.25).contains(&r),
                "h = {h}: paper / smith {r}: README 1.10–1.16"
            );
        }
        let above = steady(paper) / steady(oracle);
        // Over ticks 20-99: from h = 4 on the start (no move before the first frame) is in it.
        let readme = [1.1, 1.66, 2.5, 3.6, 4.8, 7.25, 12.1][h as usize];
        assert!(
            above <= 1.2 * readme,
            "h = {h}: paper / oracle {above}, README {readme}"
        );
    }
}

/// The ablation on rendered frames (centroid noise ≈ 0.03 px): "the fit … lowers the error a
/// further 9–11 %": paper / smith in [0.80, 0.97] at h = 2 and 4 (README 0.915, 0.89); its
/// overshoot after reaching is no lower than smith's (8.4 against 7.1 mm at h = 2), at most
/// 1.5 × it.
#[test]
fn on_rendered_frames_the_fit_pays() {
    for h in [2, 4] {
        let s = summaries_of(
            &[Method::Smith, Method::Paper],
            &["run.features=\"image\"", &format!("run.delay_ticks={h}")],
        );
        let (smith, paper) = (get(&s, Method::Smith), get(&s, Method::Paper));
        assert_eq!(paper.diverged_runs, 0, "h = {h}");
        let r = steady(paper) / steady(smith);
        assert!(
            (0.80..=0.97).contains(&r),
            "h = {h}: paper / smith {r}: README 0.89–0.915"
        );
        if h == 2 {
            let (pp, ps) = (
                paper.peak_after_reach_mm.expect("paper reaches"),
                smith.peak_after_reach_mm.expect("smith reaches"),
            );
            assert!(
                pp <= 1.5 * ps,
                "peak after reach: paper {pp} mm, smith {ps} mm"
            );
        }
    }
}

/// Markers found by colour (the HSV ranges of `configs/colour-markers.toml`): the paper's
/// method servos on them as on the channel markers (README: 3.4 mm against 4.3 mm at h = 2,
/// 20 seeds), and far better than the traditional one.
#[test]
fn markers_found_by_colour_servo_as_the_channel_markers_do() {
    let s = summaries_of(
        &[Method::Traditional, Method::Paper],
        &[
            "run.features=\"image\"",
            "features.robot={color={kind=\"hsv\",hue_deg=[300,75],saturation=[0.35,1.0],value=[0.35,1.0]}}",
            "features.target={color={kind=\"hsv\",hue_deg=[45,180],saturation=[0.35,1.0],value=[0.35,1.0]}}",
        ],
    );
    let (trad, paper) = (get(&s, Method::Traditional), get(&s, Method::Paper));
    assert_eq!(paper.diverged_runs, 0);
    assert!(steady(paper) < 20.0, "paper {} mm", steady(paper));
    assert!(
        steady(paper) < steady(trad) / 5.0,
        "paper {} mm, traditional {} mm",
        steady(paper),
        steady(trad)
    );
}
