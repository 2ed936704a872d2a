//! Feature extraction on a rendered, noisy 640×480 frame (mono8 and rgb8).

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use uvs_core::Vec2;
use uvs_core::camera::Camera;
use uvs_core::image::{FrameGeometry, PixelFormat};
use uvs_features::{ExtractorConfig, FeatureExtractor, MarkerSpec, Polarity};
use uvs_sim::render::{MarkerStyle, RenderConfig, SceneRenderer};

fn bench(c: &mut Criterion) {
    let camera = Camera::example(0.0).expect("valid camera");
    for format in [PixelFormat::Mono8, PixelFormat::Rgb8] {
        let g = FrameGeometry::packed(640, 480, format);
        let (bg, tch, tamp, tpol) = match format {
            PixelFormat::Mono8 => (128, 0, -100, Polarity::Dark),
            PixelFormat::Rgb8 => (40, 1, 180, Polarity::Bright),
        };
        let config = RenderConfig {
            background: [bg; 3],
            noise_sigma: 2.0,
            supersample: 8,
            robot: MarkerStyle {
                diameter_mm: 30.0,
                channel: 0,
                amplitude: 100,
            },
            target: MarkerStyle {
                diameter_mm: 30.0,
                channel: tch,
                amplitude: tamp,
            },
        };
        let mut r = SceneRenderer::new(camera.clone(), g, config, 1);
        let mut frame = vec![0u8; g.byte_len().expect("valid geometry")];
        r.render(
            &Vec2::new(50.0, 400.0),
            &Vec2::new(-100.0, 700.0),
            &mut frame,
        )
        .expect("frame fits");
        let mut ex = FeatureExtractor::new(ExtractorConfig {
            target: MarkerSpec {
                channel: tch,
                polarity: tpol,
                color: None,
            },
            ..Default::default()
        });
        assert!(ex.extract(&g, &frame).expect("valid").robot.is_ok());
        c.bench_function(&format!("extract 640x480 {format:?}"), |b| {
            b.iter(|| black_box(ex.extract(&g, black_box(&frame)).expect("valid")))
        });
        if format == PixelFormat::Rgb8 {
            // The same frame, both markers found by colour (HSV ranges).
            let by_hue = |hue_deg| MarkerSpec {
                channel: 0,
                polarity: Polarity::Bright,
                color: Some(uvs_features::ColorRange::Hsv {
                    hue_deg,
                    saturation: [0.35, 1.0],
                    value: [0.35, 1.0],
                }),
            };
            let mut ex = FeatureExtractor::new(ExtractorConfig {
                robot: by_hue([300.0, 75.0]),
                target: by_hue([45.0, 180.0]),
                ..Default::default()
            });
            let d = ex.extract(&g, &frame).expect("valid");
            assert!(d.robot.is_ok() && d.target.is_ok(), "{d:?}");
            c.bench_function("extract 640x480 Rgb8 by colour (hsv)", |b| {
                b.iter(|| black_box(ex.extract(&g, black_box(&frame)).expect("valid")))
            });
        }
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
