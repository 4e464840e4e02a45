//! The simulator's output checked against its own ground truth and parsed back by the
//! pipeline's parsers.

use std::collections::{BTreeMap, BTreeSet};

use swarmtopo_pipeline::topology::{Adjacency, Edge, Topology, classify_exact};
use swarmtopo_pipeline::tracks::{ParseLimits, detections_to_csv, parse_tracks, tracks_to_csv};
use swarmtopo_pipeline::{TrackInput, Tracks};
use swarmtopo_sim::{
    DelayLaw, DelaySpec, InitiatorSpec, MIN_NORMAL_DELAY_SHARE, SimConfig, SimError, SimRun,
    TopologyChange, TopologySpec, simulate,
};

/// A short flight, fast to simulate: 90 s at 10 Hz.
fn short(topology: TopologySpec, drones: usize, seed: u64) -> SimConfig {
    SimConfig {
        drones,
        topology,
        seed,
        duration_s: 90.0,
        rate_hz: 10.0,
        ..SimConfig::default()
    }
}

fn labeled(run: &SimRun) -> &Tracks {
    match &run.observed {
        TrackInput::Labeled(t) => t,
        TrackInput::Unlabeled(_) => panic!("expected labeled output"),
    }
}

fn undirected(edges: &[Edge]) -> BTreeSet<(String, String)> {
    edges.iter().map(Edge::undirected).collect()
}

/// Every turn with a parent follows the parent's turn in the same episode by exactly the delay
/// drawn for that hop; it is the earliest delivery; the parent is a neighbour; each drone turns
/// once per episode; delays stay inside their range.
fn check_cascades(run: &SimRun, cfg: &SimConfig, edges_at: impl Fn(f64) -> Vec<Edge>) {
    let mut by_episode: BTreeMap<u32, Vec<&swarmtopo_pipeline::truth::TruthTurn>> = BTreeMap::new();
    for turn in &run.truth.turns {
        by_episode
            .entry(turn.episode.expect("episode"))
            .or_default()
            .push(turn);
    }
    assert!(
        by_episode.len() >= 3,
        "too few manoeuvres: {}",
        by_episode.len()
    );
    for (ep, turns) in &by_episode {
        let initiators: Vec<_> = turns.iter().filter(|t| t.parent.is_none()).collect();
        assert_eq!(initiators.len(), 1, "episode {ep} has one initiator");
        let start = initiators[0].t;
        let links = undirected(&edges_at(start));
        let mut drones = BTreeSet::new();
        for turn in turns {
            assert!(
                drones.insert(&turn.drone),
                "{} turns twice in episode {ep}",
                turn.drone
            );
            let Some(parent) = &turn.parent else { continue };
            let p = turns
                .iter()
                .find(|t| &t.drone == parent)
                .expect("parent turned");
            let hop = run
                .hops
                .iter()
                .find(|h| h.episode == *ep && &h.from == parent && h.to == turn.drone)
                .expect("a delivery from the parent");
            assert!(
                (turn.t - (p.t + hop.delay_s)).abs() < 2e-6,
                "turn follows parent by the hop delay"
            );
            assert!(
                links.contains(&Edge::new(parent.clone(), turn.drone.clone()).undirected()),
                "parent is a neighbour"
            );
            let d = cfg.delay;
            let (lo, hi) = match d.law {
                DelayLaw::Uniform => (d.mean_s - d.jitter_s, d.mean_s + d.jitter_s),
                DelayLaw::Normal => (MIN_NORMAL_DELAY_SHARE * d.mean_s, f64::INFINITY),
            };
            assert!(hop.delay_s >= lo.max(1e-3) - 1e-9 && hop.delay_s <= hi + 1e-9);
            let earliest = run
                .hops
                .iter()
                .filter(|h| h.episode == *ep && h.to == turn.drone)
                .map(|h| h.sent_s + h.delay_s)
                .fold(f64::INFINITY, f64::min);
            assert!(
                (turn.t - earliest).abs() < 2e-6,
                "the first delivery triggers the turn"
            );
        }
    }
}

