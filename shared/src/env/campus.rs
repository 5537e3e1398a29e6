//! Navigation between places (thesis §5.1.5, with our own photographs): discrete places, each
//! seen in four headings, actions forward / turn left / turn right.
//!
//! Each place names a photograph and a horizontal band of it; the band is cut into four equal
//! parts, the views when facing north, east, south and west. Links come from the job file
//! (`north = "hall"`: moving forward while facing north leads to the hall) and are two-way
//! unless the other place says otherwise. Reaching the goal place ends the episode.
//!
//! Like the thesis's photographs, a pose can have several views (`views_per_pose`), each the
//! cut seen from a slightly different viewpoint (`shift`, `zoom`), in other light (`light`) and
//! through a noisy sensor (`noise`), drawn from `views_seed`; every observation shows one of
//! them at random. `test_views_per_pose` further views of each pose, drawn apart from the
//! training ones, are held out from learning: evaluation also runs on them
//! ([`CampusParams::with_test_views`]).

use super::{
    Action, EnvError, Environment, Evaluable, Observation, Photo, Space, Step, TrueState, crop,
};
use crate::param_error::ParamError;
use crate::seed::{Rng, Seed};
use image::RgbImage;
use rand::RngExt;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Heading names, indexed 0 north, 1 east, 2 south, 3 west.
pub const HEADINGS: [&str; 4] = ["north", "east", "south", "west"];

/// One place: `[[task.campus.places]]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaceSpec {
    /// Unique name.
    pub name: String,
    /// The photograph its four views are cut from.
    pub photo: Photo,
    /// The band of the photo used, as [top, height] fractions of its height.
    #[serde(default = "full_band")]
    pub band: [f64; 2],
    /// The place ahead when facing north.
    #[serde(default)]
    pub north: Option<String>,
    /// The place ahead when facing east.
    #[serde(default)]
    pub east: Option<String>,
    /// The place ahead when facing south.
    #[serde(default)]
    pub south: Option<String>,
    /// The place ahead when facing west.
    #[serde(default)]
    pub west: Option<String>,
}

fn full_band() -> [f64; 2] {
    [0.0, 1.0]
}

/// `[task.campus]` in a job file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CampusParams {
    /// The places and their links.
    pub places: Vec<PlaceSpec>,
    /// Places an episode may start from (any heading); empty: every place but the goal.
    pub start: Vec<String>,
    /// The goal place.
    pub goal: String,
    /// View width in pixels.
    pub view_width: u32,
    /// View height in pixels.
    pub view_height: u32,
    /// Reward for reaching the goal.
    pub goal_reward: f64,
    /// Reward of every other action.
    pub step_reward: f64,
    /// Views of each (place, heading) that episodes show while learning.
    pub views_per_pose: usize,
    /// Further views of each (place, heading), held out from learning for evaluation.
    pub test_views_per_pose: usize,
    /// Viewpoint: a view's crop moves by up to this fraction of its width and of its height.
    pub shift: f64,
    /// A view's crop shrinks by up to this fraction of its size (a step closer).
    pub zoom: f64,
    /// Light: a view's pixels are scaled by a gain drawn in [1 − light, 1 + light].
    pub light: f64,
    /// Sensor noise: the deviation of the Gaussian noise added to every channel of every pixel,
    /// in levels of 0–255.
    pub noise: f64,
    /// The seed the views' variations are drawn from: the same views whatever the job's seed.
    pub views_seed: u64,
    /// Which views episodes show: the training ones, or the held-out test ones.
    pub shown_views: ViewSet,
}

/// One of a campus's two sets of views.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ViewSet {
    /// The `views_per_pose` views learning sees.
    #[default]
    Training,
    /// The `test_views_per_pose` views held out from learning.
    Test,
}

impl ViewSet {
    /// The name of the set, as the views' seeds are labelled.
    fn label(self) -> &'static str {
        match self {
            ViewSet::Training => "training",
            ViewSet::Test => "test",
        }
    }
}

fn place(name: &str, photo: &str, band: [f64; 2], links: [Option<&str>; 4]) -> PlaceSpec {
    let link = |i: usize| links[i].map(str::to_owned);
    PlaceSpec {
        name: name.into(),
        photo: Photo::Bundled(photo.into()),
        band,
        north: link(0),
        east: link(1),
        south: link(2),
        west: link(3),
    }
}

