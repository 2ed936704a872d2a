//! The view channels of a recording ([`uvs_record::view`]): what the recorder makes, as it
//! records, of the samples it takes, for a viewer such as Foxglove.
//!
//! A camera frame (`uvs/frame`, or a direct camera's `uvs/observed`) opens a slot for its tick;
//! the slot is closed when the features of that frame arrive (`uvs/features`, h ticks later) or
//! when a later frame's do (the frame's features were lost): then the estimator's positions for
//! the frame's tick are drawn over the frame beside the observed and, with the run's config, the
//! true positions (`view/annotations`), and compared in numbers (`view/prediction`). Every tick
//! with its truth and estimate gives its errors (`view/errors`, as `steps.csv` measures them);
//! the paths so far are written every 50 ticks and at the run's end. A frame's image, drawing
//! and prediction are written together when its slot closes: at the time the estimator could
//! have seen it, stamped with its capture time, so log times never go back.

use anyhow::Result;
use std::collections::BTreeMap;
use uvs_core::camera::Camera;
use uvs_core::metrics::StepErrors;
use uvs_core::{Mat2, Vec2};
use uvs_msg::{EstimateMsg, Features, FrameHeader, Truth};
use uvs_record::view::{
    self, CircleAnnotation, Color, CompressedImage, Errors, ImageAnnotations, LINE_LIST, Point2,
    PointsAnnotation, Pose, PosesInFrame, Prediction, RawImage, TextAnnotation, Time,
};

/// How the camera's frames are shown.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ViewImage {
    /// As JPEG (`foxglove.CompressedImage`) of this quality.
    Jpeg(u8),
    /// Uncompressed (`foxglove.RawImage`).
    Raw,
    /// Not at all (annotations then have nothing to be drawn over, and are not written).
    None,
}

impl std::str::FromStr for ViewImage {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "jpeg" => Ok(ViewImage::Jpeg(VIEW_QUALITY)),
            "raw" => Ok(ViewImage::Raw),
            "none" => Ok(ViewImage::None),
            _ => Err(format!("{s:?}: expected jpeg, raw or none")),
        }
    }
}

/// The JPEG quality of the view's frames: below 90 the encoder subsamples the colours, which
/// takes less CPU per frame; enough to look at.
pub const VIEW_QUALITY: u8 = 75;

/// What the view shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ViewOptions {
    /// How frames are shown.
    pub image: ViewImage,
    /// Every how many camera frames one is shown (1: every one).
    pub every: u64,
}

/// Ticks after which a frame whose features never came is written without them.
const STALE_TICKS: u64 = 64;
/// Every how many ticks the paths are written.
const PATH_TICKS: u64 = 50;
/// Poses a path keeps at most (beyond, every other one is dropped).
const PATH_POSES: usize = 1000;

/// A frame waiting for its features.
#[derive(Debug)]
struct Slot {
    tick: u64,
    capture_ns: u64,
    image: Option<Shown>,
    observed: Option<Features>,
}

/// A frame's image as it will be shown: JPEG, or its pixels.
#[derive(Debug)]
struct Shown {
    data: Vec<u8>,
    raw: Option<uvs_core::image::FrameGeometry>,
}

/// A tick's truth and estimate.
#[derive(Debug, Clone, Copy, Default)]
struct TickSlot {
    truth: Option<Truth>,
    estimate: Option<EstimateMsg>,
}

/// A path, thinned as it grows.
#[derive(Debug, Default)]
struct Path {
    poses: Vec<Pose>,
    stride: u64,
    seen: u64,
}

impl Path {
    fn push(&mut self, pose: Pose) {
        self.stride = self.stride.max(1);
        if self.seen.is_multiple_of(self.stride) {
            self.poses.push(pose);
            if self.poses.len() > PATH_POSES {
                let mut i = 0;
                self.poses.retain(|_| {
                    i += 1;
                    i % 2 == 1
                });
                self.stride *= 2;
            }
        }
        self.seen += 1;
    }
}

