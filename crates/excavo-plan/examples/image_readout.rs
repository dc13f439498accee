//! How much of the pile's height the rock world's camera images carry: records the auxiliary
//! images of fresh piles (as zhu-rocks' pretraining does) and prints a ridge reader's held-out R²
//! for RGB, height and both, over all points and where the bucket does not hide them.
//!
//! `cargo run --release -p excavo-plan --example image_readout [-- PILES [PRIMITIVES]]`
//! (default 200 piles of 5 random primitives, the quick profile's pretraining data).

use excavo_plan::baselines::PoseBounds;
use excavo_plan::image_readout::{PatchChannels, ReadoutConfig, patch_readout};
use excavo_plan::pretraining::{AuxiliaryDataConfig, collect_auxiliary};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let piles = args.next().map_or(Ok(200), |a| a.parse())?;
    let primitives = args.next().map_or(Ok(5), |a| a.parse())?;
    let data = AuxiliaryDataConfig {
        seed: 101,
        piles,
        primitives,
        threads: 2,
        spacing: 0.03,
        bounds: PoseBounds { min: [0.40, -0.03, 0.03, -0.3], max: [0.64, 0.03, 0.19, 0.8] },
        path: Default::default(),
        world: Default::default(),
    };
    data.validate()?;
    let samples = collect_auxiliary(&data, &mut |_| {})?;
    let config = ReadoutConfig::default();
    let mut lines = Vec::new();
    for visible in [false, true] {
        for channels in PatchChannels::ALL {
            let Some(r) = patch_readout(&samples, &data.world.camera, channels, visible, &config)?
            else {
                lines.push(format!("{:>13} patches: too few piles to measure", channels.name()));
                continue;
            };
            lines.push(format!(
                "{:>13} patches, {}: R² {:.3} ({} / {} points)",
                channels.name(),
                if visible { "bucket not hiding" } else { "all points" },
                r.r2,
                r.rows[0],
                r.rows[1]
            ));
        }
    }
    print_lines(&lines);
    Ok(())
}

/// The example's only output.
#[allow(clippy::print_stdout)]
fn print_lines(lines: &[String]) {
    for l in lines {
        println!("{l}");
    }
}
