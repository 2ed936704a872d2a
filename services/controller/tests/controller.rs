//! The real `uvs-controller` binary under an isolated prefix gives, bit for bit, the commands
//! of the in-process controller stage for the same estimates.

use uvs_controller::ControllerStage;
use uvs_core::delay::{Estimate, Method, Phase};
use uvs_core::{Mat2, Vec2};
use uvs_msg::{CommandMsg, EstimateMsg, Header, topic};
use uvs_testkit::{Harness, finish};

#[test]
fn commands_equal_the_in_process_stage() {
    let h = Harness::start(
        env!("CARGO_BIN_EXE_uvs-controller"),
        "ctl",
        &["controller.gain=0.4"],
    );
    let qos = uvs_service::data_qos(&h.scenario);
    let commands = h
        .bus
        .subscriber::<CommandMsg>(topic::COMMAND, &qos)
        .expect("sub");
    let estimates = h
        .bus
        .publisher::<EstimateMsg>(topic::ESTIMATE, &qos)
        .expect("pub");
    h.begin(0, Method::Paper, 1);
    let stage = ControllerStage::new(h.scenario.controller);
    for k in 0..40u64 {
        let a = k as f64 * 0.37;
        let est = Estimate {
            tick: k,
            frame_seq: k.checked_sub(2),
            phase: match k {
                0 => Phase::Explore(Vec2::new(30.0, 0.0)),
                1..=3 => Phase::Hold,
                _ => Phase::Servo,
            },
            jacobian: Mat2::new(0.4 + 0.01 * a.sin(), 0.08, 0.07, -0.37 + 1e-3 * k as f64),
            base_jacobian: Mat2::identity(),
            robot: Vec2::new(300.0 + 40.0 * a.cos(), 200.0 - 17.0 * a.sin()),
            target: Vec2::new(310.0, 190.0 + k as f64),
            target_motion: Vec2::new(2.0 * a.cos(), -1.5),
        };
        let mut header = Header::new(k);
        header.frame_seq = est.frame_seq.unwrap_or(uvs_msg::NO_FRAME);
        estimates
            .send(EstimateMsg::pack(header, 0, &est))
            .expect("send");
        let got = h.recv(&commands);
        assert_eq!(got.header.tick, k);
        let want = stage.step(&est);
        assert_eq!(got.dp, [want.dp.x, want.dp.y], "tick {k}");
    }
    drop((commands, estimates));
    finish(h);
}

#[test]
fn a_service_that_a_debugger_attaches_to_carries_on() {
    // A tracer attaching (gdb, strace, perf) and job control interrupt the service's wait with
    // EINTR; only SIGINT/SIGTERM may end it.
    let h = Harness::start(env!("CARGO_BIN_EXE_uvs-controller"), "ctls", &[]);
    let qos = uvs_service::data_qos(&h.scenario);
    let commands = h
        .bus
        .subscriber::<CommandMsg>(topic::COMMAND, &qos)
        .expect("sub");
    let estimates = h
        .bus
        .publisher::<EstimateMsg>(topic::ESTIMATE, &qos)
        .expect("pub");
    h.begin(0, Method::Paper, 1);
    let pid = nix::unistd::Pid::from_raw(h.pid() as i32);
    // As strace does: seize, interrupt, detach.
    nix::sys::ptrace::seize(pid, nix::sys::ptrace::Options::empty()).expect("seize");
    nix::sys::ptrace::interrupt(pid).expect("interrupt");
    nix::sys::wait::waitpid(pid, None).expect("the service stops");
    nix::sys::ptrace::detach(pid, None).expect("detach");
    for sig in [
        nix::sys::signal::Signal::SIGSTOP,
        nix::sys::signal::Signal::SIGCONT,
    ] {
        nix::sys::signal::kill(pid, sig).expect("signal");
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let est = Estimate {
        tick: 0,
        frame_seq: None,
        phase: Phase::Servo,
        jacobian: Mat2::new(0.4, 0.08, 0.07, -0.37),
        base_jacobian: Mat2::identity(),
        robot: Vec2::new(300.0, 200.0),
        target: Vec2::new(310.0, 190.0),
        target_motion: Vec2::zeros(),
    };
    estimates
        .send(EstimateMsg::pack(Header::new(0), 0, &est))
        .expect("send");
    let got = h.recv(&commands);
    let want = ControllerStage::new(h.scenario.controller).step(&est);
    assert_eq!(got.dp, [want.dp.x, want.dp.y]);
    drop((commands, estimates));
    finish(h);
}