type Writer = uvs_record::FileRecordWriter;

/// The view being made of a recording.
pub struct View {
    options: ViewOptions,
    camera: Option<Camera>,
    run: Option<u64>,
    /// By frame number, then the publisher's number: a real-time camera numbers a frame by the
    /// tick of its pose, so two exposures of one tick share a frame number.
    slots: BTreeMap<(u64, u64), Slot>,
    ticks: BTreeMap<u64, TickSlot>,
    newest_tick: u64,
    newest_estimate: Option<u64>,
    newest_observed: Option<u64>,
    frames_seen: u64,
    robot: Path,
    target: Path,
    path_tick: Option<u64>,
    newest_truth_ns: u64,
    spare: Vec<Vec<u8>>,
}

const OBSERVED: Color = Color::rgb(0.1, 0.9, 0.2);
const PREDICTED: Color = Color::rgb(1.0, 0.55, 0.0);
const TRUE: Color = Color::rgb(0.3, 0.6, 1.0);

impl View {
    /// A view; `camera` (from the run's config) gives the true positions and errors.
    pub fn new(options: ViewOptions, camera: Option<Camera>) -> Self {
        Self {
            options,
            camera,
            run: None,
            slots: BTreeMap::new(),
            ticks: BTreeMap::new(),
            newest_tick: 0,
            newest_estimate: None,
            newest_observed: None,
            frames_seen: 0,
            robot: Path::default(),
            target: Path::default(),
            path_tick: None,
            newest_truth_ns: 0,
            spare: Vec::new(),
        }
    }

    /// A sample of `run` came: a new run closes what is open of the one before. A late sample of
    /// a run before is not shown (false).
    fn enter(&mut self, out: &mut Writer, run: u64, log_ns: u64) -> Result<bool> {
        match self.run {
            Some(r) if run < r => return Ok(false),
            Some(r) if run > r => self.finish(out, log_ns)?,
            _ => {}
        }
        self.run = Some(run);
        Ok(true)
    }

    /// A camera frame (`uvs/frame`), with its pixels if they were kept.
    pub fn frame(
        &mut self,
        out: &mut Writer,
        log_ns: u64,
        frame: &FrameHeader,
        pixels: Option<&[u8]>,
    ) -> Result<()> {
        if frame.valid == 0 {
            return Ok(());
        }
        let Some(seq) = frame.header.frame() else {
            return Ok(());
        };
        if !self.enter(out, frame.run, log_ns)? {
            return Ok(());
        }
        let show = self.frames_seen.is_multiple_of(self.options.every.max(1));
        self.frames_seen += 1;
        let mut image = None;
        if let (true, Some(pixels), Some(geometry)) = (show, pixels, frame.geometry()) {
            let mut data = self.spare.pop().unwrap_or_default();
            match self.options.image {
                ViewImage::Jpeg(quality) => {
                    uvs_jpeg::encode(&geometry, pixels, quality, &mut data)?;
                    image = Some(Shown { data, raw: None });
                }
                ViewImage::Raw => {
                    let len = geometry.stride as usize * geometry.height as usize;
                    data.clear();
                    data.extend_from_slice(&pixels[..len.min(pixels.len())]);
                    image = Some(Shown {
                        data,
                        raw: Some(geometry),
                    });
                }
                ViewImage::None => self.spare.push(data),
            }
        }
        let key = (seq, frame.header.seq);
        self.open(key, frame.header.tick, frame.header.capture_ns, image);
        Ok(())
    }

    /// A direct camera's projection (`uvs/observed`): a frame without pixels.
    pub fn direct(&mut self, out: &mut Writer, log_ns: u64, f: &Features) -> Result<()> {
        let Some(seq) = f.header.frame() else {
            return Ok(());
        };
        if !self.enter(out, f.run, log_ns)? {
            return Ok(());
        }
        self.open(
            (seq, f.header.seq),
            f.header.tick,
            f.header.capture_ns,
            None,
        );
        Ok(())
    }

