//! Tasks as job files name them (`[task.<name>]`), and the catalogue `vcp tasks` prints.

use super::{
    BinaryGridworldParams, CampusParams, CarOnHillParams, EnvError, Evaluable, GridworldParams,
    NavigationActions, NavigationParams, VisualGridworldParams,
};
use crate::param_error::ParamError;
use serde::{Deserialize, Serialize};

/// The task of a job: `[task.<name>]` in a job file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TaskSpec {
    /// A plain gridworld from a text layout.
    Gridworld(GridworldParams),
    /// A gridworld perceived as bits (§4.5).
    BinaryGridworld(BinaryGridworldParams),
    /// A gridworld perceived through photographs (§4.6.2).
    VisualGridworld(VisualGridworldParams),
    /// Noisy navigation on a photograph with four moves (§4.6.3).
    Navigation(NavigationParams),
    /// Places × headings seen through photographs (§5.1.5).
    Campus(CampusParams),
    /// Car-on-the-hill, from pixels or from (position, speed) (§5.2.4).
    CarOnTheHill(CarOnHillParams),
    /// Navigation with a continuous heading (§7.5).
    ContinuousNavigation(NavigationParams),
}

impl TaskSpec {
    /// The task's name as written in job files.
    pub fn name(&self) -> &'static str {
        match self {
            TaskSpec::Gridworld(_) => "gridworld",
            TaskSpec::BinaryGridworld(_) => "binary-gridworld",
            TaskSpec::VisualGridworld(_) => "visual-gridworld",
            TaskSpec::Navigation(_) => "navigation",
            TaskSpec::Campus(_) => "campus",
            TaskSpec::CarOnTheHill(_) => "car-on-the-hill",
            TaskSpec::ContinuousNavigation(_) => "continuous-navigation",
        }
    }

    /// Reads referenced files into the spec; errors name the field.
    pub fn resolve_files<'a>(
        &mut self,
        files: impl Into<crate::files::JobFiles<'a>>,
    ) -> Result<(), ParamError> {
        let files = files.into();
        let prefix = format!("task.{}", self.name());
        match self {
            TaskSpec::Gridworld(p) => p.resolve_files(files),
            // A photograph is all these tasks read from files.
            TaskSpec::VisualGridworld(VisualGridworldParams { photo, .. })
            | TaskSpec::Navigation(NavigationParams { photo, .. })
            | TaskSpec::ContinuousNavigation(NavigationParams { photo, .. }) => photo
                .resolve(files)
                .map_err(|e| ParamError::new("photo", e.to_string())),
            TaskSpec::Campus(p) => p.resolve_files(files),
            TaskSpec::BinaryGridworld(_) | TaskSpec::CarOnTheHill(_) => Ok(()),
        }
        .map_err(|e| e.within(&prefix))
    }

    /// Checks every parameter; errors name the field and what was expected.
    pub fn validate(&self) -> Result<(), ParamError> {
        let prefix = format!("task.{}", self.name());
        match self {
            TaskSpec::Gridworld(p) => p.validate(),
            TaskSpec::BinaryGridworld(p) => p.validate(),
            TaskSpec::VisualGridworld(p) => p.validate(),
            TaskSpec::Navigation(p) => p.validate(NavigationActions::Moves),
            TaskSpec::ContinuousNavigation(p) => p.validate(NavigationActions::Heading),
            TaskSpec::Campus(p) => p.validate(),
            TaskSpec::CarOnTheHill(p) => p.validate(),
        }
        .map_err(|e| e.within(&prefix))
    }

    /// Bytes of one percept as a learner stores it, and whether it is an image: an RGB image's
    /// pixels, a vector's floats (at most 64 code bits for the binary gridworld), an index. What
    /// [`crate::job::Job::memory_estimate`] multiplies by the distinct percepts.
    pub fn percept_bytes(&self) -> (u64, bool) {
        let rgb = |w: u32, h: u32| (u64::from(w) * u64::from(h) * 3, true);
        match self {
            TaskSpec::Gridworld(_) => (8, false),
            TaskSpec::BinaryGridworld(p) => (4 * (64 + p.distractor_bits as u64), false),
            TaskSpec::VisualGridworld(p) => rgb(p.view, p.view),
            TaskSpec::Navigation(p) | TaskSpec::ContinuousNavigation(p) => rgb(p.window, p.window),
            TaskSpec::Campus(p) => rgb(p.view_width, p.view_height),
            TaskSpec::CarOnTheHill(p) => match p.observation {
                super::CarObservation::Image => rgb(p.width, p.height),
                super::CarObservation::State => (8, false),
            },
        }
    }

    /// How many distinct percepts the task can show, where that is finite and known from its
    /// parameters: a visual gridworld's open cells, a campus's places × 4 headings × the views
    /// shown of each. `None` for
    /// continuous tasks, whose every percept is new. A database never holds more distinct
    /// percepts than this, whatever its interactions.
    pub fn distinct_percepts(&self) -> Option<u64> {
        match self {
            TaskSpec::Gridworld(_) => None,
            TaskSpec::VisualGridworld(p) => p.open_cells(),
            TaskSpec::Campus(p) => {
                Some(p.places.len() as u64 * 4 * p.shown_views_per_pose() as u64)
            }
            TaskSpec::BinaryGridworld(_)
            | TaskSpec::Navigation(_)
            | TaskSpec::ContinuousNavigation(_)
            | TaskSpec::CarOnTheHill(_) => None,
        }
    }

    /// Whether the task's actions form a box (continuous), as RLJC needs, rather than a finite
    /// set.
    pub fn has_continuous_actions(&self) -> bool {
        match self {
            TaskSpec::ContinuousNavigation(_) => true,
            TaskSpec::CarOnTheHill(p) => p.forces == super::CarForces::Continuous,
            _ => false,
        }
    }

    /// The same task with episodes starting anywhere (every non-goal cell, place or point): what
    /// learners explore from, so that distant states are visited without a long random walk.
    /// Evaluation keeps the task's own start distribution.
    pub fn with_exploring_starts(&self) -> TaskSpec {
        let mut spec = self.clone();
        match &mut spec {
            TaskSpec::Gridworld(p) => p.start_anywhere = true,
            TaskSpec::BinaryGridworld(p) => p.start_anywhere = true,
            TaskSpec::VisualGridworld(p) => p.start_anywhere = true,
            TaskSpec::Navigation(p) | TaskSpec::ContinuousNavigation(p) => p.start = None,
            TaskSpec::Campus(p) => p.start.clear(),
            TaskSpec::CarOnTheHill(p) => p.start = None,
        }
        spec
    }

    /// The same task showing views held out from learning, for tasks that have some (a campus
    /// with `test_views_per_pose`): evaluation reports success on them beside the training
    /// views. `None` for every other task.
    pub fn with_test_views(&self) -> Option<TaskSpec> {
        match self {
            TaskSpec::Campus(p) => p.with_test_views().map(TaskSpec::Campus),
            _ => None,
        }
    }

    /// Builds the environment, with evaluation access.
    pub fn build(&self) -> Result<Box<dyn Evaluable>, EnvError> {
        Ok(match self {
            TaskSpec::Gridworld(p) => {
                Box::new(p.build().map_err(|e| EnvError::Config(e.to_string()))?)
            }
            TaskSpec::BinaryGridworld(p) => Box::new(p.build()?),
            TaskSpec::VisualGridworld(p) => Box::new(p.build()?),
            TaskSpec::Navigation(p) => Box::new(p.build(NavigationActions::Moves)?),
            TaskSpec::ContinuousNavigation(p) => Box::new(p.build(NavigationActions::Heading)?),
            TaskSpec::Campus(p) => Box::new(p.build()?),
            TaskSpec::CarOnTheHill(p) => Box::new(p.build()?),
        })
    }
}

