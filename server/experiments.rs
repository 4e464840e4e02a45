//! `swarmtopo experiments`: the paper's experiments, and harder ones, as a reproducible
//! benchmark on simulated swarms.
//!
//! Every row runs several seeds; rows marked "mixed" cycle through all six generated
//! topologies (star, star-arms, ring, mesh, tree, line) so that no row favours one. The paper's
//! figures are its "percentage of pattern" per experiment (section 5.1); its turn precision and
//! recall were 73-76 %.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::AtomicBool;

use clap::Args;

use crate::simulate::{Format, files, write_files};
use swarmtopo_pipeline::evaluate::evaluate;
use swarmtopo_pipeline::topology::Edge;
use swarmtopo_pipeline::truth::Truth;
use swarmtopo_pipeline::{Params, Topology, TrackInput, analyze};
use swarmtopo_sim::{
    DelaySpec, FormationSpec, InitiatorSpec, SimConfig, TopologyChange, TopologySpec, simulate,
};

/// Settings of `swarmtopo experiments`.
#[derive(Debug, Clone, Args)]
pub struct ExperimentsArgs {
    /// Seeds per row.
    #[arg(long, default_value_t = 6)]
    pub seeds: u64,
    /// The first seed (rows run seeds first-seed, first-seed + 1, …).
    #[arg(long, default_value_t = 1)]
    pub first_seed: u64,
    /// Length of each simulated flight, seconds.
    #[arg(long, default_value_t = 300.0)]
    pub duration: f64,
    /// Worker threads [default: the number of cores].
    #[arg(long)]
    pub threads: Option<usize>,
    /// Set an analysis parameter for every run, e.g. --param tau=0.6 (repeatable).
    #[arg(long = "param", value_name = "NAME=VALUE")]
    pub params: Vec<String>,
    /// Run the camera experiments instead: rendered 800×800 stereo clips through the whole
    /// front end, at camera distances of 2-6 m (the paper's 5.1.6) and with static occluders.
    #[arg(long)]
    pub camera: bool,
    /// Run the tracking experiments instead: the same flights without drone ids (3 cm noise,
    /// drones hidden at times), tracked, and analysed beside the flights with their ids.
    #[arg(long, conflicts_with = "camera")]
    pub tracking: bool,
    /// With --camera: frames per second of the rendered clips.
    #[arg(long, default_value_t = 15.0)]
    pub fps: f64,
    /// List the runs whose verdict was wrong (with a change of topology: segments right for
    /// less than 90 % of the flight) after the tables, and write each one's tracks.csv and
    /// truth.json into DIR/ROW-SEED/ to analyse it again.
    #[arg(long, value_name = "DIR")]
    pub keep_wrong: Option<std::path::PathBuf>,
}

/// One row of the table.
struct Row {
    name: &'static str,
    paper: &'static str,
    /// Counts towards the accuracy targets.
    target: bool,
    config: Box<dyn Fn(u64) -> SimConfig + Sync>,
}

const MIXED: [TopologySpec; 6] = TopologySpec::GENERATED;

/// The topologies whose shape does not depend on the formation's (a star's arms are sectors
/// around its hub, which a row or a circle does not have).
const SHAPES: [TopologySpec; 5] = [
    TopologySpec::Star,
    TopologySpec::Ring,
    TopologySpec::Mesh,
    TopologySpec::Tree,
    TopologySpec::Line,
];

/// The shapes a row formation led from its central slot can show. A ring laid along a row
/// closes over a link as long as the row, and led from the row's middle drone it gives the
/// cascade of a line led from its middle drone: a chain whose ends turn together and fly far
/// apart. Those two are shown on their own row ([`ROW_CHAINS`]).
const ROW_SHAPES: [TopologySpec; 3] = [TopologySpec::Star, TopologySpec::Mesh, TopologySpec::Tree];

/// The ring and the line along a row, led from its middle: no reading of turn times or
/// positions tells one from the other.
const ROW_CHAINS: [TopologySpec; 2] = [TopologySpec::Ring, TopologySpec::Line];

fn mixed(seed: u64, drones: usize) -> TopologySpec {
    let t = MIXED[(seed as usize) % MIXED.len()].clone();
    if drones < 6 && t == TopologySpec::Tree {
        TopologySpec::StarArms
    } else {
        t
    }
}

