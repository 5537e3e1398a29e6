//! `vcp predict MODEL CSV`: an Extra-Trees model's predictions for the rows of a CSV file.

use crate::UsageError;
use crate::cli::PredictArgs;
use std::fmt::Write as _;
use vcp_core::trees::{Columns, Forest, ForestKind, features_from_csv};

pub fn predict(args: PredictArgs) -> anyhow::Result<()> {
    let (model_file, columns_file) = if args.model.is_dir() {
        (
            args.model.join("model.bin"),
            args.model.join("columns.json"),
        )
    } else {
        let dir = args.model.parent().unwrap_or(std::path::Path::new("."));
        (args.model.clone(), dir.join("columns.json"))
    };
    let forest = Forest::load(&model_file)
        .map_err(|e| UsageError(format!("cannot use model {}: {e}", model_file.display())))?;
    let columns: Columns = std::fs::read_to_string(&columns_file)
        .map_err(|e| e.to_string())
        .and_then(|text| serde_json::from_str(&text).map_err(|e| e.to_string()))
        .map_err(|e| {
            UsageError(format!(
                "cannot read {} (written by an extra-trees job trained on a CSV): {e}",
                columns_file.display()
            ))
        })?;
    if columns.features.len() != forest.n_features() {
        return Err(UsageError(format!(
            "{} names {} attributes but the model has {}",
            columns_file.display(),
            columns.features.len(),
            forest.n_features()
        ))
        .into());
    }
    let text = vcp_core::limits::read_text_bounded(&args.csv, vcp_core::limits::MAX_CSV_BYTES)
        .map_err(|e| UsageError(format!("cannot read {}: {e}", args.csv.display())))?;
    let features = features_from_csv(&text, &columns.features)
        .map_err(|e| UsageError(format!("{}: {e}", args.csv.display())))?;
    let mut out = format!("{}\n", columns.target);
    match forest.kind() {
        ForestKind::Regression => {
            for y in forest.predict(&features)? {
                let _ = writeln!(out, "{y}");
            }
        }
        ForestKind::Classification { .. } => {
            for label in forest.predict_classes(&features)? {
                let name = columns
                    .classes
                    .get(label as usize)
                    .cloned()
                    .unwrap_or_else(|| label.to_string());
                let _ = writeln!(out, "{name}");
            }
        }
    }
    match &args.out {
        Some(path) => {
            std::fs::write(path, &out)
                .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
            eprintln!("{} predictions in {}", features.n_rows(), path.display());
        }
        None => print!("{out}"),
    }
    Ok(())
}