/// One parameter of a built-in task.
#[derive(Debug, Clone, Serialize)]
pub struct ParamInfo {
    /// Key in the job file.
    pub name: &'static str,
    /// Default value (`None` for optional keys, unset by default): a JSON value in
    /// `vcp tasks --json`.
    pub default: Option<toml::Value>,
    /// What it means.
    pub doc: &'static str,
}

impl ParamInfo {
    /// The default as `vcp tasks` prints it: TOML, shortened where it would not fit a line.
    pub fn default_text(&self) -> String {
        match &self.default {
            Some(toml::Value::String(s)) if s.contains('\n') => "(multi-line text)".into(),
            Some(toml::Value::Array(a)) if a.len() > 4 => format!("({} entries)", a.len()),
            Some(v) => v.to_string(),
            None => "(unset)".into(),
        }
    }
}

/// A built-in task, as `vcp tasks` lists it.
#[derive(Debug, Clone, Serialize)]
pub struct TaskInfo {
    /// Name in `[task.<name>]`.
    pub name: &'static str,
    /// Thesis section.
    pub thesis: &'static str,
    /// One line.
    pub summary: &'static str,
    /// What the agent perceives.
    pub observation: &'static str,
    /// What the agent can do.
    pub actions: &'static str,
    /// Its parameters.
    pub params: Vec<ParamInfo>,
}