fn rows(duration: f64) -> Vec<Row> {
    let base = move |seed: u64| SimConfig {
        seed,
        duration_s: duration,
        ..SimConfig::default()
    };
    let delay = |d: f64| DelaySpec::uniform(d, 0.3 * d);
    let mut rows: Vec<Row> = vec![
        Row {
            name: "star, 9 drones (5.1.1)",
            paper: "70 %",
            target: true,
            config: Box::new(move |s| SimConfig {
                topology: TopologySpec::StarArms,
                ..base(s)
            }),
        },
        Row {
            name: "ring, 9 drones (5.1.2)",
            paper: "68.75 %",
            target: true,
            config: Box::new(move |s| SimConfig {
                topology: TopologySpec::Ring,
                ..base(s)
            }),
        },
        Row {
            name: "mesh, 9 drones (5.1.3)",
            paper: "75 %",
            target: true,
            config: Box::new(move |s| SimConfig {
                topology: TopologySpec::Mesh,
                ..base(s)
            }),
        },
        Row {
            name: "30 % occlusion, mixed (5.1.4)",
            paper: "78 %",
            target: true,
            config: Box::new(move |s| SimConfig {
                topology: mixed(s, 9),
                occlusion: 0.3,
                ..base(s)
            }),
        },
        Row {
            name: "ring -> mesh at half time (5.1.5)",
            paper: "-",
            target: true,
            config: Box::new(move |s| SimConfig {
                topology: TopologySpec::Ring,
                duration_s: duration * 4.0 / 3.0,
                change: Some(TopologyChange {
                    at_s: duration * 2.0 / 3.0,
                    to: TopologySpec::Mesh,
                }),
                ..base(s)
            }),
        },
    ];
    for (name, d, target) in [
        ("delay 0.02 s/hop, mixed", 0.02, false),
        ("delay 0.2 s/hop, mixed", 0.2, true),
        ("delay 0.5 s/hop, mixed", 0.5, true),
        ("delay 1 s/hop, mixed", 1.0, true),
        ("delay 2 s/hop, mixed", 2.0, true),
    ] {
        rows.push(Row {
            name,
            paper: "-",
            target,
            config: Box::new(move |s| SimConfig {
                topology: mixed(s, 9),
                delay: delay(d),
                ..base(s)
            }),
        });
    }
    for (name, n) in [
        ("5 drones, mixed", 5usize),
        ("15 drones, mixed", 15),
        ("30 drones, mixed", 30),
    ] {
        rows.push(Row {
            name,
            paper: "-",
            target: true,
            config: Box::new(move |s| SimConfig {
                topology: mixed(s, n),
                drones: n,
                ..base(s)
            }),
        });
    }
    rows.push(Row {
        name: "random initiators, mixed",
        paper: "-",
        target: true,
        config: Box::new(move |s| SimConfig {
            topology: mixed(s, 9),
            initiator: InitiatorSpec::Random,
            ..base(s)
        }),
    });
    rows.push(Row {
        name: "jitter ±60 % of delay, mixed",
        paper: "-",
        target: true,
        config: Box::new(move |s| SimConfig {
            topology: mixed(s, 9),
            delay: DelaySpec::uniform(1.0, 0.6),
            ..base(s)
        }),
    });
    rows.push(Row {
        name: "fast swarm 1.5 m/s, mixed",
        paper: "-",
        target: true,
        config: Box::new(move |s| SimConfig {
            topology: mixed(s, 9),
            speed_mps: 1.5,
            ..base(s)
        }),
    });
    rows.push(Row {
        name: "10 Hz sensor, mixed",
        paper: "-",
        target: true,
        config: Box::new(move |s| SimConfig {
            topology: mixed(s, 9),
            rate_hz: 10.0,
            ..base(s)
        }),
    });
    // One leader starting every manoeuvre (the paper's set-up): links that never carry a first
    // arrival must be inferred from what the cascade predicts.
    for (name, topology, initiator) in [
        (
            "fixed leader: ring, 9 drones",
            TopologySpec::Ring,
            InitiatorSpec::Central,
        ),
        (
            "fixed leader: ring, 9 drones, led from drone 1",
            TopologySpec::Ring,
            InitiatorSpec::Fixed("1".into()),
        ),
        (
            "fixed leader: mesh, 9 drones, led from drone 1",
            TopologySpec::Mesh,
            InitiatorSpec::Fixed("1".into()),
        ),
        (
            "fixed leader: tree, 9 drones, led from its root",
            TopologySpec::Tree,
            InitiatorSpec::Auto,
        ),
        (
            "fixed leader: star with arms, led from its hub",
            TopologySpec::StarArms,
            InitiatorSpec::Auto,
        ),
    ] {
        rows.push(Row {
            name,
            paper: "-",
            target: true,
            config: Box::new(move |s| SimConfig {
                topology: topology.clone(),
                initiator: initiator.clone(),
                ..base(s)
            }),
        });
    }
    rows.push(Row {
        name: "not identifiable: mesh led from its hub, which reaches every drone (reads as star)",
        paper: "-",
        target: false,
        config: Box::new(move |s| SimConfig {
            topology: TopologySpec::Mesh,
            initiator: InitiatorSpec::Central,
            ..base(s)
        }),
    });
    for (name, from, to) in [
        (
            "fixed leader: ring -> mesh at half time",
            TopologySpec::Ring,
            TopologySpec::Mesh,
        ),
        (
            "fixed leader: star -> ring at half time",
            TopologySpec::Star,
            TopologySpec::Ring,
        ),
    ] {
        rows.push(Row {
            name,
            paper: "-",
            target: true,
            config: Box::new(move |s| SimConfig {
                topology: from.clone(),
                initiator: InitiatorSpec::Fixed("1".into()),
                duration_s: duration * 4.0 / 3.0,
                change: Some(TopologyChange {
                    at_s: duration * 2.0 / 3.0,
                    to: to.clone(),
                }),
                ..base(s)
            }),
        });
    }
    rows.push(Row {
        name: "hard: 12 drones, 0.3 s/hop ±30 %, 5 cm, 30 % hidden, mixed",
        paper: "-",
        target: true,
        config: Box::new(move |s| SimConfig {
            topology: mixed(s, 12),
            drones: 12,
            delay: DelaySpec::uniform(0.3, 0.09),
            noise_m: 0.05,
            occlusion: 0.3,
            initiator: InitiatorSpec::Random,
            ..base(s)
        }),
    });
    // One leader in formations that are not the paper's, graphs that do not follow distance,
    // and larger swarms ("one leader": the drone in the central slot starts every manoeuvre).
    for (name, formation, geometric, n, shapes, target) in [
        (
            "one leader, grid, mixed",
            FormationSpec::Grid,
            true,
            9usize,
            &SHAPES[..],
            true,
        ),
        (
            "one leader, circle, mixed",
            FormationSpec::Circle,
            true,
            9,
            &SHAPES,
            true,
        ),
        (
            "one leader, row: star, mesh, tree",
            FormationSpec::Row,
            true,
            9,
            &ROW_SHAPES,
            true,
        ),
        (
            "not identifiable: ring or line along a row, led from its middle drone (a chain whose \
             ends turn together and fly far apart, either way)",
            FormationSpec::Row,
            true,
            9,
            &ROW_CHAINS,
            false,
        ),
        (
            "one leader, V, mixed",
            FormationSpec::Vee,
            true,
            9,
            &SHAPES,
            true,
        ),
        (
            "one leader, random positions, mixed",
            FormationSpec::Random,
            true,
            9,
            &SHAPES,
            true,
        ),
        (
            "one leader, links that do not follow distance, mixed",
            FormationSpec::Random,
            false,
            9,
            &SHAPES,
            true,
        ),
        (
            "one leader, 20 drones, random positions, mixed",
            FormationSpec::Random,
            true,
            20,
            &SHAPES,
            true,
        ),
        (
            "one leader, 50 drones, random positions, mixed",
            FormationSpec::Random,
            true,
            50,
            &SHAPES,
            true,
        ),
    ] {
        rows.push(Row {
            name,
            paper: "-",
            target,
            config: Box::new(move |s| SimConfig {
                topology: shapes[(s as usize) % shapes.len()].clone(),
                drones: n,
                formation,
                geometric,
                initiator: InitiatorSpec::Central,
                ..base(s)
            }),
        });
    }
    rows.push(Row {
        name: "noise 5 cm, mixed",
        paper: "-",
        target: true,
        config: Box::new(move |s| SimConfig {
            topology: mixed(s, 9),
            noise_m: 0.05,
            ..base(s)
        }),
    });
    // Delays spread as a normal law, not a uniform one: most hops near the mean, a few far
    // from it, no hard range.
    rows.push(Row {
        name: "normal delays, sd 20 %, mixed",
        paper: "-",
        target: true,
        config: Box::new(move |s| SimConfig {
            topology: mixed(s, 9),
            delay: DelaySpec::normal(1.0, 0.2),
            ..base(s)
        }),
    });
    rows.push(Row {
        name: "normal delays, sd 20 %, led from drone 1, mixed",
        paper: "-",
        target: true,
        config: Box::new(move |s| SimConfig {
            topology: SHAPES[(s as usize) % SHAPES.len()].clone(),
            delay: DelaySpec::normal(1.0, 0.2),
            initiator: InitiatorSpec::Fixed("1".into()),
            ..base(s)
        }),
    });
    rows.push(Row {
        name: "hard, normal delays: 12 drones, 0.3 s/hop sd 30 %, 5 cm, 30 % hidden, mixed",
        paper: "-",
        target: true,
        config: Box::new(move |s| SimConfig {
            topology: mixed(s, 12),
            drones: 12,
            delay: DelaySpec::normal(0.3, 0.09),
            noise_m: 0.05,
            occlusion: 0.3,
            initiator: InitiatorSpec::Random,
            ..base(s)
        }),
    });
    rows
}

