//! The extractor's centroids on noise-free renders sit within 0.05 px of the true projection of
//! each marker's centre, across the workspace, with and without lens distortion; an off-image
//! marker is reported as not found.

use uvs_core::Vec2;
use uvs_core::camera::{Camera, Distortion, Intrinsics, Pose};
use uvs_core::image::{FrameGeometry, PixelFormat};
use uvs_features::{ColorRange, ExtractorConfig, FeatureExtractor, MarkerSpec, NotFound, Polarity};
use uvs_sim::render::{MarkerStyle, RenderConfig, SceneRenderer};

fn camera(k1: f64) -> Camera {
    Camera::new(
        Intrinsics {
            fx: 640.0,
            fy: 640.0,
            cx: 320.0,
            cy: 240.0,
        },
        Distortion {
            k1,
            ..Default::default()
        },
        Pose {
            position: [0.0, -700.0, 1500.0],
            look_at: [0.0, 500.0, 0.0],
        },
    )
    .unwrap()
}

fn render_config(format: PixelFormat, noise: f64) -> RenderConfig {
    let (robot_ch, target_ch, target_amp, bg) = match format {
        PixelFormat::Rgb8 => (0, 1, 180, [40, 40, 40]),
        PixelFormat::Mono8 => (0, 0, -100, [128, 128, 128]),
    };
    RenderConfig {
        background: bg,
        noise_sigma: noise,
        supersample: 8,
        robot: MarkerStyle {
            diameter_mm: 30.0,
            channel: robot_ch,
            amplitude: if format == PixelFormat::Mono8 {
                100
            } else {
                180
            },
        },
        target: MarkerStyle {
            diameter_mm: 30.0,
            channel: target_ch,
            amplitude: target_amp,
        },
    }
}

fn extractor(format: PixelFormat) -> FeatureExtractor {
    let target = match format {
        PixelFormat::Rgb8 => MarkerSpec {
            channel: 1,
            polarity: Polarity::Bright,
            color: None,
        },
        PixelFormat::Mono8 => MarkerSpec {
            channel: 0,
            polarity: Polarity::Dark,
            color: None,
        },
    };
    FeatureExtractor::new(ExtractorConfig {
        target,
        ..Default::default()
    })
}

fn worst_error(k1: f64, format: PixelFormat) -> f64 {
    worst_error_through(k1, format, None)
}

/// The worst centroid error over the workspace's five poses; `jpeg`: each frame crosses as a
/// JPEG of that quality first (encoded and decoded, as on a link between hosts).
fn worst_error_through(k1: f64, format: PixelFormat, jpeg: Option<u8>) -> f64 {
    worst_error_of(&mut extractor(format), k1, format, jpeg, 0.0)
}

/// [`worst_error_through`] with extractor `ex` on renders of image noise σ = `noise`.
fn worst_error_of(
    ex: &mut FeatureExtractor,
    k1: f64,
    format: PixelFormat,
    jpeg: Option<u8>,
    noise: f64,
) -> f64 {
    let cam = camera(k1);
    let g = FrameGeometry::packed(640, 480, format);
    let mut renderer = SceneRenderer::new(cam.clone(), g, render_config(format, noise), 0);
    let mut frame = vec![0u8; g.byte_len().unwrap()];
    let mut worst: f64 = 0.0;
    for &(rx, ry) in &[
        (0.0, 0.0),
        (-250.0, 300.0),
        (230.0, 950.0),
        (37.3, 611.9),
        (-120.4, 820.6),
    ] {
        let robot = Vec2::new(rx, ry);
        let target = Vec2::new(-rx * 0.5 + 60.0, 480.0 + 0.3 * ry);
        renderer.render(&robot, &target, &mut frame).unwrap();
        if let Some(q) = jpeg {
            let mut bytes = Vec::new();
            uvs_jpeg::encode(&g, &frame, q, &mut bytes).unwrap();
            uvs_jpeg::decode_into(&bytes, &g, &mut frame).unwrap();
        }
        let d = ex.extract(&g, &frame).unwrap();
        for (pos, det) in [(robot, d.robot), (target, d.target)] {
            let truth = cam.project_plane(&pos).unwrap();
            let det = det.unwrap_or_else(|e| panic!("{pos} not found: {e:?}"));
            worst = worst.max((det.centroid - truth).norm());
        }
    }
    eprintln!(
        "k1 = {k1}, {format:?}, jpeg {jpeg:?}, noise {noise}: worst centroid error {worst:.4} px"
    );
    worst
}

/// Colour markers: the rendered robot is red (R 220 on grey 40) and the target green; where
/// they overlap the pixels are yellow, which both ranges take in.
fn colour_extractor(hsv: bool) -> FeatureExtractor {
    let (robot, target) = if hsv {
        (
            ColorRange::Hsv {
                hue_deg: [300.0, 75.0],
                saturation: [0.35, 1.0],
                value: [0.35, 1.0],
            },
            ColorRange::Hsv {
                hue_deg: [45.0, 180.0],
                saturation: [0.35, 1.0],
                value: [0.35, 1.0],
            },
        )
    } else {
        (
            ColorRange::Rgb {
                r: [130, 255],
                g: [0, 255],
                b: [0, 100],
            },
            ColorRange::Rgb {
                r: [0, 255],
                g: [130, 255],
                b: [0, 100],
            },
        )
    };
    let by = |color| MarkerSpec {
        channel: 0,
        polarity: Polarity::Bright,
        color: Some(color),
    };
    FeatureExtractor::new(ExtractorConfig {
        robot: by(robot),
        target: by(target),
        ..Default::default()
    })
}

