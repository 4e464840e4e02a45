//! The analysis end to end on simulated swarms with ground truth.

use std::collections::BTreeMap;
use std::sync::atomic::AtomicBool;

use swarmtopo_pipeline::evaluate::{Evaluation, evaluate};
use swarmtopo_pipeline::{
    AnalysisError, Params, Report, Topology, Track, TrackInput, TrackPoint, Tracks, analyze,
};
use swarmtopo_sim::{
    DelaySpec, FormationSpec, InitiatorSpec, SimConfig, SimRun, TopologyChange, TopologySpec,
    simulate,
};

/// A 200 s flight sampled at 10 Hz: short enough for a fast test, long enough for about 14
/// manoeuvres.
fn flight(topology: TopologySpec, drones: usize, seed: u64) -> SimConfig {
    SimConfig {
        topology,
        drones,
        seed,
        duration_s: 200.0,
        rate_hz: 10.0,
        ..SimConfig::default()
    }
}

fn tracks(run: &SimRun) -> &Tracks {
    match &run.observed {
        TrackInput::Labeled(t) => t,
        TrackInput::Unlabeled(_) => panic!("labeled output expected"),
    }
}

fn report(t: &Tracks) -> Report {
    analyze(
        t,
        &Params::default(),
        &mut |_, _| {},
        &AtomicBool::new(false),
    )
    .expect("analysis")
}

fn check(cfg: &SimConfig) -> (Report, Evaluation) {
    let run = simulate(cfg).unwrap();
    let r = report(tracks(&run));
    let ev = evaluate(&r.findings(), &run.truth, 0.0, cfg.duration_s);
    (r, ev)
}

#[test]
fn every_topology_gets_the_right_verdict_and_links() {
    for spec in TopologySpec::GENERATED {
        let cfg = flight(spec.clone(), 9, 1);
        let (r, ev) = check(&cfg);
        assert!(
            ev.verdict_correct,
            "{spec:?}: verdict {} ({:?})",
            r.verdict.topology, r.verdict.scores
        );
        assert!(ev.edges.f1 >= 0.9, "{spec:?}: edge F1 {:.2}", ev.edges.f1);
        assert!(
            ev.turns.precision >= 0.95 && ev.turns.recall >= 0.9,
            "{spec:?}: turns {:?}",
            ev.turns
        );
        assert_eq!(
            r.segments.len(),
            1,
            "{spec:?}: a steady flight is one segment"
        );
    }
}

#[test]
fn the_papers_star_shows_its_role_pattern() {
    let (r, ev) = check(&flight(TopologySpec::StarArms, 9, 2));
    assert!(ev.verdict_correct);
    assert_eq!(r.pattern.signature, [1, 4, 4]);
    assert!(r.pattern.share >= 0.7, "share {}", r.pattern.share);
    let central: Vec<&String> = r
        .roles
        .iter()
        .filter(|(_, role)| *role == "central")
        .map(|(d, _)| d)
        .collect();
    assert_eq!(central.len(), 1);
    assert_eq!(
        r.graph.metrics.most_critical.as_ref().map(|m| &m.0),
        central.first().copied()
    );
}

#[test]
fn a_large_star_is_a_star() {
    // 25 followers turning within ±0.3 s of each other: the follower–follower lags must not
    // capture the delay estimate.
    let (r, ev) = check(&flight(TopologySpec::Star, 26, 3));
    assert_eq!(r.verdict.topology, Topology::Star, "{:?}", r.verdict.scores);
    assert!(ev.edges.f1 >= 0.95, "F1 {}", ev.edges.f1);
    assert!((r.delay.mean_s - 1.0).abs() < 0.15, "delay {:?}", r.delay);
}

#[test]
fn occluded_turns_do_not_create_false_cycles() {
    for (spec, seed) in [
        (TopologySpec::Star, 4),
        (TopologySpec::Ring, 5),
        (TopologySpec::Line, 6),
    ] {
        let cfg = SimConfig {
            occlusion: 0.3,
            ..flight(spec.clone(), 9, seed)
        };
        let (r, ev) = check(&cfg);
        assert!(
            ev.verdict_correct,
            "{spec:?}: {} {:?}",
            r.verdict.topology, r.verdict.scores
        );
        assert!(
            r.turns.iter().any(|t| t.hidden_between.is_some()),
            "hidden turns are reported"
        );
    }
}

#[test]
fn the_delay_is_learned_not_assumed() {
    for d in [0.3, 2.0] {
        let cfg = SimConfig {
            delay: DelaySpec::uniform(d, 0.3 * d),
            duration_s: 300.0,
            ..flight(TopologySpec::Tree, 9, 7)
        };
        let (r, ev) = check(&cfg);
        assert!(
            (r.delay.mean_s - d).abs() < 0.2 * d + 0.1,
            "delay {d}: {:?}",
            r.delay
        );
        assert!(ev.verdict_correct, "delay {d}: {}", r.verdict.topology);
    }
}

#[test]
fn a_single_initiator_is_reported_as_a_limit_of_what_can_be_seen() {
    let cfg = SimConfig {
        initiator: InitiatorSpec::Central,
        delay: DelaySpec::uniform(1.0, 0.0),
        ..flight(TopologySpec::Mesh, 9, 8)
    };
    let (r, _) = check(&cfg);
    assert!(!r.notes.is_empty(), "a note says what cannot be seen");
    if r.verdict.topology != Topology::Mesh {
        assert!(
            r.verdict.confidence <= 0.9,
            "not confidently wrong: {:?}",
            r.verdict
        );
    }
    // A star led from its hub: any two followers could share a link that never carries, so
    // the star is doubted and the report says why.
    let (r, _) = check(&flight(TopologySpec::Star, 9, 5));
    assert_eq!(r.verdict.topology, Topology::Star, "{:?}", r.verdict);
    assert!(
        r.notes.iter().any(|n| n.contains("cannot be seen")),
        "{:?}",
        r.notes
    );
    // Doubted by the calibrated share of such verdicts that are right (0.9).
    assert!(r.verdict.confidence <= 0.9 + 1e-9, "{:?}", r.verdict);
}

#[test]
fn a_change_of_topology_is_found_and_steady_flights_are_not_split() {
    let cfg = SimConfig {
        duration_s: 400.0,
        change: Some(TopologyChange {
            at_s: 200.0,
            to: TopologySpec::Mesh,
        }),
        ..flight(TopologySpec::Ring, 9, 9)
    };
    let (r, ev) = check(&cfg);
    assert_eq!(r.segments.len(), 2, "{:?}", r.segments);
    assert_eq!(
        (r.segments[0].topology, r.segments[1].topology),
        (Topology::Ring, Topology::Mesh)
    );
    assert!(
        (r.segments[0].end_s - 200.0).abs() < 20.0,
        "change found at {}",
        r.segments[0].end_s
    );
    assert!(ev.segments.unwrap().agreement > 0.85);
    for seed in 10..13 {
        let (r, _) = check(&SimConfig {
            duration_s: 400.0,
            ..flight(TopologySpec::Mesh, 9, seed)
        });
        assert_eq!(r.segments.len(), 1, "seed {seed}: {:?}", r.segments);
    }
}