/// The row of the runs, from the rows with a target, that are meshes no turn time can show.
const SILENT_ROW: &str = "not identifiable: meshes (or mesh segments) of the rows above whose \
     links beyond a spanning tree never carried a manoeuvre first (read as the tree they showed)";

/// A run is listed (and kept) by `--keep-wrong` when its verdict score is below this: a wrong
/// whole-flight verdict, or segments right for less than this share of a flight with a change.
const KEPT_BELOW: f64 = 0.9;

/// The scores of one run.
#[derive(Debug, Clone, Copy)]
struct Outcome {
    verdict: f64,
    /// Whole-flight truth and verdict (for the confusion matrix), and the confidence.
    truth: Option<Topology>,
    found: Topology,
    confidence: f64,
    /// Whether the likeliest template (the one the confidence belongs to, named or, below τ,
    /// not) is the truth: 1 or 0, or `1/k` where `k` templates share the top score and the
    /// truth is among them (a verdict that gives five templates 0.2 each is right a fifth of
    /// the time).
    best_right: f64,
    precision: f64,
    f1: f64,
    turn_p: f64,
    turn_r: f64,
    turn_acc: f64,
    share: f64,
    /// False for a mesh whose links beyond a spanning tree never carried a manoeuvre first
    /// (see [`silent_mesh`]): no method that reads turn times can tell it from a tree.
    identifiable: bool,
}

