//! The `extra-trees` job: fit an Extra-Trees forest on a dataset (a CSV file or generated
//! data) through the executor, one task per tree (or per tree top and subtree), and write it.
//!
//! Outputs: `model.bin` (the trees module's model format: versioned, little-endian,
//! checksummed), `report.json` and `report.txt` (sizes, training score, test score when the
//! data has a test set).

use super::progress::{Counted, Plan, Progress, Reporting, Total};
use crate::run_dir::RunDir;
use serde::Serialize;
use std::sync::Arc;
use std::time::Instant;
use vcp_core::exec::{Executor, Shared};
use vcp_core::job::ExtraTreesJob;
use vcp_core::seed::Seed;
use vcp_core::trees::{
    ExtraTreesParams, ForestKind, ForestScore, JobData, LearningSet, ModelEncoder,
    fit_forest_by_subtrees, fit_forest_scored,
};

#[derive(Serialize)]
struct Report<'a> {
    job: &'a str,
    kind: &'static str,
    seed: u64,
    data: String,
    rows: usize,
    features: usize,
    task: &'static str,
    trees: usize,
    nodes: usize,
    model_bytes: usize,
    /// R² (regression) or accuracy (classification) on the learning set.
    training_score: f64,
    /// The same on the independent test set, when the data has one.
    test_score: Option<f64>,
    /// Fitting the forest, with its model written and scored as the trees arrive.
    fit_seconds: f64,
}

/// A fitted forest, as the report gives it.
struct Fitted {
    trees: usize,
    nodes: usize,
    model_bytes: usize,
    training_score: f64,
    test_score: Option<f64>,
}

/// Fits the forest with one task per tree and, as the trees arrive in order, writes each to
/// `model.bin` and adds it to the scores: when the last tree is in, the model is written and
/// scored but for that tree, and the forest never travels back to the workers.
fn fit_write_and_score(
    executor: &impl Executor,
    learning_set: &Shared<LearningSet>,
    test_set: Option<&Shared<LearningSet>>,
    params: &ExtraTreesParams,
    forest_seed: Seed,
    dir: &RunDir,
    progress: &Progress,
) -> anyhow::Result<Fitted> {
    let kind = ForestKind::of(learning_set.targets());
    let (mut encoder, header) = ModelEncoder::new(kind, learning_set.n_features(), params.n_trees)?;
    let mut model = dir.create_file("model.bin")?;
    let mut model_bytes = header.len();
    model.append(header)?;
    let mut nodes = 0;
    let mut training = ForestScore::new(kind, learning_set.n_rows());
    let mut test = test_set.map(|t| ForestScore::new(kind, t.n_rows()));
    // The first failure to write or score; later trees are then only dropped.
    let mut failure: Option<anyhow::Error> = None;
    fit_forest_scored(
        executor,
        learning_set.clone(),
        test_set.cloned(),
        params,
        forest_seed,
        |scored| {
            progress.tick();
            if failure.is_some() {
                return;
            }
            let mut add = || -> anyhow::Result<()> {
                training.add_tree(&scored.tree, &scored.learning_leaves)?;
                if let Some(test) = &mut test {
                    test.add_tree(&scored.tree, &scored.test_leaves)?;
                }
                let section = encoder.tree(&scored.tree)?;
                model_bytes += section.len();
                nodes += scored.tree.n_nodes();
                model.append(section)
            };
            failure = add().err();
        },
    )?;
    if let Some(error) = failure {
        return Err(error.context("cannot write or score the forest"));
    }
    tracing::debug!("every tree written and scored");
    let trailer = encoder.finish()?;
    model_bytes += trailer.len();
    model.append(trailer)?;
    model.finish()?;
    Ok(Fitted {
        trees: params.n_trees,
        nodes,
        model_bytes,
        training_score: training.score(learning_set)?,
        test_score: match (test, test_set) {
            (Some(score), Some(set)) => Some(score.score(set)?),
            _ => None,
        },
    })
}