    fn open(&mut self, key: (u64, u64), tick: u64, capture_ns: u64, image: Option<Shown>) {
        self.slots.entry(key).or_insert(Slot {
            tick,
            capture_ns,
            image,
            observed: None,
        });
    }

    /// The features the estimator got (`uvs/features`): what their frame showed.
    pub fn features(&mut self, out: &mut Writer, log_ns: u64, f: &Features) -> Result<()> {
        let Some(seq) = f.header.frame() else {
            return Ok(());
        };
        if !self.enter(out, f.run, log_ns)? {
            return Ok(());
        }
        // The first frame of that number still without its features (two frames of a number
        // deliver two features, in order).
        if let Some(slot) = self
            .slots
            .range_mut((seq, 0)..=(seq, u64::MAX))
            .map(|(_, slot)| slot)
            .find(|slot| slot.observed.is_none())
        {
            slot.observed = Some(*f);
        }
        self.newest_observed = self.newest_observed.max(Some(seq));
        Ok(())
    }

    /// The truth of a tick (`uvs/truth`).
    pub fn truth(&mut self, out: &mut Writer, log_ns: u64, t: &Truth) -> Result<()> {
        if !self.enter(out, t.run, log_ns)? {
            return Ok(());
        }
        let tick = t.header.tick;
        self.newest_tick = self.newest_tick.max(tick);
        self.robot.push(Pose::planar(t.robot, t.heading));
        self.target.push(Pose::planar(t.target, 0.0));
        self.newest_truth_ns = t.header.tick_ns;
        if self.path_tick.is_none_or(|at| tick >= at + PATH_TICKS) {
            self.write_paths(out, log_ns)?;
            self.path_tick = Some(tick);
        }
        self.ticks.entry(tick).or_default().truth = Some(*t);
        self.errors(out, log_ns, tick)
    }

    /// The estimate of a tick (`uvs/estimate`).
    pub fn estimate(&mut self, out: &mut Writer, log_ns: u64, e: &EstimateMsg) -> Result<()> {
        if !self.enter(out, e.run, log_ns)? {
            return Ok(());
        }
        let tick = e.header.tick;
        self.newest_estimate = self.newest_estimate.max(Some(tick));
        self.ticks.entry(tick).or_default().estimate = Some(*e);
        self.errors(out, log_ns, tick)
    }

    /// Writes a tick's errors once its truth and estimate are both in.
    fn errors(&mut self, out: &mut Writer, log_ns: u64, tick: u64) -> Result<()> {
        let Some(TickSlot {
            truth: Some(t),
            estimate: Some(e),
        }) = self.ticks.get(&tick).copied()
        else {
            return Ok(());
        };
        let j = Mat2::new(e.jacobian[0], e.jacobian[1], e.jacobian[2], e.jacobian[3]);
        let (robot, target) = (Vec2::from(t.robot), Vec2::from(t.target));
        let measured = match &self.camera {
            Some(camera) => StepErrors::measure(camera, &robot, &target, Some(&j)),
            None => StepErrors {
                image_px: f64::NAN,
                workspace_mm: (robot - target).norm(),
                jacobian_rel: f64::NAN,
            },
        };
        let errors = Errors {
            timestamp: Time::from_ns(t.header.tick_ns),
            run: t.run,
            tick,
            workspace_err_mm: measured.workspace_mm,
            image_err_px: measured.image_px,
            jacobian_rel_err: measured.jacobian_rel,
        };
        out.write_view(view::topic::ERRORS, log_ns, t.header.tick_ns, &errors)?;
        Ok(())
    }