/// Fewest first arrivals that make a link visible to the analysis (a link must carry
/// `edge_min_support`, 1.5 by default, to be kept).
const VISIBLE_CARRIES: usize = 2;

/// Whether `truth` is a mesh whose links that carried at least [`VISIBLE_CARRIES`] manoeuvres
/// first are no more than a spanning tree's, or, for a flight whose topology changes, has such a
/// mesh segment (counting the turns made in it). Its other links joined drones that always
/// heard of a manoeuvre by another way first: they are consistent with every turn time but
/// never shown by one, so the flight, or the segment, reads as the tree it showed.
fn silent_mesh(truth: &Truth) -> bool {
    let silent = |edges: &[Edge], from: f64, to: f64| {
        let mut carried: HashMap<(String, String), usize> = HashMap::new();
        for turn in truth.turns.iter().filter(|t| t.t >= from && t.t < to) {
            if let Some(parent) = &turn.parent {
                *carried
                    .entry(Edge::new(parent.clone(), turn.drone.clone()).undirected())
                    .or_default() += 1;
            }
        }
        let drones: HashSet<&str> = edges
            .iter()
            .flat_map(|e| [e.0.as_str(), e.1.as_str()])
            .collect();
        let visible = carried.values().filter(|&&c| c >= VISIBLE_CARRIES).count();
        visible < drones.len()
    };
    if truth.segments.is_empty() {
        return truth.topology == Topology::Mesh
            && silent(&truth.edges, f64::NEG_INFINITY, f64::INFINITY);
    }
    truth
        .segments
        .iter()
        .any(|seg| seg.topology == Topology::Mesh && silent(&seg.edges, seg.start_s, seg.end_s))
}

fn run_one(cfg: &SimConfig, params: &Params, keep: Option<&Path>) -> anyhow::Result<Outcome> {
    let run = simulate(cfg)?;
    let TrackInput::Labeled(tracks) = &run.observed else {
        anyhow::bail!("labeled output expected")
    };
    let report = analyze(tracks, params, &mut |_, _| {}, &AtomicBool::new(false))?;
    let ev = evaluate(&report.findings(), &run.truth, 0.0, cfg.duration_s);
    let verdict = match &ev.segments {
        Some(seg) => seg.agreement,
        None => f64::from(u8::from(ev.verdict_correct)),
    };
    if let Some(dir) = keep.filter(|_| verdict < KEPT_BELOW) {
        write_files(dir, &files(&run, Format::Csv))?;
    }
    Ok(Outcome {
        verdict,
        truth: ev.segments.is_none().then_some(ev.truth_topology),
        found: report.verdict.topology,
        confidence: report.verdict.confidence,
        best_right: share_of_top(&report.verdict.scores, ev.truth_topology),
        precision: ev.edges.precision,
        f1: ev.edges.f1,
        turn_p: ev.turns.precision,
        turn_r: ev.turns.recall,
        turn_acc: ev.turns.accuracy,
        share: report.pattern.share,
        identifiable: !silent_mesh(&run.truth),
    })
}

/// A row of the camera table: where the rig is and what is in the way.
struct CameraRow {
    name: String,
    paper: &'static str,
    height_m: f64,
    occluders: usize,
}

/// The scores of one rendered run.
#[derive(Debug, Clone, Copy, Default)]
struct CameraOutcome {
    verdict: f64,
    rmse_m: f64,
    id_switches: f64,
    mota: f64,
    idf1: f64,
    fragmentation: f64,
    turn_r: f64,
    pairs_per_s: f64,
}

/// The paper's three topologies, in turn.
const PAPER_TOPOLOGIES: [TopologySpec; 3] = [
    TopologySpec::StarArms,
    TopologySpec::Ring,
    TopologySpec::Mesh,
];

