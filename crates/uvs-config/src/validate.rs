//! Validation: every range of a deserialized scenario, the first violation returned as one line
//! that names the key and the allowed values.

use crate::error::range;
use crate::{
    ConfigError, InitSection, LatencySection, MAX_CPUS, PipelineMode, Scenario, WaitStrategy,
};
use uvs_core::delay::Alignment;
use uvs_core::delay::age::MAX_AGE;
use uvs_core::polyfit::{MAX_DEGREE, MAX_WINDOW};
use uvs_sim::path::PathSpec;
use uvs_sim::plant::PlantSpec;

impl Scenario {
    /// `compensation.alignment = "estimated"`: the ages are counted in ticks, one frame a tick,
    /// among at most [`MAX_AGE`] candidates, and locked on the exploratory moves; refused here
    /// rather than by the estimator once the pipeline runs.
    fn validate_estimated_ages(&self) -> Result<(), ConfigError> {
        if self.compensation.alignment != Alignment::Estimated {
            return Ok(());
        }
        let refuse = |allowed: &str| Err(range("compensation.alignment", "\"estimated\"", allowed));
        let max_delay = self.compensation.max_delay_ticks;
        if max_delay > MAX_AGE {
            return refuse(&format!(
                "\"sequence\" with compensation.max_delay_ticks = {max_delay}: \"estimated\" considers at most {MAX_AGE} ticks of age (compensation.max_delay_ms at most {} ms at this period)",
                MAX_AGE as f64 * self.pipeline.period_ms
            ));
        }
        if !matches!(self.estimator.init, InitSection::Explore { .. }) {
            return refuse(
                "\"sequence\" with estimator.init.kind = \"guess\": the exploratory moves lock the frames' ages",
            );
        }
        let p = &self.pipeline;
        if p.mode == PipelineMode::Realtime && p.camera_period_ms != p.period_ms {
            return refuse(&format!(
                "\"sequence\" with pipeline.camera_period_ms = {} ≠ period_ms = {}: \"estimated\" needs one frame a tick",
                p.camera_period_ms, p.period_ms
            ));
        }
        Ok(())
    }

