//! Rendering a 640×480 frame with noise (mono8 and rgb8) into a preallocated buffer.

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use uvs_core::Vec2;
use uvs_core::camera::Camera;
use uvs_core::image::{FrameGeometry, PixelFormat};
use uvs_sim::render::{MarkerStyle, RenderConfig, SceneRenderer};

fn camera() -> Camera {
    Camera::example(-0.2).expect("valid camera")
}

fn bench(c: &mut Criterion) {
    // What the noise costs apart: the seeded generator's bytes for one rgb8 frame.
    let mut rng = uvs_sim::rng::SimRng::new(1, uvs_sim::rng::Stream::Image);
    let mut bytes = vec![0u8; 640 * 480 * 3];
    c.bench_function("noise bytes for 640x480 rgb8 (ChaCha8)", |b| {
        b.iter(|| {
            rng.fill_bytes(&mut bytes);
            black_box(bytes[1000])
        })
    });
    for format in [PixelFormat::Mono8, PixelFormat::Rgb8] {
        let g = FrameGeometry::packed(640, 480, format);
        let target_channel = if format == PixelFormat::Rgb8 { 1 } else { 0 };
        let config = RenderConfig {
            background: [40, 40, 40],
            noise_sigma: 2.0,
            supersample: 8,
            robot: MarkerStyle {
                diameter_mm: 30.0,
                channel: 0,
                amplitude: 180,
            },
            target: MarkerStyle {
                diameter_mm: 30.0,
                channel: target_channel,
                amplitude: 120,
            },
        };
        let mut r = SceneRenderer::new(camera(), g, config, 1);
        let mut frame = vec![0u8; g.byte_len().expect("valid geometry")];
        let mut k = 0.0f64;
        c.bench_function(&format!("render 640x480 {format:?} with noise"), |b| {
            b.iter(|| {
                k += 1.0;
                let robot = Vec2::new(100.0 * (k * 0.01).sin(), 500.0);
                r.render(&robot, &Vec2::new(0.0, 700.0), &mut frame)
                    .expect("frame fits");
                black_box(frame[1000])
            })
        });
        // What the real-time camera spends at an exposure: its background was drawn ahead (untimed).
        c.bench_function(
            &format!("markers on 640x480 {format:?}, background drawn ahead"),
            |b| {
                b.iter_custom(|iters| {
                    let mut spent = std::time::Duration::ZERO;
                    for _ in 0..iters {
                        r.background(&mut frame).expect("frame fits");
                        k += 1.0;
                        let robot = Vec2::new(100.0 * (k * 0.01).sin(), 500.0);
                        let t = std::time::Instant::now();
                        r.markers(&robot, &Vec2::new(0.0, 700.0), &mut frame)
                            .expect("frame fits");
                        spent += t.elapsed();
                        black_box(frame[1000]);
                    }
                    spent
                })
            },
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