/// Applies `f` to every point of a copy of the tracks.
fn transformed(
    t: &Tracks,
    f: impl Fn(&TrackPoint) -> TrackPoint,
    relabel: impl Fn(&str) -> String,
) -> Tracks {
    let mut tracks: Vec<Track> = t
        .tracks
        .iter()
        .map(|tr| Track {
            id: relabel(&tr.id),
            points: tr.points.iter().map(&f).collect(),
        })
        .collect();
    tracks.sort_by(|a, b| swarmtopo_pipeline::topology::cmp_labels(&a.id, &b.id));
    Tracks { tracks }
}

fn undirected(r: &Report, map: &dyn Fn(&str) -> String) -> Vec<(String, String)> {
    let mut v: Vec<(String, String)> = r
        .graph
        .edges
        .iter()
        .map(|e| swarmtopo_pipeline::Edge::new(map(&e.source), map(&e.target)).undirected())
        .collect();
    v.sort();
    v
}

mod invariance {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig { cases: 4, ..ProptestConfig::default() })]

        #[test]
        fn rotating_translating_relabeling_and_shifting_time_change_nothing(
            angle in 0.0f64..std::f64::consts::TAU,
            dx in -100.0f64..100.0,
            dy in -100.0f64..100.0,
            dt in -1000.0f64..1000.0,
            offset in 1u32..50,
            which in 0usize..6,
        ) {
            let run = simulate(&flight(TopologySpec::GENERATED[which].clone(), 9, 20)).unwrap();
            let base = report(tracks(&run));
            let (c, s) = (angle.cos(), angle.sin());
            let relabel = |id: &str| format!("d{}", id.parse::<u32>().unwrap() + offset);
            let moved = transformed(
                tracks(&run),
                |p| TrackPoint { t: p.t + dt, x: c * p.x - s * p.y + dx, y: s * p.x + c * p.y + dy, z: p.z },
                relabel,
            );
            let r = report(&moved);
            prop_assert_eq!(r.verdict.topology, base.verdict.topology);
            prop_assert_eq!(undirected(&r, &|d: &str| d.to_string()), undirected(&base, &|d: &str| relabel(d)));
        }
    }
}

#[test]
fn degenerate_input_gives_unknown_or_a_clear_error() {
    let empty = Tracks { tracks: vec![] };
    assert_eq!(
        analyze(
            &empty,
            &Params::default(),
            &mut |_, _| {},
            &AtomicBool::new(false)
        )
        .unwrap_err(),
        AnalysisError::NoDrones
    );
    // One drone, turning.
    let run = simulate(&flight(TopologySpec::Ring, 9, 30)).unwrap();
    let one = Tracks {
        tracks: vec![tracks(&run).tracks[0].clone()],
    };
    let r = report(&one);
    assert_eq!(r.verdict.topology, Topology::Unknown);
    assert!(!r.turns.is_empty());
    // Drones that never turn: straight lines, and hovering in place.
    let straight = |k: usize, hover: bool| Track {
        id: k.to_string(),
        points: (0..2000)
            .map(|i| {
                let t = i as f64 * 0.1;
                let x = if hover {
                    0.002 * ((i * 7 + k) % 5) as f64
                } else {
                    0.5 * t
                };
                TrackPoint {
                    t,
                    x,
                    y: k as f64,
                    z: 1.0,
                }
            })
            .collect(),
    };
    for hover in [false, true] {
        let r = report(&Tracks {
            tracks: (1..=6).map(|k| straight(k, hover)).collect(),
        });
        assert_eq!(r.verdict.topology, Topology::Unknown, "hover {hover}");
        assert!(r.turns.is_empty(), "hover {hover}");
        assert!(r.graph.edges.is_empty());
    }
    // Everybody turning at once, or hops shorter than turn times resolve: no order, no graph
    // to read, and no template likelier than another (the graph read from noise is full of
    // links, a mesh, and must not say so).
    for (delay, topology, seed) in [
        (0.001, TopologySpec::Ring, 31),
        (0.02, TopologySpec::Star, 32),
        (0.02, TopologySpec::Line, 33),
    ] {
        let cfg = SimConfig {
            delay: DelaySpec::uniform(delay, 0.3 * delay),
            ..flight(topology, 9, seed)
        };
        let (r, _) = check(&cfg);
        assert_eq!(
            r.verdict.topology,
            Topology::Unknown,
            "{delay}: {:?}",
            r.verdict
        );
        assert_eq!(r.verdict.scores.len(), 5, "{:?}", r.verdict);
        for (t, s) in &r.verdict.scores {
            assert!((s - 0.2).abs() < 1e-9, "{delay}: {t} {s}");
        }
        assert!(
            r.notes
                .iter()
                .any(|n| n.contains("who turned first is noise")),
            "{delay}: {:?}",
            r.notes
        );
    }
}

#[test]
fn a_ring_led_from_one_drone_closes_and_a_line_led_from_its_end_does_not() {
    // With one leader the ring's closing link never carries a manoeuvre first: it is inferred
    // from the chain's ends turning together, and said so.
    for seed in [3, 4] {
        let cfg = SimConfig {
            initiator: InitiatorSpec::Central,
            ..flight(TopologySpec::Ring, 9, seed)
        };
        let (r, ev) = check(&cfg);
        assert_eq!(r.verdict.topology, Topology::Ring, "{:?}", r.verdict);
        assert!(ev.edges.f1 >= 0.95, "{:?}", ev.edges);
        let closing: Vec<_> = r
            .graph
            .edges
            .iter()
            .filter(|e| e.basis.starts_with("inferred: ring closure"))
            .collect();
        assert_eq!(closing.len(), 1, "{:?}", r.graph.edges);
        assert_eq!(closing[0].support, 0);
        assert!(
            r.notes.iter().any(|n| n.contains("closing link")),
            "{:?}",
            r.notes
        );
        // Every other link carried manoeuvres first, and says how many.
        for e in r.graph.edges.iter().filter(|e| e.basis == "carried") {
            assert!(e.support > 0, "{e:?}");
        }
    }
    // A line led from one end: the ends turn eight hops apart, so a closing link is contradicted.
    let run = simulate(&flight(TopologySpec::Line, 9, 5)).unwrap();
    let end = {
        let mut degree: BTreeMap<&str, usize> = BTreeMap::new();
        for e in &run.truth.edges {
            *degree.entry(e.0.as_str()).or_default() += 1;
            *degree.entry(e.1.as_str()).or_default() += 1;
        }
        degree
            .into_iter()
            .find(|(_, d)| *d == 1)
            .unwrap()
            .0
            .to_string()
    };
    let cfg = SimConfig {
        initiator: InitiatorSpec::Fixed(end),
        ..flight(TopologySpec::Line, 9, 5)
    };
    let (r, _) = check(&cfg);
    assert_eq!(r.verdict.topology, Topology::Line, "{:?}", r.verdict);
    assert!(r.graph.edges.iter().all(|e| e.basis == "carried"));
    // Every drone is a hop further from the leader than the one before: a link between any two
    // would have carried manoeuvres first, so none can be hiding and the line is not doubted.
    let hiding = |r: &Report| r.notes.iter().any(|n| n.contains("cannot be seen"));
    assert!(!hiding(&r), "{:?}", r.notes);
    assert!(r.verdict.confidence > 0.9, "{:?}", r.verdict);
}