/// Pairs each documented key with its default, read from the parameters' own `Default`.
fn params<T: Serialize + Default>(docs: &[(&'static str, &'static str)]) -> Vec<ParamInfo> {
    let defaults =
        toml::Value::try_from(T::default()).unwrap_or(toml::Value::Table(Default::default()));
    docs.iter()
        .map(|&(name, doc)| ParamInfo {
            name,
            default: defaults.get(name).cloned(),
            doc,
        })
        .collect()
}

const PHOTO_DOC: &str = "a bundled photo (coffee, chelsea, astronaut, rocket, camera, hubble) or a PNG/JPEG path relative to the job file";

/// Every built-in task with its parameters and defaults.
pub fn catalog() -> Vec<TaskInfo> {
    let rewards = [
        (
            "goal_reward",
            "reward for reaching the goal (ends the episode)",
        ),
        ("step_reward", "reward of every other step"),
    ];
    let navigation = |actions| {
        let mut docs = vec![
            ("photo", PHOTO_DOC),
            (
                "photo_size",
                "[width, height] to resample the photo to first (square: moves span as many pixels down as across); unset: as it is",
            ),
            ("window", "side of the perceived window, in pixels"),
            ("step", "move length, as a fraction of the square's side"),
            (
                "noise",
                "deviation of the Gaussian noise added to each coordinate of a move",
            ),
            (
                "goal",
                "goal region { x0, y0, x1, y1 } in the unit square, y downwards",
            ),
            (
                "start",
                "fixed start [x, y]; unset: uniform outside the goal",
            ),
            ("actions", actions),
        ];
        docs.extend(rewards);
        params::<NavigationParams>(&docs)
    };
    let grid_docs = |extra: &[(&'static str, &'static str)]| {
        let mut docs = extra.to_vec();
        docs.extend(rewards);
        docs.push((
            "slip",
            "probability that a move is replaced by a uniformly drawn one",
        ));
        docs.push((
            "start_anywhere",
            "start episodes in any non-goal cell instead of the S cells",
        ));
        docs
    };
    vec![
        TaskInfo {
            name: "gridworld",
            thesis: "ch. 2",
            summary: "a plain gridworld from a text layout, with an exact shortest-path solver",
            observation: "the index of the agent's cell (discrete)",
            actions: "4 moves: 0 up, 1 right, 2 down, 3 left (into a wall: stay)",
            params: params::<GridworldParams>(&grid_docs(&[
                (
                    "layout",
                    "rows of '#' wall, '.' free, 'S' start, 'G' goal (required, or layout_file)",
                ),
                (
                    "layout_file",
                    "file holding the layout, relative to the job file",
                ),
            ])),
        },
        TaskInfo {
            name: "binary-gridworld",
            thesis: "§4.5",
            summary: "a gridworld perceived as bits: row and column codes plus random distractor bits",
            observation: "a 0/1 vector: binary row code, binary column code, distractor bits",
            actions: "4 moves: 0 up, 1 right, 2 down, 3 left",
            params: params::<BinaryGridworldParams>(&grid_docs(&[
                ("layout", "rows of '#' wall, '.' free, 'S' start, 'G' goal"),
                (
                    "distractor_bits",
                    "fair random bits appended to every percept",
                ),
            ])),
        },
        TaskInfo {
            name: "visual-gridworld",
            thesis: "§4.6.2",
            summary: "a gridworld where each cell shows a crop of a real photograph",
            observation: "an RGB image view×view: the crop assigned to the agent's cell",
            actions: "4 moves: 0 up, 1 right, 2 down, 3 left",
            params: params::<VisualGridworldParams>(&grid_docs(&[
                (
                    "preset",
                    "\"small\" (16 cells) or \"large\" (47 cells), unless layout is given",
                ),
                ("layout", "a layout text of one's own"),
                ("photo", PHOTO_DOC),
                ("view", "side of each cell's view, in pixels"),
            ])),
        },
        TaskInfo {
            name: "navigation",
            thesis: "§4.6.3",
            summary: "noisy continuous navigation on a photograph, perceiving the window around the agent",
            observation: "an RGB image window×window around the agent's position",
            actions: "4 moves of length step: 0 up, 1 right, 2 down, 3 left, with Gaussian noise",
            params: navigation("\"moves\" (the only choice here)"),
        },
        TaskInfo {
            name: "campus",
            thesis: "§5.1.5",
            summary: "places × 4 headings, each seen in views cut from a photograph (varied in viewpoint, light and noise); graph from the job file",
            observation: "an RGB image view_width×view_height: one of the views of the agent's place and heading",
            actions: "3: 0 forward (to the linked place, if any), 1 turn left, 2 turn right",
            params: params::<CampusParams>(&[
                (
                    "places",
                    "[[task.campus.places]] with name, photo, band = [top, height], north/east/south/west = place",
                ),
                (
                    "start",
                    "places an episode starts from (any heading); empty: all but the goal",
                ),
                ("goal", "the goal place"),
                ("view_width", "view width in pixels"),
                ("view_height", "view height in pixels"),
                rewards[0],
                rewards[1],
                (
                    "views_per_pose",
                    "views of each (place, heading) shown while learning; an observation shows one at random",
                ),
                (
                    "test_views_per_pose",
                    "further views of each (place, heading), held out from learning: evaluation also reports success on them",
                ),
                (
                    "shift",
                    "viewpoint: each view's crop moves by up to this fraction of its width and height, in [0, 0.5]",
                ),
                (
                    "zoom",
                    "each view's crop shrinks by up to this fraction (a step closer), in [0, 0.5]",
                ),
                (
                    "light",
                    "each view's pixels are scaled by a gain in [1 - light, 1 + light], light in [0, 0.9]",
                ),
                (
                    "noise",
                    "sensor noise: deviation of the Gaussian noise on every pixel channel, in levels of 255, in [0, 64]",
                ),
                (
                    "views_seed",
                    "seed the views' variations are drawn from (the same views whatever the job's seed)",
                ),
                (
                    "shown_views",
                    "\"training\" or \"test\" (the held-out views; what `vcp render` then draws)",
                ),
            ]),
        },
        TaskInfo {
            name: "car-on-the-hill",
            thesis: "§5.2.4",
            summary: "Ernst et al.'s car-on-the-hill, rendered as an image or given as (position, speed)",
            observation: "an RGB image (hill, car, speed gauge) or the vector (p, s)",
            actions: "2: 0 push left (u = −4), 1 push right (u = +4); or a force u in [−4, 4]",
            params: params::<CarOnHillParams>(&[
                ("observation", "\"image\" or \"state\""),
                ("width", "image width in pixels"),
                ("height", "image height in pixels"),
                ("start", "fixed start [p, s]; unset: uniform"),
                (
                    "reference_resolution",
                    "grid cells per axis of the reference optimal policy",
                ),
                (
                    "forces",
                    "\"two\" (u = ∓4, actions 0 and 1) or \"continuous\" (any u in [−4, 4], for RLJC)",
                ),
            ]),
        },
        TaskInfo {
            name: "continuous-navigation",
            thesis: "§7.5",
            summary: "navigation with a continuous heading (and optionally a step length), for RLJC",
            observation: "an RGB image window×window around the agent's position",
            actions: "heading in [0, 2π) (0 east, π/2 south), or [heading, length ≤ step]",
            params: navigation("\"heading\" or \"heading-and-length\""),
        },
    ]
}
