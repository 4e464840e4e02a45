//! `swarmtopo simulate`: a seeded flight written as `tracks.csv` and `truth.json`.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use clap::{Args, ValueEnum};
use swarmtopo_pipeline::TrackInput;
use swarmtopo_pipeline::tracks::{
    detections_to_csv, detections_to_ndjson, tracks_to_csv, tracks_to_ndjson,
};
use swarmtopo_sim::{
    DelaySpec, FormationSpec, FrameFormat, InitiatorSpec, RenderConfig, SimConfig, SimRun,
    TopologyChange, TopologySpec, parse_edge_list, render_clip, simulate,
};

/// Settings of `swarmtopo simulate`. The defaults are [`SimConfig::default`]'s.
#[derive(Debug, Clone, Args)]
pub struct SimulateArgs {
    /// Communication graph: star, star-arms (a hub with arms, the paper's (1,4,4); labelled
    /// star), ring, mesh (range-based links), tree, line, or edges:FILE (one `leader,follower`
    /// pair per line, or a JSON list of pairs).
    #[arg(long, default_value = "ring")]
    pub topology: String,
    /// Number of drones (3-200; with edges:FILE, the labels in the file).
    #[arg(long)]
    pub drones: Option<usize>,
    /// Seed of every random choice; the same seed gives the same files.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Length of the flight, seconds.
    #[arg(long, default_value_t = 300.0)]
    pub duration: f64,
    /// Folder to write tracks.csv (or tracks.ndjson) and truth.json into; created if missing.
    #[arg(long, default_value = "sim-out")]
    pub out: PathBuf,
    /// Encoding of the tracks file (csv, ndjson) or, with --render, of the frames (jpg, png)
    /// [default: csv, or jpg with --render].
    #[arg(long, value_enum)]
    pub format: Option<Format>,
    /// Sampling rate of the tracks, hertz.
    #[arg(long, default_value_t = 30.0)]
    pub rate: f64,
    /// Mean per-hop delay of a manoeuvre message, seconds (the paper's experiment starts at 0.02).
    #[arg(long, default_value_t = 1.0)]
    pub delay: f64,
    /// Spread of the per-hop delay, seconds (0 for a fixed delay): the half-width of the
    /// uniform law, or the standard deviation of the normal one.
    #[arg(long, default_value_t = 0.3)]
    pub jitter: f64,
    /// Law of the per-hop delay around its mean: uniform (every delay within ± jitter) or normal
    /// (standard deviation jitter, never below 5 % of the mean).
    #[arg(long, value_enum, default_value_t = DelayLawArg::Uniform)]
    pub delay_law: DelayLawArg,
    /// Who starts each manoeuvre: auto (hub or root for star, star-arms and tree; random
    /// otherwise), random, central (the drone in the central slot), or a drone label.
    #[arg(long, default_value = "auto")]
    pub initiator: String,
    /// Smallest heading change of a manoeuvre, degrees.
    #[arg(long, default_value_t = 70.0)]
    pub turn_min: f64,
    /// Largest heading change of a manoeuvre, degrees.
    #[arg(long, default_value_t = 120.0)]
    pub turn_max: f64,
    /// Shortest time between the starts of two manoeuvres, seconds.
    #[arg(long, default_value_t = 8.0)]
    pub interval_min: f64,
    /// Longest time between the starts of two manoeuvres, seconds.
    #[arg(long, default_value_t = 16.0)]
    pub interval_max: f64,
    /// Least time from the last turn of a manoeuvre to the start of the next, seconds.
    #[arg(long, default_value_t = 3.0)]
    pub settle: f64,
    /// Cruise speed, metres per second [default: 0.5, or 0.3 with --render, so that the swarm
    /// stays in view].
    #[arg(long)]
    pub speed: Option<f64>,
    /// Standard deviation of the slow speed variation, as a fraction of the cruise speed.
    #[arg(long, default_value_t = 0.1)]
    pub speed_var: f64,
    /// Standard deviation of the slow heading wiggle, degrees.
    #[arg(long, default_value_t = 4.0)]
    pub wiggle: f64,
    /// Minor turns (a 15-40 degree jink and back) per drone per minute.
    #[arg(long, default_value_t = 0.5)]
    pub minor_turns: f64,
    /// Formation scale, metres: the paper's inner offset; other sizes than 9 use a grid 1.4
    /// times this.
    #[arg(long, default_value_t = 0.5)]
    pub spacing: f64,
    /// Formation: paper (the paper's offsets for 9 drones, a grid otherwise), grid, circle, row,
    /// v or random.
    #[arg(long, default_value = "paper")]
    pub formation: String,
    /// Deal the formation's slots out at random once the graph is built, so that links join
    /// drones anywhere in the formation instead of near ones.
    #[arg(long)]
    pub non_geometric: bool,
    /// Communication range of the mesh, metres [default: the smallest range giving every drone
    /// two disjoint routes, plus 5 %].
    #[arg(long)]
    pub range: Option<f64>,
    /// Children per relay in a tree.
    #[arg(long, default_value_t = 2)]
    pub branching: usize,
    /// Number of arms of star-arms.
    #[arg(long, default_value_t = 4)]
    pub arms: usize,
    /// Observation noise, standard deviation per axis, metres.
    #[arg(long, default_value_t = 0.01)]
    pub noise: f64,
    /// Fraction of the drones hidden at random intervals (0-1; the paper's 30 % is 0.3).
    #[arg(long, default_value_t = 0.0)]
    pub occlusion: f64,
    /// Mean length of one hidden interval, seconds.
    #[arg(long, default_value_t = 3.0)]
    pub occlusion_len: f64,
    /// Write detections without drone ids (and the labeled true positions to truth_tracks.csv).
    #[arg(long)]
    pub unlabeled: bool,
    /// Time at which the communication graph changes, seconds (needs --change-to).
    #[arg(long, requires = "change_to")]
    pub change_at: Option<f64>,
    /// The graph after the change, named as for --topology (needs --change-at).
    #[arg(long, requires = "change_at")]
    pub change_to: Option<String>,
    /// Time constant of a drone's velocity response, seconds.
    #[arg(long, default_value_t = 0.3)]
    pub response: f64,
    /// Gain pulling each drone back to its formation slot, per second.
    #[arg(long, default_value_t = 0.5)]
    pub formation_gain: f64,
    /// Side of the square arena, metres; manoeuvres turn the swarm back towards its centre
    /// [default: 12, or 4 with --render, so that the swarm stays in view].
    #[arg(long)]
    pub arena: Option<f64>,
    /// Flight altitude, metres.
    #[arg(long, default_value_t = 0.5)]
    pub altitude: f64,
    /// Render the flight as a stereo clip archive (zip) at this path instead of writing tracks:
    /// rig.json, left/ and right/ frames, truth.json and truth_tracks.csv.
    #[arg(long, value_name = "CLIP.zip")]
    pub render: Option<PathBuf>,
    /// With --render: height of the cameras above the flight altitude, metres.
    #[arg(long, default_value_t = 4.0)]
    pub camera_height: f64,
    /// With --render: distance between the two cameras, metres.
    #[arg(long, default_value_t = 0.6)]
    pub baseline: f64,
    /// With --render: width and height of each image, pixels.
    #[arg(long, default_value_t = 800)]
    pub size: u32,
    /// With --render: frames per second (the flight is sampled at this rate).
    #[arg(long, default_value_t = 15.0)]
    pub fps: f64,
    /// With --render: horizontal field of view, degrees [default: the widest view the flight
    /// needs, so that every drone stays in both images].
    #[arg(long)]
    pub fov: Option<f64>,
    /// With --render: number of static occluders (boards between the swarm and the cameras).
    #[arg(long, default_value_t = 0)]
    pub occluders: usize,
    /// With --render: side of each occluder, metres.
    #[arg(long, default_value_t = 1.0)]
    pub occluder_size: f64,
    /// With --render: rotor-tip-to-rotor-tip size of a drone, metres.
    #[arg(long, default_value_t = 0.2)]
    pub drone_size: f64,
    /// With --render: standard deviation of the sensor noise, gray levels.
    #[arg(long, default_value_t = 2.0)]
    pub pixel_noise: f64,
    /// With --render and --format jpg: JPEG quality, 1-100.
    #[arg(long, default_value_t = 90)]
    pub jpeg_quality: u8,
}