#[test]
fn the_report_says_why_and_where_its_figures_come_from() {
    // No turns at all: unknown, with the reason; the delay is the prior, not a measurement.
    let straight = |k: usize| Track {
        id: k.to_string(),
        points: (0..1200)
            .map(|i| TrackPoint {
                t: i as f64 * 0.1,
                x: 0.5 * i as f64 * 0.1,
                y: k as f64,
                z: 1.0,
            })
            .collect(),
    };
    let r = report(&Tracks {
        tracks: (1..=5).map(straight).collect(),
    });
    assert_eq!(r.verdict.topology, Topology::Unknown);
    assert!(
        r.notes
            .iter()
            .any(|n| n.contains("no drone made a major turn")),
        "{:?}",
        r.notes
    );
    assert_eq!(r.delay.source, "prior");
    assert!(r.graph.edges.is_empty());
    // A measured flight: the delay is measured, and no link is without support or basis.
    let (r, _) = check(&flight(TopologySpec::Star, 9, 6));
    assert_eq!(r.delay.source, "measured");
    for e in &r.graph.edges {
        assert!(e.support > 0 || e.basis.starts_with("inferred"), "{e:?}");
    }
    assert!(
        !r.notes.iter().any(|n| n.contains("heading correlation")),
        "{:?}",
        r.notes
    );
    // Two drones, b turning 90° one second after a, every 12 s: a chain of two.
    let turning = |id: &str, lag: f64| {
        let (mut x, mut y) = (0.0, f64::from(u8::from(id == "b")));
        let points = (0..2400)
            .map(|i| {
                let t = i as f64 * 0.1;
                let turns = ((t - 10.0 - lag) / 12.0).floor().max(-1.0) + 1.0;
                let h = turns * std::f64::consts::FRAC_PI_2;
                x += 0.05 * h.cos();
                y += 0.05 * h.sin();
                TrackPoint { t, x, y, z: 1.0 }
            })
            .collect();
        Track {
            id: id.to_string(),
            points,
        }
    };
    let r = report(&Tracks {
        tracks: vec![turning("a", 0.0), turning("b", 1.0)],
    });
    assert_eq!(
        r.verdict.topology,
        Topology::Line,
        "{:?} {:?}",
        r.verdict,
        r.notes
    );
    assert_eq!(r.graph.edges.len(), 1);
    assert_eq!(
        (
            r.graph.edges[0].source.as_str(),
            r.graph.edges[0].target.as_str()
        ),
        ("a", "b")
    );
}

#[test]
fn an_analysis_over_its_budget_is_refused_before_it_starts() {
    let run = simulate(&flight(TopologySpec::Star, 6, 41)).unwrap();
    let t = tracks(&run);
    let go = |params: &Params| analyze(t, params, &mut |_, _| {}, &AtomicBool::new(false));
    // 6 drones × 200 s at 1 kHz: 1.2 million samples, over a 64 MiB budget.
    let mut p = Params::default();
    p.set("resample_hz", "1000").unwrap();
    p.memory_budget_bytes = 64 << 20;
    match go(&p) {
        Err(AnalysisError::OverBudget(m)) => assert!(m.contains("resample_hz"), "{m}"),
        other => panic!("{other:?}"),
    }
    // The widest smoothing at a fine grid: over the compute budget, the windows named.
    let mut p = Params::default();
    p.apply(["resample_hz=1000", "smooth_ma_s=10", "smooth_cc_s=10"])
        .unwrap();
    p.work_budget_ops = 1_000_000_000;
    match go(&p) {
        Err(AnalysisError::OverBudget(m)) => assert!(m.contains("smooth_ma_s"), "{m}"),
        other => panic!("{other:?}"),
    }
    // Windows wider than a short track average the whole track instead of allocating kernels
    // of their own width: the analysis runs.
    let short = Tracks {
        tracks: t
            .tracks
            .iter()
            .map(|tr| Track {
                id: tr.id.clone(),
                points: tr.points.iter().take(30).copied().collect(),
            })
            .collect(),
    };
    let mut p = Params::default();
    p.apply(["smooth_ma_s=10", "smooth_cc_s=10"]).unwrap();
    let r = analyze(&short, &p, &mut |_, _| {}, &AtomicBool::new(false)).unwrap();
    assert_eq!(r.input.drones, 6);
}

#[test]
fn progress_is_reported_and_cancel_stops_between_stages() {
    let run = simulate(&flight(TopologySpec::Line, 6, 40)).unwrap();
    let mut seen: Vec<&'static str> = Vec::new();
    analyze(
        tracks(&run),
        &Params::default(),
        &mut |s, f| {
            assert!((0.0..1.0).contains(&f));
            seen.push(s.name());
        },
        &AtomicBool::new(false),
    )
    .unwrap();
    assert_eq!(
        seen,
        [
            "resample", "smooth", "turns", "episodes", "graph", "classify", "segments"
        ]
    );
    let cancel = AtomicBool::new(false);
    let err = analyze(
        tracks(&run),
        &Params::default(),
        &mut |s, _| {
            if s.name() == "turns" {
                cancel.store(true, std::sync::atomic::Ordering::Relaxed);
            }
        },
        &cancel,
    )
    .unwrap_err();
    assert_eq!(err, AnalysisError::Cancelled("episodes"));
}