#[test]
fn every_topology_at_several_sizes_is_consistent_with_its_truth() {
    for n in [6, 9, 17] {
        for spec in &TopologySpec::GENERATED {
            let label = &spec.label().unwrap();
            let cfg = SimConfig {
                delay: DelaySpec::uniform(0.5, 0.2),
                ..short(spec.clone(), n, 3)
            };
            let run = simulate(&cfg).unwrap();
            let truth = &run.truth;
            assert_eq!(truth.topology, *label);
            assert_eq!(truth.drones.len(), n);
            let graph = Adjacency::new(truth.drones.iter().map(String::as_str), &truth.edges);
            assert_eq!(
                classify_exact(&graph),
                *label,
                "{spec:?} over {n}: edges form the requested topology"
            );
            check_cascades(&run, &cfg, |_| truth.edges.clone());
            // Every drone turns in every manoeuvre that finished inside the flight.
            let last = truth.turns.iter().filter_map(|t| t.episode).max().unwrap();
            for ep in 0..last {
                assert_eq!(
                    truth.turns.iter().filter(|t| t.episode == Some(ep)).count(),
                    n
                );
            }
            let tracks = labeled(&run);
            assert_eq!(tracks.tracks.len(), n);
            assert_eq!(tracks.point_count(), n * 900);
        }
    }
}

#[test]
fn star_hubs_and_tree_roots_initiate_by_default_and_a_fixed_initiator_is_obeyed() {
    for spec in [
        TopologySpec::Star,
        TopologySpec::StarArms,
        TopologySpec::Tree,
    ] {
        let run = simulate(&short(spec.clone(), 9, 5)).unwrap();
        let hub = run.truth.edges[0].0.clone();
        for t in run.truth.turns.iter().filter(|t| t.parent.is_none()) {
            assert_eq!(t.drone, hub, "{spec:?}");
        }
    }
    let run = simulate(&short(TopologySpec::Ring, 9, 5)).unwrap();
    let initiators: BTreeSet<_> = run
        .truth
        .turns
        .iter()
        .filter(|t| t.parent.is_none())
        .map(|t| &t.drone)
        .collect();
    assert!(
        initiators.len() > 1,
        "a ring's initiators vary: {initiators:?}"
    );
    let cfg = SimConfig {
        initiator: InitiatorSpec::Fixed("4".into()),
        ..short(TopologySpec::Mesh, 9, 5)
    };
    let run = simulate(&cfg).unwrap();
    assert!(
        run.truth
            .turns
            .iter()
            .filter(|t| t.parent.is_none())
            .all(|t| t.drone == "4")
    );
    let cfg = SimConfig {
        initiator: InitiatorSpec::Fixed("99".into()),
        ..short(TopologySpec::Mesh, 9, 5)
    };
    assert_eq!(
        simulate(&cfg).unwrap_err(),
        SimError::UnknownInitiator("99".into())
    );
}

#[test]
fn a_fixed_delay_gives_exact_lags_down_to_the_papers_smallest() {
    for mean in [0.02, 0.5, 2.0] {
        let cfg = SimConfig {
            delay: DelaySpec::uniform(mean, 0.0),
            ..short(TopologySpec::Line, 6, 2)
        };
        let run = simulate(&cfg).unwrap();
        let t: BTreeMap<(u32, &str), f64> = run
            .truth
            .turns
            .iter()
            .map(|x| ((x.episode.unwrap(), x.drone.as_str()), x.t))
            .collect();
        for x in run.truth.turns.iter().filter(|x| x.parent.is_some()) {
            let p = t[&(x.episode.unwrap(), x.parent.as_deref().unwrap())];
            assert!(
                (x.t - p - mean).abs() < 2e-6,
                "lag {} for delay {mean}",
                x.t - p
            );
        }
    }
}

#[test]
fn normal_delays_have_the_requested_mean_and_spread_and_a_floor() {
    let cfg = SimConfig {
        delay: DelaySpec::normal(1.0, 0.25),
        duration_s: 300.0,
        ..short(TopologySpec::Mesh, 9, 5)
    };
    let run = simulate(&cfg).unwrap();
    check_cascades(&run, &cfg, |_| run.truth.edges.clone());
    let d: Vec<f64> = run.hops.iter().map(|h| h.delay_s).collect();
    assert!(d.len() > 300, "{} hops", d.len());
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / d.len() as f64).sqrt();
    assert!((mean - 1.0).abs() < 0.04, "mean {mean}");
    assert!((sd - 0.25).abs() < 0.03, "sd {sd}");
    // Unlike a uniform law of the same spread (±0.43 s), some delays fall further out.
    let far = d.iter().filter(|x| (**x - 1.0).abs() > 0.45).count();
    assert!(
        far > 0,
        "no delay beyond 1.8 standard deviations of {}",
        d.len()
    );
    assert!(d.iter().all(|x| *x >= MIN_NORMAL_DELAY_SHARE - 1e-12));
}