/// What the driver counts: the trees, or, fitted by subtrees, its tasks (tree tops, then
/// subtrees), whose number is known only once the tops are grown.
pub fn plan(job: &ExtraTreesJob) -> Plan {
    if job.forest.split_depth == 0 {
        Plan {
            what: "forest",
            unit: "trees",
            total: Total::Exact(job.forest.n_trees as u64),
        }
    } else {
        Plan {
            what: "forest",
            unit: "tasks (tree tops, then subtrees)",
            total: Total::Unknown,
        }
    }
}

/// Runs the job; returns the summary printed at the end.
pub fn run(
    job: &ExtraTreesJob,
    executor: &impl Executor,
    dir: &RunDir,
    reporting: &Reporting,
) -> anyhow::Result<String> {
    let root = Seed::job(job.seed);
    // PLUMBING: the learning set, and a test set (held-out CSV rows or generated ones).
    let JobData {
        learning_set,
        test_set,
        description: data,
        columns,
    } = job.data.learning_sets(root)?;
    if let Some(columns) = columns {
        // What `vcp predict` needs to read a new CSV the way this one was read.
        dir.write("columns.json", &serde_json::to_vec_pretty(&columns)?)?;
    }
    // Shared: every tree task sends it as one blob, encoded once.
    let learning_set = Shared::new(Arc::new(learning_set));
    let test_set = test_set.map(|t| Shared::new(Arc::new(t)));
    let kind = ForestKind::of(learning_set.targets());
    let params = job.forest.params();
    let forest_seed = root.child("forest");
    tracing::debug!(rows = learning_set.n_rows(), "extra-trees data ready");
    let started = Instant::now();
    let fitted = if job.forest.split_depth == 0 {
        // ALGORITHM: one task per tree; each tree is written and scored as it arrives.
        let bar = Progress::planned(&plan(job), reporting);
        let fitted = fit_write_and_score(
            executor,
            &learning_set,
            test_set.as_ref(),
            &params,
            forest_seed,
            dir,
            &bar,
        )?;
        bar.finish(String::new());
        fitted
    } else {
        // ALGORITHM: tree tops, then subtrees; scored here once the forest is whole. How many
        // subtrees there are is known only once the tops are grown: count tasks as they end.
        let bar = Progress::planned(&plan(job), reporting);
        let counted = Counted {
            inner: executor,
            progress: &bar,
        };
        let forest = fit_forest_by_subtrees(
            &counted,
            learning_set.clone(),
            &params,
            forest_seed,
            job.forest.split_depth,
        )?;
        bar.finish(String::new());
        let model = forest.to_bytes();
        dir.write("model.bin", &model)?;
        Fitted {
            trees: forest.trees().len(),
            nodes: forest.n_nodes(),
            model_bytes: model.len(),
            training_score: forest.score(&learning_set)?,
            test_score: test_set.as_ref().map(|t| forest.score(t)).transpose()?,
        }
    };
    let fit_seconds = started.elapsed().as_secs_f64();
    let Fitted {
        trees,
        nodes,
        model_bytes,
        training_score,
        test_score,
    } = fitted;
    let task = match kind {
        ForestKind::Regression => "regression (R²)",
        ForestKind::Classification { .. } => "classification (accuracy)",
    };
    let report = Report {
        job: &job.name,
        kind: "extra-trees",
        seed: job.seed,
        data,
        rows: learning_set.n_rows(),
        features: learning_set.n_features(),
        task,
        trees,
        nodes,
        model_bytes,
        training_score,
        test_score,
        fit_seconds,
    };
    let summary = format!(
        "job        {} (extra-trees, seed {})\n\
         data       {}: {} rows × {} attributes, {}\n\
         forest     {} trees, {} nodes, model {} bytes, fitted in {:.2} s\n\
         score      training {:.4}{}",
        job.name,
        job.seed,
        report.data,
        report.rows,
        report.features,
        task,
        report.trees,
        report.nodes,
        report.model_bytes,
        fit_seconds,
        training_score,
        test_score.map_or(String::new(), |s| format!(", test {s:.4}")),
    );
    dir.write("report.json", &serde_json::to_vec_pretty(&report)?)?;
    dir.write("report.txt", format!("{summary}\n").as_bytes())?;
    Ok(summary)
}
