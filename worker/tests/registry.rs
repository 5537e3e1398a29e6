//! The worker's path gives exactly what running the tasks in place gives, and refuses bad input.

use vcp_core::env::{EvalEpisodes, EvaluationParams, GridworldParams, TabularPolicy, TaskSpec};
use vcp_core::exec::{EncodedTask, ExecError, Executor, LocalExecutor, TaskError};
use vcp_core::seed::Seed;
use vcp_proto::v1::{TaskAssignment, task_result::Outcome};
use vcp_worker::wire::task_assignment;
use vcp_worker::{InProcessExecutor, TaskRegistry, run_assignment};

fn eval_tasks(layout: &str) -> Vec<EvalEpisodes> {
    let spec = TaskSpec::Gridworld(GridworldParams {
        layout: layout.into(),
        slip: 0.2,
        ..GridworldParams::default()
    });
    let policy = TabularPolicy {
        actions: vec![Some(1); 3],
    };
    let params = EvaluationParams {
        episodes: 20,
        max_steps: 30,
        ..EvaluationParams::default()
    };
    EvalEpisodes::batch(
        spec,
        vcp_core::policy::Policy::Tabular(policy),
        &params,
        Seed(5),
        3,
    )
}

#[test]
fn in_process_workers_match_the_local_executor() {
    let layout = "#####\n#S.G#\n#####";
    let local = LocalExecutor::new(1)
        .unwrap()
        .run(eval_tasks(layout))
        .unwrap();
    let wired = InProcessExecutor::new("job-1", 4)
        .unwrap()
        .run(eval_tasks(layout))
        .unwrap();
    assert_eq!(local, wired);
}

#[test]
fn outputs_are_handed_over_in_task_order_as_run_returns_them() {
    let layout = "#S...#\n#.##G#";
    let executor = InProcessExecutor::new("job-1", 3).unwrap();
    let all = executor.run(eval_tasks(layout)).unwrap();
    let mut handed = Vec::new();
    executor
        .run_in_order(eval_tasks(layout), |i, output| handed.push((i, output)))
        .unwrap();
    assert_eq!(handed, all.into_iter().enumerate().collect::<Vec<_>>());
}

#[test]
fn task_failures_come_back_with_their_message() {
    let err = InProcessExecutor::new("job-1", 2)
        .unwrap()
        .run(eval_tasks("#S#"))
        .unwrap_err();
    match err {
        ExecError::Task { kind, source, .. } => {
            assert_eq!(kind, "eval-episodes");
            assert!(source.to_string().contains("goal"), "{source}");
            // A task without a goal fails the same everywhere: an invalid input, said once.
            assert!(matches!(source, TaskError::InvalidInput(_)), "{source:?}");
            assert_eq!(source.to_string().matches("invalid task input").count(), 1);
        }
        other => panic!("unexpected {other}"),
    }
}

#[test]
fn bad_assignments_are_refused_not_panicked_on() {
    let registry = TaskRegistry::with_builtin_tasks();
    let encoded = EncodedTask::encode(&eval_tasks("#S.G#")[0]).unwrap();
    let (good, _) = task_assignment("j", vec![7; 32], encoded);
    assert_eq!(
        run_assignment(&registry, &good, Vec::new()).task_hash,
        vec![7; 32],
        "a result names the task it answers"
    );
    assert!(matches!(
        run_assignment(&registry, &good, Vec::new()).outcome,
        Some(Outcome::Output(_))
    ));
    let failure =
        |assignment: TaskAssignment| match run_assignment(&registry, &assignment, Vec::new())
            .outcome
        {
            Some(Outcome::Failure(f)) => f,
            other => panic!("expected a failure, got {other:?}"),
        };
    let wrong_version = failure(TaskAssignment {
        protocol_version: 99,
        ..good.clone()
    });
    assert!(wrong_version.message.contains("protocol version 99") && wrong_version.permanent);
    let unknown = failure(TaskAssignment {
        kind: "mine-bitcoin".into(),
        ..good.clone()
    });
    assert!(unknown.message.contains("mine-bitcoin"));
    let garbage = failure(TaskAssignment {
        payload: vec![0xff; 3],
        ..good
    });
    assert!(garbage.message.contains("malformed"), "{}", garbage.message);
}

#[test]
fn the_registry_runs_the_extra_trees_tasks() {
    let registry = TaskRegistry::with_builtin_tasks();
    let kinds: Vec<&str> = registry.kinds().collect();
    for kind in [
        "eval-episodes",
        "extra-trees-tree",
        "extra-trees-scored-tree",
        "extra-trees-top",
        "extra-trees-subtree",
    ] {
        assert!(kinds.contains(&kind), "{kind} is missing from {kinds:?}");
    }
}

#[test]
fn tasks_sharing_large_inputs_run_in_process_without_deadlock() {
    use std::sync::Arc;
    use vcp_core::trees::{ExtraTreesParams, FeatureMatrix, LearningSet, TreeTask};
    // Two learning sets of many pieces each, their tasks interleaved: each set's encoding
    // hashes its pieces on the pool's threads, once for the whole batch, while the other
    // set's is under way.
    let set = |rows: usize, shift: usize| {
        let features = 12;
        let x: Vec<f32> = (0..rows * features)
            .map(|i| ((i + shift) % 977) as f32)
            .collect();
        let y: Vec<f64> = (0..rows).map(|i| (i % 13) as f64).collect();
        LearningSet::regression(FeatureMatrix::from_columns(rows, features, x).unwrap(), y).unwrap()
    };
    let sets = [set(300_000, 0), set(250_000, 7)];
    let params = ExtraTreesParams {
        n_trees: 16,
        k: None,
        n_min: 5000,
        max_depth: Some(2),
    };
    let (done, finished) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for round in 0..4 {
            let shared: Vec<vcp_core::exec::Shared<LearningSet>> =
                sets.iter().map(|s| Arc::new(s.clone()).into()).collect();
            let batch: Vec<TreeTask> = (0..16)
                .map(|tree_index| TreeTask {
                    learning_set: shared[tree_index as usize % 2].clone(),
                    params: params.clone(),
                    forest_seed: Seed(round),
                    tree_index,
                })
                .collect();
            let trees = InProcessExecutor::new("job-1", 4).unwrap().run(batch);
            if done.send(trees.map(|t| t.len())).is_err() {
                return;
            }
        }
    });
    for _ in 0..4 {
        let trees = finished
            .recv_timeout(std::time::Duration::from_secs(120))
            .expect("the batch did not finish: the pool deadlocked");
        assert_eq!(trees.unwrap(), 16);
    }
}
