//! The real `uvs-odometry` binary under an isolated prefix: tick 0 on GO, then one tick per
//! command, with odometry and ground truth equal to the in-process stage's, bit for bit.

use uvs_core::Vec2;
use uvs_core::delay::Method;
use uvs_msg::{CommandMsg, Header, Odometry, Truth, topic};
use uvs_odometry::OdometryStage;
use uvs_testkit::{Harness, finish};

#[test]
fn odometry_and_truth_equal_the_in_process_stage() {
    let h = Harness::start(
        env!("CARGO_BIN_EXE_uvs-odometry"),
        "odo",
        &["robot.odometry_noise_frac=0.01", "run.steps=30"],
    );
    let qos = uvs_service::data_qos(&h.scenario);
    let truth = h.bus.subscriber::<Truth>(topic::TRUTH, &qos).expect("sub");
    let odometry = h
        .bus
        .subscriber::<Odometry>(topic::ODOMETRY, &qos)
        .expect("sub");
    let commands = h
        .bus
        .publisher::<CommandMsg>(topic::COMMAND, &qos)
        .expect("pub");
    let seed = 11;
    h.begin(0, Method::Paper, seed);
    let s = &h.scenario;
    let mut stage = OdometryStage::new(
        s.robot
            .plant
            .build(s.robot_start())
            .expect("a simulated plant"),
        s.odometry_noise(),
        seed,
    );
    let path = s.target_path();
    for k in 0..30u64 {
        let t = h.recv(&truth);
        let o = h.recv(&odometry);
        assert_eq!((t.header.tick, o.header.tick), (k, k));
        let want = stage.reading();
        assert_eq!(
            o.position,
            [want.position.x, want.position.y],
            "odometry at {k}"
        );
        let pose = stage.truth();
        assert_eq!(t.robot, [pose.position.x, pose.position.y], "truth at {k}");
        let target = path.position(k);
        assert_eq!(t.target, [target.x, target.y]);
        let dp = Vec2::new(10.0 * (k as f64 * 0.3).cos(), 7.5);
        commands
            .send(CommandMsg {
                header: Header::new(k),
                run: 0,
                dp: [dp.x, dp.y],
            })
            .expect("send");
        stage.apply(&dp);
    }
    // After the run's last step, nothing more is published.
    std::thread::sleep(std::time::Duration::from_millis(100));
    assert!(truth.receive().expect("receive").is_none());
    drop((truth, odometry, commands));
    finish(h);
}
