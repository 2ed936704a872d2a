//! `uvs run`: the scenario as a multi-process pipeline over iceoryx2.
//!
//! The supervisor creates the run's prefix (cleaning what a crashed earlier run with the same
//! prefix left), opens its own ports (run control, ready, and the recorder's subscribers), spawns
//! each service as a child in its own process group (each dies with the supervisor through
//! `PR_SET_PDEATHSIG`), waits until every service is ready, and then, for each (method, seed),
//! starts a run, waits for every service to be ready for it, says `GO`, and records every tick
//! from the samples that actually crossed the bus. A child that exits stops everything with a
//! message naming it and its status. At the end it sends `EXIT`, waits for the children
//! (SIGTERM, then SIGKILL after a timeout) and removes the prefix's files.

pub mod children;
pub mod launch;
pub mod recorder;

pub use children::{Children, spawn, wait_ready};
pub use launch::{Launch, PipelineError, SERVICES, ServiceExe, ServiceSpec, current_exe, services};
pub use recorder::RECORDER_WINDOW;

use crate::children::{ProbeChild, wait_probe};
use crate::recorder::{Ports, record_run, to_record};
use anyhow::Result;
use std::time::Duration;
use uvs_bus::Bus;
use uvs_config::Scenario;
use uvs_core::delay::Method;
use uvs_msg::{
    CONTROL_GO, CONTROL_START, CommandMsg, Control, EstimateMsg, Features, NO_TICK, Ready,
    Recorded, Truth, topic,
};
use uvs_report::RunRecord;

/// Runs every (method, seed) of `scenario` through the pipeline; prints the processes it starts.
pub fn run_pipeline(
    scenario: &Scenario,
    methods: &[Method],
    launch: &Launch,
) -> Result<Vec<RunRecord>> {
    uvs_bus::check_prefix(&launch.prefix).map_err(|e| PipelineError::Usage(e.to_string()))?;
    let live = uvs_bus::live_nodes(&launch.prefix)?;
    if let Some((name, pid)) = live.first() {
        return Err(PipelineError::Usage(format!(
            "run prefix {:?} is in use: a live process (pid {pid}) is its {name}",
            launch.prefix
        ))
        .into());
    }
    let removed = uvs_bus::remove_run_files(&launch.prefix).unwrap_or(0);
    if removed > 0 {
        tracing::info!(removed, prefix = %launch.prefix, "removed files an earlier run left");
    }
    let result = supervise(scenario, methods, launch);
    // Whatever happened, nothing of this run stays behind.
    let _ = uvs_bus::remove_run_files(&launch.prefix);
    result
}

fn supervise(scenario: &Scenario, methods: &[Method], launch: &Launch) -> Result<Vec<RunRecord>> {
    let bus = Bus::open(&launch.prefix, "supervisor")?;
    bus.cleanup_dead_nodes();
    let qos = uvs_service::control_qos();
    let data = uvs_service::data_qos(scenario);
    let ports = Ports {
        control: bus.publisher::<Control>(topic::CONTROL, &qos)?,
        recorded: bus.publisher::<Recorded>(topic::RECORDED, &qos)?,
        ready: bus.subscriber::<Ready>(topic::READY, &qos)?,
        truth: bus.subscriber::<Truth>(topic::TRUTH, &data)?,
        features: bus.subscriber::<Features>(topic::FEATURES, &data)?,
        estimate: bus.subscriber::<EstimateMsg>(topic::ESTIMATE, &data)?,
        command: bus.subscriber::<CommandMsg>(topic::COMMAND, &data)?,
    };
    let specs = services(scenario);
    let mut children = spawn(launch, &specs)?;
    wait_ready(
        &ports.ready,
        &mut children,
        &specs,
        u64::MAX,
        launch.ready_timeout,
    )?;
    // Stopped (SIGINT: it writes its JSON) when this returns, however it returns.
    let _probe = match &launch.probe {
        Some(json) => {
            let probe = ProbeChild::spawn(launch, json)?;
            wait_probe(&ports.ready, launch.ready_timeout);
            Some(probe)
        }
        None => None,
    };
    let camera = scenario.camera_model()?;
    let mut records = Vec::new();
    let mut run = 0u64;
    for &method in methods {
        for i in 0..scenario.run.seeds {
            let seed = scenario.run.seed + i;
            let method_index = Method::ALL.iter().position(|&m| m == method).unwrap_or(0) as u32;
            ports.control.send(Control {
                command: CONTROL_START,
                method: method_index,
                run,
                seed,
            })?;
            wait_ready(
                &ports.ready,
                &mut children,
                &specs,
                run,
                launch.ready_timeout,
            )?;
            if !scenario.realtime() {
                ports.recorded.send(Recorded {
                    run,
                    upto: NO_TICK,
                    window: RECORDER_WINDOW,
                })?;
            }
            ports.control.send(Control {
                command: CONTROL_GO,
                method: method_index,
                run,
                seed,
            })?;
            let ticks = record_run(&ports, &mut children, scenario, run)?;
            records.push(to_record(&ticks, scenario, &camera, run, method, seed)?);
            run += 1;
        }
    }
    ports.control.send(Control::exit(run))?;
    children.join(Duration::from_secs(3));
    Ok(records)
}