#[test]
fn cancel_stops_the_work_inside_a_stage() {
    // Raised as a stage starts, the flag is first seen inside that stage's loops (smoothing, the
    // graph's EM, the link search, the segment splits), not at the next stage boundary.
    let run = simulate(&flight(TopologySpec::Ring, 6, 42)).unwrap();
    for stage in ["smooth", "graph", "segments"] {
        let cancel = AtomicBool::new(false);
        let err = analyze(
            tracks(&run),
            &Params::default(),
            &mut |s, _| {
                if s.name() == stage {
                    cancel.store(true, std::sync::atomic::Ordering::Relaxed);
                }
            },
            &cancel,
        )
        .unwrap_err();
        assert_eq!(err, AnalysisError::Cancelled(stage));
    }
}

#[test]
fn the_smoothings_boundary_counts_against_the_compute_budget() {
    // One drone, 200 s: at 1 kHz with 2 s windows the grid is small, but each of the 8000 last
    // points of the segment's two ends is smoothed by a filter of its own, about 7·10¹⁰ steps
    // (minutes): refused before it starts, and also when gaps split the track into segments.
    let track = |gap_every: Option<usize>| Tracks {
        tracks: vec![Track {
            id: "a".into(),
            points: (0..2000)
                .filter(|k| gap_every.is_none_or(|g| k % g >= 10))
                .map(|k| {
                    let t = k as f64 / 10.0;
                    TrackPoint {
                        t,
                        x: 10.0 * (t / 10.0).cos(),
                        y: 10.0 * (t / 10.0).sin(),
                        z: 5.0,
                    }
                })
                .collect(),
        }],
    };
    let mut p = Params::default();
    p.apply(["resample_hz=1000", "smooth_ma_s=2", "smooth_cc_s=2"])
        .unwrap();
    let go = |t: &Tracks, p: &Params| analyze(t, p, &mut |_, _| {}, &AtomicBool::new(false));
    match go(&track(None), &p) {
        Err(AnalysisError::OverBudget(m)) => assert!(m.contains("smooth_ma_s = 2"), "{m}"),
        other => panic!("{other:?}"),
    }
    // 4 s windows and a 1 s gap every 40 s: a segment per 40 s, each with two boundaries.
    let mut p = Params::default();
    p.apply([
        "resample_hz=100",
        "smooth_ma_s=4",
        "smooth_cc_s=4",
        "max_gap_s=0.5",
    ])
    .unwrap();
    let est = swarmtopo_pipeline::analysis::cost_of(&track(Some(400)), &p);
    assert!(est.operations < p.work_budget_ops as f64, "{est:?}");
    p.work_budget_ops = (2.0 * est.operations) as u64;
    match go(&track(Some(400)), &p) {
        Err(AnalysisError::OverBudget(m)) => assert!(m.contains("smooth_cc_s = 4"), "{m}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn the_report_has_the_contracts_shape() {
    let (r, _) = check(&flight(TopologySpec::Star, 9, 41));
    let json: serde_json::Value = serde_json::from_str(&r.to_json()).unwrap();
    assert_eq!(json["schema"], "swarmtopo.report/v1");
    for key in [
        "input",
        "turns",
        "graph",
        "verdict",
        "pattern",
        "roles",
        "segments",
        "evaluation",
    ] {
        assert!(json.get(key).is_some(), "{key}");
    }
    assert_eq!(json["input"]["kind"], "tracks");
    assert_eq!(json["input"]["drones"], 9);
    let turn = &json["turns"][0];
    for key in ["drone", "t", "x", "y", "z", "angle_deg"] {
        assert!(turn.get(key).is_some(), "turn {key}");
    }
    let edge = &json["graph"]["edges"][0];
    for key in ["source", "target", "weight", "support", "lag_s"] {
        assert!(edge.get(key).is_some(), "edge {key}");
    }
    for key in ["density", "clustering", "degree"] {
        assert!(json["graph"]["metrics"].get(key).is_some(), "metric {key}");
    }
    let scores: BTreeMap<String, f64> =
        serde_json::from_value(json["verdict"]["scores"].clone()).unwrap();
    assert_eq!(
        scores.keys().cloned().collect::<Vec<_>>(),
        ["line", "mesh", "ring", "star", "tree"]
    );
    assert!(json["pattern"]["signature"].is_array());
    assert!(json["segments"][0]["start_s"].is_number());
}

#[test]
fn with_few_manoeuvres_heading_correlation_adds_the_links() {
    // One manoeuvre down a chain of six: a single cascade is too little support for any link.
    let cfg = SimConfig {
        duration_s: 18.0,
        interval_min_s: 10.0,
        interval_max_s: 10.0,
        delay: DelaySpec::uniform(1.0, 0.2),
        ..flight(TopologySpec::Line, 6, 50)
    };
    let run = simulate(&cfg).unwrap();
    let episodes = run.truth.episode_count();
    assert_eq!(episodes, 1);
    let r = report(tracks(&run));
    assert!(
        r.notes.iter().any(|n| n.contains("heading correlation")),
        "{:?}",
        r.notes
    );
    assert!(
        !r.graph.edges.is_empty() && r.graph.edges.iter().all(|e| e.support == 0),
        "links from the correlation: {:?}",
        r.graph.edges
    );
    let ev = evaluate(&r.findings(), &run.truth, 0.0, cfg.duration_s);
    assert!(ev.edges.recall >= 0.6, "links {:?}", ev.edges);
    // Leaders come first along the chain, as the truth's parents.
    let parents: BTreeMap<&str, &str> = run
        .truth
        .turns
        .iter()
        .filter_map(|t| Some((t.drone.as_str(), t.parent.as_deref()?)))
        .collect();
    let right = r
        .graph
        .edges
        .iter()
        .filter(|e| parents.get(e.target.as_str()) == Some(&e.source.as_str()))
        .count();
    assert!(
        right * 10 >= r.graph.edges.len() * 6,
        "{right} of {} point the truth's way",
        r.graph.edges.len()
    );
    assert_eq!(
        r.verdict.topology,
        Topology::Unknown,
        "one manoeuvre is not enough for a verdict"
    );
}

#[test]
fn unlabeled_detections_are_tracked_with_few_identity_switches() {
    use swarmtopo_pipeline::evaluate::score_tracking;
    use swarmtopo_pipeline::track::tracks_from_detections;
    for (spec, occlusion, seed) in [(TopologySpec::Mesh, 0.0, 60), (TopologySpec::Star, 0.3, 61)] {
        let cfg = SimConfig {
            unlabeled: true,
            occlusion,
            ..flight(spec.clone(), 9, seed)
        };
        let run = simulate(&cfg).unwrap();
        let TrackInput::Unlabeled(d) = &run.observed else {
            panic!("unlabeled output expected")
        };
        let tracked = tracks_from_detections(d, &Params::default());
        let score = score_tracking(&tracked, &run.truth_tracks, 0.5);
        assert!(score.rmse_m < 0.03, "{spec:?}: {score:?}");
        // Each reappearance after a hidden interval is a chance to pick up the wrong drone.
        let reappearances = run.truth.occlusions.len();
        assert!(
            score.id_switches <= 3 + reappearances * 3 / 5,
            "{spec:?}: {score:?}, {reappearances} reappearances"
        );
        if occlusion == 0.0 {
            assert_eq!(tracked.tracks.len(), 9);
            assert!(score.mota > 0.97, "{score:?}");
        }
        if occlusion > 0.0 {
            // Drones hidden for seconds come back as new tracklets, joined to their own.
            assert!(score.idf1 > 0.9, "{score:?}");
            assert!(
                tracked.tracks.len() <= 11,
                "{} tracks",
                tracked.tracks.len()
            );
        }
        // The same flight with its ids: tracking must not change what the analysis finds.
        let labeled = simulate(&SimConfig {
            unlabeled: false,
            ..cfg.clone()
        })
        .unwrap();
        let with_ids = report(tracks(&labeled));
        let r = report(&tracked);
        assert_eq!(r.verdict.topology, with_ids.verdict.topology, "{spec:?}");
        let mapped = evaluate(
            &r.findings(),
            &relabeled_truth(&run, &tracked),
            0.0,
            cfg.duration_s,
        );
        let direct = evaluate(&with_ids.findings(), &run.truth, 0.0, cfg.duration_s);
        assert!(
            mapped.edges.f1 >= direct.edges.f1 - 0.1,
            "{spec:?}: {:?} vs {:?}",
            mapped.edges,
            direct.edges
        );
    }
}

/// The truth with its drone labels replaced by the labels of the tracks that follow them most.
fn relabeled_truth(run: &SimRun, tracked: &Tracks) -> swarmtopo_pipeline::Truth {
    let mut votes: BTreeMap<(String, String), usize> = BTreeMap::new();
    for tr in &tracked.tracks {
        for p in &tr.points {
            let nearest = run
                .truth_tracks
                .tracks
                .iter()
                .min_by(|a, b| {
                    let d = |t: &Track| {
                        t.points
                            .iter()
                            .find(|q| (q.t - p.t).abs() < 1e-6)
                            .map_or(f64::INFINITY, |q| (q.x - p.x).hypot(q.y - p.y))
                    };
                    d(a).total_cmp(&d(b))
                })
                .unwrap();
            *votes
                .entry((nearest.id.clone(), tr.id.clone()))
                .or_default() += 1;
        }
    }
    let mut map: BTreeMap<String, (usize, String)> = BTreeMap::new();
    for ((truth, track), n) in votes {
        if map.get(&truth).is_none_or(|(m, _)| n > *m) {
            map.insert(truth, (n, track));
        }
    }
    let rename = |d: &str| map.get(d).map_or(d.to_string(), |(_, t)| t.clone());
    let mut truth = run.truth.clone();
    for e in &mut truth.edges {
        *e = swarmtopo_pipeline::Edge::new(rename(&e.0), rename(&e.1));
    }
    truth
}

mod never_panics {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

        /// Whatever the tracks hold (few points, huge or tiny coordinates, irregular times,
        /// repeated positions), the analysis returns a report.
        #[test]
        fn arbitrary_tracks_give_a_report(
            drones in proptest::collection::vec(
                proptest::collection::vec((0.0f64..0.5, -1e6f64..1e6, -1e3f64..1e3, -1.0f64..1.0), 1..80),
                1..6,
            ),
            scale in prop_oneof![Just(1e-6), Just(1.0), Just(1e9)],
        ) {
            let tracks = Tracks {
                tracks: drones
                    .iter()
                    .enumerate()
                    .map(|(k, steps)| {
                        let mut t = 0.0;
                        Track {
                            id: k.to_string(),
                            points: steps
                                .iter()
                                .map(|&(dt, x, y, z)| {
                                    t += dt + 1e-3;
                                    TrackPoint { t, x: x * scale, y: y * scale, z }
                                })
                                .collect(),
                        }
                    })
                    .collect(),
            };
            let r = analyze(&tracks, &Params::default(), &mut |_, _| {}, &AtomicBool::new(false)).unwrap();
            prop_assert!(r.verdict.confidence.is_finite());
            prop_assert!(serde_json::from_str::<serde_json::Value>(&r.to_json()).is_ok());
        }
    }
}

#[test]
fn a_meshs_second_parents_the_attribution_starved_are_found_by_the_turns_they_explain() {
    // Led always from drone 1, a mesh whose drones two hops out hear from two or three drones
    // of the first hop: each is first in some manoeuvres, but the attribution's parent weights
    // hand most of them to one. Once the verdict is a mesh, the pairs whose link explains a
    // turn better than the drone's links do are put to the likelihood too.
    for seed in [6, 17] {
        assert_mesh_led_from_drone_1_found(seed, 0.85);
    }
}

/// A 9-drone mesh led always from drone 1 reads `mesh`, with no false link and at least
/// `min_recall` of its links.
fn assert_mesh_led_from_drone_1_found(seed: u64, min_recall: f64) {
    let cfg = SimConfig {
        initiator: InitiatorSpec::Fixed("1".into()),
        ..flight(TopologySpec::Mesh, 9, seed)
    };
    let (r, ev) = check(&cfg);
    assert_eq!(
        r.verdict.topology,
        Topology::Mesh,
        "seed {seed}: {:?}",
        r.verdict
    );
    assert!(ev.edges.precision >= 0.99, "seed {seed}: {:?}", ev.edges);
    assert!(ev.edges.recall >= min_recall, "seed {seed}: {:?}", ev.edges);
}

#[test]
fn with_one_leader_a_second_parent_the_attribution_gave_no_share_is_found_by_the_likelihood() {
    // Led always from drone 1, meshes whose first hop is two drones, both linked to most of the
    // second hop: each is first in some manoeuvres, yet the attribution hands one of them too
    // few of the turns to keep it, and the graph read as a tree with half the links. Every pair
    // of drones one hop apart is put to the likelihood, and kept at odds of 9:1 or more.
    for seed in [1, 4] {
        assert_mesh_led_from_drone_1_found(seed, 0.9);
    }
}

#[test]
fn a_drone_given_to_an_uncle_moves_to_the_parent_that_explains_it_as_well_and_flies_nearer() {
    // A hub-led star with arms, 30 % of the drones hidden at times: where an arm's middle drone
    // was hidden through its turns, the arm's tip went to another drone one hop from the hub.
    // Adding its true parent beside that uncle gives the tip two parents, which the survival
    // evidence refutes; removing the uncle first disconnects it. The search moves the link's
    // end instead (seed 9 reads a tree with the tip on the uncle without the move).
    for (seed, all_right) in [(3, true), (9, true), (14, false)] {
        let cfg = SimConfig {
            occlusion: 0.3,
            ..flight(TopologySpec::StarArms, 9, seed)
        };
        let (r, ev) = check(&cfg);
        assert!(ev.edges.recall >= 0.99, "seed {seed}: {:?}", ev.edges);
        if all_right {
            assert_eq!(r.verdict.topology, Topology::Star, "{:?}", r.verdict);
            assert!(ev.edges.precision >= 0.99, "seed {seed}: {:?}", ev.edges);
        }
    }
}

#[test]
fn a_parent_lost_behind_a_hidden_turn_is_won_back_where_the_likelihood_has_no_other_candidate() {
    // A star with arms in the hard conditions (12 drones, 0.3 s per hop ±30 %, 5 cm of noise,
    // 30 % of the drones hidden at times): hops this short against the turn times' spread give
    // the search no candidates beyond the attributed links, and the attribution, weighing the
    // hidden turns of drone 7 as intervals, gave its follower 11 to 7's sibling 9 (a tree at
    // 1.00, the true graph 22 nats likelier). The link moves its end back to 7.
    let cfg = SimConfig {
        topology: TopologySpec::StarArms,
        drones: 12,
        seed: 307,
        delay: DelaySpec::uniform(0.3, 0.09),
        noise_m: 0.05,
        occlusion: 0.3,
        initiator: InitiatorSpec::Random,
        ..SimConfig::default()
    };
    let (r, ev) = check(&cfg);
    assert_eq!(r.verdict.topology, Topology::Star, "{:?}", r.verdict);
    assert!(ev.edges.precision >= 0.99, "{:?}", ev.edges);
    assert!(ev.edges.recall >= 0.99, "{:?}", ev.edges);
}

#[test]
fn a_meshs_links_at_one_hop_from_a_fixed_leader_are_inferred_from_where_the_drones_fly() {
    // Led always from drone 1, a mesh's links between two drones the leader reaches at the same
    // hop never carry a manoeuvre first. Where links follow distance, the near ones are
    // inferred, each saying so; where they do not, none is; and few of them are false (each is
    // kept when likelier than not, so a false one now and then is what the weights promise).
    let run_of = |seed: u64, geometric: bool| {
        let cfg = SimConfig {
            initiator: InitiatorSpec::Fixed("1".into()),
            geometric,
            ..flight(TopologySpec::Mesh, 9, seed)
        };
        let run = simulate(&cfg).unwrap();
        let r = report(tracks(&run));
        let ev = evaluate(&r.findings(), &run.truth, 0.0, cfg.duration_s);
        let silent: Vec<_> = r
            .graph
            .edges
            .iter()
            .filter(|e| e.basis.starts_with("inferred: same hop from the leader"))
            .cloned()
            .collect();
        let linked = |a: &str, b: &str| {
            run.truth
                .edges
                .iter()
                .any(|e| (e.0 == a && e.1 == b) || (e.0 == b && e.1 == a))
        };
        for e in &silent {
            assert_eq!(e.support, 0, "{e:?}");
            assert!(e.weight >= 0.5, "{e:?}");
        }
        let false_links = silent
            .iter()
            .filter(|e| !linked(&e.source, &e.target))
            .count();
        (r, ev, silent.len(), false_links)
    };
    let (mut inferred, mut false_inferred) = (0, 0);
    for seed in [5, 8] {
        let (r, ev, silent, false_links) = run_of(seed, true);
        (inferred, false_inferred) = (inferred + silent, false_inferred + false_links);
        assert_eq!(r.verdict.topology, Topology::Mesh, "{:?}", r.verdict);
        assert!(silent >= 1, "seed {seed}: {silent} links inferred");
        assert!(ev.edges.f1 >= 0.9, "seed {seed}: {:?}", ev.edges);
        assert!(
            r.notes
                .iter()
                .any(|n| n.contains("at the same hop from drone 1")),
            "{:?}",
            r.notes
        );
    }
    // Dense meshes, whose drones two hops out often show a second parent: their pairs at one
    // hop are given that density as their prior, and every link is found.
    for seed in [3, 9, 13] {
        let (r, ev, silent, false_links) = run_of(seed, true);
        (inferred, false_inferred) = (inferred + silent, false_inferred + false_links);
        assert_eq!(r.verdict.topology, Topology::Mesh, "{:?}", r.verdict);
        assert!(silent >= 1, "seed {seed}: {silent} links inferred");
        assert!(ev.edges.f1 >= 0.99, "seed {seed}: {:?}", ev.edges);
    }
    eprintln!("{false_inferred} of {inferred} inferred links false");
    assert!(
        false_inferred <= 1 && inferred >= 10,
        "{false_inferred} of {inferred} false"
    );
    // Links dealt out regardless of formation slots: distance weighs little. (Not nothing: in
    // flight, linked drones still fly a little nearer than others, 1.2 m against 1.6 m on
    // average, so a near pair at one hop is now and then taken for a link.)
    let mut inferred = 0;
    for seed in [2, 5, 8] {
        let (r, _, silent, _) = run_of(seed, false);
        assert_eq!(r.verdict.topology, Topology::Mesh, "{:?}", r.verdict);
        inferred += silent;
    }
    assert!(inferred <= 2, "{inferred} links inferred");
    // A tree led from its root: its near siblings are not linked, and nothing is inferred.
    let cfg = SimConfig {
        initiator: InitiatorSpec::Central,
        ..flight(TopologySpec::Tree, 9, 3)
    };
    let (r, _) = check(&cfg);
    assert_eq!(r.verdict.topology, Topology::Tree, "{:?}", r.verdict);
    assert!(
        r.graph.edges.iter().all(|e| e.basis == "carried"),
        "{:?}",
        r.graph.edges
    );
}

/// The flight of `cfg`, analysed: a star, without a false link.
fn a_star_without_false_links(cfg: &SimConfig) -> Report {
    let (r, ev) = check(cfg);
    let seed = cfg.seed;
    assert_eq!(
        r.verdict.topology,
        Topology::Star,
        "seed {seed}: {:?}",
        r.verdict
    );
    assert!(ev.edges.precision >= 0.99, "seed {seed}: {:?}", ev.edges);
    r
}

#[test]
fn hops_that_vary_widely_are_learned_whole_and_a_star_stays_a_star() {
    // Per-hop delays anywhere in 0.4–1.6 s: the first hop after the hub is short, and a window
    // learned from it alone stops near 1 s, handing the late leaves to siblings (a mesh). The
    // wider start explains the flight better with fewer links, and is kept.
    for seed in [1, 3, 10, 11] {
        let r = a_star_without_false_links(&SimConfig {
            delay: DelaySpec::uniform(1.0, 0.6),
            ..flight(TopologySpec::Star, 9, seed)
        });
        assert!(r.delay.max_s >= 1.4, "seed {seed}: {:?}", r.delay);
    }
}

/// The ring flight the settling tests relabel: the run, its true tracks and the drones' ids.
fn settling_flight() -> (SimRun, Tracks, Vec<String>) {
    let run = simulate(&flight(TopologySpec::Ring, 9, 21)).unwrap();
    let truth = tracks(&run).clone();
    let ids = truth.tracks.iter().map(|t| t.id.clone()).collect();
    (run, truth, ids)
}

#[test]
fn a_pass_the_motion_decided_wrong_is_undone_by_the_manoeuvres_timing() {
    use swarmtopo_pipeline::analysis::settle_encounters;
    use swarmtopo_pipeline::cancel::Cancel;
    use swarmtopo_pipeline::track::exchange_after;
    let (run, truth, ids) = settling_flight();
    // Two drones the ring does not link: with their futures exchanged half way through, each
    // one's later manoeuvres follow the other's neighbours.
    let linked = |a: &str, b: &str| {
        run.truth
            .edges
            .iter()
            .any(|e| (e.0 == a && e.1 == b) || (e.0 == b && e.1 == a))
    };
    let (a, b) = ids
        .iter()
        .flat_map(|a| ids.iter().map(move |b| (a, b)))
        .find(|(a, b)| a != b && !linked(a, b))
        .map(|(a, b)| (a.clone(), b.clone()))
        .unwrap();
    let at = |against: f64| encounter(&a, &b, 100.0, against);
    let cancel = Cancel::NEVER;
    let params = Params::default();
    let mut swapped = truth.clone();
    exchange_after(&mut swapped, &a, &b, 100.0);
    assert_ne!(swapped, truth);

    // Motion that barely preferred the wrong way is overruled, and the drones are themselves again.
    let mut tracked = swapped.clone();
    let undone = settle_encounters(&mut tracked, &[at(1.0)], &params, cancel).unwrap();
    assert_eq!(undone, 1);
    assert_eq!(tracked, truth);

    // The right way is kept.
    let mut tracked = truth.clone();
    let undone = settle_encounters(&mut tracked, &[at(1.0)], &params, cancel).unwrap();
    assert_eq!(undone, 0);
    assert_eq!(tracked, truth);

    // Motion that was sure is not overruled by timing.
    let mut tracked = swapped.clone();
    let undone = settle_encounters(&mut tracked, &[at(1e6)], &params, cancel).unwrap();
    assert_eq!(undone, 0);
    assert_eq!(tracked, swapped);
}

/// An open encounter of tracks `a` and `b` at `t`, the motion's log odds `against` undoing it.
fn encounter(a: &str, b: &str, t: f64, against: f64) -> swarmtopo_pipeline::track::Encounter {
    swarmtopo_pipeline::track::Encounter {
        a: a.to_string(),
        b: b.to_string(),
        t,
        against,
    }
}

/// How much the timing favours undoing the open encounter `e` alone in `tracks`: the motion's
/// odds at which settling it turns from undoing to keeping (halved down to a hundredth of a
/// nat; 0 where the timing does not favour it at all).
fn timing_gain(tracks: &Tracks, e: &swarmtopo_pipeline::track::Encounter, params: &Params) -> f64 {
    use swarmtopo_pipeline::analysis::settle_encounters;
    use swarmtopo_pipeline::cancel::Cancel;
    let (mut lo, mut hi) = (0.0f64, 1000.0f64);
    while hi - lo > 0.01 {
        let mid = 0.5 * (lo + hi);
        let mut t = tracks.clone();
        let probe = swarmtopo_pipeline::track::Encounter {
            against: mid,
            ..e.clone()
        };
        if settle_encounters(&mut t, &[probe], params, Cancel::NEVER).unwrap() == 1 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

#[test]
fn a_pass_undone_in_place_of_the_same_pairs_later_one_is_moved_to_it() {
    use swarmtopo_pipeline::analysis::settle_encounters;
    use swarmtopo_pipeline::cancel::Cancel;
    use swarmtopo_pipeline::track::exchange_after;
    let (_run, truth, ids) = settling_flight();
    let cancel = Cancel::NEVER;
    let params = Params::default();
    let at = encounter;
    // Two drones passed close twice, at 60 and at 120 s; the tracker went wrong at the second
    // pass only. Undoing the first pass also gains (each drone has its own turns after 120 s
    // then, at the cost of those between), and, weighed in time order, it is undone first;
    // with the motion's odds against undoing the second put above what undoing it then gains
    // (`single`) and below what moving the exchange to it gains (`moved`), neither decision
    // alone can then be changed for the better.
    let mut tried = 0;
    for (i, j) in [(0, 2), (0, 4), (1, 5), (3, 7), (2, 6)] {
        let (a, b) = (ids[i].as_str(), ids[j].as_str());
        let mut tracked = truth.clone();
        exchange_after(&mut tracked, a, b, 120.0);
        let first = timing_gain(&tracked, &at(a, b, 60.0, 0.0), &params);
        let second = timing_gain(&tracked, &at(a, b, 120.0, 0.0), &params);
        let mut between = tracked.clone();
        exchange_after(&mut between, a, b, 60.0);
        let single = timing_gain(&between, &at(a, b, 120.0, 0.0), &params);
        let moved = second - first;
        if first < 0.5 || moved < single + 1.0 {
            continue;
        }
        tried += 1;
        let against = 0.5 * (single + moved);
        let list = [at(a, b, 60.0, 0.0), at(a, b, 120.0, against)];
        // Each step alone loses from where the first undoing leaves it.
        let mut stuck = between.clone();
        assert_eq!(
            settle_encounters(&mut stuck, &list[1..], &params, cancel).unwrap(),
            0
        );
        let mut settled = tracked.clone();
        let undone = settle_encounters(&mut settled, &list, &params, cancel).unwrap();
        assert_eq!(undone, 1, "{a} {b}: {first:.2} {second:.2} {single:.2}");
        assert!(
            settled == truth,
            "{a} {b}: the drones are not themselves again ({first:.2} {second:.2} {single:.2})"
        );
    }
    assert!(tried > 0, "no pair whose first pass gains and traps");
}

#[test]
fn a_pass_decided_again_once_a_later_one_is_settled_gives_each_drone_back_its_own_turns() {
    use swarmtopo_pipeline::analysis::settle_encounters;
    use swarmtopo_pipeline::cancel::Cancel;
    use swarmtopo_pipeline::track::{Encounter, exchange_after};
    let (_run, truth, ids) = settling_flight();
    let cancel = Cancel::NEVER;
    let params = Params::default();
    let gain = |tracks: &Tracks, e: &Encounter| timing_gain(tracks, e, &params);
    // Two wrong decisions on one drone: a–b at 60 s and a–c at 130 s. With the second still
    // wrong, the timing favours undoing the first less than once the second is undone; the
    // motion's odds against undoing the first are put between the two.
    let mut tried = 0;
    for (b, c) in [(1, 4), (2, 6), (3, 7), (5, 8)] {
        let (a, b, c) = (ids[0].as_str(), ids[b].as_str(), ids[c].as_str());
        let mut first_wrong = truth.clone();
        exchange_after(&mut first_wrong, a, b, 60.0);
        let mut both_wrong = first_wrong.clone();
        exchange_after(&mut both_wrong, a, c, 130.0);
        let early = encounter(a, b, 60.0, 0.0);
        let (alone, with_later_wrong) = (gain(&first_wrong, &early), gain(&both_wrong, &early));
        if alone < with_later_wrong + 0.5 {
            continue;
        }
        tried += 1;
        let list = [
            encounter(a, b, 60.0, 0.5 * (alone + with_later_wrong)),
            encounter(a, c, 130.0, 0.0),
        ];
        let mut tracked = both_wrong.clone();
        let undone = settle_encounters(&mut tracked, &list, &params, cancel).unwrap();
        assert_eq!(undone, 2, "{a} {b} {c}: {alone:.2} {with_later_wrong:.2}");
        assert!(
            tracked == truth,
            "{a} {b} {c}: {alone:.2} {with_later_wrong:.2}"
        );
    }
    assert!(
        tried > 0,
        "no pair whose first decision depends on the second"
    );
}

#[test]
fn under_one_leader_one_link_beyond_a_tree_reads_mesh_unless_it_closes_a_ring() {
    // Led from one drone, a mesh's links between drones at the same hop from it never carry a
    // manoeuvre first: these meshes show one link beyond a spanning tree, and read mesh with
    // more confidence than the 0.55 of a mesh that shows half its expected redundancy.
    for seed in [4, 20, 23] {
        let cfg = SimConfig {
            formation: FormationSpec::Random,
            initiator: InitiatorSpec::Central,
            ..flight(TopologySpec::Mesh, 9, seed)
        };
        let r = report(tracks(&simulate(&cfg).unwrap()));
        assert_eq!(
            r.verdict.topology,
            Topology::Mesh,
            "seed {seed}: {:?}",
            r.verdict
        );
        assert!(r.verdict.confidence > 0.7, "seed {seed}: {:?}", r.verdict);
    }
    // A ring led from one drone is a chain whose ends may close: its one link beyond the tree
    // is the ring's closing link, and it does not make a mesh.
    for seed in [8, 12] {
        let cfg = SimConfig {
            initiator: InitiatorSpec::Fixed("1".into()),
            ..flight(TopologySpec::Ring, 9, seed)
        };
        let r = report(tracks(&simulate(&cfg).unwrap()));
        assert_eq!(
            r.verdict.topology,
            Topology::Ring,
            "seed {seed}: {:?}",
            r.verdict
        );
        assert!(
            r.verdict.scores[&Topology::Mesh] < r.verdict.scores[&Topology::Ring],
            "seed {seed}: {:?}",
            r.verdict
        );
    }
}

#[test]
fn where_links_follow_distance_a_far_uncle_is_refused_and_a_near_second_parent_kept() {
    // Led from its hub, a star with arms: an arm's tip fits, by the timing, a drone a hop from
    // the hub that is not its parent nearly as well as its own (the two turn within a jitter
    // of each other). That drone flies on another arm, far off, and the distance says no.
    for seed in [4, 11, 20] {
        a_star_without_false_links(&flight(TopologySpec::StarArms, 9, seed));
    }
    // Led always from drone 1, a mesh: drone 4's second parent 3, a hop from the leader like
    // its first parent 8, carries a third of its manoeuvres; it flies near, and is kept.
    let cfg = SimConfig {
        initiator: InitiatorSpec::Fixed("1".into()),
        ..flight(TopologySpec::Mesh, 9, 17)
    };
    let run = simulate(&cfg).unwrap();
    let r = report(tracks(&run));
    let ev = evaluate(&r.findings(), &run.truth, 0.0, cfg.duration_s);
    assert_eq!(r.verdict.topology, Topology::Mesh, "{:?}", r.verdict);
    assert!(ev.edges.precision >= 0.99, "{:?}", ev.edges);
    for parent in ["3", "8"] {
        let truth = run.truth.edges.iter();
        assert!(
            truth
                .clone()
                .any(|e| e.0 == parent && e.1 == "4" || e.0 == "4" && e.1 == parent),
            "the flight changed: {:?}",
            run.truth.edges
        );
        assert!(
            r.graph
                .edges
                .iter()
                .any(|e| e.source == parent && e.target == "4" && e.support > 0),
            "{parent} -> 4 missing: {:?}",
            r.graph.edges
        );
    }
}

#[test]
fn a_doubtful_link_is_weighed_both_ways_and_a_tree_that_may_have_an_extra_link_stays_a_tree() {
    // Led from its root, a tree's drone now and then turns as well after a drone of its
    // parent's hop as after its parent: the likelihood keeps that link, but only just. As
    // kept, the links read as a mesh; with and without the doubtful link, each reading
    // weighed by its probability, the flight reads as the tree it is.
    for seed in [9, 10] {
        let (r, ev) = check(&flight(TopologySpec::Tree, 9, seed));
        assert_eq!(
            r.verdict.topology,
            Topology::Tree,
            "seed {seed}: {:?}",
            r.verdict
        );
        let note = r
            .notes
            .iter()
            .find(|n| n.starts_with("the links as kept read as mesh"))
            .unwrap_or_else(|| panic!("seed {seed}: {:?}", r.notes));
        assert!(
            note.contains("is doubtful")
                && note.ends_with(&format!(
                    "the flight reads as tree ({:.2})",
                    r.verdict.confidence
                )),
            "{note}"
        );
        // The graph is the one the likelihood keeps: the extra link stays in it, with its
        // posterior as its weight.
        assert_eq!(ev.edges.recall, 1.0, "seed {seed}: {:?}", ev.edges);
        let doubtful: Vec<_> = r
            .graph
            .edges
            .iter()
            .filter(|e| e.weight > 0.5 && e.weight < 0.9)
            .collect();
        assert_eq!(doubtful.len(), 1, "seed {seed}: {:?}", r.graph.edges);
        let named = format!("{}–{}", doubtful[0].source, doubtful[0].target);
        let reversed = format!("{}–{}", doubtful[0].target, doubtful[0].source);
        assert!(note.contains(&named) || note.contains(&reversed), "{note}");
        assert!(r.verdict.scores[&Topology::Tree] > r.verdict.scores[&Topology::Mesh]);
    }
}