impl Default for CampusParams {
    fn default() -> Self {
        // Six places around a court, built from the bundled photographs.
        CampusParams {
            places: vec![
                place(
                    "gate",
                    "coffee",
                    [0.0, 0.5],
                    [Some("court"), None, None, None],
                ),
                place(
                    "court",
                    "coffee",
                    [0.5, 0.5],
                    [Some("hall"), Some("lab"), None, Some("garden")],
                ),
                place(
                    "hall",
                    "chelsea",
                    [0.0, 1.0],
                    [None, Some("library"), None, None],
                ),
                place(
                    "lab",
                    "astronaut",
                    [0.5, 0.5],
                    [Some("library"), None, None, None],
                ),
                place("library", "astronaut", [0.0, 0.5], [None, None, None, None]),
                place("garden", "rocket", [0.0, 1.0], [None, None, None, None]),
            ],
            start: vec!["gate".into()],
            goal: "library".into(),
            view_width: 64,
            view_height: 48,
            goal_reward: 1.0,
            step_reward: 0.0,
            views_per_pose: 1,
            test_views_per_pose: 0,
            shift: 0.0,
            zoom: 0.0,
            light: 0.0,
            noise: 0.0,
            views_seed: 0,
            shown_views: ViewSet::Training,
        }
    }
}

/// The resolved graph: `ahead[place][heading]`.
type Links = Vec<[Option<usize>; 4]>;