#[test]
fn hidden_rows_really_are_missing() {
    let cfg = SimConfig {
        occlusion: 0.3,
        ..short(TopologySpec::Ring, 10, 8)
    };
    let run = simulate(&cfg).unwrap();
    let occ = &run.truth.occlusions;
    let hidden_drones: BTreeSet<&str> = occ.iter().map(|o| o.drone.as_str()).collect();
    assert_eq!(hidden_drones.len(), 3, "30 % of 10 drones");
    let tracks = labeled(&run);
    for track in &tracks.tracks {
        let mine: Vec<_> = occ.iter().filter(|o| o.drone == track.id).collect();
        for p in &track.points {
            assert!(
                !mine.iter().any(|o| o.start_s <= p.t && p.t < o.end_s),
                "{} seen at {} while hidden",
                track.id,
                p.t
            );
        }
        let truth = run.truth_tracks.get(&track.id).unwrap();
        let expected = truth
            .points
            .iter()
            .filter(|p| !mine.iter().any(|o| o.start_s <= p.t && p.t < o.end_s))
            .count();
        assert_eq!(track.points.len(), expected, "only hidden rows are missing");
        if mine.is_empty() {
            assert_eq!(track.points.len(), 900);
        }
    }
    let flagged = run.truth.turns.iter().filter(|t| t.hidden).count();
    let inside = run
        .truth
        .turns
        .iter()
        .filter(|t| {
            occ.iter()
                .any(|o| o.drone == t.drone && o.start_s <= t.t && t.t < o.end_s)
        })
        .count();
    assert_eq!(flagged, inside);
}

#[test]
fn observation_noise_has_the_requested_spread() {
    let cfg = SimConfig {
        noise_m: 0.05,
        ..short(TopologySpec::Star, 9, 4)
    };
    let run = simulate(&cfg).unwrap();
    let tracks = labeled(&run);
    let (mut sum, mut n) = (0.0, 0usize);
    for (obs, truth) in tracks.tracks.iter().zip(&run.truth_tracks.tracks) {
        assert_eq!(obs.id, truth.id);
        for (a, b) in obs.points.iter().zip(&truth.points) {
            for e in [a.x - b.x, a.y - b.y, a.z - b.z] {
                sum += e * e;
                n += 1;
            }
        }
    }
    let sd = (sum / n as f64).sqrt();
    assert!((sd - 0.05).abs() < 0.003, "noise sd {sd}");
}

#[test]
fn unlabeled_output_has_no_ids_and_every_visible_drone_each_frame() {
    // 10 Hz, and 30 Hz, whose sample times are no short decimals: the reported times are
    // rounded, and every frame must still hold its drones.
    for rate_hz in [10.0, 30.0] {
        let cfg = SimConfig {
            unlabeled: true,
            occlusion: 0.2,
            rate_hz,
            ..short(TopologySpec::Mesh, 10, 6)
        };
        let run = simulate(&cfg).unwrap();
        let TrackInput::Unlabeled(det) = &run.observed else {
            panic!("expected detections")
        };
        let csv = detections_to_csv(det);
        assert!(csv.starts_with("t,x,y,z\n"));
        let parsed = parse_tracks(csv.as_bytes(), ParseLimits::default()).unwrap();
        let TrackInput::Unlabeled(back) = parsed else {
            panic!("parsed as labeled")
        };
        assert_eq!(back.points.len(), det.points.len());
        let mut per_frame: BTreeMap<i64, usize> = BTreeMap::new();
        for p in &det.points {
            *per_frame.entry((p.t * rate_hz).round() as i64).or_default() += 1;
        }
        assert_eq!(per_frame.len(), (90.0 * rate_hz) as usize, "{rate_hz} Hz");
        let hidden_now = |t: f64| {
            run.truth
                .occlusions
                .iter()
                .filter(|o| o.start_s <= t && t < o.end_s)
                .count()
        };
        for (k, count) in per_frame {
            let t = run.truth_tracks.tracks[0].points[k as usize].t;
            assert_eq!(count, 10 - hidden_now(t), "{rate_hz} Hz, frame {k}");
        }
    }
}

