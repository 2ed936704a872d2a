//! `robot.plant = { kind = "ros2", … }`: a real robot's link parses with ROS 2's defaults, each
//! key out of range is refused naming it, and a real robot is refused in lock-step.

use uvs_config::Scenario;
use uvs_ros::link::{BaseKind, Reliability};
use uvs_sim::plant::PlantSpec;

const REALTIME: &str = include_str!("../../../configs/paper-ring.toml");

fn with_plant(plant: &str, realtime: bool) -> Result<Scenario, String> {
    let mut sets = vec![format!("robot.plant={plant}")];
    if realtime {
        sets.push("pipeline.mode=\"realtime\"".into());
    }
    Scenario::from_toml(REALTIME, &sets).map_err(|e| e.to_string())
}

#[test]
fn a_ros2_robot_parses_with_ros_2s_defaults() {
    let s = with_plant("{kind=\"ros2\",max_speed_mm=80.0}", true).expect("parses");
    let PlantSpec::Ros2(link) = &s.robot.plant else {
        panic!("{:?}", s.robot.plant)
    };
    assert_eq!(
        (link.cmd_vel.as_str(), link.odom.as_str()),
        ("/cmd_vel", "/odom")
    );
    assert_eq!(link.truth, None);
    assert_eq!((link.domain_id, link.depth), (0, 10));
    assert_eq!(link.reliability, Reliability::Reliable);
    assert_eq!(link.base, BaseKind::Differential);
    assert_eq!((link.max_turn_deg, link.yaw_deg), (45.0, 0.0));
    assert!(!s.robot.plant.is_simulated());
    assert!(s.robot.plant.build(s.robot_start()).is_none());
    let s = with_plant(
        "{kind=\"ros2\",max_speed_mm=50.0,truth=\"/ground_truth\",base=\"holonomic\",reliability=\"best_effort\",domain_id=7,origin_mm=[100.0,-50.0],yaw_deg=90.0}",
        true,
    )
    .expect("parses");
    let PlantSpec::Ros2(link) = &s.robot.plant else {
        panic!()
    };
    assert_eq!(link.truth.as_deref(), Some("/ground_truth"));
    assert_eq!(
        (link.base, link.reliability),
        (BaseKind::Holonomic, Reliability::BestEffort)
    );
    assert_eq!(link.domain_id, 7);
    let frame = link.frame();
    assert_eq!(frame.origin_mm.x, 100.0);
    assert!((frame.yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
}

#[test]
fn each_bad_key_is_refused_by_name() {
    for (plant, key) in [
        ("{kind=\"ros2\"}", "max_speed_mm"),
        (
            "{kind=\"ros2\",max_speed_mm=0.0}",
            "robot.plant.max_speed_mm",
        ),
        (
            "{kind=\"ros2\",max_speed_mm=80.0,max_turn_deg=270.0}",
            "robot.plant.max_turn_deg",
        ),
        (
            "{kind=\"ros2\",max_speed_mm=80.0,cmd_vel=\"cmd vel\"}",
            "robot.plant.cmd_vel",
        ),
        (
            "{kind=\"ros2\",max_speed_mm=80.0,odom=\"\"}",
            "robot.plant.odom",
        ),
        (
            "{kind=\"ros2\",max_speed_mm=80.0,truth=\"gt\"}",
            "robot.plant.truth",
        ),
        (
            "{kind=\"ros2\",max_speed_mm=80.0,domain_id=233}",
            "robot.plant.domain_id",
        ),
        (
            "{kind=\"ros2\",max_speed_mm=80.0,depth=0}",
            "robot.plant.depth",
        ),
        (
            "{kind=\"ros2\",max_speed_mm=80.0,yaw_deg=nan}",
            "robot.plant.yaw_deg",
        ),
        ("{kind=\"ros2\",max_speed_mm=80.0,base=\"tank\"}", "tank"),
        ("{kind=\"ros2\",max_speed_mm=80.0,topic=\"/x\"}", "topic"),
    ] {
        let err = with_plant(plant, true).expect_err(plant);
        assert!(err.contains(key), "{plant}: {err}");
    }
}

#[test]
fn a_real_robot_is_refused_in_lock_step() {
    let err = with_plant("{kind=\"ros2\",max_speed_mm=80.0}", false).expect_err("lock-step");
    assert!(
        err.contains("robot.plant.kind") && err.contains("realtime"),
        "{err}"
    );
}