    /// After each pass over the taps: closes, oldest first, the frames whose features came (or
    /// a later frame's did: theirs were lost) once their tick's estimate is in (or a later
    /// tick's), and those too old to get them; forgets ticks no frame needs.
    pub fn settle(&mut self, out: &mut Writer, log_ns: u64) -> Result<()> {
        while let Some((&key, slot)) = self.slots.first_key_value() {
            let seq = key.0;
            let observed = slot.observed.is_some() || self.newest_observed.is_some_and(|s| s > seq);
            let estimated = self
                .ticks
                .get(&slot.tick)
                .is_some_and(|t| t.estimate.is_some())
                || self.newest_estimate.is_some_and(|t| t > slot.tick);
            let stale = slot.tick + STALE_TICKS < self.newest_tick;
            if !(observed && estimated || stale) {
                break;
            }
            let slot = self.slots.remove(&key).expect("the first slot");
            self.close(out, log_ns, seq, slot)?;
        }
        let keep_from = self
            .slots
            .values()
            .map(|s| s.tick)
            .min()
            .unwrap_or(self.newest_tick)
            .min(self.newest_tick.saturating_sub(STALE_TICKS));
        while self
            .ticks
            .first_key_value()
            .is_some_and(|(&t, _)| t < keep_from)
        {
            self.ticks.pop_first();
        }
        Ok(())
    }

    /// Writes a frame's image, its annotations and its prediction, at `log_ns`: when the
    /// estimator could have seen it (a viewer shows the delayed camera), stamped with its
    /// capture time.
    fn close(&mut self, out: &mut Writer, log_ns: u64, seq: u64, slot: Slot) -> Result<()> {
        let seen = slot.observed.as_ref();
        let at = self.ticks.get(&slot.tick).copied().unwrap_or_default();
        let point = |found: bool, p: [f64; 2]| found.then(|| Point2::from(p));
        let predicted = at
            .estimate
            .map(|e| (Point2::from(e.robot), Point2::from(e.target)));
        let observed = seen.map(|f| {
            (
                point(f.robot_found != 0, f.robot),
                point(f.target_found != 0, f.target),
            )
        });
        let true_px = |p: [f64; 2]| {
            self.camera
                .as_ref()
                .and_then(|c| c.project_plane(&Vec2::from(p)))
                .map(|v| Point2 { x: v.x, y: v.y })
        };
        let truth = at.truth.map(|t| (true_px(t.robot), true_px(t.target)));
        let prediction = Prediction {
            timestamp: Time::from_ns(slot.capture_ns),
            run: self.run.unwrap_or(0),
            tick: slot.tick,
            frame_seq: seq,
            predicted_robot: predicted.map(|p| p.0),
            predicted_target: predicted.map(|p| p.1),
            observed_robot: observed.and_then(|o| o.0),
            observed_target: observed.and_then(|o| o.1),
            true_robot: truth.and_then(|t| t.0),
            true_target: truth.and_then(|t| t.1),
            robot_error_px: view::distance(predicted.map(|p| p.0), observed.and_then(|o| o.0)),
            target_error_px: view::distance(predicted.map(|p| p.1), observed.and_then(|o| o.1)),
            robot_true_error_px: view::distance(predicted.map(|p| p.0), truth.and_then(|t| t.0)),
        };
        let (timestamp, publish) = (prediction.timestamp, slot.capture_ns);
        if let Some(image) = slot.image {
            match image.raw {
                None => {
                    let message = CompressedImage {
                        timestamp,
                        frame_id: view::CAMERA_FRAME,
                        data: &image.data,
                        format: "jpeg",
                    };
                    out.write_view(view::topic::CAMERA, log_ns, publish, &message)?;
                }
                Some(g) => {
                    let message = RawImage {
                        timestamp,
                        frame_id: view::CAMERA_FRAME,
                        width: g.width,
                        height: g.height,
                        encoding: match g.format {
                            uvs_core::image::PixelFormat::Mono8 => "mono8",
                            uvs_core::image::PixelFormat::Rgb8 => "rgb8",
                        },
                        step: g.stride,
                        data: &image.data,
                    };
                    out.write_view(view::topic::CAMERA, log_ns, publish, &message)?;
                }
            }
            self.spare.push(image.data);
            out.write_view(
                view::topic::ANNOTATIONS,
                log_ns,
                publish,
                &annotations(&prediction),
            )?;
        }
        out.write_view(view::topic::PREDICTION, log_ns, publish, &prediction)?;
        Ok(())
    }

