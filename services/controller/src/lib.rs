//! The controller stage: estimate → motion command.

pub mod host;

use uvs_core::Vec2;
use uvs_core::control::{ControllerConfig, ImageController};
use uvs_core::delay::Estimate;

/// A motion command for one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// The tick the command was computed at.
    pub tick: u64,
    /// Desired displacement over the next tick, mm.
    pub dp: Vec2,
}

/// The planar controller stage.
#[derive(Debug, Clone)]
pub struct ControllerStage {
    controller: ImageController,
}

impl ControllerStage {
    /// A controller with the given gains.
    pub fn new(config: ControllerConfig) -> Self {
        Self {
            controller: ImageController::new(config),
        }
    }

    /// The command for an estimate.
    pub fn step(&self, estimate: &Estimate<2, 2>) -> Command {
        Command {
            tick: estimate.tick,
            dp: self.controller.command(estimate),
        }
    }
}
