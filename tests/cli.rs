//! The `swarmtopo` binary, run as a user runs it.

use std::path::Path;
use std::process::{Command, Output};

use swarmtopo_pipeline::topology::{Adjacency, classify_exact};
use swarmtopo_pipeline::tracks::{ParseLimits, parse_tracks};
use swarmtopo_pipeline::{TrackInput, Truth};

fn swarmtopo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_swarmtopo"))
        .args(args)
        .output()
        .expect("run swarmtopo")
}

fn simulate_ok(dir: &Path, extra: &[&str]) -> (TrackInput, Truth) {
    let out = dir.to_str().unwrap();
    let mut args = vec!["simulate", "--duration", "40", "--rate", "10", "--out", out];
    args.extend_from_slice(extra);
    let o = swarmtopo(&args);
    assert!(
        o.status.success(),
        "{extra:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let name = if extra.contains(&"ndjson") {
        "tracks.ndjson"
    } else {
        "tracks.csv"
    };
    let tracks = parse_tracks(
        &std::fs::read(dir.join(name)).unwrap(),
        ParseLimits::default(),
    )
    .unwrap_or_else(|e| panic!("{extra:?}: {e}"));
    let truth = Truth::from_json(&std::fs::read(dir.join("truth.json")).unwrap()).unwrap();
    (tracks, truth)
}

#[test]
fn simulate_writes_valid_files_for_every_topology() {
    let tmp = tempfile::tempdir().unwrap();
    for (name, label) in [
        ("star", "star"),
        ("star-arms", "star"),
        ("ring", "ring"),
        ("mesh", "mesh"),
        ("tree", "tree"),
        ("line", "line"),
    ] {
        let dir = tmp.path().join(name);
        let (tracks, truth) = simulate_ok(&dir, &["--topology", name, "--drones", "8"]);
        assert_eq!(truth.topology.as_str(), label);
        let graph = Adjacency::new(truth.drones.iter().map(String::as_str), &truth.edges);
        assert_eq!(classify_exact(&graph).as_str(), label);
        let TrackInput::Labeled(t) = tracks else {
            panic!("{name}: labeled")
        };
        assert_eq!(t.tracks.len(), 8);
        assert_eq!(t.point_count(), 8 * 400);
        assert!(!truth.turns.is_empty());
    }
}

#[test]
fn simulate_honours_every_option() {
    let tmp = tempfile::tempdir().unwrap();
    let (tracks, truth) = simulate_ok(
        &tmp.path().join("a"),
        &[
            "--topology",
            "mesh",
            "--drones",
            "12",
            "--seed",
            "4",
            "--delay",
            "0.4",
            "--jitter",
            "0.1",
            "--initiator",
            "random",
            "--noise",
            "0.03",
            "--occlusion",
            "0.25",
            "--occlusion-len",
            "2",
            "--speed",
            "0.8",
            "--spacing",
            "0.6",
            "--range",
            "1.3",
            "--turn-min",
            "75",
            "--turn-max",
            "110",
            "--interval-min",
            "6",
            "--interval-max",
            "9",
            "--settle",
            "2",
            "--speed-var",
            "0.05",
            "--wiggle",
            "2",
            "--minor-turns",
            "1",
            "--response",
            "0.2",
            "--formation-gain",
            "0.4",
            "--arena",
            "20",
            "--altitude",
            "1.5",
        ],
    );
    assert_eq!(truth.drones.len(), 12);
    assert_eq!(
        truth
            .occlusions
            .iter()
            .map(|o| &o.drone)
            .collect::<std::collections::BTreeSet<_>>()
            .len(),
        3
    );
    for t in &truth.turns {
        let a = t.angle_deg.unwrap().abs();
        assert!((75.0..=110.0).contains(&a), "angle {a}");
    }
    let TrackInput::Labeled(t) = tracks else {
        panic!("labeled")
    };
    let z: f64 =
        t.tracks[0].points.iter().map(|p| p.z).sum::<f64>() / t.tracks[0].points.len() as f64;
    assert!((z - 1.5).abs() < 0.1, "altitude {z}");

    let dir = tmp.path().join("b");
    let (tracks, truth) = simulate_ok(
        &dir,
        &[
            "--unlabeled",
            "--format",
            "ndjson",
            "--change-at",
            "20",
            "--change-to",
            "line",
            "--topology",
            "star-arms",
        ],
    );
    assert!(matches!(tracks, TrackInput::Unlabeled(_)));
    assert!(dir.join("truth_tracks.csv").exists());
    assert_eq!(truth.segments.len(), 2);
    assert_eq!(truth.segments[1].topology.as_str(), "line");

    let edges = tmp.path().join("edges.txt");
    std::fs::write(&edges, "# a little tree\n1,2\n1,3\n2,4\n2,5\n3,6\n3,7\n").unwrap();
    let spec = format!("edges:{}", edges.display());
    let (_, truth) = simulate_ok(
        &tmp.path().join("c"),
        &["--topology", &spec, "--initiator", "1"],
    );
    assert_eq!(truth.topology.as_str(), "tree");
    assert_eq!(truth.edges.len(), 6);
    assert!(
        truth
            .turns
            .iter()
            .filter(|t| t.parent.is_none())
            .all(|t| t.drone == "1")
    );
}