    fn write_paths(&mut self, out: &mut Writer, log_ns: u64) -> Result<()> {
        let timestamp = Time::from_ns(self.newest_truth_ns);
        for (topic, path) in [
            (view::topic::ROBOT_PATH, &self.robot),
            (view::topic::TARGET_PATH, &self.target),
        ] {
            if path.poses.is_empty() {
                continue;
            }
            let message = PosesInFrame {
                timestamp,
                frame_id: view::WORLD,
                poses: &path.poses,
            };
            out.write_view(topic, log_ns, self.newest_truth_ns, &message)?;
        }
        Ok(())
    }

    /// The end of a run (or of the recording): closes every slot, writes the whole paths.
    pub fn finish(&mut self, out: &mut Writer, log_ns: u64) -> Result<()> {
        while let Some(((seq, _), slot)) = self.slots.pop_first() {
            self.close(out, log_ns, seq, slot)?;
        }
        self.write_paths(out, log_ns)?;
        self.ticks.clear();
        self.robot = Path::default();
        self.target = Path::default();
        (self.path_tick, self.newest_tick, self.frames_seen) = (None, 0, 0);
        (self.newest_estimate, self.newest_observed) = (None, None);
        Ok(())
    }
}

/// The markers of a frame's prediction: observed (green ring), predicted (orange ring, and a
/// line to the observed one), true (blue dot), with a legend.
fn annotations(p: &Prediction) -> ImageAnnotations {
    let timestamp = p.timestamp;
    let circle = |at: Point2, diameter: f64, colour: Color, filled: bool| CircleAnnotation {
        timestamp,
        position: at,
        diameter,
        thickness: 2.0,
        fill_color: if filled { colour } else { Color::CLEAR },
        outline_color: colour,
    };
    let mut a = ImageAnnotations::default();
    let mut lines = Vec::new();
    for (predicted, observed, truth) in [
        (p.predicted_robot, p.observed_robot, p.true_robot),
        (p.predicted_target, p.observed_target, p.true_target),
    ] {
        a.circles
            .extend(observed.map(|o| circle(o, 16.0, OBSERVED, false)));
        a.circles
            .extend(predicted.map(|o| circle(o, 10.0, PREDICTED, false)));
        a.circles.extend(truth.map(|o| circle(o, 4.0, TRUE, true)));
        if let (Some(from), Some(to)) = (predicted, observed) {
            lines.extend([from, to]);
        }
    }
    if !lines.is_empty() {
        a.points.push(PointsAnnotation {
            timestamp,
            kind: LINE_LIST,
            points: lines,
            outline_color: PREDICTED,
            outline_colors: Vec::new(),
            fill_color: Color::CLEAR,
            thickness: 1.0,
        });
    }
    for (i, (text, colour)) in [
        ("observed", OBSERVED),
        ("predicted", PREDICTED),
        ("true", TRUE),
    ]
    .into_iter()
    .enumerate()
    {
        a.texts.push(TextAnnotation {
            timestamp,
            position: Point2 {
                x: 8.0,
                y: 18.0 + 16.0 * i as f64,
            },
            text: text.to_owned(),
            font_size: 14.0,
            text_color: colour,
            background_color: Color {
                a: 0.6,
                ..Color::rgb(0.0, 0.0, 0.0)
            },
        });
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_are_thinned_to_a_bound_keeping_their_ends_spread() {
        let mut p = Path::default();
        for i in 0..10_000 {
            p.push(Pose::planar([i as f64, 0.0], 0.0));
        }
        assert!(
            p.poses.len() <= PATH_POSES && p.poses.len() > PATH_POSES / 2,
            "{}",
            p.poses.len()
        );
        assert_eq!(p.poses[0].position.x, 0.0);
        // Evenly spaced: every kept pose is `stride` ticks after the one before.
        let step = p.poses[1].position.x - p.poses[0].position.x;
        assert_eq!(step, p.stride as f64 / 1000.0);
        assert!(p.poses.last().unwrap().position.x > 9.0);
    }

    #[test]
    fn annotations_draw_what_is_known() {
        let at = |x| Some(Point2 { x, y: 1.0 });
        let p = Prediction {
            timestamp: Time::from_ns(5),
            run: 0,
            tick: 3,
            frame_seq: 3,
            predicted_robot: at(1.0),
            predicted_target: at(2.0),
            observed_robot: at(1.5),
            observed_target: None,
            true_robot: at(1.2),
            true_target: at(2.2),
            robot_error_px: Some(0.5),
            target_error_px: None,
            robot_true_error_px: Some(0.2),
        };
        let a = annotations(&p);
        // Robot: observed, predicted, true; target: predicted, true.
        assert_eq!(a.circles.len(), 5);
        assert_eq!(a.points.len(), 1);
        assert_eq!(a.points[0].points, vec![at(1.0).unwrap(), at(1.5).unwrap()]);
        assert_eq!(a.texts.len(), 3);
        assert!(a.circles.iter().all(|c| c.timestamp == p.timestamp));
    }

    #[test]
    fn two_frames_of_one_number_are_each_shown_with_their_own_features() {
        use uvs_msg::{Header, pixel_format};
        let path = std::env::temp_dir().join(format!("uvs-view-{}.mcap", std::process::id()));
        let mut out =
            uvs_record::RecordWriter::create(&path, &uvs_record::WriteOptions::default()).unwrap();
        let options = ViewOptions {
            image: ViewImage::Raw,
            every: 1,
        };
        let mut view = View::new(options, None);
        let header = |tick: u64, seq: u64, frame: u64| {
            let mut h = Header::new(tick);
            (h.seq, h.frame_seq) = (seq, frame);
            h
        };
        // A real-time camera's two exposures of tick 3's pose: frame number 3 twice.
        for seq in [0, 1] {
            let frame = FrameHeader {
                header: header(3, seq, 3),
                run: 0,
                width: 2,
                height: 1,
                stride: 2,
                format: pixel_format::MONO8,
                valid: 1,
                reserved: 0,
            };
            view.frame(&mut out, 10 + seq, &frame, Some(&[1, 2]))
                .unwrap();
        }
        for (seq, x) in [(0, 5.0), (1, 6.0)] {
            let f = Features {
                header: header(5, seq, 3),
                run: 0,
                robot: [x, 1.0],
                target: [0.0; 2],
                robot_found: 1,
                target_found: 0,
                reserved: [0; 6],
                bad_frames: 0,
            };
            view.features(&mut out, 20, &f).unwrap();
        }
        view.settle(&mut out, 30).unwrap();
        view.finish(&mut out, 40).unwrap();
        let summary = out.finish().unwrap();
        assert_eq!(summary.topics[view::topic::PREDICTION].messages, 2);
        assert_eq!(summary.topics[view::topic::CAMERA].messages, 2);
        let r = uvs_record::Recording::open(&path).unwrap();
        let mut observed = Vec::new();
        r.for_each_message(view::topic::PREDICTION, |_, m| {
            let v: serde_json::Value = serde_json::from_slice(m.data).unwrap();
            observed.push(v["observed_robot"]["x"].as_f64());
            Ok(())
        })
        .unwrap();
        assert_eq!(observed, [Some(5.0), Some(6.0)]);
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn view_images_parse() {
        assert_eq!("raw".parse::<ViewImage>(), Ok(ViewImage::Raw));
        assert_eq!(
            "jpeg".parse::<ViewImage>(),
            Ok(ViewImage::Jpeg(VIEW_QUALITY))
        );
        assert!(
            "png"
                .parse::<ViewImage>()
                .unwrap_err()
                .contains("jpeg, raw or none")
        );
    }
}
