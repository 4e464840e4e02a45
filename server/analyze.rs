//! `swarmtopo analyze` and `swarmtopo smooth`: the analysis of a track file, and CCMA alone.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context as _;
use clap::Args;
use swarmtopo_pipeline::analysis::AnalysisError;
use swarmtopo_pipeline::analysis::track_and_settle;
use swarmtopo_pipeline::clip::{ArchiveBytes, Clip, ClipError, ClipLimits, open_clip};
use swarmtopo_pipeline::evaluate::{evaluate, identity_map, score_tracking};
use swarmtopo_pipeline::smooth::{Boundary, Ccma, Kernel, ccma};
use swarmtopo_pipeline::track::TrackerStats;
use swarmtopo_pipeline::tracks::{
    ParseLimits, RowWriter, TrackFormat, TrackParseError, parse_tracks, tracks_to_csv,
};
use swarmtopo_pipeline::vision::DetectorKind;
use swarmtopo_pipeline::{Params, Report, TrackInput, Tracks, Truth, analyze};

/// Settings of `swarmtopo analyze`.
#[derive(Debug, Clone, Args)]
pub struct AnalyzeArgs {
    /// Track file: CSV with a header naming t,id,x,y,z (any order), or NDJSON; without ids the
    /// tracker assigns them. Or a stereo clip archive (zip, tar, tar.gz with rig.json, left/,
    /// right/): detected, triangulated and tracked first.
    pub input: PathBuf,
    /// Print the version-1 report as JSON instead of a summary.
    #[arg(long)]
    pub json: bool,
    /// Ground truth (truth.json): adds an evaluation to the report.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// True positions of the drones (CSV t,id,x,y,z, as `simulate --unlabeled` writes): the
    /// tracking is scored against them and the tracker's drones are renamed to the true ones
    /// before the links are scored. Default with --truth: truth_tracks.csv beside it, if there.
    #[arg(long, value_name = "CSV")]
    pub truth_tracks: Option<PathBuf>,
    /// Write the tracks the analysis used (after tracking) as CSV t,id,x,y,z.
    #[arg(long)]
    pub tracks_out: Option<PathBuf>,
    /// Set an analysis parameter, e.g. --param tau=0.6 (repeatable; --param list shows them all).
    #[arg(long = "param", value_name = "NAME=VALUE")]
    pub params: Vec<String>,
    /// Stereo clips: detect drones with this YOLO-style ONNX model instead of the classical
    /// detector (needs a build with `--features onnx`).
    #[arg(long, value_name = "MODEL.onnx")]
    pub detector_model: Option<PathBuf>,
}

/// The detector a clip's front end runs: the classical one, or the ONNX model in `model`.
///
/// # Errors
/// A model that cannot be loaded or checked, or a build without the `onnx` feature.
pub fn detector_from(model: Option<&Path>) -> anyhow::Result<DetectorKind> {
    let Some(path) = model else {
        return Ok(DetectorKind::Background);
    };
    #[cfg(feature = "onnx")]
    {
        let model = swarmtopo_pipeline::onnx::OnnxModel::load(path)?;
        Ok(DetectorKind::Model(std::sync::Arc::new(model)))
    }
    #[cfg(not(feature = "onnx"))]
    {
        anyhow::bail!(
            "detector model {}: this swarmtopo was built without ONNX support; build it with \
             `cargo build --release --features onnx`",
            path.display()
        )
    }
}

