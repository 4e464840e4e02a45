//! The flight: manoeuvres passed hop by hop over the communication graph, drone dynamics,
//! observation noise and occlusion.
//!
//! Each drone flies its own commanded heading at a slowly varying speed, with a slow heading
//! wiggle and occasional minor jinks; a weak, bounded pull towards its formation slot (the
//! swarm's centroid plus its offset) keeps the formation; its velocity follows the command with
//! a first-order lag. A manoeuvre is decided by an initiator, which turns at once and sends the
//! new heading to its neighbours; every drone turns when the message first reaches it and
//! forwards it to its other neighbours, each hop taking a freshly drawn delay. The truth turn
//! time is the moment the message reaches the drone.

use swarmtopo_pipeline::topology::{Adjacency, Edge, classify_exact, cmp_labels};
use swarmtopo_pipeline::truth::{Occlusion, Truth, TruthSegment, TruthTurn};
use swarmtopo_pipeline::{Detections, Topology, Track, TrackInput, TrackPoint, Tracks};

use crate::config::{
    DelayLaw, InitiatorSpec, MIN_NORMAL_DELAY_SHARE, SimConfig, SimError, TopologySpec,
};
use crate::formation::{flight_slots, formation_slots};
use crate::graphs::{self, Links};
use crate::rng::{Rand, Stream};

/// Internal integration rate, hertz (at least; the step divides the output period).
const INTEGRATION_HZ: f64 = 100.0;
/// Correlation time of the heading wiggle and of the altitude wander, seconds.
const WIGGLE_TAU_S: f64 = 2.0;
/// Correlation time of the speed variation, seconds.
const SPEED_TAU_S: f64 = 3.0;
/// Standard deviation of the altitude wander, metres.
const ALTITUDE_WANDER_M: f64 = 0.03;
/// Gain of the altitude hold, per second.
const ALTITUDE_GAIN: f64 = 1.0;
/// The formation pull never exceeds this fraction of the cruise speed, so it bends a drone's
/// heading by at most about 11° and cannot fake or hide a major turn.
const FORMATION_PULL_MAX: f64 = 0.2;
/// Drones keep apart: closer than this many times `spacing_m` they push away from each other
/// (collision avoidance; without it, drones that turned at different times could fly through
/// each other).
const SEPARATION_RADIUS: f64 = 0.8;
/// The push at contact, as a fraction of the cruise speed (it fades to 0 at the radius).
const SEPARATION_MAX: f64 = 0.5;
/// The push is recomputed every this many integration steps (it is O(N²)).
const SEPARATION_EVERY: usize = 5;
/// Formation keeping resumes this long after the last turn of a manoeuvre, seconds.
const MANOEUVRE_HOLD_S: f64 = 2.0;
/// Heading change of a minor jink, degrees: well below the paper's 60° major-turn band.
const JINK_DEG: (f64, f64) = (15.0, 40.0);
/// Length of a minor jink, seconds.
const JINK_S: (f64, f64) = (1.5, 3.0);
/// No jink starts this close to one of the drone's manoeuvre turns, seconds.
const JINK_CLEARANCE_S: f64 = 3.0;
/// The first manoeuvre comes no earlier than this, so every drone has a heading before it.
const FIRST_MANOEUVRE_S: f64 = 5.0;

/// One delivery of a manoeuvre message over one link.
#[derive(Debug, Clone, PartialEq)]
pub struct Hop {
    /// The manoeuvre (0-based).
    pub episode: u32,
    /// The sender.
    pub from: String,
    /// The receiver.
    pub to: String,
    /// When the sender turned and sent, seconds.
    pub sent_s: f64,
    /// The drawn per-hop delay, seconds.
    pub delay_s: f64,
}