/// Encodings of the tracks file, or of the frames of a rendered clip.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// tracks.csv with a header `t,id,x,y,z`.
    Csv,
    /// tracks.ndjson, one JSON object per row.
    Ndjson,
    /// Rendered frames as JPEG.
    Jpg,
    /// Rendered frames as PNG.
    Png,
}

/// The law of the per-hop delay, as the command line names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DelayLawArg {
    /// Uniform within ± jitter of the mean.
    Uniform,
    /// Normal, with jitter as its standard deviation.
    Normal,
}

/// Reads a topology name; `edges:FILE` reads and parses the file.
fn topology_spec(name: &str) -> anyhow::Result<TopologySpec> {
    Ok(match name {
        "star" => TopologySpec::Star,
        "star-arms" => TopologySpec::StarArms,
        "ring" => TopologySpec::Ring,
        "mesh" => TopologySpec::Mesh,
        "tree" => TopologySpec::Tree,
        "line" => TopologySpec::Line,
        other => match other.strip_prefix("edges:") {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading the edge list {path}"))?;
                TopologySpec::Edges(parse_edge_list(&text).with_context(|| path.to_string())?)
            }
            None => anyhow::bail!(
                "unknown topology {other:?}: expected star, star-arms, ring, mesh, tree, line or edges:FILE"
            ),
        },
    })
}