/// Why a recording gave no report.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    /// The stereo clip is malformed (the error names the entry).
    #[error("stereo clip: {0}")]
    Clip(#[from] ClipError),
    /// The track file is malformed (the error names the line and field).
    #[error(transparent)]
    Parse(#[from] TrackParseError),
    /// The analysis stopped.
    #[error(transparent)]
    Analysis(#[from] AnalysisError),
    /// The recording's file cannot be read.
    #[error("cannot read the recording: {0}")]
    Read(#[from] std::io::Error),
}

/// A recording to analyse.
#[derive(Debug, Clone, Copy)]
pub enum Input<'a> {
    /// Its bytes, in memory.
    Bytes(&'a [u8]),
    /// A file: a track file is memory-mapped; a clip archive is read where it lies, frame by
    /// frame, so that memory does not grow with the clip.
    File(&'a Path),
}

/// A recording opened: a track file's bytes, or a clip archive.
enum Opened<'a> {
    Borrowed(&'a [u8]),
    Mapped(crate::mapped::FileBytes),
    Clip(Arc<dyn ArchiveBytes>),
}

/// Opens `input`: an archive (by its first bytes) as a clip, anything else as a track file.
fn open(input: Input<'_>) -> Result<Opened<'_>, InputError> {
    match input {
        Input::Bytes(bytes) if is_archive(bytes) => Ok(Opened::Clip(Arc::new(bytes.to_vec()))),
        Input::Bytes(bytes) => Ok(Opened::Borrowed(bytes)),
        Input::File(path) => {
            let file = std::fs::File::open(path)?;
            let mut head = [0u8; 512];
            let n = file.read_full_at(0, &mut head)?;
            if is_archive(&head[..n]) {
                Ok(Opened::Clip(Arc::new(file)))
            } else {
                Ok(Opened::Mapped(crate::mapped::read(path)?))
            }
        }
    }
}

/// Whether `bytes` start like a zip, gzip or tar archive (the stereo clip formats).
pub fn is_archive(bytes: &[u8]) -> bool {
    crate::upload::Format::sniff(bytes).kind() == "stereo"
}

/// Parses a track file; rows without ids go through the tracker. Also says whether they did.
/// A stereo clip goes through the whole front end (see [`crate::vision`]).
///
/// # Errors
/// A malformed file (with the line and field) or clip (with the entry), or an unreadable file.
pub fn tracks_from(
    input: Input<'_>,
    params: &Params,
) -> Result<(Tracks, Option<TrackerStats>), InputError> {
    let archive = match open(input)? {
        Opened::Borrowed(bytes) => return tracks_from_file_bytes(bytes, params),
        Opened::Mapped(bytes) => return tracks_from_file_bytes(&bytes, params),
        Opened::Clip(archive) => archive,
    };
    let clip = clip_within(archive, params)?;
    let (tracks, stats) = crate::vision::tracks_from_clip(
        &clip,
        params,
        &DetectorKind::Background,
        &mut |_| {},
        &AtomicBool::new(false),
    )?;
    Ok((tracks, Some(stats.tracker)))
}

/// A track file's tracks; rows without ids go through the tracker.
fn tracks_from_file_bytes(
    bytes: &[u8],
    params: &Params,
) -> Result<(Tracks, Option<TrackerStats>), InputError> {
    Ok(match parse_tracks(bytes, ParseLimits::default())? {
        TrackInput::Labeled(tracks) => (tracks, None),
        TrackInput::Unlabeled(d) => {
            let (tracks, stats) = track_and_settle(&d, params, &AtomicBool::new(false))?;
            (tracks, Some(stats))
        }
    })
}

/// What the tracker did, for the report's notes: how many tracks from how many drones in view,
/// and why there are more tracks than drones when there are.
pub fn tracker_note(s: &TrackerStats) -> String {
    let mut note = format!(
        "the tracker formed {} tracks ({} drones in view at most) from {} tracklets: {} joined to an earlier one across a gap, {} swaps undone where two drones passed too close to tell apart, {} pairs of joins crossed where two drones were unseen together and the motion fits them the other way, {} close passes decided again by the manoeuvres' timing where the motion could not tell which drone was which",
        s.tracks, s.in_view, s.tracklets, s.joins, s.swaps, s.crossed, s.settled
    );
    if s.tracks > s.in_view {
        let _ = write!(
            note,
            "; {} more tracks than drones in view: drones lost for longer than track_max_gap_s, or whose return no lost drone's motion explains, are new tracks, never joined to another drone",
            s.tracks - s.in_view
        );
    }
    note
}

/// A clip archive read within the default limits and the frame-size cap of `params`, whose
/// frames the front end can hold within the memory budget.
///
/// # Errors
/// A malformed clip (with the entry), or frames over the cap or the budget.
fn clip_within(archive: Arc<dyn ArchiveBytes>, params: &Params) -> Result<Clip, InputError> {
    let limits = ClipLimits {
        max_frame_pixels: params.max_frame_pixels,
        ..ClipLimits::default()
    };
    let clip = open_clip(archive, limits)?;
    swarmtopo_pipeline::vision::check_frame_budget(&clip.rig, params)?;
    Ok(clip)
}

/// What came before the analysis: tracks parsed (and perhaps tracked) or a clip's front end.
struct Front {
    tracks: Tracks,
    /// The report's `input.kind`.
    kind: &'static str,
    /// Share of the progress already done.
    share: f64,
    note: Option<String>,
    /// A clip's own truth and true positions.
    truth: Option<Truth>,
    truth_tracks: Option<Tracks>,
}

/// A track file's tracks (the tracker's, for rows without ids) before the analysis.
fn track_front(
    bytes: &[u8],
    params: &Params,
    progress: &mut dyn FnMut(&'static str, f64),
) -> Result<Front, InputError> {
    progress("parse", 0.0);
    let (tracks, tracker) = tracks_from_file_bytes(bytes, params)?;
    let note = tracker.map(|s| format!("the rows carry no drone ids: {}", tracker_note(&s)));
    Ok(Front {
        tracks,
        kind: "tracks",
        share: 0.1,
        note,
        truth: None,
        truth_tracks: None,
    })
}

/// Share of a clip's progress taken by the front end (decode, detect, match): it dominates.
const FRONT_SHARE: f64 = 0.8;

fn front(
    input: Input<'_>,
    params: &Params,
    detector: &DetectorKind,
    progress: &mut dyn FnMut(&'static str, f64),
    cancel: &AtomicBool,
) -> Result<Front, InputError> {
    let archive = match open(input)? {
        Opened::Borrowed(bytes) => return track_front(bytes, params, progress),
        Opened::Mapped(bytes) => return track_front(&bytes, params, progress),
        Opened::Clip(archive) => archive,
    };
    progress("read", 0.0);
    let clip = clip_within(archive, params)?;
    if cancel.load(Ordering::Relaxed) {
        return Err(AnalysisError::Cancelled("detect").into());
    }
    progress("detect", 0.02);
    let (tracks, stats) = crate::vision::tracks_from_clip(
        &clip,
        params,
        detector,
        &mut |f| progress("detect", 0.02 + (FRONT_SHARE - 0.02) * f),
        cancel,
    )?;
    let note = format!(
        "{} stereo pairs, {}: {} detections left, {} right ({} split as two touching drones, {} left out as three or more), {} triangulated; {}",
        stats.frames,
        detector.describe(),
        stats.left,
        stats.right,
        stats.split,
        stats.merged,
        stats.matched,
        tracker_note(&stats.tracker)
    );
    Ok(Front {
        tracks,
        kind: "stereo",
        share: FRONT_SHARE,
        note: Some(note),
        truth: clip.truth,
        truth_tracks: clip.truth_tracks,
    })
}

/// The whole analysis of a recording's bytes, as `swarmtopo analyze` and the server's workers
/// run it: parse (and track) a track file, or run a stereo clip through the front end; analyse;
/// evaluate against `truth` when given, else against a clip's own truth, with the tracking
/// scored against `truth_tracks` (or a clip's own true positions). `progress(stage, fraction)`
/// is called as each stage starts; `cancel` is checked between stages.
///
/// # Errors
/// Malformed input, or the analysis stopped (cancelled, or no drones).
pub fn report_from(
    input: Input<'_>,
    params: &Params,
    detector: &DetectorKind,
    truth: Option<&Truth>,
    truth_tracks: Option<&Tracks>,
    progress: &mut dyn FnMut(&'static str, f64),
    cancel: &AtomicBool,
) -> Result<(Report, Tracks), InputError> {
    let front = front(input, params, detector, progress, cancel)?;
    if cancel.load(Ordering::Relaxed) {
        return Err(AnalysisError::Cancelled("resample").into());
    }
    let tracks = front.tracks;
    let share = front.share;
    let mut report = analyze(
        &tracks,
        params,
        &mut |stage, f| progress(stage.name(), share + (1.0 - share) * f),
        cancel,
    )?;
    report.input.kind = front.kind;
    report.notes.extend(front.note);
    if let Some(truth) = truth.or(front.truth.as_ref()) {
        let (t0, t1) = tracks.time_span().unwrap_or((0.0, 0.0));
        // The tracker names the drones of a clip: with the true positions its names are mapped
        // to the truth's before scoring; without them, names are compared as they are.
        let true_tracks = truth_tracks.or(front.truth_tracks.as_ref());
        let mut found = report.findings();
        if let Some(true_tracks) = true_tracks {
            found = found.renamed(&identity_map(&tracks, true_tracks, TRACKING_MATCH_M));
        }
        let mut evaluation = evaluate(&found, truth, t0, t1);
        evaluation.tracking =
            true_tracks.map(|true_tracks| score_tracking(&tracks, true_tracks, TRACKING_MATCH_M));
        report.evaluation = Some(evaluation);
    }
    Ok((report, tracks))
}

/// A tracked point farther than this from every true drone is a false track, metres.
pub const TRACKING_MATCH_M: f64 = 0.5;

/// Reads a track file or a clip's tracks (see [`tracks_from`]).
///
/// # Errors
/// An unreadable file, or a malformed one (with the line and field, or the entry).
pub fn read_tracks(path: &Path, params: &Params) -> anyhow::Result<(Tracks, Option<TrackerStats>)> {
    tracks_from(Input::File(path), params).with_context(|| path.display().to_string())
}

/// The analysis parameters from `--param` pairs.
///
/// # Errors
/// An unknown name or a bad value.
pub fn params_from(pairs: &[String]) -> anyhow::Result<Params> {
    let mut p = Params::default();
    p.apply(pairs.iter().map(String::as_str))?;
    Ok(p)
}

/// Runs `swarmtopo analyze`.
///
/// # Errors
/// Bad input, bad parameters, or an unwritable output file.
pub fn run(args: &AnalyzeArgs) -> anyhow::Result<()> {
    if args.params.iter().any(|p| p == "list") {
        print!("{}", Params::default().describe());
        return Ok(());
    }
    let params = params_from(&args.params)?;
    let detector = detector_from(args.detector_model.as_deref())?;
    let truth = match &args.truth {
        Some(path) => {
            let bytes =
                std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
            Some(Truth::from_json(&bytes).with_context(|| path.display().to_string())?)
        }
        None => None,
    };
    let beside = args
        .truth
        .as_ref()
        .map(|t| t.with_file_name("truth_tracks.csv"))
        .filter(|p| p.is_file());
    let truth_tracks = match args.truth_tracks.clone().or(beside) {
        Some(path) => {
            let bytes =
                std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
            match parse_tracks(&bytes, ParseLimits::default())
                .with_context(|| path.display().to_string())?
            {
                TrackInput::Labeled(t) => Some(t),
                TrackInput::Unlabeled(_) => {
                    anyhow::bail!(
                        "{}: true positions need a drone id on every row",
                        path.display()
                    )
                }
            }
        }
        None => None,
    };
    let mut bar = ProgressBar::new();
    let result = report_from(
        Input::File(&args.input),
        &params,
        &detector,
        truth.as_ref(),
        truth_tracks.as_ref(),
        &mut |stage, f| bar.show(stage, f),
        &AtomicBool::new(false),
    );
    bar.finish();
    let (report, tracks) = result.with_context(|| args.input.display().to_string())?;
    if let Some(path) = &args.tracks_out {
        std::fs::write(path, tracks_to_csv(&tracks))
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if args.json {
        println!("{}", report.to_json());
    } else {
        print!("{}", summary(&report));
    }
    Ok(())
}

/// A progress bar on standard error, drawn only when it is a terminal.
struct ProgressBar {
    on: bool,
    last: Option<(&'static str, u32)>,
}

impl ProgressBar {
    fn new() -> ProgressBar {
        use std::io::IsTerminal as _;
        ProgressBar {
            on: std::io::stderr().is_terminal(),
            last: None,
        }
    }

    fn show(&mut self, stage: &'static str, fraction: f64) {
        let percent = (fraction.clamp(0.0, 1.0) * 100.0) as u32;
        if !self.on || self.last == Some((stage, percent)) {
            return;
        }
        self.last = Some((stage, percent));
        let filled = (percent / 4) as usize;
        eprint!(
            "\r[{}{}] {percent:3} % {stage:<10}",
            "#".repeat(filled),
            " ".repeat(25 - filled)
        );
    }

    fn finish(&mut self) {
        if self.on && self.last.is_some() {
            eprint!("\r{}\r", " ".repeat(48));
        }
    }
}

/// The readable summary of a report.
pub fn summary(r: &Report) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{} drones, {:.1} s, {} points: {} turns in {} episodes, per-hop delay {:.2} s (± {:.2})",
        r.input.drones,
        r.input.duration_s,
        r.input.points,
        r.turns.len(),
        r.pattern.episodes,
        r.delay.mean_s,
        r.delay.sd_s
    );
    let _ = writeln!(
        s,
        "verdict: {} (confidence {:.2})",
        r.verdict.topology, r.verdict.confidence
    );
    let scores: Vec<String> = r
        .verdict
        .scores
        .iter()
        .map(|(t, v)| format!("{t} {v:.2}"))
        .collect();
    let _ = writeln!(s, "  scores: {}", scores.join(", "));
    let _ = writeln!(s, "links ({}):", r.graph.edges.len());
    for e in &r.graph.edges {
        let _ = writeln!(
            s,
            "  {} -> {}  weight {:.2}  support {}  lag {:.2} s",
            e.source, e.target, e.weight, e.support, e.lag_s
        );
    }
    let m = &r.graph.metrics;
    let _ = writeln!(
        s,
        "density {:.3}, clustering {:.3}",
        m.density, m.clustering
    );
    let critical = if m.critical.is_empty() {
        "none".to_string()
    } else {
        m.critical.join(", ")
    };
    let _ = writeln!(s, "critical drones: {critical}");
    if let Some((d, n)) = &m.most_critical {
        let _ = writeln!(s, "  losing {d} cuts off {n}");
    }
    let _ = writeln!(
        s,
        "pattern: {:?} in {:.0} % of {} episodes",
        r.pattern.signature,
        100.0 * r.pattern.share,
        r.pattern.episodes
    );
    let mut roles: Vec<(&String, &String)> = r.roles.iter().collect();
    roles.sort_by(|a, b| swarmtopo_pipeline::topology::cmp_labels(a.0, b.0));
    let roles: Vec<String> = roles
        .iter()
        .map(|(d, role)| format!("{d} {role}"))
        .collect();
    let _ = writeln!(s, "roles: {}", roles.join(", "));
    let _ = writeln!(s, "segments:");
    for seg in &r.segments {
        let _ = writeln!(
            s,
            "  {:.1}-{:.1} s: {} ({:.2})",
            seg.start_s, seg.end_s, seg.topology, seg.confidence
        );
    }
    for note in &r.notes {
        let _ = writeln!(s, "note: {note}");
    }
    if let Some(ev) = &r.evaluation {
        let _ = writeln!(
            s,
            "evaluation: verdict {} (truth {}); links P {:.2} R {:.2} F1 {:.2}; turns P {:.2} R {:.2} accuracy {:.2}",
            if ev.verdict_correct { "right" } else { "wrong" },
            ev.truth_topology,
            ev.edges.precision,
            ev.edges.recall,
            ev.edges.f1,
            ev.turns.precision,
            ev.turns.recall,
            ev.turns.accuracy
        );
        if let Some(seg) = &ev.segments {
            let _ = writeln!(
                s,
                "  segments: topology right {:.0} % of the time",
                100.0 * seg.agreement
            );
        }
        if let Some(tr) = &ev.tracking {
            let _ = writeln!(
                s,
                "  tracking: IDF1 {:.3}, {} identity switches, {:.2} tracks per drone, MOTA {:.3}, RMSE {:.1} cm",
                tr.idf1,
                tr.id_switches,
                tr.fragmentation,
                tr.mota,
                100.0 * tr.rmse_m
            );
        }
    }
    s
}

/// Settings of `swarmtopo smooth`.
#[derive(Debug, Clone, Args)]
pub struct SmoothArgs {
    /// Track file (CSV or NDJSON with ids).
    pub input: PathBuf,
    /// Moving-average half-width, samples (the paper: 30).
    #[arg(long, default_value_t = 30)]
    pub w_ma: usize,
    /// Curvature-correction half-width, samples (the paper: 30).
    #[arg(long, default_value_t = 30)]
    pub w_cc: usize,
    /// Kernel of both averages: uniform, pascal, hanning or normal (rho 0.99).
    #[arg(long, default_value = "hanning")]
    pub kernel: String,
    /// Boundary mode: none, padding, wrapping or fill_boundary.
    #[arg(long, default_value = "padding")]
    pub mode: String,
    /// A plain moving average, without the curvature correction.
    #[arg(long)]
    pub no_correction: bool,
}

/// Runs `swarmtopo smooth`: every drone's points, in time order, smoothed as a path by sample
/// index, written as CSV t,id,x,y,z to stdout. With mode `none` each output point keeps the
/// time of the input point it stands for.
///
/// # Errors
/// Bad input, a bad setting, or a drone with too few points for the filter.
pub fn run_smooth(args: &SmoothArgs) -> anyhow::Result<()> {
    let kernel: Kernel = args.kernel.parse().map_err(anyhow::Error::msg)?;
    let boundary: Boundary = args.mode.parse().map_err(anyhow::Error::msg)?;
    let p = Ccma {
        w_ma: args.w_ma,
        w_cc: args.w_cc,
        kernel_ma: kernel,
        kernel_cc: kernel,
        boundary,
        correction: !args.no_correction,
    };
    let (tracks, _) = read_tracks(&args.input, &Params::default())?;
    let mut out = RowWriter::new(TrackFormat::Csv, true);
    for track in &tracks.tracks {
        let pts: Vec<[f64; 3]> = track.points.iter().map(|p| [p.x, p.y, p.z]).collect();
        let smoothed = ccma(&pts, &p).with_context(|| format!("drone {}", track.id))?;
        let skip = (track.points.len() - smoothed.len()) / 2;
        for (q, src) in smoothed.iter().zip(&track.points[skip..]) {
            out.row(src.t, &track.id, *q);
        }
    }
    print!("{}", out.finish());
    Ok(())
}
