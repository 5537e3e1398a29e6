//! Tests of the environment contract, the gridworld and its solver.

use super::*;
use crate::exec::{EncodedTask, Executor, LocalExecutor, decode_task};
use crate::rl::{SolveOptions, value_iteration};
use std::sync::Arc;

const ROOMS: &str = "
#########
#S..#...#
#...#.G.#
#.......#
#...#...#
#########
";

fn world(layout: &str, slip: f64) -> Gridworld {
    GridworldParams {
        layout: layout.into(),
        slip,
        ..GridworldParams::default()
    }
    .build()
    .unwrap()
}

#[test]
fn layouts_with_mistakes_are_refused_with_their_position() {
    assert_eq!(GridLayout::parse("\n  \n"), Err(LayoutError::Empty));
    assert_eq!(
        GridLayout::parse("#S.G#\n#.x.#"),
        Err(LayoutError::BadCharacter {
            row: 2,
            column: 3,
            found: 'x'
        })
    );
    assert!(matches!(
        GridLayout::parse("#S.G#\n#..#"),
        Err(LayoutError::Ragged { row: 2, .. })
    ));
    assert_eq!(
        GridLayout::parse("#..G#"),
        Err(LayoutError::Missing("start 'S'"))
    );
    assert_eq!(
        GridLayout::parse("#S..#"),
        Err(LayoutError::Missing("goal 'G'"))
    );
    assert_eq!(
        GridLayout::parse("S#G"),
        Err(LayoutError::Unreachable { row: 1, column: 1 })
    );
}

#[test]
fn shortest_paths_are_exact() {
    let layout = GridLayout::parse(ROOMS).unwrap();
    let start = layout.starts()[0];
    assert_eq!(layout.position(start), (1, 1));
    // (1,1) → down to (3,1), right to (3,5) through the door, up to (2,5), right to G (2,6).
    assert_eq!(layout.distance(start), Some(2 + 4 + 1 + 1));
    let goal = layout.state_at(2, 6).unwrap();
    assert!(layout.is_goal(goal));
    assert_eq!(layout.distance(goal), Some(0));
    assert_eq!(layout.optimal_actions(goal), Vec::<usize>::new());
    // From (1,1) only moving down or right starts a shortest path.
    let mut first = layout.optimal_actions(start);
    first.sort();
    assert_eq!(first, vec![1, 2]);
    assert_eq!(layout.mean_optimal_steps(), 8.0);
}

#[test]
fn the_exact_mdp_agrees_with_the_shortest_paths() {
    // With reward only at the goal, V*(s) = γ^(d(s) − 1) · goal_reward.
    let env = world(ROOMS, 0.0);
    let solution = value_iteration(&env.to_mdp(0.9).unwrap(), SolveOptions::default()).unwrap();
    let layout = env.layout();
    for s in 0..layout.n_states() {
        let d = layout.distance(s).unwrap();
        if d == 0 {
            continue;
        }
        assert!((solution.values[s] - 0.9f64.powi(d as i32 - 1)).abs() < 1e-9);
        assert!(
            layout
                .optimal_actions(s)
                .contains(&solution.policy[s].unwrap())
        );
    }
}

#[test]
fn steps_follow_the_layout_and_episodes_end_at_the_goal() {
    let mut env = world("#####\n#S.G#\n#####", 0.0);
    assert_eq!(env.reset(Seed(1)), Observation::Discrete(0));
    let blocked = env.step(&Action::Discrete(0)).unwrap();
    assert_eq!(blocked.observation, Observation::Discrete(0));
    assert!(!blocked.terminated);
    env.step(&Action::Discrete(1)).unwrap();
    let last = env.step(&Action::Discrete(1)).unwrap();
    assert!(last.terminated && !last.truncated);
    assert_eq!(last.reward, 1.0);
    assert!(env.succeeded());
    assert_eq!(env.step(&Action::Discrete(1)), Err(EnvError::NotRunning));
    assert!(matches!(
        env.step(&Action::Discrete(4)),
        Err(EnvError::InvalidAction { .. })
    ));
}

#[test]
fn time_limits_truncate_and_do_not_terminate() {
    let mut env = TimeLimit::new(world(ROOMS, 0.0), 3);
    env.reset(Seed(0));
    let mut last = None;
    for _ in 0..3 {
        last = Some(env.step(&Action::Discrete(3)).unwrap());
    }
    let last = last.unwrap();
    assert!(last.truncated && !last.terminated);
}