/// A simulated flight and everything known about it.
#[derive(Debug, Clone, PartialEq)]
pub struct SimRun {
    /// What the sensor saw: noisy, with hidden rows missing, labeled or not.
    pub observed: TrackInput,
    /// The ground truth.
    pub truth: Truth,
    /// The true positions of every drone at every sample time, without noise or occlusion.
    pub truth_tracks: Tracks,
    /// Every message delivery, in the order sent.
    pub hops: Vec<Hop>,
}

struct Drone {
    offset: [f64; 2],
    pos: [f64; 3],
    vel: [f64; 3],
    heading: f64,
    /// (time, heading) switches still to come, in time order.
    pending: Vec<(f64, f64)>,
    /// Times of this drone's manoeuvre turns.
    turn_times: Vec<f64>,
    wiggle: f64,
    speed: f64,
    wander: f64,
    jink: Option<(f64, f64)>,
}

/// The communication graph in force during part of the flight.
struct Phase {
    spec: TopologySpec,
    label: Topology,
    links: Links,
    neighbours: Vec<Vec<usize>>,
}

/// Runs the flight `cfg`.
///
/// # Errors
/// [`SimError`] when a setting is out of range, the graph cannot be built, or the fixed
/// initiator is not a drone.
pub fn simulate(cfg: &SimConfig) -> Result<SimRun, SimError> {
    cfg.validate()?;
    let mut layout_rng = Rand::new(cfg.seed, Stream::Layout);
    let (labels, first) = initial_phase(cfg, &mut layout_rng)?;
    let n = labels.len();
    // The graphs are built over the formation's slots; the drones fly at `offsets`, the same
    // slots or, for a graph that does not follow the formation, dealt out at random.
    let layout = formation_slots(cfg.formation, n, cfg.spacing_m, cfg.seed);
    let offsets = flight_slots(&layout, cfg.geometric, cfg.seed);
    let second = match &cfg.change {
        Some(change) => Some(later_phase(cfg, &change.to, &labels, &layout)?),
        None => None,
    };
    let fixed_initiator = match &cfg.initiator {
        InitiatorSpec::Fixed(l) => Some(
            labels
                .iter()
                .position(|x| x == l)
                .ok_or_else(|| SimError::UnknownInitiator(l.clone()))?,
        ),
        _ => None,
    };

    let mut man = Rand::new(cfg.seed, Stream::Manoeuvres);
    let mut fl = Rand::new(cfg.seed, Stream::Flight);
    let heading0 = man.uniform(-std::f64::consts::PI, std::f64::consts::PI);
    let v = cfg.speed_mps;
    let mut drones: Vec<Drone> = offsets
        .iter()
        .map(|&offset| Drone {
            offset,
            pos: [offset[0], offset[1], cfg.altitude_m],
            vel: [v * heading0.cos(), v * heading0.sin(), 0.0],
            heading: heading0,
            pending: Vec::new(),
            turn_times: Vec::new(),
            wiggle: 0.0,
            speed: 0.0,
            wander: 0.0,
            jink: None,
        })
        .collect();

    let substeps = (INTEGRATION_HZ / cfg.rate_hz).ceil().max(1.0) as usize;
    let dt = 1.0 / (cfg.rate_hz * substeps as f64);
    let samples = (cfg.duration_s * cfg.rate_hz + 1e-9).floor() as usize;
    let mut truth_points: Vec<Vec<TrackPoint>> = vec![Vec::with_capacity(samples); n];

    let mut swarm_heading = heading0;
    let mut push = vec![[0.0f64; 2]; n];
    let mut next_manoeuvre =
        FIRST_MANOEUVRE_S.max(man.uniform(cfg.interval_min_s, cfg.interval_max_s));
    let mut episode: u32 = 0;
    // Formation keeping pauses while a manoeuvre passes through the swarm: a drone that has
    // turned is not pulled back towards drones that have not (that would blunt its turn).
    let mut manoeuvre_until = f64::NEG_INFINITY;
    let mut turns: Vec<TruthTurn> = Vec::new();
    let mut hops: Vec<Hop> = Vec::new();

    let a_wiggle = (-dt / WIGGLE_TAU_S).exp();
    let a_speed = (-dt / SPEED_TAU_S).exp();
    let lag = 1.0 - (-dt / cfg.response_s).exp();
    let jink_p = cfg.minor_turns_per_min / 60.0 * dt;

    for step in 0..samples * substeps {
        let t = step as f64 * dt;
        if step % substeps == 0 {
            let k = step / substeps;
            let ts = k as f64 / cfg.rate_hz;
            for (d, pts) in drones.iter().zip(truth_points.iter_mut()) {
                pts.push(TrackPoint {
                    t: ts,
                    x: d.pos[0],
                    y: d.pos[1],
                    z: d.pos[2],
                });
            }
        }
        if t >= next_manoeuvre {
            let phase = match (&second, &cfg.change) {
                (Some(p), Some(c)) if t >= c.at_s => p,
                _ => &first,
            };
            let centroid = centroid(&drones);
            let turn = turn_angle(cfg, &mut man, swarm_heading, centroid);
            swarm_heading += turn;
            let initiator = match (&cfg.initiator, fixed_initiator) {
                (_, Some(i)) => i,
                (InitiatorSpec::Central, _) => 0,
                (InitiatorSpec::Auto, _)
                    if matches!(
                        phase.spec,
                        TopologySpec::Star | TopologySpec::StarArms | TopologySpec::Tree
                    ) =>
                {
                    0
                }
                _ => man.index(n),
            };
            let (arrival, parent) = propagate(
                cfg, &mut man, phase, initiator, t, episode, &labels, &mut hops,
            );
            let mut last = t;
            for j in 0..n {
                if arrival[j].is_finite() {
                    drones[j].pending.push((arrival[j], swarm_heading));
                    drones[j].turn_times.push(arrival[j]);
                    last = last.max(arrival[j]);
                    if arrival[j] < cfg.duration_s {
                        turns.push(TruthTurn {
                            drone: labels[j].clone(),
                            t: round_to(arrival[j], 1e6),
                            episode: Some(episode),
                            parent: parent[j].map(|p| labels[p].clone()),
                            angle_deg: Some(round_to(turn.to_degrees(), 1e3)),
                            hidden: false,
                        });
                    }
                }
            }
            episode += 1;
            manoeuvre_until = last + MANOEUVRE_HOLD_S;
            next_manoeuvre =
                (t + man.uniform(cfg.interval_min_s, cfg.interval_max_s)).max(last + cfg.settle_s);
        }

        let c = centroid(&drones);
        if step % SEPARATION_EVERY == 0 {
            separation(&mut push, &drones, SEPARATION_RADIUS * cfg.spacing_m, v);
        }
        for (d, push) in drones.iter_mut().zip(&push) {
            while d.pending.first().is_some_and(|&(at, _)| at <= t) {
                d.heading = d.pending.remove(0).1;
            }
            d.wiggle = d.wiggle * a_wiggle
                + cfg.wiggle_deg.to_radians() * (1.0 - a_wiggle * a_wiggle).sqrt() * fl.normal();
            d.speed = d.speed * a_speed
                + cfg.speed_variation * (1.0 - a_speed * a_speed).sqrt() * fl.normal();
            d.wander = d.wander * a_wiggle
                + ALTITUDE_WANDER_M * (1.0 - a_wiggle * a_wiggle).sqrt() * fl.normal();
            if d.jink.is_some_and(|(end, _)| t >= end) {
                d.jink = None;
            }
            if fl.unit() < jink_p
                && d.jink.is_none()
                && d.turn_times
                    .iter()
                    .chain(d.pending.iter().map(|p| &p.0))
                    .all(|&tt| (tt - t).abs() > JINK_CLEARANCE_S)
            {
                let sign = if fl.unit() < 0.5 { -1.0 } else { 1.0 };
                let size = fl.uniform(JINK_DEG.0, JINK_DEG.1).to_radians();
                d.jink = Some((t + fl.uniform(JINK_S.0, JINK_S.1), sign * size));
            }
            let h = d.heading + d.wiggle + d.jink.map_or(0.0, |j| j.1);
            let speed = v * (1.0 + d.speed).max(0.2);
            let gain = if t < manoeuvre_until {
                0.0
            } else {
                cfg.formation_gain
            };
            let mut pull = [
                gain * (c[0] + d.offset[0] - d.pos[0]),
                gain * (c[1] + d.offset[1] - d.pos[1]),
            ];
            let norm = pull[0].hypot(pull[1]);
            if norm > FORMATION_PULL_MAX * v {
                let k = FORMATION_PULL_MAX * v / norm;
                pull = [pull[0] * k, pull[1] * k];
            }
            let cmd = [
                speed * h.cos() + pull[0] + push[0],
                speed * h.sin() + pull[1] + push[1],
                ALTITUDE_GAIN * (cfg.altitude_m + d.wander - d.pos[2]),
            ];
            for ((vel, pos), cmd) in d.vel.iter_mut().zip(d.pos.iter_mut()).zip(cmd) {
                *vel += (cmd - *vel) * lag;
                *pos += *vel * dt;
            }
        }
    }

    turns.sort_by(|a, b| {
        a.t.total_cmp(&b.t)
            .then_with(|| cmp_labels(&a.drone, &b.drone))
    });
    let occlusions = occlusions(cfg, &labels);
    for turn in &mut turns {
        turn.hidden = hidden_at(occlusions.iter().filter(|o| o.drone == turn.drone), turn.t);
    }
    let truth_tracks = Tracks {
        tracks: labels
            .iter()
            .zip(truth_points)
            .map(|(id, points)| Track {
                id: id.clone(),
                points,
            })
            .collect(),
    };
    let observed = observe(cfg, &truth_tracks, &occlusions);
    let mut truth_tracks = truth_tracks;
    truth_tracks.tracks.sort_by(|a, b| cmp_labels(&a.id, &b.id));

    let edges_of = |p: &Phase| -> Vec<Edge> {
        p.links
            .iter()
            .map(|&(a, b)| Edge::new(labels[a].clone(), labels[b].clone()))
            .collect()
    };
    let segments = match (&second, &cfg.change) {
        (Some(p2), Some(c)) => vec![
            TruthSegment {
                start_s: 0.0,
                end_s: c.at_s,
                topology: first.label,
                edges: edges_of(&first),
            },
            TruthSegment {
                start_s: c.at_s,
                end_s: cfg.duration_s,
                topology: p2.label,
                edges: edges_of(p2),
            },
        ],
        _ => Vec::new(),
    };
    let mut drone_labels = labels.clone();
    drone_labels.sort_by(|a, b| cmp_labels(a, b));
    let truth = Truth {
        topology: first.label,
        edges: edges_of(&first),
        turns,
        segments,
        drones: drone_labels,
        occlusions,
    };
    Ok(SimRun {
        observed,
        truth,
        truth_tracks,
        hops,
    })
}

