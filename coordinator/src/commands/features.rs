//! `vcp features IMAGE [-o OUT.png]`: what the learner sees of an image.

use crate::UsageError;
use crate::cli::FeaturesArgs;
use vcp_core::vision::{FeatureConfig, draw_keypoints, extract_picture, load, save_png};

pub fn features(args: FeaturesArgs) -> anyhow::Result<()> {
    let mut table = toml::Table::new();
    // The options go through the same typed `[features]` section a job file uses, so names are
    // checked (and refused with the list of valid ones) in one place.
    table.insert(
        "detector".into(),
        toml::Value::String(args.detector.clone()),
    );
    table.insert(
        "descriptor".into(),
        toml::Value::String(args.descriptor.clone()),
    );
    table.insert(
        "max_keypoints".into(),
        toml::Value::Integer(args.max_keypoints as i64),
    );
    let config: FeatureConfig = toml::Value::Table(table)
        .try_into()
        .map_err(|e| UsageError(format!("invalid feature options: {e}")))?;
    let picture = load(&args.image).map_err(|e| UsageError(e.to_string()))?;
    let features = extract_picture(&picture, &config);
    println!(
        "{}: {} keypoints ({}×{}, {} {} descriptors of {} floats)",
        args.image.display(),
        features.len(),
        picture.rgb.width(),
        picture.rgb.height(),
        args.detector,
        args.descriptor,
        features.dim
    );
    if let Some(out) = &args.out {
        let mut drawn = picture.rgb.clone();
        draw_keypoints(&mut drawn, &features.keypoints);
        save_png(&drawn, out)?;
        println!("drawn in {}", out.display());
    }
    Ok(())
}