#[test]
fn labeled_output_parses_back_to_the_same_tracks() {
    let run = simulate(&short(TopologySpec::Tree, 12, 9)).unwrap();
    let csv = tracks_to_csv(labeled(&run));
    let TrackInput::Labeled(back) = parse_tracks(csv.as_bytes(), ParseLimits::default()).unwrap()
    else {
        panic!("parsed as unlabeled")
    };
    assert_eq!(back.tracks.len(), 12);
    for (a, b) in back.tracks.iter().zip(&labeled(&run).tracks) {
        assert_eq!(a.id, b.id);
        assert_eq!(a.points.len(), b.points.len());
        for (p, q) in a.points.iter().zip(&b.points) {
            assert!((p.x - q.x).abs() <= 5e-5 && (p.t - q.t).abs() <= 5e-7);
        }
    }
    let truth = swarmtopo_pipeline::Truth::from_json(run.truth.to_json().as_bytes()).unwrap();
    assert_eq!(truth, run.truth, "truth.json round-trips");
}

#[test]
fn the_same_seed_gives_the_same_run_and_other_seeds_differ() {
    let a = simulate(&short(TopologySpec::Mesh, 9, 11)).unwrap();
    let b = simulate(&short(TopologySpec::Mesh, 9, 11)).unwrap();
    assert_eq!(tracks_to_csv(labeled(&a)), tracks_to_csv(labeled(&b)));
    assert_eq!(a.truth.to_json(), b.truth.to_json());
    for seed in [12, 13, 14] {
        let c = simulate(&short(TopologySpec::Mesh, 9, seed)).unwrap();
        assert_ne!(
            tracks_to_csv(labeled(&a)),
            tracks_to_csv(labeled(&c)),
            "seed {seed}"
        );
        assert_ne!(a.truth.turns, c.truth.turns, "seed {seed}");
    }
    // Noise has its own random stream: changing it leaves the flight as it was.
    let quiet = simulate(&SimConfig {
        noise_m: 0.0,
        ..short(TopologySpec::Mesh, 9, 11)
    })
    .unwrap();
    assert_eq!(quiet.truth, a.truth);
    assert_eq!(quiet.truth_tracks, a.truth_tracks);
}

#[test]
fn a_topology_change_switches_graphs_at_the_given_time() {
    let cfg = SimConfig {
        duration_s: 160.0,
        change: Some(TopologyChange {
            at_s: 80.0,
            to: TopologySpec::Mesh,
        }),
        ..short(TopologySpec::Ring, 9, 21)
    };
    let run = simulate(&cfg).unwrap();
    let seg = &run.truth.segments;
    assert_eq!(seg.len(), 2);
    assert_eq!(
        (seg[0].topology, seg[1].topology),
        (Topology::Ring, Topology::Mesh)
    );
    assert_eq!(
        (seg[0].end_s, seg[1].start_s, seg[1].end_s),
        (80.0, 80.0, 160.0)
    );
    assert_eq!(run.truth.topology, Topology::Ring);
    assert_eq!(run.truth.edges, seg[0].edges);
    let (ring, mesh) = (seg[0].edges.clone(), seg[1].edges.clone());
    check_cascades(&run, &cfg, |start| {
        if start >= 80.0 {
            mesh.clone()
        } else {
            ring.clone()
        }
    });
    // After the change some parent links exist only in the mesh.
    let ring_links = undirected(&ring);
    let new_links = run
        .truth
        .turns
        .iter()
        .filter(|t| t.t > 90.0)
        .filter_map(|t| {
            t.parent
                .as_ref()
                .map(|p| Edge::new(p.clone(), t.drone.clone()).undirected())
        })
        .filter(|l| !ring_links.contains(l))
        .count();
    assert!(new_links > 0);
}