impl SimulateArgs {
    /// The simulator settings these arguments ask for.
    ///
    /// # Errors
    /// An unknown topology name or an unreadable or malformed edge list.
    pub fn config(&self) -> anyhow::Result<SimConfig> {
        let topology = topology_spec(&self.topology)?;
        let drones = match (&topology, self.drones) {
            (_, Some(n)) => n,
            (TopologySpec::Edges(edges), None) => {
                let mut labels: Vec<&str> = edges.iter().flat_map(|e| [&*e.0, &*e.1]).collect();
                labels.sort_unstable();
                labels.dedup();
                labels.len()
            }
            (_, None) => SimConfig::default().drones,
        };
        let change = match (self.change_at, &self.change_to) {
            (Some(at_s), Some(to)) => Some(TopologyChange {
                at_s,
                to: topology_spec(to)?,
            }),
            _ => None,
        };
        let formation = FormationSpec::ALL
            .into_iter()
            .find(|f| f.name() == self.formation)
            .ok_or_else(|| {
                anyhow::anyhow!(
                    "unknown formation {:?}: expected paper, grid, circle, row, v or random",
                    self.formation
                )
            })?;
        let initiator = match self.initiator.as_str() {
            "auto" => InitiatorSpec::Auto,
            "random" => InitiatorSpec::Random,
            "central" => InitiatorSpec::Central,
            label => InitiatorSpec::Fixed(label.to_string()),
        };
        Ok(SimConfig {
            drones,
            topology,
            seed: self.seed,
            duration_s: self.duration,
            rate_hz: if self.render.is_some() {
                self.fps
            } else {
                self.rate
            },
            spacing_m: self.spacing,
            formation,
            geometric: !self.non_geometric,
            speed_mps: self
                .speed
                .unwrap_or(if self.render.is_some() { 0.3 } else { 0.5 }),
            speed_variation: self.speed_var,
            wiggle_deg: self.wiggle,
            minor_turns_per_min: self.minor_turns,
            turn_min_deg: self.turn_min,
            turn_max_deg: self.turn_max,
            interval_min_s: self.interval_min,
            interval_max_s: self.interval_max,
            settle_s: self.settle,
            delay: match self.delay_law {
                DelayLawArg::Uniform => DelaySpec::uniform(self.delay, self.jitter),
                DelayLawArg::Normal => DelaySpec::normal(self.delay, self.jitter),
            },
            initiator,
            mesh_range_m: self.range,
            tree_branching: self.branching,
            arms: self.arms,
            noise_m: self.noise,
            occlusion: self.occlusion,
            occlusion_len_s: self.occlusion_len,
            unlabeled: self.unlabeled,
            change,
            response_s: self.response,
            formation_gain: self.formation_gain,
            arena_m: self
                .arena
                .unwrap_or(if self.render.is_some() { 4.0 } else { 12.0 }),
            altitude_m: self.altitude,
        })
    }
}

/// The files of one simulated run, as bytes: (file name, contents).
pub fn files(run: &SimRun, format: Format) -> Vec<(&'static str, String)> {
    let ndjson = format == Format::Ndjson;
    let tracks = match (&run.observed, ndjson) {
        (TrackInput::Labeled(t), false) => ("tracks.csv", tracks_to_csv(t)),
        (TrackInput::Labeled(t), true) => ("tracks.ndjson", tracks_to_ndjson(t)),
        (TrackInput::Unlabeled(d), false) => ("tracks.csv", detections_to_csv(d)),
        (TrackInput::Unlabeled(d), true) => ("tracks.ndjson", detections_to_ndjson(d)),
    };
    let mut out = vec![tracks, ("truth.json", run.truth.to_json())];
    if matches!(run.observed, TrackInput::Unlabeled(_)) {
        out.push(("truth_tracks.csv", tracks_to_csv(&run.truth_tracks)));
    }
    out
}