/// The drone labels in slot order and the first graph.
fn initial_phase(cfg: &SimConfig, rng: &mut Rand) -> Result<(Vec<String>, Phase), SimError> {
    match &cfg.topology {
        TopologySpec::Edges(edges) => {
            let (labels, links) = graphs::user_graph(edges)?;
            if labels.len() != cfg.drones {
                return Err(SimError::Topology {
                    topology: "edges",
                    drones: cfg.drones,
                    reason: format!("the edge list names {} drones", labels.len()),
                });
            }
            let phase = phase(cfg.topology.clone(), links, labels.len());
            Ok((labels, phase))
        }
        spec => {
            let mut labels: Vec<String> = (1..=cfg.drones).map(|i| i.to_string()).collect();
            rng.shuffle(&mut labels);
            let offsets = formation_slots(cfg.formation, cfg.drones, cfg.spacing_m, cfg.seed);
            let links = graphs::build(
                spec,
                &offsets,
                cfg.mesh_range_m,
                cfg.tree_branching,
                cfg.arms,
            )?;
            Ok((labels, phase(spec.clone(), links, cfg.drones)))
        }
    }
}

/// The graph after a change, over the same drones.
fn later_phase(
    cfg: &SimConfig,
    spec: &TopologySpec,
    labels: &[String],
    offsets: &[[f64; 2]],
) -> Result<Phase, SimError> {
    let n = labels.len();
    let links = match spec {
        TopologySpec::Edges(edges) => {
            let index = |l: &str| labels.iter().position(|x| x == l);
            let mut links = Vec::new();
            for Edge(a, b) in edges {
                match (index(a), index(b)) {
                    (Some(i), Some(j)) => links.push((i, j)),
                    _ => {
                        return Err(SimError::Topology {
                            topology: "edges",
                            drones: n,
                            reason: format!(
                                "the new edge list names a drone not in the swarm ({a:?} or {b:?})"
                            ),
                        });
                    }
                }
            }
            if !graphs::connected(n, &links) {
                return Err(SimError::Topology {
                    topology: "edges",
                    drones: n,
                    reason: "the new edge list leaves some drones unreachable".into(),
                });
            }
            links
        }
        spec => graphs::build(
            spec,
            offsets,
            cfg.mesh_range_m,
            cfg.tree_branching,
            cfg.arms,
        )?,
    };
    Ok(phase(spec.clone(), links, n))
}