fn run_camera(
    args: &ExperimentsArgs,
    row: &CameraRow,
    seed: u64,
    params: &Params,
) -> anyhow::Result<CameraOutcome> {
    let cfg = SimConfig {
        seed,
        duration_s: args.duration,
        rate_hz: args.fps,
        arena_m: 4.0,
        speed_mps: 0.3,
        topology: PAPER_TOPOLOGIES[(seed as usize) % PAPER_TOPOLOGIES.len()].clone(),
        ..SimConfig::default()
    };
    let run = simulate(&cfg)?;
    let render = swarmtopo_sim::RenderConfig {
        camera_height_m: row.height_m,
        occluders: row.occluders,
        seed,
        ..swarmtopo_sim::RenderConfig::default()
    };
    let mut clip = std::io::Cursor::new(Vec::new());
    swarmtopo_sim::render_clip(&run, cfg.rate_hz, cfg.altitude_m, &render, &mut clip)?;
    let started = std::time::Instant::now();
    let (report, _) = crate::analyze::report_from(
        crate::analyze::Input::Bytes(clip.get_ref()),
        params,
        &swarmtopo_pipeline::vision::DetectorKind::Background,
        Some(&run.truth),
        None,
        &mut |_, _| {},
        &AtomicBool::new(false),
    )?;
    let seconds = started.elapsed().as_secs_f64();
    let ev = report
        .evaluation
        .ok_or_else(|| anyhow::anyhow!("no evaluation"))?;
    let tracking = ev
        .tracking
        .ok_or_else(|| anyhow::anyhow!("no tracking score"))?;
    let pairs = run
        .truth_tracks
        .tracks
        .first()
        .map_or(0, |t| t.points.len());
    Ok(CameraOutcome {
        verdict: f64::from(u8::from(ev.verdict_correct)),
        rmse_m: tracking.rmse_m,
        id_switches: tracking.id_switches as f64,
        mota: tracking.mota,
        idf1: tracking.idf1,
        fragmentation: tracking.fragmentation,
        turn_r: ev.turns.recall,
        pairs_per_s: pairs as f64 / seconds,
    })
}

/// Runs `work(row, seed)` for every row of `rows` and every seed of `args`, on `threads`
/// threads; each row's results in seed order.
fn per_row<T: Send>(
    rows: usize,
    args: &ExperimentsArgs,
    threads: usize,
    work: &(dyn Fn(usize, u64) -> anyhow::Result<T> + Sync),
) -> anyhow::Result<Vec<Vec<T>>> {
    let seeds = args.first_seed..args.first_seed + args.seeds;
    let jobs: Vec<(usize, u64)> = (0..rows)
        .flat_map(|r| seeds.clone().map(move |s| (r, s)))
        .collect();
    let outs = parallel(jobs.len(), threads, &|i| work(jobs[i].0, jobs[i].1))?;
    let mut by_row: Vec<Vec<T>> = (0..rows).map(|_| Vec::new()).collect();
    for ((r, _), o) in jobs.into_iter().zip(outs) {
        by_row[r].push(o);
    }
    Ok(by_row)
}

/// The mean of `f` over `runs` (0 for none).
fn mean_of<T>(runs: &[T], f: fn(&T) -> f64) -> f64 {
    runs.iter().map(f).sum::<f64>() / runs.len().max(1) as f64
}

/// Runs `work(i)` for `0..n` on `threads` threads; the results in order.
fn parallel<T: Send>(
    n: usize,
    threads: usize,
    work: &(dyn Fn(usize) -> anyhow::Result<T> + Sync),
) -> anyhow::Result<Vec<T>> {
    let next = Mutex::new(0usize);
    let out: Mutex<Vec<Option<anyhow::Result<T>>>> = Mutex::new((0..n).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..threads.max(1) {
            scope.spawn(|| {
                loop {
                    let i = {
                        let mut k = next.lock().unwrap_or_else(|e| e.into_inner());
                        let i = *k;
                        *k += 1;
                        i
                    };
                    if i >= n {
                        break;
                    }
                    let r = work(i);
                    out.lock().unwrap_or_else(|e| e.into_inner())[i] = Some(r);
                }
            });
        }
    });
    out.into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .into_iter()
        .map(|r| r.unwrap_or_else(|| Err(anyhow::anyhow!("a run did not finish"))))
        .collect()
}

