//! A load generator for `swarmtopo serve` on loopback: the server runs in this process on
//! 127.0.0.1 port 0 with its SQLite file in a temp dir; clients are concurrent HTTP/1.1
//! connections.
//!
//! `cargo bench --bench server` prints:
//! - requests/s for `GET /v1/jobs/{id}` and for `GET /v1/jobs` (a page of 50);
//! - jobs/s for small track uploads end to end (upload, submit, poll until succeeded);
//! - time from submit to start on an idle pool (median and 95th percentile).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

#[path = "../tests/common/mod.rs"]
mod common;

use serde_json::{Value, json};
use swarmtopo::clock::parse_rfc3339;

/// Concurrent clients of the read benchmarks.
const CLIENTS: usize = 32;
/// How long each read benchmark runs.
const READ_FOR: Duration = Duration::from_secs(5);

fn small_flight(seed: u64) -> Vec<u8> {
    common::flight_csv(60.0, seed)
}

/// `clients` loops hitting `path` for `READ_FOR`; requests per second.
async fn read_rate(http: &reqwest::Client, url: String, clients: usize) -> f64 {
    let done = Arc::new(AtomicU64::new(0));
    let start = Instant::now();
    let mut tasks = Vec::new();
    for _ in 0..clients {
        let (http, url, done) = (http.clone(), url.clone(), done.clone());
        tasks.push(tokio::spawn(async move {
            while start.elapsed() < READ_FOR {
                let r = http.get(&url).send().await.expect("request");
                assert!(r.status().is_success());
                r.bytes().await.expect("body");
                done.fetch_add(1, Ordering::Relaxed);
            }
        }));
    }
    for t in tasks {
        t.await.expect("client");
    }
    done.load(Ordering::Relaxed) as f64 / start.elapsed().as_secs_f64()
}

async fn wait_done(http: &reqwest::Client, base: &str, id: &str) -> Value {
    loop {
        let job: Value = http
            .get(format!("{base}/v1/jobs/{id}"))
            .send()
            .await
            .expect("poll")
            .json()
            .await
            .expect("job");
        if job["state"] == "succeeded" {
            return job;
        }
        assert!(job["state"] != "failed", "{job}");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

async fn submit(http: &reqwest::Client, base: &str, body: Vec<u8>) -> String {
    let rec: Value = http
        .post(format!("{base}/v1/recordings"))
        .header("content-type", "text/csv")
        .body(body)
        .send()
        .await
        .expect("upload")
        .json()
        .await
        .expect("recording");
    let job: Value = http
        .post(format!("{base}/v1/jobs"))
        .json(&json!({"recording_id": rec["id"]}))
        .send()
        .await
        .expect("submit")
        .json()
        .await
        .expect("job");
    job["id"].as_str().expect("id").to_string()
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .expect("runtime");
    runtime.block_on(async {
        let dir = tempfile::TempDir::new().expect("temp dir");
        let server = common::Server::start(dir.path(), &[]).await;
        let base = server.base.clone();
        let http = reqwest::Client::new();
        let flights: Vec<Vec<u8>> = (1..=40).map(small_flight).collect();
        println!(
            "swarmtopo serve on loopback, {} cores, small flights of {} bytes (9 drones, 60 s, 10 Hz)",
            std::thread::available_parallelism().map_or(1, |n| n.get()),
            flights[0].len()
        );

        // Idle pool: one job at a time, submit to start.
        let mut waits = Vec::new();
        for body in flights.iter().take(20) {
            let id = submit(&http, &base, body.clone()).await;
            let job = wait_done(&http, &base, &id).await;
            let created = parse_rfc3339(job["created_at"].as_str().expect("created")).expect("time");
            let started = parse_rfc3339(job["started_at"].as_str().expect("started")).expect("time");
            waits.push((started - created) as f64);
        }
        waits.sort_by(f64::total_cmp);
        println!(
            "submit to start, idle pool: median {:.0} ms, p95 {:.0} ms (timestamps at 1 ms)",
            percentile(&waits, 0.5),
            percentile(&waits, 0.95)
        );

        // End to end: clients each uploading, submitting and polling their own flights.
        let start = Instant::now();
        let mut tasks = Vec::new();
        let chunks: Vec<&[Vec<u8>]> = flights[20..].chunks(3).collect();
        let clients = chunks.len();
        for chunk in chunks {
            let (http, base, chunk) = (http.clone(), base.clone(), chunk.to_vec());
            tasks.push(tokio::spawn(async move {
                for body in chunk {
                    let id = submit(&http, &base, body).await;
                    wait_done(&http, &base, &id).await;
                }
            }));
        }
        for t in tasks {
            t.await.expect("client");
        }
        let n = flights.len() - 20;
        println!(
            "end to end: {n} small uploads by {clients} clients in {:.2} s: {:.1} jobs/s",
            start.elapsed().as_secs_f64(),
            n as f64 / start.elapsed().as_secs_f64()
        );

        let page: Value = http
            .get(format!("{base}/v1/jobs?page_size=1"))
            .send()
            .await
            .expect("list")
            .json()
            .await
            .expect("page");
        let id = page["items"][0]["id"].as_str().expect("id").to_string();
        let get = read_rate(&http, format!("{base}/v1/jobs/{id}"), CLIENTS).await;
        println!("GET /v1/jobs/{{id}}: {get:.0} requests/s ({CLIENTS} clients)");
        let list = read_rate(&http, format!("{base}/v1/jobs?page_size=50"), CLIENTS).await;
        println!("GET /v1/jobs (page of 40 jobs): {list:.0} requests/s ({CLIENTS} clients)");
        server.stop().await;
    });
}