/// A colour marker's centroid is the mean of its in-range pixels (a binary mask, as image
/// moments of a threshold are): the anti-aliased edge counts all or nothing, so these ~12 px
/// disks sit within 0.2 px (0.15-0.17 measured), not the 0.05 px of the signal-weighted
/// channel markers.
#[test]
fn colour_markers_by_hsv_or_channel_ranges_find_the_rendered_disks() {
    for hsv in [false, true] {
        // Noise-free, noisy, and noisy through JPEG at the default quality.
        for (noise, jpeg, bound) in [(0.0, None, 0.2), (2.0, None, 0.2), (2.0, Some(90), 0.3)] {
            let e = worst_error_of(
                &mut colour_extractor(hsv),
                0.0,
                PixelFormat::Rgb8,
                jpeg,
                noise,
            );
            assert!(
                e < bound,
                "hsv {hsv}, noise {noise}, jpeg {jpeg:?}: worst centroid error {e} px"
            );
        }
    }
}

#[test]
fn centroids_match_the_true_projection_without_distortion() {
    let e = worst_error(0.0, PixelFormat::Rgb8);
    assert!(e < 0.05, "worst centroid error {e} px");
}

#[test]
fn centroids_match_the_true_projection_with_distortion() {
    let e = worst_error(-0.2, PixelFormat::Rgb8);
    assert!(e < 0.05, "worst centroid error {e} px");
}

#[test]
fn mono_frames_with_bright_robot_and_dark_target_work_too() {
    let e = worst_error(0.0, PixelFormat::Mono8);
    assert!(e < 0.05, "worst centroid error {e} px");
}

#[test]
fn noisy_renders_stay_sub_pixel() {
    let cam = camera(0.0);
    let g = FrameGeometry::packed(640, 480, PixelFormat::Rgb8);
    let mut renderer = SceneRenderer::new(cam.clone(), g, render_config(PixelFormat::Rgb8, 3.0), 5);
    let mut ex = extractor(PixelFormat::Rgb8);
    let mut frame = vec![0u8; g.byte_len().unwrap()];
    let robot = Vec2::new(40.0, 500.0);
    let mut errs = Vec::new();
    for _ in 0..20 {
        renderer
            .render(&robot, &Vec2::new(-100.0, 700.0), &mut frame)
            .unwrap();
        let d = ex.extract(&g, &frame).unwrap().robot.unwrap();
        errs.push((d.centroid - cam.project_plane(&robot).unwrap()).norm());
    }
    let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
    eprintln!("noise sigma 3: rms centroid error {rms:.4} px");
    // README: RMS 0.030 px with σ = 3 gray levels (and the steady-state figures on rendered
    // frames rest on it); twice that is the bound.
    assert!(
        rms < 0.06,
        "rms centroid error with σ = 3 levels of noise: {rms} px"
    );
}

#[test]
fn off_image_and_tiny_markers_are_not_found() {
    let cam = camera(0.0);
    let g = FrameGeometry::packed(640, 480, PixelFormat::Rgb8);
    let mut cfg = render_config(PixelFormat::Rgb8, 0.0);
    let mut renderer = SceneRenderer::new(cam.clone(), g, cfg, 0);
    let mut ex = extractor(PixelFormat::Rgb8);
    let mut frame = vec![0u8; g.byte_len().unwrap()];
    // Far outside the field of view.
    renderer
        .render(&Vec2::new(5000.0, 0.0), &Vec2::new(0.0, 500.0), &mut frame)
        .unwrap();
    let d = ex.extract(&g, &frame).unwrap();
    assert_eq!(d.robot, Err(NotFound::NoBlob));
    assert!(d.target.is_ok());
    // Half out of the image: cut at the border.
    let edge = cam.back_project(&Vec2::new(0.0, 240.0), 0.0).unwrap();
    renderer
        .render(&edge, &Vec2::new(0.0, 500.0), &mut frame)
        .unwrap();
    assert_eq!(
        ex.extract(&g, &frame).unwrap().robot,
        Err(NotFound::AtBorder)
    );
    // Too small to trust.
    cfg.robot.diameter_mm = 4.0;
    let mut renderer = SceneRenderer::new(cam, g, cfg, 0);
    renderer
        .render(&Vec2::new(0.0, 500.0), &Vec2::new(100.0, 500.0), &mut frame)
        .unwrap();
    let d = ex.extract(&g, &frame).unwrap();
    assert!(
        matches!(d.robot, Err(NotFound::TooSmall | NotFound::NoBlob)),
        "{:?}",
        d.robot
    );
}

/// Frames that crossed as JPEG at the default quality (90) keep the extractor's accuracy; at
/// lower qualities the figures are printed (README: link compression).
#[test]
fn centroids_survive_jpeg_at_the_default_quality() {
    for q in [50, 75] {
        worst_error_through(0.0, PixelFormat::Rgb8, Some(q));
    }
    let e = worst_error_through(0.0, PixelFormat::Rgb8, Some(uvs_jpeg::DEFAULT_QUALITY));
    assert!(e < 0.05, "worst centroid error through JPEG {e} px");
    let e = worst_error_through(0.0, PixelFormat::Mono8, Some(uvs_jpeg::DEFAULT_QUALITY));
    assert!(e < 0.05, "mono, worst centroid error through JPEG {e} px");
}
