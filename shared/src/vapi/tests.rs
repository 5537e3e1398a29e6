use super::model::greedy;
use super::*;
use crate::env::{CarObservation, CarOnHillParams, Observation, TaskSpec};
use crate::exec::LocalExecutor;
use crate::seed::Seed;
use crate::trees::{ExtraTreesParams, FeatureMatrix, LearningSet, fit_forest};
use std::sync::Arc;

fn constant_forest(value: f64, dim: usize) -> crate::trees::Forest {
    let x = FeatureMatrix::from_columns(2, dim, vec![0.0; 2 * dim]).unwrap();
    let data = LearningSet::regression(x, vec![value, value]).unwrap();
    let params = ExtraTreesParams {
        n_trees: 1,
        k: None,
        n_min: 2,
        max_depth: None,
    };
    fit_forest(
        &LocalExecutor::new(1).unwrap(),
        Arc::new(data),
        &params,
        Seed(1),
    )
    .unwrap()
}

#[test]
fn a_percepts_q_is_the_mean_over_its_features_and_featureless_percepts_use_the_fallback() {
    // Forest 0 predicts x₀ (a step at 0.5 between 0 and 1); forest 1 is the constant 0.25.
    let x = FeatureMatrix::from_columns(4, 1, vec![0.0, 0.1, 0.9, 1.0]).unwrap();
    let step = LearningSet::regression(x, vec![0.0, 0.0, 1.0, 1.0]).unwrap();
    let params = ExtraTreesParams {
        n_trees: 5,
        k: None,
        n_min: 2,
        max_depth: None,
    };
    let executor = LocalExecutor::new(1).unwrap();
    let forest = fit_forest(&executor, Arc::new(step), &params, Seed(2)).unwrap();
    let model = VapiModel::new(
        crate::vision::FeatureConfig::default(),
        1,
        vec![Some(forest), Some(constant_forest(0.25, 1))],
        vec![-1.0, 2.0],
    )
    .unwrap();
    let three = RawFeatures {
        dim: 1,
        rows: vec![0.0, 1.0, 1.0],
    };
    assert!((model.q(&three, 0).unwrap() - 2.0 / 3.0).abs() < 1e-12);
    assert_eq!(model.q(&three, 1).unwrap(), 0.25);
    assert_eq!(model.act(&three).unwrap(), 0);
    let none = RawFeatures {
        dim: 1,
        rows: vec![],
    };
    assert_eq!(model.q_values(&none).unwrap(), vec![-1.0, 2.0]);
    assert_eq!(model.act(&none).unwrap(), 1);
    // A percept of the wrong size is an error, not a guess.
    let wrong = RawFeatures {
        dim: 2,
        rows: vec![0.0, 1.0],
    };
    assert!(
        model
            .q(&wrong, 0)
            .unwrap_err()
            .to_string()
            .contains("2 floats")
    );
    // Ties go to the lowest action.
    assert_eq!(greedy(&[1.0, 3.0, 3.0]), 1);
}

#[test]
fn models_with_mismatched_forests_are_refused() {
    let config = crate::vision::FeatureConfig::default();
    let err = VapiModel::new(
        config,
        2,
        vec![Some(constant_forest(0.0, 2)), Some(constant_forest(0.0, 3))],
        vec![0.0, 0.0],
    )
    .unwrap_err();
    assert!(err.0.contains("action 1 reads 3"), "{err}");
    let err = VapiModel::new(config, 2, vec![None], vec![0.0, 1.0]).unwrap_err();
    assert!(
        err.0.contains("2 featureless values for 1 actions"),
        "{err}"
    );
    let err = VapiModel::new(config, 2, vec![None], vec![f64::NAN]).unwrap_err();
    assert!(err.0.contains("NaN"), "{err}");
}

#[test]
fn the_non_visual_mode_learns_to_leave_the_valley_on_car_on_the_hill() {
    // From the bottom of the valley the car must first back up the left slope: a short
    // fitted-Q-style run on (p, s) finds a policy that reaches the top.
    let task = TaskSpec::CarOnTheHill(CarOnHillParams {
        observation: CarObservation::State,
        start: None,
        ..CarOnHillParams::default()
    });
    let params = VapiParams {
        interactions: 6000,
        max_episode_steps: 30,
        exploring_starts: false,
        discount: 0.95,
        iterations: 6,
        backups: 10,
        trees: 10,
        selection_episodes: 20,
        selection_max_steps: 100,
        ..VapiParams::default()
    };
    let executor = LocalExecutor::new(2).unwrap();
    let run = learn(&task, &params, Seed(4), &executor, &mut |_| {}).unwrap();
    assert_eq!(run.model.feature_dim, 2);
    let TaskSpec::CarOnTheHill(car) = &task else {
        unreachable!()
    };
    let fixed = CarOnHillParams {
        start: Some([-0.5, 0.0]),
        ..car.clone()
    };
    let mut env = fixed.build().unwrap();
    let mut observation = crate::env::Environment::reset(&mut env, Seed(0));
    let mut reached = false;
    for _ in 0..100 {
        let action = run.model.act_on(&observation).unwrap();
        let step =
            crate::env::Environment::step(&mut env, &crate::env::Action::Discrete(action)).unwrap();
        if step.terminated {
            reached = step.reward > 0.0;
            break;
        }
        observation = step.observation;
    }
    assert!(reached, "the policy does not reach the top from (−0.5, 0)");
    assert!(matches!(observation, Observation::Vector(_)));
}

#[test]
fn parameters_out_of_range_name_the_field() {
    let bad = VapiParams {
        backups: 0,
        ..VapiParams::default()
    };
    assert_eq!(bad.validate().unwrap_err().key, "backups");
    let bad = VapiParams {
        discount: 1.0,
        ..VapiParams::default()
    };
    assert_eq!(bad.validate().unwrap_err().key, "discount");
    let bad = VapiParams {
        k: Some(0),
        ..VapiParams::default()
    };
    assert_eq!(bad.validate().unwrap_err().key, "k");
}

#[test]
fn a_parameter_refused_at_learn_time_names_its_dotted_key_not_the_executor() {
    let task = TaskSpec::CarOnTheHill(CarOnHillParams {
        observation: CarObservation::State,
        ..CarOnHillParams::default()
    });
    let params = VapiParams {
        discount: 1.5,
        ..VapiParams::default()
    };
    let executor = LocalExecutor::new(1).unwrap();
    let error = learn(&task, &params, Seed(4), &executor, &mut |_| {}).unwrap_err();
    let crate::learn_error::LearnError::InvalidParameter(invalid) = &error else {
        panic!("not a parameter error: {error:?}");
    };
    assert_eq!(invalid.key, "vapi.discount");
    assert_eq!(invalid.expected, "a number in [0, 1)");
    assert!(error.is_bad_input());
    assert!(!error.to_string().contains("unavailable"), "{error}");
}
