//! What a simulated flight looks like: every knob, its unit and its default.

use swarmtopo_pipeline::topology::{Edge, Topology};

/// Which communication graph the swarm uses.
#[derive(Debug, Clone, PartialEq)]
pub enum TopologySpec {
    /// Hub-and-spoke: the central drone linked to every other.
    Star,
    /// A hub with arms (the paper's (1,4,4) formation): chains running outward from the central
    /// drone, one per sector around it. Its truth label is `star`.
    StarArms,
    /// One cycle through every drone, neighbours in the cycle close in the formation.
    Ring,
    /// Range-based links: every pair of drones within the communication range.
    Mesh,
    /// A hierarchy: the central drone at the root, every relay with `branching` children.
    Tree,
    /// A chain through every drone, neighbours in the chain close in the formation.
    Line,
    /// A user's edge list; the drones are the labels it names.
    Edges(Vec<Edge>),
}

impl TopologySpec {
    /// The topologies the simulator generates by itself (all but a user's edge list).
    pub const GENERATED: [TopologySpec; 6] = [
        TopologySpec::Star,
        TopologySpec::StarArms,
        TopologySpec::Ring,
        TopologySpec::Mesh,
        TopologySpec::Tree,
        TopologySpec::Line,
    ];

    /// The truth label of the generated graph (`star-arms` is a `star`; a user's list gets its
    /// exact structural class, computed once the graph is built).
    pub fn label(&self) -> Option<Topology> {
        Some(match self {
            TopologySpec::Star | TopologySpec::StarArms => Topology::Star,
            TopologySpec::Ring => Topology::Ring,
            TopologySpec::Mesh => Topology::Mesh,
            TopologySpec::Tree => Topology::Tree,
            TopologySpec::Line => Topology::Line,
            TopologySpec::Edges(_) => return None,
        })
    }

    /// The name used on the command line.
    pub fn name(&self) -> &'static str {
        match self {
            TopologySpec::Star => "star",
            TopologySpec::StarArms => "star-arms",
            TopologySpec::Ring => "ring",
            TopologySpec::Mesh => "mesh",
            TopologySpec::Tree => "tree",
            TopologySpec::Line => "line",
            TopologySpec::Edges(_) => "edges",
        }
    }
}

/// Where the drones fly relative to each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FormationSpec {
    /// The paper's offsets for 9 drones (a centre and two squares), a square grid otherwise.
    Paper,
    /// A square grid filled outward from the centre.
    Grid,
    /// Evenly round a circle.
    Circle,
    /// A straight row.
    Row,
    /// A V: an apex and two arms at 35° either side of the direction it points.
    Vee,
    /// Random positions in a square, no two closer than 0.8 grid spacings.
    Random,
}

impl FormationSpec {
    /// Every formation.
    pub const ALL: [FormationSpec; 6] = [
        FormationSpec::Paper,
        FormationSpec::Grid,
        FormationSpec::Circle,
        FormationSpec::Row,
        FormationSpec::Vee,
        FormationSpec::Random,
    ];

    /// The name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            FormationSpec::Paper => "paper",
            FormationSpec::Grid => "grid",
            FormationSpec::Circle => "circle",
            FormationSpec::Row => "row",
            FormationSpec::Vee => "v",
            FormationSpec::Random => "random",
        }
    }
}

/// Who starts each manoeuvre.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum InitiatorSpec {
    /// The hub or root for star, star-arms and tree; a random drone per manoeuvre otherwise.
    Auto,
    /// A random drone per manoeuvre.
    Random,
    /// Always the drone in the central formation slot.
    Central,
    /// Always this drone.
    Fixed(String),
}

/// The per-hop delay of a manoeuvre message, drawn afresh for every link and every manoeuvre
/// by its [`DelayLaw`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DelaySpec {
    /// Mean per-hop delay, seconds (> 0; the paper's delay experiment starts at 0.02 s).
    pub mean_s: f64,
    /// The spread, seconds (0 for a fixed delay; at most `mean_s`): the half-width of the
    /// uniform law, or the standard deviation of the normal one.
    pub jitter_s: f64,
    /// How the delays spread around the mean.
    pub law: DelayLaw,
}

