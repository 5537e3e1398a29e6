//! Algorithm 6.1 (Nonparametric API) with Algorithm 6.3 (modified policy evaluation) and the
//! RETQ oracle, read top to bottom.

use super::VapiParams;
use super::model::{RawFeatures, VapiModel, greedy};
use crate::data::{ExplorationKind, Explorer, InteractionDatabase, PerceptId, collect};
use crate::env::{
    EpisodeOutcome, EvaluationParams, EvaluationReport, Observation, Space, TaskSpec,
    evaluate_policy,
};
use crate::exec::{ExecError, Executor, Shared};
use crate::learn_error::LearnError;
use crate::policy::Policy;
use crate::rlvc::{PerceptFeatures, calibrated_features, features_of};
use crate::seed::Seed;
use crate::trees::{FeatureMatrix, Forest, ForestKind, LearningSet, TreeTask};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

/// One policy-iteration step, as reported to progress observers and in the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterationReport {
    /// k: this step evaluated π_k and produced π_{k+1}.
    pub iteration: usize,
    /// Fitted backups run.
    pub backups: usize,
    /// Distinct percepts of the batch whose greedy action changed from π_k to π_{k+1}.
    pub changed_percepts: usize,
    /// changed_percepts / distinct percepts (Fig. 6.4's measure of policy change).
    pub changed_fraction: f64,
    /// How π_{k+1} did on the selection episodes (none if selection is off).
    pub selection: Option<EvaluationReport>,
    /// Its selection score: mean of γ^(steps − 1) over successes, 0 for failures.
    pub selection_score: Option<f64>,
    /// Seconds since the start of learning.
    pub elapsed_seconds: f64,
}

/// The result of [`learn`].
#[derive(Debug, Clone, PartialEq)]
pub struct VapiRun {
    /// The best policy's approximator (by selection episodes; the last one without them).
    pub model: VapiModel,
    /// Which iteration produced it (π_{best + 1}).
    pub best_iteration: usize,
    /// Every iteration.
    pub iterations: Vec<IterationReport>,
    /// Interactions in the batch.
    pub interactions: usize,
    /// Environment steps spent by the selection episodes.
    pub selection_steps: u64,
    /// Distinct percepts in the batch.
    pub percepts: usize,
    /// Training samples (features) per action.
    pub samples_per_action: Vec<usize>,
}

/// The training rows of one action: the features of every distinct percept the action was
/// taken from, each carrying the mean target of that percept's interactions with the action.
///
/// Identical images have identical features, so their interactions can only be fitted by the
/// mean of their targets: grouping them first keeps one row per feature instead of one per
/// feature and visit, and the matrix is built once for every backup (only targets change).
struct ActionSamples {
    /// (percept, interactions taken from it with this action), in percept order.
    groups: Vec<(PerceptId, Vec<usize>)>,
    /// The features of the groups that have some, column-major; `None` if no group has any.
    matrix: Option<FeatureMatrix>,
    /// The group of each matrix row.
    row_group: Vec<u32>,
    /// Groups whose percept has no feature.
    featureless_groups: Vec<u32>,
}

impl ActionSamples {
    fn build(
        db: &InteractionDatabase,
        raw: &[RawFeatures],
        action: usize,
        dim: usize,
    ) -> Result<ActionSamples, LearnError> {
        let mut by_percept: std::collections::BTreeMap<PerceptId, Vec<usize>> = Default::default();
        for (t, it) in db.interactions.iter().enumerate() {
            if it.action == action {
                by_percept.entry(it.percept).or_default().push(t);
            }
        }
        let groups: Vec<(PerceptId, Vec<usize>)> = by_percept.into_iter().collect();
        let mut row_group = Vec::new();
        let mut featureless_groups = Vec::new();
        for (g, (p, _)) in groups.iter().enumerate() {
            let n = raw[*p as usize].len();
            if n == 0 {
                featureless_groups.push(g as u32);
            }
            row_group.extend(std::iter::repeat_n(g as u32, n));
        }
        let matrix = if row_group.is_empty() {
            None
        } else {
            let n_rows = row_group.len();
            // The largest buffer of V-API: every descriptor of the action's percepts.
            let mut values = crate::limits::try_filled_vec(
                n_rows * dim,
                0.0f32,
                &format!("the training features of action {action}"),
            )
            .map_err(LearnError::OutOfMemory)?;
            let mut r = 0;
            for (p, _) in &groups {
                for row in raw[*p as usize].iter() {
                    for (f, &x) in row.iter().enumerate() {
                        values[f * n_rows + r] = x;
                    }
                    r += 1;
                }
            }
            Some(
                FeatureMatrix::from_columns(n_rows, dim, values).map_err(|e| {
                    LearnError::Model(format!("training features of action {action}: {e}"))
                })?,
            )
        };
        Ok(ActionSamples {
            groups,
            matrix,
            row_group,
            featureless_groups,
        })
    }
}

