//! Degenerate runs produce no NaN anywhere: a robot that does not move, a singular initial
//! Jacobian, a camera that loses the robot, and rendered frames.

use uvs_config::Scenario;
use uvs_core::delay::Method;
use uvs_inprocess::run_lockstep;
use uvs_report::StepRow;

const PAPER: &str = include_str!("../../../configs/paper-ring.toml");

fn rows(overrides: &[&str], method: Method) -> Vec<StepRow> {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let scenario = Scenario::from_toml(PAPER, &o).expect("valid scenario");
    run_lockstep(&scenario, method, 1, true).expect("runs").rows
}

fn assert_finite(rows: &[StepRow], what: &str) {
    for r in rows {
        let mut values = vec![r.image_err_px, r.workspace_err_mm, r.jacobian_rel_err];
        values.extend(r.robot.iter().chain(&r.target));
        // In-process, every tick has its estimate and command, and executes the command.
        let (Some(cmd), Some(robot), Some(target), Some(j)) = (
            r.command,
            r.predicted_robot_px,
            r.predicted_target_px,
            r.jacobian,
        ) else {
            panic!("{what}: step {} lacks its estimate or command", r.step);
        };
        assert_eq!((r.executed, r.execution), (Some(cmd), "fresh"));
        values.extend(cmd.iter().chain(&robot).chain(&target).chain(&j));
        values.extend(r.observed_robot_px.into_iter().flatten());
        values.extend(r.true_jacobian.into_iter().flatten());
        assert!(
            values.iter().all(|v| v.is_finite()),
            "{what}: step {} has {values:?}",
            r.step
        );
    }
}

#[test]
fn a_robot_that_does_not_move_yields_no_nan() {
    for m in Method::ALL {
        let r = rows(&["controller.max_step_mm=1e-9"], m);
        assert_finite(&r, &format!("{m}, immobile robot"));
        let moved = (r[99].robot[0] - r[0].robot[0]).abs() + (r[99].robot[1] - r[0].robot[1]).abs();
        assert!(moved < 1e-6, "{m} moved {moved} mm");
    }
}

#[test]
fn a_singular_jacobian_yields_no_nan() {
    for m in Method::ALL {
        for guess in ["[[0.0,0.0],[0.0,0.0]]", "[[0.4,0.8],[0.2,0.4]]"] {
            let init = format!("estimator.init={{kind=\"guess\",jacobian={guess}}}");
            let r = rows(&[&init], m);
            assert_finite(&r, &format!("{m}, guess {guess}"));
        }
    }
}

#[test]
fn losing_the_robot_from_view_yields_no_nan() {
    // The robot starts far outside the image: features report "not found".
    for m in [Method::Traditional, Method::Paper] {
        let r = rows(&["robot.start=[5000.0,0.0]"], m);
        assert!(r.iter().all(|row| row.observed_robot_px.is_none()));
        for row in &r {
            assert!(row.command.is_some_and(|c| c.iter().all(|v| v.is_finite())));
            assert!(
                row.jacobian
                    .is_some_and(|j| j.iter().all(|v| v.is_finite()))
            );
        }
    }
}

#[test]
fn rendered_frames_track_the_ring_too() {
    let r = rows(&["run.features=\"image\"", "run.steps=40"], Method::Paper);
    assert_finite(&r, "image features");
    assert!(
        r.iter()
            .filter(|row| row.observed_robot_px.is_some())
            .count()
            >= 36
    );
    assert!(r[39].workspace_err_mm < 30.0, "{}", r[39].workspace_err_mm);
}