fn phase(spec: TopologySpec, links: Links, n: usize) -> Phase {
    let mut neighbours = vec![Vec::new(); n];
    for &(a, b) in &links {
        neighbours[a].push(b);
        neighbours[b].push(a);
    }
    let label = spec.label().unwrap_or_else(|| {
        let names: Vec<String> = (0..n).map(|i| i.to_string()).collect();
        let edges: Vec<Edge> = links
            .iter()
            .map(|&(a, b)| Edge::new(a.to_string(), b.to_string()))
            .collect();
        classify_exact(&Adjacency::new(names.iter().map(String::as_str), &edges))
    });
    Phase {
        spec,
        label,
        links,
        neighbours,
    }
}

/// The collision-avoidance push of every drone, m/s: away from each neighbour closer than
/// `radius`, growing linearly to `SEPARATION_MAX × v` at contact, capped at that in total.
fn separation(push: &mut [[f64; 2]], drones: &[Drone], radius: f64, v: f64) {
    for (i, out) in push.iter_mut().enumerate() {
        let (mut px, mut py) = (0.0, 0.0);
        let a = drones[i].pos;
        for (j, other) in drones.iter().enumerate() {
            if i == j {
                continue;
            }
            let (dx, dy) = (a[0] - other.pos[0], a[1] - other.pos[1]);
            let d = dx.hypot(dy);
            if d < radius && d > 1e-9 {
                let k = SEPARATION_MAX * v * (radius - d) / radius / d;
                px += dx * k;
                py += dy * k;
            }
        }
        let norm = px.hypot(py);
        let cap = SEPARATION_MAX * v;
        if norm > cap {
            px *= cap / norm;
            py *= cap / norm;
        }
        *out = [px, py];
    }
}