/// Q̂ of `model` for some (percept, action) pairs.
fn predict(
    model: &VapiModel,
    raw: &[RawFeatures],
    pairs: &[(PerceptId, usize)],
) -> Result<Vec<f64>, LearnError> {
    pairs
        .par_iter()
        .map(|&(p, a)| {
            model
                .q(&raw[p as usize], a)
                .map_err(|e| LearnError::Model(e.to_string()))
        })
        .collect()
}

/// Q(p, a) of `model` for every percept p and action a (row-major), and the greedy action of
/// every percept.
fn greedy_table(
    model: &VapiModel,
    raw: &[RawFeatures],
    n_actions: usize,
) -> Result<(Vec<usize>, Vec<f64>), LearnError> {
    let pairs: Vec<(PerceptId, usize)> = (0..raw.len() as PerceptId)
        .flat_map(|p| (0..n_actions).map(move |a| (p, a)))
        .collect();
    let q = predict(model, raw, &pairs)?;
    Ok((q.chunks_exact(n_actions).map(greedy).collect(), q))
}

/// The raw features of every percept of `db`: image descriptors through extraction tasks
/// (cached by content hash), state vectors as they are.
fn raw_features_of(
    db: &InteractionDatabase,
    params: &VapiParams,
    cache: &mut HashMap<[u8; 32], std::sync::Arc<PerceptFeatures>>,
    executor: &impl Executor,
) -> Result<Vec<RawFeatures>, LearnError> {
    if db
        .percepts
        .iter()
        .all(|p| matches!(p, Observation::Image(_)))
    {
        let features = features_of(db, cache, &params.features, executor)?;
        return Ok(features
            .iter()
            .map(|f| RawFeatures::from_percept(f))
            .collect());
    }
    db.percepts
        .iter()
        .map(|p| {
            RawFeatures::of(p, &params.features).map_err(|e| LearnError::Environment(e.to_string()))
        })
        .collect()
}

/// The selection score of a policy: the mean over episodes of γ^(steps − 1) for a success and 0
/// for a failure — the discounted return of a task rewarding only the goal, so that reaching it
/// more often *and* sooner both count (success rate alone ties policies that wander).
fn selection_score(outcomes: &[EpisodeOutcome], discount: f64) -> f64 {
    let total: f64 = outcomes
        .iter()
        .filter(|o| o.success)
        .map(|o| discount.powi(o.steps.saturating_sub(1) as i32))
        .sum();
    total / outcomes.len().max(1) as f64
}

/// Learns a V-API policy on `task` (discrete actions).
pub fn learn(
    task: &TaskSpec,
    params: &VapiParams,
    seed: Seed,
    executor: &impl Executor,
    on_iteration: &mut dyn FnMut(&IterationReport),
) -> Result<VapiRun, LearnError> {
    learn_observed(task, params, seed, executor, &mut |report, _| {
        on_iteration(report);
        Ok(())
    })
}

