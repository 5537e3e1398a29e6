//! Tests of the RL core against MDPs with known answers.

use super::*;
use crate::env::{GridworldParams, TimeLimit};
use crate::seed::Seed;
use rand::RngExt;

fn chain(n: usize, discount: f64) -> FiniteMdp {
    // States 0..n; action 0 moves right, action 1 stays. Leaving state n-1 to the right ends the
    // episode with reward 1; everything else pays 0.
    let mut mdp = FiniteMdp::new(n, 2, discount).unwrap();
    for s in 0..n {
        let right = if s + 1 == n {
            Next::Terminal
        } else {
            Next::State(s + 1)
        };
        let reward = if s + 1 == n { 1.0 } else { 0.0 };
        mdp.set(s, 0, reward, &[(right, 1.0)]).unwrap();
        mdp.set(s, 1, 0.0, &[(Next::State(s), 1.0)]).unwrap();
    }
    mdp
}

#[test]
fn chain_value_has_closed_form() {
    let (n, gamma) = (10, 0.9);
    let solution = value_iteration(&chain(n, gamma), SolveOptions::default()).unwrap();
    for s in 0..n {
        // V*(s) = γ^(n-1-s): n-1-s free moves, then the rewarded exit.
        let expected = gamma.powi((n - 1 - s) as i32);
        assert!((solution.values[s] - expected).abs() < 1e-10, "state {s}");
        assert_eq!(solution.policy[s], Some(0));
    }
}

#[test]
fn stochastic_two_state_mdp_solved_by_hand() {
    // State 0: action 0 ("safe") pays 1 and stays in 0; action 1 ("risky") pays 0 and moves to
    // state 1 with probability 0.5 (else stays). State 1: its only action pays 2 and stays.
    // With γ = 0.5: V(1) = 2 / (1 − 0.5) = 4. Safe: V = 1/(1−0.5) = 2.
    // Risky: V = 0.5·(0.5·4 + 0.5·V) ⇒ V = 1 + 0.25·V ⇒ V = 4/3. So safe is optimal, V(0) = 2.
    let mut mdp = FiniteMdp::new(2, 2, 0.5).unwrap();
    mdp.set(0, 0, 1.0, &[(Next::State(0), 1.0)]).unwrap();
    mdp.set(0, 1, 0.0, &[(Next::State(1), 0.5), (Next::State(0), 0.5)])
        .unwrap();
    mdp.set(1, 0, 2.0, &[(Next::State(1), 1.0)]).unwrap();
    for solution in [
        value_iteration(&mdp, SolveOptions::default()).unwrap(),
        policy_iteration(&mdp, SolveOptions::default()).unwrap(),
    ] {
        assert!((solution.values[0] - 2.0).abs() < 1e-10);
        assert!((solution.values[1] - 4.0).abs() < 1e-10);
        assert_eq!(solution.policy[0], Some(0));
        // Q(0, risky) = 0 + 0.5·(0.5·4 + 0.5·2) = 1.5.
        assert!((solution.q.get(0, 1) - 1.5).abs() < 1e-10);
        // Action 1 is not defined in state 1: masked, never greedy.
        assert!(!solution.q.is_available(1, 1));
    }
    let risky = policy_evaluation(&mdp, &[Some(1), Some(0)]).unwrap();
    assert!((risky[0] - 4.0 / 3.0).abs() < 1e-12);
}

fn random_mdp(seed: u64, n: usize, m: usize) -> FiniteMdp {
    let mut rng = Seed(seed).rng();
    let mut mdp = FiniteMdp::new(n, m, 0.9).unwrap();
    for s in 0..n {
        for a in 0..m {
            let mut weights: Vec<f64> = (0..3).map(|_| rng.random_range(0.0..1.0)).collect();
            let terminal_weight = rng.random_range(0.0..0.2);
            let total: f64 = weights.iter().sum::<f64>() + terminal_weight;
            let mut outcomes: Vec<(Next, f64)> = weights
                .drain(..)
                .map(|w| (Next::State(rng.random_range(0..n)), w / total))
                .collect();
            outcomes.push((Next::Terminal, terminal_weight / total));
            mdp.set(s, a, rng.random_range(-1.0..1.0), &outcomes)
                .unwrap();
        }
    }
    mdp
}