/// `x` rounded to a multiple of `1 / scale`, for files that read well.
fn round_to(x: f64, scale: f64) -> f64 {
    (x * scale).round() / scale
}

fn centroid(drones: &[Drone]) -> [f64; 2] {
    let n = drones.len() as f64;
    drones.iter().fold([0.0, 0.0], |c, d| {
        [c[0] + d.pos[0] / n, c[1] + d.pos[1] / n]
    })
}

/// The signed heading change of the next manoeuvre, radians: its size uniform in the configured
/// band, its sense towards the arena's centre once the swarm is past a quarter of the arena.
fn turn_angle(cfg: &SimConfig, rng: &mut Rand, heading: f64, centroid: [f64; 2]) -> f64 {
    let size = rng.uniform(cfg.turn_min_deg, cfg.turn_max_deg).to_radians();
    let coin = rng.unit();
    let far = centroid[0].abs().max(centroid[1].abs()) > 0.25 * cfg.arena_m;
    if far {
        let home = (-centroid[1]).atan2(-centroid[0]);
        let score = |h: f64| (h - home).cos();
        if score(heading + size) >= score(heading - size) {
            size
        } else {
            -size
        }
    } else if coin < 0.5 {
        size
    } else {
        -size
    }
}

/// First arrival of the message at every drone (Dijkstra over freshly drawn per-hop delays),
/// and who delivered it. Records every delivery in `hops`.
#[allow(clippy::too_many_arguments)]
fn propagate(
    cfg: &SimConfig,
    rng: &mut Rand,
    phase: &Phase,
    initiator: usize,
    t0: f64,
    episode: u32,
    labels: &[String],
    hops: &mut Vec<Hop>,
) -> (Vec<f64>, Vec<Option<usize>>) {
    let n = phase.neighbours.len();
    // Draw every directed link's delay up front, in a fixed order, so the draws do not depend
    // on the order of the search.
    let delay: Vec<Vec<f64>> = phase
        .neighbours
        .iter()
        .map(|nb| {
            nb.iter()
                .map(|_| {
                    let d = cfg.delay;
                    match d.law {
                        DelayLaw::Uniform => {
                            rng.uniform(d.mean_s - d.jitter_s, d.mean_s + d.jitter_s)
                        }
                        DelayLaw::Normal => (d.mean_s + d.jitter_s * rng.normal())
                            .max(MIN_NORMAL_DELAY_SHARE * d.mean_s),
                    }
                    .max(1e-3)
                })
                .collect()
        })
        .collect();
    let mut arrival = vec![f64::INFINITY; n];
    let mut parent = vec![None; n];
    let mut done = vec![false; n];
    arrival[initiator] = t0;
    while let Some(u) = (0..n)
        .filter(|&i| !done[i] && arrival[i].is_finite())
        .min_by(|&a, &b| arrival[a].total_cmp(&arrival[b]))
    {
        done[u] = true;
        for (k, &w) in phase.neighbours[u].iter().enumerate() {
            if Some(w) == parent[u] {
                continue; // the message is not sent back to whoever delivered it
            }
            let at = arrival[u] + delay[u][k];
            hops.push(Hop {
                episode,
                from: labels[u].clone(),
                to: labels[w].clone(),
                sent_s: arrival[u],
                delay_s: delay[u][k],
            });
            if !done[w] && at < arrival[w] {
                arrival[w] = at;
                parent[w] = Some(u);
            }
        }
    }
    (arrival, parent)
}