    /// Checks every range; the first violation is returned.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let r = &self.run;
        if !(1..=1_000_000).contains(&r.steps) {
            return Err(range("run.steps", r.steps, "1 ≤ steps ≤ 1000000"));
        }
        if !(1..=10_000).contains(&r.seeds) {
            return Err(range("run.seeds", r.seeds, "1 ≤ seeds ≤ 10000"));
        }
        let max_delay = self.compensation.max_delay_ticks;
        if !(0..=max_delay as i64).contains(&r.delay_ticks) {
            return Err(range(
                "run.delay_ticks",
                r.delay_ticks,
                &format!("0 ≤ delay_ticks ≤ compensation.max_delay_ticks = {max_delay}"),
            ));
        }
        let mut last_change = None;
        for (i, change) in r.delay_changes.iter().enumerate() {
            let key = format!("run.delay_changes[{i}]");
            if change.delay_ticks > max_delay {
                return Err(range(
                    &format!("{key}.delay_ticks"),
                    change.delay_ticks,
                    &format!("0 ≤ delay_ticks ≤ compensation.max_delay_ticks = {max_delay}"),
                ));
            }
            if last_change.is_some_and(|t| change.tick <= t) {
                return Err(range(
                    &format!("{key}.tick"),
                    change.tick,
                    "ticks in increasing order",
                ));
            }
            if self.pipeline.mode == PipelineMode::Realtime {
                return Err(range(
                    &key,
                    change.tick,
                    "lock-step only (pipeline.mode = \"lockstep\"): a real-time delay changes by pipeline.latency.changes",
                ));
            }
            last_change = Some(change.tick);
        }
        let a = &self.compensation.age;
        if !(a.change_prob > 0.0 && a.change_prob < 1.0) {
            return Err(range(
                "compensation.age.change_prob",
                a.change_prob,
                "0 < change_prob < 1",
            ));
        }
        for (key, v) in [
            ("compensation.age.pixel_sigma_px", a.pixel_sigma_px),
            ("compensation.age.motion_rel", a.motion_rel),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(range(key, v, "a finite number > 0"));
            }
        }
        if !(1..=1024).contains(&max_delay) {
            return Err(range(
                "compensation.max_delay_ticks",
                max_delay,
                "1 ≤ max_delay_ticks ≤ 1024",
            ));
        }
        self.validate_estimated_ages()?;
        if r.methods.is_empty() {
            return Err(range(
                "run.methods",
                "[]",
                "a non-empty list of traditional, aligned, smith, paper, oracle",
            ));
        }
        let c = &self.camera;
        if !(1..=16384).contains(&c.width) {
            return Err(range("camera.width", c.width, "1 ≤ width ≤ 16384"));
        }
        if !(1..=16384).contains(&c.height) {
            return Err(range("camera.height", c.height, "1 ≤ height ≤ 16384"));
        }
        self.camera_model()?;
        let finite_pos = |key: &str, v: f64| -> Result<(), ConfigError> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(range(key, v, "a finite number ≥ 0"))
            }
        };
        finite_pos("robot.odometry_noise_mm", self.robot.odometry_noise_mm)?;
        finite_pos("robot.odometry_noise_frac", self.robot.odometry_noise_frac)?;
        finite_pos("noise.pixel_sigma_px", self.noise.pixel_sigma_px)?;
        finite_pos("render.noise_sigma", self.render.noise_sigma)?;
        // Noise wider than the image leaves nothing to servo on.
        let side = c.width.min(c.height) as f64;
        if self.noise.pixel_sigma_px > side {
            return Err(range(
                "noise.pixel_sigma_px",
                self.noise.pixel_sigma_px,
                &format!("≤ the image's smaller side, {side} px"),
            ));
        }
        let offset = self.noise.target_offset_px;
        if !offset.iter().all(|o| o.is_finite() && o.abs() <= side) {
            return Err(range(
                "noise.target_offset_px",
                format!("[{}, {}]", offset[0], offset[1]),
                &format!("finite, each within ± the image's smaller side, {side} px"),
            ));
        }
        if self.render.noise_sigma > 255.0 {
            return Err(range(
                "render.noise_sigma",
                self.render.noise_sigma,
                "≤ 255 grey levels",
            ));
        }
        if !self.robot.start.iter().all(|v| v.is_finite()) {
            return Err(range(
                "robot.start",
                format!("{:?}", self.robot.start),
                "finite mm",
            ));
        }
        if let PlantSpec::Unicycle {
            max_speed_mm,
            max_turn_deg,
            heading_deg,
        } = self.robot.plant
        {
            if !(max_speed_mm > 0.0 && max_speed_mm.is_finite()) {
                return Err(range("robot.plant.max_speed_mm", max_speed_mm, "> 0"));
            }
            if !(max_turn_deg > 0.0 && max_turn_deg <= 180.0) {
                return Err(range(
                    "robot.plant.max_turn_deg",
                    max_turn_deg,
                    "0 < max_turn_deg ≤ 180",
                ));
            }
            if !heading_deg.is_finite() {
                return Err(range(
                    "robot.plant.heading_deg",
                    heading_deg,
                    "finite degrees",
                ));
            }
        }
        if let PlantSpec::Differential {
            max_speed_mm,
            max_turn_deg,
            accel_mm,
            turn_accel_deg,
            lag,
            slip,
            encoder_scale,
            steer_gain,
            heading_deg,
            ..
        } = self.robot.plant
        {
            let positive = |key: &str, v: f64| {
                if v > 0.0 && v.is_finite() {
                    Ok(())
                } else {
                    Err(range(
                        &format!("robot.plant.{key}"),
                        v,
                        "a finite number > 0",
                    ))
                }
            };
            positive("max_speed_mm", max_speed_mm)?;
            positive("accel_mm", accel_mm)?;
            positive("turn_accel_deg", turn_accel_deg)?;
            if !(max_turn_deg > 0.0 && max_turn_deg <= 180.0) {
                return Err(range(
                    "robot.plant.max_turn_deg",
                    max_turn_deg,
                    "0 < max_turn_deg ≤ 180",
                ));
            }
            if !(lag > 0.0 && lag <= 1.0) {
                return Err(range(
                    "robot.plant.lag",
                    lag,
                    "0 < lag ≤ 1 (time_constant_s > 0)",
                ));
            }
            if !(steer_gain > 0.0 && steer_gain <= 1.0) {
                return Err(range(
                    "robot.plant.steer_gain",
                    steer_gain,
                    "0 < steer_gain ≤ 1 (steer_time_constant_s > 0)",
                ));
            }
            if !(0.0..0.5).contains(&slip) {
                return Err(range("robot.plant.slip", slip, "0 ≤ slip < 0.5"));
            }
            if !(-0.5..0.5).contains(&encoder_scale) {
                return Err(range(
                    "robot.plant.encoder_scale",
                    encoder_scale,
                    "−0.5 < encoder_scale < 0.5",
                ));
            }
            if !heading_deg.is_finite() {
                return Err(range(
                    "robot.plant.heading_deg",
                    heading_deg,
                    "finite degrees",
                ));
            }
        }
        if let PlantSpec::Ros2(link) = &self.robot.plant {
            link.check().map_err(|(key, value, allowed)| {
                range(&format!("robot.plant.{key}"), value, allowed)
            })?;
            if !self.realtime() {
                return Err(range(
                    "robot.plant.kind",
                    "\"ros2\"",
                    "a real robot runs in real time only: pipeline.mode = \"realtime\"",
                ));
            }
        }
        self.validate_path()?;
        self.validate_pipeline()?;
        self.validate_image()?;
        self.validate_source()?;
        self.validate_estimator()?;
        let ctl = &self.controller;
        if !(ctl.gain > 0.0 && ctl.gain <= 2.0) {
            return Err(range("controller.gain", ctl.gain, "0 < gain ≤ 2"));
        }
        if !(ctl.max_step_mm > 0.0 && ctl.max_step_mm.is_finite()) {
            return Err(range(
                "controller.max_step_mm",
                ctl.max_step_mm,
                "a finite number > 0",
            ));
        }
        finite_pos("controller.sigma_floor", ctl.sigma_floor)?;
        if let Some(a) = ctl.max_accel_mm {
            finite_pos("controller.max_accel_mm", a)?;
        }
        let m = &self.metrics;
        if m.steady_from > m.steady_to {
            return Err(range(
                "metrics.steady_from",
                m.steady_from,
                &format!("≤ metrics.steady_to = {}", m.steady_to),
            ));
        }
        for (key, v) in [
            ("metrics.reach_mm", m.reach_mm),
            ("metrics.settle_px", m.settle_px),
            ("metrics.diverge_mm", m.diverge_mm),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(range(key, v, "a finite number > 0"));
            }
        }
        Ok(())
    }

    fn validate_pipeline(&self) -> Result<(), ConfigError> {
        fn validate_latency(key: &str, l: &LatencySection) -> Result<(), ConfigError> {
            if !(0.0..=10_000.0).contains(&l.delay_ms) {
                return Err(range(
                    &format!("{key}.delay_ms"),
                    l.delay_ms,
                    "0 ≤ ms ≤ 10000",
                ));
            }
            if !(0.0..=l.delay_ms).contains(&l.jitter_ms) {
                return Err(range(
                    &format!("{key}.jitter_ms"),
                    l.jitter_ms,
                    &format!("0 ≤ ms ≤ delay_ms = {}", l.delay_ms),
                ));
            }
            if !(0.0..1.0).contains(&l.drop) {
                return Err(range(&format!("{key}.drop"), l.drop, "0 ≤ drop < 1"));
            }
            for (i, c) in l.changes.iter().enumerate() {
                let after = i.checked_sub(1).map_or(0.0, |j| l.changes[j].at_s);
                if i > 0 && c.at_s <= after {
                    return Err(range(
                        &format!("{key}.changes[{i}].at_s"),
                        c.at_s,
                        &format!("> {after}: changes in time order"),
                    ));
                }
                if !(0.0..=1.0e6).contains(&c.at_s) {
                    return Err(range(
                        &format!("{key}.changes[{i}].at_s"),
                        c.at_s,
                        "0 ≤ s ≤ 1e6",
                    ));
                }
                if !(l.jitter_ms..=10_000.0).contains(&c.delay_ms) {
                    return Err(range(
                        &format!("{key}.changes[{i}].delay_ms"),
                        c.delay_ms,
                        &format!("jitter_ms = {} ≤ ms ≤ 10000", l.jitter_ms),
                    ));
                }
            }
            Ok(())
        }
        let p = &self.pipeline;
        for (key, v) in [
            ("pipeline.period_ms", p.period_ms),
            ("pipeline.camera_period_ms", p.camera_period_ms),
        ] {
            if !(0.1..=10_000.0).contains(&v) {
                return Err(range(key, v, "0.1 ≤ ms ≤ 10000"));
            }
        }
        if !(0.0..p.camera_period_ms).contains(&p.camera_phase_ms) {
            return Err(range(
                "pipeline.camera_phase_ms",
                p.camera_phase_ms,
                &format!("0 ≤ ms < camera_period_ms = {}", p.camera_period_ms),
            ));
        }
        if !(1.0..=1000.0).contains(&p.frame_queue_ms) {
            return Err(range(
                "pipeline.frame_queue_ms",
                p.frame_queue_ms,
                "1 ≤ ms ≤ 1000",
            ));
        }
        if let Some(&cpu) = p.cpus.iter().find(|&&c| c >= MAX_CPUS) {
            return Err(range(
                "pipeline.cpus",
                cpu,
                &format!("CPU numbers < {MAX_CPUS}"),
            ));
        }
        for (key, v, lo, hi) in [
            (
                "pipeline.restart_backoff_ms",
                p.restart_backoff_ms,
                0.0,
                60_000.0,
            ),
            ("pipeline.stall_ms", p.stall_ms, 100.0, 3_600_000.0),
            (
                "pipeline.estimate_max_age_ms",
                p.estimate_max_age_ms,
                0.1,
                60_000.0,
            ),
            (
                "robot.command_timeout_ms",
                self.robot.command_timeout_ms,
                0.1,
                60_000.0,
            ),
            ("robot.hold_ms", self.robot.hold_ms, 0.0, 60_000.0),
        ] {
            if !(lo..=hi).contains(&v) {
                return Err(range(key, v, &format!("{lo} ≤ ms ≤ {hi}")));
            }
        }
        if p.max_restarts > 1000 {
            return Err(range(
                "pipeline.max_restarts",
                p.max_restarts,
                "0 ≤ max_restarts ≤ 1000",
            ));
        }
        if p.restart_ramp_ticks > 1000 {
            return Err(range(
                "pipeline.restart_ramp_ticks",
                p.restart_ramp_ticks,
                "0 ≤ restart_ramp_ticks ≤ 1000",
            ));
        }
        let names = self.service_names();
        if let Some(name) = p.service_restart.keys().find(|n| !names.contains(n)) {
            return Err(range(
                &format!("pipeline.service_restart.{name}"),
                name,
                &format!("a service of this pipeline: {}", names.join(", ")),
            ));
        }
        if let Some(name) = p.fifo_priority.keys().find(|n| !names.contains(n)) {
            return Err(range(
                &format!("pipeline.fifo_priority.{name}"),
                name,
                &format!("a service of this pipeline: {}", names.join(", ")),
            ));
        }
        if let Some((name, &prio)) = p.fifo_priority.iter().find(|(_, p)| !(1..=99).contains(*p)) {
            return Err(range(
                &format!("pipeline.fifo_priority.{name}"),
                prio,
                "1 ≤ SCHED_FIFO priority ≤ 99",
            ));
        }
        if p.wait == WaitStrategy::Spin && !p.fifo_priority.is_empty() {
            return Err(range(
                "pipeline.fifo_priority",
                "a priority with wait = \"spin\"",
                "none while services spin (a spinning SCHED_FIFO service starves its core): \
                 pipeline.fifo_priority = {}",
            ));
        }
        self.validate_hosts()?;
        validate_latency("pipeline.latency", &p.latency)?;
        for (link, l) in &p.links {
            validate_latency(&format!("pipeline.links.{}", link.name()), l)?;
        }
        if !p.links.is_empty() && p.mode != PipelineMode::Realtime {
            return Err(range(
                "pipeline.links",
                format!("{} link(s)", p.links.len()),
                "only with mode = \"realtime\" (lock-step delays the camera edge by run.delay_ticks)",
            ));
        }
        if p.mode == PipelineMode::Realtime {
            let need = self.realtime_delay_ticks();
            let max_delay = self.compensation.max_delay_ticks;
            if need > max_delay {
                return Err(range(
                    "compensation.max_delay_ticks",
                    max_delay,
                    &format!(
                        "≥ {need}: frames may be that many ticks old with pipeline.latency (delay + jitter + camera period)"
                    ),
                ));
            }
        }
        Ok(())
    }

    /// `[hosts]` and `pipeline.hosts`: every host placed on is defined, with an endpoint
    /// `tcp/ADDRESS:PORT`; every service placed is one of the pipeline's (or the supervisor);
    /// the supervisor's host is named.
    fn validate_hosts(&self) -> Result<(), ConfigError> {
        for (name, h) in &self.hosts {
            if !crate::valid_host_name(name) {
                return Err(range(
                    &format!("hosts.{name}"),
                    name,
                    "a host name of 1 to 32 ASCII letters, digits, '-' and '_'",
                ));
            }
            if !(1..=100).contains(&h.jpeg_quality) {
                return Err(range(
                    &format!("hosts.{name}.jpeg_quality"),
                    h.jpeg_quality,
                    "1 ≤ jpeg_quality ≤ 100",
                ));
            }
            if crate::parse_endpoint(&h.endpoint).is_none() {
                return Err(range(
                    &format!("hosts.{name}.endpoint"),
                    &h.endpoint,
                    "a Zenoh endpoint tcp/ADDRESS:PORT, e.g. \"tcp/10.0.0.2:7447\"",
                ));
            }
        }
        let placed = &self.pipeline.hosts;
        if placed.is_empty() {
            return Ok(());
        }
        let names = self.service_names();
        for (service, host) in placed {
            if service != crate::SUPERVISOR && !names.contains(service) {
                return Err(range(
                    &format!("pipeline.hosts.{service}"),
                    service,
                    &format!(
                        "supervisor or a service of this pipeline: {}",
                        names.join(", ")
                    ),
                ));
            }
            if !self.hosts.contains_key(host) {
                let defined: Vec<&str> = self.hosts.keys().map(String::as_str).collect();
                return Err(range(
                    &format!("pipeline.hosts.{service}"),
                    host,
                    &format!(
                        "a host of [hosts] ({})",
                        if defined.is_empty() {
                            "none is defined".to_owned()
                        } else {
                            defined.join(", ")
                        }
                    ),
                ));
            }
        }
        if !placed.contains_key(crate::SUPERVISOR) {
            return Err(range(
                "pipeline.hosts.supervisor",
                "missing",
                "the host the supervisor and every service not placed run on",
            ));
        }
        Ok(())
    }

    fn validate_path(&self) -> Result<(), ConfigError> {
        type Checks = Vec<(&'static str, f64)>;
        let (step, finite, lengths): (f64, Checks, Checks) = match self.target.path {
            PathSpec::Ring {
                start,
                length_mm,
                step_mm,
                heading_deg,
                ..
            } => (
                step_mm,
                vec![
                    ("target.path.start", start[0] + start[1]),
                    ("target.path.heading_deg", heading_deg),
                ],
                vec![("target.path.length_mm", length_mm)],
            ),
            PathSpec::Line {
                start,
                step_mm,
                heading_deg,
            } => (
                step_mm,
                vec![
                    ("target.path.start", start[0] + start[1]),
                    ("target.path.heading_deg", heading_deg),
                ],
                vec![],
            ),
            PathSpec::FigureEight {
                centre,
                width_mm,
                step_mm,
            } => (
                step_mm,
                vec![("target.path.centre", centre[0] + centre[1])],
                vec![("target.path.width_mm", width_mm)],
            ),
        };
        if !(step >= 0.0 && step.is_finite()) {
            return Err(range("target.path.step_mm", step, "a finite number ≥ 0"));
        }
        for (key, v) in finite {
            if !v.is_finite() {
                return Err(range(key, v, "finite numbers"));
            }
        }
        for (key, v) in lengths {
            if !(v > 0.0 && v.is_finite()) {
                return Err(range(key, v, "a finite length > 0 mm"));
            }
        }
        Ok(())
    }

    fn validate_image(&self) -> Result<(), ConfigError> {
        let ch = self.camera.format.channels();
        for (key, m) in [
            ("render.robot", &self.render.robot),
            ("render.target", &self.render.target),
        ] {
            if m.channel >= ch {
                return Err(range(
                    &format!("{key}.channel"),
                    m.channel,
                    &format!("< {ch} for camera.format = {:?}", self.camera.format),
                ));
            }
            if !(m.diameter_mm > 0.0 && m.diameter_mm.is_finite()) {
                return Err(range(&format!("{key}.diameter_mm"), m.diameter_mm, "> 0"));
            }
        }
        if !(1..=16).contains(&self.render.supersample) {
            return Err(range(
                "render.supersample",
                self.render.supersample,
                "1 ≤ supersample ≤ 16",
            ));
        }
        let f = &self.features;
        for (key, m) in [("features.robot", &f.robot), ("features.target", &f.target)] {
            if let Some(color) = &m.color {
                validate_color(key, color, self.camera.format)?;
                continue;
            }
            if m.channel >= ch {
                return Err(range(
                    &format!("{key}.channel"),
                    m.channel,
                    &format!("< {ch} for camera.format = {:?}", self.camera.format),
                ));
            }
        }
        if !(1..=64).contains(&f.coarse_step) {
            return Err(range(
                "features.coarse_step",
                f.coarse_step,
                "1 ≤ coarse_step ≤ 64",
            ));
        }
        if f.min_area_px > f.max_area_px {
            return Err(range(
                "features.min_area_px",
                f.min_area_px,
                "≤ features.max_area_px",
            ));
        }
        Ok(())
    }

    fn validate_source(&self) -> Result<(), ConfigError> {
        let source = &self.camera.source;
        if source.is_render() {
            return Ok(());
        }
        let kind = source.kind();
        if self.run.features != crate::FeatureSource::Image {
            return Err(range(
                "run.features",
                "\"direct\"",
                &format!(
                    "\"image\" with camera.source.kind = \"{kind}\" (its frames are read, not projected)"
                ),
            ));
        }
        let positive = |key: &str, v: f64| -> Result<(), ConfigError> {
            if v > 0.0 && v.is_finite() {
                Ok(())
            } else {
                Err(range(key, v, "a finite number > 0"))
            }
        };
        match source {
            crate::CameraSource::Render => {}
            crate::CameraSource::Mjpeg {
                url,
                reconnect_ms,
                max_backoff_ms,
                timeout_ms,
                max_part_bytes,
            } => {
                if !self.realtime() {
                    return Err(range(
                        "camera.source.kind",
                        "\"mjpeg\"",
                        "a source of pipeline.mode = \"realtime\" only (a stream does not wait for lock-step)",
                    ));
                }
                let rest = url.strip_prefix("http://").unwrap_or("");
                let authority = rest.split('/').next().unwrap_or("");
                if authority.is_empty() || authority.contains('@') {
                    return Err(range(
                        "camera.source.url",
                        format!("{url:?}"),
                        "http://HOST:PORT/PATH (plain HTTP, no credentials in the URL)",
                    ));
                }
                positive("camera.source.reconnect_ms", *reconnect_ms)?;
                positive("camera.source.timeout_ms", *timeout_ms)?;
                if !(max_backoff_ms.is_finite() && max_backoff_ms >= reconnect_ms) {
                    return Err(range(
                        "camera.source.max_backoff_ms",
                        max_backoff_ms,
                        "a finite number ≥ camera.source.reconnect_ms",
                    ));
                }
                if !(1024..=(1 << 30)).contains(max_part_bytes) {
                    return Err(range(
                        "camera.source.max_part_bytes",
                        max_part_bytes,
                        "1024 ≤ max_part_bytes ≤ 1073741824",
                    ));
                }
            }
            crate::CameraSource::Images { dir, fps } => {
                if dir.as_os_str().is_empty() {
                    return Err(range(
                        "camera.source.dir",
                        "\"\"",
                        "a folder of PNG or JPEG frames",
                    ));
                }
                if !(*fps > 0.0 && *fps <= 10_000.0) {
                    return Err(range("camera.source.fps", fps, "0 < fps ≤ 10000"));
                }
            }
            crate::CameraSource::V4l2 {
                device,
                fps,
                fourcc,
            } => {
                if !crate::V4L2_FOURCCS.contains(&fourcc.as_str()) {
                    return Err(range(
                        "camera.source.fourcc",
                        format!("{fourcc:?}"),
                        &crate::V4L2_FOURCCS.join(", "),
                    ));
                }
                if !self.realtime() {
                    return Err(range(
                        "camera.source.kind",
                        "\"v4l2\"",
                        "a source of pipeline.mode = \"realtime\" only",
                    ));
                }
                if device.as_os_str().is_empty() {
                    return Err(range(
                        "camera.source.device",
                        "\"\"",
                        "a V4L2 device, e.g. /dev/video0",
                    ));
                }
                if !(*fps > 0.0 && *fps <= 1000.0) {
                    return Err(range("camera.source.fps", fps, "0 < fps ≤ 1000"));
                }
            }
        }
        Ok(())
    }

    fn validate_estimator(&self) -> Result<(), ConfigError> {
        let e = &self.estimator;
        self.estimator_spec()?;
        if !(e.min_step_mm >= 0.0 && e.min_step_mm.is_finite()) {
            return Err(range(
                "estimator.min_step_mm",
                e.min_step_mm,
                "a finite number ≥ 0",
            ));
        }
        match e.init {
            InitSection::Explore { step_mm, .. } if !(step_mm > 0.0 && step_mm.is_finite()) => {
                return Err(range(
                    "estimator.init.step_mm",
                    step_mm,
                    "a finite number > 0",
                ));
            }
            InitSection::Guess { jacobian, .. }
                if !jacobian.iter().flatten().all(|v| v.is_finite()) =>
            {
                return Err(range(
                    "estimator.init.jacobian",
                    format!("{jacobian:?}"),
                    "finite px/mm",
                ));
            }
            _ => {}
        }
        let limits = e.init.start_limits();
        if limits.move_ticks == 0 {
            return Err(range("estimator.init.move_ticks", 0, "at least 1 tick"));
        }
        if limits.max_ticks == 0 {
            return Err(range("estimator.init.max_ticks", 0, "at least 1 tick"));
        }
        let b = e.broyden.alpha;
        if !(b > 0.0 && b <= 1.0) {
            return Err(range("estimator.broyden.alpha", b, "0 < alpha ≤ 1"));
        }
        let rls = e.rls;
        if !(rls.lambda > 0.0 && rls.lambda <= 1.0) {
            return Err(range("estimator.rls.lambda", rls.lambda, "0 < lambda ≤ 1"));
        }
        if !(rls.p0 > 0.0 && rls.p0.is_finite()) {
            return Err(range("estimator.rls.p0", rls.p0, "a finite number > 0"));
        }
        let k = e.kalman;
        if !(k.q >= 0.0 && k.q.is_finite()) {
            return Err(range("estimator.kalman.q", k.q, "a finite number ≥ 0"));
        }
        if !(k.r > 0.0 && k.r.is_finite()) {
            return Err(range("estimator.kalman.r", k.r, "a finite number > 0"));
        }
        if !(k.p0 > 0.0 && k.p0.is_finite()) {
            return Err(range("estimator.kalman.p0", k.p0, "a finite number > 0"));
        }
        let fit = &self.compensation.fit;
        if !(1..=MAX_WINDOW).contains(&fit.window) {
            return Err(range(
                "compensation.fit.window",
                fit.window,
                &format!("1 ≤ window ≤ {MAX_WINDOW}"),
            ));
        }
        if fit.degree >= fit.window || fit.degree > MAX_DEGREE {
            return Err(range(
                "compensation.fit.degree",
                fit.degree,
                &format!(
                    "0 ≤ degree < compensation.fit.window = {} and degree ≤ {MAX_DEGREE}",
                    fit.window
                ),
            ));
        }
        if !(fit.weight_decay > 0.0 && fit.weight_decay <= 1.0) {
            return Err(range(
                "compensation.fit.weight_decay",
                fit.weight_decay,
                "0 < weight_decay ≤ 1",
            ));
        }
        if !(fit.min_spread_mm >= 0.0 && fit.min_spread_mm.is_finite()) {
            return Err(range(
                "compensation.fit.min_spread_mm",
                fit.min_spread_mm,
                "a finite number ≥ 0",
            ));
        }
        if !(fit.max_extrapolation >= 1.0 && fit.max_extrapolation.is_finite()) {
            return Err(range(
                "compensation.fit.max_extrapolation",
                fit.max_extrapolation,
                "a finite number ≥ 1 (half-spreads of the window)",
            ));
        }
        let t = &self.compensation.target;
        let need = match t.model {
            uvs_core::delay::TargetModel::None => 1,
            uvs_core::delay::TargetModel::ConstantVelocity => 2,
            uvs_core::delay::TargetModel::ConstantAcceleration => 3,
        };
        if !(need..=MAX_WINDOW).contains(&t.window) {
            return Err(range(
                "compensation.target.window",
                t.window,
                &format!("{need} ≤ window ≤ {MAX_WINDOW} for model {:?}", t.model),
            ));
        }
        if !(1..=1_000_000).contains(&t.spacing) {
            return Err(range(
                "compensation.target.spacing",
                t.spacing,
                "1 ≤ frames a point ≤ 1000000",
            ));
        }
        Ok(())
    }
}