#[test]
fn value_and_policy_iteration_agree() {
    for seed in 0..5 {
        let mdp = random_mdp(seed, 30, 4);
        let vi = value_iteration(&mdp, SolveOptions::default()).unwrap();
        let pi = policy_iteration(&mdp, SolveOptions::default()).unwrap();
        for s in 0..mdp.n_states() {
            assert!(
                (vi.values[s] - pi.values[s]).abs() < 1e-9,
                "seed {seed} state {s}: {} vs {}",
                vi.values[s],
                pi.values[s]
            );
        }
        assert_eq!(vi.policy, pi.policy, "seed {seed}");
    }
}

#[test]
fn malformed_mdps_are_refused() {
    let mut mdp = FiniteMdp::new(2, 1, 0.9).unwrap();
    assert!(mdp.set(0, 0, 0.0, &[(Next::State(1), 0.7)]).is_err());
    assert!(mdp.set(0, 0, f64::NAN, &[(Next::State(1), 1.0)]).is_err());
    assert!(mdp.set(0, 0, 0.0, &[(Next::State(5), 1.0)]).is_err());
    assert!(mdp.set(3, 0, 0.0, &[(Next::State(1), 1.0)]).is_err());
    assert!(FiniteMdp::new(2, 1, 1.0).is_err());
}

fn interaction(
    state: usize,
    action: usize,
    reward: f64,
    next_state: usize,
    terminal: bool,
) -> Interaction {
    Interaction {
        state,
        action,
        reward,
        next_state,
        terminal,
    }
}

#[test]
fn estimation_uses_frequencies_and_handles_unvisited_pairs() {
    let batch = [
        interaction(0, 0, 1.0, 1, false),
        interaction(0, 0, 3.0, 0, false),
        interaction(0, 0, 2.0, 1, false),
        interaction(0, 0, 2.0, 0, true),
        interaction(1, 1, 5.0, 1, true),
    ];
    let est = estimate_mdp(3, 2, 0.9, &batch, UnvisitedPairs::Unavailable).unwrap();
    let sa = est.mdp.get(0, 0).unwrap();
    assert_eq!(sa.reward, 2.0);
    assert_eq!(sa.outcomes, vec![(0, 0.25), (1, 0.5)]);
    assert_eq!(sa.terminal, 0.25);
    assert_eq!(est.visits, vec![4, 0, 0, 1, 0, 0]);
    assert!(
        est.mdp.get(0, 1).is_none(),
        "unvisited pair must be unavailable"
    );
    assert!(est.mdp.get(2, 0).is_none());
    let solution = value_iteration(&est.mdp, SolveOptions::default()).unwrap();
    assert_eq!(
        solution.policy[2], None,
        "a never-visited state has no action"
    );
    assert_eq!(solution.values[2], 0.0);

    let valued = estimate_mdp(3, 2, 0.9, &batch, UnvisitedPairs::Value(-7.0)).unwrap();
    let q = value_iteration(&valued.mdp, SolveOptions::default())
        .unwrap()
        .q;
    assert_eq!(q.get(0, 1), -7.0);
    assert_eq!(q.get(2, 1), -7.0);

    // A NaN reward or an out-of-range state names the interaction.
    let bad = [interaction(0, 0, f64::NAN, 1, false)];
    let err = estimate_mdp(3, 2, 0.9, &bad, UnvisitedPairs::Unavailable).unwrap_err();
    assert_eq!(
        err,
        RlError::InvalidInteraction {
            index: 0,
            message: "reward is NaN".into()
        }
    );
    let bad = [
        interaction(0, 0, 0.0, 1, false),
        interaction(9, 0, 0.0, 1, false),
    ];
    assert!(matches!(
        estimate_mdp(3, 2, 0.9, &bad, UnvisitedPairs::Unavailable),
        Err(RlError::InvalidInteraction { index: 1, .. })
    ));
}