/// Runs `swarmtopo simulate`.
///
/// # Errors
/// Bad settings, or a folder or file that cannot be written.
pub fn run(args: &SimulateArgs) -> anyhow::Result<()> {
    let cfg = args.config()?;
    let run = simulate(&cfg)?;
    if let Some(path) = &args.render {
        return render(args, &cfg, &run, path);
    }
    let format = match args.format {
        None | Some(Format::Csv) => Format::Csv,
        Some(Format::Ndjson) => Format::Ndjson,
        Some(f @ (Format::Jpg | Format::Png)) => {
            anyhow::bail!("--format {f:?} is a frame format: it needs --render CLIP.zip")
        }
    };
    write_files(&args.out, &files(&run, format))?;
    let rows = match &run.observed {
        TrackInput::Labeled(t) => t.point_count(),
        TrackInput::Unlabeled(d) => d.points.len(),
    };
    let episodes = run.truth.episode_count();
    println!(
        "simulated {} drones over {} s: {} rows, {} ({} links), {} turns in {} manoeuvres",
        run.truth.drones.len(),
        cfg.duration_s,
        rows,
        run.truth.topology,
        run.truth.edges.len(),
        run.truth.turns.len(),
        episodes
    );
    for seg in &run.truth.segments {
        println!(
            "  {:.1}-{:.1} s: {} ({} links)",
            seg.start_s,
            seg.end_s,
            seg.topology,
            seg.edges.len()
        );
    }
    println!("wrote {}", args.out.display());
    Ok(())
}

/// The renderer's settings these arguments ask for.
///
/// # Errors
/// A track format given for frames.
pub fn render_config(args: &SimulateArgs) -> anyhow::Result<RenderConfig> {
    let format = match args.format {
        None | Some(Format::Jpg) => FrameFormat::Jpeg(args.jpeg_quality),
        Some(Format::Png) => FrameFormat::Png,
        Some(f) => anyhow::bail!("--format {f:?} is a track format; frames are jpg or png"),
    };
    Ok(RenderConfig {
        camera_height_m: args.camera_height,
        baseline_m: args.baseline,
        size_px: args.size,
        fov_deg: args.fov,
        format,
        drone_span_m: args.drone_size,
        noise_gray: args.pixel_noise,
        occluders: args.occluders,
        occluder_m: args.occluder_size,
        seed: args.seed,
    })
}

fn render(args: &SimulateArgs, cfg: &SimConfig, run: &SimRun, path: &Path) -> anyhow::Result<()> {
    let render = render_config(args)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let summary = render_clip(
        run,
        cfg.rate_hz,
        cfg.altitude_m,
        &render,
        std::io::BufWriter::new(file),
    )
    .with_context(|| format!("rendering {}", path.display()))?;
    let fov = 2.0 * (f64::from(render.size_px) / 2.0 / summary.rig.focal_px).atan();
    println!(
        "rendered {} drones over {} s ({}, {} links, {} turns): {} stereo pairs of {}×{} px at {} fps, focal {:.1} px ({:.1}° field of view), baseline {} m, {} m above the swarm{}",
        run.truth.drones.len(),
        cfg.duration_s,
        run.truth.topology,
        run.truth.edges.len(),
        run.truth.turns.len(),
        summary.frames,
        render.size_px,
        render.size_px,
        cfg.rate_hz,
        summary.rig.focal_px,
        fov.to_degrees(),
        render.baseline_m,
        render.camera_height_m,
        if render.occluders > 0 {
            format!(
                ", {} occluders hiding {} drone images",
                render.occluders, summary.occluded
            )
        } else {
            String::new()
        }
    );
    println!("wrote {}", path.display());
    Ok(())
}

/// Writes each (name, body) into `dir`, created if missing.
pub fn write_files(dir: &Path, files: &[(&str, String)]) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for (name, body) in files {
        let path = dir.join(name);
        std::fs::write(&path, body).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    struct Wrap {
        #[command(flatten)]
        args: SimulateArgs,
    }

    #[test]
    fn command_line_defaults_are_the_simulators_defaults() {
        let args = Wrap::parse_from(["simulate"]).args;
        assert_eq!(args.config().unwrap(), SimConfig::default());
    }

    #[test]
    fn options_reach_the_config() {
        let args = Wrap::parse_from([
            "simulate",
            "--topology",
            "star-arms",
            "--drones",
            "13",
            "--initiator",
            "7",
            "--delay",
            "0.02",
            "--jitter",
            "0",
            "--change-at",
            "100",
            "--change-to",
            "line",
        ])
        .args;
        let cfg = args.config().unwrap();
        assert_eq!(cfg.topology, TopologySpec::StarArms);
        assert_eq!(cfg.drones, 13);
        assert_eq!(cfg.initiator, InitiatorSpec::Fixed("7".into()));
        assert_eq!(cfg.delay, DelaySpec::uniform(0.02, 0.0));
        let normal = Wrap::parse_from(["simulate", "--delay", "0.5", "--delay-law", "normal"])
            .args
            .config()
            .unwrap();
        assert_eq!(normal.delay, DelaySpec::normal(0.5, 0.3));
        assert_eq!(
            cfg.change,
            Some(TopologyChange {
                at_s: 100.0,
                to: TopologySpec::Line
            })
        );
    }
}
