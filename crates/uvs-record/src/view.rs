//! What a viewer shows without plugins: JSON messages under Foxglove's published JSON schemas
//! (`foxglove.RawImage`, `CompressedImage`, `ImageAnnotations`, `PosesInFrame`; vendored from
//! the npm package `@foxglove/schemas`, version in `schemas/foxglove/VERSION`), and two plottable
//! messages of uvs's own ([`Errors`], [`Prediction`]). A recording carries them beside its
//! sample channels, under [`topic`]; [`RecordWriter::write_view`](crate::RecordWriter::write_view)
//! writes them. They are for looking at: replay and re-estimation read the sample channels.
//!
//! Stamps are CLOCK_MONOTONIC (as every stamp of a recording); positions on the plane are metres
//! in frame [`WORLD`] (Foxglove's unit), image positions pixels.

use serde::{Serialize, Serializer};

/// The view channels' topics.
pub mod topic {
    /// The camera's frames (`foxglove.CompressedImage` as JPEG, or `foxglove.RawImage`).
    pub const CAMERA: &str = "view/camera";
    /// Observed, predicted and true markers over [`CAMERA`]'s frames
    /// (`foxglove.ImageAnnotations`).
    pub const ANNOTATIONS: &str = "view/annotations";
    /// The robot's path so far (`foxglove.PosesInFrame`).
    pub const ROBOT_PATH: &str = "view/robot_path";
    /// The target's path so far (`foxglove.PosesInFrame`).
    pub const TARGET_PATH: &str = "view/target_path";
    /// Per tick, the errors (`uvs.view.Errors`).
    pub const ERRORS: &str = "view/errors";
    /// Per frame, prediction against observation (`uvs.view.Prediction`).
    pub const PREDICTION: &str = "view/prediction";
}

/// The frame the paths are in.
pub const WORLD: &str = "world";
/// The frame the camera's images are in.
pub const CAMERA_FRAME: &str = "camera";
/// The schema encoding of the view channels.
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// The message encoding of the view channels.
pub const MESSAGE_ENCODING: &str = "json";

/// A view channel's schema.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ViewSchema {
    /// `foxglove.RawImage`.
    RawImage,
    /// `foxglove.CompressedImage`.
    CompressedImage,
    /// `foxglove.ImageAnnotations`.
    ImageAnnotations,
    /// `foxglove.PosesInFrame`.
    PosesInFrame,
    /// `uvs.view.Errors`.
    Errors,
    /// `uvs.view.Prediction`.
    Prediction,
}

impl ViewSchema {
    /// Every view schema.
    pub const ALL: [ViewSchema; 6] = [
        ViewSchema::RawImage,
        ViewSchema::CompressedImage,
        ViewSchema::ImageAnnotations,
        ViewSchema::PosesInFrame,
        ViewSchema::Errors,
        ViewSchema::Prediction,
    ];

    /// The schema's name (its JSON schema's title).
    pub fn name(self) -> &'static str {
        match self {
            ViewSchema::RawImage => "foxglove.RawImage",
            ViewSchema::CompressedImage => "foxglove.CompressedImage",
            ViewSchema::ImageAnnotations => "foxglove.ImageAnnotations",
            ViewSchema::PosesInFrame => "foxglove.PosesInFrame",
            ViewSchema::Errors => "uvs.view.Errors",
            ViewSchema::Prediction => "uvs.view.Prediction",
        }
    }

    /// The JSON schema, as published (Foxglove's) or as uvs defines it.
    pub fn json(self) -> &'static str {
        match self {
            ViewSchema::RawImage => include_str!("../schemas/foxglove/foxglove.RawImage.json"),
            ViewSchema::CompressedImage => {
                include_str!("../schemas/foxglove/foxglove.CompressedImage.json")
            }
            ViewSchema::ImageAnnotations => {
                include_str!("../schemas/foxglove/foxglove.ImageAnnotations.json")
            }
            ViewSchema::PosesInFrame => {
                include_str!("../schemas/foxglove/foxglove.PosesInFrame.json")
            }
            ViewSchema::Errors => include_str!("../schemas/uvs/uvs.view.Errors.json"),
            ViewSchema::Prediction => include_str!("../schemas/uvs/uvs.view.Prediction.json"),
        }
    }
}

/// A message of a view channel.
pub trait ViewMessage: Serialize {
    /// Its schema.
    const SCHEMA: ViewSchema;
}

/// A time (`time` in Foxglove's schemas).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Time {
    /// Whole seconds.
    pub sec: u64,
    /// Nanoseconds within the second.
    pub nsec: u32,
}

