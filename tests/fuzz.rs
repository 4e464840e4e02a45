//! Fuzzing of every parser a client's bytes reach: track files (CSV and NDJSON), truth.json,
//! rig.json, analysis parameters, clip archives (zip, tar, tar.gz) and gRPC track chunks.
//! Each target feeds arbitrary input and mutations of a valid one (bytes flipped, inserted,
//! dropped, the input cut short) and checks that the parser returns, never panics, and that
//! what it says is short; where a parser accepts, what it accepted holds (a streamed recording
//! parses back to as many points).
//!
//! `SWARMTOPO_FUZZ_CASES` sets the cases per target (256 by default; CI runs more).

use std::io::Write as _;
use std::sync::Arc;

use proptest::prelude::*;
use proptest::test_runner::Config;
use swarmtopo::grpc::ChunkIngest;
use swarmtopo::grpc::pb;
use swarmtopo::upload::check_clip;
use swarmtopo::worker::params_from_json;
use swarmtopo_pipeline::clip::{ClipLimits, clip_from_archive};
use swarmtopo_pipeline::stereo::Rig;
use swarmtopo_pipeline::tracks::{ParseLimits, parse_tracks};
use swarmtopo_pipeline::{Params, TrackInput, Truth};

fn config() -> Config {
    let cases = std::env::var("SWARMTOPO_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(256);
    Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    }
}

/// An error message a client may see: it must stay short whatever the input.
fn short(message: impl std::fmt::Display) {
    let m = message.to_string();
    assert!(m.len() < 2000, "{} bytes: {:.200}", m.len(), m);
}

/// One edit of a byte string.
#[derive(Debug, Clone)]
enum Edit {
    Flip(usize, u8),
    Insert(usize, Vec<u8>),
    Remove(usize, usize),
    Cut(usize),
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    let edit = prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Edit::Flip(i, b)),
        (any::<usize>(), prop::collection::vec(any::<u8>(), 1..8))
            .prop_map(|(i, b)| Edit::Insert(i, b)),
        (any::<usize>(), 1usize..16).prop_map(|(i, n)| Edit::Remove(i, n)),
        any::<usize>().prop_map(Edit::Cut),
    ];
    prop::collection::vec(edit, 1..6)
}

fn mutate(valid: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut b = valid.to_vec();
    for e in edits {
        let at = |i: usize, len: usize| if len == 0 { 0 } else { i % (len + 1) };
        match e {
            Edit::Flip(i, x) if !b.is_empty() => {
                let k = i % b.len();
                b[k] ^= x | 1;
            }
            Edit::Flip(..) => {}
            Edit::Insert(i, bytes) => {
                let k = at(*i, b.len());
                b.splice(k..k, bytes.iter().copied());
            }
            Edit::Remove(i, n) => {
                let k = at(*i, b.len());
                let end = (k + n).min(b.len());
                b.drain(k..end);
            }
            Edit::Cut(i) => {
                let k = at(*i, b.len());
                b.truncate(k);
            }
        }
    }
    b
}

const CSV: &str = "t,id,x,y,z\n0,1,0,0,10\n0,2,1.5,0,10\n0.1,1,0.1,0,10\n0.1,2,1.6,0.1,10\n";
const NDJSON: &str = "{\"t\":0,\"id\":\"a\",\"x\":0,\"y\":0,\"z\":1}\n{\"t\":0.1,\"id\":\"a\",\"x\":1,\"y\":0,\"z\":1}\n";
const TRUTH: &str = r#"{"topology":"ring","edges":[["1","2"],["2","3"],["3","1"]],
    "segments":[{"start_s":0,"end_s":60,"topology":"ring","edges":[["1","2"],["2","3"],["3","1"]]}],
    "turns":[{"drone":"1","t":3.5}],"delay_s":0.5}"#;
const RIG: &str = r#"{"fps": 10.0, "width": 8, "height": 6, "focal_px": 30.0,
    "cx": 3.5, "cy": 2.5, "baseline_m": 0.5}"#;

fn png(shade: u8) -> Vec<u8> {
    let img = image::GrayImage::from_pixel(8, 6, image::Luma([shade]));
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap();
    out
}

fn clip_files() -> Vec<(String, Vec<u8>)> {
    let mut files = vec![("rig.json".to_string(), RIG.as_bytes().to_vec())];
    for k in 0..2u8 {
        files.push((format!("left/{k:06}.png"), png(10 + k)));
        files.push((format!("right/{k:06}.png"), png(20 + k)));
    }
    files
}

fn zip_clip() -> Vec<u8> {
    let mut w = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    for (name, data) in clip_files() {
        w.start_file(name, zip::write::SimpleFileOptions::default())
            .unwrap();
        w.write_all(&data).unwrap();
    }
    w.finish().unwrap().into_inner()
}