/// Hidden intervals of a random `occlusion` fraction of the drones.
fn occlusions(cfg: &SimConfig, labels: &[String]) -> Vec<Occlusion> {
    let mut rng = Rand::new(cfg.seed, Stream::Occlusion);
    let n = labels.len();
    let hidden = (cfg.occlusion * n as f64).round() as usize;
    let mut order: Vec<usize> = (0..n).collect();
    rng.shuffle(&mut order);
    let mut chosen: Vec<usize> = order.into_iter().take(hidden).collect();
    chosen.sort_unstable();
    let l = cfg.occlusion_len_s;
    let mut out = Vec::new();
    for i in chosen {
        let mut t = rng.uniform(0.0, 3.0 * l);
        while t < cfg.duration_s {
            let end = (t + rng.uniform(0.5 * l, 1.5 * l)).min(cfg.duration_s);
            out.push(Occlusion {
                drone: labels[i].clone(),
                start_s: round_to(t, 1e6),
                end_s: round_to(end, 1e6),
            });
            t = end + rng.uniform(l, 3.0 * l);
        }
    }
    out.sort_by(|a, b| {
        a.start_s
            .total_cmp(&b.start_s)
            .then_with(|| a.drone.cmp(&b.drone))
    });
    out
}

/// Whether `t` falls in one of the hidden intervals.
fn hidden_at<'a>(mut intervals: impl Iterator<Item = &'a Occlusion>, t: f64) -> bool {
    intervals.any(|o| o.start_s <= t && t < o.end_s)
}