impl Time {
    /// A CLOCK_MONOTONIC stamp, ns.
    pub fn from_ns(ns: u64) -> Self {
        Self {
            sec: ns / 1_000_000_000,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

/// An image point, px (`foxglove.Point2`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Point2 {
    /// Column.
    pub x: f64,
    /// Row.
    pub y: f64,
}

impl From<[f64; 2]> for Point2 {
    fn from([x, y]: [f64; 2]) -> Self {
        Self { x, y }
    }
}

/// A colour, components 0 to 1 (`foxglove.Color`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Color {
    /// Red.
    pub r: f64,
    /// Green.
    pub g: f64,
    /// Blue.
    pub b: f64,
    /// Alpha.
    pub a: f64,
}

impl Color {
    /// An opaque colour.
    pub const fn rgb(r: f64, g: f64, b: f64) -> Self {
        Self { r, g, b, a: 1.0 }
    }
    /// No colour (no fill).
    pub const CLEAR: Color = Color {
        r: 0.0,
        g: 0.0,
        b: 0.0,
        a: 0.0,
    };
}

fn base64<S: Serializer>(bytes: &[u8], s: S) -> Result<S::Ok, S::Error> {
    use base64::Engine;
    s.serialize_str(&base64::engine::general_purpose::STANDARD.encode(bytes))
}

/// An uncompressed image (`foxglove.RawImage`).
#[derive(Debug, Clone, Serialize)]
pub struct RawImage<'a> {
    /// Capture time.
    pub timestamp: Time,
    /// The camera's frame.
    pub frame_id: &'a str,
    /// Pixels per row.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `rgb8` or `mono8`.
    pub encoding: &'a str,
    /// Bytes per row.
    pub step: u32,
    /// The pixels (base64 in the JSON).
    #[serde(serialize_with = "base64")]
    pub data: &'a [u8],
}

impl ViewMessage for RawImage<'_> {
    const SCHEMA: ViewSchema = ViewSchema::RawImage;
}

/// A compressed image (`foxglove.CompressedImage`).
#[derive(Debug, Clone, Serialize)]
pub struct CompressedImage<'a> {
    /// Capture time.
    pub timestamp: Time,
    /// The camera's frame.
    pub frame_id: &'a str,
    /// The encoded image (base64 in the JSON).
    #[serde(serialize_with = "base64")]
    pub data: &'a [u8],
    /// `jpeg`.
    pub format: &'a str,
}

impl ViewMessage for CompressedImage<'_> {
    const SCHEMA: ViewSchema = ViewSchema::CompressedImage;
}

/// A circle over an image (`foxglove.CircleAnnotation`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CircleAnnotation {
    /// The image's time.
    pub timestamp: Time,
    /// Centre, px.
    pub position: Point2,
    /// Diameter, px.
    pub diameter: f64,
    /// Line width, px.
    pub thickness: f64,
    /// Fill.
    pub fill_color: Color,
    /// Outline.
    pub outline_color: Color,
}

/// Points or lines over an image (`foxglove.PointsAnnotation`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PointsAnnotation {
    /// The image's time.
    pub timestamp: Time,
    /// 1 points, 2 line loop, 3 line strip, 4 line list.
    #[serde(rename = "type")]
    pub kind: u8,
    /// The points, px.
    pub points: Vec<Point2>,
    /// Outline colour.
    pub outline_color: Color,
    /// Per-point outline colours (empty: `outline_color`).
    pub outline_colors: Vec<Color>,
    /// Fill colour.
    pub fill_color: Color,
    /// Line width, px.
    pub thickness: f64,
}

/// [`PointsAnnotation::kind`] of a list of separate lines (pairs of points).
pub const LINE_LIST: u8 = 4;

/// Text over an image (`foxglove.TextAnnotation`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TextAnnotation {
    /// The image's time.
    pub timestamp: Time,
    /// Bottom-left of the text, px.
    pub position: Point2,
    /// The text.
    pub text: String,
    /// Font size, px.
    pub font_size: f64,
    /// Text colour.
    pub text_color: Color,
    /// Background colour.
    pub background_color: Color,
}

/// What is drawn over one image (`foxglove.ImageAnnotations`).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ImageAnnotations {
    /// Circles.
    pub circles: Vec<CircleAnnotation>,
    /// Points and lines.
    pub points: Vec<PointsAnnotation>,
    /// Texts.
    pub texts: Vec<TextAnnotation>,
}

impl ViewMessage for ImageAnnotations {
    const SCHEMA: ViewSchema = ViewSchema::ImageAnnotations;
}

/// A position in 3-D, m (`foxglove.Vector3`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// An orientation (`foxglove.Quaternion`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

/// A pose (`foxglove.Pose`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Pose {
    /// Position, m.
    pub position: Vector3,
    /// Orientation.
    pub orientation: Quaternion,
}

impl Pose {
    /// A pose on the plane z = 0: a position in mm and a heading about z, rad.
    pub fn planar(mm: [f64; 2], heading: f64) -> Self {
        let half = 0.5 * heading;
        Self {
            position: Vector3 {
                x: mm[0] / 1000.0,
                y: mm[1] / 1000.0,
                z: 0.0,
            },
            orientation: Quaternion {
                x: 0.0,
                y: 0.0,
                z: half.sin(),
                w: half.cos(),
            },
        }
    }
}

/// A path (`foxglove.PosesInFrame`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PosesInFrame<'a> {
    /// The time of its newest pose.
    pub timestamp: Time,
    /// [`WORLD`].
    pub frame_id: &'a str,
    /// The poses, oldest first.
    pub poses: &'a [Pose],
}

