//! MJPEG over HTTP, the classic IP-camera stream (`multipart/x-mixed-replace` JPEG parts, as
//! Axis cameras, ESP32-CAM, mjpg-streamer and phone IP-webcam apps serve it):
//!
//! * [`StreamReader`] parses one response, part by part, and skips (counting) what is
//!   malformed;
//! * [`MjpegClient`] keeps a stream up across lost connections, with back-off;
//! * [`MjpegServer`] serves the newest JPEG to every client (`uvs camera-server`).

pub mod client;
pub mod server;
pub mod stream;

pub use client::{ClientConfig, ClientCounts, ClientEvent, HttpUrl, MjpegClient, UrlError};
pub use server::{BOUNDARY, MjpegServer};
pub use stream::{
    Event, Part, Skip, SkipReason, StreamError, StreamReader, boundary_of, format_timestamp,
    parse_timestamp,
};
