//! vcp's core library: everything vcp computes, with no networking.
//!
//! One home per concept of the thesis "Closed-Loop Learning of Visual Control Policies":
//! [`rl`] (finite MDPs, value and policy iteration, Q-learning), [`env`](mod@env) (the
//! Gymnasium-shaped environment trait and built-in tasks), [`trees`] (Extra-Trees), [`vision`]
//! (visual features), [`rlvc`] (Reinforcement Learning of Visual Classes), [`vapi`] (Visual
//! Approximate Policy Iteration), [`data`] (interaction databases), [`policy`] (learned policies
//! of every kind), [`exec`] (pure seeded tasks and executors), [`seed`] (seed derivation),
//! [`job`] (typed job files of every kind), [`param_error`] (a key of a job file out of range)
//! and [`limits`] (the bounds on every count and size they may ask for).

pub mod data;
pub mod env;
pub mod exec;
pub mod files;
pub mod job;
pub mod learn_error;
pub mod limits;
pub mod param_error;
pub mod policy;
pub mod rl;
pub mod rljc;
pub mod rlvc;
pub mod seed;
pub mod trees;
pub mod vapi;
pub mod vision;