#[test]
fn a_users_edge_list_is_flown_with_its_labels() {
    let edges = vec![
        Edge::new("hub", "a"),
        Edge::new("hub", "b"),
        Edge::new("a", "c"),
        Edge::new("b", "d"),
        Edge::new("c", "d"),
    ];
    let cfg = short(TopologySpec::Edges(edges.clone()), 5, 1);
    let run = simulate(&cfg).unwrap();
    assert_eq!(run.truth.topology, Topology::Ring);
    assert_eq!(run.truth.drones, ["a", "b", "c", "d", "hub"]);
    assert_eq!(undirected(&run.truth.edges), undirected(&edges));
    check_cascades(&run, &cfg, |_| edges.clone());
    let wrong = short(TopologySpec::Edges(edges), 7, 1);
    assert!(matches!(simulate(&wrong), Err(SimError::Topology { .. })));
}

#[test]
fn manoeuvres_show_as_major_turns_and_minor_turns_do_not() {
    // The heading change over ±2 s around each truth turn, from the noise-free positions.
    let cfg = SimConfig {
        duration_s: 300.0,
        ..short(TopologySpec::Mesh, 9, 7)
    };
    let run = simulate(&cfg).unwrap();
    let heading = |id: &str, t0: f64, t1: f64| {
        let track = run.truth_tracks.get(id).unwrap();
        let at = |t: f64| track.points[((t * 10.0).round() as usize).min(track.points.len() - 1)];
        let (a, b) = (at(t0), at(t1));
        (b.y - a.y).atan2(b.x - a.x)
    };
    let change = |id: &str, t: f64| {
        let d = heading(id, t + 0.8, t + 2.5) - heading(id, t - 2.0, t - 0.2);
        (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
    };
    let turns = &run.truth.turns;
    let in_band = turns
        .iter()
        .filter(|t| (60.0..=130.0).contains(&change(&t.drone, t.t).to_degrees().abs()))
        .count();
    assert!(
        in_band as f64 >= 0.9 * turns.len() as f64,
        "{in_band} of {} in the 60-130 band",
        turns.len()
    );
    // Away from manoeuvres (4 s clear of any turn of that drone), headings change little.
    let mut quiet_major = 0;
    let mut quiet = 0;
    for id in &run.truth.drones {
        let mine: Vec<f64> = turns
            .iter()
            .filter(|t| &t.drone == id)
            .map(|t| t.t)
            .collect();
        let mut t = 5.0;
        while t < 295.0 {
            if mine.iter().all(|m| (m - t).abs() > 4.0) {
                quiet += 1;
                if change(id, t).to_degrees().abs() >= 60.0 {
                    quiet_major += 1;
                }
            }
            t += 1.0;
        }
    }
    assert!(quiet > 300, "{quiet} quiet instants");
    assert!(
        (quiet_major as f64) < 0.01 * quiet as f64,
        "{quiet_major} of {quiet} quiet instants look like major turns"
    );
}

#[test]
fn settings_out_of_range_are_refused_by_name() {
    let bad = |cfg: SimConfig, field: &str| match simulate(&cfg) {
        Err(SimError::OutOfRange { field: f, .. }) => assert_eq!(f, field),
        other => panic!("expected {field} refused, got {other:?}"),
    };
    bad(
        SimConfig {
            drones: 2,
            ..SimConfig::default()
        },
        "drones",
    );
    bad(
        SimConfig {
            delay: DelaySpec::uniform(0.5, 0.6),
            ..SimConfig::default()
        },
        "delay.jitter_s",
    );
    bad(
        SimConfig {
            duration_s: f64::NAN,
            ..SimConfig::default()
        },
        "duration_s",
    );
    bad(
        SimConfig {
            occlusion: 1.5,
            ..SimConfig::default()
        },
        "occlusion",
    );
    bad(
        SimConfig {
            turn_max_deg: 50.0,
            ..SimConfig::default()
        },
        "turn_max_deg",
    );
    bad(
        SimConfig {
            change: Some(TopologyChange {
                at_s: 400.0,
                to: TopologySpec::Mesh,
            }),
            ..SimConfig::default()
        },
        "change.at_s",
    );
    let err = simulate(&SimConfig {
        drones: 5,
        topology: TopologySpec::Tree,
        ..SimConfig::default()
    })
    .unwrap_err();
    assert!(err.to_string().contains("at least 6 drones"), "{err}");
}
