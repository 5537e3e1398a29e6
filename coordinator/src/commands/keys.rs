//! `vcp keys`: every key of a job kind's file, with its type, default and meaning.

use crate::cli::KeysArgs;
use crate::job_keys::{KeyInfo, job_kinds, keys as kind_keys};

pub fn keys(args: KeysArgs) -> anyhow::Result<()> {
    let kinds = match &args.kind {
        Some(kind) => vec![kind.as_str()],
        None => job_kinds(),
    };
    let mut listed = Vec::new();
    for kind in kinds {
        // clap only lets the kinds of `job_kinds` through.
        let keys = kind_keys(kind)
            .ok_or_else(|| anyhow::anyhow!("no job kind {kind:?}"))?
            .map_err(|e| anyhow::anyhow!("cannot read the defaults of {kind} jobs: {e:#}"))?;
        listed.push((kind, keys));
    }
    if args.json {
        let json: Vec<serde_json::Value> = listed
            .iter()
            .map(|(kind, keys)| serde_json::json!({ "kind": kind, "keys": keys }))
            .collect();
        println!("{}", serde_json::to_string_pretty(&json)?);
        return Ok(());
    }
    for (index, (kind, keys)) in listed.iter().enumerate() {
        if index > 0 {
            println!();
        }
        print!("{}", table(kind, keys));
    }
    Ok(())
}

/// The text `vcp keys KIND` prints: a heading, then one line per key.
pub fn table(kind: &str, keys: &[KeyInfo]) -> String {
    let key_width = keys
        .iter()
        .map(|k| k.key.chars().count())
        .max()
        .unwrap_or(0);
    let type_width = keys.iter().map(|k| k.ty.chars().count()).max().unwrap_or(0);
    let defaults: Vec<String> = keys.iter().map(KeyInfo::default_text).collect();
    let default_width = defaults
        .iter()
        .map(|d| d.chars().count())
        .max()
        .unwrap_or(0);
    let mut text = format!("{kind} job files (key, type, default, meaning):\n");
    for (info, default) in keys.iter().zip(&defaults) {
        let line = format!(
            "  {:key_width$}  {:type_width$}  {:default_width$}  {}",
            info.key, info.ty, default, info.meaning
        );
        text.push_str(line.trim_end());
        text.push('\n');
    }
    text
}