/// The law of the per-hop delay around its mean.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DelayLaw {
    /// Uniform in `[mean_s − jitter_s, mean_s + jitter_s]`: every delay within a hard range.
    #[default]
    Uniform,
    /// Normal with mean `mean_s` and standard deviation `jitter_s`, never below
    /// [`MIN_NORMAL_DELAY_SHARE`] of the mean: most delays near the mean, a few far from it.
    Normal,
}

/// The shortest normal delay, as a share of the mean (a message is never instantaneous).
pub const MIN_NORMAL_DELAY_SHARE: f64 = 0.05;

impl DelaySpec {
    /// A delay of `mean_s` spread uniformly by `jitter_s` either way.
    pub fn uniform(mean_s: f64, jitter_s: f64) -> Self {
        DelaySpec {
            mean_s,
            jitter_s,
            law: DelayLaw::Uniform,
        }
    }

    /// A normal delay of mean `mean_s` and standard deviation `sd_s`.
    pub fn normal(mean_s: f64, sd_s: f64) -> Self {
        DelaySpec {
            mean_s,
            jitter_s: sd_s,
            law: DelayLaw::Normal,
        }
    }
}

/// A change of communication graph during the flight (the paper's ring → mesh).
#[derive(Debug, Clone, PartialEq)]
pub struct TopologyChange {
    /// When the new graph takes over, seconds. A manoeuvre started earlier finishes on the old one.
    pub at_s: f64,
    /// The new graph.
    pub to: TopologySpec,
}

/// A simulated flight. [`SimConfig::default`] is a 9-drone ring over 300 s in the paper's
/// formation; every field documents its unit.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Number of drones (3–200; the truth of a user's edge list must name exactly this many).
    pub drones: usize,
    /// The communication graph.
    pub topology: TopologySpec,
    /// Seed of every random choice: the same seed gives the same bytes.
    pub seed: u64,
    /// Length of the recording, seconds.
    pub duration_s: f64,
    /// Sampling rate of the output, hertz.
    pub rate_hz: f64,
    /// Formation scale, metres: the paper's inner offset (0.5 m); in every other formation the
    /// spacing of neighbouring drones is 1.4 times this.
    pub spacing_m: f64,
    /// Where the drones fly relative to each other.
    pub formation: FormationSpec,
    /// Whether the graph follows the formation (links between near drones, as the builders make
    /// them); `false` places the drones at shuffled slots, so that links join drones anywhere in
    /// the formation.
    pub geometric: bool,
    /// Cruise speed, metres per second.
    pub speed_mps: f64,
    /// Standard deviation of the slow speed variation, as a fraction of the cruise speed.
    pub speed_variation: f64,
    /// Standard deviation of the slow heading wiggle, degrees.
    pub wiggle_deg: f64,
    /// Rate of minor turns per drone (a brief 15°–40° jink and back, not a manoeuvre), per minute.
    pub minor_turns_per_min: f64,
    /// Smallest heading change of a manoeuvre, degrees (the paper's major-turn band is 60°–130°).
    pub turn_min_deg: f64,
    /// Largest heading change of a manoeuvre, degrees.
    pub turn_max_deg: f64,
    /// Shortest time between the starts of two manoeuvres, seconds.
    pub interval_min_s: f64,
    /// Longest time between the starts of two manoeuvres, seconds.
    pub interval_max_s: f64,
    /// Least time between the last turn of a manoeuvre and the start of the next, seconds.
    pub settle_s: f64,
    /// The per-hop delay.
    pub delay: DelaySpec,
    /// Who starts each manoeuvre.
    pub initiator: InitiatorSpec,
    /// Communication range of the mesh, metres; `None` picks the smallest range that gives every
    /// drone two disjoint routes (a 2-edge-connected graph that is not a ring), plus 5 %.
    pub mesh_range_m: Option<f64>,
    /// Children per relay in a tree (the root gets one more, so every relay has the same degree).
    pub tree_branching: usize,
    /// Number of arms of `star-arms`.
    pub arms: usize,
    /// Standard deviation of the observation noise per axis, metres.
    pub noise_m: f64,
    /// Fraction of the drones that are hidden at random intervals (0–1; the paper's 30 %).
    pub occlusion: f64,
    /// Mean length of one hidden interval, seconds (visible intervals average twice this).
    pub occlusion_len_s: f64,
    /// Write detections without identities.
    pub unlabeled: bool,
    /// A change of graph during the flight.
    pub change: Option<TopologyChange>,
    /// Time constant of a drone's velocity response, seconds.
    pub response_s: f64,
    /// Gain pulling each drone back to its formation slot, per second.
    pub formation_gain: f64,
    /// Side of the square arena, metres, centred at the origin: manoeuvres turn the swarm back
    /// towards its centre.
    pub arena_m: f64,
    /// Flight altitude, metres.
    pub altitude_m: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            drones: 9,
            topology: TopologySpec::Ring,
            seed: 1,
            duration_s: 300.0,
            rate_hz: 30.0,
            spacing_m: 0.5,
            formation: FormationSpec::Paper,
            geometric: true,
            speed_mps: 0.5,
            speed_variation: 0.1,
            wiggle_deg: 4.0,
            minor_turns_per_min: 0.5,
            turn_min_deg: 70.0,
            turn_max_deg: 120.0,
            interval_min_s: 8.0,
            interval_max_s: 16.0,
            settle_s: 3.0,
            delay: DelaySpec::uniform(1.0, 0.3),
            initiator: InitiatorSpec::Auto,
            mesh_range_m: None,
            tree_branching: 2,
            arms: 4,
            noise_m: 0.01,
            occlusion: 0.0,
            occlusion_len_s: 3.0,
            unlabeled: false,
            change: None,
            response_s: 0.3,
            formation_gain: 0.5,
            arena_m: 12.0,
            altitude_m: 0.5,
        }
    }
}

