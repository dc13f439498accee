//! Renders the figures of docs/: the overhead camera image the dynamics model sees (96 x 48,
//! shown 4x) and its height image, a larger overhead view, and a cross-section from the side of
//! a bucket jammed in the pile.
//!
//! `cargo run --release -p excavo-sim --example rocks_figures [-- OUT_DIR]` (default `docs`).

use std::path::PathBuf;

use excavo_sim::rocks::{
    BucketPose, Camera, CameraConfig, Primitive, RocksConfig, RocksWorld, Stream,
};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "docs".into()));
    std::fs::create_dir_all(&out)?;
    let config = RocksConfig::default();
    let mut world = RocksWorld::new(config, 2)?;
    let top = world.path_surface(0.0)(0.6);
    world.move_to(
        BucketPose { x: 0.6, y: 0.0, z: top + 0.01, pitch: 0.0 },
        0.05,
        Stream::Discard,
    )?;
    let (image, heights) = world.images();
    image.upscaled(4).write_png(&out.join("rocks_camera.png"))?;
    heights.to_gray(0.15).upscaled(4).write_png(&out.join("rocks_height.png"))?;
    let large = CameraConfig { resolution: [384, 256], fov_deg: 42.0, ..config.camera };
    world.render(&Camera::new(large)).write_png(&out.join("rocks_overhead.png"))?;
    // Straight down until the arm halts.
    let mut jammed = None;
    for _ in 0..12 {
        let e = world.execute(Primitive::ZMinus, Stream::Discard)?;
        if e.jammed {
            jammed = Some(e.after);
            break;
        }
    }
    let after = jammed.ok_or("the push did not jam")?;
    let pose = after.pose;
    let side = CameraConfig {
        resolution: [384, 256],
        position: [pose.x + 0.02, pose.y - 0.55, pose.z + 0.12],
        fov_deg: 32.0,
        light: [-0.3, -1.0, 0.8],
        ambient: 0.35,
        shadows: true,
    };
    let camera = Camera::look_at(side, [pose.x + 0.03, pose.y, pose.z + 0.01], [0.0, 0.0, 1.0]);
    world
        .render_section(&camera, pose.y - 0.5 * config.bucket.width)
        .write_png(&out.join("rocks_jam_side.png"))?;
    tracing_free_report(&out, &after);
    Ok(())
}

/// The one line this example prints: where the figures went and the jam they show.
#[allow(clippy::print_stdout)]
fn tracing_free_report(out: &std::path::Path, after: &excavo_sim::rocks::BucketState) {
    println!(
        "wrote {}/rocks_camera.png, rocks_height.png, rocks_overhead.png, rocks_jam_side.png (jam at z = {:.3} m, |F| = {:.1} N)",
        out.display(),
        after.pose.z,
        after.force_norm()
    );
}