/// Steps of an observed position per metre (0.1 mm) and of an observed time per second (1 µs):
/// what a tracking system writes. Observed tracks written to a file and read back are then
/// exactly the tracks in memory, in short numbers. (The true positions are kept whole.)
pub const POSITION_STEPS_PER_M: f64 = 1e4;
/// See [`POSITION_STEPS_PER_M`].
pub const TIME_STEPS_PER_S: f64 = 1e6;

/// A point as the sensor reports it: time and position rounded to their steps. Dividing the rounded
/// count by the (exact) power of ten gives the double nearest the decimal, as reading it would.
fn reported(t: f64, pos: [f64; 3]) -> TrackPoint {
    let round = |v: f64, steps: f64| (v * steps).round() / steps;
    TrackPoint {
        t: reported_time(t),
        x: round(pos[0], POSITION_STEPS_PER_M),
        y: round(pos[1], POSITION_STEPS_PER_M),
        z: round(pos[2], POSITION_STEPS_PER_M),
    }
}

/// A time as the sensor reports it, rounded to [`TIME_STEPS_PER_S`].
fn reported_time(t: f64) -> f64 {
    (t * TIME_STEPS_PER_S).round() / TIME_STEPS_PER_S
}

/// What the sensor sees: noise added, hidden rows dropped, labels removed if asked.
fn observe(cfg: &SimConfig, truth: &Tracks, occlusions: &[Occlusion]) -> TrackInput {
    let mut noise = Rand::new(cfg.seed, Stream::Noise);
    let samples = truth.tracks.first().map_or(0, |t| t.points.len());
    let mut observed: Vec<Vec<TrackPoint>> = vec![Vec::with_capacity(samples); truth.tracks.len()];
    // Each drone's own hidden intervals, looked up at every sample.
    let hidden: Vec<Vec<&Occlusion>> = truth
        .tracks
        .iter()
        .map(|t| occlusions.iter().filter(|o| o.drone == t.id).collect())
        .collect();
    for k in 0..samples {
        for ((track, out), mine) in truth.tracks.iter().zip(observed.iter_mut()).zip(&hidden) {
            let p = track.points[k];
            let mut e = [0.0; 3];
            for x in &mut e {
                *x = cfg.noise_m * noise.normal();
            }
            if !hidden_at(mine.iter().copied(), p.t) {
                out.push(reported(p.t, [p.x + e[0], p.y + e[1], p.z + e[2]]));
            }
        }
    }
    if cfg.unlabeled {
        let mut shuffle = Rand::new(cfg.seed, Stream::Shuffle);
        let mut cursors = vec![0usize; observed.len()];
        let mut points = Vec::new();
        for k in 0..samples {
            // The frame's time as the observed points carry it.
            let t = reported_time(truth.tracks[0].points[k].t);
            let start = points.len();
            for (obs, cur) in observed.iter().zip(cursors.iter_mut()) {
                if obs.get(*cur).is_some_and(|p| p.t == t) {
                    points.push(obs[*cur]);
                    *cur += 1;
                }
            }
            shuffle.shuffle(&mut points[start..]);
        }
        TrackInput::Unlabeled(Detections { points })
    } else {
        let mut tracks: Vec<Track> = truth
            .tracks
            .iter()
            .zip(observed)
            .map(|(t, points)| Track {
                id: t.id.clone(),
                points,
            })
            .collect();
        tracks.sort_by(|a, b| cmp_labels(&a.id, &b.id));
        TrackInput::Labeled(Tracks { tracks })
    }
}
