//! Tracks → report, end to end: points analysed per second.
//!
//! `cargo bench --bench analysis`. Two swarms: the paper's size (9 drones × 400 s × 30 Hz) and
//! a large one (200 drones × 600 s × 30 Hz, 3.6 million points).

use std::sync::atomic::AtomicBool;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use swarmtopo_pipeline::{Params, TrackInput, Tracks, analyze};
use swarmtopo_sim::{SimConfig, TopologySpec, simulate};

fn swarm(drones: usize, duration_s: f64, topology: TopologySpec) -> Tracks {
    let cfg = SimConfig {
        drones,
        duration_s,
        rate_hz: 30.0,
        topology,
        ..SimConfig::default()
    };
    match simulate(&cfg).expect("simulate").observed {
        TrackInput::Labeled(t) => t,
        TrackInput::Unlabeled(_) => unreachable!("labeled by default"),
    }
}

fn bench(c: &mut Criterion) {
    let params = Params::default();
    let mut group = c.benchmark_group("tracks_to_report");
    group.sample_size(10);
    for (name, tracks) in [
        (
            "9_drones_400s_30hz",
            swarm(9, 400.0, TopologySpec::StarArms),
        ),
        (
            "200_drones_600s_30hz",
            swarm(200, 600.0, TopologySpec::Mesh),
        ),
    ] {
        group.throughput(Throughput::Elements(tracks.point_count() as u64));
        group.bench_function(name, |b| {
            b.iter(|| {
                analyze(&tracks, &params, &mut |_, _| {}, &AtomicBool::new(false))
                    .expect("analysis")
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