impl ViewMessage for PosesInFrame<'_> {
    const SCHEMA: ViewSchema = ViewSchema::PosesInFrame;
}

/// One tick's errors through the true camera (`uvs.view.Errors`): the `steps.csv` columns of the
/// same names.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Errors {
    /// When the tick began.
    pub timestamp: Time,
    /// The run.
    pub run: u64,
    /// The tick.
    pub tick: u64,
    /// ‖robot − target‖ on the plane, mm.
    pub workspace_err_mm: f64,
    /// ‖image(robot) − image(target)‖ through the true camera, px (NaN: null).
    pub image_err_px: f64,
    /// ‖Ĵ − J‖_F / ‖J‖_F (NaN: null).
    pub jacobian_rel_err: f64,
}

impl ViewMessage for Errors {
    const SCHEMA: ViewSchema = ViewSchema::Errors;
}

/// One frame's prediction against what it showed (`uvs.view.Prediction`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Prediction {
    /// The frame's capture time.
    pub timestamp: Time,
    /// The run.
    pub run: u64,
    /// The frame's tick.
    pub tick: u64,
    /// The frame's number.
    pub frame_seq: u64,
    /// The estimator's robot position for that tick, px.
    pub predicted_robot: Option<Point2>,
    /// The estimator's target position for that tick, px.
    pub predicted_target: Option<Point2>,
    /// The robot as the frame showed it (once it arrived), px.
    pub observed_robot: Option<Point2>,
    /// The target as the frame showed it, px.
    pub observed_target: Option<Point2>,
    /// The robot's true image position, px.
    pub true_robot: Option<Point2>,
    /// The target's true image position, px.
    pub true_target: Option<Point2>,
    /// ‖predicted − observed‖ of the robot, px.
    pub robot_error_px: Option<f64>,
    /// ‖predicted − observed‖ of the target, px.
    pub target_error_px: Option<f64>,
    /// ‖predicted − true‖ of the robot, px.
    pub robot_true_error_px: Option<f64>,
}

impl ViewMessage for Prediction {
    const SCHEMA: ViewSchema = ViewSchema::Prediction;
}

/// The distance between two points, if both are there.
pub fn distance(a: Option<Point2>, b: Option<Point2>) -> Option<f64> {
    let (a, b) = (a?, b?);
    Some((a.x - b.x).hypot(a.y - b.y))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_schema_is_json_titled_by_its_name() {
        for s in ViewSchema::ALL {
            let v: serde_json::Value = serde_json::from_str(s.json()).unwrap();
            assert_eq!(v["title"], s.name(), "{s:?}");
            assert_eq!(v["type"], "object");
        }
    }

    #[test]
    fn messages_carry_every_field_their_schema_requires() {
        let t = Time::from_ns(3_000_000_007);
        assert_eq!((t.sec, t.nsec), (3, 7));
        let img = RawImage {
            timestamp: t,
            frame_id: CAMERA_FRAME,
            width: 2,
            height: 1,
            encoding: "mono8",
            step: 2,
            data: &[0, 255],
        };
        let errors = Errors {
            timestamp: t,
            run: 0,
            tick: 1,
            workspace_err_mm: 1.5,
            image_err_px: f64::NAN,
            jacobian_rel_err: 0.25,
        };
        let pose = [Pose::planar([1000.0, -500.0], std::f64::consts::PI)];
        let path = PosesInFrame {
            timestamp: t,
            frame_id: WORLD,
            poses: &pose,
        };
        let checks: [(ViewSchema, serde_json::Value); 4] = [
            (ViewSchema::RawImage, serde_json::to_value(&img).unwrap()),
            (ViewSchema::Errors, serde_json::to_value(errors).unwrap()),
            (
                ViewSchema::PosesInFrame,
                serde_json::to_value(&path).unwrap(),
            ),
            (
                ViewSchema::ImageAnnotations,
                serde_json::to_value(ImageAnnotations::default()).unwrap(),
            ),
        ];
        for (schema, msg) in checks {
            let doc: serde_json::Value = serde_json::from_str(schema.json()).unwrap();
            for field in doc["required"].as_array().unwrap() {
                assert!(
                    msg.get(field.as_str().unwrap()).is_some(),
                    "{schema:?} lacks {field}: {msg}"
                );
            }
        }
        let img = serde_json::to_value(&img).unwrap();
        assert_eq!(img["data"], "AP8=");
        let errors = serde_json::to_value(errors).unwrap();
        assert!(errors["image_err_px"].is_null());
        let p = serde_json::to_value(&path).unwrap();
        assert_eq!(p["poses"][0]["position"]["x"], 1.0);
        assert!((p["poses"][0]["orientation"]["z"].as_f64().unwrap() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_distance_needs_both_points() {
        let a = Some(Point2 { x: 0.0, y: 0.0 });
        let b = Some(Point2 { x: 3.0, y: 4.0 });
        assert_eq!(distance(a, b), Some(5.0));
        assert_eq!(distance(a, None), None);
    }
}