/// A colour range: on rgb8 frames, each range from ≤ to within its scale.
fn validate_color(
    key: &str,
    color: &uvs_core::image::ColorRange,
    format: uvs_core::image::PixelFormat,
) -> Result<(), ConfigError> {
    use uvs_core::image::ColorRange;
    if format != uvs_core::image::PixelFormat::Rgb8 {
        return Err(range(
            &format!("{key}.color"),
            "a colour range",
            "camera.format = \"rgb8\" (a mono8 frame has no colour)",
        ));
    }
    match color {
        ColorRange::Hsv {
            hue_deg,
            saturation,
            value,
        } => {
            if !hue_deg.iter().all(|h| (0.0..=360.0).contains(h)) {
                return Err(range(
                    &format!("{key}.color.hue_deg"),
                    format!("{hue_deg:?}"),
                    "[from, to] in 0-360 degrees (from > to wraps through red)",
                ));
            }
            for (name, r) in [("saturation", saturation), ("value", value)] {
                if !(0.0 <= r[0] && r[0] <= r[1] && r[1] <= 1.0) {
                    return Err(range(
                        &format!("{key}.color.{name}"),
                        format!("{r:?}"),
                        "[from, to] with 0 ≤ from ≤ to ≤ 1",
                    ));
                }
            }
        }
        ColorRange::Rgb { r, g, b } => {
            for (name, c) in [("r", r), ("g", g), ("b", b)] {
                if c[0] > c[1] {
                    return Err(range(
                        &format!("{key}.color.{name}"),
                        format!("{c:?}"),
                        "[from, to] with from ≤ to (0-255)",
                    ));
                }
            }
        }
    }
    Ok(())
}