fn run_camera_table(args: &ExperimentsArgs, params: &Params, threads: usize) -> anyhow::Result<()> {
    let mut rows: Vec<CameraRow> = [2.0, 3.0, 4.0, 5.0, 6.0]
        .into_iter()
        .map(|h| CameraRow {
            name: format!("camera {h} m above the swarm (5.1.6)"),
            paper: if h == 3.0 { "best" } else { "" },
            height_m: h,
            occluders: 0,
        })
        .collect();
    rows.extend([3, 6].map(|k| CameraRow {
        name: format!("camera 4 m, {k} static occluders of 1 m"),
        paper: "",
        height_m: 4.0,
        occluders: k,
    }));
    // Each run's front end uses two threads of its own.
    let started = std::time::Instant::now();
    let outs = per_row(rows.len(), args, threads.div_ceil(2), &|r, seed| {
        run_camera(args, &rows[r], seed, params)
    })?;
    println!(
        "| experiment | paper | runs | verdict | tracking RMSE | ID switches | MOTA | IDF1 | tracks per drone | turn R | pairs/s |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for (row, mine) in rows.iter().zip(&outs) {
        let mean = |f: fn(&CameraOutcome) -> f64| mean_of(mine, f);
        println!(
            "| {} | {} | {} | {:.0} % | {:.1} cm | {:.1} | {:.3} | {:.3} | {:.2} | {:.2} | {:.0} |",
            row.name,
            row.paper,
            mine.len(),
            100.0 * mean(|o| o.verdict),
            100.0 * mean(|o| o.rmse_m),
            mean(|o| o.id_switches),
            mean(|o| o.mota),
            mean(|o| o.idf1),
            mean(|o| o.fragmentation),
            mean(|o| o.turn_r),
            mean(|o| o.pairs_per_s),
        );
    }
    println!();
    println!(
        "800×800 JPEG clips at {} fps, {} s each, baseline 0.6 m, field of view fitted to the flight; {:.0} s",
        args.fps,
        args.duration,
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// A row of the tracking table: how many drones, how many of them hidden at times, and for how
/// long each time.
struct TrackingRow {
    drones: usize,
    occlusion: f64,
    gap_s: f64,
    /// Counts towards the tracking targets.
    target: bool,
}

/// The scores of one flight analysed without and with its ids.
#[derive(Debug, Clone, Copy, Default)]
struct TrackingOutcome {
    idf1: f64,
    /// Identity switches per drone per 300 s.
    switches: f64,
    fragmentation: f64,
    verdict: f64,
    f1: f64,
    labeled_verdict: f64,
    labeled_f1: f64,
}

/// Observation noise of the tracking rows, metres.
const TRACKING_NOISE_M: f64 = 0.03;

fn run_tracking(
    args: &ExperimentsArgs,
    row: &TrackingRow,
    seed: u64,
    params: &Params,
) -> anyhow::Result<TrackingOutcome> {
    use swarmtopo_pipeline::evaluate::{identity_map, score_tracking};
    let cfg = SimConfig {
        seed,
        duration_s: args.duration,
        drones: row.drones,
        topology: mixed(seed, row.drones),
        noise_m: TRACKING_NOISE_M,
        occlusion: row.occlusion,
        occlusion_len_s: row.gap_s,
        ..SimConfig::default()
    };
    let cancel = AtomicBool::new(false);
    let verdict_of = |ev: &swarmtopo_pipeline::evaluate::Evaluation| match &ev.segments {
        Some(seg) => seg.agreement,
        None => f64::from(u8::from(ev.verdict_correct)),
    };
    let labeled = simulate(&cfg)?;
    let TrackInput::Labeled(tracks) = &labeled.observed else {
        anyhow::bail!("labeled output expected")
    };
    let report = analyze(tracks, params, &mut |_, _| {}, &cancel)?;
    let with_ids = evaluate(&report.findings(), &labeled.truth, 0.0, cfg.duration_s);
    let run = simulate(&SimConfig {
        unlabeled: true,
        ..cfg.clone()
    })?;
    let TrackInput::Unlabeled(detections) = &run.observed else {
        anyhow::bail!("unlabeled output expected")
    };
    let (tracked, _) = swarmtopo_pipeline::analysis::track_and_settle(detections, params, &cancel)?;
    let report = analyze(&tracked, params, &mut |_, _| {}, &cancel)?;
    let found = report.findings().renamed(&identity_map(
        &tracked,
        &run.truth_tracks,
        crate::analyze::TRACKING_MATCH_M,
    ));
    let ev = evaluate(&found, &run.truth, 0.0, cfg.duration_s);
    let score = score_tracking(
        &tracked,
        &run.truth_tracks,
        crate::analyze::TRACKING_MATCH_M,
    );
    Ok(TrackingOutcome {
        idf1: score.idf1,
        switches: score.id_switches as f64 / row.drones as f64 * 300.0 / cfg.duration_s,
        fragmentation: score.fragmentation,
        verdict: verdict_of(&ev),
        f1: ev.edges.f1,
        labeled_verdict: verdict_of(&with_ids),
        labeled_f1: with_ids.edges.f1,
    })
}

fn run_tracking_table(
    args: &ExperimentsArgs,
    params: &Params,
    threads: usize,
) -> anyhow::Result<()> {
    let row = |drones, occlusion, gap_s, target| TrackingRow {
        drones,
        occlusion,
        gap_s,
        target,
    };
    let rows = [
        row(9, 0.0, 3.0, false),
        row(9, 0.15, 3.0, true),
        row(9, 0.3, 3.0, true),
        row(9, 0.15, 1.0, false),
        row(9, 0.15, 8.0, false),
        row(9, 0.3, 8.0, false),
        row(20, 0.15, 3.0, true),
        row(20, 0.3, 3.0, true),
    ];
    let started = std::time::Instant::now();
    let outs = per_row(rows.len(), args, threads, &|r, seed| {
        run_tracking(args, &rows[r], seed, params)
    })?;
    println!(
        "| drones without ids, mixed | runs | IDF1 | switches per drone per 300 s | tracks per drone | verdict | with ids | edge F1 | with ids |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (row, mine) in rows.iter().zip(&outs) {
        let mean = |f: fn(&TrackingOutcome) -> f64| mean_of(mine, f);
        let hidden = if row.occlusion > 0.0 {
            format!(
                "{:.0} % hidden at times, gaps {} s",
                100.0 * row.occlusion,
                row.gap_s
            )
        } else {
            "none hidden".to_string()
        };
        println!(
            "| {} drones, {hidden}{} | {} | {:.3} | {:.2} | {:.2} | {:.0} % | {:.0} % | {:.2} | {:.2} |",
            row.drones,
            if row.target { " (target)" } else { "" },
            mine.len(),
            mean(|o| o.idf1),
            mean(|o| o.switches),
            mean(|o| o.fragmentation),
            100.0 * mean(|o| o.verdict),
            100.0 * mean(|o| o.labeled_verdict),
            mean(|o| o.f1),
            mean(|o| o.labeled_f1),
        );
    }
    println!();
    println!(
        "{} s flights, noise {:.0} cm, seeds {}-{}; {:.0} s on {} threads",
        args.duration,
        100.0 * TRACKING_NOISE_M,
        args.first_seed,
        args.first_seed + args.seeds - 1,
        started.elapsed().as_secs_f64(),
        threads
    );
    Ok(())
}

/// Runs every row and prints the table.
///
/// # Errors
/// A bad parameter or a failed simulation.
pub fn run(args: &ExperimentsArgs) -> anyhow::Result<()> {
    let params = crate::analyze::params_from(&args.params)?;
    if args.camera {
        let threads = args
            .threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        return run_camera_table(args, &params, threads);
    }
    if args.tracking {
        let threads = args
            .threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        return run_tracking_table(args, &params, threads);
    }
    let rows = rows(args.duration);
    let jobs: Vec<(usize, u64)> = (0..rows.len())
        .flat_map(|r| (args.first_seed..args.first_seed + args.seeds).map(move |s| (r, s)))
        .collect();
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    let started = std::time::Instant::now();
    let keep = |r: usize, seed: u64| {
        args.keep_wrong
            .as_ref()
            .map(|d| d.join(format!("{}-{seed}", r + 1)))
    };
    let outcomes = parallel(jobs.len(), threads, &|i| {
        let (r, seed) = jobs[i];
        run_one(&(rows[r].config)(seed), &params, keep(r, seed).as_deref())
    })?;
    let mut results: Vec<Vec<Outcome>> = vec![Vec::new(); rows.len()];
    let mut wrong = Vec::new();
    for (&(r, seed), o) in jobs.iter().zip(outcomes) {
        if o.verdict < KEPT_BELOW {
            wrong.push((r, seed, o));
        }
        results[r].push(o);
    }
    println!(
        "| experiment | paper | runs | verdict | edge P | edge F1 | turn P | turn R | turn acc | pattern share |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    let mean = mean_of::<Outcome>;
    let print_row = |name: &str, paper: &str, outs: &[Outcome]| {
        println!(
            "| {} | {} | {} | {:.0} % | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.0} % |",
            name,
            paper,
            outs.len(),
            100.0 * mean(outs, |o| o.verdict),
            mean(outs, |o| o.precision),
            mean(outs, |o| o.f1),
            mean(outs, |o| o.turn_p),
            mean(outs, |o| o.turn_r),
            mean(outs, |o| o.turn_acc),
            100.0 * mean(outs, |o| o.share),
        );
    };
    let mut all: Vec<Outcome> = Vec::new();
    // The silent meshes of the rows with a target are shown on their own, not counted there.
    let mut silent: Vec<Outcome> = Vec::new();
    for (row, outs) in rows.iter().zip(&results) {
        if row.target {
            let (shown, hidden): (Vec<Outcome>, Vec<Outcome>) =
                outs.iter().partition(|o| o.identifiable);
            print_row(row.name, row.paper, &shown);
            all.extend(shown);
            silent.extend(hidden);
        } else {
            print_row(row.name, row.paper, outs);
        }
    }
    if !silent.is_empty() {
        print_row(SILENT_ROW, "-", &silent);
    }
    let (v, f1, p, r) = (
        mean(&all, |o| o.verdict),
        mean(&all, |o| o.f1),
        mean(&all, |o| o.turn_p),
        mean(&all, |o| o.turn_r),
    );
    println!();
    println!(
        "over the rows with a target ({} runs; {} silent meshes apart): verdict {:.1} % (target 95 %), edge F1 {:.3} (0.90), turn P {:.3} / R {:.3} (0.90); {:.0} s on {} threads",
        all.len(),
        silent.len(),
        100.0 * v,
        f1,
        p,
        r,
        started.elapsed().as_secs_f64(),
        threads
    );
    let every: Vec<&Outcome> = results.iter().flatten().collect();
    println!();
    print!("{}", confusion_table(&every));
    println!();
    print!("{}", calibration_table(&every));
    if args.keep_wrong.is_some() {
        println!();
        println!(
            "| run (row-seed) | experiment | truth | verdict | confidence | edge P | edge F1 |"
        );
        println!("|---|---|---|---|---|---|---|");
        for (r, seed, o) in &wrong {
            let truth = o
                .truth
                .map_or_else(|| "change".to_string(), |t| t.to_string());
            let silent = if o.identifiable {
                ""
            } else {
                " (not identifiable: a silent mesh)"
            };
            println!(
                "| {}-{seed} | {}{silent} | {truth} | {} | {:.2} | {:.2} | {:.2} |",
                r + 1,
                rows[*r].name,
                o.found,
                o.confidence,
                o.precision,
                o.f1
            );
        }
    }
    Ok(())
}

/// `1/k` if `truth` is among the `k` templates that share the top score, else 0.
fn share_of_top(scores: &BTreeMap<Topology, f64>, truth: Topology) -> f64 {
    let top = scores.values().copied().fold(f64::NEG_INFINITY, f64::max);
    let tied: Vec<Topology> = scores
        .iter()
        .filter(|&(_, &s)| s >= top - 1e-12)
        .map(|(&t, _)| t)
        .collect();
    if tied.contains(&truth) {
        1.0 / tied.len() as f64
    } else {
        0.0
    }
}

const LABELS: [Topology; 6] = Topology::ALL;

/// Truth × verdict over every run without a change of topology.
fn confusion_table(runs: &[&Outcome]) -> String {
    use std::fmt::Write as _;
    let mut out = String::from("| truth \\ verdict |");
    for l in LABELS {
        let _ = write!(out, " {l} |");
    }
    out.push_str("\n|---|");
    out.push_str(&"---|".repeat(LABELS.len()));
    out.push('\n');
    for truth in &LABELS[..5] {
        let mine: Vec<&&Outcome> = runs.iter().filter(|o| o.truth == Some(*truth)).collect();
        if mine.is_empty() {
            continue;
        }
        let _ = write!(out, "| {truth} |");
        for found in LABELS {
            let _ = write!(
                out,
                " {} |",
                mine.iter().filter(|o| o.found == found).count()
            );
        }
        out.push('\n');
    }
    out
}

/// How often the likeliest template is the truth, per bin of its confidence, against the bin's
/// mean confidence, and the expected calibration error (the bins' gaps weighed by their runs).
/// Below τ the verdict is `unknown`, but the confidence still belongs to the likeliest
/// template, and that is what it must mean.
fn calibration_table(runs: &[&Outcome]) -> String {
    use std::fmt::Write as _;
    let judged: Vec<&&Outcome> = runs.iter().filter(|o| o.truth.is_some()).collect();
    let mut out =
        String::from("| confidence | runs | mean confidence | right |\n|---|---|---|---|\n");
    let mut ece = 0.0;
    for b in 0..5 {
        let (lo, hi) = (0.2 * b as f64, 0.2 * (b + 1) as f64);
        let bin: Vec<&&&Outcome> = judged
            .iter()
            .filter(|o| o.confidence >= lo && (o.confidence < hi || (b == 4 && o.confidence <= hi)))
            .collect();
        if bin.is_empty() {
            continue;
        }
        let conf = bin.iter().map(|o| o.confidence).sum::<f64>() / bin.len() as f64;
        let right = bin.iter().map(|o| o.best_right).sum::<f64>() / bin.len() as f64;
        ece += (conf - right).abs() * bin.len() as f64;
        let _ = writeln!(
            out,
            "| {lo:.1}–{hi:.1} | {} | {conf:.2} | {:.0} % |",
            bin.len(),
            100.0 * right
        );
    }
    let _ = writeln!(
        out,
        "\nexpected calibration error over {} runs: {:.3}",
        judged.len(),
        ece / judged.len().max(1) as f64
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth_of(topology: TopologySpec, initiator: InitiatorSpec) -> Truth {
        let cfg = SimConfig {
            topology,
            initiator,
            duration_s: 120.0,
            rate_hz: 10.0,
            seed: 3,
            ..SimConfig::default()
        };
        simulate(&cfg).unwrap().truth
    }

    #[test]
    fn a_mesh_led_from_a_drone_that_reaches_all_is_silent_and_others_are_not() {
        // From the hub of the paper's formation every drone is one hop away: the links between
        // the others never carry a manoeuvre first.
        assert!(silent_mesh(&truth_of(
            TopologySpec::Mesh,
            InitiatorSpec::Central
        )));
        // Led by any drone in turn, a mesh's links beyond a spanning tree carry too.
        assert!(!silent_mesh(&truth_of(
            TopologySpec::Mesh,
            InitiatorSpec::Random
        )));
        // Only meshes: a ring led from one drone never carries its closing link, but that link
        // is inferred from the chain's shape.
        assert!(!silent_mesh(&truth_of(
            TopologySpec::Ring,
            InitiatorSpec::Central
        )));
        // A ring that becomes such a mesh: its second half cannot be told from a star.
        let change = |initiator: InitiatorSpec| {
            let cfg = SimConfig {
                topology: TopologySpec::Ring,
                initiator,
                duration_s: 240.0,
                rate_hz: 10.0,
                seed: 3,
                change: Some(TopologyChange {
                    at_s: 120.0,
                    to: TopologySpec::Mesh,
                }),
                ..SimConfig::default()
            };
            simulate(&cfg).unwrap().truth
        };
        assert!(silent_mesh(&change(InitiatorSpec::Central)));
        assert!(!silent_mesh(&change(InitiatorSpec::Random)));
    }
}