/// [`learn`], handing the observer each iteration's approximator Q_{k+1} as well (the greedy
/// policy π_{k+1}). The observer may run tasks of its own (an evaluation); it draws no
/// randomness from learning, so the learned model is the same with any observer.
pub fn learn_observed(
    task: &TaskSpec,
    params: &VapiParams,
    seed: Seed,
    executor: &impl Executor,
    on_iteration: &mut dyn FnMut(&IterationReport, &VapiModel) -> Result<(), ExecError>,
) -> Result<VapiRun, LearnError> {
    params
        .validate()
        .map_err(|invalid| LearnError::parameter("vapi", invalid))?;
    // Shared: every selection pass sends the same encoded task.
    let training_task = Shared::from(if params.exploring_starts {
        task.with_exploring_starts()
    } else {
        task.clone()
    });
    let mut env = training_task
        .build()
        .map_err(|e| LearnError::Environment(format!("it cannot be built: {e}")))?;
    let Space::Discrete(n_actions) = env.action_space() else {
        return Err(LearnError::Environment(
            "V-API needs a discrete action space".into(),
        ));
    };
    let started = Instant::now();

    // PLUMBING: one batch of random interactions and the raw features of its percepts.
    let mut db = InteractionDatabase::default();
    collect(
        env.as_mut(),
        params.interactions,
        params.max_episode_steps,
        &match params.exploration {
            ExplorationKind::Uniform => Explorer::Uniform,
            _ => Explorer::Balanced,
        },
        seed.child("collect"),
        &mut db,
    )?;
    let mut cache = HashMap::new();
    let params = &VapiParams {
        features: calibrated_features(&params.features, &db, seed.child("features")),
        ..params.clone()
    };
    let raw = raw_features_of(&db, params, &mut cache, executor)?;
    let dim = raw.iter().find(|r| !r.is_empty()).map_or(0, |r| r.dim);
    if let Some((p, r)) = raw
        .iter()
        .enumerate()
        .find(|(_, r)| !r.is_empty() && r.dim != dim)
    {
        return Err(LearnError::Environment(format!(
            "percept {p} has features of {} floats, others of {dim}",
            r.dim
        )));
    }
    tracing::info!(
        interactions = db.interactions.len(),
        percepts = db.percepts.len(),
        features = raw.iter().map(RawFeatures::len).sum::<usize>(),
        elapsed_seconds = started.elapsed().as_secs_f64(),
        "V-API batch collected and its features extracted"
    );
    let samples: Vec<ActionSamples> = (0..n_actions)
        .map(|a| ActionSamples::build(&db, &raw, a, dim))
        .collect::<Result<_, _>>()?;
    // The percepts whose value a backup needs: the non-terminal s'_t.
    let mut next_percepts: Vec<PerceptId> = db
        .interactions
        .iter()
        .filter(|it| !it.terminal)
        .map(|it| it.next_percept)
        .collect();
    next_percepts.sort_unstable();
    next_percepts.dedup();
    let forest_params = params.forest();

    // ALGORITHM: Nonparametric API (6.1). π_0 is the exploration policy (uniformly random):
    // evaluating it spreads value wherever the data reaches, where the arbitrary greedy policy
    // of Q_0 ≡ 0 (one action everywhere) would leave most percepts at 0 and let value creep
    // one step per iteration.
    // Q_k of every (percept, action) of the batch, kept from the policy-change test: the warm
    // start's first backup reads it instead of predicting again.
    let mut q_table_k = vec![0.0; raw.len() * n_actions];
    let mut policy_k: Option<Vec<usize>> = None;
    let mut best: Option<(VapiModel, usize, f64)> = None;
    let mut iterations = Vec::new();
    let mut selection_steps = 0;
    for k in 0..params.iterations {
        // ALGORITHM: modified policy evaluation of π_k (6.3): H fitted backups toward
        // r + γ·Q̂(s', π_k(s')) (for π_0, the mean over actions).
        let mut q_hat: Option<VapiModel> = None;
        let pairs: Vec<(PerceptId, usize)> = match &policy_k {
            Some(policy) => next_percepts
                .iter()
                .map(|&p| (p, policy[p as usize]))
                .collect(),
            None => next_percepts
                .iter()
                .flat_map(|&p| (0..n_actions).map(move |a| (p, a)))
                .collect(),
        };
        let per_percept = if policy_k.is_some() { 1 } else { n_actions };
        for backup in 0..params.backups {
            let predicted = match &q_hat {
                Some(model) => predict(model, &raw, &pairs)?,
                // The first backup starts from Q_k (warm) or from 0.
                None if params.warm_start => pairs
                    .iter()
                    .map(|&(p, a)| q_table_k[p as usize * n_actions + a])
                    .collect(),
                None => vec![0.0; pairs.len()],
            };
            let mut next_value = vec![0.0; raw.len()];
            for (pair, values) in pairs
                .chunks_exact(per_percept)
                .zip(predicted.chunks_exact(per_percept))
            {
                next_value[pair[0].0 as usize] = values.iter().sum::<f64>() / per_percept as f64;
            }
            let target = |t: usize| {
                let it = &db.interactions[t];
                let future = if it.terminal {
                    0.0
                } else {
                    next_value[it.next_percept as usize]
                };
                it.reward + params.discount * future
            };
            // RETQ (6.6): per action, one sample per feature carrying its percept's target.
            let mut tasks = Vec::new();
            let mut featureless = vec![0.0; n_actions];
            let mut has_forest = vec![false; n_actions];
            for (a, s) in samples.iter().enumerate() {
                let group_target: Vec<f64> = s
                    .groups
                    .iter()
                    .map(|(_, ts)| ts.iter().map(|&t| target(t)).sum::<f64>() / ts.len() as f64)
                    .collect();
                if !s.featureless_groups.is_empty() {
                    featureless[a] = s
                        .featureless_groups
                        .iter()
                        .map(|&g| group_target[g as usize])
                        .sum::<f64>()
                        / s.featureless_groups.len() as f64;
                }
                let Some(matrix) = &s.matrix else { continue };
                let y = s
                    .row_group
                    .iter()
                    .map(|&g| group_target[g as usize])
                    .collect();
                // Shared: the trees of one forest encode and ship their learning set once.
                let learning_set = Shared::new(Arc::new(
                    LearningSet::regression(matrix.clone(), y).map_err(|e| {
                        LearnError::Model(format!("training set of action {a}: {e}"))
                    })?,
                ));
                let forest_seed = seed
                    .child("iteration")
                    .child(k)
                    .child("backup")
                    .child(backup)
                    .child("action")
                    .child(a);
                has_forest[a] = true;
                tasks.extend((0..params.trees as u32).map(|tree_index| TreeTask {
                    learning_set: learning_set.clone(),
                    params: forest_params.clone(),
                    forest_seed,
                    tree_index,
                }));
            }
            let mut trees = executor.run(tasks)?.into_iter();
            let forests = has_forest
                .iter()
                .map(|&has| {
                    has.then(|| {
                        Forest::new(
                            ForestKind::Regression,
                            dim,
                            trees.by_ref().take(params.trees).collect(),
                        )
                        .map_err(|e| LearnError::Model(e.to_string()))
                    })
                    .transpose()
                })
                .collect::<Result<Vec<_>, _>>()?;
            q_hat = Some(
                VapiModel::new(params.features, dim, forests, featureless)
                    .map_err(|e| LearnError::Model(e.0))?,
            );
        }
        let q_next = q_hat.ok_or_else(|| LearnError::Model("no backup ran".into()))?;

        // ALGORITHM: the policy-change test (6.2) on every distinct percept of the batch.
        let (policy_next, q_table_next) = greedy_table(&q_next, &raw, n_actions)?;
        let changed = policy_k.as_ref().map_or(raw.len(), |policy| {
            policy
                .iter()
                .zip(&policy_next)
                .filter(|(a, b)| a != b)
                .count()
        });

        // Keep the best policy by evaluation episodes (API oscillates), from the training starts:
        // with exploring starts, from every state, so a policy that fails far from the task's
        // start is not preferred.
        let selection = if params.selection_episodes > 0 {
            let outcomes = evaluate_policy(
                executor,
                training_task.clone(),
                Policy::Vapi(q_next.clone()),
                &EvaluationParams {
                    episodes: params.selection_episodes,
                    max_steps: params.selection_max_steps,
                    ..EvaluationParams::default()
                },
                seed.child("selection"),
            )?;
            selection_steps += outcomes.iter().map(|o| o.steps as u64).sum::<u64>();
            Some((
                EvaluationReport::from_outcomes(&outcomes),
                selection_score(&outcomes, params.discount),
            ))
        } else {
            None
        };
        let key = selection.as_ref().map_or(0.0, |(_, score)| *score);
        let (selection, selection_score) = selection.unzip();
        let report = IterationReport {
            iteration: k,
            backups: params.backups,
            changed_percepts: changed,
            changed_fraction: changed as f64 / raw.len().max(1) as f64,
            selection,
            selection_score,
            elapsed_seconds: started.elapsed().as_secs_f64(),
        };
        tracing::info!(
            iteration = k,
            changed,
            selection_success = report.selection.as_ref().map(|s| s.success_rate),
            elapsed_seconds = report.elapsed_seconds,
            "V-API iteration"
        );
        on_iteration(&report, &q_next)?;
        iterations.push(report);
        // Ties go to the later policy: it has seen more improvement steps.
        if best.as_ref().is_none_or(|(_, _, b)| key >= *b) {
            best = Some((q_next, k, key));
        }
        q_table_k = q_table_next;
        policy_k = Some(policy_next);
        if changed == 0 {
            break;
        }
    }
    let (model, best_iteration, _) =
        best.ok_or_else(|| LearnError::Model("no iteration ran".into()))?;
    Ok(VapiRun {
        model,
        best_iteration,
        iterations,
        interactions: db.interactions.len(),
        selection_steps,
        percepts: db.percepts.len(),
        samples_per_action: samples.iter().map(|s| s.row_group.len()).collect(),
    })
}