#[test]
fn the_same_seed_writes_the_same_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let read = |d: &str| {
        let dir = tmp.path().join(d);
        simulate_ok(&dir, &["--seed", "9", "--occlusion", "0.3"]);
        (
            std::fs::read(dir.join("tracks.csv")).unwrap(),
            std::fs::read(dir.join("truth.json")).unwrap(),
        )
    };
    assert_eq!(read("a"), read("b"));
}

#[test]
fn bad_settings_fail_with_a_clear_message() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("x");
    let out = out.to_str().unwrap();
    let split = tmp.path().join("split.txt");
    std::fs::write(&split, "1,2\n3,4\n5,6\n").unwrap();
    let three = tmp.path().join("three.txt");
    std::fs::write(&three, "1,2\n2 3 4\n").unwrap();
    let (split, three) = (
        format!("edges:{}", split.display()),
        format!("edges:{}", three.display()),
    );
    let cases: &[(&[&str], &str)] = &[
        (&["--topology", "blob"], "unknown topology \"blob\""),
        (&["--drones", "2"], "drones = 2: must be between 3 and 100"),
        (
            &["--topology", "tree", "--drones", "5"],
            "at least 6 drones",
        ),
        (&["--delay", "0.2", "--jitter", "0.5"], "delay.jitter_s"),
        (&["--change-at", "10"], "--change-to"),
        (
            &["--initiator", "77"],
            "initiator \"77\" is not one of the drones",
        ),
        (
            &["--topology", "edges:/nonexistent/e.txt"],
            "reading the edge list",
        ),
        (
            &["--topology", &three],
            "edge list line 2: expected two drone labels, found 3",
        ),
        (&["--topology", &split], "must be connected"),
    ];
    for (extra, message) in cases {
        let mut args = vec!["simulate", "--out", out];
        args.extend_from_slice(extra);
        let o = swarmtopo(&args);
        assert!(!o.status.success(), "{args:?} should fail");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains(message),
            "{args:?}: {err:?} does not contain {message:?}"
        );
    }
    assert!(!Path::new(out).exists(), "nothing written on failure");
}

#[test]
fn help_documents_every_option() {
    let o = swarmtopo(&["simulate", "--help"]);
    let help = String::from_utf8_lossy(&o.stdout);
    for flag in [
        "--topology",
        "--drones",
        "--seed",
        "--duration",
        "--out",
        "--format",
        "--rate",
        "--delay",
        "--jitter",
        "--initiator",
        "--turn-min",
        "--turn-max",
        "--interval-min",
        "--interval-max",
        "--settle",
        "--speed",
        "--speed-var",
        "--wiggle",
        "--minor-turns",
        "--spacing",
        "--range",
        "--branching",
        "--arms",
        "--noise",
        "--occlusion",
        "--occlusion-len",
        "--unlabeled",
        "--change-at",
        "--change-to",
        "--response",
        "--formation-gain",
        "--arena",
        "--altitude",
    ] {
        assert!(help.contains(flag), "--help lacks {flag}");
    }
}