/// A plain tar of the clip's files (ustar headers written by hand: the format is simple).
fn tar_clip() -> Vec<u8> {
    let mut out = Vec::new();
    for (name, data) in clip_files() {
        let mut h = [0u8; 512];
        h[..name.len()].copy_from_slice(name.as_bytes());
        h[100..107].copy_from_slice(b"0000644");
        h[108..115].copy_from_slice(b"0000000");
        h[116..123].copy_from_slice(b"0000000");
        h[124..135].copy_from_slice(format!("{:011o}", data.len()).as_bytes());
        h[136..147].copy_from_slice(b"00000000000");
        h[156] = b'0';
        h[257..263].copy_from_slice(b"ustar\0");
        h[263..265].copy_from_slice(b"00");
        h[148..156].copy_from_slice(b"        ");
        let sum: u32 = h.iter().map(|&b| u32::from(b)).sum();
        h[148..155].copy_from_slice(format!("{sum:06o}\0").as_bytes());
        out.extend_from_slice(&h);
        out.extend_from_slice(&data);
        out.resize(out.len().div_ceil(512) * 512, 0);
    }
    out.resize(out.len() + 1024, 0);
    out
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    // A stored (uncompressed) deflate stream inside a gzip member: enough for the reader.
    let mut out = vec![0x1f, 0x8b, 8, 0, 0, 0, 0, 0, 0, 255];
    let mut blocks = bytes.chunks(65535).peekable();
    if blocks.peek().is_none() {
        out.extend_from_slice(&[1, 0, 0, 255, 255]);
    }
    while let Some(block) = blocks.next() {
        out.push(u8::from(blocks.peek().is_none()));
        let n = block.len() as u16;
        out.extend_from_slice(&n.to_le_bytes());
        out.extend_from_slice(&(!n).to_le_bytes());
        out.extend_from_slice(block);
    }
    out.extend_from_slice(&crc32(bytes).to_le_bytes());
    out.extend_from_slice(&(bytes.len() as u32).to_le_bytes());
    out
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// Found by `grpc_track_chunks`: an id of spaces passed as an id, but the recording read it
/// back as none, so the stored recording could not be analysed.
#[test]
fn a_streamed_id_of_spaces_is_no_id() {
    let chunk = |id: &str, t: f64| pb::TrackChunk {
        points: vec![pb::TrackPoint {
            t,
            id: id.into(),
            x: 0.0,
            y: 0.0,
            z: 1.0,
        }],
        ..Default::default()
    };
    let mut ingest = ChunkIngest::default();
    ingest.take(&chunk("a", 0.0)).unwrap();
    let e = ingest.take(&chunk(" ", 0.0)).unwrap_err();
    assert!(
        e.message().contains("point 1: has no id"),
        "{}",
        e.message()
    );
    let mut ingest = ChunkIngest::default();
    ingest.take(&chunk(" a ", 0.0)).unwrap();
    ingest.take(&chunk("a", 0.1)).unwrap();
    let csv = ingest.finish().unwrap();
    match parse_tracks(&csv, ParseLimits::default()).unwrap() {
        TrackInput::Labeled(t) => assert_eq!(t.tracks.len(), 1),
        other => panic!("{other:?}"),
    }
}

#[test]
fn the_seeds_are_valid() {
    assert!(matches!(
        parse_tracks(CSV.as_bytes(), ParseLimits::default()),
        Ok(TrackInput::Labeled(_))
    ));
    assert!(parse_tracks(NDJSON.as_bytes(), ParseLimits::default()).is_ok());
    Truth::from_json(TRUTH.as_bytes()).unwrap();
    Rig::from_json(RIG.as_bytes()).unwrap();
    for archive in [zip_clip(), tar_clip(), gzip(&tar_clip())] {
        let clip = clip_from_archive(&archive, ClipLimits::default()).unwrap();
        assert_eq!(clip.frames.len(), 2);
        check_clip(
            Arc::new(archive.clone()),
            ClipLimits::default().max_frame_pixels,
        )
        .unwrap();
    }
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn track_files(bytes in prop::collection::vec(any::<u8>(), 0..400), e in edits(), ndjson in any::<bool>()) {
        for input in [bytes, mutate(if ndjson { NDJSON } else { CSV }.as_bytes(), &e)] {
            if let Err(err) = parse_tracks(&input, ParseLimits::default()) {
                short(err);
            }
        }
    }

    #[test]
    fn truth_json(bytes in prop::collection::vec(any::<u8>(), 0..300), e in edits()) {
        for input in [bytes, mutate(TRUTH.as_bytes(), &e)] {
            if let Err(err) = Truth::from_json(&input) {
                short(err);
            }
        }
    }

    #[test]
    fn rig_json(bytes in prop::collection::vec(any::<u8>(), 0..300), e in edits()) {
        for input in [bytes, mutate(RIG.as_bytes(), &e)] {
            match Rig::from_json(&input) {
                Ok(rig) => prop_assert!(rig.width > 0 && rig.height > 0 && rig.fps > 0.0),
                Err(err) => short(err),
            }
        }
    }

    #[test]
    fn clip_archives(kind in 0usize..3, e in edits()) {
        let valid = match kind {
            0 => zip_clip(),
            1 => tar_clip(),
            _ => gzip(&tar_clip()),
        };
        let input = mutate(&valid, &e);
        if let Err(err) = clip_from_archive(&input, ClipLimits::default()) {
            short(err);
        }
        if let Err(err) = check_clip(Arc::new(input.clone()), ClipLimits::default().max_frame_pixels) {
            short(err);
        }
    }

    #[test]
    fn analysis_parameters(
        entries in prop::collection::vec((
            prop_oneof![
                prop::sample::select(Params::names().to_vec()).prop_map(str::to_string),
                "[a-z_]{0,12}",
            ],
            prop_oneof![
                any::<f64>().prop_map(|v| serde_json::json!(v)),
                any::<i64>().prop_map(|v| serde_json::json!(v)),
                any::<u64>().prop_map(|v| serde_json::json!(v)),
                any::<bool>().prop_map(|v| serde_json::json!(v)),
                ".{0,20}".prop_map(|v| serde_json::json!(v)),
                Just(serde_json::json!(null)),
                Just(serde_json::json!([1, 2])),
                Just(serde_json::json!({"a": 1})),
            ],
        ), 0..6),
    ) {
        let map: serde_json::Map<String, serde_json::Value> = entries.into_iter().collect();
        match params_from_json(&serde_json::Value::Object(map)) {
            // Whatever is accepted is within the bounds the analysis needs.
            Ok(p) => prop_assert!(
                p.resample_hz > 0.0 && p.resample_hz <= 1000.0
                    && p.smooth_ma_s <= 10.0 && p.smooth_cc_s <= 10.0
                    && p.em_iterations <= 100,
                "{p:?}"
            ),
            Err(err) => short(err),
        }
    }

    #[test]
    fn grpc_track_chunks(
        chunks in prop::collection::vec((
            prop::collection::vec((
                prop_oneof![any::<f64>(), (0u32..100).prop_map(|t| f64::from(t) * 0.1)],
                prop_oneof![Just(String::new()), "[a-c]", ".{0,4}"],
                prop_oneof![any::<f64>(), (-5i32..5).prop_map(f64::from)],
            ), 0..8),
            prop::option::of((
                prop::collection::vec((0u32..100).prop_map(|t| f64::from(t) * 0.1), 0..6),
                prop::collection::vec(0u32..4, 0..6),
                prop::collection::vec("[a-c ]{0,3}", 0..3),
                any::<bool>(),
            )),
            any::<bool>(),
        ), 0..4),
    ) {
        let mut ingest = ChunkIngest::default();
        let mut sent = 0usize;
        let mut refused = false;
        for (k, (rows, columns, stray)) in chunks.into_iter().enumerate() {
            let mut chunk = pb::TrackChunk {
                points: rows
                    .iter()
                    .map(|(t, id, x)| pb::TrackPoint { t: *t, id: id.clone(), x: *x, y: 0.0, z: 1.0 })
                    .collect(),
                ..Default::default()
            };
            sent += chunk.points.len();
            if let Some((t, drone, names, short_x)) = columns {
                let n = t.len();
                sent += n;
                chunk.columns = Some(pb::PointColumns {
                    x: vec![0.5; if short_x { n.saturating_sub(1) } else { n }],
                    y: vec![0.0; n],
                    z: vec![1.0; n],
                    drone: drone.into_iter().cycle().take(n).collect(),
                    drone_names: names,
                    t,
                });
            }
            if stray && k > 0 {
                chunk.window_s = 10.0;
            }
            if let Err(status) = ingest.take(&chunk) {
                short(status.message());
                refused = true;
                break;
            }
        }
        if !refused {
            match ingest.finish() {
                // What the stream accepted is a recording the track parser reads back whole.
                Ok(csv) => {
                    let parsed = parse_tracks(&csv, ParseLimits::default());
                    prop_assert!(parsed.is_ok(), "{:?}\n{}", parsed, String::from_utf8_lossy(&csv));
                    let points = match parsed.unwrap() {
                        TrackInput::Labeled(t) => t.point_count(),
                        TrackInput::Unlabeled(d) => d.points.len(),
                    };
                    prop_assert!(points <= sent);
                    prop_assert_eq!(points, csv.iter().filter(|&&b| b == b'\n').count() - 1);
                }
                Err(status) => short(status.message()),
            }
        }
    }
}
