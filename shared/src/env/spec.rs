//! Tasks as job files name them, and the catalogue `vcp tasks` prints.

use super::GridworldParams;
use serde::{Deserialize, Serialize};

/// The task of a job: `[task.<name>]` in a job file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TaskSpec {
    /// A plain gridworld from a text layout.
    Gridworld(GridworldParams),
}

impl TaskSpec {
    /// The task's name as written in job files.
    pub fn name(&self) -> &'static str {
        match self {
            TaskSpec::Gridworld(_) => "gridworld",
        }
    }

    /// Reads referenced files (relative to `base`) into the spec; errors name the field.
    pub fn resolve_files(&mut self, base: &std::path::Path) -> Result<(), (String, String)> {
        let prefix = format!("task.{}", self.name());
        match self {
            TaskSpec::Gridworld(p) => p.resolve_files(base),
        }
        .map_err(|(key, expected)| (format!("{prefix}.{key}"), expected))
    }

    /// Checks every parameter; errors name the field and what was expected.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let prefix = format!("task.{}", self.name());
        match self {
            TaskSpec::Gridworld(p) => p.validate(),
        }
        .map_err(|(key, expected)| (format!("{prefix}.{key}"), expected))
    }
}

/// One parameter of a built-in task.
#[derive(Debug, Clone, Serialize)]
pub struct ParamInfo {
    /// Key in the job file.
    pub name: &'static str,
    /// Its TOML type.
    pub kind: &'static str,
    /// Default value, as TOML.
    pub default: String,
    /// What it means.
    pub doc: &'static str,
}

/// A built-in task, as `vcp tasks` lists it.
#[derive(Debug, Clone, Serialize)]
pub struct TaskInfo {
    /// Name in `[task.<name>]`.
    pub name: &'static str,
    /// One line.
    pub summary: &'static str,
    /// What the agent perceives.
    pub observation: &'static str,
    /// What the agent can do.
    pub actions: &'static str,
    /// Its parameters.
    pub params: Vec<ParamInfo>,
}

/// Every built-in task with its parameters and defaults.
pub fn catalog() -> Vec<TaskInfo> {
    let grid = GridworldParams::default();
    vec![TaskInfo {
        name: "gridworld",
        summary: "a plain gridworld from a text layout, with an exact shortest-path solver",
        observation: "the index of the agent's cell (discrete)",
        actions: "4 moves: 0 up, 1 right, 2 down, 3 left (into a wall: stay)",
        params: vec![
            ParamInfo {
                name: "layout",
                kind: "string",
                default: "(required, or layout_file)".into(),
                doc: "rows of '#' wall, '.' free, 'S' start, 'G' goal",
            },
            ParamInfo {
                name: "layout_file",
                kind: "path",
                default: "(none)".into(),
                doc: "file holding the layout, relative to the job file",
            },
            ParamInfo {
                name: "goal_reward",
                kind: "float",
                default: grid.goal_reward.to_string(),
                doc: "reward for entering a goal (ends the episode)",
            },
            ParamInfo {
                name: "step_reward",
                kind: "float",
                default: grid.step_reward.to_string(),
                doc: "reward of every other move",
            },
            ParamInfo {
                name: "slip",
                kind: "float in [0, 1]",
                default: grid.slip.to_string(),
                doc: "probability that a move is replaced by a uniformly drawn one",
            },
        ],
    }]
}