/// Why a simulation cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// A setting is out of its range.
    #[error("{field} = {value}: {rule}")]
    OutOfRange {
        /// The setting.
        field: &'static str,
        /// Its value.
        value: String,
        /// The rule it breaks.
        rule: String,
    },
    /// The requested graph cannot be built.
    #[error("cannot build a {topology} over {drones} drones: {reason}")]
    Topology {
        /// The topology's name.
        topology: &'static str,
        /// The number of drones.
        drones: usize,
        /// Why.
        reason: String,
    },
    /// The fixed initiator is not one of the drones.
    #[error("initiator {0:?} is not one of the drones")]
    UnknownInitiator(String),
}

impl SimConfig {
    /// Checks every setting against its range.
    ///
    /// # Errors
    /// [`SimError::OutOfRange`] naming the first setting that is wrong.
    pub fn validate(&self) -> Result<(), SimError> {
        fn check(field: &'static str, value: f64, ok: bool, rule: &str) -> Result<(), SimError> {
            if ok && value.is_finite() {
                Ok(())
            } else {
                Err(SimError::OutOfRange {
                    field,
                    value: value.to_string(),
                    rule: rule.to_string(),
                })
            }
        }
        let d = self.drones as f64;
        check(
            "drones",
            d,
            (3..=200).contains(&self.drones),
            "must be between 3 and 200",
        )?;
        check(
            "duration_s",
            self.duration_s,
            self.duration_s > 0.0 && self.duration_s <= 86_400.0,
            "must be in (0, 86400] seconds",
        )?;
        check(
            "rate_hz",
            self.rate_hz,
            self.rate_hz >= 1.0 && self.rate_hz <= 1000.0,
            "must be between 1 and 1000 Hz",
        )?;
        let samples = self.duration_s * self.rate_hz * d;
        check(
            "duration_s",
            self.duration_s,
            samples <= 50_000_000.0,
            "duration × rate × drones must stay under 50 million samples",
        )?;
        check(
            "spacing_m",
            self.spacing_m,
            self.spacing_m > 0.0,
            "must be positive",
        )?;
        check(
            "speed_mps",
            self.speed_mps,
            self.speed_mps > 0.0 && self.speed_mps <= 50.0,
            "must be in (0, 50] m/s",
        )?;
        check(
            "speed_variation",
            self.speed_variation,
            (0.0..=0.5).contains(&self.speed_variation),
            "must be between 0 and 0.5",
        )?;
        check(
            "wiggle_deg",
            self.wiggle_deg,
            (0.0..=30.0).contains(&self.wiggle_deg),
            "must be between 0 and 30 degrees",
        )?;
        check(
            "minor_turns_per_min",
            self.minor_turns_per_min,
            (0.0..=10.0).contains(&self.minor_turns_per_min),
            "must be between 0 and 10 per minute",
        )?;
        check(
            "turn_min_deg",
            self.turn_min_deg,
            self.turn_min_deg > 0.0 && self.turn_min_deg <= 180.0,
            "must be in (0, 180] degrees",
        )?;
        check(
            "turn_max_deg",
            self.turn_max_deg,
            self.turn_max_deg >= self.turn_min_deg && self.turn_max_deg <= 180.0,
            "must be between turn_min_deg and 180 degrees",
        )?;
        check(
            "interval_min_s",
            self.interval_min_s,
            self.interval_min_s > 0.0,
            "must be positive",
        )?;
        check(
            "interval_max_s",
            self.interval_max_s,
            self.interval_max_s >= self.interval_min_s,
            "must not be below interval_min_s",
        )?;
        check(
            "settle_s",
            self.settle_s,
            self.settle_s >= 0.0,
            "must not be negative",
        )?;
        check(
            "delay.mean_s",
            self.delay.mean_s,
            self.delay.mean_s > 0.0 && self.delay.mean_s <= 60.0,
            "must be in (0, 60] seconds",
        )?;
        check(
            "delay.jitter_s",
            self.delay.jitter_s,
            self.delay.jitter_s >= 0.0 && self.delay.jitter_s <= self.delay.mean_s,
            "must be between 0 and the mean delay",
        )?;
        if let Some(r) = self.mesh_range_m {
            check("mesh_range_m", r, r > 0.0, "must be positive")?;
        }
        check(
            "tree_branching",
            self.tree_branching as f64,
            (2..=10).contains(&self.tree_branching),
            "must be between 2 and 10",
        )?;
        check(
            "arms",
            self.arms as f64,
            (2..=12).contains(&self.arms),
            "must be between 2 and 12",
        )?;
        check(
            "noise_m",
            self.noise_m,
            (0.0..=10.0).contains(&self.noise_m),
            "must be between 0 and 10 metres",
        )?;
        check(
            "occlusion",
            self.occlusion,
            (0.0..=1.0).contains(&self.occlusion),
            "must be a fraction between 0 and 1",
        )?;
        check(
            "occlusion_len_s",
            self.occlusion_len_s,
            self.occlusion_len_s > 0.0,
            "must be positive",
        )?;
        check(
            "response_s",
            self.response_s,
            self.response_s > 0.0 && self.response_s <= 10.0,
            "must be in (0, 10] seconds",
        )?;
        check(
            "formation_gain",
            self.formation_gain,
            (0.0..=10.0).contains(&self.formation_gain),
            "must be between 0 and 10 per second",
        )?;
        check(
            "arena_m",
            self.arena_m,
            self.arena_m > 0.0,
            "must be positive",
        )?;
        check(
            "altitude_m",
            self.altitude_m,
            self.altitude_m.is_finite(),
            "must be finite",
        )?;
        if let Some(c) = &self.change {
            check(
                "change.at_s",
                c.at_s,
                c.at_s > 0.0 && c.at_s < self.duration_s,
                "must fall inside the flight",
            )?;
        }
        Ok(())
    }
}