impl CampusParams {
    /// Reads the photos' files, if they name any.
    pub fn resolve_files<'a>(
        &mut self,
        files: impl Into<crate::files::JobFiles<'a>>,
    ) -> Result<(), ParamError> {
        let files = files.into();
        for p in &mut self.places {
            p.photo
                .resolve(files)
                .map_err(|e| ParamError::new("places", format!("for place {:?}: {e}", p.name)))?;
        }
        Ok(())
    }

    fn index(&self, name: &str) -> Option<usize> {
        self.places.iter().position(|p| p.name == name)
    }

    /// Resolves names into links, adding the reverse of every link not contradicted.
    fn links(&self) -> Result<Links, ParamError> {
        let mut links: Links = vec![[None; 4]; self.places.len()];
        for (i, p) in self.places.iter().enumerate() {
            for (h, target) in [&p.north, &p.east, &p.south, &p.west]
                .into_iter()
                .enumerate()
            {
                let Some(target) = target else { continue };
                let j = self.index(target).ok_or_else(|| {
                    ParamError::new(
                        "places",
                        format!(
                            "place {:?} links {} to {target:?}, which is not a place",
                            p.name, HEADINGS[h]
                        ),
                    )
                })?;
                links[i][h] = Some(j);
            }
        }
        let explicit = links.clone();
        for i in 0..links.len() {
            for h in 0..4 {
                let Some(j) = explicit[i][h] else { continue };
                // A link is two-way unless the other place says where that way leads.
                let back = (h + 2) % 4;
                if explicit[j][back].is_none() {
                    links[j][back] = Some(i);
                }
            }
        }
        Ok(links)
    }

    /// Checks the graph, names and sizes; the error names the offending field.
    pub fn validate(&self) -> Result<(), ParamError> {
        if !self.goal_reward.is_finite() {
            return Err(ParamError::new("goal_reward", "a finite number"));
        }
        if !self.step_reward.is_finite() {
            return Err(ParamError::new("step_reward", "a finite number"));
        }
        if self.places.len() < 2 {
            return Err(ParamError::new("places", "at least two places"));
        }
        crate::limits::at_most(
            self.places.len(),
            crate::limits::MAX_PLACES,
            "every place holds four views",
        )
        .map_err(|e| ParamError::new("places", e))?;
        for (i, p) in self.places.iter().enumerate() {
            if self.places[..i].iter().any(|q| q.name == p.name) {
                return Err(ParamError::new(
                    "places",
                    format!("unique names, but {:?} appears twice", p.name),
                ));
            }
            let [top, height] = p.band;
            if !(top >= 0.0 && height > 0.0 && top + height <= 1.0 + 1e-9) {
                return Err(ParamError::new(
                    "places",
                    format!("a band [top, height] inside [0, 1] for {:?}", p.name),
                ));
            }
        }
        let goal = self.index(&self.goal).ok_or_else(|| {
            ParamError::new(
                "goal",
                format!("the name of a place, but {:?} is none", self.goal),
            )
        })?;
        for s in &self.start {
            if self.index(s).is_none() {
                return Err(ParamError::new(
                    "start",
                    format!("names of places, but {s:?} is none"),
                ));
            }
        }
        crate::limits::check_view_side("view_width", self.view_width, 8)?;
        crate::limits::check_view_side("view_height", self.view_height, 8)?;
        self.validate_views()?;
        let links = self.links()?;
        let distances = distances_to(goal, &links);
        for &s in &self.starts(goal) {
            if (0..4).all(|h| distances[s * 4 + h].is_none()) {
                return Err(ParamError::new(
                    "goal",
                    format!(
                        "a place reachable from every start, but not from {:?}",
                        self.places[s].name
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Checks the views' counts and variations; the error names the key.
    fn validate_views(&self) -> Result<(), ParamError> {
        let why = "every view of every pose is drawn and held when the task is built";
        if self.views_per_pose == 0 {
            return Err(ParamError::new(
                "views_per_pose",
                "at least 1 view of each (place, heading)",
            ));
        }
        for (key, count) in [
            ("views_per_pose", self.views_per_pose),
            ("test_views_per_pose", self.test_views_per_pose),
        ] {
            crate::limits::at_most(count, crate::limits::MAX_VIEWS_PER_POSE, why)
                .map_err(|e| ParamError::new(key, e))?;
        }
        for (key, count) in [
            ("views_per_pose", self.views_per_pose),
            ("test_views_per_pose", self.test_views_per_pose),
        ] {
            let bytes = (self.places.len() as u64 * 4)
                .saturating_mul(count as u64)
                .saturating_mul(u64::from(self.view_width) * u64::from(self.view_height) * 3);
            crate::limits::at_most(
                bytes,
                crate::limits::MAX_CAMPUS_VIEW_BYTES,
                "bytes of pixels for one set of views (places × 4 × views × width × height × 3), \
                 which every task built from the campus holds",
            )
            .map_err(|e| ParamError::new(key, e))?;
        }
        for (key, value, max) in [
            ("shift", self.shift, 0.5),
            ("zoom", self.zoom, 0.5),
            ("light", self.light, 0.9),
            ("noise", self.noise, 64.0),
        ] {
            if !(0.0..=max).contains(&value) {
                return Err(ParamError::new(
                    key,
                    format!("a number in [0, {max}], not {value}"),
                ));
            }
        }
        let varied = self.shift > 0.0 || self.zoom > 0.0 || self.light > 0.0 || self.noise > 0.0;
        // Without variation every view of a pose is the same cut: more of them would be
        // copies, and "held-out" views would be the training ones.
        let unvaried = "but shift, zoom, light and noise are all 0, so every view of a pose is \
                        the same cut";
        if !varied && self.views_per_pose > 1 {
            return Err(ParamError::new(
                "views_per_pose",
                format!("1 when the views cannot differ ({unvaried})"),
            ));
        }
        if !varied && self.test_views_per_pose > 0 {
            return Err(ParamError::new(
                "test_views_per_pose",
                format!("0 when test views cannot differ from the training ones ({unvaried})"),
            ));
        }
        if self.shown_views == ViewSet::Test && self.test_views_per_pose == 0 {
            return Err(ParamError::new(
                "shown_views",
                "\"training\" while test_views_per_pose is 0 (there are no test views to show)",
            ));
        }
        Ok(())
    }

    /// The same task showing its held-out test views, when it has some: what evaluation also
    /// reports success on.
    pub fn with_test_views(&self) -> Option<CampusParams> {
        (self.test_views_per_pose > 0).then(|| CampusParams {
            shown_views: ViewSet::Test,
            ..self.clone()
        })
    }

    /// How many views of each pose episodes show.
    pub fn shown_views_per_pose(&self) -> usize {
        match self.shown_views {
            ViewSet::Training => self.views_per_pose,
            ViewSet::Test => self.test_views_per_pose,
        }
    }

    fn starts(&self, goal: usize) -> Vec<usize> {
        if self.start.is_empty() {
            (0..self.places.len()).filter(|&i| i != goal).collect()
        } else {
            self.start.iter().filter_map(|s| self.index(s)).collect()
        }
    }

    /// Builds the environment (decoding and cutting every view).
    pub fn build(&self) -> Result<Campus, EnvError> {
        self.validate()?;
        let links = self.links()?;
        let goal = self.index(&self.goal).unwrap_or(0);
        let per_pose = self.shown_views_per_pose();
        let views_seed = Seed(self.views_seed).child("campus-views");
        let mut views = Vec::with_capacity(self.places.len() * 4 * per_pose);
        for (place, p) in self.places.iter().enumerate() {
            let photo = p.photo.load()?;
            let top = (p.band[0] * f64::from(photo.height())).round() as i64;
            let band_height = ((p.band[1] * f64::from(photo.height())).round() as u32).max(1);
            let quarter = (photo.width() / 4).max(1);
            for heading in 0..4usize {
                let cut = Cut {
                    x: i64::from(quarter * heading as u32),
                    y: top,
                    width: quarter,
                    height: band_height,
                };
                // Seeded by the pose and the view's set and index, so that one set's views do
                // not change with the other's count.
                let pose_seed = views_seed
                    .child(place)
                    .child(heading)
                    .child(self.shown_views.label());
                for k in 0..per_pose {
                    views.push(self.photograph(&photo, cut, pose_seed.child(k)));
                }
            }
        }
        Ok(Campus {
            distances: distances_to(goal, &links),
            starts: self.starts(goal),
            links,
            goal,
            views,
            per_pose,
            params: self.clone(),
            rng: Seed(0).rng(),
            pose: (0, 0),
            running: false,
            reached_goal: false,
        })
    }
}

/// The part of a photograph a pose faces, before any variation.
#[derive(Debug, Clone, Copy)]
struct Cut {
    x: i64,
    y: i64,
    width: u32,
    height: u32,
}

impl CampusParams {
    /// One view of `cut`: the crop moved by up to `shift` and shrunk by up to `zoom`, resized to
    /// the view size, its pixels scaled by a gain within `light` and perturbed by `noise`, all
    /// drawn from `seed`. Without variation it is the cut itself, resized.
    fn photograph(&self, photo: &RgbImage, cut: Cut, seed: Seed) -> RgbImage {
        let mut rng = seed.rng();
        let mut uniform = || rng.random::<f64>();
        let scale = 1.0 - self.zoom * uniform();
        let dx = self.shift * (2.0 * uniform() - 1.0) * f64::from(cut.width);
        let dy = self.shift * (2.0 * uniform() - 1.0) * f64::from(cut.height);
        let gain = 1.0 + self.light * (2.0 * uniform() - 1.0);
        let width = ((f64::from(cut.width) * scale).round() as u32).max(1);
        let height = ((f64::from(cut.height) * scale).round() as u32).max(1);
        // The crop stays centred on the cut's centre, moved by (dx, dy).
        let x = cut.x + ((f64::from(cut.width - width) / 2.0 + dx).round() as i64);
        let y = cut.y + ((f64::from(cut.height - height) / 2.0 + dy).round() as i64);
        let part = crop(photo, x, y, width, height);
        let mut view = image::imageops::resize(
            &part,
            self.view_width,
            self.view_height,
            image::imageops::FilterType::Triangle,
        );
        if self.light > 0.0 || self.noise > 0.0 {
            for channel in view.iter_mut() {
                let noise = if self.noise > 0.0 {
                    crate::seed::standard_normal(&mut rng) * self.noise
                } else {
                    0.0
                };
                *channel = (f64::from(*channel) * gain + noise)
                    .round()
                    .clamp(0.0, 255.0) as u8;
            }
        }
        view
    }
}

/// The pose reached from (place, heading) by `action` (0 forward, 1 left, 2 right).
fn next_pose(links: &Links, (place, heading): (usize, usize), action: usize) -> (usize, usize) {
    match action {
        0 => (links[place][heading].unwrap_or(place), heading),
        1 => (place, (heading + 3) % 4),
        _ => (place, (heading + 1) % 4),
    }
}

/// Fewest actions from each pose (`place * 4 + heading`) to any pose at `goal`.
fn distances_to(goal: usize, links: &Links) -> Vec<Option<u32>> {
    let n = links.len() * 4;
    let mut reverse: Vec<Vec<usize>> = vec![Vec::new(); n];
    for place in 0..links.len() {
        for heading in 0..4 {
            for action in 0..3 {
                let (p, h) = next_pose(links, (place, heading), action);
                reverse[p * 4 + h].push(place * 4 + heading);
            }
        }
    }
    let mut distances = vec![None; n];
    let mut queue = VecDeque::new();
    for h in 0..4 {
        distances[goal * 4 + h] = Some(0);
        queue.push_back(goal * 4 + h);
    }
    while let Some(s) = queue.pop_front() {
        let d = distances[s].unwrap_or(0);
        for &t in &reverse[s] {
            if distances[t].is_none() {
                distances[t] = Some(d + 1);
                queue.push_back(t);
            }
        }
    }
    distances
}

/// The campus environment.
pub struct Campus {
    params: CampusParams,
    links: Links,
    goal: usize,
    starts: Vec<usize>,
    distances: Vec<Option<u32>>,
    /// `per_pose` views of each pose, pose by pose (`place * 4 + heading`).
    views: Vec<RgbImage>,
    per_pose: usize,
    rng: Rng,
    pose: (usize, usize),
    running: bool,
    reached_goal: bool,
}

impl Campus {
    /// The views of (place, heading) that episodes show (none for a pose outside the task).
    pub fn views(&self, place: usize, heading: usize) -> &[RgbImage] {
        let first = (place * 4 + heading) * self.per_pose;
        self.views
            .get(first..first + self.per_pose)
            .unwrap_or_default()
    }

    /// Place names.
    pub fn place_names(&self) -> Vec<&str> {
        self.params.places.iter().map(|p| p.name.as_str()).collect()
    }

    /// Fewest actions from a pose to the goal.
    pub fn distance(&self, place: usize, heading: usize) -> Option<u32> {
        self.distances.get(place * 4 + heading).copied().flatten()
    }

    /// The actions that start a shortest path from a pose.
    pub fn optimal_actions(&self, place: usize, heading: usize) -> Vec<usize> {
        let Some(d) = self.distance(place, heading) else {
            return Vec::new();
        };
        (0..3)
            .filter(|&a| {
                let (p, h) = next_pose(&self.links, (place, heading), a);
                d > 0 && self.distance(p, h) == Some(d - 1)
            })
            .collect()
    }

    /// One of the pose's views, drawn from the episode's generator.
    fn observe(&mut self) -> Observation {
        let shown = self.rng.random_range(0..self.per_pose);
        let pose = self.pose.0 * 4 + self.pose.1;
        Observation::Image(self.views[pose * self.per_pose + shown].clone())
    }
}

impl Environment for Campus {
    fn observation_space(&self) -> Space {
        Space::Image {
            width: self.params.view_width,
            height: self.params.view_height,
        }
    }

    fn action_space(&self) -> Space {
        Space::Discrete(3)
    }

    fn reset(&mut self, seed: Seed) -> Observation {
        self.rng = seed.rng();
        let place = self.starts[self.rng.random_range(0..self.starts.len())];
        self.pose = (place, self.rng.random_range(0..4));
        self.running = true;
        self.reached_goal = false;
        self.observe()
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let a = self.action_space().discrete_index(action)?;
        if !self.running {
            return Err(EnvError::NotRunning);
        }
        self.pose = next_pose(&self.links, self.pose, a);
        let terminated = self.pose.0 == self.goal;
        if terminated {
            self.running = false;
            self.reached_goal = true;
        }
        Ok(Step::towards_goal(
            self.observe(),
            terminated,
            self.params.goal_reward,
            self.params.step_reward,
        ))
    }
}

impl Evaluable for Campus {
    fn true_state(&self) -> TrueState {
        TrueState::Pose {
            place: self.pose.0,
            heading: self.pose.1,
        }
    }
    fn optimal_steps_to_go(&self) -> Option<f64> {
        self.distance(self.pose.0, self.pose.1).map(f64::from)
    }
    fn succeeded(&self) -> bool {
        self.reached_goal
    }
}
