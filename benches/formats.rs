//! Track files: parsing alone (bytes and points per second, CSV and NDJSON), writing, and the
//! floor under them (reading the file from the page cache).
//!
//! `cargo bench --bench formats`. A 50-drone × 600 s × 30 Hz mesh flight (900 000 points), as
//! `swarmtopo simulate` writes it.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use swarmtopo_pipeline::tracks::{ParseLimits, parse_tracks, tracks_to_csv, tracks_to_ndjson};
use swarmtopo_pipeline::{TrackInput, Tracks};
use swarmtopo_sim::{SimConfig, TopologySpec, simulate};

fn flight() -> Tracks {
    let cfg = SimConfig {
        drones: 50,
        duration_s: 600.0,
        rate_hz: 30.0,
        topology: TopologySpec::Mesh,
        ..SimConfig::default()
    };
    match simulate(&cfg).expect("simulate").observed {
        TrackInput::Labeled(t) => t,
        TrackInput::Unlabeled(_) => unreachable!("labeled by default"),
    }
}

fn bench(c: &mut Criterion) {
    let tracks = flight();
    let dir = tempfile::tempdir().expect("temp dir");
    let mut group = c.benchmark_group("track_files");
    group.sample_size(10);
    for (name, text) in [
        ("csv", tracks_to_csv(&tracks)),
        ("ndjson", tracks_to_ndjson(&tracks)),
    ] {
        let path = dir.path().join(name);
        std::fs::write(&path, &text).expect("write");
        group.throughput(Throughput::Bytes(text.len() as u64));
        group.bench_function(format!("read_file_{name}"), |b| {
            b.iter(|| black_box(std::fs::read(&path).expect("read")))
        });
        group.bench_function(format!("parse_{name}"), |b| {
            b.iter(|| parse_tracks(text.as_bytes(), ParseLimits::default()).expect("parse"))
        });
    }
    group.throughput(Throughput::Elements(tracks.point_count() as u64));
    group.bench_function("write_csv", |b| b.iter(|| tracks_to_csv(&tracks)));
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
