//! gRPC throughput on loopback, the server in this process (port 0, SQLite in a temp dir):
//! - SubmitTracks: points per second from the first chunk to the queued job (decode, check,
//!   write the recording, hash, store, queue), with points sent as rows and as columns;
//! - LiveAnalyze: points per second through the sliding-window analysis (a 2-minute window
//!   analysed every 10 s of swarm time).
//!
//! `cargo bench --bench grpc`.

#[path = "../tests/common/mod.rs"]
mod common;

use std::time::Instant;

use swarmtopo::grpc::pb;
use swarmtopo::grpc::pb::swarm_topology_client::SwarmTopologyClient;
use swarmtopo::stream::{BearerToken, column_chunks, points_from_input};
use swarmtopo_sim::{SimConfig, TopologySpec, simulate};
use tonic::transport::Channel;

fn flight(drones: usize, duration_s: f64, seed: u64) -> Vec<pb::TrackPoint> {
    let cfg = SimConfig {
        drones,
        duration_s,
        rate_hz: 30.0,
        seed,
        topology: TopologySpec::Mesh,
        ..SimConfig::default()
    };
    points_from_input(simulate(&cfg).expect("simulate").observed)
}

fn chunks(points: &[pb::TrackPoint]) -> Vec<pb::TrackChunk> {
    points
        .chunks(20_000)
        .map(|c| pb::TrackChunk {
            points: c.to_vec(),
            ..Default::default()
        })
        .collect()
}

fn main() {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .expect("runtime");
    runtime.block_on(async {
        let dir = tempfile::TempDir::new().expect("temp dir");
        let server = common::Server::start(dir.path(), &["--workers", "0", "--log", "warn"]).await;
        let channel = Channel::from_shared(server.base.clone())
            .expect("url")
            .connect()
            .await
            .expect("connect");
        let mut client = SwarmTopologyClient::with_interceptor(channel, BearerToken::default())
            .max_encoding_message_size(64 << 20);
        println!(
            "gRPC on loopback, {} cores",
            std::thread::available_parallelism().map_or(1, |n| n.get())
        );

        for (form, columns) in [("rows", false), ("columns", true)] {
            let mut rates = Vec::new();
            for seed in 1..=3 {
                // A different flight per run, so no upload is a duplicate of an earlier one.
                let points = flight(50, 300.0, seed + if columns { 10 } else { 0 });
                let n = points.len();
                let stream = if columns {
                    column_chunks(&points, 20_000)
                } else {
                    chunks(&points)
                };
                let start = Instant::now();
                client
                    .submit_tracks(tokio_stream::iter(stream))
                    .await
                    .expect("submit");
                let secs = start.elapsed().as_secs_f64();
                rates.push(n as f64 / secs);
                println!(
                    "SubmitTracks ({form}): {n} points (50 drones x 300 s x 30 Hz) in {secs:.3} s: {:.2} million points/s",
                    n as f64 / secs / 1e6
                );
            }
            rates.sort_by(f64::total_cmp);
            println!("SubmitTracks ({form}) median: {:.2} million points/s", rates[1] / 1e6);
        }

        let points = flight(9, 1800.0, 7);
        let n = points.len();
        let mut stream = column_chunks(&points, 20_000);
        stream[0].window_s = 120.0;
        stream[0].update_every_s = 10.0;
        let start = Instant::now();
        let mut updates = client
            .live_analyze(tokio_stream::iter(stream))
            .await
            .expect("live")
            .into_inner();
        let mut count = 0;
        while updates.message().await.expect("update").is_some() {
            count += 1;
        }
        let secs = start.elapsed().as_secs_f64();
        println!(
            "LiveAnalyze: {n} points (9 drones x 1800 s x 30 Hz), {count} updates of a 120 s window in {secs:.2} s: {:.2} million points/s ({:.0}x real time)",
            n as f64 / secs / 1e6,
            1800.0 / secs
        );
        server.stop().await;
    });
}
