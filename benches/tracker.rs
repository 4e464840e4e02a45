//! Unlabeled detections → tracks: the tracker (Kalman filters and a per-frame assignment, then
//! the joins across gaps and the encounters decided again), detections tracked per second.
//!
//! `cargo bench --bench tracker`. 20 drones × 300 s × 30 Hz (180 000 detections), 3 cm noise,
//! none hidden and 30 % of the drones hidden at times (gaps of 3 s on average).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use swarmtopo_pipeline::track::tracks_from_detections;
use swarmtopo_pipeline::{Detections, Params, TrackInput};
use swarmtopo_sim::{SimConfig, TopologySpec, simulate};

fn detections(occlusion: f64) -> Detections {
    let cfg = SimConfig {
        drones: 20,
        duration_s: 300.0,
        rate_hz: 30.0,
        topology: TopologySpec::Mesh,
        noise_m: 0.03,
        occlusion,
        unlabeled: true,
        ..SimConfig::default()
    };
    match simulate(&cfg).expect("simulate").observed {
        TrackInput::Unlabeled(d) => d,
        TrackInput::Labeled(_) => unreachable!("unlabeled asked for"),
    }
}

fn bench(c: &mut Criterion) {
    let params = Params::default();
    let mut group = c.benchmark_group("detections_to_tracks");
    group.sample_size(10);
    for (name, d) in [
        ("20_drones_300s_30hz", detections(0.0)),
        ("20_drones_300s_30hz_30pc_hidden", detections(0.3)),
    ] {
        group.throughput(Throughput::Elements(d.points.len() as u64));
        group.bench_function(name, |b| b.iter(|| tracks_from_detections(&d, &params)));
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