#[test]
fn every_built_in_task_passes_the_environment_check() {
    for slip in [0.0, 0.3] {
        check_environment(|| world(ROOMS, slip), Seed(4), 300).unwrap();
    }
    // Several starts: the draw follows the reset seed.
    let many = "#####\n#SSS#\n#.G.#\n#####";
    check_environment(|| world(many, 0.1), Seed(8), 100).unwrap();
    let mut env = world(many, 0.0);
    let starts: std::collections::BTreeSet<_> = (0..40)
        .map(|i| match env.reset(Seed(i)) {
            Observation::Discrete(s) => s,
            _ => unreachable!(),
        })
        .collect();
    assert_eq!(starts.len(), 3, "every start cell must be drawn");
}

#[test]
fn an_evaluation_batch_encodes_its_policy_once_and_its_decoded_tasks_share_it() {
    let spec = TaskSpec::Gridworld(GridworldParams {
        layout: ROOMS.into(),
        ..GridworldParams::default()
    });
    // A policy larger than the inline limit, as a V-API policy's forests are.
    let policy = crate::policy::Policy::Tabular(TabularPolicy {
        actions: vec![Some(1); 20_000],
    });
    let params = EvaluationParams {
        episodes: 12,
        max_steps: 30,
        ..EvaluationParams::default()
    };
    let tasks = EvalEpisodes::batch(spec, policy, &params, Seed(3), 4);
    assert_eq!(tasks.len(), 4);
    let encoded: Vec<EncodedTask> = tasks
        .iter()
        .map(|t| EncodedTask::encode(t).unwrap())
        .collect();
    let policy_bytes = postcard::to_stdvec(&*tasks[0].policy).unwrap().len();
    for task in &encoded {
        assert_eq!(
            task.blobs.len(),
            1,
            "the policy is a blob, the small task inline"
        );
        assert!(
            Arc::ptr_eq(&task.blobs[0], &encoded[0].blobs[0]),
            "encoded once"
        );
        assert!(
            task.payload.len() < 512,
            "{} payload bytes",
            task.payload.len()
        );
    }
    assert_eq!(encoded[0].blobs[0].len() as usize, policy_bytes);
    let decoded: Vec<EvalEpisodes> = encoded.iter().map(|t| decode_task(t).unwrap()).collect();
    assert_eq!(decoded, tasks);
    assert!(
        Arc::ptr_eq(decoded[0].policy.arc(), decoded[3].policy.arc()),
        "decoded once"
    );
    let executor = LocalExecutor::new(2).unwrap();
    assert_eq!(executor.run(decoded).unwrap(), executor.run(tasks).unwrap());
}

#[test]
fn evaluation_reports_success_and_optimality_identically_on_any_batching() {
    let params = GridworldParams {
        layout: ROOMS.into(),
        slip: 0.1,
        ..GridworldParams::default()
    };
    let env = params.build().unwrap();
    let solution = value_iteration(&env.to_mdp(0.9).unwrap(), SolveOptions::default()).unwrap();
    let policy = TabularPolicy {
        actions: solution.policy,
    };
    let spec = TaskSpec::Gridworld(params);
    let eval = EvaluationParams {
        episodes: 60,
        max_steps: 100,
        ..EvaluationParams::default()
    };
    let run = |parts, threads| {
        let tasks = EvalEpisodes::batch(
            spec.clone(),
            crate::policy::Policy::Tabular(policy.clone()),
            &eval,
            Seed(2),
            parts,
        );
        episodes_on(threads, tasks)
    };
    let whole = run(1, 1);
    assert_eq!(whole.len(), 60);
    assert_eq!(whole, run(7, 4));
    let report = EvaluationReport::from_outcomes(&whole);
    assert_eq!(report.success_rate, 1.0);
    assert_eq!(report.mean_optimal_steps, Some(8.0));
    // Slip makes paths longer than the deterministic optimum, never shorter.
    assert!(report.steps_ratio.unwrap() >= 1.0);

    // A policy that never moves towards the goal fails every episode.
    let stuck = TabularPolicy {
        actions: vec![Some(0); env.layout().n_states()],
    };
    let tasks = EvalEpisodes::batch(
        spec,
        crate::policy::Policy::Tabular(stuck.clone()),
        &EvaluationParams {
            episodes: 5,
            max_steps: 20,
            ..EvaluationParams::default()
        },
        Seed(2),
        2,
    );
    let outcomes = episodes_on(2, tasks);
    let report = EvaluationReport::from_outcomes(&outcomes);
    assert_eq!(report.success_rate, 0.0);
    assert_eq!(report.mean_steps, None);
}

/// The outcomes of an evaluation batch run on `threads` local threads, in episode order.
fn episodes_on(threads: usize, tasks: Vec<EvalEpisodes>) -> Vec<EpisodeOutcome> {
    LocalExecutor::new(threads)
        .unwrap()
        .run(tasks)
        .unwrap()
        .into_iter()
        .flatten()
        .collect()
}