#[test]
fn residuals_of_the_estimated_fixed_point_have_zero_mean_per_pair() {
    // The key property RLVC relies on: at the fixed point of the MDP estimated from a batch,
    // each (state, action)'s residuals over that batch average to zero.
    let mut rng = Seed(3).rng();
    let batch: Vec<Interaction> = (0..400)
        .map(|_| {
            let state = rng.random_range(0..4);
            interaction(
                state,
                rng.random_range(0..2),
                rng.random_range(-1.0..1.0),
                rng.random_range(0..4),
                rng.random_bool(0.1),
            )
        })
        .collect();
    let est = estimate_mdp(4, 2, 0.8, &batch, UnvisitedPairs::Unavailable).unwrap();
    let q = value_iteration(&est.mdp, SolveOptions::default())
        .unwrap()
        .q;
    let residuals = bellman_residuals(&q, 0.8, &batch).unwrap();
    for s in 0..4 {
        for a in 0..2 {
            let mine: Vec<f64> = batch
                .iter()
                .zip(&residuals)
                .filter(|(it, _)| it.state == s && it.action == a)
                .map(|(_, &d)| d)
                .collect();
            let mean = mine.iter().sum::<f64>() / mine.len() as f64;
            assert!(mean.abs() < 1e-9, "pair ({s}, {a}) mean residual {mean}");
        }
    }
    // And a residual is what its formula says.
    let it = batch[0];
    let expected = it.reward
        + if it.terminal {
            0.0
        } else {
            0.8 * q.max(it.next_state)
        }
        - q.get(it.state, it.action);
    assert_eq!(residuals[0], expected);
}

const MAZE: &str = "
#######
#S..#.#
#.#.#.#
#.#...#
#...#G#
#######
";

#[test]
fn q_learning_finds_the_optimal_greedy_policy_on_a_gridworld() {
    let params = GridworldParams {
        layout: MAZE.into(),
        ..GridworldParams::default()
    };
    let mut env = TimeLimit::new(params.build().unwrap(), 100);
    let learner = QLearningParams {
        episodes: 400,
        max_steps: 100,
        discount: 0.9,
        ..QLearningParams::default()
    };
    let run = q_learning(&mut env, &learner, Seed(11), &mut |_| {}).unwrap();
    let layout = env.inner().layout();
    // Every state on the way from the start must pick a shortest-path move.
    let mut state = layout.starts()[0];
    let mut steps = 0;
    while !layout.is_goal(state) {
        let a = run.q.greedy(state).unwrap();
        assert!(
            layout.optimal_actions(state).contains(&a),
            "state {state} at {:?}: greedy action {a} is not on a shortest path\n{}",
            layout.position(state),
            layout.render_policy(&run.q.greedy_policy())
        );
        state = layout.moved(state, crate::env::Move::ALL[a]);
        steps += 1;
    }
    assert_eq!(steps, layout.distance(layout.starts()[0]).unwrap() as usize);

    // The greedy policy of the exact MDP's solution is a shortest-path policy everywhere.
    let exact =
        value_iteration(&env.inner().to_mdp(0.9).unwrap(), SolveOptions::default()).unwrap();
    for s in 0..layout.n_states() {
        if let Some(a) = exact.policy[s] {
            assert!(layout.optimal_actions(s).contains(&a) || layout.is_goal(s));
        }
    }
}

#[test]
fn q_learning_is_deterministic_for_a_seed() {
    let params = GridworldParams {
        layout: MAZE.into(),
        slip: 0.2,
        ..GridworldParams::default()
    };
    let learner = QLearningParams {
        episodes: 50,
        ..QLearningParams::default()
    };
    let run = |seed| {
        let mut env = params.build().unwrap();
        q_learning(&mut env, &learner, Seed(seed), &mut |_| {}).unwrap()
    };
    assert_eq!(run(5), run(5));
    assert_ne!(run(5).q, run(6).q);
}

#[test]
fn q_learning_refuses_a_parameter_by_its_dotted_key() {
    let mut env = GridworldParams {
        layout: MAZE.into(),
        ..GridworldParams::default()
    }
    .build()
    .unwrap();
    let learner = QLearningParams {
        discount: 1.5,
        ..QLearningParams::default()
    };
    let error = q_learning(&mut env, &learner, Seed(5), &mut |_| {}).unwrap_err();
    assert!(
        matches!(
            &error,
            crate::learn_error::LearnError::InvalidParameter(p) if p.key == "q_learning.discount"
        ),
        "{error:?}"
    );
    assert_eq!(
        error.to_string(),
        "`q_learning.discount` is invalid: expected a number in [0, 1)"
    );
}
