//! The `swarmtopo` binary, run as a user runs it.

use std::path::Path;
use std::process::{Command, Output};

use swarmtopo_pipeline::topology::{Adjacency, classify_exact};
use swarmtopo_pipeline::tracks::{ParseLimits, parse_tracks};
use swarmtopo_pipeline::{TrackInput, Tracks, Truth};

fn swarmtopo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_swarmtopo"))
        .args(args)
        .output()
        .expect("run swarmtopo")
}

/// A track file with ids, parsed.
fn labeled_file(path: &Path) -> Tracks {
    match parse_tracks(&std::fs::read(path).unwrap(), ParseLimits::default()).unwrap() {
        TrackInput::Labeled(t) => t,
        TrackInput::Unlabeled(_) => panic!("{} has no ids", path.display()),
    }
}

fn simulate_ok(dir: &Path, extra: &[&str]) -> (TrackInput, Truth) {
    let out = dir.to_str().unwrap();
    let mut args = vec!["simulate", "--rate", "10", "--out", out];
    if !extra.contains(&"--duration") {
        args.extend(["--duration", "40"]);
    }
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

    // A row formation, with links that follow it and with links that do not: where each drone
    // starts, and how far its links reach.
    let start_and_links = |name: &str, extra: &[&str]| {
        let mut args = vec!["--topology", "line", "--formation", "row", "--seed", "3"];
        args.extend_from_slice(extra);
        let (tracks, truth) = simulate_ok(&tmp.path().join(name), &args);
        let TrackInput::Labeled(t) = tracks else {
            panic!("labeled")
        };
        let start: std::collections::HashMap<String, [f64; 2]> = t
            .tracks
            .iter()
            .map(|tr| (tr.id.clone(), [tr.points[0].x, tr.points[0].y]))
            .collect();
        let reach: f64 = truth
            .edges
            .iter()
            .map(|e| {
                let (a, b) = (start[e.0.as_str()], start[e.1.as_str()]);
                (a[0] - b[0]).hypot(a[1] - b[1])
            })
            .sum::<f64>()
            / truth.edges.len() as f64;
        (start, reach)
    };
    let (start, near) = start_and_links("row", &[]);
    let ys: Vec<f64> = start.values().map(|p| p[1]).collect();
    let spread =
        ys.iter().cloned().fold(f64::MIN, f64::max) - ys.iter().cloned().fold(f64::MAX, f64::min);
    assert!(spread < 0.2, "a row is one line across: {spread} m");
    assert!(
        near < 1.0,
        "a line along a row joins neighbours: {near} m on average"
    );
    let (_, far) = start_and_links("row-shuffled", &["--non-geometric"]);
    assert!(
        far > 1.5 * near,
        "dealt-out slots: {far} m against {near} m"
    );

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
        (&["--formation", "hexagon"], "unknown formation \"hexagon\""),
        (&["--drones", "2"], "drones = 2: must be between 3 and 200"),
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
        "--formation",
        "--non-geometric",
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

/// Simulates with `sim_args`, then runs `analyze` on the result with its truth and `extra`;
/// returns what it printed.
fn analyze_simulated(tmp: &Path, sim_args: &[&str], extra: &[&str]) -> String {
    let dir = tmp.join("sim");
    simulate_ok(&dir, sim_args);
    let (tracks, truth) = (dir.join("tracks.csv"), dir.join("truth.json"));
    let mut args = vec![
        "analyze",
        tracks.to_str().unwrap(),
        "--truth",
        truth.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = swarmtopo(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn analyze_prints_a_summary_and_the_json_report_with_an_evaluation() {
    let tmp = tempfile::tempdir().unwrap();
    let sim = [
        "--topology",
        "star-arms",
        "--duration",
        "150",
        "--seed",
        "3",
    ];
    let text = analyze_simulated(tmp.path(), &sim, &[]);
    for part in [
        "verdict: star",
        "links (",
        "pattern: [1, 4, 4]",
        "roles:",
        "critical drones:",
        "segments:",
        "evaluation: verdict right",
    ] {
        assert!(text.contains(part), "summary lacks {part:?}:\n{text}");
    }
    let out = tmp.path().join("used.csv");
    let extra = [
        "--json",
        "--tracks-out",
        out.to_str().unwrap(),
        "--param",
        "tau=0.4",
    ];
    let json = analyze_simulated(tmp.path(), &sim, &extra);
    let report: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(report["schema"], "swarmtopo.report/v1");
    assert_eq!(report["verdict"]["topology"], "star");
    assert_eq!(report["evaluation"]["verdict_correct"], true);
    assert_eq!(labeled_file(&out).tracks.len(), 9);
}

#[test]
fn analyze_tracks_unlabeled_detections() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("tracked.csv");
    let sim = [
        "--unlabeled",
        "--topology",
        "line",
        "--drones",
        "6",
        "--duration",
        "150",
        "--seed",
        "2",
    ];
    let json = analyze_simulated(
        tmp.path(),
        &sim,
        &["--json", "--tracks-out", out.to_str().unwrap()],
    );
    let report: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert!(report["notes"].to_string().contains("the tracker formed"));
    assert_eq!(report["verdict"]["topology"], "line");
    assert_eq!(labeled_file(&out).tracks.len(), 6);
    // truth_tracks.csv beside the truth: the tracking is scored and the tracker's drones are
    // renamed to the true ones before the links are.
    let tracking = &report["evaluation"]["tracking"];
    assert!(tracking["idf1"].as_f64().unwrap() > 0.95, "{tracking}");
    assert!(
        tracking["fragmentation"].as_f64().unwrap() < 1.2,
        "{tracking}"
    );
    let edges = &report["evaluation"]["edges"];
    assert!(edges["f1"].as_f64().unwrap() > 0.9, "{edges}");
    // True positions need ids.
    let dir = tmp.path().join("sim");
    let o = swarmtopo(&[
        "analyze",
        dir.join("tracks.csv").to_str().unwrap(),
        "--truth",
        dir.join("truth.json").to_str().unwrap(),
        "--truth-tracks",
        dir.join("tracks.csv").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("true positions need a drone id"), "{err}");
}

#[test]
fn analyze_refuses_bad_input_naming_the_line_and_field() {
    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp.path().join("bad.csv");
    std::fs::write(&bad, "t,id,x,y,z\n0,1,0,0,0\n0.1,1,0,zero,0\n").unwrap();
    let o = swarmtopo(&["analyze", bad.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("line 3, field \"y\": \"zero\" is not a number"),
        "{err}"
    );
    std::fs::write(&bad, "t,id,x,y,z\n0,1,0,0,0\n1,,0,0,0\n").unwrap();
    let o = swarmtopo(&["analyze", bad.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("line 3, field \"id\": empty"));
    let ok = tmp.path().join("ok.csv");
    std::fs::write(&ok, "t,id,x,y,z\n0,1,0,0,0\n1,1,1,0,0\n").unwrap();
    let o = swarmtopo(&["analyze", ok.to_str().unwrap(), "--param", "nope=1"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown parameter \"nope\""));
    let o = swarmtopo(&[
        "analyze",
        ok.to_str().unwrap(),
        "--truth",
        bad.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("truth.json line 1"));
    let o = swarmtopo(&["analyze", tmp.path().join("missing.csv").to_str().unwrap()]);
    assert!(!o.status.success());
    let o = swarmtopo(&["analyze", ok.to_str().unwrap(), "--param", "list"]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("turn_min_deg = 60"));
    // A detector model needs a build with the ONNX feature; one with it refuses a file that
    // is no model, before reading the recording.
    let junk = tmp.path().join("junk.onnx");
    std::fs::write(&junk, "not a model").unwrap();
    let o = swarmtopo(&[
        "analyze",
        ok.to_str().unwrap(),
        "--detector-model",
        junk.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    let why = if cfg!(feature = "onnx") {
        "not an ONNX model"
    } else {
        "built without ONNX support"
    };
    assert!(err.contains("junk.onnx") && err.contains(why), "{err}");
}

/// `swarmtopo smooth TRACKS --w-ma 5 --w-cc 5 --mode MODE`: its output, and parsed.
fn smooth5(tracks: &Path, mode: &str) -> (String, Tracks) {
    let o = swarmtopo(&[
        "smooth",
        tracks.to_str().unwrap(),
        "--w-ma",
        "5",
        "--w-cc",
        "5",
        "--mode",
        mode,
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    match parse_tracks(&o.stdout, ParseLimits::default()).unwrap() {
        TrackInput::Labeled(t) => (String::from_utf8_lossy(&o.stdout).into_owned(), t),
        TrackInput::Unlabeled(_) => panic!("smooth writes ids"),
    }
}

#[test]
fn smooth_writes_each_drones_points_in_time_order() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("sim");
    simulate_ok(&dir, &["--drones", "5", "--duration", "30"]);
    let tracks = dir.join("tracks.csv");
    let (text, t) = smooth5(&tracks, "fill_boundary");
    assert_eq!(t.tracks.len(), 5);
    assert_eq!(t.point_count(), 5 * 300);
    let first_ids: Vec<&str> = text
        .lines()
        .skip(1)
        .take(300)
        .map(|l| l.split(',').nth(1).unwrap())
        .collect();
    assert!(
        first_ids.iter().all(|id| *id == first_ids[0]),
        "drone by drone"
    );
    let (_, t) = smooth5(&tracks, "none");
    assert_eq!(t.point_count(), 5 * (300 - 22));
    for (args, message) in [
        (&["--kernel", "gauss"][..], "unknown kernel"),
        (
            &["--w-ma", "200", "--w-cc", "200", "--mode", "none"][..],
            "CCMA needs at least",
        ),
    ] {
        let mut all = vec!["smooth", tracks.to_str().unwrap()];
        all.extend_from_slice(args);
        let o = swarmtopo(&all);
        assert!(!o.status.success());
        assert!(
            String::from_utf8_lossy(&o.stderr).contains(message),
            "{args:?}"
        );
    }
}

#[test]
fn smooth_prints_the_filter_exactly_for_every_kernel_and_mode() {
    use swarmtopo_pipeline::smooth::{Boundary, Ccma, Kernel, ccma};
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("sim");
    simulate_ok(&dir, &["--drones", "3", "--duration", "20"]);
    let tracks = dir.join("tracks.csv");
    let input = labeled_file(&tracks);
    for kernel in ["uniform", "pascal", "hanning", "normal"] {
        for mode in ["none", "padding", "wrapping", "fill_boundary"] {
            let o = swarmtopo(&[
                "smooth",
                tracks.to_str().unwrap(),
                "--kernel",
                kernel,
                "--mode",
                mode,
                "--w-ma",
                "4",
                "--w-cc",
                "3",
            ]);
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            let TrackInput::Labeled(out) = parse_tracks(&o.stdout, ParseLimits::default()).unwrap()
            else {
                panic!("smooth writes ids")
            };
            let p = Ccma {
                w_ma: 4,
                w_cc: 3,
                kernel_ma: kernel.parse::<Kernel>().unwrap(),
                kernel_cc: kernel.parse::<Kernel>().unwrap(),
                boundary: mode.parse::<Boundary>().unwrap(),
                correction: true,
            };
            for (track, written) in input.tracks.iter().zip(&out.tracks) {
                let pts: Vec<[f64; 3]> = track.points.iter().map(|q| [q.x, q.y, q.z]).collect();
                let want = ccma(&pts, &p).unwrap();
                assert_eq!(written.points.len(), want.len(), "{kernel} {mode}");
                for (got, want) in written.points.iter().zip(&want) {
                    let err = [got.x - want[0], got.y - want[1], got.z - want[2]]
                        .iter()
                        .fold(0.0f64, |m, d| m.max(d.abs()));
                    assert!(err <= 1e-9, "{kernel} {mode}: off by {err}");
                }
            }
        }
    }
}

#[test]
fn experiments_print_the_table_and_keep_the_wrong_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let keep = tmp.path().join("wrong");
    let o = swarmtopo(&[
        "experiments",
        "--seeds",
        "1",
        "--duration",
        "60",
        "--keep-wrong",
        keep.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("| experiment | paper |"));
    assert!(
        text.contains("| star, 9 drones (5.1.1) | 70 % | 1 |"),
        "{text}"
    );
    assert!(text.contains("over the rows with a target"));
    // Every listed run has its files, and analysing them again gives the same wrong verdict.
    let listed: Vec<&str> = text
        .lines()
        .skip_while(|l| !l.starts_with("| run (row-seed) |"))
        .skip(2)
        .filter_map(|l| l.strip_prefix("| ")?.split(' ').next())
        .collect();
    // 0.02 s per hop is below what turn times resolve: that row's run is always listed.
    assert!(listed.contains(&"6-1"), "{text}");
    let mut kept: Vec<String> = std::fs::read_dir(&keep)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    kept.sort();
    let mut sorted: Vec<String> = listed.iter().map(|s| s.to_string()).collect();
    sorted.sort();
    assert_eq!(kept, sorted);
    let run = keep.join("6-1");
    let again = swarmtopo(&[
        "analyze",
        run.join("tracks.csv").to_str().unwrap(),
        "--truth",
        run.join("truth.json").to_str().unwrap(),
    ]);
    assert!(again.status.success());
    assert!(
        String::from_utf8_lossy(&again.stdout).contains("verdict wrong"),
        "{}",
        String::from_utf8_lossy(&again.stdout)
    );
}
