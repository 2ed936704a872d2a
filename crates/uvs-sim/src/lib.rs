//! The simulated world of uvs: what the camera would see and the robot would do.
//!
//! * [`rng`]: seeded, portable random streams (ChaCha8, one stream per noise source);
//! * [`plant`]: robot plants behind the [`plant::Plant`] trait: a holonomic point (the paper's
//!   simulation) and a unicycle with speed and turn-rate limits (the paper's Pioneer 2DX);
//! * [`path`]: target paths: the paper's ring, a straight line, a figure-eight;
//! * [`render`]: a scene renderer that draws anti-aliased disk markers through the camera into a
//!   caller-provided 8-bit frame buffer;
//! * [`numbering`]: how the camera numbers its frames (honestly, or uselessly on purpose).

pub mod numbering;
pub mod path;
pub mod plant;
pub mod render;
pub mod rng;
